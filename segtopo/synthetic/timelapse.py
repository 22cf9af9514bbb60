"""Proliferating time-lapses with a known division law (the *Time-lapses* section).

:func:`proliferating_timelapse` runs, frame by frame, divisions, motion and growth of the
seeds, rasterises each frame and builds the lineage tables (``_lineage``).

Imports: the ground floor (``segtopo._columns``, ``segtopo._validate``) and the modules
``results``, ``geometry`` and ``render`` of this package;
never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from segtopo import _columns as C
from segtopo._validate import InputError, check_positive
from segtopo.synthetic.geometry import (
    _check_diameter,
    _check_shape,
    _geometry,
    _geometry_power,
    _lloyd,
    _max_growth_weight,
    _tissue_from_points,
)
from segtopo.synthetic.render import DEFAULT_NOISE, render_membrane
from segtopo.synthetic.results import (
    DIVISION_COLUMNS,
    SEED_X,
    SEED_Y,
    T1_COLUMNS,
    TRACK_COLUMNS,
    SyntheticTimelapse,
)


def proliferating_timelapse(
    shape=(300, 360),
    *,
    n_frames: int = 10,
    cell_diameter: float = 24.0,
    sigma_A: float = 0.002,
    sigma_lambda: float = 0.4,
    drift=(0.6, 1.0),
    motility: float = 0.6,
    relax: float = 0.3,
    initial_relax: int = 4,
    membrane_width: float = 1.0,
    grow: bool = True,
    render: bool = True,
    noise: float = DEFAULT_NOISE,
    seed: int | None = 0,
    edge_epsilon: float = 0.01,
    junction_gain: tuple[float, float] | None = None,
    junction_fade: float = 0.0,
    fade_to: float = 0.1,
    mitotic_rounding: tuple[float, ...] | None = None,
    daughter_share: tuple[float, ...] = (0.85, 0.6),
) -> SyntheticTimelapse:
    """Return a proliferating Voronoi tissue drifting under the field of view.

    Model, per frame t-1 -> t: every cell, n-sided in frame t-1 (its true class over
    the whole tissue), divides with probability ``sigma_n = min(1, A exp(lambda n))``.
    A dividing cell's seed is replaced by two seeds on either side of its region's
    centroid along a random axis, at a distance ``0.35 r`` (r = radius of the mother's
    equivalent disc, capped so that the centroid stays closer to the daughters than to
    any other seed), so the daughters are neighbours and share the mother's area. The
    other seeds move a fraction ``relax`` towards their region's centroid (Lloyd
    relaxation) plus a Gaussian step of ``motility`` px rms per axis, so neighbour
    exchanges (T1) happen; then, with ``grow``, the tissue expands about its centre so
    the mean cell area stays constant; finally the whole tissue moves by ``drift``
    (dy, dx) px under the field of view. The tissue lives in a box larger than every
    field of view, so cells enter and leave the view at its edges.

    Parameters
    ----------
    shape : (int, int)
        Field of view (Y, X).
    n_frames : int
        Number of frames (>= 2).
    cell_diameter : float
        Equivalent-circle diameter of the mean cell (px).
    sigma_A, sigma_lambda : float
        The division law ``sigma_n = min(1, sigma_A exp(sigma_lambda n))`` per frame.
    drift : (float, float)
        Global shift of the tissue per frame (dy, dx) in px.
    motility : float
        Random step of every seed per frame, px rms per axis.
    relax : float
        Fraction of the way to its region's centroid a seed moves per frame, in [0, 1].
    initial_relax : int
        Lloyd iterations applied to the random seeds of frame 0.
    membrane_width : float
        Membrane width in the label images (0 = cells touch).
    grow : bool
        Expand the tissue after divisions so the density stays constant.
    render : bool
        Also render noisy membrane frames (``images``) with :func:`render_membrane`.
    noise : float
        ``noise`` passed to :func:`render_membrane`.
    seed : int or None
        Seed of ``numpy.random.default_rng``.
    edge_epsilon : float
        Voronoi edges shorter than this (px) are not counted.
    junction_gain, junction_fade : optional
        Junction flicker of the rendered frames, passed to :func:`render_membrane`: every
        junction's brightness drawn anew per frame in ``junction_gain`` (e.g. (0.4, 1.0)),
        and a fraction ``junction_fade`` of them (e.g. 0.06) faded to ``fade_to`` x their
        brightness for the frame.
    mitotic_rounding : tuple of float, optional
        Mitotic rounding, as real epithelial cells show it before they divide: the area
        of a mother, over its area without rounding, in the last frames before its
        division (the last factor is the frame just before), e.g. ``(1.4, 2.0, 3.0)``:
        growing over three frames to 3 x. The mother grows as a cell of a power diagram
        (its seed weighted), at its neighbours' expense, only as far as it can without
        changing who meets whom anywhere in the tissue (a larger weight is cut to 0.9 x
        the first change), so every cell keeps its true class and the division law holds
        exactly as without rounding; mothers whose edges limit that stay smaller. None =
        no rounding (the cells divide as ordinary cells).
    daughter_share : tuple of float
        With ``mitotic_rounding``: the share of the rounded mother's area that the two
        daughters hold together in their first frames (they fill most of the rounded
        mother, then shrink back to their own size); never below their own area.

    Cells enter and leave the view at its edges throughout (the tissue drifts under the
    view and is larger than it); a cell that comes back starts a new track.

    Returns
    -------
    SyntheticTimelapse
        ``labels`` (T, Y, X) int32, ``images`` (T, Y, X) uint16 or None, and the tables
        ``tracks`` (frame, label, track_id, parent_track_id, y, x, area, n_neighbors,
        is_border, min_edge_length), ``divisions`` (frame, parent_track_id, daughter_a,
        daughter_b, mother_n_neighbors, mother_frame, y, x), ``t1`` (frame, track_a,
        track_b, kind) and ``law`` (dict).

    Examples
    --------
    >>> m = proliferating_timelapse((120, 150), n_frames=3, cell_diameter=20, render=False)
    >>> m.labels.shape
    (3, 120, 150)
    """
    shape = _check_shape(shape)
    d = _check_diameter(cell_diameter, shape)
    (n_frames, sigma_A, sigma_lambda, drift, motility, relax, initial_relax,
     membrane_width) = _check_timelapse_options(n_frames, sigma_A, sigma_lambda, drift,
                                                motility, relax, initial_relax, membrane_width)

    rounding = _check_rounding(mitotic_rounding, daughter_share)
    ss = np.random.SeedSequence(seed)
    if rounding is None:
        rng, rng_render = (np.random.default_rng(s) for s in ss.spawn(2))
        rng_order = rng
    else:  # the seeds' run first, then the frames: the label order draws its own stream
        rng, rng_render, rng_order = (np.random.default_rng(s) for s in ss.spawn(3))
    mean_area = np.pi * d * d / 4
    pts, box = _initial_seeds(rng, shape, d, drift, n_frames, mean_area, initial_relax)
    n0 = len(pts)
    ident = np.arange(1, n0 + 1)  # one identity per seed ("cell id"), never reused
    next_id = n0 + 1

    frames_labels = []
    rows = []  # per-frame cell tables, keyed by cell id
    pair_rows = []  # per-frame true neighbour pairs (full geometry), keyed by cell id
    events = []  # per frame: (frame, mother id, daughter a id, daughter b id) arrays
    seeds = []  # with rounding: the seeds of every frame, drawn before any frame
    geo_prev = None
    for t in range(n_frames):
        if t > 0:
            pts, ident, next_id, box, divided = _next_seeds(
                rng, t, pts, ident, next_id, box, geo_prev, sigma_A=sigma_A,
                sigma_lambda=sigma_lambda, relax=relax, motility=motility, grow=grow,
                mean_area=mean_area)
            if divided is not None:
                events.append(divided)
        if rounding is not None:
            seeds.append((pts, ident, box))
            geo_prev = _frame_geometry(t, pts, box, drift, edge_epsilon)
            continue
        labels, cells_t, pairs_t, geo_prev = _frame_truth(
            rng_order, t, pts, ident, box, drift, shape, membrane_width, edge_epsilon)
        frames_labels.append(labels)
        rows.append(cells_t)
        pair_rows.append(pairs_t)
    ev = np.concatenate(events) if events else np.zeros((0, 4), np.int64)
    # the room the daughters have, so that no mother grows larger than they can fill
    room = {}
    for t, (pts, ident, box) in enumerate(seeds):
        room.update({m: a / rounding[1][0] if rounding[1] else np.inf for m, a in
                     _daughter_room(t, pts, box, ident, ev, drift).items()})
    rounded_area = {}  # mother id -> its grown area (the latest frame before division)
    for t, (pts, ident, box) in enumerate(seeds):
        grown = _rounding_factors(t, ident, ev, *rounding)
        labels, cells_t, pairs_t, _ = _frame_truth(
            rng_order, t, pts, ident, box, drift, shape, membrane_width, edge_epsilon,
            grown=grown, rounded_area=rounded_area, room=room)
        frames_labels.append(labels)
        rows.append(cells_t)
        pair_rows.append(pairs_t)

    cells = pd.concat(rows, ignore_index=True)
    tracks, divisions, t1, neighbors = _lineage(cells, ev, pd.concat(pair_rows), n_frames)
    images = None
    if render:
        seeds = rng_render.integers(0, 2**31, n_frames)
        images = np.stack(
            [render_membrane(lab, noise=noise, seed=int(sd), junction_gain=junction_gain,
                             junction_fade=junction_fade, fade_to=fade_to)
             for lab, sd in zip(frames_labels, seeds, strict=True)]
        )
    law = {
        "A": sigma_A,
        "lambda": sigma_lambda,
        "formula": "sigma_n = min(1, A * exp(lambda * n)) per frame; n = true class of the "
        "mother (whole tissue) in the frame before the division",
        "cell_diameter": d, "drift": drift.tolist(), "motility": motility, "relax": relax,
        "grow": bool(grow), "noise": noise, "seed": seed, "n_frames": n_frames,
        "shape": list(shape),
    }
    if junction_gain is not None or junction_fade:
        law.update(junction_gain=list(junction_gain) if junction_gain is not None else None,
                   junction_fade=junction_fade, fade_to=fade_to)
    if rounding is not None:
        law.update(mitotic_rounding=list(rounding[0]), daughter_share=list(rounding[1]))
    return SyntheticTimelapse(
        np.stack(frames_labels), images, tracks, divisions, t1, neighbors, law
    )


def _check_timelapse_options(n_frames, sigma_A, sigma_lambda, drift, motility, relax,
                             initial_relax, membrane_width):
    """The options of :func:`proliferating_timelapse`, checked and converted."""
    n_frames = int(check_positive(n_frames, name="n_frames"))
    if n_frames < 2:
        raise InputError(f"n_frames must be >= 2 for a time-lapse, got {n_frames}")
    sigma_A = check_positive(sigma_A, name="sigma_A", allow_zero=True)
    sigma_lambda = float(sigma_lambda)
    if not np.isfinite(sigma_lambda):
        raise InputError(f"sigma_lambda must be a finite number, got {sigma_lambda!r}")
    try:
        drift = np.asarray(drift, dtype=float).reshape(2)
    except (TypeError, ValueError):
        raise InputError(f"drift must be a pair (dy, dx) of numbers, got {drift!r}") from None
    if not np.all(np.isfinite(drift)):
        raise InputError(f"drift must be finite, got {drift.tolist()}")
    motility = check_positive(motility, name="motility", allow_zero=True)
    relax = check_positive(relax, name="relax", allow_zero=True)
    if relax > 1:
        raise InputError(
            f"relax must be in [0, 1] (fraction of the way to the centroid), got {relax}"
        )
    initial_relax = int(check_positive(initial_relax, name="initial_relax", allow_zero=True))
    membrane_width = check_positive(membrane_width, name="membrane_width", allow_zero=True)
    return (n_frames, sigma_A, sigma_lambda, drift, motility, relax, initial_relax,
            membrane_width)


def _check_rounding(mitotic_rounding, daughter_share):
    """``(rounding factors, daughter shares)`` as tuples of floats, or None (no rounding)."""
    if mitotic_rounding is None:
        return None
    out = []
    for name, v, lo in (("mitotic_rounding", mitotic_rounding, 1.0),
                        ("daughter_share", daughter_share, 0.0)):
        try:
            v = tuple(float(x) for x in v)
        except (TypeError, ValueError):
            raise InputError(f"{name} must be a tuple of numbers, got {v!r}") from None
        if not all(np.isfinite(x) and x >= lo for x in v) or (lo > 0 and not v):
            raise InputError(f"{name} must hold numbers >= {lo:g}, got {v!r}; e.g. "
                             + ("(1.4, 2.0, 3.0)" if lo > 0 else "(0.85, 0.6)"))
        out.append(v)
    return tuple(out)


def _rounding_factors(t, ident, events, rounding, shares):
    """Cells of frame ``t`` to grow: ``(ids, factor, kind)``.

    ``kind`` 0: a mother ``k`` frames before its division (factor ``rounding[-k]``, over
    its own area); 1: a daughter ``k`` frames after it (``shares[k]``: the share of the
    rounded mother's area both daughters hold together).
    """
    ids, fac, kind, mothers = [], [], [], []
    frame, mid, da, db = (events[:, i] for i in range(4)) if len(events) else ([],) * 4
    for k, f in enumerate(reversed(rounding), start=1):
        sel = np.asarray(frame) == t + k
        ids.append(np.asarray(mid)[sel])
        fac.append(np.full(int(sel.sum()), f))
        kind.append(np.zeros(int(sel.sum()), np.int64))
        mothers.append(np.asarray(mid)[sel])
    for k, f in enumerate(shares):
        sel = np.asarray(frame) == t - k
        for d in (da, db):
            ids.append(np.asarray(d)[sel])
            fac.append(np.full(int(sel.sum()), f))
            kind.append(np.ones(int(sel.sum()), np.int64))
            mothers.append(np.asarray(mid)[sel])
    ids = np.concatenate(ids).astype(np.int64)
    present = np.isin(ids, ident)
    return (ids[present], np.concatenate(fac)[present], np.concatenate(kind)[present],
            np.concatenate(mothers).astype(np.int64)[present])


def _grow_weights(pts, box, ident, grown, rounded_area, room=None):
    """Power weights of the seeds for the growth in ``grown`` (see :func:`_rounding_factors`).

    A weight ``w = 4 r**2 (sqrt(f) - 1)`` (r the cell's radius) grows a lone round cell by
    f; it is cut to 0.9 x the largest weight that keeps the diagram's structure (for two
    sister daughters, the smaller of theirs, so they stay alike), corrected once from the
    area it gave, and halved where it still changed the structure. ``rounded_area`` maps
    a mother id to its grown area in the frame before the division (the daughters hold a
    share of it); ``room`` to the most the two daughters can hold (the mother grows no
    larger than they can fill). Returns the weights, the geometry, and the areas of the
    grown cells (id -> area).
    """
    ids, fac, kind, moth = grown
    order = np.argsort(ident)
    idx = order[np.searchsorted(ident, ids, sorter=order)]
    g0 = _geometry(pts, box)
    base = g0.area[idx]
    target = fac * base
    cap = 0.9 * _max_growth_weight(pts, box, idx)
    daughter = kind == 1
    for m in np.unique(moth[daughter]).tolist():
        pair = daughter & (moth == m)
        cap[pair] = cap[pair].min()
        both = base[pair].sum()
        ra = rounded_area.get(int(m), both / fac[pair][0])
        target[pair] = base[pair] * max(fac[pair][0] * ra / both, 1.0)
    if room:
        mother = kind == 0
        lim = np.array([room.get(int(i), np.inf) for i in ids[mother]])
        target[mother] = np.maximum(np.minimum(target[mother], lim), base[mother])
    weights = np.zeros(len(pts))
    ratio = target / base
    weights[idx] = np.minimum(4 * base / np.pi * (np.sqrt(ratio) - 1), cap)
    g, bad = _geometry_power(pts, box, weights)
    got = g.area[idx] / base
    corr = np.where(got > 1.0 + 1e-6, (ratio - 1) / np.maximum(got - 1, 1e-6), 1.0)
    weights[idx] = np.minimum(weights[idx] * np.clip(corr, 0.5, 2.0), cap)
    g, bad = _geometry_power(pts, box, weights)
    for _ in range(8):
        if not bad.size:
            break
        near = np.unique(np.concatenate([bad, g.pairs[np.isin(g.pairs, bad).any(axis=1)]
                                         .ravel()]))
        weights[near] *= 0.5
        g, bad = _geometry_power(pts, box, weights)
    if bad.size:  # give up growing there
        weights[bad] = 0.0
        g, bad = _geometry_power(pts, box, weights)
    return weights, g, dict(zip(ident[idx].tolist(), g.area[idx].tolist(), strict=True))


def _daughter_room(t, pts, box, ident, events, drift):
    """The most area the two daughters of each division at frame ``t`` can hold together.

    Both grown by the largest weight that keeps the structure (see :func:`_grow_weights`):
    ``{mother id: area}``.
    """
    sel = events[:, 0] == t if len(events) else np.zeros(0, bool)
    if not sel.any():
        return {}
    off = t * drift
    box_img = (box[0] + off[0], box[1] + off[0], box[2] + off[1], box[3] + off[1])
    ev = events[sel]
    ids = np.concatenate([ev[:, 2], ev[:, 3]])
    moth = np.concatenate([ev[:, 1], ev[:, 1]])
    present = np.isin(ids, ident)
    grown = (ids[present], np.full(int(present.sum()), 1e6), np.ones(int(present.sum()),
                                                                     np.int64), moth[present])
    _, _, areas = _grow_weights(pts + off, box_img, ident, grown, {})
    room = {}
    for d, m in zip(grown[0].tolist(), grown[3].tolist(), strict=True):
        room[m] = room.get(m, 0.0) + areas[d]
    return room


def _frame_geometry(t, pts, box, drift, eps):
    """Frame ``t``'s Voronoi geometry in tissue coordinates and its full classes."""
    off = t * drift
    box_img = (box[0] + off[0], box[1] + off[0], box[2] + off[1], box[3] + off[1])
    g = _geometry(pts + off, box_img)
    full = np.bincount(g.pairs[g.length > eps].ravel(), minlength=len(pts))
    g.centroid = g.centroid - off
    return g, full


def _initial_seeds(rng, shape, d, drift, n_frames, mean_area, initial_relax):
    """The seeds of frame 0 (random, Lloyd-relaxed) and the box, in tissue coordinates."""
    # tissue coordinates: image = tissue + t * drift. The box covers every view + padding.
    pad = 3.0 * d
    ys = [-t * drift[0] for t in range(n_frames)]
    xs = [-t * drift[1] for t in range(n_frames)]
    box = [min(ys) - pad, max(ys) + shape[0] - 1 + pad, min(xs) - pad, max(xs) + shape[1] - 1 + pad]
    n0 = max(3, int(round((box[1] - box[0]) * (box[3] - box[2]) / mean_area)))
    pts = np.c_[rng.uniform(box[0], box[1], n0), rng.uniform(box[2], box[3], n0)]
    pts = _lloyd(pts, tuple(box), initial_relax)
    return pts, box


def _next_seeds(rng, t, pts, ident, next_id, box, geo_prev, *, sigma_A, sigma_lambda, relax,
                motility, grow, mean_area):
    """Seeds of frame ``t`` from those of ``t - 1``: divisions, motion, growth.

    Returns ``(pts, ident, next_id, box, events)``, ``events`` the (frame, mother id,
    daughter a id, daughter b id) rows of this frame's divisions (None when none).
    """
    g, full_prev = geo_prev
    n = len(pts)
    p_div = np.minimum(1.0, sigma_A * np.exp(sigma_lambda * full_prev))
    divide = rng.random(n) < p_div
    # everyone moves: partial Lloyd relaxation + random motility
    cen = np.where(np.isfinite(g.centroid), g.centroid, pts)
    moved = pts + relax * (cen - pts) + motility * rng.standard_normal((n, 2))
    keep = ~divide
    mothers = np.flatnonzero(divide)
    pts, ident_new = moved[keep], ident[keep]
    events = None
    if len(mothers):
        c = cen[mothers]
        r = np.sqrt(np.maximum(g.area[mothers], 1e-9) / np.pi)
        dist_other = (
            cKDTree(pts).query(c, k=1)[0] if len(pts) else np.full(len(mothers), np.inf)
        )
        delta = np.minimum(0.35 * r, 0.4 * dist_other)
        ang = rng.uniform(0, np.pi, len(mothers))
        u = np.c_[np.cos(ang), np.sin(ang)] * delta[:, None]
        ids_a = next_id + 2 * np.arange(len(mothers))
        ids_b = ids_a + 1
        next_id += 2 * len(mothers)
        mid = ident[mothers]
        pts = np.concatenate([pts, c - u, c + u])
        ident_new = np.concatenate([ident_new, ids_a, ids_b])
        events = np.c_[np.full(len(mothers), t), mid, ids_a, ids_b]
    ident = ident_new
    if grow and len(mothers):
        area_box = (box[1] - box[0]) * (box[3] - box[2])
        s = np.sqrt(len(pts) * mean_area / area_box)
        if s > 1:
            cy, cx = (box[0] + box[1]) / 2, (box[2] + box[3]) / 2
            pts = (pts - [cy, cx]) * s + [cy, cx]
            box = [cy + (box[0] - cy) * s, cy + (box[1] - cy) * s,
                   cx + (box[2] - cx) * s, cx + (box[3] - cx) * s]
    # keep seeds inside the box (motility could push one out)
    pts[:, 0] = np.clip(pts[:, 0], box[0] + 1e-6, box[1] - 1e-6)
    pts[:, 1] = np.clip(pts[:, 1], box[2] + 1e-6, box[3] - 1e-6)
    return pts, ident, next_id, box, events


def _frame_truth(rng, t, pts, ident, box, drift, shape, membrane_width, edge_epsilon,
                 grown=None, rounded_area=None, room=None):
    """Frame ``t`` drawn from its seeds: labels, cell rows, true pairs and its geometry.

    The geometry comes back in tissue coordinates, with the full-tissue classes, as
    ``(g, full)`` for the divisions of the next frame. ``grown`` (from
    :func:`_rounding_factors`) grows cells as a power diagram of the same structure;
    ``rounded_area`` (a dict, updated) keeps the mothers' grown areas.
    """
    off = t * drift
    box_img = (box[0] + off[0], box[1] + off[0], box[2] + off[1], box[3] + off[1])
    weights = geometry = None
    if grown is not None and len(grown[0]):
        weights, geometry, areas = _grow_weights(
            pts + off, box_img, ident, grown,
            rounded_area if rounded_area is not None else {}, room)
        if rounded_area is not None:  # the mothers' grown areas
            rounded_area.update({i: areas[i] for i, k in zip(grown[0].tolist(), grown[2],
                                                              strict=True) if k == 0})
    labels, truth, _, g, seeds_of_label, full = _tissue_from_points(
        pts + off, box_img, shape, membrane_width, edge_epsilon, order=rng.permutation,
        weights=weights, geometry=geometry,
    )
    cells = truth.drop(columns=[SEED_Y, SEED_X]).assign(
        **{C.FRAME: t, "cell": ident[seeds_of_label]}
    )
    real = g.length > edge_epsilon
    pa, pb = ident[g.pairs[real, 0]], ident[g.pairs[real, 1]]
    pairs = pd.DataFrame({C.FRAME: t, "a": np.minimum(pa, pb), "b": np.maximum(pa, pb),
                          "length": g.length[real]})
    g.centroid = g.centroid - off  # back to tissue coordinates for the next step
    return labels, cells, pairs, (g, full)


def _lineage(cells: pd.DataFrame, events: np.ndarray, pairs: pd.DataFrame, n_frames: int):
    """Turn per-frame cell ids into CTC tracks, divisions, T1 events and neighbour tables."""
    cells = cells.sort_values(["cell", C.FRAME], kind="stable").reset_index(drop=True)
    # a track = a maximal run of consecutive frames of one cell id (a cell that leaves the
    # view and comes back starts a new track without parent)
    new_run = cells["cell"].ne(cells["cell"].shift()) | cells[C.FRAME].diff().ne(1)
    cells[C.TRACK_ID] = np.cumsum(new_run.to_numpy()).astype(np.int64)
    key = cells[["cell", C.FRAME, C.TRACK_ID]]

    ev = pd.DataFrame(events.astype(np.int64), columns=[C.FRAME, "m", "da", "db"])
    ev["mother_frame"] = ev[C.FRAME] - 1
    mother = cells[["cell", C.FRAME, C.TRACK_ID, C.N_NEIGHBORS, C.Y, C.X]].rename(
        columns={"cell": "m", C.FRAME: "mother_frame", C.TRACK_ID: C.PARENT_TRACK_ID,
                 C.N_NEIGHBORS: "mother_n_neighbors"}
    )
    ev = ev.merge(mother, on=["m", "mother_frame"], how="inner")
    for col, name in (("da", "ta"), ("db", "tb")):
        ev = ev.merge(
            key.rename(columns={"cell": col, C.TRACK_ID: name}), on=[col, C.FRAME], how="inner"
        )
    ev["daughter_a"] = np.minimum(ev["ta"], ev["tb"])
    ev["daughter_b"] = np.maximum(ev["ta"], ev["tb"])
    divisions = (
        ev[list(DIVISION_COLUMNS)]
        .astype({c: np.int64 for c in DIVISION_COLUMNS if c not in (C.Y, C.X)})
        .sort_values([C.FRAME, C.PARENT_TRACK_ID])
        .reset_index(drop=True)
    )
    parent_of = pd.concat(
        [divisions.set_index("daughter_a")[C.PARENT_TRACK_ID],
         divisions.set_index("daughter_b")[C.PARENT_TRACK_ID]]
    )
    cells[C.PARENT_TRACK_ID] = (
        cells[C.TRACK_ID].map(parent_of).fillna(0).astype(np.int64)
    )
    tracks = (
        cells.sort_values([C.FRAME, C.LABEL], kind="stable")
        .reset_index(drop=True)[list(TRACK_COLUMNS)]
    )

    # true neighbour pairs between cells in view, as track ids
    nb = pairs.merge(key.rename(columns={"cell": "a", C.TRACK_ID: "ta"}), on=["a", C.FRAME])
    nb = nb.merge(key.rename(columns={"cell": "b", C.TRACK_ID: "tb"}), on=["b", C.FRAME])
    neighbors = pd.DataFrame(
        {C.FRAME: nb[C.FRAME].astype(np.int64),
         "track_a": np.minimum(nb["ta"], nb["tb"]).astype(np.int64),
         "track_b": np.maximum(nb["ta"], nb["tb"]).astype(np.int64),
         "length": nb["length"].astype(float)}
    ).sort_values([C.FRAME, "track_a", "track_b"]).reset_index(drop=True)

    # T1: changes of neighbour pairs between tracks present in both frames (a track that
    # continues from t-1 to t neither divides nor is born across the interval)
    t1_parts = []
    by_frame = dict(tuple(neighbors.groupby(C.FRAME)))
    tracks_in = {f: set(g[C.TRACK_ID]) for f, g in tracks.groupby(C.FRAME)}
    empty = neighbors.iloc[:0]
    for t in range(1, n_frames):
        both = np.array(sorted(tracks_in.get(t - 1, set()) & tracks_in.get(t, set())))
        old = by_frame.get(t - 1, empty)
        new = by_frame.get(t, empty)
        old = old[old["track_a"].isin(both) & old["track_b"].isin(both)]
        new = new[new["track_a"].isin(both) & new["track_b"].isin(both)]
        m = old[["track_a", "track_b"]].merge(
            new[["track_a", "track_b"]], how="outer", indicator=True
        )
        m = m[m["_merge"] != "both"]
        t1_parts.append(
            pd.DataFrame({C.FRAME: t, "track_a": m["track_a"], "track_b": m["track_b"],
                          "kind": np.where(m["_merge"] == "right_only", "gained", "lost")})
        )
    t1 = pd.concat(t1_parts, ignore_index=True) if t1_parts else pd.DataFrame(
        columns=list(T1_COLUMNS)
    )
    t1 = (
        t1.astype({C.FRAME: np.int64, "track_a": np.int64, "track_b": np.int64})
        .astype({"kind": object})
        .sort_values([C.FRAME, "track_a", "track_b"])
        .reset_index(drop=True)[list(T1_COLUMNS)]
    )
    return tracks, divisions, t1, neighbors
