"""Simulation snapshots -> the tables and label images of the image pipeline.

A simulation's frames become a ``tracks`` table (one row per cell per frame),
a ``divisions`` table and a ``t1`` table in exactly the formats the tracking
stage produces, so that CEDH, sigma_n and a_n^+/a_n^- come from
:mod:`segtopo.stats` unchanged. Positions and areas are given in pixels of the
rasterised frames (``pixel_size`` simulation units per pixel), whose label
value is the cell's track id (CTC convention).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import __version__, stats
from segtopo import _columns as C
from segtopo._atomic import write_csv, write_json, write_tiff
from segtopo._validate import check_positive
from segtopo.vertex.experiments import SimulationResult, Snapshot
from segtopo.vertex.mesh import Mesh

TRACK_COLUMNS = (*C.CELL_COLUMNS, C.TRACK_ID, C.PARENT_TRACK_ID, "n_sides", "time")
DIVISION_COLUMNS = (C.FRAME, C.PARENT_TRACK_ID, "daughter_a", "daughter_b",
                    "mother_n_neighbors", "mother_frame", C.Y, C.X)
T1_COLUMNS = (C.FRAME, "track_a", "track_b", "kind")
PUBLISHED_CEDH = dict(zip(stats.PUBLISHED_CEDH[C.N_NEIGHBORS].tolist(),
                          stats.PUBLISHED_CEDH[C.FRACTION].tolist(), strict=True))
""":data:`segtopo.stats.PUBLISHED_CEDH` as a dict class -> fraction."""


def snapshot_mesh(snapshot: Snapshot) -> Mesh:
    """Return a :class:`Mesh` view of a snapshot (geometry and ids only)."""
    nf = len(snapshot.track_id)
    zeros = np.zeros(nf)
    return Mesh(pos=snapshot.pos, srce=snapshot.srce, trgt=snapshot.trgt, face=snapshot.face,
                target_area=zeros, track_id=snapshot.track_id,
                parent_track_id=snapshot.parent_track_id, birth_time=zeros,
                cycle_time=zeros, phase=zeros, noise=np.zeros(len(snapshot.srce)),
                time=snapshot.time)


def canvas(result: SimulationResult, *, pixel_size: float = 0.08, margin: int = 3):
    """Return ``(origin, shape)``: (y, x) of pixel (0, 0), and a shape covering every frame."""
    pixel_size = check_positive(pixel_size, name="pixel_size")
    lo = np.min([s.pos[np.unique(s.srce)].min(axis=0) for s in result.snapshots], axis=0)
    hi = np.max([s.pos[np.unique(s.srce)].max(axis=0) for s in result.snapshots], axis=0)
    origin = lo - margin * pixel_size
    shape = tuple(int(v) for v in np.ceil((hi - origin) / pixel_size) + margin + 1)
    return origin, shape


def cell_table(mesh: Mesh, *, frame: int = 0, origin=(0.0, 0.0), pixel_size: float = 1.0):
    """Return the cell table of one sheet, in pixel units.

    Returns
    -------
    DataFrame
        Columns ``frame``, ``label`` (= ``track_id``), ``y``, ``x`` (centroid), ``area``,
        ``perimeter``, ``n_neighbors`` (distinct neighbouring cells), ``is_border`` (an
        edge on the free boundary), ``track_id``, ``parent_track_id``, ``n_sides``
        (polygon edges), ``time``.
    """
    cen = (mesh.centroids() - np.asarray(origin)) / pixel_size
    return pd.DataFrame({
        C.FRAME: np.full(mesh.n_cells, frame, dtype=np.int64),
        C.LABEL: mesh.track_id.astype(np.int64),
        C.Y: cen[:, 0], C.X: cen[:, 1],
        C.AREA: mesh.areas() / pixel_size**2,
        C.PERIMETER: mesh.perimeters() / pixel_size,
        C.N_NEIGHBORS: mesh.n_neighbors().astype(np.int64),
        C.IS_BORDER: mesh.is_border(),
        C.TRACK_ID: mesh.track_id.astype(np.int64),
        C.PARENT_TRACK_ID: mesh.parent_track_id.astype(np.int64),
        "n_sides": mesh.n_sides().astype(np.int64),
        "time": np.full(mesh.n_cells, mesh.time),
    })


def tracks_table(result: SimulationResult, *, pixel_size: float = 0.08, origin=None):
    """Return the tracks table of all frames (columns of :func:`cell_table`)."""
    if origin is None:
        origin, _ = canvas(result, pixel_size=pixel_size)
    parts = [cell_table(snapshot_mesh(s), frame=s.frame, origin=origin, pixel_size=pixel_size)
             for s in result.snapshots]
    return pd.concat(parts, ignore_index=True)


def divisions_table(result: SimulationResult, tracks: pd.DataFrame, *, origin=None,
                    pixel_size: float = 0.08) -> pd.DataFrame:
    """Return one row per division, consistent with the frames of ``tracks``.

    Returns
    -------
    DataFrame
        Columns ``frame`` (first frame of the daughters), ``parent_track_id``,
        ``daughter_a``, ``daughter_b``, ``mother_n_neighbors`` (the mother's class in
        the last frame before the division), ``mother_frame`` (that frame), ``y``, ``x``
        (where the mother divided, pixels), ``n_neighbors_at_division`` (its class at
        the moment of division).
    """
    ev = result.division_events
    if origin is None:
        origin, _ = canvas(result, pixel_size=pixel_size)
    last = tracks.sort_values(C.FRAME).drop_duplicates(C.TRACK_ID, keep="last")
    last = last.set_index(C.TRACK_ID)
    mother = ev["parent_track_id"].to_numpy()
    seen = np.isin(mother, last.index.to_numpy())
    mf = np.full(len(ev), -1, dtype=np.int64)
    mn = np.full(len(ev), -1, dtype=np.int64)
    mf[seen] = last.loc[mother[seen], C.FRAME].to_numpy()
    mn[seen] = last.loc[mother[seen], C.N_NEIGHBORS].to_numpy()
    return pd.DataFrame({
        C.FRAME: ev["frame"].to_numpy(np.int64),
        C.PARENT_TRACK_ID: mother.astype(np.int64),
        "daughter_a": ev["daughter_a"].to_numpy(np.int64),
        "daughter_b": ev["daughter_b"].to_numpy(np.int64),
        "mother_n_neighbors": mn, "mother_frame": mf,
        C.Y: (ev["y"].to_numpy(float) - origin[0]) / pixel_size,
        C.X: (ev["x"].to_numpy(float) - origin[1]) / pixel_size,
        "n_neighbors_at_division": ev["n_neighbors"].to_numpy(np.int64),
    })


def _track_pairs(snapshot: Snapshot) -> np.ndarray:
    m = snapshot_mesh(snapshot)
    p = m.track_id[m.neighbor_pairs()]
    p.sort(axis=1)
    return p


def _keys(pairs: np.ndarray, present: np.ndarray, big: int) -> np.ndarray:
    both = np.isin(pairs[:, 0], present) & np.isin(pairs[:, 1], present)
    return pairs[both, 0] * big + pairs[both, 1]


def t1_table(result: SimulationResult) -> pd.DataFrame:
    """Neighbour changes between consecutive frames among cells present in both.

    This is what the tracking stage measures on images; the T1 events as they
    happened are in ``result.t1_events``.

    Returns
    -------
    DataFrame
        Columns ``frame`` (where the new state is first seen), ``track_a``,
        ``track_b`` (``track_a < track_b``), ``kind`` (``"gained"`` or ``"lost"``).
    """
    rows = []
    prev, prev_ids = None, None
    for s in result.snapshots:
        pairs = _track_pairs(s)
        ids = s.track_id
        if prev is not None:
            both = np.intersect1d(ids, prev_ids)
            big = int(max(ids.max(), prev_ids.max())) + 1
            k_new = _keys(pairs, both, big)
            k_old = _keys(prev, both, big)
            for kind, keys in (("gained", np.setdiff1d(k_new, k_old)),
                               ("lost", np.setdiff1d(k_old, k_new))):
                rows.append(pd.DataFrame({C.FRAME: s.frame, "track_a": keys // big,
                                          "track_b": keys % big, "kind": kind}))
        prev, prev_ids = pairs, ids
    if not rows:
        return pd.DataFrame({c: pd.Series(dtype=object if c == "kind" else np.int64)
                             for c in T1_COLUMNS})
    out = pd.concat(rows, ignore_index=True).astype({C.FRAME: np.int64, "track_a": np.int64,
                                                     "track_b": np.int64})
    return out.sort_values([C.FRAME, "kind", "track_a", "track_b"], ignore_index=True)


def rasterise(snapshot: Snapshot | Mesh, *, shape, origin=(0.0, 0.0), pixel_size: float = 0.08):
    """Return a (Y, X) uint16 label image of the sheet (label = track id, 0 = outside).

    Pixel (i, j) is the point ``origin + (i, j) * pixel_size``; it takes the label of
    the cell containing it. All cells are filled at once by a vectorised scan-line
    fill over the half-edges; pixels claimed by two cells (never for a valid sheet)
    are set to 0.
    """
    m = snapshot if isinstance(snapshot, Mesh) else snapshot_mesh(snapshot)
    h, w = int(shape[0]), int(shape[1])
    cell = m.face >= 0
    ps = (m.pos[m.srce[cell]] - np.asarray(origin)) / pixel_size
    pt = (m.pos[m.trgt[cell]] - np.asarray(origin)) / pixel_size
    lab = m.track_id[m.face[cell]].astype(np.int64)
    # order each edge's ends the same way for both of its half-edges (same crossings)
    swap = (pt[:, 0] < ps[:, 0]) | ((pt[:, 0] == ps[:, 0]) & (pt[:, 1] < ps[:, 1]))
    lo = np.where(swap[:, None], pt, ps)
    hi = np.where(swap[:, None], ps, pt)
    r0, r1 = np.ceil(lo[:, 0]).astype(np.int64), np.ceil(hi[:, 0]).astype(np.int64)
    k = np.maximum(r1 - r0, 0)
    e = np.repeat(np.arange(len(k)), k)
    rows = r0[e] + (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k))
    xs = lo[e, 1] + (rows - lo[e, 0]) * (hi[e, 1] - lo[e, 1]) / (hi[e, 0] - lo[e, 0])
    order = np.lexsort((xs, rows, lab[e]))
    rows, xs, lab_e = rows[order], xs[order], lab[e][order]
    x0 = np.clip(np.ceil(xs[0::2]).astype(np.int64), 0, w)
    x1 = np.clip(np.ceil(xs[1::2]).astype(np.int64), 0, w)
    r = rows[0::2]
    inside = (r >= 0) & (r < h) & (x1 > x0)
    r, x0, x1, span_lab = r[inside], x0[inside], x1[inside], lab_e[0::2][inside]
    diff = np.zeros((h, w + 1), dtype=np.int64)
    count = np.zeros((h, w + 1), dtype=np.int64)
    np.add.at(diff, (r, x0), span_lab)
    np.add.at(diff, (r, x1), -span_lab)
    np.add.at(count, (r, x0), 1)
    np.add.at(count, (r, x1), -1)
    labels = np.cumsum(diff, axis=1)[:, :w]
    labels[np.cumsum(count, axis=1)[:, :w] != 1] = 0
    return labels.astype(np.uint16)


def cedh_table(tracks: pd.DataFrame) -> pd.DataFrame:
    """CEDH per frame from :func:`segtopo.stats.cedh`, plus the sheet size.

    Returns
    -------
    DataFrame
        Columns ``frame``, ``n_cells`` (cells in the frame, border cells included;
        -1 on the pooled rows), ``n_neighbors``, ``count``, ``fraction``, ``ci_low``,
        ``ci_high``.
    """
    table = stats.cedh(tracks)
    sizes = tracks.groupby(C.FRAME).size()
    n_cells = sizes.reindex(table[C.FRAME]).fillna(-1).to_numpy(np.int64)
    table.insert(1, "n_cells", n_cells)
    return table


def cedh_last(cedh: pd.DataFrame) -> pd.Series:
    """Fractions per class in the last frame of a :func:`cedh_table` (Series by class)."""
    per = cedh[cedh[C.FRAME] == cedh[C.FRAME].max()]
    return per.set_index(C.N_NEIGHBORS)[C.FRACTION]


def cedh_at(cedh: pd.DataFrame, n_cells: int, *, window: float = 0.0) -> pd.Series:
    """Fractions per class at the first frame with >= ``n_cells`` cells.

    With ``window > 0`` the counts of all frames with ``n_cells`` to
    ``(1 + window) * n_cells`` cells are pooled. Returns a Series indexed by class.
    """
    per = cedh[cedh[C.FRAME] >= 0]
    big = per[per["n_cells"] >= n_cells]
    if big.empty:
        return pd.Series(dtype=float)
    if window > 0:
        sel = big[big["n_cells"] <= (1 + window) * n_cells]
    else:
        sel = big[big[C.FRAME] == big[C.FRAME].min()]
    counts = sel.groupby(C.N_NEIGHBORS)[C.COUNT].sum()
    return counts / counts.sum()


def l1_distance(p: pd.Series, q) -> float:
    """L1 distance between two class distributions (missing classes count as 0)."""
    q = pd.Series(q, dtype=float)
    idx = p.index.union(q.index)
    return float(np.abs(p.reindex(idx, fill_value=0) - q.reindex(idx, fill_value=0)).sum())


def simulation_tables(result: SimulationResult, *, pixel_size: float = 0.08) -> dict:
    """Return every output table of a simulation, statistics from :mod:`segtopo.stats`.

    Returns
    -------
    dict
        ``tracks``, ``divisions``, ``t1`` (frame-to-frame neighbour changes),
        ``t1_events`` and ``division_events`` (as they happened), ``t2_events``,
        ``cedh`` (:func:`cedh_table`), ``sigma`` (:func:`segtopo.stats.sigma_table`),
        ``sigma_fit`` (dict, :func:`segtopo.stats.fit_sigma`), ``a_n``
        (:func:`segtopo.stats.a_n_table`).
    """
    origin, _ = canvas(result, pixel_size=pixel_size)
    tracks = tracks_table(result, pixel_size=pixel_size, origin=origin)
    divisions = divisions_table(result, tracks, origin=origin, pixel_size=pixel_size)
    t1 = t1_table(result)
    sigma = stats.sigma_table(tracks, divisions)
    with np.errstate(invalid="ignore"):  # 0 * log(0) in the fit's deviance for empty classes
        fit = stats.fit_sigma(sigma)
    return {
        "tracks": tracks, "divisions": divisions, "t1": t1,
        "t1_events": result.t1_events, "division_events": result.division_events,
        "t2_events": result.t2_events, "cedh": cedh_table(tracks), "sigma": sigma,
        "sigma_fit": fit, "a_n": stats.a_n_table(tracks, t1),
    }


def write_outputs(result: SimulationResult, outdir, *, pixel_size: float = 0.08,
                  frames: bool = True, progress=None) -> dict:
    """Write the tables, ``sigma_fit.json``, ``config.json`` and ``frames/maskTTT.tif``.

    Returns the dict of :func:`simulation_tables`.
    """
    outdir = Path(outdir)
    tables = simulation_tables(result, pixel_size=pixel_size)
    for name in ("tracks", "divisions", "t1", "t1_events", "division_events", "t2_events",
                 "cedh", "sigma", "a_n"):
        write_csv(outdir / f"{name}.csv", tables[name])
    write_json(outdir / "sigma_fit.json", _jsonable(tables["sigma_fit"]))
    origin, shape = canvas(result, pixel_size=pixel_size)
    write_json(outdir / "config.json", _jsonable({
        **result.config, "segtopo_version": __version__, "pixel_size": pixel_size,
        "frame_origin_yx": [float(v) for v in origin], "frame_shape": list(shape),
        "success": result.success, "message": result.message,
    }))
    if frames:
        digits = max(3, len(str(len(result.snapshots) - 1)))
        for s in result.snapshots:
            img = rasterise(s, shape=shape, origin=origin, pixel_size=pixel_size)
            write_tiff(outdir / "frames" / f"mask{s.frame:0{digits}d}.tif", img)
            if progress is not None:
                progress(s.frame + 1, len(result.snapshots))
    return tables


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj
