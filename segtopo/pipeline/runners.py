"""Per-stack stage runners (they run in the worker processes, one stack each)."""

from __future__ import annotations

import contextlib
import itertools
import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._atomic import atomic_path, write_bytes, write_csv, write_json
from segtopo._validate import InputError
from segtopo.pipeline.cache import (
    _drop_record,
    _key,
    _remove,
    _sha256_file,
    _valid_record,
    _write_record,
)
from segtopo.pipeline.plan import Stack
from segtopo.pipeline.scene import _jsonable
from segtopo.pipeline.stages import STAGES


def _iter_raw_frames(stack: Stack) -> Iterator[np.ndarray]:
    from segtopo import io, ngff

    for src in stack.sources:
        read = ngff.iter_frames if ngff.is_zarr(src) else io.iter_frames
        yield from read(src, axes=stack.axes, projection=stack.projection,
                        channel=stack.channel)


def _iter_input_labels(stack: Stack) -> Iterator[np.ndarray]:
    from segtopo import io

    if stack.kind == "tissue_analyzer":
        yield io.read_tissue_analyzer(Path(stack.sources[0]).parent)
        return
    from segtopo import ngff

    for src in stack.sources:
        read = ngff.iter_label_frames if ngff.is_zarr(src) else io.iter_label_frames
        yield from read(src, axes=stack.axes)


def _aux_frames(path: str | None, n_frames: int):
    """A 2D auxiliary image (the same for every frame) or a lazy iterator of frames."""
    if path is None:
        return None
    from segtopo import io

    info = io.image_info(path)
    if info.n_frames == 1:
        return next(io.iter_frames(path))
    if info.n_frames != n_frames:
        raise InputError(f"{path}: has {info.n_frames} frames but the stack has {n_frames}; give "
                         "one frame (used for all) or one per frame")
    return io.iter_frames(path)


def _per_frame(aux, n_frames: int) -> Iterator:
    if aux is None or isinstance(aux, np.ndarray):
        for _ in range(n_frames):
            yield aux
    else:
        yield from aux


class _LabelOverflow(Exception):
    pass


_LABEL_FILES = {"tiff": "labels.tif", "zarr": "labels.ome.zarr"}
"""The labels output of a stack, by ``labels_format``."""

_VERTEX_SIDECAR = "labels.vertices.json"
"""The vertex decisions of a single raw image whose labels are ``labels.ome.zarr`` (a TIFF
carries them in its tag ``io.VERTEX_TAG``; the store has no place read by other tools)."""


def _write_label_stack(path: Path, frames: Iterable[np.ndarray], *, n_frames: int, shape,
                       dtype=np.uint16, stack: Stack | None = None, vertices=None) -> None:
    """Stream label frames into one compressed TIFF (one page per frame), atomically.

    A ``path`` ending in ``.zarr`` is written as an OME-Zarr label image instead
    (:func:`segtopo.ngff.write_labels`, with the stack's pixel size and frame interval).
    ``vertices``: the vertex decisions of a single image (one frame), stored as
    ``segtopo segment`` stores them (the TIFF tag ``io.VERTEX_TAG``; beside a store, the
    sidecar :data:`_VERTEX_SIDECAR`) and read back by :func:`_vertex_decisions`.
    """
    import tifffile

    from segtopo import io

    if vertices is not None and n_frames != 1:
        raise ValueError("vertex decisions are stored with a single image only")

    top = np.iinfo(dtype).max

    def pages():
        count = 0
        for lab in frames:
            lab = np.asarray(lab)
            if lab.shape != tuple(shape):
                raise InputError(f"frame {count} has shape {lab.shape}, expected {tuple(shape)}")
            if lab.size and int(lab.max()) > top:
                raise _LabelOverflow
            count += 1
            yield lab.astype(dtype, copy=False)
        if count != n_frames:
            raise InputError(f"expected {n_frames} frames, read {count}")

    if path.name.endswith(".zarr"):
        from segtopo import ngff

        image = stack.sources[0] if stack and stack.kind == "raw" and len(stack.sources) == 1 \
            and ngff.is_zarr(stack.sources[0]) else None
        ngff.write_labels(path, pages(), n_frames=n_frames, shape=shape, dtype=dtype,
                          pixel_size=stack.pixel_size if stack else None,
                          frame_interval=stack.frame_interval if stack else None, image=image)
        if vertices is not None:
            write_bytes(path.parent / _VERTEX_SIDECAR,
                        io.vertex_decisions_json(vertices).encode())
        return
    full = (n_frames, *shape) if n_frames > 1 else tuple(shape)
    axes = "TYX" if n_frames > 1 else "YX"
    key = f"segtopo labels {stack.name if stack else path.name} {full} {np.dtype(dtype)}"
    meta = io.ome_label_metadata(axes, stack.pixel_size if stack else None,  # an OME-TIFF,
                                 stack.frame_interval if stack else None, key)  # compressed
    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, pages(), shape=full, dtype=dtype, compression="zlib",
                         photometric="minisblack", ome=True, metadata=meta,
                         extratags=io._vertex_tags(vertices))


