"""The first stage of a stack: ``segment`` or ``labels``, writing its labels output.

``segment``: raw frames -> labels (a time-lapse as ``segment_stack``, a single image as
``segment`` with its vertex decisions); ``labels``: input labels read as they are.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from segtopo.pipeline.cache import _remove
from segtopo.pipeline.plan import Stack
from segtopo.pipeline.stack_files import (
    _LABEL_FILES,
    _VERTEX_SIDECAR,
    _aux_frames,
    _iter_input_labels,
    _iter_raw_frames,
    _LabelOverflow,
    _per_frame,
    _write_label_stack,
)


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
