"""Frame-parallel work on one stack: windows of frames on workers, results kept in order.

A long movie is one stack, so a batch of one stack has nothing to spread over workers at
the level of stacks. Its frame-wise work is spread instead:

* **segment**: windows of consecutive frames (:data:`WINDOW` frames each) are segmented
  on the workers, each frame on its own (:func:`segtopo.segment.segment` is a function of
  one frame); inside a window the worker also computes the drift of the tissue between
  consecutive frames (phase correlation of the raw frames), the pairwise part of the
  temporal layer; every window but the first also carries the raw frame before it, not
  segmented, only for the drift onto its first frame. The temporal layer itself (mitotic
  daughters split back, :func:`segtopo.segment.segment_stack`) carries a state from frame
  to frame that no window can rebuild from its own frames (a cell's "seen growing" history
  reaches back arbitrarily far), so it runs **sequentially** in the main process, frame by
  frame in time order, with the drifts the workers measured. The labels are the serial
  run's, byte for byte: the same functions on the same arrays. A stack with one correction
  mask per frame is segmented as one stream instead (marks carried forward from frame to
  frame cross every window's start), and the plan says so.
* **topology**: cell tables of chunks of frames, read by the workers from ``labels.tif``
  (or ``labels.ome.zarr``), concatenated in frame order.
* tracking, sigma_n, a_n, CEDH and figures run in the main process, sequentially (they
  are cheap beside segmentation, and tracking links frame t to t+1 in order).

At most ``in_flight`` windows are submitted and not yet consumed, so memory is flat in
the number of frames and bounded in the number of workers (:func:`ordered`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator

import numpy as np

WINDOW = 4
"""Frames per segmentation task on local workers."""

CLUSTER_WINDOW = 16
"""Frames per segmentation task on a dask cluster (fewer, larger tasks)."""

TABLE_CHUNK = 8
"""Frames per cell-table task."""

IN_FLIGHT = 2
"""Tasks in flight per worker (one running, one queued)."""


def ordered(submit: Callable | None, fn: Callable, tasks: Iterable, *,
            in_flight: int = 1) -> Iterator:
    """Yield ``fn(task)`` for each task, in order, with at most ``in_flight`` tasks pending.

    Parameters
    ----------
    submit : callable or None
        ``submit(fn, task)`` returning a future with ``.result()`` (a
        :class:`concurrent.futures.Executor`'s or a dask.distributed ``Client``'s); None
        runs each task here, when its result is asked for.
    fn : callable
    tasks : iterable
        Consumed lazily: a task is taken only when there is room for it.
    in_flight : int
        Most tasks submitted but not yet yielded.

    Examples
    --------
    >>> list(ordered(None, abs, [-1, 2, -3]))
    [1, 2, 3]
    """
    if submit is None:
        for task in tasks:
            yield fn(task)
        return
    pending: deque = deque()
    try:
        for task in tasks:
            pending.append(submit(fn, task))
            if len(pending) >= max(1, in_flight):
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
    finally:
        for fut in pending:  # the consumer stopped early (an error): drop the rest
            fut.cancel()


def segment_window(task: dict) -> list[tuple]:
    """Segment the frames of one window; runs on a worker.

    Parameters
    ----------
    task : dict
        ``frames`` (list of 2D arrays; or ``read``, the keyword arguments of
        :func:`segtopo.ngff.iter_frames` for the window's frames of a store), ``extras``
        (per frame: dict of its ``correction`` and ``mask``, when the stack has them),
        ``options`` (keyword arguments of
        ``segment``), ``drift`` (also compute the drift between consecutive frames),
        ``lead`` (the first frame is the previous window's last: dropped from the result).

    Returns
    -------
    list of (labels, ridge, drift, fixed)
        :func:`segtopo.segment.segment_frames` of the window.
    """
    from segtopo import segment as S

    frames = task.get("frames")
    if frames is None:  # the worker reads its frames itself (an OME-Zarr store)
        from segtopo import ngff

        frames = list(ngff.iter_frames(**task["read"]))
    per_frame = {key: [e.get(key) for e in task["extras"]] for key in ("correction", "mask")
                 if any(key in e for e in task["extras"])}
    previous = None
    if task.get("lead"):  # the previous window's last raw frame: only for the drift onto
        previous, frames = frames[0], frames[1:]  # this window's first frame, not segmented
        per_frame = {key: v[1:] for key, v in per_frame.items()}
    return list(S.segment_frames(frames, drift=task["drift"], previous=previous,
                                 **task["options"], **per_frame))


def temporal_pass(windows: Iterable[list[tuple]], *, temporal: bool = True) -> Iterator:
    """The sequential temporal layer over the windows' results, in time order.

    :func:`segtopo.segment.temporal_pass` of the windows' frames, one after another: the
    labels of :func:`segtopo.segment.segment_stack`.
    """
    from segtopo import segment as S

    yield from S.temporal_pass((f for window in windows for f in window), temporal=temporal)


def table_chunk(task: dict):
    """Cell tables of frames ``start`` .. ``stop - 1`` of a stack's labels; runs on a worker.

    ``task``: ``labels`` (path of labels.tif / labels.ome.zarr), ``start``, ``stop``,
    ``masks`` (list of per-frame masks or None), ``pixel_size``, ``options`` (keyword
    arguments of :func:`segtopo.topology.cell_table`). Returns one DataFrame.
    """
    import pandas as pd

    from segtopo import topology as T
    from segtopo.pipeline.runners import _label_pages

    tables = []
    masks = task["masks"] or [None] * (task["stop"] - task["start"])
    for t, lab, m in zip(range(task["start"], task["stop"]),
                         _label_pages(task["labels"], task["start"], task["stop"]), masks,
                         strict=True):
        tables.append(T.cell_table(lab, frame=t, pixel_size=task["pixel_size"],
                                   mask=None if m is None else np.asarray(m) != 0,
                                   **task["options"]))
    return pd.concat(tables, ignore_index=True)
