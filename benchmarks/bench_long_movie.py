"""One long movie: 1 and 2 local workers and a 2-worker Dask LocalCluster, in one run.

    python benchmarks/bench_long_movie.py            # 200 frames of 1024 x 1024
    python benchmarks/bench_long_movie.py --quick    # 60 frames of 512 x 512, and 24
    python benchmarks/bench_long_movie.py --acceptance-only --repeats 3   # 24 only, ~2.5 min

The 24-frame movie is the size of #17's acceptance check (one stack of >= 20 frames:
``--workers 2`` >= 1.7 x ``--workers 1``); its rows are timed as the whole ``segtopo run``
command (``command_seconds``: interpreter start, imports, planning, report), as a user or
the check would time it (``benchmarks/results/long_movie_acceptance.csv`` with
``--acceptance-only``).

Builds a synthetic raw time-lapse (segtopo.synthetic.proliferating_timelapse: a drifting,
dividing tissue, membranes rendered with noise) and a movie a tenth as long (its first
frames). To keep the set-up short, ``--distinct`` frames are simulated and played forward
and back (0, 1, ..., K-1, K-2, ..., 0, 1, ...): every frame is segmented and tracked as
any other (the reversed stretches show cells merging instead of dividing), so the costs
are those of a real movie of that length. Then ``segtopo run MOVIE -o OUT`` runs, a fresh
process each, with ``--workers 1``, ``--workers 2`` and ``--scheduler`` of a 2-worker
``distributed.LocalCluster`` (one thread each), on the long and the short movie, and on
the long movie stored as OME-Zarr (``--workers 2``). Printed and written to
``benchmarks/results/long_movie.csv``:

* wall time of the whole command (``command_seconds``, without a dask cluster's start-up)
  and of the run (``run_batch``), best of ``--repeats``, and the speed-ups over one worker;
* the wall time on two idle cores at least (``idle_bound_s``, from CPU seconds, so not
  from the load): the main process's CPU before the stacks' work (imports, planning; the
  fork server imports beside it), then the stacks' work shared evenly by the two cores (at
  least the main process's own), then the main process's tail (pooled tables, report); the
  1-worker run's is its CPU time. ``idle_bound_speedup`` is the most 2 workers can gain;
  filling and draining the pipeline come on top;
* peak memory: the largest sum of the resident sizes of the run's process tree (the main
  process, its worker processes, the cluster's processes), sampled every 50 ms;
* whether every output file is byte-identical to the one-worker run (TIFF and OME-Zarr
  inputs give the same tables);
* the reference measured in the same run: the speed-up of two processes over one on a
  pure-Python CPU loop (bench_workers.py), i.e. the most two workers can gain on this
  machine right now, and the load average;
* per-frame cost of each stage (one worker): segmentation of one frame, the drift between
  two frames, the temporal pass as the serial run does it (drift included) and what is left
  of it when the workers give the drift, a cell table, tracking's first step (measuring a
  frame: on the workers in a frame-parallel run) and the rest of tracking (linking: in the
  main process), all measured in this process on the first frames; and each stage of the
  one-worker run (its manifest: ``run:<stage>``);
* per run: CPU seconds of the main process and of the others, the seconds the main thread
  (and the other processes' main threads) waited, runnable, for a CPU (other load), and
  each process's own peak memory; the main process's CPU seconds thread by thread (the
  main thread: start, temporal pass, writing the labels; tracking; the cell tables'
  thread; importing scipy.stats beside the work; the pool's result thread; the figures);
  and the drain: the wall time after the last segmentation window came back, and the CPU
  seconds the main process and the others used in it (the last tables and linking,
  tracking's finalisation, CEDH, sigma_n, a_n, figures, report: mostly serial, which
  ``idle_bound_s`` counts as shared);
* ``--baseline FOLDER``: also 1 and 2 workers (``1@base``, ``2@base``) with the segtopo
  package in FOLDER (``git archive main segtopo | tar -x -C FOLDER``), a before/after
  under the same load; ``speedup`` of those rows is against ``1@base``;
* the CPU seconds a frame costs (the long movie's minus the short one's, over the frames
  between them, so that start-up cancels) and the speed-up they allow on two idle cores:
  a 2-worker run needs at least max(main, (main + others) / 2) a frame. The measure to
  read when the machine is loaded; start-up and the tail (CEDH, figures) come on top.
  ``--costs-only SIZE`` measures the first ones, and tracking, on 6 frames of SIZE x SIZE.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import tifffile

sys.path.insert(0, os.fspath(Path(__file__).resolve().parent))
from bench_workers import cpu_ceiling, files  # noqa: E402

from segtopo import ngff, synthetic  # noqa: E402
from segtopo._atomic import write_csv  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"

_RUNNER = r"""
import json, sys, time
t_start = time.perf_counter()
movie, out, mode = sys.argv[1:4]
from segtopo.pipeline import batch
phases = {}
_execute = batch._execute
def timed(*a, **k):  # the main process's CPU before, during and after the stacks' work
    phases["before"] = time.process_time()
    try:
        return _execute(*a, **k)
    finally:
        phases["during"] = time.process_time() - phases["before"]
