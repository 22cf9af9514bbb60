"""``segtopo run``: scene files and single inputs from the command line."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pandas as pd
import pytest

from segtopo import pipeline
from segtopo.cli import main

sys.path.insert(0, os.fspath(Path(__file__).resolve().parent))
import _pipeline_data as D  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TRACKING = pipeline.stage_available("track") is None


def test_help_describes_scene_and_single_input(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "SCENE_OR_PATH" in out and "--workers" in out and "--scheduler" in out


def test_single_raw_timelapse_writes_the_tracking_files_in_outdir(tmp_path, capsys):
    movie = D.raw_timelapse(tmp_path / "movie.tif", seed=4)
    out = tmp_path / "out"
    code = main(["run", os.fspath(movie), "-o", os.fspath(out), "--workers", "1",
                 "--cell-diameter", str(D.DIAMETER), "--frame-interval", "300"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "runs:" in captured.out and "segment   on 1 stack(s)" in captured.out
    assert captured.out.index("runs:") < captured.out.index("finished:")
    for f in ("labels.tif", "cells.csv", "cedh.csv", "overlay.png", "manifest.json",
              "report.html", "summary/cedh.csv"):
        assert (out / f).is_file(), f
    if TRACKING:
        for f in ("tracks.csv", "divisions.csv", "sigma.csv", "sigma_fit.json", "t1.csv",
                  "a_n.csv", "res_track.txt", "mask000.tif", "mask002.tif"):
            assert (out / f).is_file(), f
        sigma = pd.read_csv(out / "sigma.csv")
        assert {"n_neighbors", "cells", "divisions", "fraction", "ci_low", "ci_high",
                "rate_per_hour"} <= set(sigma.columns)
        fit = json.loads((out / "sigma_fit.json").read_text())
        assert {"lambda", "lambda_se", "A"} <= set(fit)
    man = json.loads((out / "manifest.json").read_text())
    assert man["scene"]["stages"]["segment"]["cell_diameter"] == D.DIAMETER
    assert man["scene"]["inputs"][0]["frame_interval"] == 300.0


def test_folder_of_raw_frames_is_one_timelapse(tmp_path, capsys):
    import tifffile

    movie = tifffile.imread(D.raw_timelapse(tmp_path / "movie.tif", seed=6))
    (tmp_path / "frames").mkdir()
    for t, frame in enumerate(movie):
        tifffile.imwrite(tmp_path / "frames" / f"t{t:03d}.tif", frame)
    out = tmp_path / "out"
    code = main(["run", os.fspath(tmp_path / "frames"), "-o", os.fspath(out), "--workers", "1",
                 "--cell-diameter", str(D.DIAMETER)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "1 stack(s) (1 time-lapse, 0 single image)" in captured.out
    with tifffile.TiffFile(out / "labels.tif") as tif:
        assert len(tif.pages) == len(movie)
    assert (out / "tracks.csv").is_file() == TRACKING


def test_single_image_skips_tracking_and_says_why(tmp_path, capsys):
    img = D.raw_image(tmp_path / "one.tif", seed=2)
    code = main(["run", os.fspath(img), "-o", os.fspath(tmp_path / "out"), "--workers", "1"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "every stack is a single image (time-lapse stages need >= 2 frames)" in captured.out
    assert not (tmp_path / "out" / "tracks.csv").exists()
    assert (tmp_path / "out" / "cells.csv").is_file()


def test_dry_run_prints_the_plan_and_writes_nothing(tmp_path, capsys):
    scene = D.batch(tmp_path / "b", n_images=2, n_timelapses=1)
    code = main(["run", os.fspath(scene), "-o", os.fspath(tmp_path / "out"), "--dry-run"])
    out = capsys.readouterr().out
    assert code == 0 and "scene 'test batch': 3 stack(s) (1 time-lapse, 2 single image)" in out
    assert "figures   [scene] skip lists it" in out
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv_tail, match", [
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "either --workers"),
    (["--workers", "0"], "--workers must be >= 1"),
    (["--pixel-size", "0.2"], "--pixel-size only applies to a single input given directly"),
])
def test_contradictory_options_exit_2_with_one_line(tmp_path, capsys, argv_tail, match):
    scene = D.batch(tmp_path / "b", n_images=1, n_timelapses=0)
    code = main(["run", os.fspath(scene), "-o", os.fspath(tmp_path / "out"), *argv_tail])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("segtopo run: error: ") and match in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_bad_scene_exits_2_naming_file_line_and_key(tmp_path, capsys):
    scene = tmp_path / "bad.toml"
    scene.write_text('[[inputs]]\npath = "x.tif"\n\n[topology]\nmin_contacts = 2\n')
    code = main(["run", os.fspath(scene), "-o", os.fspath(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert f"{scene}:5: [topology] min_contacts: unknown key 'min_contacts'" in err
    assert "valid keys are: background, min_contact" in err


def test_missing_path_exits_2(tmp_path, capsys):
    code = main(["run", os.fspath(tmp_path / "nothing.tif"), "-o", os.fspath(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "nothing.tif: no such file or folder" in err


def test_a_failed_stack_gives_exit_code_1(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    D.raw_image(tmp_path / "in" / "good.tif", seed=1)
    scene = tmp_path / "s.toml"
    scene.write_text('[scene]\nskip = ["figures"]\n[[inputs]]\npath = "in/*.tif"\n'
                     "[segment]\nmin_area = -5.0\n")
    code = main(["run", os.fspath(scene), "-o", os.fspath(tmp_path / "out"), "--workers", "1"])
    captured = capsys.readouterr()
    assert code == 1
    man = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert man["failed"] == ["good"] and "min_area" in man["stacks"]["good"]["error"]
    assert "FAILED good: segment:" in captured.out


def test_sample_images_scene_runs_end_to_end(tmp_path, capsys):
    """The README's main job, on the shipped sample images."""
    scene = REPO / "pipelines" / "sample_images.toml"
    if not (REPO / "sample_images" / "timelapse" / "membrane.tif").is_file():
        pytest.skip("sample_images/ not generated")
    out = tmp_path / "segtopo-out"
    code = main(["run", os.fspath(scene), "-o", os.fspath(out), "--workers", "2"])
    captured = capsys.readouterr()
    assert code == 0, captured.err + captured.out
    for f in ("summary/cedh.csv", "summary/models.csv", "manifest.json", "report.html",
              "timelapse/labels.tif", "hand_corrected/cells.csv", "corrected/overlay.png"):
        assert (out / f).is_file(), f
    if TRACKING:
        assert (out / "summary" / "sigma_fit.json").is_file()
        assert (out / "timelapse" / "tracks.csv").is_file()
    assert not (out / "hand_corrected" / "tracks.csv").exists()


