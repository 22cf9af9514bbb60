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
from segtopo.synthetic.geometry import _check_diameter, _check_shape, _lloyd, _tissue_from_points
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

    ss = np.random.SeedSequence(seed)
    rng, rng_render = (np.random.default_rng(s) for s in ss.spawn(2))
    mean_area = np.pi * d * d / 4
    pts, box = _initial_seeds(rng, shape, d, drift, n_frames, mean_area, initial_relax)
    n0 = len(pts)
    ident = np.arange(1, n0 + 1)  # one identity per seed ("cell id"), never reused
    next_id = n0 + 1

    frames_labels = []
    rows = []  # per-frame cell tables, keyed by cell id
    pair_rows = []  # per-frame true neighbour pairs (full geometry), keyed by cell id
    events = []  # per frame: (frame, mother id, daughter a id, daughter b id) arrays
    geo_prev = None
    for t in range(n_frames):
        if t > 0:
            pts, ident, next_id, box, divided = _next_seeds(
                rng, t, pts, ident, next_id, box, geo_prev, sigma_A=sigma_A,
                sigma_lambda=sigma_lambda, relax=relax, motility=motility, grow=grow,
                mean_area=mean_area)
            if divided is not None:
                events.append(divided)
        labels, cells_t, pairs_t, geo_prev = _frame_truth(
            rng, t, pts, ident, box, drift, shape, membrane_width, edge_epsilon)
        frames_labels.append(labels)
        rows.append(cells_t)
        pair_rows.append(pairs_t)

    cells = pd.concat(rows, ignore_index=True)
    ev = np.concatenate(events) if events else np.zeros((0, 4), np.int64)
    tracks, divisions, t1, neighbors = _lineage(cells, ev, pd.concat(pair_rows), n_frames)
    images = None
    if render:
        seeds = rng_render.integers(0, 2**31, n_frames)
        images = np.stack(
            [render_membrane(lab, noise=noise, seed=int(sd))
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


def _frame_truth(rng, t, pts, ident, box, drift, shape, membrane_width, edge_epsilon):
    """Frame ``t`` drawn from its seeds: labels, cell rows, true pairs and its geometry.

    The geometry comes back in tissue coordinates, with the full-tissue classes, as
    ``(g, full)`` for the divisions of the next frame.
    """
    off = t * drift
    box_img = (box[0] + off[0], box[1] + off[0], box[2] + off[1], box[3] + off[1])
    labels, truth, _, g, seeds_of_label, full = _tissue_from_points(
        pts + off, box_img, shape, membrane_width, edge_epsilon, order=rng.permutation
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
