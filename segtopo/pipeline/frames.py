"""Frame-parallel work on one stack: windows of frames on workers, results kept in order.

A long movie is one stack, so a batch of one stack has nothing to spread over workers at
the level of stacks. Its frame-wise work is spread instead:

* **segment**: windows of consecutive frames (:data:`WINDOW` frames each) are segmented
  on the workers, each frame on its own (:func:`segtopo.segment.segment` is a function of
  one frame); inside a window the worker also computes the drift of the tissue between
  consecutive frames, the expensive, pairwise part of the temporal layer. The temporal
  layer itself (mitotic daughters split back, :func:`segtopo.segment.segment_stack`)
  carries a state from frame to frame that no window can rebuild from its own frames (a
  cell's "seen growing" history reaches back arbitrarily far), so it runs **sequentially**
  in the main process, frame by frame in time order, using the drifts of the window when
  its previous frame is the one the window saw (not split) and computing the drift itself
  otherwise (at the first frame of every window, and after a split). The labels are the
  serial run's, byte for byte: the same functions on the same arrays.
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
"""Frames per segmentation task (one drift is computed by the main process per window)."""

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
        ``frames`` (list of 2D arrays), ``extras`` (per frame: dict of per-frame
        ``correction`` / ``mask``), ``options`` (keyword arguments of ``segment``),
        ``drift`` (compute the drift between consecutive frames of the window).

    Returns
    -------
    list of (labels, ridge, drift, fixed)
        Per frame: its labels, the ridge data of its segmentation (which the temporal pass
        reuses to split daughters), the drift from the window's previous frame to it (None
        for the first frame of the window, or without ``drift``), and whether the frame is
        authoritative (a correction mask with marks, or user seeds: never split).
    """
    from segtopo import segment as S

    options = {**S._segment_defaults(), **task["options"]}
    out = []
    prev = None
    for frame, extra in zip(task["frames"], task["extras"], strict=True):
        user = {**task["options"], **extra}
        lab, ridge = S._segment_image(frame, **{**options, **extra})
        drift = None
        if task["drift"] and prev is not None:
            from segtopo._drift import estimate_drift

            drift = estimate_drift(prev, lab)
        fixed = user.get("seeds") is not None or (
            user.get("correction") is not None and bool(np.any(user["correction"])))
        out.append((lab, ridge, drift, fixed))
        prev = lab
    return out


def temporal_pass(windows: Iterable[list[tuple]], *, temporal: bool = True) -> Iterator:
    """The sequential temporal layer over the segmented windows, in time order.

    Yields the final labels of each frame: exactly :func:`segtopo.segment.segment_stack`'s
    for the same frames and options (the drifts the windows computed are used only where
    they are the drift the serial pass would compute: same previous labels, same frame).
    """
    tracker = _HintedTracker() if temporal else None
    for window in windows:
        for lab, ridge, drift, fixed in window:
            yield lab if tracker is None else tracker.step(lab, ridge, split=not fixed,
                                                           drift=drift)


def _tracker_base():
    from segtopo import segment as S

    return S._MitosisTracker


class _HintedTracker:
    """segment_stack's mitosis tracker, taking the drift a worker computed when it applies.

    The tracker moves the previous frame's labels by the drift between them and the new
    frame (``_moved_prev``). A worker computed that drift between the *unsplit* labels of
    the two frames; it is the drift the tracker needs exactly when the previous frame was
    not split (the tracker kept the very array the worker segmented), which is checked by
    identity. Otherwise the tracker estimates it itself, as in the serial run.
    """

    def __init__(self):
        base = _tracker_base()
        hinted = self

        class Tracker(base):
            def _moved_prev(self, lab):
                if hinted._drift is None:
                    return super()._moved_prev(lab)
                from segtopo import segment as S

                dy, dx = hinted._drift
                return S._shift_labels(self.prev, int(round(dy)), int(round(dx)))

        self._tracker = Tracker()
        self._drift = None
        self._raw_prev = None  # the unsplit labels of the previous frame

    def step(self, lab, ridge, *, split: bool, drift=None):
        """The temporal step of one frame (see ``segment_stack``); returns its labels."""
        ok = drift is not None and self._raw_prev is not None \
            and self._tracker.prev is self._raw_prev
        self._drift = drift if ok else None
        out = self._tracker.step(lab, ridge, split=split)
        self._raw_prev = lab
        return out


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