def test_every_example_scene_is_valid():
    scenes = sorted((REPO / "pipelines").glob("*.toml"))
    assert {p.name for p in scenes} >= {"sample_images.toml", "timelapse_divisions.toml",
                                         "hand_corrected.toml", "prelabelled.toml",
                                         "model_only.toml"}
    for p in scenes:
        scene = pipeline.load_scene(p)
        assert scene.name


def test_run_segments_a_movie_as_segment_stack_does(tmp_path, capsys, shared_data):
    # a scene passes every option of segment() with its defaults: they must not override the
    # movie rules of segment_stack (no shape test in the merge step, every edge sliver), or
    # `segtopo run` tracks other labels than the ones the division figures were measured on
    import numpy as np
    import tifffile

    from segtopo.segment import segment_stack

    files = sorted((shared_data / "embryo_epidermis" / "image_data").glob("CropStack*.tif"))
    frames = np.stack([tifffile.imread(f) for f in files[12:16]])
    movie = tmp_path / "embryo.tif"
    tifffile.imwrite(movie, frames, photometric="minisblack")
    out = tmp_path / "out"
    code = main(["run", os.fspath(movie), "-o", os.fspath(out), "--workers", "1"])
    assert code == 0, capsys.readouterr().err
    ran = tifffile.imread(out / "labels.tif")
    expected = np.stack(list(segment_stack(frames)))
    assert ran.shape == expected.shape
    assert np.array_equal(ran, expected)


def _segment_and_measure(img: Path, folder: Path) -> Path:
    folder.mkdir()
    assert main(["segment", os.fspath(img), "-o", os.fspath(folder / "l.tif")]) == 0
    assert main(["measure", os.fspath(folder / "l.tif"), "-o", os.fspath(folder / "cells.csv"),
                 "--cedh", os.fspath(folder / "cedh.csv")]) == 0
    return folder


@pytest.fixture(scope="module")
def one_image(tmp_path_factory):
    """A single raw image, and what `segtopo segment` + `segtopo measure` make of it."""
    import tifffile

    from segtopo import synthetic

    d = tmp_path_factory.mktemp("one_image")
    t = synthetic.voronoi_tissue((300, 360), cell_diameter=20, seed=3)
    tifffile.imwrite(d / "img.tif", synthetic.render_membrane(t.labels, noise=1 / 8, seed=3))
    return d / "img.tif", _segment_and_measure(d / "img.tif", d / "cli")


@pytest.mark.parametrize("workers", ["1", "2"])
def test_run_on_one_image_gives_the_tables_of_segment_and_measure(tmp_path, capsys, one_image,
                                                                  workers):
    # the same labels (single-image defaults, no temporal layer), the raw image's vertex
    # decisions stored in labels.tif as `segment` stores them, and the cell table and
    # CEDH flagged from them: the same bytes, whatever the number of workers
    import numpy as np
    import tifffile

    from segtopo import io

    img, cli = one_image
    out = tmp_path / "out"
    assert main(["run", os.fspath(img), "-o", os.fspath(out), "--workers", workers]) == 0
    capsys.readouterr()
    assert np.array_equal(tifffile.imread(out / "labels.tif"), tifffile.imread(cli / "l.tif"))
    decided = io.read_vertex_decisions(out / "labels.tif")
    assert decided is not None and (~decided.ambiguous).sum() >= 5
    pd.testing.assert_frame_equal(decided, io.read_vertex_decisions(cli / "l.tif"))
    for name in ("cells.csv", "cedh.csv"):
        assert (out / name).read_bytes() == (cli / name).read_bytes(), name
    cells = pd.read_csv(out / "cells.csv")
    assert cells.ambiguous_vertex.any() and not cells.ambiguous_vertex.all()


def test_run_on_one_image_with_zarr_labels_keeps_the_decisions_beside_them(tmp_path, capsys,
                                                                          one_image):
    img, cli = one_image
    out = tmp_path / "out"
    argv = ["run", os.fspath(img), "-o", os.fspath(out), "--workers", "1"]
    assert main([*argv, "--labels-format", "zarr"]) == 0
    assert (out / "labels.ome.zarr").is_dir() and (out / "labels.vertices.json").is_file()
    assert (out / "cells.csv").read_bytes() == (cli / "cells.csv").read_bytes()
    # back to TIFF labels: the sidecar goes with the store, the tag carries the decisions
    assert main(argv) == 0
    capsys.readouterr()
    assert not (out / "labels.vertices.json").exists()
    assert (out / "cells.csv").read_bytes() == (cli / "cells.csv").read_bytes()
