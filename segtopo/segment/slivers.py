"""Edge slivers (step 6 of :mod:`segtopo.segment`): cells mostly outside the field of view.

A strip between a membrane and the image edge gets a label of its own when the image
shows a membrane there.

Imports: ``segtopo.segment._shared`` and ``.watershed``; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from segtopo.segment._shared import _contact_pairs, _n_pieces, _pieces
from segtopo.segment.watershed import _cores

_SLIVER_DEPTH_REL = 4  # edge slivers up to diameter / _SLIVER_DEPTH_REL px deep are looked for
_SLIVER_RIDGE = 0.5  # ... behind a membrane ridge of >= this x the image's median membrane ridge
_SLIVER_DIP = 0.15  # ... which the edge pixel lies below by >= this x the median ridge
_INNER_TOUCH_REL = 1 / 3  # a cell meeting the image edge along <= diameter / 3 px is interior


def _split_needed_slivers(lab: np.ndarray, g: np.ndarray, diameter: float, keep=None):
    """:func:`_split_edge_slivers`, keeping only the slivers that an interior cell touches.

    A sliver tells the neighbour count of the cells it touches. When they are all cut by
    the image edge (left out of every count), the sliver changes no count that is kept,
    and a 2-5 px strip shows too little to tell a cell from the blur beyond a membrane
    (the embryo's annotator draws such strips as outside). A sliver is kept when one of
    the cells it touches (the cell it was cut from included: the split may have freed it
    from the edge) meets the image edge along at most ``_INNER_TOUCH_REL x diameter`` px
    (at least 2): a cell of the interior that only reaches the edge at a corner, whose
    count needs it. Dropped slivers go back to the cell they were cut from.
    """
    out = _split_edge_slivers(lab, g, diameter, keep)
    top = int(lab.max(initial=0))
    n = int(out.max(initial=0))
    if n <= top:
        return out
    rim = np.concatenate([out[0], out[-1], out[:, 0], out[:, -1]])
    inner = np.bincount(rim, minlength=n + 1) <= max(2.0, _INNER_TOUCH_REL * diameter)
    inner[0] = False
    # slivers lie in the strips along the edges: their contacts are found there
    d = 2 * max(2, int(round(diameter / _SLIVER_DEPTH_REL))) + 2
    strips = [_contact_pairs(s)[:2] for s in (out[:d], out[-d:], out[:, :d], out[:, -d:])]
    la = np.concatenate([p[0] for p in strips])
    lb = np.concatenate([p[1] for p in strips])
    needed = np.zeros(n + 1, bool)
    for a, b in ((la, lb), (lb, la)):
        needed[a[(a > top) & inner[b]]] = True
    drop = (out > top) & ~needed[out]
    if not drop.any():
        return out
    res = np.where(drop, lab, out)
    # the kept slivers numbered on after the existing labels again, in their order
    kept = np.flatnonzero(needed[top + 1 :]) + top + 1
    lut = np.arange(n + 1, dtype=out.dtype)
    lut[kept] = top + 1 + np.arange(kept.size, dtype=out.dtype)
    return lut[res]


def _split_edge_slivers(lab: np.ndarray, g: np.ndarray, diameter: float, keep=None):
    """Give their own label to slivers of cells that lie beyond a membrane along the image edge.

    A cell whose centre is outside the field of view shows as a strip a few pixels deep
    between a membrane and the image edge: too thin for a seed of its own, so the watershed
    gives it to the cell on the other side of the membrane, which then reaches the edge
    across a membrane. On each side of the image in turn (a strip ``2 w + 1`` px deep,
    ``w = diameter / _SLIVER_DEPTH_REL``), an edge pixel seeds a sliver where the ridge map
    ``g`` has a ridge within ``w`` px in front of it that the edge pixel lies below; the
    border cells are flooded again in the strip from their cores (``w`` px and more from
    the edge) and from those seeds, and a flooded piece becomes a cell when the boundary
    found between it and its cell is a membrane (mean ridge >= ``_SLIVER_RIDGE`` x the
    strip's median membrane ridge), it is 2 to ``w`` px deep and at least ``w`` px large,
    and it is at most half of what is left of its cell. Labels in ``keep`` (e.g. cells a
    correction touched) are left as they are. New slivers are numbered after the existing
    labels, side by side (top, bottom, left, right) in raster order of the strip.
    """
    w = max(2, int(round(diameter / _SLIVER_DEPTH_REL)))
    depth = 2 * w + 1
    if lab.max(initial=0) == 0 or min(lab.shape) < 2 * depth:
        return lab
    out = lab.copy()
    area = np.bincount(lab.ravel())
    for view in (lambda a: a, lambda a: a[::-1], lambda a: a.T, lambda a: a.T[::-1]):
        strip = view(out)[:depth]
        top = int(out.max())
        new = _slivers_in_strip(np.ascontiguousarray(strip), view(g)[:depth], w, top, area,
                                keep)
        if new is not None:
            strip[...] = new
            area = np.bincount(out.ravel(), minlength=int(out.max()) + 1)
    return out


def _slivers_in_strip(lab, g, w, top, area, keep):
    """:func:`_split_edge_slivers` on one side: ``lab`` / ``g`` are its strip, row 0 the edge.

    Returns the new strip labels (slivers numbered from ``top + 1``), or None if no sliver.
    """
    from skimage.segmentation import watershed

    la, lb, ia, ib = _contact_pairs(lab)
    if len(la) == 0:
        return None
    flat_g = np.ascontiguousarray(g).ravel()
    typical = float(np.median(np.maximum(flat_g[ia], flat_g[ib])))
    if typical <= 0:
        return None
    peak = g[1 : w].max(axis=0)
    seed = (peak >= _SLIVER_RIDGE * typical) & (g[0] <= peak - _SLIVER_DIP * typical)
    seed &= lab[0] > 0
    if keep is not None and len(keep):
        seed &= ~np.isin(lab[0], keep)
    if not seed.any():
        return None
    border = np.zeros(max(top, int(lab.max())) + 1, bool)
    border[lab[0][seed]] = True
    near = border[lab]
    markers = np.where(near & (_cores(lab, 1) > 0), lab, 0)
    markers[:w] = 0
    markers[0][seed] = lab[0][seed] + top
    flood = watershed(g, markers, mask=near)
    # a pixel flooded from another cell's marker goes back to its own cell
    own = np.where(flood > top, flood - top, flood)
    flood = np.where(near & (own == lab), flood, lab)
    # each 4-connected piece flooded from sliver seeds is a candidate (a cell can meet the
    # edge twice), numbered top + 1, top + 2, ... in raster order
    pieces, parent = _pieces(np.where(flood > top, flood, 0))
    n = len(parent) - 1
    if n == 0:
        return None
    parent[1:] -= top
    cand = np.where(pieces > 0, pieces + top, lab)
    pa, pb, qa, qb = _contact_pairs(cand)
    lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
    pair = (hi > top) & (lo == parent[np.clip(hi - top, 0, n)])
    k = hi[pair] - top
    n_contact = np.bincount(k, minlength=n + 1)
    ridge = np.bincount(k, np.maximum(flat_g[qa[pair]], flat_g[qb[pair]]), n + 1)
    ridge = ridge / np.maximum(n_contact, 1)
    rows = np.broadcast_to(np.arange(lab.shape[0])[:, None], lab.shape)
    deep = np.zeros(n + 1)
    deep[1:] = ndi.maximum(rows, pieces, np.arange(1, n + 1))
    size = np.bincount(pieces.ravel(), minlength=n + 1)
    # a sliver: behind a membrane, 2 px to w deep, at least w px, and at most half of what
    # is left of its cell
    ok = (n_contact > 0) & (ridge >= _SLIVER_RIDGE * typical) & (deep >= 1) & (deep < w)
    ok &= (size >= w) & (size * 2 <= area[parent] - size)
    ok[0] = False
    # a cell that its slivers would cut in two (in the strip) keeps them
    before = _n_pieces(lab)
    for _ in range(2):
        if not ok.any():
            return None
        lut = np.concatenate([np.arange(top + 1), np.where(ok[1:], 0, parent[1:])])
        lut[top + 1 :][ok[1:]] = top + np.arange(1, int(ok.sum()) + 1)
        res = lut[cand].astype(np.int32)
        after = _n_pieces(res)
        cut = after[: len(before)] > before
        if not cut.any():
            return res
        ok[1:] &= ~cut[parent[1:]]
    return None
