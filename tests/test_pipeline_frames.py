"""One stack over several workers (frame-parallel): the same bytes as the serial run."""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import _pipeline_data as D
import numpy as np
import pytest
import tifffile
from test_segment_temporal import SHAPE, _movie, _same_cell

from segtopo import pipeline
from segtopo.cli import main
from segtopo.pipeline import frames as F
from segtopo.pipeline.plan import Stack
from segtopo.pipeline.stage_segment import _run_segment
from segtopo.segment import segment_stack


@pytest.fixture(scope="module")
def movie(tmp_path_factory):
    """A scene of one 7-frame raw time-lapse (dividing, drifting tissue), no figures."""
    folder = tmp_path_factory.mktemp("movie")
    D.raw_timelapse(folder / "movie.tif", seed=7, n_frames=7)
    scene = folder / "scene.toml"
    scene.write_text('[scene]\nskip = ["figures"]\n[[inputs]]\npath = "movie.tif"\n'
                     'frame_interval = 60.0\n[segment]\ncell_diameter = 16.0\n')
    return scene


@pytest.fixture(scope="module")
def serial(movie, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial") / "out"
    assert main(["run", str(movie), "-o", str(out), "--workers", "1", "--quiet"]) == 0
    return D.result_files(out)


@pytest.fixture(scope="module")
def pool():
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("forkserver")) as ex:
        yield ex


def test_windows_on_workers_give_segment_stack_labels_with_a_split(tmp_path, pool,
                                                                  monkeypatch):
    # a rounded cell divides at frame 2 and its daughter merges with a neighbour: the
    # temporal pass splits it back; the frames after it have a split previous frame
    images, up, nb, _ = _movie()
    images = images + images[::-1] + images  # 9 frames, windows of 4: splits cross windows
    path = tmp_path / "movie.tif"
    tifffile.imwrite(path, np.stack(images), photometric="minisblack")
    stack = Stack(name="movie", kind="raw", sources=(str(path),), n_frames=len(images),
                  shape=SHAPE, axes="TYX")
    expected = list(segment_stack(images, cell_diameter=20))
    plain = list(segment_stack(images, cell_diameter=20, temporal=False))
    assert _same_cell(plain[2], up, nb) and not _same_cell(expected[2], up, nb)
    monkeypatch.setattr(F, "CLUSTER_WINDOW", 3)  # overlapping windows of 3 (+1) frames
    for i, p in enumerate((None, (pool.submit, 4), (pool.submit, 4, True))):
        folder = tmp_path / f"out{i}"
        assert _run_segment(stack, folder, {"cell_diameter": 20}, pool=p) == ["labels.tif"]
        got = tifffile.imread(folder / "labels.tif")
        assert [k for k in range(len(images)) if not np.array_equal(got[k], expected[k])] == []


def test_two_local_workers_on_one_stack_give_the_serial_bytes(movie, serial, tmp_path,
                                                               capsys):
    out = tmp_path / "out"
    assert main(["run", str(movie), "-o", str(out), "--workers", "2"]) == 0
    text = capsys.readouterr().out
    assert "how the work is split: the frames of the stack (7 frames) over 2 local" in text
    assert "temporal pass" in text and "sequential" in text
    files = D.result_files(out)
    assert files.keys() == serial.keys()
    assert [k for k in files if files[k] != serial[k]] == []
    man = pipeline.run_batch(movie, out, workers=2, report=False)  # all from the cache
    assert "frames of each stack in parallel" in man.manifest["scheduler"]


def test_dask_local_cluster_on_one_stack_gives_the_serial_bytes(movie, serial, tmp_path,
                                                                monkeypatch):
    distributed = pytest.importorskip("distributed")
    monkeypatch.setattr(F, "CLUSTER_WINDOW", 3)  # 7 frames: windows overlapping by a frame
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster:
        res = pipeline.run_batch(movie, tmp_path / "out", scheduler=cluster.scheduler_address,
                                 report=False)
    assert res.exit_code == 0
    assert "the frames of the stack over 2 workers" in res.manifest["scheduler"]
    files = D.result_files(tmp_path / "out")
    assert files.keys() == serial.keys()
    assert [k for k in files if files[k] != serial[k]] == []


class _CountingPool:
    """A submit function recording how many tasks are pending at most."""

    def __init__(self):
        self.pending, self.most = 0, 0

    def submit(self, fn, task):
        pool = self
        pool.pending += 1
        pool.most = max(pool.most, pool.pending)

        class Done:
            def result(self):
                pool.pending -= 1
                return fn(task)

            def cancel(self):
                pool.pending -= 1

        return Done()


def test_ordered_keeps_order_and_a_bounded_number_of_tasks_in_flight():
    counter = _CountingPool()
    taken = []

    def tasks():
        for i in range(20):
            taken.append(i)
            yield i

    out = []
    for v in F.ordered(counter.submit, lambda x: -x, tasks(), in_flight=3):
        out.append(v)
        assert len(taken) - len(out) <= 3  # tasks are taken only when there is room
    assert out == [-i for i in range(20)]
    assert counter.most == 3


def test_a_batch_of_many_stacks_is_split_by_stack(tmp_path):
    scene = D.batch(tmp_path / "in", n_images=3, n_timelapses=0)
    plan = pipeline.plan_batch(scene)
    text = pipeline.describe_plan(plan, workers=2)
    assert "3 stacks over 2 local workers, one stack per worker" in text
    assert "everything in this process" in pipeline.describe_plan(plan, workers=1)


def test_tracking_given_frames_measured_apart_gives_the_same_result(tmp_path):
    # the workers of a frame-parallel run make tracking's first step (measure_frame);
    # the tracker links the measured frames as it would have measured them
    from segtopo import track
    from segtopo.track.tracker import measure_frame

    labs = list(segment_stack(_movie()[0], cell_diameter=20))
    direct = track.track(labs, pixel_size=0.5)
    given = track.track([measure_frame(t, lab, pixel_size=0.5) for t, lab in enumerate(labs)],
                        pixel_size=0.5)
    for a, b in zip(direct, given, strict=True):
        assert a.equals(b)
    with pytest.raises(ValueError, match="measured frame 1 given as frame 0"):
        track.track([measure_frame(1, labs[1]), measure_frame(0, labs[0])])


def test_a_cached_segmentation_is_read_back_by_the_workers(movie, serial, tmp_path):
    # frame-parallel with the labels cached: tracking and the cell tables read labels.tif
    out = tmp_path / "out"
    assert main(["run", str(movie), "-o", str(out), "--workers", "2", "--quiet"]) == 0
    for name in ("cells.csv", "tracks.csv"):
        (out / "movie" / name).unlink()  # their records are no longer valid: computed again
    man = pipeline.run_batch(movie, out, workers=2, report=False).manifest
    stages = next(iter(man["stacks"].values()))["stages"]
    assert stages["segment"]["cached"] and not stages["topology"]["cached"]
    assert not stages["track"]["cached"]
    files = D.result_files(out)
    assert [k for k in files if files[k] != serial[k]] == []


def test_labels_written_again_feed_the_stages_from_the_file(movie, serial, tmp_path,
                                                            monkeypatch):
    # more labels than uint16 holds: the labels are written again as uint32, the stream
    # to tracking and the cell tables is abandoned and they read the file instead
    from segtopo.pipeline import stage_segment as R

    write = R._write_label_stack

    def overflow_once(path, frames, *, dtype=np.uint16, **kw):
        if dtype == np.uint16:
            for _ in zip(range(3), frames, strict=False):
                pass
            raise R._LabelOverflow
        return write(path, frames, dtype=dtype, **kw)

    monkeypatch.setattr(R, "_write_label_stack", overflow_once)
    res = pipeline.run_batch(movie, tmp_path / "out", workers=2, report=False)
    assert res.exit_code == 0
    files = D.result_files(tmp_path / "out")
    assert tifffile.imread(tmp_path / "out" / "movie" / "labels.tif").dtype == np.uint32
    assert [k for k in files if files[k] != serial[k]] == ["movie/labels.tif"]


def test_a_failing_stage_fed_by_the_stream_fails_with_its_own_name(movie, tmp_path,
                                                                   monkeypatch):
    from segtopo import track

    def broken(frames, *a, **kw):
        next(iter(frames))
        raise RuntimeError("tracking broke")

    monkeypatch.setattr(track, "track_labels_to_dir", broken)
    res = pipeline.run_batch(movie, tmp_path / "out", workers=2, report=False)
    err = next(iter(res.manifest["stacks"].values()))["error"]
    assert err == "track: RuntimeError: tracking broke"


