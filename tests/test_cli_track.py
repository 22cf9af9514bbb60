"""End-to-end tests of ``segtopo track``."""

import json

import numpy as np
import pandas as pd
import pytest
import tifffile

from segtopo import io, synthetic
from segtopo.cli import main


@pytest.fixture(scope="module")
def movie():
    return synthetic.proliferating_timelapse((180, 230), n_frames=6, seed=5, render=False,
                                             sigma_A=0.004, sigma_lambda=0.5)


@pytest.fixture(scope="module")
def stack_file(movie, tmp_path_factory):
    path = tmp_path_factory.mktemp("stack") / "labels.tif"
    io.write_labels(path, movie.labels)
    return path


def test_track_writes_every_output(stack_file, movie, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["track", str(stack_file), "-o", str(out), "--frame-interval", "300"]) == 0
    msg = capsys.readouterr().out
    assert "divisions" in msg and "lambda" in msg
    for name in ("res_track.txt", "tracks.csv", "divisions.csv", "sigma.csv", "sigma_fit.json",
                 "t1.csv", "a_n.csv", "sigma.png", "a_n.png", "drift.csv"):
        assert (out / name).is_file(), name
    masks = sorted(out.glob("mask*.tif"))
    assert [m.name for m in masks] == [f"mask{t:03d}.tif" for t in range(6)]
    assert tifffile.imread(masks[0]).dtype == np.uint16
    tracks = pd.read_csv(out / "tracks.csv")
    assert {"frame", "label", "track_id", "parent_track_id", "n_neighbors",
            "is_border"} <= set(tracks.columns)
    div = pd.read_csv(out / "divisions.csv")
    assert {"frame", "parent_track_id", "mother_n_neighbors"} <= set(div.columns)
    # small field of view: a few divisions at the edge show one daughter as a sliver only
    assert len(div) == pytest.approx(len(movie.divisions), rel=0.1)
    sigma = pd.read_csv(out / "sigma.csv")
    assert list(sigma.columns[:6]) == ["n_neighbors", "cells", "divisions", "fraction",
                                       "ci_low", "ci_high"]
    assert "rate_per_hour" in sigma.columns
    fit = json.loads((out / "sigma_fit.json").read_text())
    assert {"lambda", "lambda_se", "A"} <= set(fit)
    t1 = pd.read_csv(out / "t1.csv")
    assert list(t1.columns) == ["frame", "track_a", "track_b", "kind"]
    assert set(t1["kind"]) <= {"gained", "lost"}
    a_n = pd.read_csv(out / "a_n.csv")
    assert list(a_n.columns[:6]) == ["n_neighbors", "cells", "gains", "losses", "a_plus",
                                     "a_minus"]
    from segtopo.lineage import validate_ctc

    assert len(validate_ctc(out)) > 0


def test_folder_of_frames_without_divisions_writes_null_lambda(movie, tmp_path, capsys):
    folder = tmp_path / "frames"
    still = synthetic.proliferating_timelapse((120, 150), n_frames=3, seed=1, render=False,
                                              sigma_A=0.0)
    for t, lab in enumerate(still.labels):
        io.write_labels(folder / f"cells_{t:02d}.tif", lab)
    out = tmp_path / "out"
    assert main(["track", str(folder), "-o", str(out), "--persistence", "1",
                 "--no-figures"]) == 0
    fit = json.loads((out / "sigma_fit.json").read_text())
    assert fit["lambda"] is None and fit["success"] is False
    assert not (out / "sigma.png").exists()
    assert "lambda not estimated" in capsys.readouterr().out