def _vertex_decisions(path: Path):
    """The vertex decisions stored with a labels output (:func:`_write_label_stack`), or None."""
    if not path.name.endswith(".zarr"):
        from segtopo import io

        return io.read_vertex_decisions(path)
    side = path.parent / _VERTEX_SIDECAR
    if not side.is_file():
        return None
    from segtopo import io

    return io.vertex_decisions_from_json(side.read_text())


def _labels_path(folder: Path) -> Path:
    """The labels output of a stack folder: ``labels.tif``, or ``labels.ome.zarr``."""
    zarr = folder / _LABEL_FILES["zarr"]
    return zarr if zarr.is_dir() and not (folder / _LABEL_FILES["tiff"]).is_file() \
        else folder / _LABEL_FILES["tiff"]


def _label_pages(path, start: int = 0, stop: int | None = None, *,
                 at: Iterable[int] | None = None) -> Iterator[np.ndarray]:
    """Label frames of a labels output, one at a time (int32).

    Frames ``start`` .. ``stop - 1``, or the frames ``at`` (in that order).
    """
    path = Path(path)
    if path.name.endswith(".zarr"):
        import zarr

        arr = zarr.open_group(str(path), mode="r")["0"]
        stop = arr.shape[0] if stop is None else min(stop, arr.shape[0])
        for k in range(start, stop) if at is None else at:
            yield np.asarray(arr[k]).astype(np.int32, copy=False)
        return
    import tifffile

    with tifffile.TiffFile(path) as tif:
        stop = len(tif.pages) if stop is None else min(stop, len(tif.pages))
        for k in range(start, stop) if at is None else at:
            yield tif.pages[k].asarray().astype(np.int32, copy=False)


def _labels_frames(folder: Path) -> Iterator[np.ndarray]:
    """The label frames of a stack's labels output, one at a time."""
    yield from _label_pages(_labels_path(folder))


def _n_label_frames(path: Path) -> int:
    if path.name.endswith(".zarr"):
        import zarr

        return int(zarr.open_group(str(path), mode="r")["0"].shape[0])
    import tifffile

    with tifffile.TiffFile(path) as tif:
        return len(tif.pages)


def _read_frame(folder: Path, k: int) -> np.ndarray:
    path = _labels_path(folder)
    k = min(k, _n_label_frames(path) - 1)
    return next(_label_pages(path, k, k + 1))