batch._execute = timed
import threading
from concurrent.futures import process as _process
threads = {}  # thread name -> CPU seconds it used (the main process's threads, by role)
def counted(run):
    def wrapper(self):
        try:
            return run(self)
        finally:
            name = self.name.rsplit("_", 1)[0] if self.name[-1:].isdigit() else self.name
            name = "executor" if name.startswith("Thread-") else name
            threads[name] = threads.get(name, 0.0) + time.thread_time()
    return wrapper
threading.Thread.run = counted(threading.Thread.run)
_process._ExecutorManagerThread.run = counted(_process._ExecutorManagerThread.run)
from segtopo.pipeline import frames as F
last = {}
_ordered = F.ordered
def ordered(submit, fn, tasks, **kw):  # when the last segmentation window came back
    for res in _ordered(submit, fn, tasks, **kw):
        if fn is F.segment_window:
            last["window"], last["cpu"] = time.perf_counter(), time.process_time()
        yield res
F.ordered = ordered
from segtopo.cli import main
argv = ["run", movie, "-o", out, "--frame-interval", "300", "--quiet"]
cluster_s = cluster_cpu = started = 0.0
if mode == "dask":
    from distributed import LocalCluster
    t0, c0 = time.perf_counter(), time.process_time()
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=":0")
    cluster_s, cluster_cpu = time.perf_counter() - t0, time.process_time() - c0
    import psutil  # the cluster's processes' own start-up: not the run's
    started = sum(sum(p.cpu_times()[:2]) for p in psutil.Process().children(recursive=True))
    code = main(argv + ["--scheduler", cluster.scheduler_address])
    t_end, threads["MainThread"] = time.perf_counter(), time.thread_time()
    command, end = time.perf_counter() - t_start - cluster_s, time.process_time()
    cluster.close()
else:
    code = main(argv + ["--workers", mode])
    t_end, threads["MainThread"] = time.perf_counter(), time.thread_time()
    command, end = time.perf_counter() - t_start, time.process_time()
assert code == 0, code
seconds = json.loads(open(out + "/manifest.json").read())["seconds"]
print(json.dumps({"seconds": seconds, "command_seconds": command,
                  "main_before_s": phases["before"] - cluster_cpu,
                  "main_during_s": phases["during"],
                  "main_after_s": end - phases["before"] - phases["during"],
                  "others_started_s": started, "threads": threads,
                  "last_window": last.get("window", t_end),
                  "tail_s": t_end - last.get("window", t_end),
                  "main_tail_s": end - last.get("cpu", end)}))
