"""Junctions that fade for one frame, membranes seen for one frame (the temporal layer).

A junction whose signal fades for one frame (real junctions flicker) makes the single-frame
segmentation merge two cells in that frame only; the tracker then reads the merge and the
separation in the next frame as a division. A membrane that shows inside a cell for one
frame (noise, a fold) does the reverse. With the previous frame (already final) and the
next one (segmented on its own), both moved by the drift of the tissue, each frame is
mended where the two frames around it agree against it:

* *a faded junction is kept*: a cell that holds most of two (or more) cells of the next
  frame is split again by a marker watershed of its ridge map when it also holds two (or
  more) cells of the previous frame (seeded by their cores), or when its ridge map shows a
  membrane where the next frame parts it (seeded by the next cells' cores): a weak
  junction the single frame read as none;
* *a one-frame membrane is dropped*: two touching cells that both lie mostly in one cell of
  the previous frame and in one cell of the next frame are merged, unless the membrane
  between them is as bright on the ridge map as a junction. A division looks like that
  when its new junction fades in the next frame (the daughters are one cell there): the
  image, not the frames around, says the daughters are two.

Imports: ``segtopo.segment.watershed`` and ``.mitosis`` (what a rounded cell is); never
``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from segtopo.segment.mitosis import _MITOTIC_AREA, _ROUND, _circularity, _pad_box
from segtopo.segment.watershed import _add_lines, _cores

_HELD = 0.6  # a cell of a frame around lies in a cell of this frame for >= this share
_COVER = 0.7  # the cells around held by one cell cover >= this share of it
_MIN_SHARE = 0.2  # ... each at least this share of it
_RIDGE_SEEN = 0.45  # a boundary with this much of the membranes' ridge (over the interior)
# pieces of a grown mother (>= _GROWN x the median area in the previous frame) parted by a
# membrane this bright on the ridge map are daughters, not a one-frame membrane
_KEEP_SEEN = 0.6
_GROWN = 1.5
# a cell the next frame parts that the previous frame covers with two or more cells (each
# >= _MIN_SHARE of it, together >= _COVER), one of them an ordinary cell (< _GROWN x the
# median area) lying >= _NB_INSIDE in it: a daughter merged with a neighbour in her first
# frame (her mother lay only partly in the cell, her sister holding the rest)
_NB_INSIDE = 0.8


def _median_cell(area: np.ndarray) -> float:
    """Median area of the cells (label >= 1, non-empty) of a ``bincount`` of labels."""
    return float(np.median(area[1:][area[1:] > 0]))


class _Overlap:
    """Pixel counts of every (cell of ``lab``, cell of ``other``) overlap, and the areas.

    ``c``, ``o``, ``n``: the overlapping pairs and their shared pixels; ``area_c`` and
    ``area_o`` (index = label) the areas of the cells of ``lab`` and of the part of each
    cell of ``other`` in view. One bincount over the pixels.
    """

    def __init__(self, lab: np.ndarray, other: np.ndarray):
        top_c, top_o = int(lab.max(initial=0)) + 1, int(other.max(initial=0)) + 1
        both = (lab > 0) & (other > 0)
        counts = np.bincount(lab[both].astype(np.int64) * top_o + other[both],
                             minlength=top_c * top_o)
        codes = np.flatnonzero(counts)
        self.c, self.o, self.n = codes // top_o, codes % top_o, counts[codes]
        self.area_c = np.bincount(lab.ravel(), minlength=top_c)
        self.area_o = np.bincount(other.ravel(), minlength=top_o)

    def held(self, within: float = _HELD) -> dict:
        """Per cell of ``lab``: the cells of ``other`` lying mostly in it, when they fill it.

        ``{cell: sorted array of other cells}`` for the cells that hold two or more cells
        of ``other`` (each >= ``within`` of its part in view inside the cell, and >=
        ``_MIN_SHARE`` of the cell) covering together >= ``_COVER`` of it.
        """
        c, o, n = self.c, self.o, self.n
        inside = n >= within * self.area_o[o]
        cover = np.bincount(c[inside], weights=n[inside], minlength=self.area_c.size)
        ok = inside & (n >= _MIN_SHARE * self.area_c[c])
        c, o, n = c[ok], o[ok], n[ok]
        count = np.bincount(c, minlength=self.area_c.size)
        good = (count >= 2) & (cover >= _COVER * np.maximum(self.area_c, 1))
        sel = good[c]
        out = {}
        for cell, other in zip(c[sel].tolist(), o[sel].tolist(), strict=True):
            out.setdefault(cell, []).append(other)
        return {k: np.sort(np.asarray(v, np.int64)) for k, v in out.items()}

    def home(self) -> np.ndarray:
        """Per cell of ``lab`` (index = label): the cell of ``other`` holding >= ``_HELD`` of it.

        0 when none does.
        """
        c, o, n = self.c, self.o, self.n
        h = np.zeros(self.area_c.size, np.int64)
        keep = n >= _HELD * self.area_c[c]  # at most one cell of other holds more than half
        h[c[keep]] = o[keep]
        return h


def _mend(lab: np.ndarray, before: np.ndarray, after: np.ndarray, ridge):
    """``lab`` mended by the frames around it: one-frame membranes dropped, faded ones split.

    ``before`` / ``after``: the labels of the previous / next frame moved onto
    ``lab``; ``ridge`` the ``(ridge map, core radius, lines)`` of ``lab``'s segmentation.
    Returns the labels (``lab`` itself when nothing changed), the numbers of merges and of
    splits.
    """
    ob, oa = _Overlap(lab, before), _Overlap(lab, after)
    lab, merged = _merge_flashes(lab, ob, oa, ridge)
    if merged:
        ob, oa = _Overlap(lab, before), _Overlap(lab, after)
    lab, split = _split_faded(lab, before, after, ob, oa, ridge)
    return lab, merged, split


def _ridge_levels(lab: np.ndarray, g: np.ndarray, r: int):
    """Median ridge value on the cells' boundaries and inside their cores."""
    edge = np.zeros(lab.shape, bool)
    dx = lab[:, 1:] != lab[:, :-1]
    dy = lab[1:, :] != lab[:-1, :]
    edge[:, 1:] |= dx
    edge[1:, :] |= dy
    inner = _cores(lab, max(1, r)) > 0
    if not edge.any() or not inner.any():
        return np.inf, np.inf
    return float(np.median(g[edge])), float(np.median(g[inner]))


