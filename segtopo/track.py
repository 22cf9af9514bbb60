"""Cell tracking in segmented time-lapses: linking, divisions, T1 transitions.

Linking
-------
Cells of consecutive frames are linked by their overlap. The global shift of the tissue
between two frames is estimated first by phase correlation of the two frames' membrane
maps (:func:`estimate_drift`, OpenCV's ``phaseCorrelate``), and the earlier frame is
shifted by it before overlaps are counted. Each pair of overlapping cells gets the score
IoU = |a & b| / |a | b| and one global optimal assignment maximises the summed IoU of the
links (pairs below ``min_iou`` are never linked), solved as a sparse linear assignment
problem with "no link" alternatives (``scipy.sparse.csgraph.min_weight_full_bipartite_matching``,
the LAPJVsp algorithm; the same construction as laptrack's, which is not needed here:
laptrack's overlap tracker links by IoU frame by frame but offers neither drift
compensation nor our division rule). Cells that find no partner start or end a track (cells
entering or leaving the field of view, or appearing / vanishing through segmentation).

Gap closing: a track that ended at t-1 is continued by a cell at t+1 that no other track
took, when the two overlap with IoU >= ``min_iou`` (after the drift of both intervals).
The track keeps its ``track_id`` across the gap.

Divisions
---------
A division is one cell at t whose area is taken over at t+1 by two cells that are
neighbours at t+1, each lying mostly (>= ``daughter_inside``) inside the mother, each
holding at least ``min_daughter_fraction`` of the mother's area, and together covering at
least ``division_coverage`` of it. Daughters wholly in view must be of comparable size:
the smaller holds at least ``daughter_balance`` (0.4) of the larger's area (epithelial
divisions are close to symmetric; measured on synthetic movies, every division of an
interior mother found from the true labels has a ratio of 0.4 or more, while the false
ones of segmented movies and of the wing disc include pieces of 0.3 of their sister). At
the image edge a daughter may show only a sliver
(less than ``min_daughter_fraction`` of the mother, its rest outside the view): it counts
when it lies mostly (>= 0.5) inside the mother, its sister touches the image edge too,
and the sister overlaps the mother with an IoU below 0.8. Otherwise the sliver is a piece
of a neighbour coming into view: a sister that alone matches the mother that well is the
mother itself, and a division plane cuts across the mother, never between it and the
image edge (measured on synthetic movies: all 14 sliver divisions found from the true
labels have a sister at the edge and a sister IoU of 0.5-0.8; the edge flicker of
segmented movies mostly 0.7-0.9). Both daughters get NEW track ids whose
``parent_track_id`` is the mother's ``track_id``; the mother's track ends at t. This is the
Cell Tracking Challenge (CTC) convention. Tissue Analyzer keeps the mother's id on one
daughter instead: convert such lineages with :func:`segtopo.lineage.ctc_from_mother_id`
(and back with :func:`segtopo.lineage.mother_id_from_ctc`).

T1 transitions
--------------
:func:`find_t1` compares the neighbour pairs of tracked cells from frame to frame. Only
changes between two cells that both continue, undivided, from t to t+1 are events, so a
division is never counted as a neighbour exchange. A change must persist for
``persistence`` frames (the flicker of a short edge is not counted); for that check a
mother that divides is represented by its daughters (a pair's state after the division is
"in contact with either daughter").

Streaming
---------
:func:`track` reads the label frames one at a time and holds three frames (t-1, t, t+1)
at most. Relabelled frames (values = track ids) are handed to ``on_frame`` as soon as
they are final; the label images are not kept. :func:`track_labels_to_dir` is the single
entry point that writes everything a time-lapse produces (CTC lineage, tables, sigma_n,
a_n, figures) into one folder.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
from scipy import sparse
from scipy.sparse.csgraph import min_weight_full_bipartite_matching

from segtopo import _columns as C
from segtopo._drift import _compact_labels, _global_shift, _overlaps, _phase_map, estimate_drift
from segtopo._validate import InputError, check_labels, check_positive
from segtopo.topology import cell_table, neighbor_pairs

__all__ = [
    "TrackingResult",
    "TRACK_COLUMNS",
    "DIVISION_COLUMNS",
    "T1_COLUMNS",
    "estimate_drift",
    "track",
    "find_t1",
    "track_labels_to_dir",
    "lineage_to_dir",
]

TRACK_COLUMNS = (
    C.FRAME, C.LABEL, C.TRACK_ID, C.PARENT_TRACK_ID, C.Y, C.X, C.AREA, C.PERIMETER,
    C.N_NEIGHBORS, C.IS_BORDER, "ctc_label",
)
"""Columns of the ``tracks`` table (physical-unit columns follow when a pixel size is given)."""

DIVISION_COLUMNS = (
    C.FRAME, C.PARENT_TRACK_ID, "daughter_a", "daughter_b", "mother_n_neighbors",
    "mother_frame", C.Y, C.X, "mother_area", "mother_is_border", "coverage",
)
"""Columns of the ``divisions`` table."""

T1_COLUMNS = (C.FRAME, "track_a", "track_b", "kind")
"""Columns of the ``t1`` table."""

PAIR_TRACK_COLUMNS = (C.FRAME, "track_a", "track_b", C.CONTACT)

_SLIVER_SISTER_IOU = 0.8  # a daughter seen as an edge sliver needs a sister with a lower IoU


class TrackingResult(NamedTuple):
    """What :func:`track` returns: plain DataFrames.

    Attributes
    ----------
    tracks : DataFrame
        One row per cell per frame: ``frame``, ``label`` (value in the input frame),
        ``track_id`` (>= 1), ``parent_track_id`` (0 = none; the mother's track id for both
        daughters of a division), ``y``, ``x``, ``area``, ``perimeter``, ``n_neighbors``,
        ``is_border`` (as :func:`segtopo.topology.cell_table`) and ``ctc_label`` (the label
        of the cell in the CTC export: the track id, except after a closed gap, where CTC
        needs a new label whose parent is the segment before the gap).
    divisions : DataFrame
        One row per division: ``frame`` (first frame of the daughters),
        ``parent_track_id``, ``daughter_a`` < ``daughter_b`` (track ids),
        ``mother_n_neighbors`` (class in the last frame before the division),
        ``mother_frame``, ``y``, ``x`` (mother's centroid there), ``mother_area``,
        ``mother_is_border``, ``coverage`` (fraction of the mother covered by the daughters).
    t1 : DataFrame
        One row per neighbour change between non-dividing tracked cells: ``frame`` (first
        frame of the new state), ``track_a`` < ``track_b``, ``kind`` (``"gained"`` or
        ``"lost"``).
    pairs : DataFrame
        Neighbour pairs of every frame in track ids: ``frame``, ``track_a`` < ``track_b``,
        ``contact`` (pixel contacts).
    drift : DataFrame
        ``frame`` (t+1), ``dy``, ``dx``: estimated shift of the tissue from t to t+1 at
        the image centre (pixels, array order; from the affine fit when there was one, else
        from phase correlation), ``links``, ``new``, ``ended``, ``gaps_closed``,
        ``divisions``: counts per frame interval.
    """

    tracks: pd.DataFrame
    divisions: pd.DataFrame
    t1: pd.DataFrame
    pairs: pd.DataFrame
    drift: pd.DataFrame


# --------------------------------------------------------------------------- helpers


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
                 "membrane", "lost")

    def __init__(self, t, compact, labels, area, cells, pair_set, membrane):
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


# --------------------------------------------------------------------------- tracking


def track(
    label_frames: Iterable,
    *,
    background: int = 0,
    min_contact: int = 1,
    min_iou: float = 0.25,
    drift: bool = True,
    gap_closing: bool = True,
    division_coverage: float = 0.6,
    division_iou: float = 0.4,
    division_gain: float = 0.04,
    daughter_inside: float = 0.25,
    min_daughter_fraction: float = 0.15,
    daughter_balance: float = 0.4,
    persistence: int = 2,
    pixel_size: float | None = None,
    on_frame: Callable[[int, np.ndarray], None] | None = None,
    frame_ids: str = "track",
) -> TrackingResult:
    """Track the cells of a segmented time-lapse; find divisions and T1 transitions.

    Parameters
    ----------
    label_frames : iterable of (M, N) ndarray of int
        The label images in time order (a (T, M, N) array, or a generator such as
        :func:`segtopo.io.iter_label_frames`); consumed one frame at a time. 0 is
        membrane / background.
    background : int
        Label of the region outside the tissue (besides 0); not a cell.
    min_contact : int
        Minimum contact length (pixels) for two cells to be neighbours.
    min_iou : float
        Smallest intersection-over-union of two cells that may be linked.
    drift : bool
        Compensate the global shift between frames (phase correlation) before linking.
    gap_closing : bool
        Continue tracks that miss one frame.
    division_coverage : float
        Fraction of the mother's area (the part in view at t+1) the two daughters must
        cover together.
    division_iou : float
        Smallest IoU of the mother with the union of the daughters (3/4 of it for mothers
        on the border of the image or tissue).
    division_gain : float
        How much better (in IoU) the mother must match the two daughters together than
        its single continuation.
    daughter_inside : float
        Fraction of each daughter's area that must lie inside the mother.
    min_daughter_fraction : float
        Fraction of the mother's area each daughter must cover.
    daughter_balance : float
        When both daughters are wholly in view (neither touches the image edge or the
        outside), the smaller must be at least this fraction of the larger (0 disables it).
    persistence : int
        Frames a neighbour change must persist to count as a T1 event (see :func:`find_t1`).
    pixel_size : float, optional
        Microns per pixel; adds the physical-unit columns of the cell tables.
    on_frame : callable, optional
        ``on_frame(t, relabelled)`` is called once per frame, in order, with a (M, N)
        uint32 image whose values are the track ids (0 elsewhere), as soon as the frame's
        ids are final. Use it to write the frames: they are not kept.
    frame_ids : {"track", "ctc"}
        Values of the relabelled frames: track ids, or the CTC labels (``ctc_label``,
        which differ from the track ids only after a closed gap).

    Returns
    -------
    TrackingResult
        Named tuple of DataFrames ``tracks``, ``divisions``, ``t1``, ``pairs``, ``drift``;
        see :class:`TrackingResult` for their columns.

    Raises
    ------
    InputError
        Fewer than two frames, frames of different shapes, bad labels or options.

    Examples
    --------
    >>> import numpy as np
    >>> a = np.zeros((20, 30), int); a[:, :15] = 1; a[:, 15:] = 2
    >>> b = a.copy(); b[10:, :15] = 3          # cell 1 splits into 1 and 3
    >>> res = track([a, b])
    >>> res.divisions[["frame", "parent_track_id", "daughter_a", "daughter_b"]]
       frame  parent_track_id  daughter_a  daughter_b
    0      1                1           3           4
    """
    if frame_ids not in ("track", "ctc"):
        raise InputError(f"unknown frame_ids {frame_ids!r}; valid values are: 'track', 'ctc'")
    background = int(background)
    if background < 0:
        raise InputError(f"background label must be >= 0, got {background}")
    min_contact = int(check_positive(min_contact, name="min_contact"))
    min_iou = check_positive(min_iou, name="min_iou")
    for name, v in (("division_coverage", division_coverage), ("division_iou", division_iou),
                    ("division_gain", division_gain),
                    ("daughter_inside", daughter_inside),
                    ("min_daughter_fraction", min_daughter_fraction), ("min_iou", min_iou)):
        if not 0 < float(v) <= 1:
            raise InputError(f"{name} must be in (0, 1], got {v!r}")
    if not 0 <= float(daughter_balance) <= 1:
        raise InputError(f"daughter_balance must be in [0, 1], got {daughter_balance!r}")
    persistence = _check_persistence(persistence)

    frames = _as_frames(label_frames)
    parent: list[int] = [0]  # parent[track_id]
    next_id = 1
    rows_cells, rows_pairs, rows_div, rows_drift = [], [], [], []
    shape = None
    prev2: _Frame | None = None
    prev: _Frame | None = None
    shift_prev = (0, 0)
    pending = None  # frame 0 is emitted once frame 1 has arrived

    def emit(fr: _Frame):
        if on_frame is not None:
            lut = (fr.track if frame_ids == "track" else fr.ctc).astype(np.uint32)
            on_frame(fr.t, lut[fr.compact])

    def finish(fr: _Frame):
        cells = fr.cells
        tid = fr.track[1:]
        cells.insert(2, C.TRACK_ID, tid)
        cells.insert(3, C.PARENT_TRACK_ID, np.asarray(parent, np.int64)[tid])
        cells["ctc_label"] = fr.ctc[1:]
        rows_cells.append(cells)
        pa, pb, pc = fr.pair_set
        ta, tb = fr.track[pa], fr.track[pb]
        rows_pairs.append(pd.DataFrame({
            C.FRAME: np.full(ta.size, fr.t, np.int64), "track_a": np.minimum(ta, tb),
            "track_b": np.maximum(ta, tb), C.CONTACT: pc}))

    t = -1
    for t, raw in enumerate(frames):
        lab = check_labels(raw, name=f"labels (frame {t})")
        if shape is None:
            shape = lab.shape
        elif lab.shape != shape:
            raise InputError(
                f"labels (frame {t}) has shape {lab.shape} but frame 0 has shape {shape}; "
                "all frames of a time-lapse must have one shape"
            )
        pairs = neighbor_pairs(lab, background=background, min_contact=1)
        cells = cell_table(lab, background=background, min_contact=min_contact,
                           pixel_size=pixel_size, frame=t, pairs=pairs)
        labels = cells[C.LABEL].to_numpy()
        compact = _compact_labels(lab, labels)
        area = np.concatenate([[1], cells[C.AREA].to_numpy()]).astype(np.int64)
        pp = pairs[pairs[C.CONTACT] >= min_contact]
        pa = np.searchsorted(labels, pp[C.LABEL_A].to_numpy()) + 1
        pb = np.searchsorted(labels, pp[C.LABEL_B].to_numpy()) + 1
        cur = _Frame(t, compact, labels, area, cells,
                     (pa, pb, pp[C.CONTACT].to_numpy().astype(np.int64)),
                     _phase_map(compact) if drift else None)
        del lab, raw
        if prev is None:
            ids = np.arange(next_id, next_id + cur.n, dtype=np.int64)
            next_id += cur.n
            parent.extend([0] * cur.n)
            cur.track[1:] = ids
            cur.ctc[1:] = ids
            pending = cur
            prev = cur
            continue
        # ---- drift and overlaps t -> t+1
        if drift:
            dy, dx = _global_shift(prev.compact, prev.n, cur.compact, cur.n, prev.membrane,
                                   cur.membrane)
        else:
            dy, dx = 0.0, 0.0
        shift = (int(round(dy)), int(round(dx)))
        ia, ib, inter, seen = _overlaps(prev.compact, prev.n, cur.compact, cur.n, shift)
        la, lb, iou = _link_scores(ia, ib, inter, np.maximum(seen, 1), cur.area, min_iou)
        mr, mc = _assign(la - 1, lb - 1, iou, prev.n, cur.n)
        if drift:
            warped, mat = _warp_affine(prev, cur, mr, la, lb, iou)
            if warped is not None:
                cy, cx = (shape[0] - 1) / 2, (shape[1] - 1) / 2
                dx, dy = mat @ [cx, cy, 1.0] - [cx, cy]
                ia, ib, inter, seen = _overlaps(warped, prev.n, cur.compact, cur.n, (0, 0))
                la, lb, iou = _link_scores(ia, ib, inter, np.maximum(seen, 1), cur.area, min_iou)
                mr, mc = _assign(la - 1, lb - 1, iou, prev.n, cur.n)
        match_prev = np.concatenate([[-1], np.where(mr >= 0, mr + 1, -1)])  # prev idx -> cur idx
        match_cur = np.concatenate([[-1], np.where(mc >= 0, mc + 1, -1)])
        new_mask = match_cur[1:] < 0
        n_links = int((mr >= 0).sum())
        cur.track[1:] = np.where(match_cur[1:] > 0, prev.track[np.maximum(match_cur[1:], 0)], 0)
        cur.ctc[1:] = np.where(match_cur[1:] > 0, prev.ctc[np.maximum(match_cur[1:], 0)], 0)
        # ---- gap closing t-1 -> t+1: sure closings (IoU >= 0.5) before divisions, so a
        # cell merged with a neighbour for one frame is not read as a division; the
        # others after divisions, for the cells no division took
        gaps = []
        if gap_closing and prev2 is not None and prev2.lost.size and new_mask.any():
            shift2 = (shift_prev[0] + shift[0], shift_prev[1] + shift[1])
            gaps = _gap_links(prev2, cur, new_mask, shift2, min_iou)

        n_gaps, next_id = _close_gaps(gaps, prev2, cur, new_mask, parent, next_id, sure=True)
        # ---- divisions t -> t+1
        ended = np.flatnonzero(match_prev[1:] < 0) + 1
        divided = np.zeros(prev.n + 1, bool)
        n_div = 0
        if new_mask.any():
            divs = _find_divisions(prev, cur, ia, ib, inter, np.maximum(seen, 1), match_prev,
                                   new_mask, division_coverage, daughter_inside,
                                   min_daughter_fraction, division_gain, division_iou,
                                   daughter_balance)
            for m, da, db, cov in divs:
                for d in (da, db):
                    cur.track[d] = next_id
                    cur.ctc[d] = next_id
                    parent.append(int(prev.track[m]))
                    next_id += 1
                    new_mask[d - 1] = False
                old = match_prev[m]
                if old > 0 and old not in (da, db):  # the mother's link was to another cell
                    new_mask[old - 1] = True
                    cur.track[old] = 0
                divided[m] = True
                row = prev.cells.iloc[m - 1]
                rows_div.append({
                    C.FRAME: t, C.PARENT_TRACK_ID: int(prev.track[m]),
                    "daughter_a": int(min(cur.track[da], cur.track[db])),
                    "daughter_b": int(max(cur.track[da], cur.track[db])),
                    "mother_n_neighbors": int(row[C.N_NEIGHBORS]), "mother_frame": t - 1,
                    C.Y: float(row[C.Y]), C.X: float(row[C.X]),
                    "mother_area": int(row[C.AREA]), "mother_is_border": bool(row[C.IS_BORDER]),
                    "coverage": float(cov),
                })
                n_div += 1
        done, next_id = _close_gaps(gaps, prev2, cur, new_mask, parent, next_id, sure=False)
        n_gaps += done
        # ---- new tracks for the rest
        fresh = np.flatnonzero(cur.track[1:] == 0) + 1
        ids = np.arange(next_id, next_id + fresh.size, dtype=np.int64)
        next_id += fresh.size
        parent.extend([0] * fresh.size)
        cur.track[fresh] = ids
        cur.ctc[fresh] = ids
        # tracks that ended at t (not divided) can be closed over the gap at t+2
        still_linked = np.zeros(prev.n + 1, bool)
        cont = np.flatnonzero(match_prev[1:] > 0) + 1
        still_linked[cont] = cur.track[match_prev[cont]] == prev.track[cont]
        prev.lost = np.flatnonzero(~still_linked[1:] & ~divided[1:]) + 1
        rows_drift.append({C.FRAME: t, "dy": dy, "dx": dx, "links": n_links,
                           "new": int(fresh.size), "ended": int(ended.size),
                           "gaps_closed": n_gaps, "divisions": n_div})
        # ---- emit and roll
        if pending is not None:
            finish(pending)
            emit(pending)
            pending = None
        finish(cur)
        emit(cur)
        if prev2 is not None:
            prev2.compact = None
        prev2, prev = prev, cur
        prev2.membrane = None
        shift_prev = shift
    if t < 0:
        raise InputError("labels: the time-lapse has no frames; give >= 2 label frames")
    if t == 0:
        raise InputError(
            "labels: only 1 frame; the time-lapse stages (tracking, divisions, sigma_n, T1) "
            "need >= 2 frames"
        )
    tracks = pd.concat(rows_cells, ignore_index=True)
    tracks = tracks[[*TRACK_COLUMNS] + [c for c in tracks.columns if c not in TRACK_COLUMNS]]
    divisions = pd.DataFrame(rows_div, columns=list(DIVISION_COLUMNS)).astype(
        {C.FRAME: np.int64, C.PARENT_TRACK_ID: np.int64, "daughter_a": np.int64,
         "daughter_b": np.int64, "mother_n_neighbors": np.int64, "mother_frame": np.int64,
         C.Y: float, C.X: float, "mother_area": np.int64, "mother_is_border": bool,
         "coverage": float})
    pairs_t = pd.concat(rows_pairs, ignore_index=True)
    t1 = find_t1(tracks, pairs_t, persistence=persistence)
    drift_t = pd.DataFrame(rows_drift, columns=[C.FRAME, "dy", "dx", "links", "new", "ended",
                                                "gaps_closed", "divisions"])
    return TrackingResult(tracks, divisions, t1, pairs_t, drift_t)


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


def _find_divisions(prev, cur, ia, ib, inter, area_prev, match_prev, new_mask, coverage, inside,
                    min_fraction, min_gain, min_score, balance=0.0):
    """Divisions t -> t+1 among the new cells of t+1; returns (m, da, db, coverage) tuples.

    Candidates are (mother m, new cell b) overlaps where b holds >= ``min_fraction`` of m
    and lies >= ``inside`` in m; the sister a is m's continuation or another new cell,
    a neighbour of b, holding >= ``min_fraction`` of m too; a and b together cover >=
    ``coverage`` of m. A division must explain the mother better than its plain link:
    the IoU of m with the union of a and b must exceed the IoU of m with its continuation
    (so a neighbour's continuation with a new cell nibbling at it is no division).
    Candidates are ranked by that union IoU and taken greedily, each cell in one division
    at most. The loops run over these few candidates only, never over all cells.
    """
    frac_m = inter / area_prev[ia]
    frac_in = inter / cur.area[ib]
    # IoU of every cell at t with its continuation (0 when it has none)
    link_iou = np.zeros(prev.n + 1)
    own = match_prev[ia] == ib
    link_iou[ia[own]] = inter[own] / (area_prev[ia[own]] + cur.area[ib[own]] - inter[own])
    is_new = np.concatenate([[False], new_mask])
    # a daughter holds a share of the mother and lies partly inside it; at the image edge a
    # daughter may show only a sliver, then it must lie mostly inside the mother
    border_cur = np.concatenate([[False], cur.cells[C.IS_BORDER].to_numpy(bool)])
    border_prev = np.concatenate([[False], prev.cells[C.IS_BORDER].to_numpy(bool)])
    fits = ((frac_m >= min_fraction) & (frac_in >= inside)) | (
        border_prev[ia] & border_cur[ib] & (frac_in >= 0.5)
    )
    sel = is_new[ib] & fits
    if not sel.any():
        return []
    # every overlap (m, x) with x a possible sister: new, or m's own continuation
    sis = ((is_new[ib]) | (match_prev[ia] == ib)) & fits & np.isin(ia, ia[sel])
    sis_idx = np.flatnonzero(sis)
    by_mother = {}
    for k in sis_idx.tolist():
        by_mother.setdefault(int(ia[k]), []).append(k)
    width = cur.n + 1
    pa, pb, _ = cur.pair_set
    pair_codes = np.sort(np.minimum(pa, pb) * width + np.maximum(pa, pb))

    def touching(x, y):
        code = min(x, y) * width + max(x, y)
        k = np.searchsorted(pair_codes, code)
        return k < pair_codes.size and pair_codes[k] == code

    cands = []
    for kb in np.flatnonzero(sel).tolist():
        m, b = int(ia[kb]), int(ib[kb])
        for ka in by_mother.get(m, []):
            a = int(ib[ka])
            if a == b or (is_new[a] and a < b):  # each new-new pair once
                continue
            if not touching(a, b):
                continue
            cov = frac_m[ka] + frac_m[kb]
            if cov < coverage:
                continue
            if not (border_cur[a] or border_cur[b]) and (
                min(cur.area[a], cur.area[b]) < balance * max(cur.area[a], cur.area[b])
            ):
                continue  # daughters in view are of comparable size
            if min(frac_m[ka], frac_m[kb]) < min_fraction and (
                not (border_cur[a] and border_cur[b])
                or max(inter[ka] / (area_prev[m] + cur.area[a] - inter[ka]),
                       inter[kb] / (area_prev[m] + cur.area[b] - inter[kb])) >= _SLIVER_SISTER_IOU
            ):
                continue  # a sliver daughter: a neighbour's piece coming into view
            both = inter[ka] + inter[kb]
            score = both / (area_prev[m] + cur.area[a] + cur.area[b] - both)
            gain = score - link_iou[m]
            if gain >= min_gain and score >= (0.75 * min_score if border_prev[m] else min_score):
                cands.append((score, cov, m, a, b))
    cands.sort(key=lambda c: (-c[0], -c[1], c[2], c[3], c[4]))
    used_m, used_c, out = set(), set(), []
    for _, cov, m, a, b in cands:
        if m in used_m or a in used_c or b in used_c:
            continue
        used_m.add(m)
        used_c.update((a, b))
        out.append((m, a, b, cov))
    return out


# --------------------------------------------------------------------------- T1


def _check_persistence(persistence) -> int:
    try:
        k = int(persistence)
    except (TypeError, ValueError):
        raise InputError(f"persistence must be a whole number of frames >= 1, got "
                         f"{persistence!r}") from None
    if k < 1 or k != persistence:
        raise InputError(f"persistence must be a whole number of frames >= 1, got {persistence!r}")
    return k


def find_t1(tracks: pd.DataFrame, pairs: pd.DataFrame, *, persistence: int = 2) -> pd.DataFrame:
    """Neighbour changes (T1 transitions) between tracked cells that do not divide.

    Parameters
    ----------
    tracks : DataFrame
        ``frame``, ``track_id``, ``parent_track_id`` (daughters carry new ids whose parent
        is the mother, the CTC convention), e.g. ``track(...).tracks``.
    pairs : DataFrame
        Neighbour pairs per frame in track ids: ``frame``, ``track_a``, ``track_b``.
    persistence : int
        A change counts when the new state holds in ``persistence`` consecutive observed
        frames (1 = every change counts). A change back before that (flicker) cancels it;
        changes in the last ``persistence - 1`` frames of a pair's observation cannot be
        confirmed and are not counted. After a division, the mother is represented by its
        daughters for this check (one generation).

    Returns
    -------
    t1 : DataFrame
        Columns ``frame`` (first frame of the new state), ``track_a`` < ``track_b``,
        ``kind`` (``"gained"`` or ``"lost"``). Events are only recorded where both cells
        exist, undivided, in ``frame - 1`` and ``frame``. Sorted by frame, track_a, track_b.
    """
    k = _check_persistence(persistence)
    empty = pd.DataFrame({C.FRAME: pd.Series(dtype=np.int64),
                          "track_a": pd.Series(dtype=np.int64),
                          "track_b": pd.Series(dtype=np.int64),
                          "kind": pd.Series(dtype=object)})
    for name, table, cols in (("tracks", tracks, (C.FRAME, C.TRACK_ID, C.PARENT_TRACK_ID)),
                              ("pairs", pairs, (C.FRAME, "track_a", "track_b"))):
        missing = [c for c in cols if c not in table.columns]
        if missing:
            raise InputError(f"{name} lacks column(s) {', '.join(missing)}")
    if len(pairs) == 0 or len(tracks) == 0:
        return empty
    tr = tracks[[C.FRAME, C.TRACK_ID, C.PARENT_TRACK_ID]].astype(np.int64)
    first = tr.groupby(C.TRACK_ID)[C.FRAME].min()
    last = tr.groupby(C.TRACK_ID)[C.FRAME].max()
    par = tr.drop_duplicates(C.TRACK_ID).set_index(C.TRACK_ID)[C.PARENT_TRACK_ID]
    # daughters of mothers that divide: the mother's presence continues through them
    is_daughter = (par > 0) & par.isin(last.index)
    dau = par[is_daughter]
    dau = dau[first.loc[dau.index].to_numpy() == last.loc[dau.to_numpy()].to_numpy() + 1]
    top = int(tr[C.TRACK_ID].max()) + 1
    rep = np.zeros(top, np.int64)  # daughter -> mother
    rep[dau.index.to_numpy()] = dau.to_numpy()
    mother_last = np.zeros(top, np.int64)
    mother_last[dau.index.to_numpy()] = last.loc[dau.to_numpy()].to_numpy()

    # presence: native rows, plus mother rows carried by daughters for k frames
    f = tr[C.FRAME].to_numpy()
    tid = tr[C.TRACK_ID].to_numpy()
    carried = (rep[tid] > 0) & (f <= mother_last[tid] + k)
    pres = pd.DataFrame({C.FRAME: np.concatenate([f, f[carried]]),
                         C.TRACK_ID: np.concatenate([tid, rep[tid[carried]]]),
                         "native": np.concatenate([np.ones(f.size, bool),
                                                   np.zeros(int(carried.sum()), bool)])})
    pres = pres.sort_values("native", ascending=False).drop_duplicates([C.FRAME, C.TRACK_ID])

    pf = pairs[C.FRAME].to_numpy(np.int64)
    pa = pairs["track_a"].to_numpy(np.int64)
    pb = pairs["track_b"].to_numpy(np.int64)
    lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
    ever = np.unique(lo * top + hi)
    # states, with daughters mapped onto their mother (within k frames of the division)
    ma = np.where((rep[lo] > 0) & (pf <= mother_last[lo] + k), rep[lo], lo)
    mb = np.where((rep[hi] > 0) & (pf <= mother_last[hi] + k), rep[hi], hi)
    st_frames, st_codes = [pf], [lo * top + hi]
    for x, y in ((ma, hi), (lo, mb), (ma, mb)):
        ok = x != y
        st_frames.append(pf[ok])
        st_codes.append(np.minimum(x, y)[ok] * top + np.maximum(x, y)[ok])
    state_keys = np.unique(np.concatenate(st_frames) * (top * top) + np.concatenate(st_codes))

    # series: every ever-pair at every frame where both cells are present
    ev = pd.DataFrame({"a": ever // top, "b": ever % top, "code": ever})
    pr = pres.rename(columns={C.TRACK_ID: "a", "native": "na"})
    s = ev.merge(pr, on="a")
    s = s.merge(pres.rename(columns={C.TRACK_ID: "b", "native": "nb"}), on=["b", C.FRAME])
    s = s.sort_values(["code", C.FRAME], kind="stable").reset_index(drop=True)
    code = s["code"].to_numpy()
    frame = s[C.FRAME].to_numpy()
    native = (s["na"] & s["nb"]).to_numpy()
    key = frame * (top * top) + code
    pos = np.searchsorted(state_keys, key)
    state = (pos < state_keys.size) & (state_keys[np.minimum(pos, state_keys.size - 1)] == key)
    # runs of equal state within a pair
    new_run = np.ones(code.size, bool)
    new_run[1:] = (code[1:] != code[:-1]) | (state[1:] != state[:-1])
    first_of_pair = np.ones(code.size, bool)
    first_of_pair[1:] = code[1:] != code[:-1]
    run_id = np.cumsum(new_run) - 1
    starts = np.flatnonzero(new_run)
    length = np.bincount(run_id)
    run_code, run_state, run_frame = code[starts], state[starts], frame[starts]
    run_first = first_of_pair[starts]
    # a transition into a run is countable when both cells exist natively on both sides
    ok_tr = np.zeros(starts.size, bool)
    s1 = starts[starts > 0]
    ok_tr[starts > 0] = (native[s1] & native[s1 - 1] & (frame[s1] == frame[s1 - 1] + 1)
                         & (code[s1] == code[s1 - 1]))
    confirmed = run_first | (length >= k)
    idx = np.flatnonzero(confirmed)
    c_code, c_state, c_frame, c_ok = run_code[idx], run_state[idx], run_frame[idx], ok_tr[idx]
    change = np.zeros(idx.size, bool)
    change[1:] = (c_code[1:] == c_code[:-1]) & (c_state[1:] != c_state[:-1])
    evt = change & c_ok
    if not evt.any():
        return empty
    out = pd.DataFrame({C.FRAME: c_frame[evt].astype(np.int64),
                        "track_a": (c_code[evt] // top).astype(np.int64),
                        "track_b": (c_code[evt] % top).astype(np.int64),
                        "kind": np.where(c_state[evt], "gained", "lost").astype(object)})
    return out.sort_values([C.FRAME, "track_a", "track_b"], ignore_index=True)


# --------------------------------------------------------------------------- one entry point


def track_labels_to_dir(
    label_frames: Iterable,
    outdir: str | os.PathLike,
    *,
    n_frames: int | None = None,
    frame_interval: float | None = None,
    lookback: int = 1,
    classes: tuple[int, int] | None = None,
    figures: bool = True,
    parquet: bool = False,
    **track_options,
) -> TrackingResult:
    """Track a label time-lapse and write every time-lapse output into ``outdir``.

    This is the single public entry point of the time-lapse stage (``segtopo track`` and
    ``segtopo run`` call it). Frames are streamed: each relabelled frame is written as a
    CTC mask as soon as it is final.

    Parameters
    ----------
    label_frames : iterable of (M, N) ndarray of int
        Label images in time order (a (T, M, N) array or a generator).
    outdir : str or Path
        Output folder (created).
    n_frames : int, optional
        Number of frames, when known, to size the mask file numbers (``mask000.tif`` for
        up to 1000 frames, ``mask0000.tif`` beyond).
    frame_interval : float, optional
        Seconds per frame; adds per-hour rates to ``sigma.csv``.
    lookback : int
        Frames back from a division at which the mother's class is taken (sigma_n).
    classes : (int, int), optional
        Polygon classes of the sigma / a_n tables (default 4..9 widened to those observed).
    figures : bool
        Write ``sigma.png`` and ``a_n.png``.
    parquet : bool
        Also write ``tracks.parquet`` and ``divisions.parquet`` (needs pyarrow).
    **track_options
        Options of :func:`track` (``background``, ``min_contact``, ``persistence``, ...).

    Returns
    -------
    TrackingResult

    Notes
    -----
    Files written: ``maskTTT.tif`` (uint16 label images whose values are the CTC labels =
    track ids), ``res_track.txt`` (CTC ``L B E P``), ``tracks.csv``, ``divisions.csv``,
    ``t1.csv``, ``sigma.csv``, ``sigma_fit.json`` (NaN written as null), ``a_n.csv``,
    ``drift.csv`` and, with ``figures``, ``sigma.png`` and ``a_n.png``.
    """
    from segtopo import lineage

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    width = max(3, len(str(int(n_frames) - 1))) if n_frames else 3
    written: list[Path] = []

    def on_frame(t, relabelled):
        written.append(lineage.write_ctc_frame(outdir, t, relabelled, digits=width))

    track_options.setdefault("frame_ids", "ctc")
    if track_options["frame_ids"] != "ctc":
        raise InputError("track_labels_to_dir writes CTC masks: frame_ids must be 'ctc'")
    result = track(label_frames, on_frame=on_frame, **track_options)
    if len(str(len(written) - 1)) > width:  # more frames than the file numbers allowed for
        wider = len(str(len(written) - 1))
        for t, p in enumerate(written):
            os.replace(p, outdir / f"mask{t:0{wider}d}.tif")
    lineage.write_ctc_tracks(outdir / "res_track.txt", lineage.ctc_table(result.tracks))
    _write_timelapse_tables(outdir, result, frame_interval=frame_interval, lookback=lookback,
                            classes=classes, figures=figures, parquet=parquet)
    return result


def _write_timelapse_tables(outdir: Path, result: TrackingResult, *, frame_interval, lookback,
                            classes, figures, parquet) -> None:
    """Write the tables (and figures) of a time-lapse result into ``outdir``."""
    from segtopo import lineage, stats
    from segtopo._atomic import write_csv, write_json

    lineage.write_table(outdir / "tracks.csv", result.tracks)
    lineage.write_table(outdir / "divisions.csv", result.divisions)
    if parquet:
        lineage.write_table(outdir / "tracks.parquet", result.tracks)
        lineage.write_table(outdir / "divisions.parquet", result.divisions)
    write_csv(outdir / "t1.csv", result.t1)
    write_csv(outdir / "drift.csv", result.drift)
    sigma = stats.sigma_table(result.tracks, result.divisions, classes=classes,
                              lookback=lookback, frame_interval=frame_interval)
    fit = stats.fit_sigma(sigma)
    write_csv(outdir / "sigma.csv", sigma)
    write_json(outdir / "sigma_fit.json", _json_safe(fit))
    a_n = stats.a_n_table(result.tracks, result.t1, classes=classes)
    write_csv(outdir / "a_n.csv", a_n)
    if figures:
        from segtopo._atomic import save_figure
        from segtopo.figures import tracking as tfig

        save_figure(outdir / "sigma.png", tfig.plot_sigma(sigma, fit))
        save_figure(outdir / "a_n.png", tfig.plot_a_n(a_n))


def lineage_to_dir(
    folder: str | os.PathLike,
    outdir: str | os.PathLike,
    *,
    frame_interval: float | None = None,
    lookback: int = 1,
    classes: tuple[int, int] | None = None,
    figures: bool = True,
    parquet: bool = False,
    background: int = 0,
    min_contact: int = 1,
    persistence: int = 2,
) -> TrackingResult:
    """Write the time-lapse outputs of a given Cell Tracking Challenge lineage.

    The counterpart of :func:`track_labels_to_dir` for tracks that exist already (CTC
    ground truth, or another tracker's result): the lineage is taken as it is (read and
    validated by :func:`segtopo.lineage.read_ctc`), nothing is re-tracked. Divisions come
    from its parent links, T1 transitions from the neighbour pairs of its masks
    (:func:`find_t1`), and the same files are written: ``maskTTT.tif`` (the masks, as
    given), ``res_track.txt`` (the lineage), ``tracks.csv``, ``divisions.csv``, ``t1.csv``,
    ``drift.csv`` (no drift is estimated: counts only), ``sigma.csv``, ``sigma_fit.json``,
    ``a_n.csv`` and, with ``figures``, ``sigma.png`` and ``a_n.png``.

    Parameters
    ----------
    folder : str or Path
        A CTC result (``res_track.txt`` + ``maskTTT.tif``) or ground-truth folder
        (``man_track.txt`` + ``man_trackTTT.tif``, or its ``TRA`` subfolder).
    outdir : str or Path
        Output folder (created).
    frame_interval, lookback, classes, figures, parquet
        As in :func:`track_labels_to_dir`.
    background, min_contact
        Neighbour rule of :func:`segtopo.topology.cell_table`.
    persistence : int
        Frames a neighbour change must hold to count as a T1 (:func:`find_t1`).

    Returns
    -------
    TrackingResult
        ``divisions`` has the columns of :func:`segtopo.lineage.read_ctc` (no
        ``mother_area``, ``mother_is_border`` or ``coverage``: no overlap was measured).
    """
    import shutil

    from segtopo import lineage
    from segtopo._atomic import atomic_path

    lin, label_pairs = lineage._read_lineage(folder, background=background,
                                             min_contact=min_contact)
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    width = max(3, len(str(len(lin.files) - 1)))
    tracks = lin.tracks
    pair_tables = []
    by_frame = dict(tuple(tracks.groupby(C.FRAME)))
    for t, (path, pr) in enumerate(zip(lin.files, label_pairs, strict=True)):
        with atomic_path(outdir / f"mask{t:0{width}d}.tif") as tmp:
            shutil.copyfile(path, tmp)
        rows = by_frame.get(t, tracks.iloc[:0])
        lut = dict(zip(rows[C.LABEL].tolist(), rows[C.TRACK_ID].tolist(), strict=True))
        ta = np.array([lut[v] for v in pr[C.LABEL_A].tolist()], dtype=np.int64)
        tb = np.array([lut[v] for v in pr[C.LABEL_B].tolist()], dtype=np.int64)
        pair_tables.append(pd.DataFrame({C.FRAME: np.full(ta.size, t, np.int64),
                                         "track_a": np.minimum(ta, tb),
                                         "track_b": np.maximum(ta, tb),
                                         C.CONTACT: pr[C.CONTACT].to_numpy(np.int64)}))
    pairs = pd.concat(pair_tables, ignore_index=True).sort_values(
        [C.FRAME, "track_a", "track_b"], kind="stable").reset_index(drop=True)
    t1 = find_t1(tracks, pairs, persistence=persistence)
    groups = {int(t): set(g.tolist()) for t, g in tracks.groupby(C.FRAME)[C.TRACK_ID]}
    ids = [groups.get(t, set()) for t in range(len(lin.files))]
    n_div = lin.divisions[C.FRAME].value_counts()
    frames = list(range(1, len(lin.files)))
    drift = pd.DataFrame({  # the same columns as track()'s: counts per frame interval
        C.FRAME: np.array(frames, dtype=np.int64),
        "dy": np.full(len(frames), np.nan), "dx": np.full(len(frames), np.nan),
        "links": np.array([len(ids[t] & ids[t - 1]) for t in frames], dtype=np.int64),
        "new": np.array([len(ids[t] - ids[t - 1]) for t in frames], dtype=np.int64),
        "ended": np.array([len(ids[t - 1] - ids[t]) for t in frames], dtype=np.int64),
        "gaps_closed": np.zeros(len(frames), np.int64),
        "divisions": np.array([int(n_div.get(t, 0)) for t in frames], dtype=np.int64),
    })
    result = TrackingResult(tracks, lin.divisions, t1, pairs, drift)
    lineage.write_ctc_tracks(outdir / "res_track.txt", lin.track_table)
    _write_timelapse_tables(outdir, result, frame_interval=frame_interval, lookback=lookback,
                            classes=classes, figures=figures, parquet=parquet)
    return result


def _json_safe(obj):
    """Replace NaN / inf by None and numpy scalars by Python ones, recursively."""
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj
