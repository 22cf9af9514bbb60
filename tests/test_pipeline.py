"""Scene files, stage planning, caching, resumability and schedulers of segtopo.pipeline."""

from __future__ import annotations

import dataclasses
import inspect
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tifffile

import segtopo
from segtopo import pipeline, segment, stats
from segtopo._validate import InputError
from segtopo.pipeline import batch, stage_segment

sys.path.insert(0, os.fspath(Path(__file__).resolve().parent))
import _pipeline_data as D  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _scene(tmp_path: Path, text: str, name: str = "scene.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> Path:
    """Three raw images, two label images and one 3-frame raw time-lapse."""
    root = tmp_path_factory.mktemp("inputs")
    for i in range(3):
        D.raw_image(root / f"raw{i}.tif", seed=i)
    for i in range(2):
        D.label_image(root / f"cells{i}_masks.tif", seed=10 + i)
    D.raw_timelapse(root / "movie.tif", seed=3)
    return root


def _stage_records(result) -> dict:
    return {name: {st: info["cached"] for st, info in res["stages"].items()}
            for name, res in result.manifest["stacks"].items()}


# ------------------------------------------------------------------ stage parameters


def test_stage_params_are_the_keyword_arguments_of_the_stage_function():
    cls = pipeline.stage_params("segment")
    sig = inspect.signature(segment.segment)
    expected = {n: p.default for n, p in sig.parameters.items()
                if p.kind == p.KEYWORD_ONLY
                and n not in ("seeds", "mask", "correction", "return_vertices")}
    got = {f.name: f.default for f in dataclasses.fields(cls)}
    assert got == expected
    with pytest.raises(dataclasses.FrozenInstanceError):
        cls().h = 1.0
    cedh = {f.name for f in dataclasses.fields(pipeline.stage_params("cedh"))}
    assert cedh == {"classes", "interior_only", "confidence"}


def test_unknown_stage_is_an_error():
    with pytest.raises(InputError, match="unknown stage 'segmnt'; valid stages are: segment"):
        pipeline.stage_params("segmnt")


# ------------------------------------------------------------------ bad scene files


def test_unknown_key_names_file_line_and_valid_keys(tmp_path, images):
    p = _scene(tmp_path, f'[[inputs]]\npath = "{images}/raw0.tif"\n\n[segment]\n'
                         "cell_diameter = 16.0\ncell_diamter = 3\n")
    with pytest.raises(InputError, match=r"scene\.toml:6: \[segment\] cell_diamter: unknown key "
                                         r"'cell_diamter'; valid keys are: cell_diameter, "
                                         r"pixel_size"):
        pipeline.load_scene(p)


def test_wrong_type_names_the_expected_type_and_an_example(tmp_path, images):
    p = _scene(tmp_path, f'[[inputs]]\npath = "{images}/raw0.tif"\n[segment]\nh = "deep"\n')
    h = pipeline.stage_params("segment")().h
    with pytest.raises(InputError, match=r'scene\.toml:4: \[segment\] h = "deep": expected a '
                                         rf"number; write e.g. h = {h!r}"):
        pipeline.load_scene(p)
    p = _scene(tmp_path, f'[[inputs]]\npath = "{images}/raw0.tif"\n[cedh]\nclasses = [4]\n')
    with pytest.raises(InputError, match=r"\[cedh\] classes = \[4\]: expected a list of 2 "
                                         r"integers; write e.g. classes = \[4, 9\]"):
        pipeline.load_scene(p)
    p = _scene(tmp_path, f'[[inputs]]\npath = "{images}/raw0.tif"\npixel_size = "0.2"\n')
    with pytest.raises(InputError, match=r"scene\.toml:3: \[\[inputs\]\] #1 pixel_size = "
                                         r'"0\.2": expected a number'):
        pipeline.load_scene(p)


def test_toml_syntax_error_gives_its_line(tmp_path):
    p = _scene(tmp_path, "[segment]\nh = \n")
    with pytest.raises(InputError, match=r"scene\.toml: not valid TOML \(.*line 2.*\); fix the "
                                         "syntax"):
        pipeline.load_scene(p)


def test_unknown_section_and_missing_scene_file(tmp_path):
    p = _scene(tmp_path, "[segmentation]\nh = 1.0\n")
    with pytest.raises(InputError, match=r"scene\.toml:1: \[segmentation\]: unknown section "
                                         r"'segmentation'; valid sections are: scene, inputs"):
        pipeline.load_scene(p)
    with pytest.raises(InputError, match="nope.toml: no such scene file"):
        pipeline.load_scene(tmp_path / "nope.toml")


def test_missing_input_and_empty_glob(tmp_path):
    p = _scene(tmp_path, '[[inputs]]\npath = "data/missing.tif"\n')
    with pytest.raises(InputError, match=r"scene\.toml:2: \[\[inputs\]\] #1 path = "
                                         r"'data/missing.tif': .*missing.tif does not exist"):
        pipeline.plan_batch(p)
    p = _scene(tmp_path, '[[inputs]]\npath = "data/*.tif"\n')
    with pytest.raises(InputError, match=r"path = 'data/\*.tif': the glob matches no image file "
                                         r"or folder .*fix the pattern"):
        pipeline.plan_batch(p)


@pytest.mark.parametrize("text, match", [
    ('[[inputs]]\npath = "IMG"\nkind = "labels"\ncorrection = "c.tif"\n',
     r"scene\.toml:4: \[\[inputs\]\] #1 correction: a correction mask only applies to raw "
     r"images .*remove correction or set kind = \"raw\""),
    ('[[inputs]]\npath = "IMG"\nkind = "labels"\n[segment]\nh = 1.0\n',
     r"scene\.toml:4: \[segment\]: the scene sets segmentation parameters but every input is "
     r"already labelled"),
    ('[models]\nfit = true\n',
     r"scene\.toml:2: \[models\] fit: fit = true needs observed data"),
    ('[scene]\nname = "x"\n',
     r"nothing to do: no \[\[inputs\]\], no \[models\]"),
    ('[[inputs]]\npath = "IMG"\nkind = "tiff"\n',
     r"\[\[inputs\]\] #1 kind = 'tiff': unknown kind; valid kinds are: auto, raw, labels"),
    ('[scene]\nskip = ["topology"]\n[[inputs]]\npath = "IMG"\n',
     r"stage 'topology' cannot be skipped"),
])
def test_contradictory_or_invalid_options(tmp_path, images, text, match):
    p = _scene(tmp_path, text.replace("IMG", os.fspath(images / "raw0.tif")))
    with pytest.raises(InputError, match=match):
        pipeline.load_scene(p)


def test_model_parameters_are_checked(tmp_path):
    p = _scene(tmp_path, '[models]\nnames = ["proliferation"]\n[models.proliferation]\n'
                         "lamda = 0.3\n")
    with pytest.raises(InputError, match=r"scene\.toml:4: \[models.proliferation\] lamda: "
                                         r"unknown parameter 'lamda' of model 'proliferation'"):
        pipeline.load_scene(p)
    p = _scene(tmp_path, '[models]\nnames = ["prolif"]\n')
    with pytest.raises(InputError, match=r"unknown model 'prolif'; valid models are: "
                                         r"proliferation"):
        pipeline.load_scene(p)


def test_duplicate_stack_names_ask_for_input_names(tmp_path, images):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    D.raw_image(tmp_path / "a" / "x.tif", seed=1)
    D.raw_image(tmp_path / "b" / "x.tif", seed=2)
    p = _scene(tmp_path, '[[inputs]]\npath = "a/*.tif"\n[[inputs]]\npath = "b/*.tif"\n')
    with pytest.raises(InputError, match="two stacks are both named 'x'.*distinct name"):
        pipeline.plan_batch(p)
    p = _scene(tmp_path, '[[inputs]]\npath = "a/*.tif"\n[[inputs]]\npath = "b/*.tif"\n'
                         'name = "b"\n')
    assert [s.name for s in pipeline.plan_batch(p).stacks] == ["b-x", "x"]


# ------------------------------------------------------------------ planning


def test_plan_runs_only_the_stages_each_input_needs(tmp_path, images):
    p = _scene(tmp_path, f"""
[[inputs]]
path = "{images}/raw*.tif"
[[inputs]]
path = "{images}/cells*_masks.tif"
[[inputs]]
path = "{images}/movie.tif"
""")
    plan = pipeline.plan_batch(p)
    kinds = {s.name: s.kind for s in plan.stacks}
    assert kinds["raw0"] == "raw" and kinds["cells0_masks"] == "labels"
    assert plan.stages["raw0"][0] == "segment" and "track" not in plan.stages["raw0"]
    assert plan.stages["cells0_masks"][0] == "labels"
    assert "segment" not in plan.stages["cells0_masks"]
    if pipeline.stage_available("track") is None:
        assert plan.stages["movie"][:6] == ["segment", "topology", "cedh", "track", "sigma",
                                            "a_n"]
    assert "models" not in plan.batch_stages
    text = pipeline.describe_plan(plan)
    assert "runs:" in text and "skipped:" in text
    assert "models    no [models] section" in text
    assert "stack(s) are single images (time-lapse stages need >= 2 frames)" in text


def test_model_only_scene_needs_no_images(tmp_path):
    p = _scene(tmp_path, '[scene]\nname = "models only"\n[models]\n'
                         'names = ["proliferation", "gibson"]\n[models.proliferation]\n'
                         "lambda = 0.5\n")
    res = pipeline.run_batch(p, tmp_path / "out", workers=1)
    assert res.exit_code == 0 and res.manifest["stacks"] == {}
    states = pd.read_csv(tmp_path / "out" / "summary" / "model_states.csv")
    assert set(states["model"]) == {"proliferation", "gibson"}
    sums = states.groupby("model")["fraction"].sum()
    assert np.allclose(sums, 1.0)
    assert not (tmp_path / "out" / "summary" / "cedh.csv").exists()
    assert (tmp_path / "out" / "report.html").is_file()
    assert (tmp_path / "out" / "summary" / "models.png").is_file()
    assert "model steady states" in (tmp_path / "out" / "report.html").read_text()


# ------------------------------------------------------------------ running, caching


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory, images) -> Path:
    root = tmp_path_factory.mktemp("small")
    p = root / "scene.toml"
    p.write_text(f"""
[scene]
name = "small"
skip = ["figures"]
[[inputs]]
path = "{images}/raw*.tif"
[[inputs]]
path = "{images}/cells*_masks.tif"
[[inputs]]
path = "{images}/movie.tif"
frame_interval = 300.0
[segment]
cell_diameter = {D.DIAMETER}
[cedh]
classes = [4, 9]
""")
    return p


