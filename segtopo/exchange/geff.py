"""GEFF (Graph Exchange File Format) for segtopo's tracks, through the ``geff`` package.

A GEFF is a zarr group holding a directed graph: here one **node per cell per frame** and
one **edge per link in time**, the mother-to-daughter links of divisions included (a
mother's last node has two out-edges). The layout written by :func:`write_geff`:

* node properties: ``t`` (frame), ``y``, ``x`` (pixels, array order), and every other
  column of ``tracks.csv`` (``label``, ``track_id``, ``parent_track_id``, ``area``,
  ``perimeter``, ``n_neighbors``, ``is_border``, ``ctc_label`` and the micron columns when
  present), plus ``lineage_id`` (the track id of the lineage's founder);
* edge properties: ``division`` (True on mother-to-daughter edges) and, when the tracker
  measured it, ``coverage`` (fraction of the mother covered by the daughters) and the
  division evidence ``enlargement``, ``merged_back``, ``confidence``, ``confirmed``
  (missing on the other edges);
* metadata: axes ``t`` (type time, unit ``frame``, scale = seconds per frame, scaled unit
  ``second``), ``y`` and ``x`` (type space, unit ``pixel``, scale = microns per pixel,
  scaled unit ``micrometer``), the units OME-NGFF and the GEFF spec list;
  ``track_node_props`` = ``{"tracklet": "track_id", "lineage": "lineage_id"}`` (a
  segtopo track is a GEFF tracklet: it ends at a division and its daughters start new
  ones); display hints (x horizontal, y vertical, t time).

:func:`read_geff` reads any GEFF with a time axis (segtopo's or another tracker's) back
into a ``tracks`` and a ``divisions`` table; tracklets are taken from
``track_node_props`` when present and cut from the graph otherwise.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._validate import InputError
from segtopo.exchange._graph import (
    DIVISION_BOOL_COLUMNS,
    DIVISION_EDGE_COLUMNS,
    tracks_to_graph_arrays,
)

__all__ = ["write_geff", "read_geff"]

_RENAME_OUT = {C.FRAME: "t"}
_DESCRIPTIONS = {
    "t": ("frame index, 0-based", "frame"),
    C.Y: ("centroid row", "pixel"),
    C.X: ("centroid column", "pixel"),
    C.LABEL: ("value of the cell in that frame's label image", None),
    C.TRACK_ID: ("track (tracklet) id, >= 1; daughters get new ids (CTC convention)", None),
    C.PARENT_TRACK_ID: ("track id of the mother, 0 = none", None),
    "lineage_id": ("track id of the lineage's founder", None),
    C.AREA: ("cell area", "pixel^2"),
    C.PERIMETER: ("cell perimeter (Crofton estimate)", "pixel"),
    C.N_NEIGHBORS: ("number of neighbouring cells (polygon class)", None),
    C.IS_BORDER: ("touches the image edge or the background (left out of statistics)", None),
    "ctc_label": ("value of the cell in the Cell Tracking Challenge masks", None),
}


def _geff_core():
    """The ``geff.core_io`` module, or a one-line error saying how to install it."""
    try:
        from geff import core_io
    except ModuleNotFoundError as exc:
        if exc.name not in ("geff", "geff_spec"):
            raise
        raise InputError("GEFF needs the geff package: pip install 'segtopo[geff]'") from None
    return core_io


def _prop(values: np.ndarray, missing: np.ndarray | None = None) -> dict:
    return {"values": values, "missing": missing}


def _node_props(tracks: pd.DataFrame, lineage: np.ndarray) -> dict:
    props = {}
    for col in tracks.columns:
        s = tracks[col]
        name = _RENAME_OUT.get(col, col)
        if s.dtype == bool:
            props[name] = _prop(s.to_numpy(bool))
        elif pd.api.types.is_integer_dtype(s):
            props[name] = _prop(s.to_numpy(np.int64))
        elif pd.api.types.is_float_dtype(s):
            v = s.to_numpy(float)
            miss = np.isnan(v)
            props[name] = _prop(v, miss if miss.any() else None)
        else:
            raise InputError(f"tracks: column {col!r} holds {s.dtype} values; GEFF export "
                             "takes numeric and boolean columns only")
    props["lineage_id"] = _prop(lineage)
    return props


def _metadata(props: dict, pixel_size, frame_interval, columns: list[str]):
    from geff_spec import Axis, DisplayHint, GeffMetadata, PropMetadata

    def axis(name, kind, unit, scale, scaled_unit):
        return Axis(name=name, type=kind, unit=unit, scale=scale,
                    scaled_unit=scaled_unit if scale is not None else None)

    axes = [axis("t", "time", "frame", frame_interval, "second"),
            axis(C.Y, "space", "pixel", pixel_size, "micrometer"),
            axis(C.X, "space", "pixel", pixel_size, "micrometer")]
    node_meta = {}
    for name, (text, unit) in _DESCRIPTIONS.items():
        if name in props:
            node_meta[name] = PropMetadata(identifier=name, dtype=str(props[name]["values"].dtype),
                                           description=text, unit=unit)
    from segtopo import __version__

    return GeffMetadata(
        directed=True, axes=axes, node_props_metadata=node_meta, edge_props_metadata={},
        track_node_props={"tracklet": C.TRACK_ID, "lineage": "lineage_id"},
        display_hints=DisplayHint(display_horizontal=C.X, display_vertical=C.Y,
                                  display_time="t"),
        extra={"segtopo": {"version": __version__, "columns": columns,
                           "convention": "Cell Tracking Challenge: both daughters of a "
                                         "division get new track ids"}})


def write_geff(path, tracks: pd.DataFrame, divisions: pd.DataFrame | None = None, *,
               pixel_size: float | None = None, frame_interval: float | None = None) -> Path:
    """Write a lineage as a GEFF zarr group (atomically: a complete group or none).

    Parameters
    ----------
    path : str or Path
        The GEFF folder to write (e.g. ``tracks.geff``); an existing one is replaced.
    tracks : DataFrame
        segtopo's ``tracks`` table (``tracks.csv``): numeric and boolean columns.
    divisions : DataFrame, optional
        segtopo's ``divisions`` table; its ``coverage`` and evidence columns
        (``enlargement``, ``merged_back``, ``confidence``, ``confirmed``) are kept on the
        division edges.
    pixel_size : float, optional
        Microns per pixel: the scale of the ``y`` and ``x`` axes.
    frame_interval : float, optional
        Seconds per frame: the scale of the ``t`` axis.

    Returns
    -------
    Path
        ``path``. The group passes ``geff.validate_structure``.
    """
    write_arrays = _geff_core().write_arrays
    node_ids, edges, division, div_props, lineage = tracks_to_graph_arrays(tracks, divisions)
    props = _node_props(tracks, lineage)
    edge_props = {"division": _prop(division)}
    for name, values in div_props.items():
        miss = np.isnan(values)
        edge_props[name] = _prop(np.where(miss, 0.0, values), miss)
    meta = _metadata(props, pixel_size, frame_interval, [str(c) for c in tracks.columns])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        write_arrays(str(tmp), node_ids, props, edges, edge_props, meta, zarr_format=2,
                     structure_validation=True, overwrite=True)
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old)
        else:
            os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            shutil.rmtree(tmp)
        raise
    return path


def _time_and_space_axes(meta, props: dict, source) -> tuple[str, list[str]]:
    axes = meta.axes or []
    time = [a.name for a in axes if a.type == "time"]
    space = [a.name for a in axes if a.type == "space"]
    if not time:
        time = [n for n in ("t", C.FRAME, "time") if n in props][:1]
    if not time:
        raise InputError(f"{source}: this GEFF has no time axis (metadata axes of type "
                         "'time', or a node property t); a lineage needs frames")
    if len(space) < 2:
        space = [n for n in (C.Y, C.X) if n in props]
    return time[0], space[-2:]


def _tracklets(n: int, edges: np.ndarray, source) -> np.ndarray:
    """Tracklet index (0-based) of every node: paths cut where the graph branches."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    src, dst = edges[:, 0], edges[:, 1]
    out_deg = np.bincount(src, minlength=n)
    in_deg = np.bincount(dst, minlength=n)
    if (in_deg > 1).any():
        node = int(np.flatnonzero(in_deg > 1)[0])
        raise InputError(f"{source}: node {node} has {int(in_deg[node])} incoming edges (a "
                         "merge); segtopo's lineages (CTC) allow one mother per cell")
    keep = (out_deg[src] == 1) & (in_deg[dst] == 1)
    graph = coo_matrix((np.ones(int(keep.sum())), (src[keep], dst[keep])), shape=(n, n))
    return connected_components(graph, directed=True, connection="weak")[1]


