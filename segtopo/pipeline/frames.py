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
  frame cross every window's start), and the plan says so. A single image (a stack of
  one frame) is one task, ``segment(frame, return_vertices=True)`` as ``segtopo segment``
  runs it (no temporal layer), its vertex decisions written with its labels.
* **topology**: cell tables of chunks of frames, computed on the workers, concatenated in
  frame order.
* tracking, sigma_n, a_n and CEDH run in the main process, sequentially (they are cheap
  beside segmentation, and tracking links frame t to t+1 in order).
* **figures**: the overlay and the time-lapse animation's pictures, in one part per
  worker, are drawn on the workers from the stack's outputs and written by the main
  process (:func:`segtopo.pipeline.stage_figures.figure_part`).

The stages are pipelined: the labels the temporal pass yields go, frame by frame, to the
``labels.tif`` writer and to the stages that read them (:class:`Broadcast`): the cell
tables (chunks of frames sent to the workers) and tracking (a thread of the main process),
so that tracking and the temporal pass run while the workers segment later frames, instead
of stage after stage. When the labels stage is cached, the cell tables are read by the
workers from ``labels.tif`` (or ``labels.ome.zarr``) instead.

At most ``in_flight`` windows are submitted and not yet consumed, and each listener holds
at most :data:`QUEUE` frames, so memory is flat in the number of frames and bounded in the
number of workers (:func:`ordered`).
"""

from __future__ import annotations

import contextlib
import queue
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator

import numpy as np

WINDOW = 1
"""Frames per segmentation task on local workers. One, so that the pipeline fills and
drains fast: the temporal pass starts when the first frame is back, and the workers' last
frames end at most one frame's segmentation apart, half a frame on average (0.2 s at 512 x
512; with windows of 2, half a window, 0.4 s, of one worker's time was lost at the end);
each window but the first also carries the raw frame before it (for the drift), so a raw
frame is sent twice, a millisecond of the 0.4 s it takes to segment it."""

CLUSTER_WINDOW = 2
"""Frames per segmentation task, and per cell-table task, on a dask cluster. Small, as on
local workers, but 2: every task costs the client's event loop (in the main process) a few
milliseconds of messages, which windows of 1 frame would double; its results are held by
the worker until they are taken, and the temporal pass starts when the first window is
back."""

TABLE_CHUNK = 1
"""Frames per cell-table task: the temporal pass yields the last two frames together, once
the last window is back, and their tables (tracking's last frames wait for them) are then
made on two workers at once."""

IN_FLIGHT = 3
"""Tasks in flight per worker (one running, two queued: the temporal pass may take up to two
windows' time to take a result before a worker runs out of work)."""

QUEUE = 8
"""Frames of labels a listener of the labels stream may hold (:class:`Broadcast`)."""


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


class Abandoned(Exception):
    """The labels stream was abandoned (an error, or written again from its start)."""


_END = object()


class Broadcast:
    """One stream of frames handed to several consumers, each in a thread of its own.

    ``put`` gives a frame to every listener (blocking while a listener's queue of
    :data:`QUEUE` frames is full: back-pressure, memory flat); ``close`` ends the stream;
    ``abandon`` ends it with :class:`Abandoned` raised in the listeners' iterators. A
    listener that stops (an error, its future holds it) is given no more frames; the
    stream goes on for the others.

    Examples
    --------
    >>> with Broadcast() as b:
    ...     total = b.listen(sum)
    ...     for x in range(4):
    ...         b.put(x)
    ...     b.close()
    ...     total.result()
    6
    """

    def __init__(self, size: int = QUEUE):
        self._size = size
        self._queues: list[queue.Queue] = []
        self._futures: list = []
        self._threads: list[threading.Thread] = []

    def listen(self, fn: Callable[[Iterator], object], name: str = "listener"):
        """Run ``fn(frames)`` in a thread ``segtopo-{name}`` on the stream; its future."""
        from concurrent.futures import Future

        q: queue.Queue = queue.Queue(self._size)
        fut: Future = Future()

        def frames():
            while True:
                item = q.get()
                if item is _END:
                    return
                if isinstance(item, Abandoned):
                    raise item
                yield item

        def run():
            try:
                fut.set_result(fn(frames()))
            except BaseException as exc:  # noqa: BLE001 - handed to the future
                fut.set_exception(exc)

        th = threading.Thread(target=run, name=f"segtopo-{name}", daemon=True)
        self._queues.append(q)
        self._futures.append(fut)
        self._threads.append(th)
        th.start()
        return fut

    def _send(self, item) -> None:
        for q, fut in zip(self._queues, self._futures, strict=True):
            while not fut.done():  # a listener that has stopped reads no more
                try:
                    q.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue

    def put(self, frame) -> None:
        """Give ``frame`` to every listener still reading."""
        self._send(frame)

    def close(self) -> None:
        """End the stream: the listeners' iterators stop."""
        self._send(_END)

    def abandon(self) -> None:
        """End the stream with :class:`Abandoned` raised in the listeners' iterators."""
        self._send(Abandoned("the labels stream was abandoned"))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if exc[0] is not None:
            self.abandon()
        for th in self._threads:
            th.join()
        return False


def _same_table(task: dict, measure: dict) -> bool:
    """Whether tracking's cell table of a frame is the cell table asked for (no mask).

    Both are ``topology.cell_table`` of the frame; the same table when the options are
    the same (topology's only ``background`` and ``min_contact``, whole numbers, as tracking
    takes them; the same pixel size).
    """
    opts = task["options"]
    return (set(opts) <= {"background", "min_contact"}
            and all(type(v) is int for v in opts.values())
            and opts.get("background", 0) == measure["background"]
            and opts.get("min_contact", 1) == measure["min_contact"]
            and task["pixel_size"] == measure["pixel_size"])


_DASK_READY: list = []


def _one_opencv_thread() -> None:
    """On a dask worker: OpenCV on one thread, and large arrays from the heap, once.

    As on the local workers: the tasks are one per worker thread, so OpenCV's own thread
    pool in each would oversubscribe the cores. And dask starts its workers with
    ``MALLOC_TRIM_THRESHOLD_=65536``, which turns off glibc's adaptive mmap threshold: every
    array of 128 KiB or more is then mapped and unmapped afresh, its pages faulted in and
    zeroed each time; the task threads of the long-movie benchmark took 1.5-2 x the CPU time
    of the local workers' for the same frames. The mmap threshold is set to 32 MiB here
    (``mallopt``; memory is still returned to the system when freed at the heap's top).
    Nothing elsewhere (dask not imported, or this is not one of its workers).
    """
    dist = sys.modules.get("distributed")
    if dist is None or _DASK_READY:
        return
    try:
        dist.get_worker()
    except ValueError:
        return
    import cv2

    cv2.setNumThreads(1)
    with contextlib.suppress(OSError, AttributeError):
        import ctypes

        ctypes.CDLL("libc.so.6").mallopt(-3, 32 << 20)  # M_MMAP_THRESHOLD
    _DASK_READY.append(True)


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
        ``lead`` (the first frame is the previous window's last: dropped from the result),
        ``single`` (the one frame of a single image: segmented as :func:`segtopo.segment.
        segment` segments it, with its vertex decisions).

    Returns
    -------
    list of (labels, ridge, drift, fixed)
        :func:`segtopo.segment.segment_frames` of the window, the labels sent as uint16
        when they fit (half the bytes; :func:`temporal_pass` makes them int32 again).
        With ``single``: ``[(labels, vertices)]``, ``segment(frame, return_vertices=True)``
        (the single-image defaults, no temporal layer; what ``segtopo segment`` writes).
    """
    from segtopo import segment as S

    _one_opencv_thread()
    frames = task.get("frames")
    if frames is None:  # the worker reads its frames itself (an OME-Zarr store)
        from segtopo import ngff

        frames = list(ngff.iter_frames(**task["read"]))
    if task.get("single"):
        (frame,), (extra,) = frames, task["extras"]
        lab, vertices = S.segment(frame, **task["options"], **extra, return_vertices=True)
        return [(_packed(lab), vertices)]
    per_frame = {key: [e.get(key) for e in task["extras"]] for key in ("correction", "mask")
                 if any(key in e for e in task["extras"])}
    previous = None
    if task.get("lead"):  # the previous window's last raw frame: only for the drift onto
        previous, frames = frames[0], frames[1:]  # this window's first frame, not segmented
        per_frame = {key: v[1:] for key, v in per_frame.items()}
    return [(_packed(lab), *rest) for lab, *rest in S.segment_frames(
        frames, drift=task["drift"], previous=previous, **task["options"], **per_frame)]


def _packed(lab: np.ndarray) -> np.ndarray:
    """Labels as uint16 when they fit (the same values, half the bytes to send)."""
    top = np.iinfo(np.uint16).max
    return lab.astype(np.uint16) if lab.size == 0 or (lab.min() >= 0 and lab.max() <= top) \
        else lab


def temporal_pass(windows: Iterable[list[tuple]], *, temporal: bool = True) -> Iterator:
    """The sequential temporal layer over the windows' results, in time order.

    :func:`segtopo.segment.temporal_pass` of the windows' frames, one after another: the
    labels of :func:`segtopo.segment.segment_stack`.
    """
    from segtopo import segment as S

    frames = ((np.asarray(lab).astype(np.int32, copy=False), *rest)
              for window in windows for lab, *rest in window)
    yield from S.temporal_pass(frames, temporal=temporal)


def table_chunk(task: dict):
    """Cell tables of frames ``start`` .. ``stop - 1`` of a stack's labels; runs on a worker.

    ``task``: ``frames`` (the label frames) or ``labels`` (path of labels.tif /
    labels.ome.zarr, to read them from), ``start``, ``stop``, ``masks`` (list of per-frame
    masks or None), ``pixel_size``, ``options`` (keyword arguments of
    :func:`segtopo.topology.cell_table`), optionally ``measure`` (keyword arguments of
    :func:`segtopo.track.tracker.measure_frame`: the first step of tracking, which needs
    no state, done here too), optionally ``vertices`` (the vertex decisions of frame 0,
    ``cell_table(vertices=)``). Returns one DataFrame; with ``measure``, the DataFrame and
    the list of measured frames.
    """
    import pandas as pd

    from segtopo import topology as T
    from segtopo.pipeline.stack_files import _label_pages

    _one_opencv_thread()
    tables, measured = [], []
    masks = task["masks"] or [None] * (task["stop"] - task["start"])
    labels = task.get("frames")
    if labels is None:
        labels = _label_pages(task["labels"], task["start"], task["stop"])
    measure = task.get("measure")
    vertices = task.get("vertices")  # of frame 0 (a single raw image), or None
    shared = measure is not None and task["masks"] is None and vertices is None \
        and _same_table(task, measure)
    if measure is not None:
        from segtopo.track.tracker import measure_frame
    for t, lab, m in zip(range(task["start"], task["stop"]), labels, masks, strict=True):
        lab = np.asarray(lab).astype(np.int32, copy=False)
        if measure is not None:
            measured.append(measure_frame(t, lab, **measure))
        if shared:  # the table tracking measured is this one: not computed twice
            tables.append(measured[-1].cells.copy())
            continue
        tables.append(T.cell_table(lab, frame=t, pixel_size=task["pixel_size"],
                                   mask=None if m is None else np.asarray(m) != 0,
                                   vertices=vertices if t == 0 else None, **task["options"]))
    table = pd.concat(tables, ignore_index=True)
    return table if measure is None else (table, measured)