def test_outputs_pooled_tables_carry_their_cell_counts(tmp_path, small_scene):
    res = pipeline.run_batch(small_scene, tmp_path / "out", workers=1)
    assert res.exit_code == 0, res.manifest["stacks"]
    out = tmp_path / "out"
    pooled = pd.read_csv(out / "summary" / "cedh.csv")
    assert list(pooled.columns[:5]) == ["n_neighbors", "count", "fraction", "ci_low", "ci_high"]
    per_stack = [pd.read_csv(out / s.name / "cells.csv")
                 for s in pipeline.plan_batch(small_scene).stacks]
    interior = sum(int((~c["is_border"]).sum()) for c in per_stack)
    assert (pooled["cells"] == interior).all() and (pooled["stacks"] == 6).all()
    # the pooled CEDH is the CEDH of all the cells together
    cells = pd.concat(per_stack, ignore_index=True).assign(frame=0)
    ref = stats.cedh(cells, classes=(4, 9))
    ref = ref[ref["frame"] == -1].reset_index(drop=True)
    assert np.array_equal(pooled["count"], ref["count"])
    by_stack = pd.read_csv(out / "summary" / "cedh_by_stack.csv")
    assert set(by_stack["stack"]) == {s.name for s in pipeline.plan_batch(small_scene).stacks}
    labels = tifffile.imread(out / "raw0" / "labels.tif")
    assert labels.shape == D.SHAPE and labels.max() > 10
    man = json.loads((out / "manifest.json").read_text())
    assert man["segtopo_version"] and "numpy" in man["dependencies"]
    assert man["scene"]["stages"]["segment"]["cell_diameter"] == D.DIAMETER
    assert all(len(h) == 64 for r in man["stacks"].values() for h in r["inputs"].values())
    if pipeline.stage_available("track") is None:
        for f in ("tracks.csv", "divisions.csv", "t1.csv", "sigma.csv", "sigma_fit.json",
                  "a_n.csv", "res_track.txt", "mask000.tif"):
            assert (out / "movie" / f).is_file(), f
        sigma = pd.read_csv(out / "summary" / "sigma.csv")
        assert {"cells", "divisions", "rate_per_hour", "stacks"} <= set(sigma.columns)
        fit = json.loads((out / "summary" / "sigma_fit.json").read_text())
        assert fit["n_cells"] == int(sigma["cells"].sum())
        assert not (out / "raw0" / "tracks.csv").exists()