def _split_faded(lab, before, after, ob, oa, ridge):
    """Split the cells of ``lab`` that the frames around see as two (or more) cells.

    ``before`` / ``after``: the previous / next frame's labels moved onto ``lab``, ``ob``
    / ``oa`` their :class:`_Overlap` with it. A cell is split when it holds two or more
    cells of the next frame and

    * of the previous frame too (seeded by the previous cells' cores), or
    * the previous frame covers it with two or more cells, each >= ``_MIN_SHARE`` of it,
      one an ordinary cell lying >= ``_NB_INSIDE`` in it (:func:`_daughter_and_neighbour`:
      a daughter merged with a neighbour in her first frame; seeded by the next cells'
      cores), or
    * its image shows a ridge along the boundary the next frame draws through it: the
      ridge map there (its 3 x 3 maximum, for a boundary a pixel off) averages >=
      ``_RIDGE_SEEN`` of the way from the cells' interior to their membranes (seeded by
      the next cells' cores). A dividing mother shows no membrane where its daughters
      will part.

    Returns the labels (a copy when a cell was split) and the number of cells split.
    """
    from skimage.segmentation import watershed

    next_held = oa.held()
    if not next_held:
        return lab, 0
    prev_held = {c: v for c, v in ob.held().items() if c in next_held}
    loose = _daughter_and_neighbour(ob, set(next_held) - set(prev_held))
    g, r, lines = ridge
    membrane, inside = _ridge_levels(lab, g, r)
    boxes = ndi.find_objects(lab)
    out = lab.copy()
    top = int(lab.max())
    n_split = 0
    # a rounded cell (enlarged and round, as a mitotic mother is) is never split: the
    # frames around part it because it divides, or because it grew out of two pieces
    cand = np.array(sorted(next_held), np.int64)  # prev_held is a part of it
    if cand.size:
        area = ob.area_c
        big = cand[area[cand] >= _MITOTIC_AREA * _median_cell(area)]
        if big.size:
            rounded = set(big[_circularity(lab, big) >= _ROUND].tolist())
            cand = np.array([c for c in cand.tolist() if c not in rounded], np.int64)
    for c in cand.tolist():
        sl = _pad_box(boxes[c - 1], 1, lab.shape)
        cm = lab[sl] == c
        if c in prev_held:
            held, source = prev_held[c], before[sl]
        else:
            held, source = next_held[c], after[sl]
            if c not in loose and not _parts_on_ridge(cm, source, held, g[sl], membrane,
                                                      inside):
                continue
        cores = _cores(np.where(np.isin(source, held), source, 0), max(1, r))
        markers = np.where(cm, np.searchsorted(held, cores) + 1, 0) * np.isin(cores, held)
        if len(np.unique(markers[markers > 0])) < 2:
            continue
        parts = watershed(g[sl], markers, mask=cm)
        w = out[sl]
        ids = np.unique(parts[parts > 0])
        for k, part in enumerate(ids[1:].tolist()):  # the first part keeps the label
            w[parts == part] = top + 1 + k
        top += len(ids) - 1
        if lines:
            mine = np.where(cm, w, 0)
            w[cm & (_add_lines(mine) == 0)] = 0
        n_split += 1
    return (out, n_split) if n_split else (lab, 0)


