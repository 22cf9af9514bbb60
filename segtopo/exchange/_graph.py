"""The lineage graph of a ``tracks`` table: one node per row, one edge per link in time."""

from __future__ import annotations

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._validate import InputError


def _need(tracks: pd.DataFrame) -> None:
    if not isinstance(tracks, pd.DataFrame):
        raise InputError(f"tracks must be a pandas DataFrame, got {type(tracks).__name__}")
    need = [C.FRAME, C.TRACK_ID, C.PARENT_TRACK_ID, C.Y, C.X]
    missing = [c for c in need if c not in tracks.columns]
    if missing:
        raise InputError(f"tracks lacks column(s) {', '.join(missing)}")


def _lineage_ids(track_ids: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """Founder track id of every track in ``track_ids`` (``parents``: 0 = none)."""
    parent_of = dict(zip(track_ids.tolist(), parents.tolist(), strict=True))
    root = track_ids.copy()
    for _ in range(len(track_ids) + 1):  # at most one step per generation
        up = np.array([parent_of.get(int(r), 0) for r in root], dtype=np.int64)
        step = up > 0
        if not step.any():
            break
        root[step] = up[step]
    return root


DIVISION_EDGE_COLUMNS = ("coverage", "enlargement", "merged_back", "confidence", "confirmed")
"""Columns of a ``divisions`` table kept as properties of the mother-to-daughter edges."""

DIVISION_BOOL_COLUMNS = ("merged_back", "confirmed")


def tracks_to_graph_arrays(tracks: pd.DataFrame, divisions: pd.DataFrame | None = None):
    """Node ids, edges and their properties of the lineage graph of a ``tracks`` table.

    Parameters
    ----------
    tracks : DataFrame
        One row per cell per frame (``frame``, ``track_id``, ``parent_track_id``, ``y``,
        ``x``, ...). Node ``i`` is row ``i``.
    divisions : DataFrame, optional
        ``parent_track_id`` and any of :data:`DIVISION_EDGE_COLUMNS` (``coverage`` and the
        evidence ``enlargement``, ``merged_back``, ``confidence``, ``confirmed``): each
        becomes an edge property of the mother-to-daughter edges.

    Returns
    -------
    node_ids : (N,) ndarray of int64
    edges : (E, 2) ndarray of int64
        (source, target) node ids, time increasing along every edge.
    division : (E,) ndarray of bool
        True for mother-to-daughter edges.
    division_props : dict of str -> (E,) ndarray of float
        One entry per column of :data:`DIVISION_EDGE_COLUMNS` that ``divisions`` has
        (booleans as 0 / 1), NaN on edges that are not divisions.
    lineage_id : (N,) ndarray of int64

    Examples
    --------
    >>> import pandas as pd
    >>> t = pd.DataFrame({"frame": [0, 1, 1], "track_id": [1, 2, 3],
    ...                   "parent_track_id": [0, 1, 1], "y": [5., 3., 7.], "x": [5., 5., 5.]})
    >>> nodes, edges, division, props, lineage = tracks_to_graph_arrays(t)
    >>> edges.tolist(), division.tolist(), lineage.tolist()
    ([[0, 1], [0, 2]], [True, True], [1, 1, 1])
    """
    _need(tracks)
    n = len(tracks)
    tid = tracks[C.TRACK_ID].to_numpy(np.int64)
    par = tracks[C.PARENT_TRACK_ID].to_numpy(np.int64)
    frame = tracks[C.FRAME].to_numpy(np.int64)
    order = np.lexsort((frame, tid))
    same = tid[order][1:] == tid[order][:-1]
    links = np.column_stack([order[:-1][same], order[1:][same]])
    starts = order[np.r_[True, ~same]] if n else order  # first node of every track
    ends = order[np.r_[~same, True]] if n else order  # last node of every track
    last_of = dict(zip(tid[ends].tolist(), ends.tolist(), strict=True))
    kids = starts[par[starts] > 0]
    unknown = sorted({int(p) for p in par[kids] if int(p) not in last_of})
    if unknown:
        raise InputError(f"tracks: parent_track_id {unknown[0]} is not a track of the table")
    mothers = np.array([last_of[int(p)] for p in par[kids]], dtype=np.int64)
    div_edges = np.column_stack([mothers, kids]).reshape(-1, 2)
    edges = np.concatenate([links.reshape(-1, 2), div_edges]).astype(np.int64)
    division = np.r_[np.zeros(len(links), bool), np.ones(len(div_edges), bool)]
    division_props = {}
    if divisions is not None and len(div_edges):
        by_mother = divisions.drop_duplicates(C.PARENT_TRACK_ID).set_index(C.PARENT_TRACK_ID)
        for col in DIVISION_EDGE_COLUMNS:
            if col in divisions.columns:
                values = np.full(len(edges), np.nan)
                values[len(links):] = by_mother[col].astype(float).reindex(par[kids]).to_numpy()
                division_props[col] = values
    track_ids = tid[starts]
    roots = _lineage_ids(track_ids, par[starts])
    root_of = dict(zip(track_ids.tolist(), roots.tolist(), strict=True))
    lineage = np.array([root_of[int(t)] for t in tid], dtype=np.int64)
    return np.arange(n, dtype=np.int64), edges, division, division_props, lineage