def test_rerun_takes_every_stage_from_the_cache(tmp_path, small_scene):
    out = tmp_path / "out"
    pipeline.run_batch(small_scene, out, workers=1)
    before = D.result_files(out)
    res = pipeline.run_batch(small_scene, out, workers=1)
    assert all(all(st.values()) for st in _stage_records(res).values())
    assert all(s["cached"] for s in res.manifest["summary"].values())
    assert D.result_files(out) == before


def test_changed_parameter_redoes_only_that_stage_and_later_ones(tmp_path, small_scene):
    out = tmp_path / "out"
    pipeline.run_batch(small_scene, out, workers=1)
    scene = tmp_path / "changed.toml"
    scene.write_text(small_scene.read_text().replace("classes = [4, 9]", "classes = [3, 10]"))
    res = pipeline.run_batch(scene, out, workers=1)
    rec = _stage_records(res)
    for name, stages in rec.items():
        assert stages["topology"] is True and stages["cedh"] is False, name
        assert stages.get("segment", True) is True and stages.get("labels", True) is True
        assert stages.get("track", True) is True  # tracking does not read the CEDH
    assert res.manifest["summary"]["pool"]["cached"] is False
    cedh = pd.read_csv(out / "raw0" / "cedh.csv")
    assert cedh["n_neighbors"].min() == 3 and cedh["n_neighbors"].max() == 10
    # a segmentation parameter redoes segmentation and everything after it, for raw stacks only
    scene.write_text(scene.read_text().replace(f"cell_diameter = {D.DIAMETER}",
                                               f"cell_diameter = {D.DIAMETER}\nh = 0.7"))
    rec = _stage_records(pipeline.run_batch(scene, out, workers=1))
    assert rec["raw0"]["segment"] is False and rec["raw0"]["topology"] is False
    assert rec["cells0_masks"]["labels"] is True and rec["cells0_masks"]["topology"] is True
    timings = res.manifest["stacks"]["raw0"]["stages"]
    assert timings["topology"]["seconds"] == 0.0 and timings["cedh"]["seconds"] > 0.0