def _parts_on_ridge(cm, source, held, g, membrane, inside) -> bool:
    """Whether the boundary between the cells ``held`` of ``source`` in ``cm`` is on a ridge.

    Its 3 x 3 maximum on the ridge map ``g`` averages >= ``_RIDGE_SEEN`` of the way from
    the cells' interior to their membranes.
    """
    part_of = np.where(cm & np.isin(source, held), source, 0)
    cut = np.zeros(cm.shape, bool)  # the next frame's boundary inside the cell
    cut[:, 1:] |= ((part_of[:, 1:] != part_of[:, :-1]) & (part_of[:, 1:] > 0)
                   & (part_of[:, :-1] > 0))
    cut[1:, :] |= ((part_of[1:, :] != part_of[:-1, :]) & (part_of[1:, :] > 0)
                   & (part_of[:-1, :] > 0))
    if not cut.any() or not np.isfinite(membrane) or membrane <= inside:
        return False
    seen = ndi.maximum_filter(g, size=3)[cut].mean()
    return (seen - inside) / (membrane - inside) >= _RIDGE_SEEN


def _daughter_and_neighbour(ob: _Overlap, cells) -> set:
    """The ``cells`` of this frame that hold a daughter and a neighbour (previous frame).

    ``ob``: the :class:`_Overlap` with the previous frame. The previous frame covers the
    cell with two or more cells (each >= ``_MIN_SHARE`` of it, together >= ``_COVER``,
    not necessarily inside it), one of them an ordinary cell (< ``_GROWN`` x the median
    area) lying >= ``_NB_INSIDE`` in it: the neighbour, wholly taken in, beside a part of
    the mother, whose other part went to the sister. (A rounding mother that grew over
    her neighbours holds most of her own previous self, which is not ordinary-sized.)
    """
    cover = {c for c in ob.held(0.0) if c in cells}
    if not cover:
        return set()
    area_b = ob.area_o
    ordinary = area_b < _GROWN * _median_cell(area_b)
    whole = np.zeros(ob.area_c.size, bool)
    whole[ob.c[(ob.n >= _NB_INSIDE * area_b[ob.o]) & ordinary[ob.o]
               & (ob.n >= _MIN_SHARE * ob.area_c[ob.c])]] = True
    return {c for c in cover if whole[c]}


