"""Exact Voronoi geometry and its rasterisation (the *Geometry* and *Rasterisation* sections).

Mirrored seeds, per-ridge areas / centroids / edges, Lloyd relaxation, nearest-seed
labels with membrane lines, redrawing of false contacts, and the truth table of a tissue.

Imports: the ground floor (``segtopo._columns``, ``segtopo._validate``) and
``segtopo.synthetic.results``; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import ndimage as ndi
from scipy.spatial import Voronoi, cKDTree

from segtopo import _columns as C
from segtopo._validate import InputError, check_positive
from segtopo.synthetic.results import MIN_EDGE_LENGTH, SEED_X, SEED_Y


def _check_shape(shape) -> tuple[int, int]:
    try:
        shape = tuple(int(s) for s in shape)
    except (TypeError, ValueError):
        raise InputError(f"shape must be a pair of integers (Y, X), got {shape!r}") from None
    if len(shape) != 2 or min(shape) < 8:
        raise InputError(
            f"shape must be a pair of integers (Y, X), each >= 8, got {shape!r}; "
            "e.g. shape=(300, 360)"
        )
    return shape


def _check_diameter(cell_diameter, shape) -> float:
    d = check_positive(cell_diameter, name="cell_diameter")
    if d < 4 or d > min(shape):
        raise InputError(
            f"cell_diameter must be between 4 px and the smaller image side ({min(shape)} px), "
            f"got {cell_diameter!r}"
        )
    return d


def _mirror(points: np.ndarray, box, strip: float = np.inf) -> np.ndarray:
    """The points followed by their mirror images across the four sides of ``box``.

    Only points within ``strip`` of a side are mirrored across it (the others cannot shape
    a region inside the box).
    """
    y0, y1, x0, x1 = box
    py, px = points[:, 0], points[:, 1]
    parts = [points]
    for near, img in (
        (py - y0 < strip, np.c_[2 * y0 - py, px]),
        (y1 - py < strip, np.c_[2 * y1 - py, px]),
        (px - x0 < strip, np.c_[py, 2 * x0 - px]),
        (x1 - px < strip, np.c_[py, 2 * x1 - px]),
    ):
        parts.append(img[near])
    return np.concatenate(parts)


def _clip_segments(a: np.ndarray, b: np.ndarray, rect):
    """Liang-Barsky clipping of segments a-b (K, 2) to rect (y0, y1, x0, x1), vectorised."""
    d = b - a
    t0 = np.zeros(len(a))
    t1 = np.ones(len(a))
    lo = np.array([rect[0], rect[2]])
    hi = np.array([rect[1], rect[3]])
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(2):
            for p, q in ((-d[:, k], a[:, k] - lo[k]), (d[:, k], hi[k] - a[:, k])):
                r = q / p
                par = p == 0
                t0 = np.where(~par & (p < 0), np.maximum(t0, r), t0)
                t1 = np.where(~par & (p > 0), np.minimum(t1, r), t1)
                t1 = np.where(par & (q < 0), -1.0, t1)
    frac = np.clip(t1 - t0, 0.0, None)
    return frac * np.hypot(d[:, 0], d[:, 1])


@dataclass
class _Geometry:
    area: np.ndarray  # (N,)
    centroid: np.ndarray  # (N, 2)
    pairs: np.ndarray  # (M, 2) seed indices, i < j
    length: np.ndarray  # (M,)
    seg_a: np.ndarray  # (M, 2)
    seg_b: np.ndarray  # (M, 2)
    ridge_pts: np.ndarray  # (R, 2) every ridge of an original region (side -> point or -1)
    ridge_a: np.ndarray  # (R, 2)
    ridge_b: np.ndarray  # (R, 2)


def _geometry(points: np.ndarray, box) -> _Geometry:
    """Exact Voronoi geometry of ``points`` inside ``box`` = (y0, y1, x0, x1)."""
    n = len(points)
    spacing = np.sqrt((box[1] - box[0]) * (box[3] - box[2]) / max(n, 1))
    for strip in (6 * spacing, np.inf):
        vor = Voronoi(_mirror(points, box, strip))
        rp = vor.ridge_points
        rv = np.asarray(vor.ridge_vertices)
        keep = (rp < n).any(axis=1)
        rp, rv = rp[keep], rv[keep]
        if not np.any(rv < 0):
            break
    else:  # cannot happen with every seed mirrored; guard against Qhull surprises
        raise RuntimeError("unbounded Voronoi region inside the mirrored box")
    return _assemble(points, None, rp, vor.vertices[rv[:, 0]], vor.vertices[rv[:, 1]])


def _assemble(points, mirrored, rp, va, vb) -> _Geometry:
    """The geometry of the cells of ``points`` from their ridges.

    Seed pairs ``rp``, ends ``va``, ``vb``; indices >= len(points) are mirror images.
    Areas and centroids are sums over the triangles (seed, ridge). Without ``mirrored``
    (a Voronoi diagram: every seed inside its cell) the triangles count unsigned; with it
    (the mirrored seeds of a power diagram, where a seed may lie outside its cell) each
    counts with the sign of its ridge's side, the ridge oriented by the normal towards
    the other seed.
    """
    n = len(points)
    area = np.zeros(n)
    my = np.zeros(n)
    mx = np.zeros(n)
    for side in (0, 1):
        p = rp[:, side]
        ok = p < n
        P, A, B = points[p[ok]], va[ok], vb[ok]
        tri = 0.5 * (
            (A[:, 0] - P[:, 0]) * (B[:, 1] - P[:, 1]) - (A[:, 1] - P[:, 1]) * (B[:, 0] - P[:, 0])
        )
        if mirrored is None:
            tri = np.abs(tri)
        else:
            nrm = mirrored[rp[ok, 1 - side]] - P  # towards the other cell
            e = B - A
            tri = tri * np.sign(e[:, 0] * nrm[:, 1] - e[:, 1] * nrm[:, 0])
        area += np.bincount(p[ok], tri, minlength=n)
        my += np.bincount(p[ok], tri * (P[:, 0] + A[:, 0] + B[:, 0]) / 3, minlength=n)
        mx += np.bincount(p[ok], tri * (P[:, 1] + A[:, 1] + B[:, 1]) / 3, minlength=n)
    if mirrored is not None and np.any(area != 0):  # one orientation for every cell
        sign = np.sign(np.median(area[area != 0]))
        area, my, mx = area * sign, my * sign, mx * sign
    with np.errstate(invalid="ignore", divide="ignore"):
        centroid = np.c_[my / area, mx / area]
    internal = (rp < n).all(axis=1)
    pairs = np.sort(rp[internal], axis=1)
    seg_a, seg_b = va[internal], vb[internal]
    length = np.hypot(*(seg_a - seg_b).T)
    ridge_pts = np.where(rp < n, rp, -1)
    return _Geometry(area, centroid, pairs, length, seg_a, seg_b, ridge_pts, va, vb)


def _vertex_generators(vor) -> np.ndarray:
    """(V, 3) three seeds equidistant from each Voronoi vertex (-1 where not found)."""
    rp = vor.ridge_points
    rv = np.asarray(vor.ridge_vertices)
    # the two seeds of a ridge ending there, plus a third seed of another ridge ending there
    gen = np.full((len(vor.vertices), 3), -1, np.int64)
    for end in (0, 1):
        v = rv[:, end]
        ok = v >= 0
        first = ok & (gen[np.where(ok, v, 0), 0] < 0)
        gen[v[first], 0] = rp[first, 0]
        gen[v[first], 1] = rp[first, 1]
    for end in (0, 1):
        v = rv[:, end]
        ok = v >= 0
        for side in (0, 1):
            p = rp[:, side]
            vv = np.where(ok, v, 0)
            new = ok & (gen[vv, 2] < 0) & (p != gen[vv, 0]) & (p != gen[vv, 1])
            gen[v[new], 2] = p[new]
    return gen


def _power_vertices(points: np.ndarray, weights: np.ndarray, vor) -> np.ndarray:
    """The vertices of a Voronoi diagram moved to where the power diagram puts them.

    Every Voronoi vertex is equidistant from (at least) three seeds; in the power diagram
    of the same seeds with ``weights`` (power distance ``|x - p|**2 - w``) the vertex of
    those three seeds solves ``2 (p_j - p_i) . v = |p_j|**2 - w_j - |p_i|**2 + w_i``.
    Valid while the weights leave the combinatorial structure (who meets whom) unchanged.
    """
    gen = _vertex_generators(vor)
    out = vor.vertices.copy()
    good = (gen >= 0).all(axis=1)
    i, j, k = gen[good].T
    sq = (points**2).sum(axis=1) - weights
    a = np.stack([points[j] - points[i], points[k] - points[i]], axis=1) * 2
    b = np.stack([sq[j] - sq[i], sq[k] - sq[i]], axis=1)
    det = a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]
    ok = np.abs(det) > 1e-9
    a[~ok] = np.eye(2)  # collinear generators (cannot occur off the mirror lines): keep
    sol = np.linalg.solve(a, b[..., None])[..., 0]
    idx = np.flatnonzero(good)
    out[idx[ok]] = sol[ok]
    return out


def _geometry_power(points: np.ndarray, box, weights: np.ndarray):
    """Power-diagram geometry of ``points`` with ``weights`` (the Voronoi one moved).

    The weights must keep the diagram's structure (see :func:`_power_vertices`): the cells
    grow or shrink, their neighbours stay the same. Areas and centroids are summed over
    triangles (seed, edge) with the sign of the edge's side, so a seed may lie outside its
    own cell. Returns the geometry and the seeds next to an edge the weights turned over
    (their structure changed: the weights there are too large).
    """
    n = len(points)
    spacing = np.sqrt((box[1] - box[0]) * (box[3] - box[2]) / max(n, 1))
    mirrored = _mirror(points, box, 6 * spacing)
    # the mirror images carry their seed's weight (same order as _mirror)
    y0, y1, x0, x1 = box
    py, px = points[:, 0], points[:, 1]
    src = [np.arange(n)]
    for near in (py - y0 < 6 * spacing, y1 - py < 6 * spacing, px - x0 < 6 * spacing,
                 x1 - px < 6 * spacing):
        src.append(np.flatnonzero(near))
    src = np.concatenate(src)
    w_all = weights[src]
    vor = Voronoi(mirrored)
    rp = vor.ridge_points
    rv = np.asarray(vor.ridge_vertices)
    keep = (rp < n).any(axis=1)
    if np.any(rv[keep] < 0):
        raise RuntimeError("unbounded Voronoi region inside the mirrored box")
    verts = _power_vertices(mirrored, w_all, vor)
    rp, rv = rp[keep], rv[keep]
    va, vb = verts[rv[:, 0]], verts[rv[:, 1]]
    # an edge whose direction turned over has passed through zero length: the weights
    # changed who meets whom there
    flip = ((vb - va) * (vor.vertices[rv[:, 1]] - vor.vertices[rv[:, 0]])).sum(axis=1) < 0
    flipped = np.unique(rp[flip][rp[flip] < n])
    return _assemble(points, mirrored, rp, va, vb), flipped


def _max_growth_weight(points: np.ndarray, box, cells: np.ndarray) -> np.ndarray:
    """Largest power weight each of ``cells`` may take alone before its neighbours change.

    A cell grown by a weight w moves its vertices outwards along the edges between its
    neighbours; the first change of who meets whom comes when one of those vertices
    reaches the far end ``u`` of its edge (the Voronoi vertex of the two neighbours j, k
    and a third seed): at ``w = |u - p|**2 - |u - p_j|**2``. Returns that weight per cell
    (inf when none limits it), vectorised over the ridges.
    """
    n = len(points)
    spacing = np.sqrt((box[1] - box[0]) * (box[3] - box[2]) / max(n, 1))
    vor = Voronoi(_mirror(points, box, 6 * spacing))
    rp = vor.ridge_points
    rv = np.asarray(vor.ridge_vertices)
    gen = _vertex_generators(vor)
    limit = np.full(len(vor.points), np.inf)
    for end in (0, 1):
        v, u = rv[:, end], rv[:, 1 - end]
        ok = (v >= 0) & (u >= 0)
        g = gen[v[ok]]
        j, k = rp[ok, 0], rp[ok, 1]
        # the generator of v that is neither j nor k: the cell the edge j-k starts from
        third = np.where((g[:, 0] != j) & (g[:, 0] != k), g[:, 0],
                         np.where((g[:, 1] != j) & (g[:, 1] != k), g[:, 1], g[:, 2]))
        good = third >= 0
        pu = vor.vertices[u[ok]][good]
        w = ((pu - vor.points[third[good]]) ** 2).sum(axis=1) - (
            (pu - vor.points[j[good]]) ** 2).sum(axis=1)
        np.minimum.at(limit, third[good], w)
    return limit[np.asarray(cells, np.int64)]


def _lloyd(points, box, iterations, rate=1.0):
    for _ in range(int(iterations)):
        g = _geometry(points, box)
        points = points + rate * (g.centroid - points)
    return points


def _rasterize(points: np.ndarray, shape, membrane_width: float, rows_per_block=None,
               weights=None):
    """Nearest-seed index per pixel (-1 = membrane), computed in blocks of rows.

    A pixel is membrane when it lies within ``membrane_width / 2`` of the bisector between
    its nearest seed s1 and its second or third nearest seed s2, distance measured along
    the image axis most nearly normal to the bisector: ``d2**2 - d1**2 < membrane_width *
    max(|s2 - s1|_y, |s2 - s1|_x)``. For width 1 this draws digital lines with exactly one
    membrane pixel per row (steep lines) or per column (shallow lines): 8-connected, and
    always separating the 4-connected regions of different cells.

    With ``weights`` (a power diagram, :func:`_geometry_power`) the distances are power
    distances ``d**2 - w``, taken over the 9 nearest seeds (a grown cell reaches about
    twice its radius, well within them).
    """
    ny, nx = shape
    tree = cKDTree(points)
    k = min(3, len(points))
    kq = k if weights is None else min(9, len(points))
    out = np.empty(shape, dtype=np.int64)
    others = np.empty((max(k - 1, 1),) + tuple(shape), dtype=np.int64)
    if rows_per_block is None:
        rows_per_block = max(1, 2**19 // nx)
    xs = np.arange(nx, dtype=float)
    half = membrane_width / 2
    for r0 in range(0, ny, rows_per_block):
        r1 = min(ny, r0 + rows_per_block)
        yy, xx = np.meshgrid(np.arange(r0, r1, dtype=float), xs, indexing="ij")
        q = np.c_[yy.ravel(), xx.ravel()]
        dist, idx = tree.query(q, k=kq)
        if weights is not None and k > 1:
            pw = dist**2 - weights[idx]
            best = np.argsort(pw, axis=1, kind="stable")[:, :k]
            idx = np.take_along_axis(idx, best, axis=1)
            # sqrt of (power + a common offset) keeps the membrane test below exact
            pw = np.take_along_axis(pw, best, axis=1)
            dist = np.sqrt(pw - pw[:, :1] + dist[:, :1] ** 2)
        if k == 1:
            nearest = idx
            others[0, r0:r1] = idx.reshape(r1 - r0, nx)
        else:
            nearest = idx[:, 0]
            others[:, r0:r1] = idx[:, 1:].T.reshape(k - 1, r1 - r0, nx)
        if k > 1 and membrane_width > 0:
            s1 = points[nearest]
            thin = np.zeros(len(q), bool)
            for j in range(1, k):
                step = np.abs(points[idx[:, j]] - s1).max(axis=1)
                thin |= dist[:, j] ** 2 - dist[:, 0] ** 2 < 2 * half * step
            nearest = np.where(thin, -1, nearest)
        out[r0:r1] = nearest.reshape(r1 - r0, nx)
    return out, others


def _remove_false_contacts(
    lab: np.ndarray, true_pairs: np.ndarray, candidates=None, max_rounds: int = 20
):
    """Redraw the pixels that make two non-neighbouring cells touch.

    ``lab`` holds seed index + 1 (0 = membrane) and is modified in place. A contact is a
    4-adjacency of two cells or two cells facing each other across one membrane pixel along
    a row or a column (the contacts :func:`segtopo.topology.neighbor_pairs` counts). Such
    false contacts only arise at vertices next to an edge shorter than about 2 px, where
    the pixel grid cannot draw the short edge. Without ``candidates`` the offending pixels
    become membrane (0). With ``candidates`` ((R, Y, X): second, third... nearest seed + 1,
    for cells that touch directly) an offending pixel takes the first candidate that is a
    true neighbour of every cell it touches. Only the few offending pixels are visited.
    """
    top = int(lab.max(initial=0)) + 1
    if candidates is not None:
        top = max(top, int(candidates.max(initial=0)) + 1)
    tp = np.sort(np.asarray(true_pairs, dtype=np.int64).reshape(-1, 2), axis=1) + 1
    codes = np.unique(tp[:, 0] * top + tp[:, 1])

    def is_true(a, b):
        a = np.asarray(a, np.int64)
        b = np.asarray(b, np.int64)
        ok = (a == b) | (a == 0) | (b == 0)
        return ok | np.isin(np.minimum(a, b) * top + np.maximum(a, b), codes)

    ny, nx = lab.shape
    views = [
        ((slice(None), slice(0, nx - 1)), (slice(None), slice(1, nx)), None),
        ((slice(0, ny - 1), slice(None)), (slice(1, ny), slice(None)), None),
        ((slice(None), slice(0, nx - 2)), (slice(None), slice(2, nx)),
         (slice(None), slice(1, nx - 1))),
        ((slice(0, ny - 2), slice(None)), (slice(2, ny), slice(None)),
         (slice(1, ny - 1), slice(None))),
    ]
    padded = np.zeros((ny + 2, nx + 2), lab.dtype)
    for _ in range(max_rounds):
        bad = np.zeros(lab.shape, bool)
        first = np.zeros(lab.shape, bool)  # one pixel of each false pair
        for sa, sb, sm in views:
            a, b = lab[sa], lab[sb]
            hit = (a > 0) & (b > 0) & (a != b)
            if sm is not None:
                hit &= lab[sm] == 0
            if not hit.any():
                continue
            false = np.zeros(hit.shape, bool)
            false[hit] = ~is_true(a[hit], b[hit])
            bad[sa] |= false
            bad[sb] |= false
            first[sa] |= false
        if not bad.any():
            break
        if candidates is None:
            lab[bad] = 0
            continue
        ys, xs = np.nonzero(first)
        padded[1:-1, 1:-1] = lab
        around = np.stack([padded[ys, xs + 1], padded[ys + 2, xs + 1],
                           padded[ys + 1, xs], padded[ys + 1, xs + 2]])
        new = lab[ys, xs].copy()
        done = np.zeros(len(ys), bool)
        for cand in candidates[:, ys, xs]:
            ok = ~done & is_true(cand[None, :], around).all(axis=0)
            new[ok] = cand[ok]
            done |= ok
        if not done.any():
            break
        lab[ys, xs] = new
    return lab


def _edge_touching(labels: np.ndarray) -> np.ndarray:
    """Boolean per label value: the cell touches the image edge (or an edge membrane pixel)."""
    edge = np.zeros(labels.shape, bool)
    edge[[0, -1], :] = True
    edge[:, [0, -1]] = True
    zero = labels == 0
    touching = ndi.binary_dilation(edge & zero, structure=np.ones((3, 3), bool)) | edge
    flag = np.zeros(int(labels.max(initial=0)) + 1, bool)
    flag[labels[touching]] = True
    flag[0] = False
    return flag


def _per_seed_topology(g: _Geometry, n: int, rect, eps: float):
    """Full and field-of-view-clipped neighbour counts, min edge, region-cut flag per seed."""
    real = g.length > eps
    full = np.bincount(g.pairs[real].ravel(), minlength=n)
    clipped_len = _clip_segments(g.seg_a, g.seg_b, rect)
    vis = real & (clipped_len > eps)
    in_view = np.bincount(g.pairs[vis].ravel(), minlength=n)
    # shortest edge, counting also the ridges too short to count as contacts, so that a
    # cell at a (near) four-fold vertex never looks resolvable
    shown = clipped_len > 0
    min_edge = np.full(n, np.inf)
    np.minimum.at(min_edge, g.pairs[shown, 0], g.length[shown])
    np.minimum.at(min_edge, g.pairs[shown, 1], g.length[shown])
    y0, y1, x0, x1 = rect
    tol = 1e-9
    outside = np.zeros(len(g.ridge_pts), bool)
    for v in (g.ridge_a, g.ridge_b):
        outside |= (
            (v[:, 0] < y0 - tol) | (v[:, 0] > y1 + tol)
            | (v[:, 1] < x0 - tol) | (v[:, 1] > x1 + tol)
        )
    cut = np.zeros(n + 1, bool)
    for side in (0, 1):
        p = g.ridge_pts[:, side]
        np.logical_or.at(cut, np.where(p >= 0, p, n), outside)
    return full, in_view, min_edge, cut[:n], clipped_len


def _tissue_from_points(points_img, box_img, shape, membrane_width, eps, order=None,
                        weights=None, geometry=None):
    """Rasterise seeds (image coordinates) and build the truth tables.

    ``weights`` (optional) make it a power diagram of the same structure, whose
    ``geometry`` (:func:`_geometry_power`) the caller has computed.
    Returns labels, truth, pairs, geometry and the seed index of each label (index 0 unused).
    """
    n = len(points_img)
    g = _geometry(points_img, box_img) if geometry is None else geometry
    rect = (0.0, shape[0] - 1.0, 0.0, shape[1] - 1.0)
    full, in_view, min_edge, cut, clipped_len = _per_seed_topology(g, n, rect, eps)
    nearest, others = _rasterize(points_img, shape, membrane_width, weights=weights)
    cand = None if membrane_width > 0 else others + 1
    lab = _remove_false_contacts(nearest + 1, g.pairs[g.length > eps], candidates=cand)
    nearest = lab - 1
    present = np.zeros(n, bool)
    present[nearest[nearest >= 0]] = True
    seeds_of_label = np.flatnonzero(present)
    if order is not None:  # a permutation of the labels
        seeds_of_label = seeds_of_label[order(len(seeds_of_label))]
    label_of_seed = np.zeros(n + 1, np.int64)  # index n <- membrane (-1)
    label_of_seed[seeds_of_label] = np.arange(1, len(seeds_of_label) + 1)
    labels = label_of_seed[nearest].astype(np.int32)
    k = len(seeds_of_label)
    flat = labels.ravel()
    area = np.bincount(flat, minlength=k + 1)[1:]
    yy, xx = np.indices(shape)
    cy = np.bincount(flat, yy.ravel(), minlength=k + 1)[1:] / np.maximum(area, 1)
    cx = np.bincount(flat, xx.ravel(), minlength=k + 1)[1:] / np.maximum(area, 1)
    touches = _edge_touching(labels)[1:]
    s = seeds_of_label
    is_border = cut[s] | touches
    nn = np.where(cut[s], in_view[s], full[s])
    truth = pd.DataFrame(
        {
            C.LABEL: np.arange(1, k + 1, dtype=np.int64),
            C.Y: cy,
            C.X: cx,
            C.AREA: area.astype(np.int64),
            C.N_NEIGHBORS: nn.astype(np.int64),
            MIN_EDGE_LENGTH: min_edge[s],
            C.IS_BORDER: is_border,
            SEED_Y: points_img[s, 0],
            SEED_X: points_img[s, 1],
        }
    )
    la = label_of_seed[g.pairs[:, 0]]
    lb = label_of_seed[g.pairs[:, 1]]
    ok = (la > 0) & (lb > 0) & (g.length > eps) & (clipped_len > eps)
    lo, hi = np.minimum(la[ok], lb[ok]), np.maximum(la[ok], lb[ok])
    order_ = np.lexsort((hi, lo))
    pairs = pd.DataFrame(
        {C.LABEL_A: lo[order_], C.LABEL_B: hi[order_], "length": clipped_len[ok][order_]}
    )
    return labels, truth, pairs, g, seeds_of_label, full
