"""Daughters of rounded (mitotic) cells in time-lapses.

The tracker of the cells in mitosis that :func:`segtopo.segment.segment_stack` uses to
split daughters merged with a neighbour back.

Imports: the ground floor (``segtopo._drift``) and ``segtopo.segment.watershed``;
never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from segtopo.segment.watershed import _add_lines, _cores

_MITOTIC_AREA = 2.0  # a cell in mitosis is enlarged: area >= this x the median cell area
_ROUND = 0.8  # ... and round: 4 pi A / P^2 >= this (square 0.79, two cells ~0.5)
_DAUGHTER = (0.3, 0.7)  # a daughter holds this fraction of its mother's area
_CONTINUES = 0.6  # a cell holding this fraction of a previous cell continues it


def _cell_areas(lab: np.ndarray):
    """Areas (index = label), cells touching the image edge, median area of the others."""
    top = int(lab.max(initial=0))
    area = np.bincount(lab.ravel(), minlength=top + 1)
    edge = np.zeros(top + 1, bool)
    edge[np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])] = True
    inner = (area > 0) & ~edge
    inner[0] = False
    median = float(np.median(area[inner])) if inner.any() else float("inf")
    return area, edge, median


def _circularity(lab: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """``4 pi area / perimeter**2`` of the given cells (skimage's perimeter), one by one."""
    from skimage.measure import regionprops

    sub = np.where(np.isin(lab, cells), lab, 0)
    circ = {r.label: 4 * np.pi * r.area / max(r.perimeter, 1.0) ** 2 for r in regionprops(sub)}
    return np.array([circ.get(int(c), 0.0) for c in cells])


def _shift_labels(lab: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """``lab`` moved by (dy, dx) pixels (array order), 0 where nothing moved in."""
    out = np.zeros_like(lab)
    h, w = lab.shape
    if abs(dy) >= h or abs(dx) >= w:
        return out
    out[max(0, dy) : h + min(0, dy), max(0, dx) : w + min(0, dx)] = lab[
        max(0, -dy) : h + min(0, -dy), max(0, -dx) : w + min(0, -dx)
    ]
    return out


class _MitosisTracker:
    """State of :func:`segment_stack` between frames (one frame of labels).

    The previous frame's labels, areas and median area, its enlarged cells that were seen
    growing into that size (``grew``) and, among them, its cells in mitosis (see the
    Notes of :func:`segment_stack`).
    """

    def __init__(self):
        self.prev = None  # labels of the previous frame
        self.prev_area = None
        self.prev_median = np.inf
        self.grew = np.zeros(0, np.int64)  # labels of the previous frame
        self.mitotic = np.zeros(0, np.int64)  # labels of the previous frame

    def step(self, lab: np.ndarray, ridge, *, split: bool) -> np.ndarray:
        """Labels of the next frame, after the split (when ``split``); updates the state.

        ``ridge`` is the frame's ``(ridge map, core radius, lines)`` from its segmentation.
        """
        prev = self.prev if self.prev is not None and self.prev.shape == lab.shape else None
        sp = None
        divided = np.zeros(0, np.int64)
        if prev is not None and self.mitotic.size:
            sp = self._moved_prev(lab)
            lab, divided = self._split(lab, sp, ridge, split)
        area, edge, median = _cell_areas(lab)
        big = np.flatnonzero(area >= _MITOTIC_AREA * median)
        big = big[big > 0]
        grew_prev, mitotic_prev = self.grew, self.mitotic
        self.grew = self.mitotic = np.zeros(0, np.int64)
        if prev is not None and big.size:
            if sp is None:
                sp = self._moved_prev(lab)
            pred, mutual = _predecessors(lab, sp, big)
            seen = pred > 0
            was_big = self.prev_area[pred] >= _MITOTIC_AREA * self.prev_median
            undivided = seen & ~np.isin(pred, divided)
            # enlarged cells seen growing into that size (a cell always large is not rounding)
            grew = undivided & (~was_big | np.isin(pred, grew_prev))
            # mitosis lasts while the cell's continuation stays enlarged and undivided ...
            inherit = grew & mutual & np.isin(pred, mitotic_prev)
            # ... and starts when a cell that grew is round
            cand = grew & ~inherit & ~edge[big]
            rounded = np.zeros(big.size, bool)
            if cand.any():
                rounded[cand] = _circularity(lab, big[cand]) >= _ROUND
            self.grew, self.mitotic = big[grew], big[inherit | rounded]
        self.prev, self.prev_area, self.prev_median = lab, area, median
        return lab

    def _moved_prev(self, lab):
        """The previous labels moved by the drift of the tissue onto ``lab``."""
        from segtopo._drift import estimate_drift  # drift of the tissue between frames

        dy, dx = estimate_drift(self.prev, lab)
        return _shift_labels(self.prev, int(round(dy)), int(round(dx)))

    def _split(self, lab, sp, ridge, split):
        """Split the merges of daughters with neighbours (when ``split``).

        ``sp`` holds the previous labels moved onto ``lab``. Returns the labels (a copy if
        a cell was split) and the previous cells in mitosis that divided. The work is
        done in the bounding boxes of the few cells in mitosis and of the cells holding a
        piece of them.
        """
        prev = self.prev
        top_p, top = int(prev.max(initial=0)), int(lab.max(initial=0))
        seen = np.bincount(sp.ravel(), minlength=top_p + 1)  # area of each cell in view
        box_p = ndi.find_objects(sp, max_label=top_p)
        out = lab
        box_c = None
        done, divided = set(), []
        g, r, lines = ridge
        for b in self.mitotic.tolist() if split else []:
            if seen[b] == 0:
                continue
            wb = box_p[b - 1]
            share = np.bincount(out[wb][sp[wb] == b], minlength=top + 1)[: top + 1] / seen[b]
            share[0] = 0.0
            for c in np.flatnonzero((share >= _DAUGHTER[0]) & (share <= _DAUGHTER[1])).tolist():
                if c in done:
                    continue
                if box_c is None:
                    box_c = ndi.find_objects(lab)  # a split stays inside its cell's box
                win = _pad_box(box_c[c - 1], r + 1, lab.shape)
                cm = out[win] == c
                held = np.bincount(sp[win][cm], minlength=top_p + 1) / np.maximum(seen, 1)
                held[[0, b]] = 0.0
                a = int(held.argmax())
                if held[a] < _CONTINUES:
                    continue
                piece = _daughter_piece(cm, sp[win], a, b, g[win], r,
                                        (_DAUGHTER[0] * seen[b], _DAUGHTER[1] * seen[b]))
                if piece is None:
                    continue
                if out is lab:
                    out = lab.copy()
                new = int(out.max()) + 1
                w = out[win]
                w[piece] = new
                if lines:  # a 1-pixel membrane line between the two parts
                    both = np.where(np.isin(w, (c, new)), w, 0)
                    w[(_add_lines(both) == 0) & (both > 0)] = 0
                done.add(c)
                divided.append(b)
        return out, np.asarray(divided, np.int64)


def _predecessors(lab: np.ndarray, sp: np.ndarray, cells: np.ndarray):
    """For each of ``cells`` (labels of ``lab``): the previous cell overlapping it most.

    ``sp`` holds the previous labels moved onto ``lab``. Returns the predecessors (0 when
    none overlaps) and whether each cell is in turn the cell of ``lab`` overlapping its
    predecessor most (a mutual best match: the predecessor continues as that cell).
    Vectorised over the pixels of ``cells`` and of their predecessors.
    """
    top_p = int(sp.max(initial=0))
    pred = np.zeros(cells.size, np.int64)
    sel = np.isin(lab, cells) & (sp > 0)
    if not sel.any():
        return pred, np.zeros(cells.size, bool)

    def best(keys, vals, n_vals):
        # the most frequent value per key: (keys, values) sorted by key, count descending
        u, n = np.unique(keys.astype(np.int64) * (n_vals + 1) + vals, return_counts=True)
        k, v = u // (n_vals + 1), u % (n_vals + 1)
        order = np.lexsort((-n, k))
        k, v = k[order], v[order]
        first = np.ones(k.size, bool)
        first[1:] = k[1:] != k[:-1]
        return k[first], v[first]

    k, p = best(lab[sel], sp[sel], top_p)
    pred[np.searchsorted(cells, k)] = p
    # the cell of lab holding most of each predecessor
    back = np.isin(sp, p) & (lab > 0)
    bp, bk = best(sp[back], lab[back], int(lab.max(initial=0)))
    holder = np.zeros(top_p + 1, np.int64)
    holder[bp] = bk
    return pred, (pred > 0) & (holder[pred] == cells)


def _pad_box(box, pad: int, shape) -> tuple[slice, slice]:
    """The slices ``box`` widened by ``pad`` pixels on every side, clipped to ``shape``."""
    return tuple(slice(max(0, sl.start - pad), min(n, sl.stop + pad))
                 for sl, n in zip(box, shape, strict=True))


def _daughter_piece(cm, sp, a, b, g, r, piece_range):
    """The part of cell ``cm`` (a mask) that belongs to the previous cell ``b``, not ``a``.

    ``sp`` holds the previous labels moved onto the current frame (same window as
    ``cm``). The cores (``r`` px erosion) of ``a`` and ``b`` inside the cell seed a
    watershed of the ridge map ``g`` restricted to the cell. Returns ``b``'s part (a
    mask), or None when a core is missing or the part is not within ``piece_range``
    (pixels).
    """
    from skimage.segmentation import watershed

    cores = _cores(sp, r)
    markers = np.where(cm & (cores == a), 1, 0) + np.where(cm & (cores == b), 2, 0)
    if not ((markers == 1).any() and (markers == 2).any()):
        return None
    piece = watershed(g, markers, mask=cm) == 2
    if not piece_range[0] <= int(piece.sum()) <= piece_range[1]:
        return None
    return piece