def test_a_corrupted_output_is_redone(tmp_path, small_scene):
    out = tmp_path / "out"
    pipeline.run_batch(small_scene, out, workers=1)
    good = (out / "raw1" / "cells.csv").read_bytes()
    (out / "raw1" / "cells.csv").write_bytes(good[: len(good) // 2])
    rec = _stage_records(pipeline.run_batch(small_scene, out, workers=1))
    assert rec["raw1"]["topology"] is False and rec["raw0"]["topology"] is True
    assert (out / "raw1" / "cells.csv").read_bytes() == good


def test_failing_stack_is_recorded_and_the_others_finish(tmp_path, images):
    (tmp_path / "in").mkdir()
    for i in range(2):
        D.raw_image(tmp_path / "in" / f"ok{i}.tif", seed=i)
    good = (tmp_path / "in" / "ok0.tif").read_bytes()
    (tmp_path / "in" / "broken.tif").write_bytes(good[: len(good) // 3])
    p = _scene(tmp_path, '[scene]\nskip = ["figures"]\n[[inputs]]\npath = "in/ok*.tif"\n'
                         '[[inputs]]\npath = "in/broken.tif"\naxes = "YX"\n')
    try:
        plan = pipeline.plan_batch(p)
    except InputError as exc:  # the header itself may be unreadable: then planning says so
        assert "broken.tif" in str(exc)
        return
    res = pipeline.run_batch(plan, tmp_path / "out", workers=1)
    assert res.exit_code == 1 and res.failed == ["broken"]
    err = res.manifest["stacks"]["broken"]["error"]
    assert "broken.tif" in err and "\n" not in err
    assert res.manifest["stacks"]["ok0"]["status"] == "ok"
    pooled = pd.read_csv(tmp_path / "out" / "summary" / "cedh.csv")
    assert (pooled["stacks"] == 2).all()
    assert "broken" in (tmp_path / "out" / "report.html").read_text()


def test_output_folder_in_use_is_refused(tmp_path, small_scene, monkeypatch):
    import fcntl

    monkeypatch.setattr(batch, "_LOCK_WAIT", 0.2)
    out = tmp_path / "out"
    out.mkdir()
    with open(out / ".segtopo.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(InputError, match="another segtopo run is writing to this folder"):
            pipeline.run_batch(small_scene, out, workers=1)


def test_workers_and_scheduler_together_are_contradictory(tmp_path, small_scene):
    with pytest.raises(InputError, match="either --workers .* or --scheduler"):
        pipeline.run_batch(small_scene, tmp_path / "o", workers=2, scheduler="tcp://x:1")
    with pytest.raises(InputError, match="--workers must be an integer >= 1"):
        pipeline.run_batch(small_scene, tmp_path / "o", workers=0)


def test_stacks_are_streamed_frame_by_frame(tmp_path, monkeypatch):
    """The segment and topology stages hold one frame at a time, whatever the length."""
    live, peak = [0], [0]
    real = segment._segment_image  # what segment_stack runs for each frame

    def counting(image, **kw):
        live[0] += 1
        peak[0] = max(peak[0], live[0])
        try:
            return real(image, **kw)
        finally:
            live[0] -= 1

    frames_read = []
    real_iter = stage_segment._iter_raw_frames

    def tracking_iter(stack):
        for i, f in enumerate(real_iter(stack)):
            frames_read.append(i)
            yield f

    monkeypatch.setattr(segment, "_segment_image", counting)
    monkeypatch.setattr(stage_segment, "_iter_raw_frames", tracking_iter)
    D.raw_timelapse(tmp_path / "long.tif", seed=5, n_frames=6)
    p = _scene(tmp_path, '[scene]\nskip = ["figures", "track"]\n[[inputs]]\npath = "long.tif"\n'
                         f"[segment]\ncell_diameter = {D.DIAMETER}\n")
    res = pipeline.run_batch(p, tmp_path / "out", workers=1)
    assert res.exit_code == 0
    assert frames_read == list(range(6)) and peak[0] == 1
    with tifffile.TiffFile(tmp_path / "out" / "long" / "labels.tif") as tif:
        assert len(tif.pages) == 6 and tif.series[0].shape == (6, *D.SHAPE)


def test_sigma_n_and_a_n_are_made_once_per_run(tmp_path, monkeypatch):
    """Tracking writes the tracks, divisions and T1s; sigma_n and a_n come from their own
    stages only, with the scene's options (tracking made them with the defaults too, and
    the stages overwrote them)."""
    import functools

    calls = []

    def counted(name):
        real = getattr(stats, name)

        @functools.wraps(real)
        def wrapper(*a, **k):
            calls.append(name)
            return real(*a, **k)
        return wrapper

    for name in ("sigma_table", "a_n_table"):
        monkeypatch.setattr(stats, name, counted(name))
    D.raw_timelapse(tmp_path / "movie.tif", seed=3, n_frames=4)
    p = _scene(tmp_path, '[scene]\nskip = ["figures"]\n[[inputs]]\npath = "movie.tif"\n'
                         f'[segment]\ncell_diameter = {D.DIAMETER}\n')
    assert pipeline.run_batch(p, tmp_path / "out", workers=1).exit_code == 0
    assert sorted(calls) == ["a_n_table", "sigma_table"]
    names = {f.name for f in (tmp_path / "out" / "movie").iterdir()}
    assert {"tracks.csv", "t1.csv", "sigma.csv", "sigma_fit.json", "a_n.csv"} <= names
    assert not (tmp_path / "lone").exists()
    from segtopo import track

    frames = tifffile.imread(tmp_path / "out" / "movie" / "labels.tif")
    track.track_labels_to_dir(frames, tmp_path / "lone", statistics=False, figures=False)
    names = {f.name for f in (tmp_path / "lone").iterdir()}
    assert "tracks.csv" in names and not names & {"sigma.csv", "sigma_fit.json", "a_n.csv"}


# ------------------------------------------------------------------ schedulers, kills


@pytest.fixture(scope="module")
def batch8(tmp_path_factory) -> Path:
    """A batch of 8 stacks (6 images, 2 time-lapses), without figures (tests/test_report.py
    checks that figures too are byte-identical across schedulers)."""
    return D.batch(tmp_path_factory.mktemp("batch8"), n_images=6, n_timelapses=2)


@pytest.fixture(scope="module")
def reference(tmp_path_factory, batch8) -> dict:
    out = tmp_path_factory.mktemp("ref") / "out"
    res = pipeline.run_batch(batch8, out, workers=1)
    assert res.exit_code == 0, res.manifest["stacks"]
    return D.result_files(out)


def test_two_workers_give_the_same_bytes_as_one(tmp_path, batch8, reference):
    out = tmp_path / "out"
    res = pipeline.run_batch(batch8, out, workers=2)
    assert res.exit_code == 0 and res.manifest["scheduler"] == "local processes (2 workers)"
    files = D.result_files(out)
    assert files.keys() == reference.keys()
    assert [k for k in files if files[k] != reference[k]] == []
    assert "summary/cedh.csv" in files and "img00/labels.tif" in files


def test_dask_local_cluster_gives_the_same_bytes(tmp_path, batch8, reference):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True,
                                  dashboard_address=":0") as cluster:
        res = pipeline.run_batch(batch8, tmp_path / "out", scheduler=cluster.scheduler_address)
    assert res.exit_code == 0
    assert res.manifest["scheduler"].startswith("dask.distributed scheduler tcp://")
    files = D.result_files(tmp_path / "out")
    assert files.keys() == reference.keys()
    assert [k for k in files if files[k] != reference[k]] == []


def _count_records(out: Path) -> int:
    return len(list(out.glob("*/.cache/*.json"))) + len(list(out.glob("summary/.cache/*.json")))


def _run_and_kill(scene: Path, out: Path, after_records: int, delay: float) -> bool:
    """Start ``segtopo run``; SIGKILL its main process once ``after_records`` stage records
    exist plus ``delay`` seconds. Return True if it was killed before finishing."""
    cmd = [sys.executable, "-m", "segtopo", "run", os.fspath(scene), "-o", os.fspath(out),
           "--workers", "2", "--quiet"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, cwd=REPO)
    t_end = time.monotonic() + 60
    while proc.poll() is None and _count_records(out) < after_records:
        if time.monotonic() > t_end:
            break
        time.sleep(0.002)
    time.sleep(delay)
    killed = proc.poll() is None
    if killed:
        os.kill(proc.pid, signal.SIGKILL)  # the main process only: workers must follow it
    proc.wait(timeout=30)
    t_end = time.monotonic() + 60
    while time.monotonic() < t_end:  # the workers die with the main process (the fork
        # server with them, once it has finished importing)
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.02)
    else:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("worker processes outlived the killed run")
    return killed


def test_killed_three_times_then_rerun_gives_identical_tables_and_no_partial_file(
        tmp_path, batch8, reference):
    out = tmp_path / "out"
    plan = pipeline.plan_batch(batch8)
    total = sum(len(v) for v in plan.stages.values()) + len(plan.batch_stages) + 1
    rng = random.Random(20261212)
    moments = sorted(rng.sample(range(1, total), 3))
    killed = [_run_and_kill(batch8, out, k, rng.uniform(0.0, 0.05)) for k in moments]
    assert killed[0], "the first kill came after the run had finished"
    res = pipeline.run_batch(batch8, out, workers=2)
    assert res.exit_code == 0
    leftovers = [p for p in out.rglob("*") if p.name.endswith(".tmp")]
    assert leftovers == []
    files = D.result_files(out)
    assert files.keys() == reference.keys()
    assert [k for k in files if files[k] != reference[k]] == []
    cached = [st["cached"] for r in res.manifest["stacks"].values() for st in r["stages"].values()]
    assert any(cached), "the killed runs left no finished work to reuse"


# ------------------------------------------------------------------ vertex simulations


@pytest.mark.skipif(pipeline.stage_available("simulate") is not None,
                    reason="segtopo.vertex is not available")
def test_simulate_section_runs_cached_vertex_simulations(tmp_path):
    p = _scene(tmp_path, '[scene]\nname = "sim"\n[[simulate]]\nexperiment = "t1"\n'
                         "n_cells = 20\nn_steps = 300\ndt = 0.01\nnoise_amplitude = 0.2\n"
                         "[[simulate]]\nname = \"grow\"\nexperiment = \"growing\"\n"
                         "n_cells = 12\nseed = 2\n")
    res = pipeline.run_batch(p, tmp_path / "out", workers=1)
    assert res.exit_code == 0
    table = pd.read_csv(tmp_path / "out" / "summary" / "simulation.csv")
    assert list(table["simulation"]) == ["t1_seed0", "grow"]
    assert table.loc[1, "cells"] >= 12 and table.loc[1, "divisions"] >= 11
    assert (tmp_path / "out" / "simulations" / "grow" / "tracks.csv").is_file()
    again = pipeline.run_batch(p, tmp_path / "out", workers=1)
    assert again.manifest["summary"]["simulate:grow"]["cached"] is True
    html = (tmp_path / "out" / "report.html").read_text()
    assert "Vertex simulations" in html and "grow" in html


def test_simulate_section_is_validated(tmp_path):
    if pipeline.stage_available("simulate") is not None:
        pytest.skip("segtopo.vertex is not available")
    p = _scene(tmp_path, '[simulate]\nexperiment = "growing"\nn_cell = 10\n')
    with pytest.raises(InputError, match=r"scene\.toml:3: \[simulate\] n_cell: unknown key "
                                         r"'n_cell'; valid keys for experiment 'growing' are: "
                                         r"name, experiment, params"):
        pipeline.load_scene(p)
    p = _scene(tmp_path, '[simulate]\nexperiment = "growing"\n[simulate.params]\n'
                         "tension = 1.0\n")
    with pytest.raises(InputError, match=r"\[simulate.params\] tension: unknown vertex "
                                         r"parameter 'tension'; valid parameters are: "
                                         r"area_elasticity"):
        pipeline.load_scene(p)



def test_cache_keys_follow_the_source_code(tmp_path, small_scene, monkeypatch):
    """Other segtopo code (same version number) never reuses a finished stage."""
    from segtopo.pipeline import cache

    v = cache.code_version()
    assert v.startswith(segtopo.__version__ + "+") and len(v.split("+")[1]) == 16
    cache.code_version.cache_clear()
    assert cache.code_version() == v  # deterministic
    first = pipeline.run_batch(small_scene, tmp_path / "out", workers=1)
    again = pipeline.run_batch(small_scene, tmp_path / "out", workers=1)
    flags = [c for st in _stage_records(again).values() for c in st.values()]
    assert flags and all(flags), "an unchanged re-run must reuse every stage"
    monkeypatch.setattr(batch, "code_version", lambda: segtopo.__version__ + "+edited")
    edited = pipeline.run_batch(small_scene, tmp_path / "out", workers=1)
    assert not any(c for st in _stage_records(edited).values() for c in st.values())
    assert first.manifest["segtopo_code"] == v != edited.manifest["segtopo_code"]


def test_lambda_test_always_uses_sigma_weighted_proliferation(tmp_path):
    """The CEDH-vs-divisions test names its model and is proliferation whatever is listed."""
    import json

    import pandas as pd

    from segtopo.pipeline.summary import _lambda_test

    obs = pd.DataFrame({"n_neighbors": [4, 5, 6, 7, 8, 9],
                        "count": [30, 250, 450, 200, 50, 10]})
    spec = {"names": ["gibson", "proliferation_t1"], "params": {}, "fit": True}
    (tmp_path / "sigma_fit.json").write_text(json.dumps(
        {"success": True, "lambda": 0.4, "lambda_se": 0.1}))
    _lambda_test(tmp_path, obs, (4, 9), spec, None)
    test = json.loads((tmp_path / "lambda_test.json").read_text())
    assert test["model"] == "proliferation" and "sigma-weighted" in test["model_description"]
    assert test["lambda_divisions"] == 0.4 and np.isfinite(test["lambda_cedh"])
    # no test from a failed sigma fit (too few divisions)
    (tmp_path / "lambda_test.json").unlink()
    (tmp_path / "sigma_fit.json").write_text(json.dumps(
        {"success": False, "lambda": None, "message": "too few divisions"}))
    _lambda_test(tmp_path, obs, (4, 9), spec, None)
    assert not (tmp_path / "lambda_test.json").exists()
