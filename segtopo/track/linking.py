"""Linking of consecutive frames: overlaps, the optimal assignment, the affine drift, gaps.

The per-frame record ``_Frame`` the tracker keeps for t-1, t and t+1, IoU link scores,
the sparse linear assignment with "no link" alternatives, the affine refinement of the
drift, and the closing of one-frame gaps.

Imports: the ground floor (``segtopo._columns``, ``segtopo._drift``, ``segtopo._validate``);
never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import min_weight_full_bipartite_matching

from segtopo import _columns as C
from segtopo._drift import _overlaps
from segtopo._validate import InputError


def _warp_affine(prev, cur, match_r, la, lb, iou, *, min_links: int = 8):
    """Frame t warped onto t+1 by the affine map fitted to the centroids of sure links.

    Sure links are one-to-one links with IoU >= 0.5. The affine map (least squares, one
    pass dropping residuals above 3 times the median) absorbs drift, growth and shear of
    the tissue, which a single shift cannot. Returns the warped compact labels, or None
    when there are too few sure links, and the 2 x 3 matrix (x, y order, as OpenCV).
    """
    import cv2

    sure = (iou >= 0.5) & (match_r[la - 1] == lb - 1)
    if int(sure.sum()) < min_links:
        return None, None
    pa, pb = la[sure] - 1, lb[sure] - 1
    src = np.c_[prev.cells[C.X].to_numpy()[pa], prev.cells[C.Y].to_numpy()[pa],
                np.ones(pa.size)]
    dst = np.c_[cur.cells[C.X].to_numpy()[pb], cur.cells[C.Y].to_numpy()[pb]]
    keep = np.ones(pa.size, bool)
    for _ in range(2):
        coef, *_ = np.linalg.lstsq(src[keep], dst[keep], rcond=None)
        res = np.hypot(*(src @ coef - dst).T)
        keep = res <= 3 * max(np.median(res), 0.25)
        if keep.sum() < min_links:
            return None, None
    coef, *_ = np.linalg.lstsq(src[keep], dst[keep], rcond=None)
    mat = coef.T  # 2 x 3, maps (x, y, 1) of t onto t+1
    lab = prev.compact
    if prev.n < 2**16:
        img = lab.astype(np.uint16)
    elif prev.n < 2**24:
        img = lab.astype(np.float32)
    else:  # pragma: no cover - more than 16 million cells in one frame
        return None, None
    h, w = lab.shape
    out = cv2.warpAffine(img, mat, (w, h), flags=cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.astype(np.int32), mat


def _assign(rows: np.ndarray, cols: np.ndarray, score: np.ndarray, n_rows: int, n_cols: int):
    """Global optimal one-to-one links maximising the summed score; unmatched allowed.

    ``rows``, ``cols`` are 0-based indices of candidate links (scores > 0). Returns
    ``match_r`` (n_rows,) and ``match_c`` (n_cols,), -1 where unmatched.
    """
    match_r = np.full(n_rows, -1, np.int64)
    match_c = np.full(n_cols, -1, np.int64)
    if rows.size == 0:
        return match_r, match_c
    # restrict to the rows and columns that have candidates
    ur, ri = np.unique(rows, return_inverse=True)
    uc, ci = np.unique(cols, return_inverse=True)
    nr, nc = ur.size, uc.size
    # augmented square problem: [links | row-unmatched; col-unmatched | filler]
    # link (i, j) costs 2 - s plus filler 1 against 1.5 + 1.5 for leaving both unmatched,
    # so the solver maximises the summed score; all weights are > 0 (explicit entries).
    r_idx = np.concatenate([ri, np.arange(nr), nr + np.arange(nc), nr + ci])
    c_idx = np.concatenate([ci, nc + np.arange(nr), np.arange(nc), nc + ri])
    w = np.concatenate([2.0 - score, np.full(nr, 1.5), np.full(nc, 1.5), np.ones(ri.size)])
    m = sparse.csr_matrix((w, (r_idx, c_idx)), shape=(nr + nc, nr + nc))
    _, col_of_row = min_weight_full_bipartite_matching(m)
    linked = np.flatnonzero(col_of_row[:nr] < nc)
    match_r[ur[linked]] = uc[col_of_row[linked]]
    match_c[uc[col_of_row[linked]]] = ur[linked]
    return match_r, match_c


def _link_scores(ia, ib, inter, area_a, area_b, min_iou):
    """IoU of overlapping pairs, keeping pairs with IoU >= min_iou."""
    iou = inter / (area_a[ia] + area_b[ib] - inter)
    keep = iou >= min_iou
    return ia[keep], ib[keep], iou[keep]


class _Frame:
    """What is kept of one frame: compact labels, areas, track ids, cell table."""

    __slots__ = ("t", "compact", "n", "labels", "area", "track", "ctc", "cells", "pair_set",
                 "membrane", "lost", "vertex_set")

    def __init__(self, t, compact, labels, area, cells, pair_set, membrane, vertex_set=None):
        self.t = t
        self.compact = compact
        self.n = labels.size
        self.labels = labels
        self.area = area
        self.track = np.zeros(self.n + 1, np.int64)
        self.ctc = np.zeros(self.n + 1, np.int64)
        self.cells = cells
        self.pair_set = pair_set
        self.membrane = membrane
        self.lost = np.zeros(0, np.int64)
        self.vertex_set = vertex_set  # (a, b) compact cells meeting at a four-cell vertex


def _as_frames(label_frames):
    if isinstance(label_frames, np.ndarray):
        if label_frames.ndim == 2:
            raise InputError(
                "labels is a single frame (2D); the time-lapse stages need >= 2 frames: "
                "give a (T, Y, X) label stack or a folder of frames"
            )
        if label_frames.ndim != 3:
            raise InputError(
                f"labels must be a (T, Y, X) label stack, got shape {label_frames.shape}"
            )
    return iter(label_frames)


def _close_gaps(links, prev2, cur, new_mask, parent, next_id, *, sure):
    """Apply gap links (sure ones: IoU >= 0.5, or the others); returns (done, next_id).

    The cell at t+1 takes the track id of the cell at t-1; in the CTC export it gets a new
    label (``ctc``), whose parent is the segment before the gap.
    """
    done = 0
    for i, j, g_iou in links:
        if (g_iou >= 0.5) != sure or not new_mask[j - 1]:
            continue
        cur.track[j] = prev2.track[i]
        cur.ctc[j] = next_id
        next_id += 1
        parent.append(0)  # this id is used as a CTC label only
        new_mask[j - 1] = False
        done += 1
    return done, next_id


def _gap_links(prev2, cur, new_mask, shift2, min_iou):
    """Optimal links (i at t-1, j at t+1, IoU) between tracks lost at t and new cells."""
    keep_a = np.zeros(prev2.n + 1, bool)
    keep_a[prev2.lost] = True
    keep_b = np.concatenate([[False], new_mask])
    ga, gb, ginter, gseen = _overlaps(np.where(keep_a[prev2.compact], prev2.compact, 0),
                                      prev2.n, np.where(keep_b[cur.compact], cur.compact, 0),
                                      cur.n, shift2)
    ga, gb, giou = _link_scores(ga, gb, ginter, np.maximum(gseen, 1), cur.area, min_iou)
    gr, _ = _assign(ga - 1, gb - 1, giou, prev2.n, cur.n)
    rows = np.flatnonzero(gr >= 0)
    lookup = dict(zip(zip(ga.tolist(), gb.tolist(), strict=True), giou.tolist(), strict=True))
    return [(int(i + 1), int(gr[i] + 1), lookup[(int(i + 1), int(gr[i] + 1))]) for i in rows]
