"""Executing a batch: workers, the output-folder lock, progress, :func:`run_batch`.

Workers are local processes or a dask.distributed cluster.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from segtopo import __version__
from segtopo._atomic import write_json
from segtopo._validate import InputError
from segtopo.pipeline.cache import _LOCK, _WORKERS_LOCK, _key, _remove, code_version
from segtopo.pipeline.frames import IN_FLIGHT
from segtopo.pipeline.plan import Plan, _natural, describe_plan, frame_parallel, plan_batch
from segtopo.pipeline.runners import _job_params, _run_stack, _worker_init
from segtopo.pipeline.scene import _jsonable
from segtopo.pipeline.summary import (
    _pool,
    _run_batch_stage,
    _run_models,
    _run_simulation,
    _simulation_summary,
    _stack_folder,
    _summary_figures,
)


def available_workers() -> int:
    """Number of cores this process may run on (``os.sched_getaffinity``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@dataclasses.dataclass
class BatchResult:
    """What :func:`run_batch` did.

    Attributes
    ----------
    outdir : Path
    manifest : dict
        The content of ``manifest.json``.
    failed : list of str
        Names of the stacks that failed.
    exit_code : int
        0 when every stack succeeded, 1 when some failed.
    report : Path or None
    """

    outdir: Path
    manifest: dict
    failed: list
    exit_code: int
    report: Path | None = None


class _Progress:
    """A progress bar with ETA on stderr (tqdm on a terminal, one line per stack otherwise)."""

    def __init__(self, total: int, enabled: bool | None):
        self.total, self.done, self.t0 = total, 0, time.perf_counter()
        stream = sys.stderr
        self.enabled = bool(enabled) if enabled is not None else stream.isatty()
        self.bar = None
        if self.enabled and total and stream.isatty():
            try:
                from tqdm import tqdm

                tqdm.monitor_interval = 0
                import shutil

                cols = shutil.get_terminal_size((100, 20)).columns or 100
                self.bar = tqdm(total=total, unit="stack", file=stream, ncols=min(cols, 120),
                                desc="segtopo run")
            except ModuleNotFoundError:  # pragma: no cover
                self.bar = None

    def update(self, result: dict):
        self.done += 1
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.set_postfix_str(f"{result['stack']} {result['status']}", refresh=False)
            self.bar.update(1)
            return
        el = time.perf_counter() - self.t0
        eta = el / self.done * (self.total - self.done)
        print(f"[{self.done}/{self.total}] {result['stack']}: {result['status']} "
              f"({result['seconds']:.1f} s; elapsed {el:.0f} s, ETA {eta:.0f} s)",
              file=sys.stderr, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()


_LOCK_WAIT = 20.0
"""Seconds a run waits for another run (or a killed run's workers) to leave its folder."""


@contextlib.contextmanager
def _locked(outdir: Path, *, wait: float | None = None):
    """Hold the output folder for this run.

    Waits up to ``wait`` seconds for a run still writing there (or the worker processes of a
    killed run, which exit within a fraction of a second) before giving up.
    """
    import fcntl

    outdir.mkdir(parents=True, exist_ok=True)
    deadline = time.monotonic() + (_LOCK_WAIT if wait is None else wait)

    def acquire(handle):
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return
            except OSError:
                if time.monotonic() > deadline:
                    raise InputError(
                        f"{outdir}: another segtopo run is writing to this folder; wait for "
                        "it to finish or choose another -o folder") from None
                time.sleep(0.05)

    with open(outdir / _LOCK, "w") as fh:
        acquire(fh)
        # only waited for: the workers of this run take it shared
        with open(outdir / _WORKERS_LOCK, "a") as workers:
            acquire(workers)
        yield


def _remove_partial_files(outdir: Path) -> int:
    """Delete the temporary files an interrupted run left behind (``.<name>.*.tmp``)."""
    n = 0
    for p in list(outdir.rglob(".*.tmp")):
        if p.exists() or p.is_symlink():
            _remove(p)  # a file, or a folder (a Zarr store being written)
            n += 1
    return n


_PRELOAD = ("segtopo.pipeline", "segtopo.io", "segtopo.segment", "segtopo.topology",
            "segtopo.stats", "segtopo.track", "segtopo.lineage", "segtopo.figures.overlay")
"""Modules the fork server imports once (missing ones are skipped): what a worker running
every stage of a stack needs (its figures are drawn with Pillow: no matplotlib)."""

_FRAME_PRELOAD = ("segtopo.pipeline.frames", "segtopo.pipeline.runners", "segtopo.segment",
                  "segtopo.topology", "segtopo.track.tracker", "segtopo.figures.overlay",
                  "skimage.segmentation", "skimage.measure", "skimage.morphology",
                  "skimage.filters", "scipy.spatial")
"""What the workers of a frame-parallel run need (segmentation windows, cell tables,
tracking's first step, figure frames, and the modules segmentation imports on its first
call): 1.5 s of CPU to import against 2-2.5 s for :data:`_PRELOAD` (3 s with matplotlib,
which the workers never use), so the fork server is ready before the main process has
planned the run."""


_TAIL_IMPORTS = ("scipy.special", "scipy.optimize")
"""What the main process imports only for a stack's last tables (sigma_n's intervals and
fit, once the last frame is tracked: :mod:`segtopo.stats` imports them there, not when
planning). In a frame-parallel run they are imported beside the work
(:func:`_importing_beside`), while the main process mostly waits for the workers, instead of
after the last frame, when nothing else runs."""


@contextlib.contextmanager
def _importing_beside(modules):
    """Import ``modules`` in a thread of this process while the body runs (missing: skipped).

    The import lock makes a later ``import`` of one of them wait for this one, never run it
    twice. The thread is joined on the way out.
    """
    import importlib

    def load():
        for name in modules:
            with contextlib.suppress(ImportError):
                importlib.import_module(name)

    th = threading.Thread(target=load, name="segtopo-imports", daemon=True)
    th.start()
    try:
        yield
    finally:
        th.join()


def _worker_context(frames: bool = False):
    """The fork-server context of the workers (``frames``: a frame-parallel run's preload).

    The preload counts only when the fork server starts: the first call of a process
    decides (:func:`start_workers`).
    """
    import multiprocessing

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(_FRAME_PRELOAD if frames else _PRELOAD))
    return ctx


def start_workers(frames: bool = False) -> None:
    """Start the fork server of the local worker processes now, in the background.

    Optional: :func:`run_batch` starts it when needed. Calling this first lets it import the
    stage modules while this process reads the scene and plans the batch; ``frames``: for a
    run of one stack, frame-parallel (its workers import less).
    """
    from multiprocessing import forkserver

    _worker_context(frames)
    with _main_module_hidden():
        forkserver.ensure_running()


@contextlib.contextmanager
def _main_module_hidden():
    """Keep worker processes from re-running ``__main__`` when it is not a real file.

    Workers only unpickle ``segtopo.pipeline.runners._run_stack``; a main module read from stdin
    or typed at a prompt cannot be re-imported by them, so it is not offered.
    """
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if main is None or path is None or os.path.isfile(path):
        yield
        return
    del main.__file__
    try:
        yield
    finally:
        main.__file__ = path


def _execute(jobs: list[dict], *, workers: int, scheduler: str | None,
             on_result: Callable[[dict], None]) -> str:
    """Run the stack jobs; call ``on_result`` for each as it finishes. Return a description."""
    if scheduler:
        try:
            from distributed import Client, as_completed
        except ModuleNotFoundError:
            raise InputError("--scheduler needs dask.distributed: pip install "
                             "'segtopo[dask]'") from None
        try:
            client = Client(scheduler, set_as_default=False, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"--scheduler {scheduler}: cannot connect ({exc}); check the "
                             "address (e.g. tcp://host:8786) and that the scheduler runs") from None
        try:
            if frame_parallel(len(jobs), workers, scheduler):
                n = max(1, len(client.scheduler_info().get("workers", {})))

                def submit(fn, task):
                    return client.submit(fn, task, pure=False)

                with _importing_beside(_TAIL_IMPORTS):
                    for job in jobs:
                        on_result(_run_stack(job, pool=(submit, IN_FLIGHT * n, True)))
                return (f"dask.distributed scheduler {scheduler} (the frames of the stack over "
                        f"{n} workers)")
            futures = client.map(_run_stack, jobs, pure=False)
            for fut in as_completed(futures, loop=client.loop):
                on_result(fut.result())
        finally:
            client.close()
        return f"dask.distributed scheduler {scheduler}"
    if workers <= 1 or not jobs:
        for job in jobs:
            on_result(_run_stack(job))
        return "in-process (1 worker)"
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    # Workers start from a fork server, never by forking this process: a forked child of a
    # process whose native thread pools (OpenCV's) have run can deadlock, and this process
    # cannot tell whether they have. The server imports the stage modules once (before any
    # thread pool exists), so workers start with them loaded instead of each importing them.
    parallel_frames = frame_parallel(len(jobs), workers, scheduler)
    ctx = _worker_context(parallel_frames)
    lock = os.fspath(Path(jobs[0]["outdir"]) / _WORKERS_LOCK)
    if parallel_frames:
        # fewer stacks than workers (one long movie): each stack in turn, its frames
        # spread over the workers, the sequential parts here (segtopo.pipeline.frames)
        with _importing_beside(_TAIL_IMPORTS), _main_module_hidden(), ProcessPoolExecutor(
                max_workers=workers, mp_context=ctx, initializer=_worker_init,
                initargs=(os.getpid(), lock)) as ex:
            for job in jobs:
                on_result(_run_stack(job, pool=(ex.submit, IN_FLIGHT * workers)))
        return f"local processes ({workers} workers, the frames of each stack in parallel)"
    n = min(workers, len(jobs))

    def broken(job, exc):
        return {"stack": job["stack"]["name"], "status": "failed",
                "error": f"worker process died ({exc})", "inputs": {}, "stages": {},
                "keys": {}, "seconds": 0.0, "kind": job["stack"]["kind"],
                "n_frames": job["stack"]["n_frames"]}

    with _main_module_hidden(), ProcessPoolExecutor(
            max_workers=n, mp_context=ctx, initializer=_worker_init,
            initargs=(os.getpid(), lock)) as ex:
        futures = {}
        for job in jobs:
            try:
                futures[ex.submit(_run_stack, job)] = job
            except BrokenProcessPool as exc:
                on_result(broken(job, exc))
        for fut in as_completed(futures):
            try:
                res = fut.result()
            except BrokenProcessPool as exc:
                res = broken(futures[fut], exc)
            on_result(res)
    return f"local processes ({n} workers)"


def _versions() -> dict:
    from importlib import metadata

    out = {}
    for dist in ("numpy", "scipy", "scikit-image", "opencv-python-headless", "networkx",
                 "pandas", "tifffile", "matplotlib", "laptrack", "dask", "distributed"):
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[dist] = metadata.version(dist)
    return out


def run_batch(scene, outdir, *, workers: int | None = None, scheduler: str | None = None,
              progress: bool | None = None, log: Callable[[str], None] | None = None,
              report: bool = True, labels_format: str = "tiff") -> BatchResult:
    """Run a scene: every needed stage of every stack, then the batch stages and the report.

    Parameters
    ----------
    scene : Scene or str or Path
        A scene, or the path of a scene file.
    outdir : str or Path
        Output folder (created); finished work found there is reused.
    workers : int, optional
        Local worker processes; default :func:`available_workers`. 1 runs in this process.
    scheduler : str, optional
        Address of a dask.distributed scheduler; the stacks run there instead.
    progress : bool, optional
        Show a progress bar with ETA on stderr (default: when stderr is a terminal).
    log : callable, optional
        Receives the plan and the terminal summary as text (e.g. ``print``).
    report : bool
        Write ``report.html``.
    labels_format : {"tiff", "zarr"}
        The labels of each stack as ``labels.tif`` (one page per frame) or as an OME-Zarr
        label image ``labels.ome.zarr`` (:func:`segtopo.ngff.write_labels`).

    Returns
    -------
    BatchResult

    Raises
    ------
    InputError
        A bad scene, contradictory options, or an output folder in use by another run.
    """
    plan = scene if isinstance(scene, Plan) else plan_batch(scene)
    scene = plan.scene
    if workers is not None and scheduler:
        raise InputError("give either --workers (local processes) or --scheduler (a dask "
                         "cluster), not both")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise InputError(f"--workers must be an integer >= 1, got {workers!r}")
    workers = available_workers() if workers is None else workers
    if labels_format not in ("tiff", "zarr"):
        raise InputError(f"--labels-format must be tiff or zarr, got {labels_format!r}")
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise InputError(f"{outdir}: exists and is not a folder; choose another -o folder")
    if log:
        log(describe_plan(plan, workers=workers, scheduler=scheduler))
    t0 = time.perf_counter()
    with _locked(outdir):
        _remove_partial_files(outdir)
        params = {k: _jsonable(dataclasses.asdict(v)) for k, v in scene.params.items()}
        jobs = []
        for s in sorted(plan.stacks, key=lambda s: (-s.n_frames * s.shape[0] * s.shape[1],
                                                    _natural(s.name))):
            jobs.append({"stack": dataclasses.asdict(s), "outdir": os.fspath(outdir.resolve()),
                         "folder": os.fspath(_stack_folder(outdir, plan, s.name).resolve()),
                         "stages": plan.stages[s.name],
                         "params": {st: _job_params(st, params, labels_format=labels_format)
                                    for st in plan.stages[s.name]},
                         "version": code_version()})
        results: dict[str, dict] = {}
        manifest = {
            "segtopo_version": __version__,
            "segtopo_code": code_version(),
            "python": sys.version.split()[0],
            "dependencies": _versions(),
            "scene": scene.resolved(),
            "scene_text": scene.text,
            "outdir": os.fspath(outdir.resolve()),
            "scheduler": None,
            "plan": {"stages": plan.stages, "batch_stages": plan.batch_stages,
                     "skipped": [list(x) for x in plan.skipped]},
            "stacks": {},
            "summary": {},
            "status": "running",
        }
        bar = _Progress(len(jobs), progress)

        def on_result(res):
            results[res["stack"]] = res
            bar.update(res)
            manifest["stacks"] = {k: results[k] for k in sorted(results, key=_natural)}
            write_json(outdir / "manifest.json", manifest)

        try:
            manifest["scheduler"] = _execute(jobs, workers=workers, scheduler=scheduler,
                                             on_result=on_result)
        finally:
            bar.close()
        ok = [s.name for s in plan.stacks if results.get(s.name, {}).get("status") == "ok"]
        failed = [s.name for s in plan.stacks if s.name not in ok]
        summary: dict[str, dict] = {}
        upstream = [(n, results[n]["keys"]) for n in ok]
        pool_key = None
        if "pool" in plan.batch_stages and ok:
            pool_key = _key("pool", {k: params.get(k, {}) for k in ("cedh", "sigma", "a_n")},
                            code_version(), upstream, plan.flat)
            summary["pool"] = _run_batch_stage(outdir, "pool", pool_key,
                                               lambda: _pool(outdir, plan, ok, params))
        models_key = None
        if "models" in plan.batch_stages:
            models_key = _key("models", scene.models, code_version(), pool_key)
            summary["models"] = _run_batch_stage(outdir, "models", models_key,
                                                 lambda: _run_models(outdir, plan))
        if "simulate" in plan.batch_stages:
            dpi = int(params.get("figures", {}).get("dpi", 120))
            sim_keys = []
            for spec in scene.simulate:
                folder = outdir / "simulations" / spec["name"]
                k = _key("simulate", spec, code_version(), dpi)
                sim_keys.append(k)
                summary[f"simulate:{spec['name']}"] = _run_batch_stage(
                    outdir, "simulate", k, lambda f=folder, sp=spec: _run_simulation(f, sp, dpi),
                    folder=folder)
            summary["simulate"] = _run_batch_stage(
                outdir, "simulation_summary", _key("simulation_summary", sim_keys, code_version()),
                lambda: _simulation_summary(outdir, scene.simulate))
        if (pool_key or models_key) and "figures" not in scene.skip:
            dpi = int(params.get("figures", {}).get("dpi", 120))
            fig_key = _key("summary_figures", dpi, code_version(), pool_key, models_key,
                           scene.name)
            summary["figures"] = _run_batch_stage(
                outdir, "figures", fig_key, lambda: _summary_figures(outdir, plan, dpi))
        manifest["summary"] = summary
        manifest["stacks"] = {k: results[k] for k in sorted(results, key=_natural)}
        manifest["n_stacks"] = len(plan.stacks)
        manifest["failed"] = failed
        manifest["seconds"] = round(time.perf_counter() - t0, 3)
        manifest["status"] = "finished" if not failed else "finished with failures"
        manifest["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        write_json(outdir / "manifest.json", manifest)
        report_path = None
        if report:
            from segtopo import report as R

            report_path = R.write_report(outdir, manifest)
        if log:
            from segtopo import report as R

            log(R.terminal_summary(outdir, manifest))
    return BatchResult(outdir=outdir, manifest=manifest, failed=failed,
                       exit_code=1 if failed else 0, report=report_path)