def _segment_tasks(stack: Stack, kw: dict, *, window: int, drift: bool) -> Iterator[dict]:
    """The frames of a raw stack (with per-frame corrections and masks), window by window.

    Every window but the first also carries the raw frame before it (``lead``), not
    segmented, only for the drift onto the window's first frame. A per-frame correction
    stack (marks carried forward across frames) gives one window of all frames.
    """
    from segtopo import ngff

    corr = _aux_frames(stack.correction, stack.n_frames)
    mask = _aux_frames(stack.mask, stack.n_frames)
    if len(stack.sources) == 1 and ngff.is_zarr(stack.sources[0]) and corr is None \
            and mask is None:  # the workers read their own frames from the store
        read = {"path": stack.sources[0], "axes": stack.axes, "projection": stack.projection,
                "channel": stack.channel}
        for a in range(0, stack.n_frames, window):
            b = min(a + window, stack.n_frames)
            lead = a > 0
            yield {"read": {**read, "start": a - lead, "stop": b},
                   "extras": [{}] * (b - a + lead), "options": kw, "drift": drift,
                   "lead": lead}
        return
    if corr is not None and not isinstance(corr, np.ndarray):
        window = stack.n_frames  # carried marks must see every frame in order
    frames, extras = [], []
    lead = False  # frames[0] is the previous window's last raw frame
    for frame, c, m in zip(_iter_raw_frames(stack), _per_frame(corr, stack.n_frames),
                           _per_frame(mask, stack.n_frames), strict=False):
        extra = {}
        if c is not None:
            extra["correction"] = c
        if m is not None:
            extra["mask"] = np.asarray(m) != 0
        frames.append(frame)
        extras.append(extra)
        if len(frames) == window + lead:
            yield {"frames": frames, "extras": extras, "options": kw, "drift": drift,
                   "lead": lead}
            frames, extras, lead = [frames[-1]], [extras[-1]], True
    if len(frames) > lead:
        yield {"frames": frames, "extras": extras, "options": kw, "drift": drift,
               "lead": lead}


def _labels_output(stack: Stack, folder: Path, kw: dict) -> Path:
    """Where the labels go (``_labels_format`` of the stage's parameters); drop the other.

    Also drops an earlier run's vertex sidecar (:data:`_VERTEX_SIDECAR`).
    """
    fmt = kw.pop("_labels_format", "tiff")
    for other, name in _LABEL_FILES.items():
        if other != fmt:
            _remove(folder / name)
    _remove(folder / _VERTEX_SIDECAR)
    return folder / _LABEL_FILES[fmt]


def _segment_single(stack: Stack, out: Path, kw: dict, submit) -> list[str]:
    """A single raw image (one frame), segmented as ``segtopo segment`` segments it.

    ``segment(frame, return_vertices=True)`` on a worker (the single-image defaults, no
    temporal layer); the labels are written with the raw image's vertex decisions, which
    the topology stage reads back (:func:`_vertex_decisions`), so that ``segtopo run`` and
    ``segtopo segment`` + ``segtopo measure`` give the same cell table.
    """
    from segtopo.pipeline import frames as F

    task = {**next(_segment_tasks(stack, kw, window=1, drift=False)), "single": True}
    ((lab, vertices),) = next(F.ordered(submit, F.segment_window, [task]))
    lab = np.asarray(lab).astype(np.int32, copy=False)
    wide = lab.size and int(lab.max()) > np.iinfo(np.uint16).max
    _write_label_stack(out, [lab], n_frames=1, shape=stack.shape, stack=stack,
                       dtype=np.uint32 if wide else np.uint16, vertices=vertices)
    return [out.name] + ([_VERTEX_SIDECAR] if out.name.endswith(".zarr") else [])


