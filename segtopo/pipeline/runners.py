"""Per-stack stage runners (they run in the worker processes, one stack each)."""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

from segtopo._validate import InputError
from segtopo.pipeline.cache import (
    _drop_record,
    _key,
    _sha256_file,
    _valid_record,
    _write_record,
)
from segtopo.pipeline.plan import Stack
from segtopo.pipeline.stage_figures import _run_figures
from segtopo.pipeline.stage_segment import _run_labels, _run_segment
from segtopo.pipeline.stage_tables import (
    _measure_options,
    _run_a_n,
    _run_cedh,
    _run_sigma,
    _run_topology,
    _run_track,
)
from segtopo.pipeline.stages import STAGES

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
