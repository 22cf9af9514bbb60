"""Single synthetic tissues (hexagonal lattices, seeded Voronoi tissues) and their scoring.

Imports: the ground floor (``segtopo._columns``, ``segtopo._validate``), the earlier stage
``segtopo.topology`` (to score a segmentation) and ``segtopo.synthetic.results`` /
``.geometry``; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np

from segtopo import _columns as C
from segtopo._validate import check_labels, check_positive
from segtopo.synthetic.geometry import _check_diameter, _check_shape, _lloyd, _tissue_from_points
from segtopo.synthetic.results import MIN_EDGE_LENGTH, SyntheticTissue


def hexagonal_tissue(
    shape=(240, 300),
    *,
    cell_diameter: float = 20.0,
    membrane: bool = True,
    offset=(0.31, 0.17),
    edge_epsilon: float = 0.01,
) -> SyntheticTissue:
    """Return a honeycomb of regular hexagons (pointy side up along y).

    Parameters
    ----------
    shape : (int, int)
        Image shape (Y, X).
    cell_diameter : float
        Equivalent-circle diameter of a cell in pixels (cell area = pi d^2 / 4).
    membrane : bool
        True: cells separated by a 1-pixel membrane line (label 0); False: cells touch.
    offset : (float, float)
        Position of one lattice seed (y, x), in pixels; the default is off the pixel grid
        so that no pixel centre is exactly equidistant from two seeds.
    edge_epsilon : float
        Voronoi edges shorter than this (px) are not counted.

    Returns
    -------
    SyntheticTissue
        ``labels`` (Y, X) int32, ``truth`` (every interior cell has ``n_neighbors`` 6 and
        ``min_edge_length`` = side of the hexagon = lattice spacing / sqrt(3)), ``pairs``.

    Examples
    --------
    >>> t = hexagonal_tissue((120, 150), cell_diameter=20)
    >>> sorted(set(t.truth.n_neighbors[~t.truth.is_border]))
    [6]
    """
    shape = _check_shape(shape)
    d = _check_diameter(cell_diameter, shape)
    # hexagon area sqrt(3)/2 a^2 = pi d^2 / 4, a = distance between neighbouring seeds
    a = d * np.sqrt(np.pi / (2 * np.sqrt(3)))
    dy = a * np.sqrt(3) / 2
    pad = 2.5 * a
    oy, ox = float(offset[0]), float(offset[1])
    rows = np.arange(np.floor((-pad - oy) / dy), np.ceil((shape[0] + pad - oy) / dy) + 1)
    cols = np.arange(np.floor((-pad - ox) / a) - 1, np.ceil((shape[1] + pad - ox) / a) + 2)
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    py = oy + rr * dy
    px = ox + (cc + 0.5 * (rr % 2)) * a
    pts = np.c_[py.ravel(), px.ravel()]
    box = (pts[:, 0].min() - dy / 2, pts[:, 0].max() + dy / 2,
           pts[:, 1].min() - a / 2, pts[:, 1].max() + a / 2)
    labels, truth, pairs, *_ = _tissue_from_points(
        pts, box, shape, 1.0 if membrane else 0.0, edge_epsilon
    )
    return SyntheticTissue(labels, truth, pairs)


def voronoi_tissue(
    shape=(300, 360),
    *,
    cell_diameter: float = 20.0,
    relax: int = 2,
    seed: int | None = 0,
    membrane_width: float = 1.0,
    edge_epsilon: float = 0.01,
) -> SyntheticTissue:
    """Return a Voronoi tissue of random seeds relaxed by Lloyd iterations.

    Seeds are drawn uniformly in a box that extends ``2 * cell_diameter`` beyond the image
    on every side, then moved ``relax`` times to the centroids of their Voronoi regions.
    ``relax=0`` is a Poisson-Voronoi tessellation (about 30 % hexagons); ``relax=2``
    (default) gives about 41 % hexagons (measured over 10 seeds: 41 +- 3 %), 4-9 sided
    cells and a CEDH close to real epithelia; more iterations approach a honeycomb.
    With the default 1-px membrane, every interior cell whose edges are all longer than
    4 px has exactly its true class in the label image (tested over many seeds and cell
    sizes); about half of the interior cells qualify at ``cell_diameter=20``.

    Parameters
    ----------
    shape : (int, int)
        Image shape (Y, X).
    cell_diameter : float
        Equivalent-circle diameter of the mean cell in pixels (mean area = pi d^2 / 4).
    relax : int
        Number of Lloyd iterations.
    seed : int or None
        Seed of ``numpy.random.default_rng``.
    membrane_width : float
        Width of the membrane lines (label 0) in pixels; 0 = cells touch directly.
    edge_epsilon : float
        Voronoi edges shorter than this (px) are not counted (numerical degeneracy).

    Returns
    -------
    SyntheticTissue
        ``labels`` (Y, X) int32 and ``truth`` with columns label, y, x, area,
        n_neighbors, min_edge_length, is_border, seed_y, seed_x; ``pairs`` with
        label_a, label_b, length.

    Examples
    --------
    >>> t = voronoi_tissue((200, 260), cell_diameter=20, seed=1)
    >>> t.labels.shape, t.labels.dtype.name
    ((200, 260), 'int32')
    >>> bool((t.truth.n_neighbors[~t.truth.is_border] >= 3).all())
    True
    """
    shape = _check_shape(shape)
    d = _check_diameter(cell_diameter, shape)
    relax = int(check_positive(relax, name="relax", allow_zero=True))
    membrane_width = check_positive(membrane_width, name="membrane_width", allow_zero=True)
    rng = np.random.default_rng(seed)
    pad = 2.0 * d
    box = (-pad, shape[0] - 1 + pad, -pad, shape[1] - 1 + pad)
    n = max(3, int(round((box[1] - box[0]) * (box[3] - box[2]) / (np.pi * d * d / 4))))
    pts = np.c_[rng.uniform(box[0], box[1], n), rng.uniform(box[2], box[3], n)]
    pts = _lloyd(pts, box, relax)
    labels, truth, pairs, *_ = _tissue_from_points(pts, box, shape, membrane_width, edge_epsilon)
    return SyntheticTissue(labels, truth, pairs)


def score_polygon_classes(labels, tissue: SyntheticTissue, *, min_edge: float = 4.0) -> dict:
    """Score how many qualifying true cells a label image gives their exact polygon class.

    Qualifying cells are interior in the truth (``~is_border``) with every true edge longer
    than ``min_edge`` pixels. A cell gets its class when the labelled cell overlapping it
    most has IoU > 0.5 with it and its ``segtopo.topology.cell_table`` ``n_neighbors`` equals
    the true class.

    Parameters
    ----------
    labels : (M, N) ndarray of int
        A segmentation of the tissue's image (0 = background / membrane).
    tissue : SyntheticTissue
        The truth.
    min_edge : float
        Edge length (pixels) from which a cell qualifies.

    Returns
    -------
    dict
        ``cells`` (qualifying), ``ok`` (exact class), ``nomatch`` (no cell at IoU > 0.5),
        ``more`` / ``fewer`` (matched, too many / too few sides) and ``share`` = ok / cells.
    """
    from scipy import sparse

    from segtopo.topology import cell_table

    g = tissue.labels.ravel().astype(np.int64)
    p = check_labels(labels).ravel().astype(np.int64)
    keep = (g > 0) & (p > 0)
    inter = sparse.coo_matrix(
        (np.ones(int(keep.sum())), (g[keep], p[keep])), shape=(g.max() + 1, p.max() + 1)
    ).tocsr()
    best = np.asarray(inter.argmax(axis=1)).ravel()
    overlap = np.asarray(inter.max(axis=1).todense()).ravel()
    area_g = np.bincount(g, minlength=g.max() + 1)
    area_p = np.bincount(p, minlength=p.max() + 1)
    iou = overlap / np.maximum(area_g + area_p[best] - overlap, 1)
    cells = cell_table(labels)
    n_pred = np.zeros(p.max() + 1, np.int64)
    n_pred[cells[C.LABEL].to_numpy()] = cells[C.N_NEIGHBORS].to_numpy()
    truth = tissue.truth
    qualify = (truth[MIN_EDGE_LENGTH] > min_edge) & ~truth[C.IS_BORDER]
    lab = truth.loc[qualify, C.LABEL].to_numpy()
    diff = n_pred[best[lab]] - truth.loc[qualify, C.N_NEIGHBORS].to_numpy()
    match = iou[lab] > 0.5
    ok = int((match & (diff == 0)).sum())
    return {"cells": len(lab), "ok": ok, "nomatch": int((~match).sum()),
            "more": int((match & (diff > 0)).sum()), "fewer": int((match & (diff < 0)).sum()),
            "share": ok / len(lab) if len(lab) else float("nan")}