def _run_segment(stack: Stack, folder: Path, kw: dict, pool=None, stream=None) -> list[str]:
    """Segment a raw stack into ``labels.tif`` (or ``labels.ome.zarr``).

    A time-lapse as :func:`segtopo.segment.segment_stack` segments it; a single image (one
    frame) as :func:`segtopo.segment.segment` does, with its vertex decisions
    (:func:`_segment_single`).

    ``pool``: spread windows of frames over workers (:mod:`segtopo.pipeline.frames`);
    ``stream``: a :class:`segtopo.pipeline.frames.Broadcast` given every frame's labels
    (int32) as they are made, closed at the end (abandoned if the labels are written
    again: more labels than uint16 holds).
    """
    from segtopo.pipeline import frames as F

    out = _labels_output(stack, folder, kw)
    submit, in_flight, cluster = (None, 1, False) if pool is None else (*pool, False)[:3]
    if stack.n_frames == 1:  # never streamed (:func:`_streamed`)
        return _segment_single(stack, out, kw, submit)

    def frames(listeners=None):
        # a time-lapse is segmented as one (streamed): daughters of rounded, dividing cells
        # that a frame merges with a neighbour are split back (segment_stack, temporal=True).
        # Windows of frames are segmented on the workers (with the drift between their
        # frames); the temporal pass runs here, in order (segtopo.pipeline.frames).
        tasks = _segment_tasks(stack, kw, window=F.CLUSTER_WINDOW if cluster else F.WINDOW,
                               drift=True)
        windows = F.ordered(submit, F.segment_window, tasks, in_flight=in_flight)
        for lab in F.temporal_pass(windows):
            if listeners is not None:
                listeners.put(np.asarray(lab).astype(np.int32, copy=False))
            yield lab

    try:
        _write_label_stack(out, frames(stream), n_frames=stack.n_frames, shape=stack.shape,
                           stack=stack)
    except _LabelOverflow:
        if stream is not None:  # its listeners read the labels from the file instead
            stream.abandon()
            stream = None
        _write_label_stack(out, frames(), n_frames=stack.n_frames, shape=stack.shape,
                           dtype=np.uint32, stack=stack)
    if stream is not None:
        stream.close()
    return [out.name]


def _run_labels(stack: Stack, folder: Path, kw: dict) -> list[str]:
    out = _labels_output(stack, folder, kw)
    try:
        _write_label_stack(out, _iter_input_labels(stack), n_frames=stack.n_frames,
                           shape=stack.shape, stack=stack)
    except _LabelOverflow:
        _write_label_stack(out, _iter_input_labels(stack), n_frames=stack.n_frames,
                           shape=stack.shape, dtype=np.uint32, stack=stack)
    return [out.name]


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


def _json_clean(d: dict) -> dict:
    return _jsonable(d)


def _run_sigma(stack: Stack, folder: Path, kw: dict) -> list[str]:
    from segtopo import stats

    tracks = pd.read_csv(folder / "tracks.csv")
    divisions = pd.read_csv(folder / "divisions.csv")
    sigma = stats.sigma_table(tracks, divisions, frame_interval=stack.frame_interval, **kw)
    write_csv(folder / "sigma.csv", sigma)
    fit = stats.fit_sigma(sigma, confidence=kw.get("confidence", 0.95))
    write_json(folder / "sigma_fit.json", _json_clean(fit))
    return ["sigma.csv", "sigma_fit.json"]


def _run_a_n(stack: Stack, folder: Path, kw: dict) -> list[str]:
    from segtopo import stats

    tracks = pd.read_csv(folder / "tracks.csv")
    t1 = pd.read_csv(folder / "t1.csv")
    write_csv(folder / "a_n.csv", stats.a_n_table(tracks, t1, **kw))
    return ["a_n.csv"]


def _first_raw_frame(stack: Stack, k: int):
    if stack.kind == "tissue_analyzer" and stack.image:  # the raw image beside its folder
        from segtopo import io

        with contextlib.suppress(InputError):
            img = next(io.iter_frames(stack.image))
            return img if img.shape == tuple(stack.shape) else None
        return None
    if stack.kind != "raw":
        return None
    for i, img in enumerate(_iter_raw_frames(stack)):
        if i == k:
            return img
    return None


def _for_plot(cedh: pd.DataFrame) -> pd.DataFrame:
    """A CEDH table whose intervals contain the fraction exactly (rounding at 0 and 1)."""
    f = cedh[C.FRACTION]
    return cedh.assign(**{C.CI_LOW: np.fmin(cedh[C.CI_LOW], f),
                          C.CI_HIGH: np.fmax(cedh[C.CI_HIGH], f)})