def read_geff(path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Read a GEFF lineage into a ``tracks`` and a ``divisions`` table.

    Parameters
    ----------
    path : str or Path
        A GEFF zarr group: written by :func:`write_geff`, or by another tool (a time axis
        and two space axes; tracklets from ``track_node_props`` or cut from the graph).

    Returns
    -------
    tracks : DataFrame
        ``frame``, ``label`` (0 when the file has none), ``track_id``, ``parent_track_id``,
        ``y``, ``x`` and every other node property, in node-id order (the row order of the
        written ``tracks.csv`` for segtopo's files).
    divisions : DataFrame
        ``frame`` (first frame of the daughters), ``parent_track_id``, ``daughter_a``,
        ``daughter_b``, ``mother_n_neighbors``, ``mother_frame``, ``y``, ``x`` (the
        mother's last position) and, when the nodes have them, ``mother_area``,
        ``mother_is_border``, and ``coverage`` and the evidence columns when the division
        edges carry them.
    """
    read_to_memory = _geff_core().read_to_memory
    from segtopo.lineage import _divisions_from_tracks

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such GEFF folder; check the path")
    try:
        mem = read_to_memory(str(path))
    except (ValueError, FileNotFoundError, KeyError) as exc:
        raise InputError(f"{path}: not a valid GEFF ({' '.join(str(exc).split())[:200]}); "
                         "check it with geff.validate_structure") from None
    meta = mem["metadata"]
    props = mem["node_props"]
    ids = np.asarray(mem["node_ids"]).astype(np.int64)
    order = np.argsort(ids, kind="stable")
    ids = ids[order]
    time, space = _time_and_space_axes(meta, props, path)
    cols = {}
    for name, prop in props.items():
        v = np.asarray(prop["values"])[order]
        if v.ndim != 1:
            continue
        miss = prop.get("missing")
        if miss is not None and np.asarray(miss)[order].any():
            v = np.where(np.asarray(miss)[order], np.nan, v.astype(float))
        cols[name] = v
    tracks = pd.DataFrame({(C.FRAME if k == time else k): v for k, v in cols.items()})
    tracks[C.FRAME] = tracks[C.FRAME].astype(np.int64)
    if space and space != [C.Y, C.X]:
        tracks = tracks.rename(columns={space[0]: C.Y, space[1]: C.X})
    # edges in node-row space
    pos = np.searchsorted(ids, np.asarray(mem["edge_ids"]).astype(np.int64).reshape(-1, 2))
    tracklet_prop = (meta.track_node_props or {}).get("tracklet")
    if tracklet_prop in tracks.columns:
        tid = tracks[tracklet_prop].to_numpy(np.int64)
    else:
        comp = _tracklets(len(tracks), pos, path)
        first = pd.DataFrame({"c": comp, "f": tracks[C.FRAME].to_numpy()}).groupby("c")["f"]
        rank = first.min().reset_index().sort_values(["f", "c"]).reset_index(drop=True)
        new_id = np.empty(len(rank), np.int64)
        new_id[rank["c"].to_numpy()] = np.arange(1, len(rank) + 1)
        tid = new_id[comp]
    tracks[C.TRACK_ID] = tid
    cross = tid[pos[:, 0]] != tid[pos[:, 1]]
    parent_of = dict(zip(tid[pos[cross, 1]].tolist(), tid[pos[cross, 0]].tolist(),
                         strict=True))
    tracks[C.PARENT_TRACK_ID] = np.array([parent_of.get(int(t), 0) for t in tid], np.int64)
    if C.LABEL not in tracks.columns:
        tracks[C.LABEL] = np.zeros(len(tracks), np.int64)
    tracks = tracks.drop(columns=[c for c in ("lineage_id",) if c in tracks.columns])
    if C.IS_BORDER in tracks.columns:
        tracks[C.IS_BORDER] = tracks[C.IS_BORDER].astype(bool)
    lead = [C.FRAME, C.LABEL, C.TRACK_ID, C.PARENT_TRACK_ID, C.Y, C.X]
    written = [c for c in (meta.extra or {}).get("segtopo", {}).get("columns", [])
               if c in tracks.columns]  # segtopo's own files: the column order of tracks.csv
    lead = written + [c for c in lead if c not in written]
    tracks = tracks[lead + [c for c in tracks.columns if c not in lead]]
    divisions = _divisions_from_tracks(tracks)
    last = tracks.sort_values(C.FRAME, kind="stable").drop_duplicates(
        C.TRACK_ID, keep="last").set_index(C.TRACK_ID)
    mothers = last.loc[divisions[C.PARENT_TRACK_ID].to_numpy()]
    if C.AREA in tracks.columns:
        divisions["mother_area"] = mothers[C.AREA].to_numpy()
    if C.IS_BORDER in tracks.columns:
        divisions["mother_is_border"] = mothers[C.IS_BORDER].to_numpy(bool)
    for name in DIVISION_EDGE_COLUMNS:
        prop = mem["edge_props"].get(name)
        if prop is None:
            continue
        values = np.asarray(prop["values"], float)
        miss = prop.get("missing")
        if miss is not None:
            values = np.where(np.asarray(miss), np.nan, values)
        by_mother = pd.Series(values[cross], index=tid[pos[cross, 0]]).groupby(level=0).first()
        col = by_mother.reindex(divisions[C.PARENT_TRACK_ID]).to_numpy()
        divisions[name] = col.astype(bool) if name in DIVISION_BOOL_COLUMNS else col
    return tracks, divisions