def test_figures_drawn_on_the_workers_are_the_serial_bytes(movie, serial, tmp_path, pool):
    # the overlay and the animation's pictures (in one part per worker) drawn on the
    # workers, the GIF and PNG written here: the bytes of the serial figures
    import shutil

    from segtopo.pipeline.stage_figures import _run_figures

    out = tmp_path / "out"
    shutil.copytree(movie.parent, tmp_path / "in")
    scene = tmp_path / "in" / "scene.toml"
    scene.write_text(scene.read_text().replace('skip = ["figures"]', ""))
    assert main(["run", str(scene), "-o", str(out), "--workers", "1", "--quiet"]) == 0
    folder = next(out.rglob("timelapse.gif")).parent
    expected = {n: (folder / n).read_bytes() for n in ("overlay.png", "timelapse.gif")}
    stack = pipeline.plan_batch(scene).stacks[0]
    for n in expected:
        (folder / n).unlink()
    for p in ((pool.submit, 2 * F.IN_FLIGHT), (pool.submit, 3 * F.IN_FLIGHT), None):
        # 2 and 3 parts of the pictures (one per worker), then the serial figures
        assert _run_figures(stack, folder, {}, pool=p) == ["overlay.png", "timelapse.gif"]
        assert {n: (folder / n).read_bytes() for n in expected} == expected


def test_a_run_never_imports_scipy_stats(movie, tmp_path):
    """Planning and running a movie import no scipy.stats (0.6-1 s of CPU): sigma_n's
    intervals and fit take their quantiles from scipy.special; a frame-parallel run imports
    what the last tables need beside the work (batch._TAIL_IMPORTS)."""
    import subprocess
    import sys

    code = ("import sys; from segtopo import pipeline; from segtopo.cli import main; "
            f"pipeline.plan_batch(pipeline.load_scene({str(movie)!r})); "
            "print('scipy.stats' in sys.modules); "
            f"main(['run', {str(movie)!r}, '-o', {str(tmp_path / 'out')!r}, '--workers', '1', "
            "'--quiet']); print('scipy.stats' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert done.stdout.split() == ["False", "False"]
    assert (tmp_path / "out" / "movie" / "sigma.csv").is_file()
    from segtopo.pipeline import batch

    assert "scipy.stats" not in batch._TAIL_IMPORTS
    with batch._importing_beside(["scipy.special", "no_such_module_segtopo"]):
        pass
    assert "scipy.special" in sys.modules


def test_figures_are_drawn_while_the_last_tables_are_made(movie, tmp_path, monkeypatch):
    """Frame-parallel: the figures stage starts right after tracking, in a thread beside
    sigma_n, a_n and the CEDH (its parts on the workers), and still gives the serial bytes."""
    import shutil
    import threading

    from segtopo.pipeline import runners as R

    stages = ["segment", "topology", "cedh", "track", "sigma", "a_n", "figures"]
    assert R._stage_order(stages, True) == ["segment", "topology", "track", "figures",
                                            "sigma", "a_n", "cedh"]
    assert R._stage_order(stages, False) == stages
    shutil.copytree(movie.parent, tmp_path / "in")
    scene = tmp_path / "in" / "scene.toml"
    scene.write_text(scene.read_text().replace('skip = ["figures"]', ""))
    assert main(["run", str(scene), "-o", str(tmp_path / "one"), "--workers", "1",
                 "--quiet"]) == 0
    started = []  # (stage, the thread it ran in), in the order the stages started
    runners = dict(R._RUNNERS)

    def watched(stage):
        def run(*a, **kw):
            started.append((stage, threading.current_thread().name))
            return runners[stage](*a, **kw)
        return run

    for stage in ("track", "figures", "sigma", "a_n", "cedh"):
        monkeypatch.setitem(R._RUNNERS, stage, watched(stage))
    assert main(["run", str(scene), "-o", str(tmp_path / "two"), "--workers", "2",
                 "--quiet"]) == 0
    order = [stage for stage, _ in started]
    assert order == ["track", "figures", "sigma", "a_n", "cedh"]
    threads = dict(started)
    assert threads["figures"].startswith("segtopo-figures")
    assert all(threads[s] == "MainThread" for s in ("sigma", "a_n", "cedh"))
    one, two = D.result_files(tmp_path / "one"), D.result_files(tmp_path / "two")
    assert any(k.endswith("timelapse.gif") for k in one) and one.keys() == two.keys()
    assert [k for k in one if one[k] != two[k]] == []