def _run_figures(stack: Stack, folder: Path, kw: dict, pool=None) -> list[str]:
    """The pixel figures of a stack (overlay, time-lapse animation), drawn with Pillow.

    Its charts (cedh.png, sigma.png, a_n.png) are drawn by the batch's figure stage in the
    main process (:func:`segtopo.pipeline.summary.stack_charts`), so that matplotlib is
    imported once per run rather than once per worker. With ``pool`` (a frame-parallel
    run), the overlay and the animation's pictures, in one part per worker, are drawn on
    the workers (:func:`figure_part`) and written here: the same bytes.
    """
    from segtopo.figures import overlay as FO
    from segtopo.pipeline import frames as F

    frame = int(kw.get("frame", 0))
    frame = min(max(frame, 0), stack.n_frames - 1)
    parts = [{"part": "overlay", "frame": frame}]
    animate = stack.n_frames >= 2 and (folder / "tracks.csv").is_file()
    if animate:
        shown = FO.timelapse_frames(stack.n_frames)
        n = 1 if pool is None else max(1, pool[1] // F.IN_FLIGHT)  # the number of workers
        for chunk in np.array_split(np.arange(len(shown)), min(n, len(shown))):
            parts.append({"part": "pictures", "frames": [shown[i] for i in chunk],
                          "since": shown[chunk[0] - 1] if chunk[0] > 0 else -1})
    tasks = [{**part, "stack": stack, "folder": os.fspath(folder)} for part in parts]
    submit = None if pool is None else pool[0]
    if submit is None:  # every part here: the cell table read once
        cells = _read_cells(folder)
        tasks = [{**task, "cells": cells} for task in tasks]
    drawn = list(F.ordered(submit, figure_part, tasks, in_flight=len(tasks)))
    write_bytes(folder / "overlay.png", drawn[0])
    if not animate:
        return ["overlay.png"]
    FO.save_gif(folder / "timelapse.gif", [pic for pics in drawn[1:] for pic in pics],
                divisions=pd.read_csv(folder / "divisions.csv"),
                t1=pd.read_csv(folder / "t1.csv"))
    return ["overlay.png", "timelapse.gif"]


def figure_part(task: dict):
    """A part of a stack's figures, drawn from its outputs in ``folder``; may run on a worker.

    ``part``: "overlay" (the PNG bytes of the overlay of ``frame``) or "pictures" (the
    animation's pictures of ``frames``, :func:`segtopo.figures.overlay.timelapse_pictures`,
    ``since`` the frame drawn before them).
    """
    from segtopo.figures import overlay as FO
    from segtopo.pipeline import frames as F

    F._one_opencv_thread()
    stack, folder = task["stack"], Path(task["folder"])
    cells = task["cells"] if "cells" in task else _read_cells(folder)
    if task["part"] == "overlay":
        frame = task["frame"]
        return FO.overlay_png(_first_raw_frame(stack, frame), _read_frame(folder, frame),
                              cells[cells[C.FRAME] == frame],
                              title=f"{stack.name}, frame {frame}", pixel_size=stack.pixel_size)
    frames = zip(task["frames"], itertools.repeat(None),
                 _label_pages(_labels_path(folder), at=task["frames"]))
    return FO.timelapse_pictures(  # flat colours: no raw read
        frames, cells, tracks=pd.read_csv(folder / "tracks.csv"),
        divisions=pd.read_csv(folder / "divisions.csv"), t1=pd.read_csv(folder / "t1.csv"),
        pixel_size=stack.pixel_size, frame_interval=stack.frame_interval,
        n_frames=stack.n_frames, name=stack.name, since=task["since"])


_RUNNERS: dict[str, Callable] = {
    "segment": _run_segment,
    "labels": _run_labels,
    "topology": _run_topology,
    "cedh": _run_cedh,
    "track": _run_track,
    "sigma": _run_sigma,
    "a_n": _run_a_n,
    "figures": _run_figures,
}


def _stage_context(stage: str, stack: Stack, inputs: dict) -> dict:
    """What, besides parameters and upstream keys, a stage's result depends on."""
    if stage == "segment":
        return {"inputs": inputs["sources"], "correction": inputs.get("correction"),
                "mask": inputs.get("mask"), "axes": stack.axes, "projection": stack.projection,
                "channel": stack.channel, "n_frames": stack.n_frames}
    if stage == "labels":
        return {"inputs": inputs["sources"], "kind": stack.kind, "axes": stack.axes,
                "n_frames": stack.n_frames}
    if stage == "topology":
        return {"pixel_size": stack.pixel_size, "mask": inputs.get("mask")}
    if stage == "sigma":
        return {"frame_interval": stack.frame_interval}
    if stage == "track":
        return {"frame_interval": stack.frame_interval, "pixel_size": stack.pixel_size,
                "lineage": inputs.get("lineage")}
    if stage == "figures":
        return {"raw": inputs["sources"] if stack.kind == "raw" else inputs.get("image"),
                "name": stack.name}
    return {}


def _upstream(stage: str, stages: list[str]) -> list[str]:
    first = stages[0]
    needs = STAGES[stage].needs
    out = []
    for n in needs:
        n = first if n == "labels" else n
        if n in stages and n != stage:
            out.append(n)
    return out


def _job_params(stage: str, params: dict, *, labels_format: str = "tiff") -> dict:
    """The parameters a stage runs with (tracking shares the neighbour rule of topology).

    The first stage also gets the format of the labels it writes (a part of its key).
    """
    out = dict(params.get(stage, {}))
    if stage in ("segment", "labels") and labels_format != "tiff":
        out["_labels_format"] = labels_format
    if stage == "track":
        topo = params.get("topology", {})
        out["_topology"] = {"background": topo.get("background", 0),
                            "min_contact": topo.get("min_contact", 1)}
    return out


_WORKER_LOCK: list = []


def _worker_init(main_pid: int, workers_lock: str):  # pragma: no cover - in workers
    """Set up a worker process: die with the main process, one OpenCV thread, lock held.

    The worker holds a shared lock on ``workers_lock`` for its whole life, so a new run in
    the same folder waits until every worker of a killed run is gone; and it exits as soon
    as the main process ``main_pid`` is gone (checked every 0.2 s), so that no worker of
    a killed run goes on writing.
    """
    import fcntl
    import threading

    with contextlib.suppress(Exception):
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    with contextlib.suppress(Exception):
        import cv2

        cv2.setNumThreads(1)
    with contextlib.suppress(OSError):
        fh = open(workers_lock, "a")
        fcntl.flock(fh, fcntl.LOCK_SH)
        _WORKER_LOCK.append(fh)

    def watch():
        while True:
            time.sleep(0.2)
            try:
                os.kill(main_pid, 0)
            except ProcessLookupError:
                os._exit(70)
            except PermissionError:
                pass

    threading.Thread(target=watch, name="segtopo-parent-watch", daemon=True).start()


def _cpu_wait() -> float:
    """Seconds this thread has waited, runnable, for a CPU (Linux schedstat; 0 elsewhere)."""
    try:
        with open(f"/proc/self/task/{threading.get_native_id()}/schedstat") as fh:
            return int(fh.read().split()[1]) / 1e9
    except (OSError, ValueError, IndexError):
        return 0.0


_FRAME_PARALLEL = ("segment", "topology", "figures")
"""Stages whose frames are spread over the workers when a stack runs frame-parallel."""

_BESIDE = {"topology": ("track",), "figures": ("sigma", "a_n", "cedh")}
"""Frame-parallel runs: the cell tables (on the workers) are computed while this process
tracks (both read only the labels); the figures (drawn on the workers) while this process
makes the tables of sigma_n, a_n and the CEDH. The stages that read them wait for them."""

_READS = {"figures": ("track", "topology")}
"""What a stage reads of the stack's outputs, when the frame-parallel order runs it before
stages it needs by plan (:func:`_stage_order`): the figures draw the labels, cell tables
and tracks, not the sigma_n, a_n or CEDH tables (their keys are in its key all the same)."""

_STREAMED = ("topology", "track")
"""Frame-parallel runs: stages given the labels frame by frame as the segmentation makes
them (each in a thread here; the cell tables' chunks go on to the workers), so that they
run while the workers segment later frames."""


def _stage_order(stages: list[str], frame_parallel: bool) -> list[str]:
    """The order to run a stack's stages in (results do not depend on it).

    As planned; or, frame-parallel, the stages reading the cell table after tracking and its
    followers, so that tracking runs while the workers build the cell table, and the figures
    right after tracking, so that the workers draw them while this process makes the last
    tables (:data:`_BESIDE`, :data:`_READS`).

    Examples
    --------
    >>> _stage_order(["segment", "topology", "cedh", "track", "sigma", "figures"], True)
    ['segment', 'topology', 'track', 'figures', 'sigma', 'cedh']
    """
    if not frame_parallel or "track" not in stages:
        return list(stages)
    late = [s for s in stages if "topology" in STAGES[s].needs and s != "track"]
    order = [s for s in stages if s not in late]
    if "figures" in late:
        order.insert(order.index("track") + 1, "figures")
    return order + [s for s in late if s not in order]


def _streamed(stack: Stack, stages: list[str], valid: Callable) -> list[str]:
    """The stages to feed from the segmentation's labels stream (frame-parallel runs).

    ``valid(stage)``: the stage's cache record, or None when it is to be computed.
    """
    if stages[0] != "segment" or valid("segment") is not None or stack.n_frames == 1:
        return []  # a single image: its cell table reads the vertex decisions of its labels
    return [s for s in _STREAMED if s in stages and not (s == "track" and stack.lineage)
            and valid(s) is None]


def _listen(stream, streamed: list[str], compute: Callable, background: dict,
            threads: contextlib.ExitStack, *, measure: dict) -> None:
    """Start the streamed stages on the labels stream (futures into ``background``).

    When both run, tracking is given the frames the workers measured with the cell tables
    (the first step of tracking, :func:`segtopo.track.tracker.measure_frame`), through a
    second stream, instead of the label images.
    """
    from segtopo.pipeline import frames as F

    if "topology" in streamed and "track" in streamed:
        measured = threads.enter_context(F.Broadcast())
        background["topology"] = stream.listen(
            lambda labels: compute("topology", labels=labels, measured=(measured, measure)),
            "topology")
        background["track"] = measured.listen(lambda frames: compute("track", labels=frames),
                                              "track")
        return
    for s in streamed:
        background[s] = stream.listen(lambda labels, s=s: compute(s, labels=labels), s)


def _run_stack(job: dict, pool: tuple | None = None) -> dict:
    """Run (or take from the cache) every stage of one stack; never raises.

    ``pool`` is ``(submit, in_flight)`` to spread the frames of the frame-parallel stages
    over workers (:mod:`segtopo.pipeline.frames`); None computes everything here.

    Returns
    -------
    dict
        ``stack``, ``status`` ("ok" / "failed"), ``error`` (one line or None), ``inputs``
        (file -> SHA-256), ``stages`` (stage -> ``cached``, ``seconds``,
        ``computed_seconds``, ``key``), ``keys``, ``seconds``.
    """
    from segtopo.pipeline import frames as F

    F._one_opencv_thread()  # a stack on a dask worker (a batch of many stacks)
    t_start, cpu_start, wait_start = time.perf_counter(), time.process_time(), _cpu_wait()
    stack = Stack(**job["stack"])
    folder = Path(job["folder"])
    out = {"stack": stack.name, "status": "ok", "error": None, "inputs": {}, "stages": {},
           "keys": {}, "seconds": 0.0, "kind": stack.kind, "n_frames": stack.n_frames}
    stage = "inputs"
    try:
        hashes = {"sources": [_sha256_file(s) for s in stack.sources]}
        out["inputs"] = dict(zip(stack.sources, hashes["sources"], strict=False))
        for aux in ("correction", "mask", "image", "lineage"):
            p = getattr(stack, aux)
            if p:
                hashes[aux] = _sha256_file(p)
                out["inputs"][p] = hashes[aux]
        stages = job["stages"]
        keys: dict[str, str] = {}
        for stage in stages:  # planned order: a stage after the stages it reads
            keys[stage] = _key(stage, job["params"].get(stage, {}), job["version"],
                               [keys[u] for u in _upstream(stage, stages)],
                               _stage_context(stage, stack, hashes))
        background: dict = {}  # stage -> future of a stage running beside the next ones
        records: dict = {}  # a stage's cache record, checked once (its outputs are hashed)

        def valid(name):
            if name not in records:
                records[name] = _valid_record(folder, name, keys[name])
            return records[name]

        streamed = _streamed(stack, stages, valid) if pool is not None else []

        def compute(stage, key, params, **given):
            t0 = time.perf_counter()
            extra = {"pool": pool} if pool is not None and stage in _FRAME_PARALLEL else {}
            outputs = _RUNNERS[stage](stack, folder, dict(params), **extra, **given)
            dt = time.perf_counter() - t0
            _write_record(folder, stage, key, outputs, dt)
            out["stages"][stage] = {"cached": False, "seconds": round(dt, 4),
                                    "computed_seconds": round(dt, 4), "key": key}

        def wait(name):
            nonlocal stage
            stage, waiting = name, stage  # an error there is that stage's
            try:
                background.pop(name).result()
            except F.Abandoned:  # the labels were written again: read them from the file
                compute(name, keys[name], job["params"].get(name, {}))
            stage = waiting

        with contextlib.ExitStack() as threads:
            stream = threads.enter_context(F.Broadcast()) if streamed else None
            for stage in _stage_order(stages, pool is not None):
                params = job["params"].get(stage, {})
                key = keys[stage]
                for u in (*_upstream(stage, stages), *_READS.get(stage, ())):
                    if u in background:  # wait for the stages it reads
                        wait(u)
                if stage in streamed:  # running since the segmentation started
                    continue
                rec = valid(stage)
                if rec is not None:
                    out["stages"][stage] = {"cached": True, "seconds": 0.0,
                                            "computed_seconds": rec.get("seconds"), "key": key}
                    continue
                _drop_record(folder, stage)
                if stream is not None and stage == stages[0]:
                    _listen(stream, streamed, lambda s, **given: compute(
                        s, keys[s], job["params"].get(s, {}), **given), background, threads,
                        measure=_measure_options(stack, job["params"].get("track", {})))
                    for s in streamed:
                        _drop_record(folder, s)
                    compute(stage, key, params, stream=stream)
                elif pool is not None and stage in _BESIDE and any(
                        s in stages for s in _BESIDE[stage]):
                    from concurrent.futures import ThreadPoolExecutor

                    ex = threads.enter_context(ThreadPoolExecutor(1, f"segtopo-{stage}"))
                    background[stage] = ex.submit(compute, stage, key, params)
                else:
                    compute(stage, key, params)
            for name in list(background):
                wait(name)
        out["stages"] = {st: out["stages"][st] for st in stages}
        out["keys"] = keys
    except Exception as exc:  # one failing stack never stops the batch
        msg = " ".join(str(exc).split()) or type(exc).__name__
        if not isinstance(exc, InputError):
            msg = f"{type(exc).__name__}: {msg}"
        out["status"] = "failed"
        out["error"] = f"{stage}: {msg}"
    out["seconds"] = round(time.perf_counter() - t_start, 4)
    out["cpu_seconds"] = round(time.process_time() - cpu_start, 4)
    out["cpu_wait_seconds"] = round(_cpu_wait() - wait_start, 4)
    return out
