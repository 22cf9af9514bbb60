"""The table stages of a stack: ``topology``, ``cedh``, ``track``, ``sigma``, ``a_n``.

``cells.csv``, ``cedh.csv``, the tracking folder, ``sigma.csv`` / ``sigma_fit.json`` and
``a_n.csv``.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterable
from pathlib import Path

import pandas as pd

from segtopo._atomic import atomic_path, write_csv, write_json
from segtopo.pipeline.plan import Stack
from segtopo.pipeline.scene import _jsonable
from segtopo.pipeline.stack_files import (
    _aux_frames,
    _labels_frames,
    _labels_path,
    _per_frame,
    _vertex_decisions,
)


def _run_topology(stack: Stack, folder: Path, kw: dict, pool=None,
                  labels: Iterable | None = None, measured=None) -> list[str]:
    """Cell tables of every frame into ``cells.csv``.

    ``labels``: the label frames as they are made (a frame-parallel run streams them from
    the segmentation); None reads them from the stack's labels output. With ``pool``,
    chunks of frames go to the workers (they read them from the labels output themselves,
    unless given). ``measured``: ``(stream, options)``, the workers also make the first
    step of tracking (:func:`segtopo.track.tracker.measure_frame` with those options), and
    the measured frames go, in order, to ``stream`` (a ``frames.Broadcast``, then closed).
    """
    from segtopo.pipeline import frames as F

    submit, in_flight, cluster = (None, 1, False) if pool is None else (*pool, False)[:3]
    chunk = F.CLUSTER_WINDOW if cluster else F.TABLE_CHUNK
    mask = _aux_frames(stack.mask, stack.n_frames)
    masks = _per_frame(mask, stack.n_frames)
    path = _labels_path(folder)
    # a single raw image: the vertex decisions its segmentation stored (None for labels
    # read as they are, and for stacks: flagged from the label geometry)
    vertices = _vertex_decisions(path) if stack.n_frames == 1 and labels is None else None
    path = os.fspath(path)
    given = None if labels is None else iter(labels)

    def tasks():
        for a in range(0, stack.n_frames, chunk):
            b = min(a + chunk, stack.n_frames)
            ms = [next(masks) for _ in range(a, b)]
            task = {"start": a, "stop": b, "pixel_size": stack.pixel_size,
                    "masks": None if all(m is None for m in ms) else ms, "options": kw,
                    "measure": None if measured is None else measured[1]}
            if vertices is not None:
                task["vertices"] = vertices
            if given is None:
                task["labels"] = path
            else:  # sent as uint16 when they fit, int32 again on the worker
                task["frames"] = [F._packed(lab) for lab in itertools.islice(given, b - a)]
            yield task

    # the table is written chunk by chunk as the chunks come, in frame order (the same
    # text as one write of the whole table: same columns, same dtypes, same float format)
    try:
        with atomic_path(folder / "cells.csv") as tmp, open(tmp, "w", newline="") as fh:
            for i, table in enumerate(F.ordered(submit, F.table_chunk, tasks(),
                                                in_flight=in_flight)):
                if measured is not None:
                    table, frames = table
                    for fr in frames:
                        measured[0].put(fr)
                table.to_csv(fh, index=False, header=i == 0, lineterminator="\n")
    except BaseException:
        if measured is not None:  # tracking reads the labels from the file instead
            measured[0].abandon()
        raise
    if measured is not None:
        measured[0].close()
    return ["cells.csv"]


def _read_cells(folder: Path) -> pd.DataFrame:
    return pd.read_csv(folder / "cells.csv")


def _run_cedh(stack: Stack, folder: Path, kw: dict) -> list[str]:
    from segtopo import stats

    write_csv(folder / "cedh.csv", stats.cedh(_read_cells(folder), **kw))
    return ["cedh.csv"]


_TRACK_FILES = ("tracks.csv", "divisions.csv", "t1.csv", "res_track.txt")


def _run_track(stack: Stack, folder: Path, kw: dict, labels: Iterable | None = None) -> list[str]:
    """Track the stack's labels (``labels``: the frames as they are made; None reads them)."""
    from segtopo import track as TR

    kw = _track_options(kw)
    for old in folder.glob("mask*.tif"):  # masks of an earlier, different tracking
        old.unlink()
    if stack.lineage:  # a CTC input: its lineage is taken as it is, not re-tracked
        TR.lineage_to_dir(Path(stack.lineage).parent, folder,
                          frame_interval=stack.frame_interval, figures=False, statistics=False,
                          **{k: kw[k] for k in ("background", "min_contact", "persistence")
                             if k in kw})
    else:
        frames = _labels_frames(folder) if labels is None else labels
        TR.track_labels_to_dir(frames, folder, n_frames=stack.n_frames,
                               frame_interval=stack.frame_interval, figures=False,
                               statistics=False, pixel_size=stack.pixel_size, **kw)
    files = sorted(p.name for p in folder.glob("mask*.tif"))
    files += [n for n in (*_TRACK_FILES, "drift.csv", "tracks.parquet", "divisions.parquet")
              if (folder / n).is_file()]
    missing = [n for n in _TRACK_FILES if n not in files]
    if missing:
        raise RuntimeError(f"tracking wrote no {', '.join(missing)}")
    return files


def _track_options(kw: dict) -> dict:
    """The keyword arguments of tracking: its own, with the neighbour rule of topology."""
    kw = dict(kw)
    topo = kw.pop("_topology", {})
    return {**kw, "background": topo.get("background", 0),
            "min_contact": topo.get("min_contact", 1)}


def _measure_options(stack: Stack, kw: dict) -> dict:
    """What the first step of tracking (``measure_frame``) needs of tracking's options."""
    kw = _track_options(kw)
    return {"background": kw["background"], "min_contact": kw["min_contact"],
            "pixel_size": stack.pixel_size, "drift": kw.get("drift", True)}


def _run_sigma(stack: Stack, folder: Path, kw: dict) -> list[str]:
    from segtopo import stats

    tracks = pd.read_csv(folder / "tracks.csv")
    divisions = pd.read_csv(folder / "divisions.csv")
    sigma = stats.sigma_table(tracks, divisions, frame_interval=stack.frame_interval, **kw)
    write_csv(folder / "sigma.csv", sigma)
    fit = stats.fit_sigma(sigma, confidence=kw.get("confidence", 0.95))
    write_json(folder / "sigma_fit.json", _jsonable(fit))
    return ["sigma.csv", "sigma_fit.json"]


def _run_a_n(stack: Stack, folder: Path, kw: dict) -> list[str]:
    from segtopo import stats

    tracks = pd.read_csv(folder / "tracks.csv")
    t1 = pd.read_csv(folder / "t1.csv")
    write_csv(folder / "a_n.csv", stats.a_n_table(tracks, t1, **kw))
    return ["a_n.csv"]