def _merge_flashes(lab, ob, oa, ridge):
    """Merge the cells of ``lab`` that lie in one cell of the previous and of the next frame.

    ``ob`` / ``oa``: the :class:`_Overlap` of ``lab`` with the previous / next frame,
    ``ridge`` the ``(ridge map, core radius, lines)`` of ``lab``'s segmentation. The
    pieces (two or more) of one cell of both frames around are made one cell again, with
    the 1-pixel line between them (if any), unless the ridge map shows a membrane between
    them (:func:`_keep_seen`). Returns the labels (a copy when cells were
    merged) and the number of cells merged away.
    """
    hb, ha = ob.home(), oa.home()
    both = np.flatnonzero((hb > 0) & (ha > 0))
    if both.size < 2:
        return lab, 0
    key = hb[both] * (int(ha.max()) + 1) + ha[both]
    keys, first, count = np.unique(key, return_index=True, return_counts=True)
    if not (count >= 2).any():
        return lab, 0
    idx = np.searchsorted(keys, key)
    multi = count[idx] >= 2
    to = np.arange(hb.size)
    to[both[multi]] = both[first[idx]][multi]  # every piece -> the first of its group
    # pieces of a mother that had grown (a division under way) may part along a membrane
    area_b = ob.area_o
    grown = area_b[hb] >= _GROWN * _median_cell(area_b)
    to = _keep_seen(lab, to, ridge, grown & (hb > 0))
    merged = np.flatnonzero(to != np.arange(hb.size))
    if not merged.size:
        return lab, 0
    out = to[lab].astype(lab.dtype)
    if (lab == 0).any():  # a 1-pixel line between two pieces now one cell joins it
        line, cell = _line_between(lab, to)
        part = line & np.isin(cell, to[merged])
        out[part] = cell[part]
    return out, int(merged.size)


def _line_between(lab, to):
    """The 1-pixel lines (label 0) between pieces that ``to`` makes one cell, and that cell.

    ``to`` maps every label to its cell. Returns a mask of the line pixels whose
    4-neighbours are two or more pieces of one cell, and per pixel the cell.
    """
    pad = np.pad(lab, 1)
    nb = np.stack([pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]])
    big = np.iinfo(nb.dtype).max
    mapped = to[nb]
    lo = np.where(nb > 0, mapped, big).min(axis=0)
    hi = mapped.max(axis=0)
    parted = np.where(nb > 0, nb, big).min(axis=0) != nb.max(axis=0)
    return (lab == 0) & (hi > 0) & (lo == hi) & parted, hi


def _keep_seen(lab, to, ridge, dividing):
    """``to`` without the merges of a dividing mother's pieces parted by a bright membrane.

    ``to`` maps every label to the first piece of its group; ``dividing`` (index = label)
    marks the pieces whose cell of the previous frame had grown (>= ``_GROWN`` x the median
    area: a division under way). The boundary pixels between pieces of one group (direct
    contacts, or 1-pixel lines between them) are read on the ridge map (its 3 x 3 maximum);
    a group of a dividing mother whose boundary averages >= ``_KEEP_SEEN`` of the way from
    the cells' interior to their membranes is left apart: a membrane as bright as a
    junction where a division is expected is the new junction, even when the next frame
    loses it (it fades, as junctions do). An ordinary cell's one-frame membrane is merged
    however bright it is.
    """
    if not dividing[to[to != np.arange(to.size)]].any():  # no group is a dividing mother's
        return to
    g, r, _ = ridge
    membrane, inside = _ridge_levels(lab, g, r)
    if not np.isfinite(membrane) or membrane <= inside:
        return to
    gm = ndi.maximum_filter(g, size=3)
    grp, val = [], []
    for a, b, pa in ((lab[:, 1:], lab[:, :-1], gm[:, 1:]), (lab[1:, :], lab[:-1, :], gm[1:, :])):
        ta, tb = to[a], to[b]
        hit = (a != b) & (a > 0) & (b > 0) & (ta == tb)  # two pieces of one group
        grp.append(ta[hit])
        val.append(pa[hit])
    if (lab == 0).any():  # 1-pixel lines between pieces
        line, cell = _line_between(lab, to)
        grp.append(cell[line])
        val.append(gm[line])
    grp, val = np.concatenate(grp), np.concatenate(val)
    if not grp.size:
        return to
    n = np.bincount(grp, minlength=to.size)
    mean = np.bincount(grp, weights=val, minlength=to.size) / np.maximum(n, 1)
    seen = (n > 0) & ((mean - inside) / (membrane - inside) >= _KEEP_SEEN)
    seen &= dividing
    if not seen.any():
        return to
    out = to.copy()
    apart = seen[to]
    out[apart] = np.flatnonzero(apart)
    return out