"""


def make_movie(path: Path, *, frames: int, size: int, distinct: int, seed: int = 0,
               images=None):
    """A raw TIFF movie of ``frames`` frames, ``distinct`` of them simulated (ping-pong).

    ``images``: the simulated frames of an earlier call (the same ``size``, ``distinct`` and
    ``seed``), not simulated again. Returns them.
    """
    k = max(2, min(distinct, frames))
    if images is None or len(images) < k:
        images = synthetic.proliferating_timelapse((size, size), n_frames=k, cell_diameter=20.0,
                                                   sigma_A=0.002, seed=seed).images
    period = 2 * k - 2
    order = [t % period if t % period < k else period - t % period for t in range(frames)]
    tifffile.imwrite(path, (images[i] for i in order), shape=(frames, size, size),
                     dtype=images.dtype, photometric="minisblack", metadata={"axes": "TYX"})
    return images


def to_zarr(tif: Path, store: Path) -> None:
    from segtopo import io

    info = io.image_info(tif)
    ngff.write_image(store, io.iter_frames(tif), n_frames=info.n_frames, shape=info.shape[1:],
                     dtype=info.dtype)


def _schedstat_wait(pid: int) -> float:
    """Seconds process ``pid`` has waited, runnable, for a CPU (Linux; 0 elsewhere)."""
    try:
        with open(f"/proc/{pid}/schedstat") as fh:
            return int(fh.read().split()[1]) / 1e9
    except (OSError, ValueError, IndexError):
        return 0.0


def _role(p, root_pid: int) -> str:
    """A short name of a process of the run's tree (``root_pid``: the run's main process)."""
    parent = p.parent()
    if parent is not None and parent.pid != root_pid and "forkserver" in " ".join(
            parent.cmdline()):  # the local workers are forked by the fork server
        return "worker"
    text = " ".join(p.cmdline())
    for key, name in (("forkserver", "forkserver"), ("spawn_main", "worker"),
                      ("resource_tracker", "tracker")):
        if key in text:
            return name
    return "other"


def run(movie: Path, out: Path, mode: str, code: str | None = None) -> dict:
    """One ``segtopo run`` in a fresh process; its wall time and the tree's peak memory.

    Also the CPU seconds of the main process and of the others (workers, the cluster's
    processes), the seconds the main thread waited, runnable, for a CPU (time lost to other
    load on the machine), and each process's own peak (``processes``: role and MiB, the
    largest first), to see which process makes the tree's peak.
    """
    import psutil

    env = dict(os.environ)
    if code:  # another version of segtopo (a folder holding its package), for a before/after
        env["PYTHONPATH"] = os.pathsep.join([code, *filter(None, [env.get("PYTHONPATH")])])
    mode = mode.split("@")[0]
    proc = subprocess.Popen([sys.executable, "-c", _RUNNER, os.fspath(movie), os.fspath(out),
                             mode], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=out.parent)
    peak = [0]
    cpu: dict = {}  # pid -> last CPU seconds seen
    wait: dict = {}
    own: dict = {}  # pid -> (role, peak rss)
    series: list = []  # (time, CPU seconds of the other processes so far)
    stop = threading.Event()

    def sample():
        try:
            root = psutil.Process(proc.pid)
        except psutil.Error:
            return
        while not stop.is_set():
            total = 0
            try:
                for p in [root, *root.children(recursive=True)]:
                    try:
                        with p.oneshot():
                            rss = p.memory_info().rss
                            c = p.cpu_times()
                        total += rss
                        cpu[p.pid] = c.user + c.system
                        wait[p.pid] = _schedstat_wait(p.pid)
                        role = own[p.pid][0] if p.pid in own else (
                            "main" if p.pid == root.pid else _role(p, root.pid))
                        own[p.pid] = (role, max(rss, own.get(p.pid, ("", 0))[1]))
                    except psutil.Error:
                        pass
            except psutil.Error:
                break
            peak[0] = max(peak[0], total)
            series.append((time.perf_counter(), sum(v for k, v in cpu.items() if k != root.pid)))
            time.sleep(0.05)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    stdout, stderr = proc.communicate()
    stop.set()
    th.join()
    if proc.returncode != 0:
        raise RuntimeError(f"{mode} on {movie.name} failed:\n{stderr[-3000:]}")
    res = json.loads(stdout.strip().splitlines()[-1])
    roles = {pid: role for pid, (role, _) in own.items()}
    fork = sum(v for k, v in cpu.items() if roles.get(k) in ("forkserver", "tracker"))
    other = sum(v for k, v in cpu.items() if k != proc.pid) - res["others_started_s"]
    # on two idle cores: the main process's start (the fork server importing beside it;
    # a dask cluster's start-up left out, as from the wall times), then the stacks' work,
    # at best shared evenly by the cores (and at least the main process's own), then the
    # main process's tail: a lower bound of the wall time
    during = res["main_during_s"]
    bound = (max(res["main_before_s"], fork) + max(during, (during + other - fork) / 2)
             + res["main_after_s"]) if mode != "1" else (
        res["main_before_s"] + res["main_during_s"] + res["main_after_s"])
    # after the last segmentation window came back: the drain (tables and tracking of the
    # last frames, CEDH, sigma_n, a_n, figures, report), mostly serial
    before_tail = [c for t, c in series if t <= res["last_window"]]
    others_tail = max(sum(v for k, v in cpu.items() if k != proc.pid)
                      - (before_tail[-1] if before_tail else 0.0), 0.0)
    threads = ", ".join(f"{k} {v:.2f}" for k, v in sorted(res.pop("threads").items(),
                                                           key=lambda kv: -kv[1]))
    return {**res, "peak_mib": peak[0] / 2**20, "others_tail_s": others_tail,
            "main_threads": threads,
            "main_cpu_s": cpu.get(proc.pid, 0.0), "other_cpu_s": other,
            "idle_bound_s": bound,
            "main_cpu_wait_s": wait.get(proc.pid, 0.0),
            "others_cpu_wait_s": sum(v for k, v in wait.items() if k != proc.pid),
            "processes": " ".join(f"{r}:{m / 2**20:.0f}" for r, m in
                                  sorted(own.values(), key=lambda v: -v[1]))}


def _cpu_columns(res: dict) -> dict:
    return {"command_seconds": round(res["command_seconds"], 2),
            "idle_bound_s": round(res["idle_bound_s"], 2),
            "main_before_s": round(res["main_before_s"], 2),
            "main_during_s": round(res["main_during_s"], 2),
            "main_after_s": round(res["main_after_s"], 2),
            "main_cpu_s": round(res["main_cpu_s"], 2), "other_cpu_s": round(res["other_cpu_s"], 2),
            "main_cpu_wait_s": round(res["main_cpu_wait_s"], 2),
            "others_cpu_wait_s": round(res["others_cpu_wait_s"], 2),
            "tail_s": round(res["tail_s"], 2), "main_tail_s": round(res["main_tail_s"], 2),
            "others_tail_s": round(res["others_tail_s"], 2),
            "load_before": round(res["load_before"], 2), "processes_mib": res["processes"],
            "main_threads_cpu_s": res["main_threads"]}


def stage_costs(frames, manifest: dict, n_frames: int) -> dict:
    """Seconds per frame of each stage (see the module docstring)."""
    from segtopo import topology
    from segtopo._drift import estimate_drift
    from segtopo.pipeline import frames as F

    t0 = time.perf_counter()
    win = F.segment_window({"frames": list(frames), "extras": [{}] * len(frames),
                            "options": {}, "drift": False})
    seg = (time.perf_counter() - t0) / len(frames)
    t0 = time.perf_counter()
    for (a, *_), (b, *_) in zip(win[:-1], win[1:], strict=True):
        estimate_drift(a, b)
    drift = (time.perf_counter() - t0) / max(len(win) - 1, 1)
    t0 = time.perf_counter()
    labs = list(F.temporal_pass([win]))  # without drifts given: the serial pass, drift included
    temporal = (time.perf_counter() - t0) / len(frames)
    t0 = time.perf_counter()
    for t, lab in enumerate(labs):
        topology.cell_table(lab, frame=t)
    table = (time.perf_counter() - t0) / len(frames)
    from segtopo import track
    from segtopo.track.tracker import measure_frame

    t0 = time.perf_counter()
    measured = [measure_frame(t, lab) for t, lab in enumerate(labs)]
    measure = (time.perf_counter() - t0) / len(frames)
    t0 = time.perf_counter()
    track.track(measured)
    link = (time.perf_counter() - t0) / len(frames)
    out = {"segment_frame": seg, "drift_pair": drift, "temporal_pass_serial": temporal,
           "temporal_pass_given_drift": max(temporal - drift * (len(frames) - 1) / len(frames),
                                            0.0), "cell_table": table,
           "track_measure": measure, "track_link": link}
    stages = next(iter(manifest["stacks"].values()))["stages"]
    for st in ("segment", "topology", "track", "sigma", "a_n", "cedh", "figures"):
        if st in stages:
            out[f"run:{st}"] = stages[st]["seconds"] / n_frames
    return out


def frame_costs(size: int, n: int = 6) -> dict:
    """Seconds per frame of each per-frame stage at ``size`` x ``size``, in this process."""
    from segtopo import track

    tl = synthetic.proliferating_timelapse((size, size), n_frames=n, cell_diameter=20.0,
                                           sigma_A=0.002, seed=1)
    out = stage_costs(tl.images, {"stacks": {"x": {"stages": {}}}}, n)
    from segtopo.pipeline import frames as F

    labs = list(F.temporal_pass([F.segment_window({"frames": list(tl.images),
                                                   "extras": [{}] * n, "options": {},
                                                   "drift": False})]))
    t0 = time.perf_counter()
    track.track(labs)
    out["track"] = (time.perf_counter() - t0) / n
    out["cells_per_frame"] = float(np.mean([lab.max() for lab in labs]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--distinct", type=int, default=20,
                    help="frames simulated (the movie plays them forward and back)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--quick", action="store_true",
                    help="60 frames of 512 x 512, and the acceptance movie of 24")
    ap.add_argument("--acceptance", type=int, default=None, metavar="FRAMES",
                    help="also a movie of FRAMES frames (the acceptance check's size; "
                         "default 24 with --quick, none otherwise)")
    ap.add_argument("--acceptance-only", action="store_true",
                    help="only the acceptance movie (1 and 2 workers, dask): a minute a repeat")
    ap.add_argument("--costs-only", type=int, default=None, metavar="SIZE",
                    help="only the per-frame cost of each stage at SIZE x SIZE (6 frames)")
    ap.add_argument("--baseline", default=None, metavar="FOLDER",
                    help="also run 1 and 2 workers with the segtopo package in FOLDER (e.g. "
                         "`git archive main segtopo | tar -x -C FOLDER`): before and after in "
                         "the same run, as runners 1@base and 2@base")
    args = ap.parse_args(argv)
    modes = ("1", "2", "dask") + (("1@base", "2@base") if args.baseline else ())
    if args.baseline:
        args.baseline = os.fspath(Path(args.baseline).resolve())
    if args.costs_only:
        costs = frame_costs(args.costs_only)
        print(f"seconds per frame at {args.costs_only} x {args.costs_only} (load "
              f"{os.getloadavg()[0]:.1f}): "
              + ", ".join(f"{k} {v:.3f}" for k, v in costs.items()))
        RESULTS.mkdir(exist_ok=True)
        write_csv(RESULTS / f"frame_costs_{args.costs_only}.csv",
                  pd.DataFrame([{"stage": k, "seconds_per_frame": round(v, 4)}
                                for k, v in costs.items()]))
        return 0
    if args.quick or args.acceptance_only:
        args.frames, args.size = 60, 512
    if args.acceptance is None and (args.quick or args.acceptance_only):
        args.acceptance = 24
    if args.frames < 20:
        ap.error("use at least 20 frames")
    rows = []
    with tempfile.TemporaryDirectory(prefix="segtopo-long-") as tmp:
        tmp = Path(tmp)
        long_movie, short_movie = tmp / "long.tif", tmp / "short.tif"
        movies = {}
        images = None
        if not args.acceptance_only:
            images = make_movie(long_movie, frames=args.frames, size=args.size,
                                distinct=args.distinct)
            make_movie(short_movie, frames=args.frames // 10, size=args.size,
                       distinct=args.distinct, images=images)
            to_zarr(long_movie, tmp / "long.ome.zarr")
            movies = {"long": long_movie, "short": short_movie,
                      "long_zarr": tmp / "long.ome.zarr"}
            first = images[: min(len(images), 8)]
        if args.acceptance:
            movies["accept"] = tmp / "accept.tif"
            make_movie(movies["accept"], frames=args.acceptance, size=args.size,
                       distinct=args.distinct, images=images)
        print(f"movie: {args.frames} frames of {args.size} x {args.size} "
              f"({args.distinct} distinct), short: {args.frames // 10}, acceptance: "
              f"{args.acceptance or 'none'}", flush=True)
        refs, loads = [], []
        results: dict = {}
        for r in range(args.repeats):
            # the reference right before the runs of each repeat (the load changes)
            refs.append(cpu_ceiling())
            loads.append(os.getloadavg()[0])
            print(f"repeat {r}: reference, 2 processes / 1 on a CPU loop = {refs[-1]:.2f} x; "
                  f"load {loads[-1]:.1f}", flush=True)
            for name, movie in movies.items():
                for mode in (modes if name != "long_zarr" else ("2",)):
                    out = tmp / f"out_{name}_{mode.replace('@', '_')}_{r}"
                    load_run = os.getloadavg()[0]
                    res = run(movie, out, mode, args.baseline if "@" in mode else None)
                    res["ratio_repeat"] = r
                    key = (name, mode)
                    best = results.get(key)
                    if best is None or res["command_seconds"] < best["command_seconds"]:
                        results[key] = {**res, "out": out, "load_before": load_run}
                    else:
                        best["peak_mib"] = max(best["peak_mib"], res["peak_mib"])
                    print(f"  {name:<9} workers={mode:<4} {res['command_seconds']:7.1f} s "
                          f"(run_batch {res['seconds']:.1f} s; on two idle cores at least "
                          f"{res['idle_bound_s']:.1f} s) "
                          f"peak {res['peak_mib']:7.0f} MiB  CPU s main "
                          f"{res['main_cpu_s']:.1f} others {res['other_cpu_s']:.1f}, main "
                          f"waited {res['main_cpu_wait_s']:.1f} s for a CPU (the others' main "
                          f"threads {res['others_cpu_wait_s']:.1f} s); load before "
                          f"{load_run:.1f}; processes (MiB) {res['processes']}", flush=True)
                    print(f"  {'':<9} after the last window: {res['tail_s']:.1f} s, CPU s main "
                          f"{res['main_tail_s']:.2f} others {res['others_tail_s']:.2f}; main "
                          f"process's threads, CPU s: {res['main_threads']}", flush=True)
        refs.append(cpu_ceiling())
        loads.append(os.getloadavg()[0])
        ref, load = max(refs), float(np.mean(loads))
        print(f"reference at the end: {refs[-1]:.2f} x, load {loads[-1]:.1f}", flush=True)
        n_frames = {"long": args.frames, "short": args.frames // 10, "accept": args.acceptance}
        for name in [n for n in ("long", "short", "accept") if n in movies]:
            ref_files = files(results[(name, "1")]["out"])
            for mode in modes:
                res = results[(name, mode)]
                one = results[(name, "1@base" if "@" in mode else "1")]
                same = files(res["out"]) == ref_files
                rows.append({"movie": name, "frames": n_frames[name], "size": args.size,
                             "runner": mode, "seconds": round(res["seconds"], 2),
                             "speedup": round(one["seconds"] / res["seconds"], 3),
                             "command_speedup": round(one["command_seconds"]
                                                      / res["command_seconds"], 3),
                             "idle_bound_speedup": round(one["idle_bound_s"]
                                                         / res["idle_bound_s"], 3),
                             "peak_mib": round(res["peak_mib"], 1), "identical": same,
                             "cpu_loop_reference": round(ref, 3), "load": round(load, 2),
                             **_cpu_columns(res)})
        if "long" in movies:
            tif_tables = {k: v for k, v in files(results[("long", "1")]["out"]).items()
                          if k.endswith(".csv")}
            zarr_res, one = results[("long_zarr", "2")], results[("long", "1")]
            zarr_tables = {k: v for k, v in files(zarr_res["out"]).items() if k.endswith(".csv")}
            rows.append({"movie": "long_zarr", "frames": args.frames, "size": args.size,
                         "runner": "2", "seconds": round(zarr_res["seconds"], 2),
                         "speedup": round(one["seconds"] / zarr_res["seconds"], 3),
                         "command_speedup": round(one["command_seconds"]
                                                  / zarr_res["command_seconds"], 3),
                         "idle_bound_speedup": round(one["idle_bound_s"]
                                                     / zarr_res["idle_bound_s"], 3),
                         "peak_mib": round(zarr_res["peak_mib"], 1),
                         "identical": tif_tables == zarr_tables,
                         "cpu_loop_reference": round(ref, 3), "load": round(load, 2),
                         **_cpu_columns(zarr_res)})
            man = json.loads((results[("long", "1")]["out"] / "manifest.json").read_text())
            costs = stage_costs(first, man, args.frames)
        else:
            costs = {}
    table = pd.DataFrame(rows)
    print(table.drop(columns=["processes_mib", "main_threads_cpu_s"]).to_string(index=False))
    print("CPU-loop reference (2 processes / 1), before each repeat and at the end: "
          + ", ".join(f"{v:.2f}" for v in refs) + "; load averages "
          + ", ".join(f"{v:.1f}" for v in loads))
    if "long" in movies:
        mem = {m: table[(table.movie == "long") & (table.runner == m)].peak_mib.iloc[0]
               / table[(table.movie == "short") & (table.runner == m)].peak_mib.iloc[0]
               for m in ("1", "2", "dask")}
        print("peak memory, long / short movie (10 x the frames): "
              + ", ".join(f"{m}: {v:.2f} x" for m, v in mem.items()))
        extra = args.frames - args.frames // 10
        per_frame = {}
        for m in ("1", "2", "dask"):
            lo, sh = (table[(table.movie == n) & (table.runner == m)].iloc[0]
                      for n in ("long", "short"))
            per_frame[m] = ((lo.main_cpu_s - sh.main_cpu_s) / extra,
                            (lo.other_cpu_s - sh.other_cpu_s) / extra)
        # CPU seconds a frame costs (the long movie's minus the short one's, over the frames
        # between them: start-up and the fixed costs cancel); on two idle cores a 2-worker run
        # takes at least (main + others) / 2 per frame, and at least main
        print("CPU seconds per frame (long minus short movie): "
              + ", ".join(f"{m}: main {a:.3f} + others {b:.3f}" for m, (a, b) in per_frame.items()))
        one = sum(per_frame["1"])
        print("so on two idle cores, per frame, 2 workers >= "
              f"{max(sum(per_frame['2']) / 2, per_frame['2'][0]):.3f} s against "
              f"{one:.3f} s for 1: at most "
              f"{one / max(sum(per_frame['2']) / 2, per_frame['2'][0]):.2f} x from the frames")
        print("seconds per frame (one worker): "
              + ", ".join(f"{k} {v:.3f}" for k, v in costs.items()))
    if "accept" in movies:
        acc = table[table.movie == "accept"].set_index("runner")
        print(f"acceptance movie ({args.acceptance} frames), the whole `segtopo run` command: "
              + ", ".join(f"{m} {acc.command_seconds[m]:.1f} s ({acc.command_speedup[m]:.2f} x)"
                          for m in modes)
              + "; on two idle cores (CPU seconds, see idle_bound_s): "
              + ", ".join(f"{m} at most {acc.idle_bound_speedup[m]:.2f} x"
                          for m in modes if not m.startswith("1")))
        print("after the last segmentation window (the drain), wall / CPU s of the main "
              "process / of the others: " + ", ".join(
                  f"{m} {acc.tail_s[m]:.2f} / {acc.main_tail_s[m]:.2f} / "
                  f"{acc.others_tail_s[m]:.2f}" for m in modes))
    RESULTS.mkdir(exist_ok=True)
    suffix = ("_acceptance" if args.acceptance_only else "_quick" if args.quick else "") + (
        "_baseline" if args.baseline else "")  # a before/after keeps the plain files
    write_csv(RESULTS / f"long_movie{suffix}.csv", table)
    if costs:
        write_csv(RESULTS / f"long_movie_stages{suffix}.csv",
                  pd.DataFrame([{"stage": k, "seconds_per_frame": round(v, 4)}
                                for k, v in costs.items()]))
    ok = table["identical"].all()
    print("all outputs identical" if ok else "OUTPUTS DIFFER")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