def test_single_frame_is_a_clear_error(movie, tmp_path, capsys):
    one = tmp_path / "one.tif"
    io.write_labels(one, movie.labels[0])
    assert main(["track", str(one), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "need >= 2 frames" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_frames_of_different_shapes_are_an_error(movie, tmp_path, capsys):
    folder = tmp_path / "frames"
    io.write_labels(folder / "f0.tif", movie.labels[0])
    io.write_labels(folder / "f1.tif", movie.labels[1][:-3])
    assert main(["track", str(folder), "-o", str(tmp_path / "o")]) == 2
    assert "all frames of a time-lapse must have one shape" in capsys.readouterr().err


def test_non_consecutive_frame_files_are_an_error(movie, tmp_path, capsys):
    folder = tmp_path / "frames"
    io.write_labels(folder / "f0.tif", movie.labels[0])
    io.write_labels(folder / "f2.tif", movie.labels[1])
    assert main(["track", str(folder), "-o", str(tmp_path / "o")]) == 2
    assert "not consecutive" in capsys.readouterr().err


@pytest.mark.parametrize(("extra", "match"), [
    (["--lookback", "0"], "--lookback must be >= 1"),
    (["--lookback", "last"], "--lookback must be >= 1 frame or 'auto'"),
    (["--frame-interval", "-3"], "--frame-interval must be a finite number > 0"),
    (["--persistence", "0"], "persistence must be a whole number"),
    (["--background", "-1"], "background label must be >= 0"),
])
def test_bad_options_exit_2(stack_file, tmp_path, capsys, extra, match):
    assert main(["track", str(stack_file), "-o", str(tmp_path / "o"), *extra]) == 2
    assert match in capsys.readouterr().err


def test_missing_input_exits_2(tmp_path, capsys):
    assert main(["track", str(tmp_path / "nope.tif"), "-o", str(tmp_path / "o")]) == 2
    assert "no such file or folder" in capsys.readouterr().err


def test_track_reads_a_ctc_folder_as_lineage_unless_retrack(tmp_path, capsys):
    from segtopo import lineage

    m = synthetic.proliferating_timelapse((160, 210), n_frames=4, seed=2, render=False,
                                          sigma_A=0.005, sigma_lambda=0.5)
    lineage.write_ctc(tmp_path / "gt", list(m.track_id_frames()), m.tracks, ground_truth=True)
    assert lineage.is_ctc_folder(tmp_path / "gt") and not lineage.is_ctc_folder(tmp_path)
    assert main(["track", str(tmp_path / "gt"), "-o", str(tmp_path / "a"), "--no-figures"]) == 0
    assert f"{len(m.divisions)} divisions" in capsys.readouterr().out
    assert lineage.evaluate_ctc(tmp_path / "a", tmp_path / "gt")["TRA"] == 1.0
    assert main(["track", str(tmp_path / "gt"), "-o", str(tmp_path / "b"), "--retrack",
                 "--no-figures"]) == 0
    assert (tmp_path / "b" / "res_track.txt").is_file()


def _grid_movie(n_frames=4, split_at=1):
    """Rectangular cells (6 x 8 of 20 x 24 px) and one mitotic cell of four cells' area.

    The enlarged cell (rows 2-3, columns 3-4) splits into two halves at ``split_at``.
    """
    yy, xx = np.mgrid[0:120, 0:192]
    base = (yy // 20) * 8 + xx // 24 + 1
    big = (yy >= 40) & (yy < 80) & (xx >= 72) & (xx < 120)
    frames = []
    for t in range(n_frames):
        lab = base.copy()
        lab[big] = 100
        if t >= split_at:
            lab[big & (xx >= 96)] = 101
        frames.append(lab.astype(np.uint16))
    return np.stack(frames)


def test_one_division_gives_no_lambda_and_a_warning(tmp_path, capsys):
    path = tmp_path / "one.tif"
    io.write_labels(path, _grid_movie())
    out = tmp_path / "out"
    assert main(["track", str(path), "-o", str(out), "--no-figures"]) == 0
    div = pd.read_csv(out / "divisions.csv")
    assert len(div) == 1 and not div["mother_is_border"].iloc[0] and div["confirmed"].iloc[0]
    assert div["enlargement"].iloc[0] == pytest.approx(4.0)
    fit = json.loads((out / "sigma_fit.json").read_text())
    assert fit["success"] is False and fit["lambda"] is None and fit["lambda_se"] is None
    assert fit["n_divisions"] == 1
    assert "too few divisions" in fit["message"]
    cap = capsys.readouterr()
    assert "lambda not estimated" in cap.out and "lambda =" not in cap.out
    assert "warning: lambda not estimated: too few divisions" in cap.err


def test_res_track_holds_the_confirmed_divisions_only(tmp_path, capsys):
    movie = _grid_movie()
    movie[1:, 0:20, 12:24] = 200  # and the ordinary corner cell 1 cut in two: no mitosis
    path = tmp_path / "two.tif"
    io.write_labels(path, movie)
    out = tmp_path / "out"
    assert main(["track", str(path), "-o", str(out), "--no-figures"]) == 0
    div = pd.read_csv(out / "divisions.csv")
    assert {"confidence", "confirmed"} <= set(div.columns)
    assert div["confidence"].between(0, 1).all()
    confirmed = div[div["confirmed"]]
    res = pd.read_csv(out / "res_track.txt", sep=" ", header=None, names=list("LBEP"))
    children = res[res["P"] > 0]
    assert sorted(children["P"].unique()) == sorted(confirmed["parent_track_id"])
    assert len(div) == 2 and len(confirmed) == 1
    assert len(children) == 2 * len(confirmed)
