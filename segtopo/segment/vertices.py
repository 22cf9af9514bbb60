"""Four-cell vertices (step 8 of :mod:`segtopo.segment`): 1-2 pixel contacts re-decided.

The four edges around the vertex are fitted as sub-pixel ridge lines; their offsets say
which pair of cells touches. :func:`_resolve_vertices` redraws the labels from that
(``resolve_vertices=True``); :func:`_vertex_decisions` leaves them and says which vertices
the raw image resolves (``segment(..., return_vertices=True)``, read by
``topology.cell_table(vertices=...)``).

Imports: ``segtopo.segment._shared`` only; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
from scipy import ndimage as ndi

from segtopo import _columns as C
from segtopo.segment._shared import _blur, _contact_pairs

_VERTEX_KEEP = 0.0  # px: an A-B contact at a 4-cell vertex goes when the C-D offset exceeds this
_VERTEX_JOIN = 0.5  # px: ... and C-D are made to touch when it exceeds this
_VERTEX_REACH = 0.6  # edges around a four-cell vertex are fitted up to diameter x this from it
_VERTEX_INNER = 1.5  # px: ... and from this distance on (closer, the vertex blurs them)
_SHIFT_PER_PX = 0.7  # the edge-line offset at a vertex per px of short edge (geometry)
_RAW_SIGMA = 0.06  # x diameter: smoothing of the raw image the vertex edges are fitted on
_RESOLVED_SE = 3.0  # a vertex is resolved as drawn when its A-B edge is >= this many se long


def _sorted_contacts(lab: np.ndarray):
    """Every pixel contact of two cells, grouped by pair.

    Returns ``(ia, ib, codes, first, counts, top)``: the flat indices of the two pixels
    of each contact (``ia`` in the lower label), sorted by the pair's packed code
    ``lo * (top + 1) + hi``; the sorted unique ``codes``, and the slice
    ``first:first + counts`` of each into ``ia`` / ``ib``.
    """
    top = int(lab.max(initial=0))
    la, lb, ia, ib = _contact_pairs(lab)
    swap = la > lb
    la, lb = np.where(swap, lb, la), np.where(swap, la, lb)
    ia, ib = np.where(swap, ib, ia), np.where(swap, ia, ib)
    code = la.astype(np.int64) * (top + 1) + lb
    order = np.argsort(code, kind="stable")
    code, ia, ib = code[order], ia[order], ib[order]
    codes, first, counts = np.unique(code, return_index=True, return_counts=True)
    return ia, ib, codes, first, counts, top


def _picked(first: np.ndarray, n: np.ndarray, ia: np.ndarray, ib: np.ndarray, w: int):
    """The contacts ``first[i]:first[i] + n[i]`` of every pair ``i``, one after another.

    Returns ``(pick, pts)``: their indices into ``ia`` / ``ib`` and their midpoints
    (K, 2: y, x; the midpoint of the two pixels of each contact).
    """
    pick = np.repeat(first, n) + (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n))
    pts = np.c_[(ia[pick] // w + ib[pick] // w) / 2.0, (ia[pick] % w + ib[pick] % w) / 2.0]
    return pick, pts


def _short_contacts(lab: np.ndarray, max_contact: int, contacts=None):
    """Pairs of cells touching by at most ``max_contact`` pixel contacts.

    Returns ``(a, b, cy, cx, start, stop, ia, ib, codes)``: the pairs, the mean position
    of their contacts (midpoints of the two pixels), the slice ``start:stop`` of each
    pair into the flat pixel indices ``ia`` (the pixel of ``a``) / ``ib`` (of ``b``) of
    its contacts, and the sorted packed codes ``lo * (top + 1) + hi`` of every touching
    pair (for look-ups). ``contacts``: :func:`_sorted_contacts` of ``lab``, if at hand.
    """
    w = lab.shape[1]
    ia, ib, codes, first, counts, top = contacts or _sorted_contacts(lab)
    short = counts <= max_contact
    start, stop = first[short], first[short] + counts[short]
    n = counts[short]
    _, mid = _picked(start, n, ia, ib, w)
    group = np.repeat(np.arange(len(n)), n)
    cy = np.bincount(group, mid[:, 0], len(n)) / np.maximum(n, 1)
    cx = np.bincount(group, mid[:, 1], len(n)) / np.maximum(n, 1)
    a, b = codes[short] // (top + 1), codes[short] % (top + 1)
    return a, b, cy, cx, start, stop, ia, ib, codes


def _fit_lines(pts: np.ndarray, w: np.ndarray, seg: np.ndarray, n: int):
    """Weighted total-least-squares lines through the points of each segment at once.

    ``pts`` (K, 2), weights ``w`` (K,), ``seg`` (K,) the segment (0..n-1) of each point.
    Returns ``(m, u)``, (n, 2) each: a point (the weighted centroid) and the unit
    direction (principal axis of the weighted 2 x 2 scatter) of every segment's line.
    """
    sw = np.maximum(np.bincount(seg, w, n), 1e-300)
    m = np.c_[np.bincount(seg, w * pts[:, 0], n), np.bincount(seg, w * pts[:, 1], n)]
    m /= sw[:, None]
    q = pts - m[seg]
    syy = np.bincount(seg, w * q[:, 0] ** 2, n)
    sxx = np.bincount(seg, w * q[:, 1] ** 2, n)
    sxy = np.bincount(seg, w * q[:, 0] * q[:, 1], n)
    angle = 0.5 * np.arctan2(2 * sxy, syy - sxx)
    return m, np.c_[np.cos(angle), np.sin(angle)]


def _fit_line(pts: np.ndarray, weights=None):
    """Total-least-squares line through ``pts`` (K, 2): (point, unit direction)."""
    w = np.ones(len(pts)) if weights is None else weights
    m, u = _fit_lines(pts, w, np.zeros(len(pts), np.int64), 1)
    return m[0], u[0]


_PROFILE = np.linspace(-2.0, 2.0, 17)  # offsets (px) across an edge searched for the ridge


def _ridge_lines(g: np.ndarray, pts: np.ndarray, seg: np.ndarray, n: int, at=None):
    """Lines of the membrane ridge near the boundary points of each segment, sub-pixel.

    ``pts`` (K, 2) are boundary points, ``seg`` (K,) their segment (one edge each,
    0..n-1). Starts from the line through each edge's pixel boundary, moves every point
    to the ridge maximum of ``g`` along the normal (within 2 px, parabolic refinement)
    and re-fits, weighting points by the ridge height; twice; all edges at once. With
    ``at`` ((n, 2), a point per edge), also returns the variance of each line's offset
    there, from the scatter of its ridge points about the line (weighted least squares:
    the centroid's variance plus the slope's, times the squared distance along the line
    from the centroid to ``at``). Returns ``(m, u)`` or ``(m, u, var)``, (n, ...) each.
    """
    m, u = _fit_lines(pts, np.ones(len(pts)), seg, n)
    step = _PROFILE[1] - _PROFILE[0]
    idx = np.arange(len(pts))
    for _ in range(2):
        nrm = np.c_[-u[:, 1], u[:, 0]][seg]
        s = pts[:, None, :] + _PROFILE[None, :, None] * nrm[:, None, :]
        v = ndi.map_coordinates(g, [s[..., 0].ravel(), s[..., 1].ravel()], order=1,
                                mode="nearest").reshape(s.shape[:2])
        k = np.clip(v.argmax(1), 1, len(_PROFILE) - 2)
        f0, f1, f2 = v[idx, k - 1], v[idx, k], v[idx, k + 1]
        curv = f0 - 2 * f1 + f2
        off = np.where(curv < 0, 0.5 * (f0 - f2) / np.where(curv < 0, curv, -1.0), 0.0)
        t = _PROFILE[k] + off * step
        ridge, w = pts + t[:, None] * nrm, np.maximum(f1, 1e-6)
        m, u = _fit_lines(ridge, w, seg, n)
    if at is None:
        return m, u
    q = ridge - m[seg]
    along = (q * u[seg]).sum(1)
    across = (q * np.c_[-u[:, 1], u[:, 0]][seg]).sum(1)
    w = w / np.bincount(seg, w, n)[seg]
    count = np.bincount(seg, minlength=n)
    s2 = np.bincount(seg, w * across**2, n) * count / np.maximum(count - 2, 1)
    s0 = ((np.asarray(at) - m) * u).sum(1)
    sa2 = np.bincount(seg, w * along**2, n)
    var = s2 * (np.bincount(seg, w**2, n)
                + s0**2 * np.bincount(seg, w**2 * along**2, n) / np.maximum(sa2**2, 1e-12))
    return m, u, var


def _ridge_line(g: np.ndarray, pts: np.ndarray):
    """Line ``(m, u)`` of the membrane ridge near the boundary points ``pts`` of one edge."""
    m, u = _ridge_lines(g, pts, np.zeros(len(pts), np.int64), 1)
    return m[0], u[0]


def _vertex_shift(g, win, y0, x0, abcd, centre, reach):
    """Signed sub-pixel offset of the edges around a four-cell vertex; > 0 favours C-D.

    ``win`` is a window of the labels with origin ``(y0, x0)``; A, B touch at the vertex
    ``centre`` and C, D touch both. The four edges A-C, A-D, B-C, B-D are fitted as
    straight ridge lines (:func:`_ridge_line`) from their boundary pixels between
    ``_VERTEX_INNER`` (1.5 px) and ``reach`` from the vertex. If C and D share the
    short edge, A-C and A-D leave its A end and B-C, B-D its B end, so the lines B-D and
    B-C lie beyond the lines A-C and A-D in the direction of B; if A and B share it, they
    lie short of them. The result is the mean of the two
    offsets (B-D against A-C, B-C against A-D) at the vertex, about 0.7 x the length of
    a C-D edge (negative: of an A-B edge). None when an edge has fewer than 3 boundary
    pixels in reach.
    """
    a, b, c, d = abcd
    yy, xx = np.mgrid[y0 : y0 + win.shape[0], x0 : x0 + win.shape[1]].astype(np.float64)
    pa = np.concatenate([win[:, :-1].ravel(), win[:-1, :].ravel()])
    pb = np.concatenate([win[:, 1:].ravel(), win[1:, :].ravel()])
    my = np.concatenate([yy[:, :-1].ravel(), yy[:-1, :].ravel() + 0.5])
    mx = np.concatenate([xx[:, :-1].ravel() + 0.5, xx[:-1, :].ravel()])
    near = np.hypot(my - centre[0], mx - centre[1])
    near = (near >= _VERTEX_INNER) & (near <= reach)
    in_b = win == b
    towards_b = np.array([yy[in_b].mean(), xx[in_b].mean()])
    off = {}
    for p, q in ((a, c), (a, d), (b, c), (b, d)):
        sel = near & (((pa == p) & (pb == q)) | ((pa == q) & (pb == p)))
        if sel.sum() < 3:
            return None
        m, u = _ridge_line(g, np.c_[my[sel], mx[sel]])
        n = np.array([-u[1], u[0]])
        if n @ (towards_b - m) < 0:
            n = -n
        off[p, q] = n @ (m - centre)
    return 0.5 * (off[b, d] - off[a, c] + off[b, c] - off[a, d])


def _touch(win: np.ndarray, p: int, q: int) -> bool:
    """Whether labels ``p`` and ``q`` are 4-adjacent somewhere in ``win``."""
    h = ((win[:, :-1] == p) & (win[:, 1:] == q)) | ((win[:, :-1] == q) & (win[:, 1:] == p))
    v = ((win[:-1] == p) & (win[1:] == q)) | ((win[:-1] == q) & (win[1:] == p))
    return bool(h.any() or v.any())


_FOUR = ndi.generate_binary_structure(2, 1)


def _redraw_vertex(sub: np.ndarray, core: np.ndarray, abcd, join_cd: bool):
    """Relabel the contact pixels of A and B at a four-cell vertex.

    The ``core`` pixels of ``sub`` (those of A and B that touch) are relabelled so that
    A and B no longer touch, and C and D touch if ``join_cd`` (else do not). Each core
    pixel keeps its label or takes C or D; the fewest changes win (then the most compact
    result: most 4-neighbours with the same label); a change must not split or remove
    a cell (its number of 4-connected pieces in the window stays). Returns the new
    window, or None when no relabelling of the core pixels gives that layout.
    """
    a, b, c, d = abcd
    ys, xs = np.nonzero(core)
    old = sub[ys, xs]
    n_comp = {lab: ndi.label(sub == lab, _FOUR)[1] for lab in (a, b, c, d)}
    best, best_key = None, None
    for choice in itertools.product((0, c, d), repeat=len(ys)):
        new_vals = np.where(np.array(choice) == 0, old, choice)
        changes = int((new_vals != old).sum())
        if changes == 0 or (best_key is not None and changes > best_key[0]):
            continue
        trial = sub.copy()
        trial[ys, xs] = new_vals
        if _touch(trial, a, b) or _touch(trial, c, d) != join_cd:
            continue
        if any(ndi.label(trial == lab, _FOUR)[1] != n_comp[lab] for lab in (a, b, c, d)):
            continue
        pad = np.pad(trial, 1, mode="edge")
        same = sum(
            int((pad[1 + dy + ys, 1 + dx + xs] == new_vals).sum())
            for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1))
        )
        key = (changes, -same)
        if best_key is None or key < best_key:
            best, best_key = trial, key
    return best


def _has_pair(codes: np.ndarray, p: np.ndarray, q: np.ndarray, top: int) -> np.ndarray:
    """Whether each (p, q) is among the sorted packed pair ``codes`` (vectorised)."""
    key = np.minimum(p, q).astype(np.int64) * top + np.maximum(p, q)
    pos = np.clip(np.searchsorted(codes, key), 0, len(codes) - 1)
    return codes[pos] == key


_NEAR_RESOLVE = np.arange(-2, 4)  # offsets (px) searched for C, D by _resolve_vertices
_NEAR_TOPOLOGY = np.arange(-3, 4)  # ... as topology.cell_table searches them


def _four_cell_vertices(lab: np.ndarray, a, b, cy, cx, codes, off=_NEAR_RESOLVE):
    """The short contacts A-B that sit at a vertex of exactly four cells.

    For each pair, the labels at ``off`` (2-3 px) from its contact that touch both A and
    B are collected (all pairs at once); the pair is kept when there are exactly two, C
    and D. Returns the indices of the kept pairs and their C, D.
    """
    h, w = lab.shape
    top = int(lab.max(initial=0)) + 1
    ys = np.clip(np.floor(cy).astype(np.int64)[:, None] + off, 0, h - 1)
    xs = np.clip(np.floor(cx).astype(np.int64)[:, None] + off, 0, w - 1)
    near = lab[ys[:, :, None], xs[:, None, :]].reshape(len(a), -1).astype(np.int64)
    aa, bb = a[:, None], b[:, None]
    ok = (near > 0) & (near != aa) & (near != bb)
    ok &= _has_pair(codes, np.broadcast_to(aa, near.shape), near, top)
    ok &= _has_pair(codes, np.broadcast_to(bb, near.shape), near, top)
    near = np.sort(np.where(ok, near, 0), axis=1)
    distinct = (near > 0) & np.concatenate(
        [np.ones((len(a), 1), bool), near[:, 1:] != near[:, :-1]], axis=1
    )
    keep = np.nonzero(distinct.sum(1) == 2)[0]
    # the two distinct labels of each kept row: the largest, and the largest below it
    d = near[keep, -1]
    c = np.where(near[keep] < d[:, None], near[keep], 0).max(1)
    return keep, c, d


def _resolve_vertices(lab: np.ndarray, g: np.ndarray, diameter: float):
    """Re-decide, from the ridge map, which cells touch at four-cell vertices.

    Candidates: pairs A, B touching by 1 or 2 pixel contacts next to two cells C, D that
    touch both (four cells meeting within a pixel or two, where the pixel grid decides
    the contact almost by chance). :func:`_vertex_shift` measures from the four edges
    around the vertex, at sub-pixel precision, the signed length of its short edge
    (> 0: C-D). When it finds no A-B edge (shift > ``_VERTEX_KEEP``), the contact pixels
    of A and B are relabelled (:func:`_redraw_vertex`) so that A and B no longer touch;
    C and D are made to touch when their edge is resolved (shift > ``_VERTEX_JOIN``),
    otherwise the vertex is left four-fold (no pair touches across it, as annotators
    draw unresolved vertices); when the grid cannot draw the chosen layout there, the
    other one is drawn. Returns a copy (``lab`` itself when there is no short contact).
    """
    a, b, cy, cx, start, stop, ia, ib, codes = _short_contacts(lab, 2)
    if len(a) == 0:
        return lab
    out = lab.copy()
    w = lab.shape[1]
    reach = max(6, int(round(diameter * _VERTEX_REACH)))
    ks, cs, ds = _four_cell_vertices(lab, a, b, cy, cx, codes)
    for k, c, d in zip(ks, cs, ds, strict=True):
        ya, xa = int(np.floor(cy[k])), int(np.floor(cx[k]))
        y0, x0 = max(0, ya - reach), max(0, xa - reach)
        win = out[y0 : ya + reach + 2, x0 : xa + reach + 2]
        shift = _vertex_shift(g, win, y0, x0, (a[k], b[k], c, d), (cy[k], cx[k]), reach)
        if shift is None or shift <= _VERTEX_KEEP:
            continue
        px = np.unique(np.concatenate([ia[start[k] : stop[k]], ib[start[k] : stop[k]]]))
        py, pxx = px // w, px % w
        sy0, sx0 = max(0, py.min() - 2), max(0, pxx.min() - 2)
        sub = out[sy0 : py.max() + 3, sx0 : pxx.max() + 3]
        if not _touch(sub, a[k], b[k]):  # an earlier vertex already took these pixels
            continue
        core = np.zeros(sub.shape, bool)
        core[py - sy0, pxx - sx0] = True
        # the resolved layout first; if the grid cannot draw it here, the other one
        join = shift > _VERTEX_JOIN
        new = _redraw_vertex(sub, core, (a[k], b[k], c, d), join)
        if new is None:
            new = _redraw_vertex(sub, core, (a[k], b[k], c, d), not join)
        if new is not None:
            sub[...] = new
    return out


def _vertex_evidence(lab: np.ndarray, g: np.ndarray, diameter: float, max_contact: int = 2):
    """What the membrane image ``g`` says at every candidate four-cell vertex of ``lab``.

    Candidates are those of :func:`segtopo.topology.cell_table`'s contact rule: A, B
    touching by 1 to ``max_contact`` pixel contacts next to exactly two cells C, D
    (within 3 px) that touch both. As in :func:`_vertex_shift`, the four edges A-C, A-D,
    B-C, B-D are fitted as ridge lines from their contacts between ``_VERTEX_INNER`` and
    ``0.6 D`` from the vertex, all vertices at once (:func:`_ridge_lines`). Returns
    ``(abcd, contact, shift, se)``: the (K, 4) labels (``a < b`` the touching pair,
    ``c < d``), the A-B contact count, the mean offset of the B-side lines beyond the
    A-side lines at the vertex (> 0: the image puts the short edge between C and D) and
    its standard error (NaN where an edge has fewer than 3 contacts in reach).
    """
    contacts = _sorted_contacts(lab)
    codes = contacts[2]
    a, b, cy, cx, start, stop, _, _, _ = _short_contacts(lab, max_contact, contacts)
    if len(a) == 0:
        return np.zeros((0, 4), np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    ks, cs, ds = _four_cell_vertices(lab, a, b, cy, cx, codes, off=_NEAR_TOPOLOGY)
    abcd = np.c_[a[ks], b[ks], np.minimum(cs, ds), np.maximum(cs, ds)].astype(np.int64)
    shift, se = _fit_vertices(lab, g, abcd, np.c_[cy[ks], cx[ks]], diameter, contacts)
    return abcd, (stop - start)[ks].astype(np.int64), shift, se


def _fit_vertices(lab, g, abcd, centre, diameter, contacts):
    """:func:`_vertex_evidence`'s fit: ``(shift, se)`` of the vertices ``abcd`` at ``centre``.

    ``abcd`` (K, 4): A, B and C, D, with the edges A-C, A-D, B-C, B-D in contact;
    ``contacts``: :func:`_sorted_contacts` of ``lab``.
    """
    w = lab.shape[1]
    ia, ib, codes, first, counts, top = contacts
    nv = len(abcd)
    shift, se = np.full(nv, np.nan), np.full(nv, np.nan)
    if nv == 0:
        return shift, se
    reach = max(6, int(round(diameter * _VERTEX_REACH)))
    # the edges A-C, A-D, B-C, B-D of every vertex (rows of 4) and their contacts
    pa, pb = abcd[:, [0, 0, 1, 1]].ravel(), abcd[:, [2, 3, 2, 3]].ravel()
    pos = np.searchsorted(codes, np.minimum(pa, pb) * (top + 1) + np.maximum(pa, pb))
    n = counts[pos]
    pick, pts = _picked(first[pos], n, ia, ib, w)
    edge = np.repeat(np.arange(4 * nv), n)
    # B's side of each line: away from A for A-C and A-D (B lies across the vertex from
    # A), B's own side for B-C and B-D; the pixel of that side's cell in each contact
    ref = abcd[:, [2, 3, 1, 1]].ravel()
    own = np.where((ref == np.minimum(pa, pb))[edge], ia[pick], ib[pick])
    side = np.c_[own // w, own % w] - pts
    dist = np.hypot(*(pts - centre[edge // 4]).T)
    keep = (dist >= _VERTEX_INNER) & (dist <= reach)
    pts, edge, side = pts[keep], edge[keep], side[keep]
    enough = (np.bincount(edge, minlength=4 * nv) >= 3).reshape(nv, 4).all(1)
    sel = enough[edge // 4]
    pts, edge, side = pts[sel], edge[sel], side[sel]
    if not len(edge):
        return shift, se
    # renumber the edges of the vertices kept 0..4m-1
    kept = np.flatnonzero(enough)
    edge = np.searchsorted(np.repeat(kept * 4, 4) + np.tile(np.arange(4), len(kept)), edge)
    at = np.repeat(centre[kept], 4, axis=0)
    m, u, var = _ridge_lines(g, pts, edge, 4 * len(kept), at=at)
    towards_b = np.c_[np.bincount(edge, side[:, 0], 4 * len(kept)),
                      np.bincount(edge, side[:, 1], 4 * len(kept))]
    nrm = np.c_[-u[:, 1], u[:, 0]]
    nrm[(towards_b * nrm).sum(1) < 0] *= -1
    off = ((m - at) * nrm).sum(1).reshape(-1, 4)  # A-C, A-D, B-C, B-D
    shift[kept] = 0.5 * (off[:, 3] - off[:, 0] + off[:, 2] - off[:, 1])
    se[kept] = 0.5 * np.sqrt(var.reshape(-1, 4).sum(1))
    return shift, se


def _vertex_decisions(lab: np.ndarray, image: np.ndarray, diameter: float) -> pd.DataFrame:
    """Which candidate four-cell vertices of ``lab`` the membrane ``image`` resolves.

    The edges are fitted on ``image`` (float32, bright membranes) smoothed by a Gaussian
    of ``_RAW_SIGMA`` x ``diameter`` (at least 0.7 px): measured on the family, that
    follows the true short edges better than the fine pass's ridge map, whose
    surround subtraction and smoothing pull the ridges near a vertex towards the layout
    the watershed drew.

    For every candidate (see :func:`_vertex_evidence`) the short edge is estimated as
    ``shift / 0.7`` with its standard error; the vertex is resolved as drawn
    (``ambiguous`` False) when the image shows the A-B edge the labels draw, at least
    ``_RESOLVED_SE`` standard errors long. Otherwise (short edge within noise of zero,
    the image putting it between C and D, or too few boundary pixels to fit) it stays
    ambiguous. Returns a table with :data:`segtopo._columns.VERTEX_COLUMNS`.
    """
    g = _blur(np.ascontiguousarray(image, dtype=np.float32), max(0.7, _RAW_SIGMA * diameter))
    abcd, contact, shift, se = _vertex_evidence(lab, g, diameter)
    length, length_se = shift / _SHIFT_PER_PX, se / _SHIFT_PER_PX
    resolved = np.isfinite(shift) & (length <= -_RESOLVED_SE * length_se)
    return pd.DataFrame({
        C.LABEL_A: abcd[:, 0], C.LABEL_B: abcd[:, 1], C.LABEL_C: abcd[:, 2],
        C.LABEL_D: abcd[:, 3], C.CONTACT: contact, C.SHORT_EDGE: length,
        C.SHORT_EDGE_SE: length_se, C.AMBIGUOUS: ~resolved,
    })
