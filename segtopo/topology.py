"""Region adjacency of cells: neighbour pairs, contact lengths, cell tables.

Two cells are in contact where a pixel of one is 4-adjacent to a pixel of the other
(cells touching directly), or where they face each other across a single membrane pixel
(label 0) along a row or a column (cells separated by a 1-pixel membrane line, as
watershed lines and Tissue Analyzer skeletons draw them). The *contact length* of a pair
is the number of such pixel contacts. Two cells are neighbours when their contact length
reaches ``min_contact``.

Default ``min_contact=1``: measured on a peer tool's wing-disc labels, counting every
4-connected contact reproduces that tool's neighbour counts exactly (interior mean 5.93
sides), while 2 pixels lowers the mean to 5.68 and changes a fifth of the cells; on
synthetic Voronoi tissues it gives the exact polygon class of every interior cell whose
edges are longer than 4 px. Corner touches across a four-cell vertex along a diagonal
are not 4-connected contacts and never count.

Everything is vectorised: one pass of array comparisons over the image, then one
``np.unique`` over the packed label pairs; no Python loop per cell or pixel.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Iterable

import numpy as np
import pandas as pd
from scipy import ndimage as ndi

from segtopo import _columns as C
from segtopo._validate import (
    InputError,
    check_labels,
    check_positive,
    check_same_shape,
    check_vertex_table,
)

__all__ = [
    "neighbor_pairs",
    "vertex_pairs",
    "cell_table",
    "cell_table_stack",
    "neighbor_graph",
    "border_labels",
]


def _prepare(labels, background, source=None):
    labels = check_labels(labels, source=source)
    background = int(background)
    if background < 0:
        raise InputError(f"background label must be >= 0, got {background}")
    return labels, background


def _pack_pairs(a: np.ndarray, b: np.ndarray, top: int):
    """Sorted unique (lo, hi) pairs of a != b, both > 0, with counts."""
    keep = (a != b) & (a > 0) & (b > 0)
    a = a[keep].astype(np.int64)
    b = b[keep].astype(np.int64)
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    codes, counts = np.unique(lo * (top + 1) + hi, return_counts=True)
    return codes // (top + 1), codes % (top + 1), counts


def _contacts(lab: np.ndarray):
    """All pixel contacts (direct 4-adjacency and across one membrane pixel), packed."""
    pieces_a, pieces_b = [], []
    # direct 4-adjacent contacts
    pieces_a += [lab[:, :-1].ravel(), lab[:-1, :].ravel()]
    pieces_b += [lab[:, 1:].ravel(), lab[1:, :].ravel()]
    # across one membrane pixel along a row / a column
    mem_h = lab[:, 1:-1] == 0
    mem_v = lab[1:-1, :] == 0
    pieces_a += [lab[:, :-2][mem_h], lab[:-2, :][mem_v]]
    pieces_b += [lab[:, 2:][mem_h], lab[2:, :][mem_v]]
    return np.concatenate(pieces_a), np.concatenate(pieces_b)


def _compact(labels: np.ndarray):
    """Return labels with values small enough to pack pairs into int64, and the map back."""
    top = int(labels.max(initial=0))
    if top < 2**31:
        return labels, None, top
    uniq, inv = np.unique(labels, return_inverse=True)
    if uniq[0] != 0:  # keep 0 meaning membrane / background
        uniq = np.concatenate([np.zeros(1, uniq.dtype), uniq])
        inv = inv + 1
    return inv.reshape(labels.shape), uniq, len(uniq) - 1


def _contact_centres(lab: np.ndarray, short_codes: np.ndarray, top: int):
    """Mean position of the pixel contacts of each pair in ``short_codes`` (sorted codes).

    The position of a contact is the midpoint of its two pixels (direct contact) or the
    membrane pixel between them. Only contacts of the listed pairs are gathered.
    """
    k = len(short_codes)
    sy, sx, sn = np.zeros(k), np.zeros(k), np.zeros(k)
    kinds = (  # first pixel, second pixel, pixel between (or None), (dy, dx) of the centre
        (lab[:, :-1], lab[:, 1:], None, (0.0, 0.5)),
        (lab[:-1, :], lab[1:, :], None, (0.5, 0.0)),
        (lab[:, :-2], lab[:, 2:], lab[:, 1:-1], (0.0, 1.0)),
        (lab[:-2, :], lab[2:, :], lab[1:-1, :], (1.0, 0.0)),
    )
    for p, q, mid, (dy, dx) in kinds:
        keep = (p != q) & (p > 0) & (q > 0)
        if mid is not None:
            keep &= mid == 0
        at = np.flatnonzero(keep)
        pa, pb = p.ravel()[at].astype(np.int64), q.ravel()[at].astype(np.int64)
        code = np.minimum(pa, pb) * (top + 1) + np.maximum(pa, pb)
        pos = np.clip(np.searchsorted(short_codes, code), 0, k - 1)
        hit = short_codes[pos] == code
        idx, at = pos[hit], at[hit]
        sy += np.bincount(idx, weights=at // p.shape[1] + dy, minlength=k)
        sx += np.bincount(idx, weights=at % p.shape[1] + dx, minlength=k)
        sn += np.bincount(idx, minlength=k)
    sn = np.maximum(sn, 1)
    return sy / sn, sx / sn


def _is_pair(codes: np.ndarray, p: np.ndarray, q: np.ndarray, top: int) -> np.ndarray:
    """Whether each (p, q) is among the sorted packed pair ``codes`` (vectorised)."""
    if codes.size == 0:
        return np.zeros(np.broadcast(p, q).shape, bool)
    key = np.minimum(p, q).astype(np.int64) * (top + 1) + np.maximum(p, q)
    pos = np.clip(np.searchsorted(codes, key), 0, len(codes) - 1)
    return codes[pos] == key


_WINDOW = np.arange(-3, 4)  # offsets (px) around a short contact searched for C and D


def _ambiguous_pairs(lab: np.ndarray, a: np.ndarray, b: np.ndarray, contact: np.ndarray,
                     top: int, bg: int, max_contact: int, resolved=None):
    """The pairs an ambiguous four-cell vertex makes or breaks, from the contact geometry.

    ``a < b`` are the neighbour pairs (compact labels) with their ``contact`` lengths.
    Two layouts of four cells meeting within a pixel or two are ambiguous:

    * A, B touch by at most ``max_contact`` pixel contacts, and exactly two cells C, D
      near that contact touch both: the other resolution separates A and B and joins
      C and D;
    * four cells meet at one point with no pair across it touching there (a 2 x 2 block
      of four labels, or four labels around a cross of membrane pixels): either diagonal
      pair may share the short edge.

    ``resolved`` (optional): a set of ``(a, b, c, d, contact)`` tuples (compact labels,
    ``a < b`` touching, ``c < d``) of vertices of the first kind that the raw image
    resolves as drawn (:func:`vertex_decisions`); those are not ambiguous.

    Returns the packed codes of the pairs lost and of the pairs gained under the other
    resolution (unique, sorted; a pair already in contact is never gained), and how many
    of ``resolved`` matched a vertex of the labels.
    """
    h, w = lab.shape
    codes = np.sort(a.astype(np.int64) * (top + 1) + b)
    lost, gained = [], []
    matched = 0
    short = contact <= max_contact
    if short.any():
        sa, sb = a[short].astype(np.int64), b[short].astype(np.int64)
        scode = sa * (top + 1) + sb
        order = np.argsort(scode)
        sa, sb, scode = sa[order], sb[order], scode[order]
        cy, cx = _contact_centres(lab, scode, top)
        ys = np.clip(np.floor(cy).astype(np.int64)[:, None] + _WINDOW, 0, h - 1)
        xs = np.clip(np.floor(cx).astype(np.int64)[:, None] + _WINDOW, 0, w - 1)
        near = lab[ys[:, :, None], xs[:, None, :]].reshape(len(sa), -1).astype(np.int64)
        aa, bb = sa[:, None], sb[:, None]
        ok = (near > 0) & (near != bg) & (near != aa) & (near != bb)
        ok &= _is_pair(codes, aa, near, top) & _is_pair(codes, bb, near, top)
        near = np.sort(np.where(ok, near, 0), axis=1)
        distinct = (near > 0) & np.concatenate(
            [np.ones((len(sa), 1), bool), near[:, 1:] != near[:, :-1]], axis=1)
        four = distinct.sum(1) == 2
        d = near[four, -1]
        c = np.where(near[four] < d[:, None], near[four], 0).max(1)
        keep = np.ones(len(d), bool)
        if resolved:
            n_ab = contact[short][order][four]
            keep = np.array([(int(p), int(q), int(r), int(t), int(n)) not in resolved
                             for p, q, r, t, n in zip(sa[four], sb[four], c, d, n_ab,
                                                      strict=True)], bool)
            matched = int((~keep).sum())
        lost.append(scode[four][keep])
        gained.append((c * (top + 1) + d)[keep])
    # four cells at one point: a 2 x 2 block of four labels, or a membrane pixel with
    # four labels around it; the pairs among them not in contact may join
    quads = []
    if h > 1 and w > 1:
        p, q, r, t = lab[:-1, :-1], lab[:-1, 1:], lab[1:, :-1], lab[1:, 1:]
        m = (p != q) & (r != t) & (p != r) & (q != t) & (p != t) & (q != r) & (p > 0)
        m &= (q > 0) & (r > 0) & (t > 0)
        quads.append(np.stack([p[m], q[m], r[m], t[m]], axis=-1))
    if h > 2 and w > 2:
        mem = lab[1:-1, 1:-1] == 0
        ring = [lab[1 + dy : h - 1 + dy, 1 + dx : w - 1 + dx][mem]
                for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
        quads.append(np.stack(ring, axis=-1))
    for q in quads:
        q = np.sort(q.astype(np.int64), axis=1)
        if bg > 0:
            q[q == bg] = 0
        new = (q > 0) & np.concatenate([np.ones((len(q), 1), bool), q[:, 1:] != q[:, :-1]],
                                       axis=1)
        q = q[new.sum(1) == 4]
        if not len(q):
            continue
        q = np.sort(np.where(new[new.sum(1) == 4], q, 0), axis=1)[:, -4:]
        for i, j in itertools.combinations(range(4), 2):
            gained.append(q[:, i] * (top + 1) + q[:, j])
    lost = np.unique(np.concatenate(lost)) if lost else np.zeros(0, np.int64)
    gained = np.unique(np.concatenate(gained)) if gained else np.zeros(0, np.int64)
    gained = gained[~_is_pair(codes, gained // (top + 1), gained % (top + 1), top)]
    return lost, gained, matched


class StaleVertexWarning(UserWarning):
    """Vertex decisions from the raw image that no longer match the label image."""


def _resolved_vertices(vertices, uniq, top: int, bg: int, min_contact: int,
                       max_contact: int):
    """The vertices of a decision table resolved as drawn, in compact labels.

    Returns ``(set of (a, b, c, d, contact), number of resolved entries given)``; an
    entry naming a label absent from the image (or the background) cannot match; entries
    whose contact is outside ``min_contact..max_contact`` are not candidates here and are
    left out.
    """
    if vertices is None or len(vertices) == 0:
        return set(), 0
    check_vertex_table(vertices)
    quad = vertices[[C.LABEL_A, C.LABEL_B, C.LABEL_C, C.LABEL_D]].to_numpy(np.int64)
    n = vertices[C.CONTACT].to_numpy(np.int64)
    ok = ~vertices[C.AMBIGUOUS].to_numpy(bool) & (n >= min_contact) & (n <= max_contact)
    if uniq is not None:
        pos = np.clip(np.searchsorted(uniq, quad), 0, len(uniq) - 1)
        ok &= (uniq[pos] == quad).all(1)
        quad = pos
    given = int(ok.sum())
    ok &= (quad > 0).all(1) & (quad <= top).all(1) & (quad != bg).all(1)
    return {(*map(int, q), int(k)) for q, k in zip(quad[ok], n[ok], strict=True)}, given


def neighbor_pairs(labels, *, background: int = 0, min_contact: int = 1) -> pd.DataFrame:
    """Return every pair of cells in contact, with its contact length.

    Parameters
    ----------
    labels : (M, N) ndarray of int
        0 = membrane / background; every other value is one cell (or the ``background``
        region, which is left out of the pairs).
    background : int
        Label of the region outside the tissue (besides 0), e.g. 1 in some manual
        segmentations. It is not a cell and forms no pairs.
    min_contact : int
        Minimum number of pixel contacts for two cells to count as neighbours.

    Returns
    -------
    pairs : DataFrame
        Columns ``label_a``, ``label_b`` (``label_a < label_b``, the values of ``labels``)
        and ``contact`` (number of pixel contacts), sorted by ``label_a``, ``label_b``.

    Examples
    --------
    >>> import numpy as np
    >>> lab = np.array([[1, 1, 0, 2, 2],
    ...                 [1, 1, 0, 2, 2],
    ...                 [3, 3, 3, 3, 3]])
    >>> neighbor_pairs(lab)
       label_a  label_b  contact
    0        1        2        2
    1        1        3        2
    2        2        3        2
    """
    labels, background = _prepare(labels, background)
    min_contact = int(check_positive(min_contact, name="min_contact"))
    lab, uniq, top = _compact(labels)
    a, b = _contacts(lab)
    lo, hi, counts = _pack_pairs(a, b, top)
    keep = counts >= min_contact
    if uniq is not None:
        lo, hi = uniq[lo], uniq[hi]
    if background > 0:
        keep &= (lo != background) & (hi != background)
    lo, hi, counts = lo[keep], hi[keep], counts[keep]
    dtype = labels.dtype if np.issubdtype(labels.dtype, np.integer) else np.int64
    return pd.DataFrame(
        {C.LABEL_A: lo.astype(dtype), C.LABEL_B: hi.astype(dtype),
         C.CONTACT: counts.astype(np.int64)}
    )


_RING = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]


def vertex_pairs(labels, *, background: int = 0, pairs: pd.DataFrame | None = None
                 ) -> pd.DataFrame:
    """Pairs of cells that meet at a membrane pixel without being in contact.

    Two cells both 8-adjacent to one membrane pixel (label 0) with no pixel contact
    (:func:`neighbor_pairs`) touch only through that pixel, diagonally: four cells at one
    vertex (the middle of a T1 exchange), or an edge under a pixel or two that the 1-px
    membrane of a label image hides. Labels without a membrane have no such pairs.

    Parameters
    ----------
    labels : (M, N) ndarray of int
        As :func:`neighbor_pairs`.
    background : int
        Label of the region outside the tissue (besides 0); it forms no pairs.
    pairs : DataFrame, optional
        :func:`neighbor_pairs` of the same labels with ``min_contact=1`` (computed when
        absent).

    Returns
    -------
    pairs : DataFrame
        ``label_a`` < ``label_b`` (values of ``labels``), sorted.

    Examples
    --------
    >>> import numpy as np
    >>> lab = np.array([[1, 1, 0, 2, 2],
    ...                 [1, 1, 0, 2, 2],
    ...                 [0, 0, 0, 0, 0],
    ...                 [3, 3, 0, 4, 4]])
    >>> vertex_pairs(lab)
       label_a  label_b
    0        1        4
    1        2        3
    """
    labels, background = _prepare(labels, background)
    if pairs is None:
        pairs = neighbor_pairs(labels, background=background)
    h, w = labels.shape
    lo = hi = np.zeros(0, np.int64)
    if h > 2 and w > 2:
        lab = labels.astype(np.int64, copy=False)
        at = np.flatnonzero(lab[1:-1, 1:-1].ravel() == 0)
        y, x = at // (w - 2) + 1, at % (w - 2) + 1
        ring = np.stack([lab[y + dy, x + dx] for dy, dx in _RING], axis=1)
        # cells on opposite sides of the pixel are in contact across it (_contacts)
        across = (((ring[:, 3] != ring[:, 4]) & (ring[:, 3] > 0) & (ring[:, 4] > 0))
                  | ((ring[:, 1] != ring[:, 6]) & (ring[:, 1] > 0) & (ring[:, 6] > 0)))
        if background > 0:  # before sorting: the columns must stay in order with it as 0
            ring[ring == background] = 0
        ring = np.sort(ring, axis=1)
        new = (ring > 0) & np.concatenate([np.ones((len(ring), 1), bool),
                                           ring[:, 1:] != ring[:, :-1]], axis=1)
        distinct = new.sum(1)
        top = int(lab.max(initial=0)) + 1
        # two cells around the pixel (most membrane pixels): the one pair, in one go
        two = ring[(distinct == 2) & ~across]  # with cells across, the two are that pair
        codes = [np.where(two > 0, two, top).min(1) * top + two[:, -1]]
        ring = ring[distinct >= 3]  # a vertex: every pair of its cells
        codes += [ring[:, i] * top + ring[:, j]
                  for i, j in itertools.combinations(range(ring.shape[1]), 2)]
        codes = np.concatenate(codes)
        codes = np.unique(codes[(codes // top > 0) & (codes // top != codes % top)])
        known = np.sort(pairs[C.LABEL_A].to_numpy(np.int64) * top
                        + pairs[C.LABEL_B].to_numpy(np.int64))
        lo, hi = codes // top, codes % top
        keep = ~_is_pair(known, lo, hi, top - 1)  # _is_pair packs by its top + 1
        lo, hi = lo[keep], hi[keep]
    both = np.stack([lo, hi], axis=1)
    dtype = labels.dtype if np.issubdtype(labels.dtype, np.integer) else np.int64
    return pd.DataFrame({C.LABEL_A: both[:, 0].astype(dtype), C.LABEL_B: both[:, 1].astype(dtype)})


def border_labels(
    labels, *, background: int = 0, mask=None, outside_width: int = 5
) -> np.ndarray:
    """Return the sorted labels of the cells on the border of the image or of the tissue.

    A cell is on the border when it touches the image edge (directly, or across the 1-pixel
    membrane drawn along the edge), the ``background`` label, the outside of ``mask``, or a
    region of label 0 thicker than a membrane line (at least ``outside_width`` pixels across,
    i.e. a hole in the tissue).

    Parameters
    ----------
    labels : (M, N) ndarray of int
    background : int
        Label of the outside region (0 means: only thick 0-regions count as outside).
    mask : (M, N) ndarray of bool, optional
        The tissue; False = outside.
    outside_width : int
        Width from which a 0-region counts as outside rather than membrane.

    Returns
    -------
    (K,) ndarray of int
    """
    labels, background = _prepare(labels, background)
    outside = np.zeros(labels.shape, bool)
    if background > 0:
        outside |= labels == background
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        check_same_shape(labels, mask, name_a="labels", name_b="mask")
        outside |= ~mask
    zero = labels == 0
    if outside_width > 1 and zero.any():
        st = np.ones((outside_width, outside_width), bool)
        outside |= ndi.binary_opening(zero, structure=st)
    # the image edge, and membrane pixels on the edge, count as outside too
    edge = np.zeros(labels.shape, bool)
    edge[[0, -1], :] = True
    edge[:, [0, -1]] = True
    touching = ndi.binary_dilation(outside | (edge & zero), structure=np.ones((3, 3), bool))
    touching |= edge
    cells = labels[touching]
    cells = np.unique(cells[(cells > 0) & (cells != background)])
    return cells


def cell_table(
    labels,
    *,
    background: int = 0,
    mask=None,
    min_contact: int = 1,
    pixel_size: float | None = None,
    frame: int = 0,
    pairs: pd.DataFrame | None = None,
    ambiguity_contact: int = 2,
    vertices: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """Return one row per cell: position, size, number of neighbours and border flag.

    Parameters
    ----------
    labels : (M, N) ndarray of int
        0 = membrane / background.
    background : int
        Label of the region outside the tissue (not a cell), besides 0.
    mask : (M, N) ndarray of bool, optional
        The tissue (False = outside): cells touching the outside are border cells.
    min_contact : int
        Minimum contact length (pixel contacts) for two cells to be neighbours.
    pixel_size : float, optional
        Microns per pixel; adds the physical-unit columns.
    frame : int
        Value of the ``frame`` column.
    pairs : DataFrame, optional
        Precomputed :func:`neighbor_pairs` of the same labels (saves one pass).
    ambiguity_contact : int
        Longest contact (pixel contacts) of two cells at a four-cell vertex that counts as
        ambiguous (the image does not resolve which opposite pair shares the short edge);
        0 turns the ambiguity columns off (all False / equal to ``n_neighbors``).
    vertices : DataFrame, optional
        What the raw image says at the four-cell vertices of these labels
        (``segment(..., return_vertices=True)``, or :func:`segtopo.io.read_vertex_decisions`
        of a label TIFF written by ``segtopo segment``): a vertex the image resolves as
        drawn (``ambiguous`` False) is not flagged. Entries that no longer match the
        labels (edited since) are ignored, with a :class:`StaleVertexWarning`; those
        vertices, and any without an entry, are judged from the contact geometry.

    Returns
    -------
    cells : DataFrame
        Columns ``frame``, ``label``, ``y``, ``x`` (centroid, pixels, array order), ``area``
        (pixels), ``perimeter`` (pixels; Crofton estimate over 4 directions, as
        ``skimage.measure.perimeter_crofton``), ``n_neighbors`` (number of cells in contact,
        border cells included), ``is_border`` (bool), ``ambiguous_vertex`` (bool: the cell
        is at a four-cell vertex whose resolution changes its count, see Notes),
        ``n_neighbors_alt`` (its count under the other resolution of all its ambiguous
        vertices; equal to ``n_neighbors`` when there is none), and with ``pixel_size``: ``y_um``,
        ``x_um``, ``area_um2``, ``perimeter_um``. Sorted by label. An image with no cell gives
        an empty table with every column.

    Notes
    -----
    Border cells are flagged, never dropped: they keep their place in the neighbour counts
    of interior cells. Filtering happens in :mod:`segtopo.stats`.

    *Ambiguous vertices.* Where four cells meet within a pixel or two, the pixel grid
    decides almost by chance which opposite pair touches, and that decides a side of each
    of the four cells. Decided from the contact geometry alone: two cells A, B touching by
    at most ``ambiguity_contact`` pixel contacts next to exactly two cells C, D touching
    both (the other resolution separates A, B and joins C, D), and four cells meeting at a
    point with no pair across it touching (either diagonal pair may join). A cell whose
    vertices go both ways can keep its count under the other resolution while being
    flagged. With ``vertices``, the raw image decides the first kind where it can
    (``segtopo.segment.vertices``: the short edge fitted from the membrane ridges, resolved
    when it is at least ``k`` standard errors long).
    """
    labels, background = _prepare(labels, background)
    if pixel_size is not None:
        pixel_size = check_positive(pixel_size, name="pixel_size")
    lab, uniq, top = _compact(labels)
    bg = background
    if uniq is not None and background > 0:
        bg = int(np.searchsorted(uniq, background))
    flat = lab.ravel()
    area = np.bincount(flat, minlength=top + 1)
    present = area > 0
    present[0] = False
    if 0 < bg <= top:
        present[bg] = False
    ids = np.flatnonzero(present)
    columns = [*C.CELL_COLUMNS, *C.AMBIGUITY_COLUMNS] + (
        [C.Y_UM, C.X_UM, C.AREA_UM2, C.PERIMETER_UM] if pixel_size else []
    )
    if ids.size == 0:
        empty = pd.DataFrame({c: pd.Series(dtype=float) for c in columns})
        return empty.astype(
            {C.FRAME: np.int64, C.LABEL: np.int64, C.AREA: np.int64, C.N_NEIGHBORS: np.int64,
             C.IS_BORDER: bool, C.AMBIGUOUS_VERTEX: bool, C.N_NEIGHBORS_ALT: np.int64}
        )
    yy, xx = np.indices(lab.shape)
    cy = np.bincount(flat, weights=yy.ravel(), minlength=top + 1)[ids] / area[ids]
    cx = np.bincount(flat, weights=xx.ravel(), minlength=top + 1)[ids] / area[ids]
    perim = _crofton_perimeter(lab, top)[ids]
    if pairs is None:
        pairs = neighbor_pairs(labels, background=background, min_contact=min_contact)
    else:
        pairs = pairs[pairs[C.CONTACT] >= min_contact]
    a = pairs[C.LABEL_A].to_numpy()
    b = pairs[C.LABEL_B].to_numpy()
    if uniq is not None:
        a = np.searchsorted(uniq, a)
        b = np.searchsorted(uniq, b)
    n_nb = np.bincount(np.concatenate([a, b]).astype(np.int64), minlength=top + 1)[ids]
    n_lost = np.zeros(ids.size, np.int64)
    n_gained = np.zeros(ids.size, np.int64)
    if ambiguity_contact:
        resolved, n_given = _resolved_vertices(vertices, uniq, top, bg, min_contact,
                                               int(ambiguity_contact))
        lost, gained, matched = _ambiguous_pairs(lab, a, b, pairs[C.CONTACT].to_numpy(), top,
                                                 bg, int(ambiguity_contact), resolved)
        if matched < n_given:
            warnings.warn(StaleVertexWarning(
                f"{n_given - matched} of {n_given} vertex decisions from the raw image no "
                "longer match the labels (edited since they were segmented?); those vertices "
                "are judged from the contact geometry"), stacklevel=2)
        for codes, out in ((lost, n_lost), (gained, n_gained)):
            ends = np.concatenate([codes // (top + 1), codes % (top + 1)])
            out += np.bincount(ends, minlength=top + 1)[ids]
    border = np.zeros(top + 1, bool)
    bl = border_labels(labels, background=background, mask=mask)
    border[bl if uniq is None else np.searchsorted(uniq, bl)] = True
    out_labels = ids if uniq is None else uniq[ids]
    table = pd.DataFrame(
        {
            C.FRAME: np.full(ids.size, int(frame), dtype=np.int64),
            C.LABEL: out_labels.astype(np.int64),
            C.Y: cy,
            C.X: cx,
            C.AREA: area[ids].astype(np.int64),
            C.PERIMETER: perim,
            C.N_NEIGHBORS: n_nb.astype(np.int64),
            C.IS_BORDER: border[ids],
            C.AMBIGUOUS_VERTEX: (n_lost + n_gained) > 0,
            C.N_NEIGHBORS_ALT: (n_nb - n_lost + n_gained).astype(np.int64),
        }
    )
    if pixel_size:
        table[C.Y_UM] = cy * pixel_size
        table[C.X_UM] = cx * pixel_size
        table[C.AREA_UM2] = area[ids] * pixel_size**2
        table[C.PERIMETER_UM] = perim * pixel_size
    return table


def _crofton_perimeter(lab: np.ndarray, top: int) -> np.ndarray:
    """Crofton perimeter of every label at once (4 directions, like skimage's)."""
    padded = np.pad(lab, 1, constant_values=0)
    counts = np.zeros(top + 1)
    p = padded
    directions = (  # (first pixel, second pixel, weight) for the 4 Crofton directions
        (p[:, :-1], p[:, 1:], 1.0),
        (p[:-1, :], p[1:, :], 1.0),
        (p[:-1, :-1], p[1:, 1:], 2**-0.5),
        (p[:-1, 1:], p[1:, :-1], 2**-0.5),
    )
    for a, b, w in directions:
        diff = a != b
        counts += w * (
            np.bincount(a[diff], minlength=top + 1) + np.bincount(b[diff], minlength=top + 1)
        )
    return counts * np.pi / 8


def cell_table_stack(frames: Iterable, **kwargs) -> pd.DataFrame:
    """Cell tables of a sequence of label images, one frame at a time.

    Parameters
    ----------
    frames : iterable of (M, N) ndarray of int
        E.g. a (T, M, N) array or :func:`segtopo.io.iter_label_frames`; consumed lazily.
    **kwargs
        Passed to :func:`cell_table` (``frame`` is set from the position).

    Returns
    -------
    cells : DataFrame
        The columns of :func:`cell_table`, ``frame`` = 0, 1, ...
    """
    kwargs.pop("frame", None)
    tables = [cell_table(lab, frame=t, **kwargs) for t, lab in enumerate(frames)]
    if not tables:
        raise InputError("the stack has no frames")
    return pd.concat(tables, ignore_index=True)


def neighbor_graph(labels, *, background: int = 0, min_contact: int = 1, **kwargs):
    """Return the cell adjacency graph as a :class:`networkx.Graph`.

    Nodes are labels with the :func:`cell_table` columns as attributes; edges carry
    ``contact``.
    """
    import networkx as nx

    pairs = neighbor_pairs(labels, background=background, min_contact=min_contact)
    cells = cell_table(labels, background=background, min_contact=min_contact, pairs=pairs,
                       **kwargs)
    g = nx.Graph()
    g.add_nodes_from(
        (int(row[C.LABEL]), row) for row in cells.to_dict(orient="records")
    )
    g.add_weighted_edges_from(
        zip(pairs[C.LABEL_A].tolist(), pairs[C.LABEL_B].tolist(), pairs[C.CONTACT].tolist(),
            strict=True),
        weight=C.CONTACT,
    )
    return g
