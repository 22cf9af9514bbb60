"""Misuse cases: each gives exit code 2 with one line naming the file and the fix, or a
correct result with a note; nothing is overwritten and no traceback appears.

The first block follows the table of issue #14 row by row; the rest are cases of the
same kinds (other commands, other formats, other ways of pointing an output at an input).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tifffile

from segtopo import io
from segtopo.cli import main
from segtopo.synthetic import render_membrane, voronoi_tissue

REPO = Path(__file__).resolve().parents[1]
SHAPE = (150, 180)
DIAMETER = 20


@cache
def _tissue():
    t = voronoi_tissue(SHAPE, cell_diameter=DIAMETER, seed=3)
    return t.labels.astype(np.uint16), render_membrane(t.labels, seed=3)


@pytest.fixture
def files(tmp_path):
    """raw.tif, labels.tif, a 3-frame raw stack and a 3-frame label stack."""
    labels, raw = _tissue()
    paths = {"raw": tmp_path / "raw.tif", "labels": tmp_path / "labels.tif",
             "raw_stack": tmp_path / "movie.tif", "label_stack": tmp_path / "lstack.tif"}
    tifffile.imwrite(paths["raw"], raw)
    tifffile.imwrite(paths["labels"], labels)
    tifffile.imwrite(paths["raw_stack"], np.stack([raw, raw[:, ::-1], raw[::-1]]),
                     imagej=True, metadata={"axes": "TYX"})
    tifffile.imwrite(paths["label_stack"], np.stack([labels, labels[:, ::-1], labels[::-1]]),
                     imagej=True, metadata={"axes": "TYX"})
    return paths


def _digest(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _refused(capsys, argv, *, names, says, untouched=()):
    """Run argv: exit 2, one line on stderr naming ``names`` and saying ``says``."""
    before = {p: _digest(p) for p in untouched}
    rc = main([os.fspath(a) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = [line for line in err.splitlines() if line]
    assert len(lines) == 1 and "error" in lines[0], err
    assert "Traceback" not in err
    for n in names:
        assert os.fspath(n) in lines[0], (n, err)
    for s in says:
        assert s in lines[0], (s, err)
    for p, d in before.items():
        assert _digest(p) == d, f"{p} was changed"
    return lines[0]


# --- the table of issue #14 -------------------------------------------------------------

def test_a_label_image_given_to_segment_is_refused(files, tmp_path, capsys):
    _refused(capsys, ["segment", files["labels"], "-o", tmp_path / "out.tif"],
             names=[files["labels"]], says=["looks like a label image", "segtopo measure"])
    assert not (tmp_path / "out.tif").exists()


def test_a_raw_image_given_to_measure_is_refused(files, tmp_path, capsys):
    _refused(capsys, ["measure", files["raw"], "-o", tmp_path / "c.csv"],
             names=[files["raw"]], says=["looks like raw intensities", "segtopo segment"])
    assert not (tmp_path / "c.csv").exists()


def test_a_raw_stack_given_to_track_is_refused(files, tmp_path, capsys):
    _refused(capsys, ["track", files["raw_stack"], "-o", tmp_path / "tracked"],
             names=[files["raw_stack"]], says=["looks like raw intensities", "segtopo segment"])
    assert not (tmp_path / "tracked").exists()


def test_run_on_a_label_image_measures_it_instead_of_segmenting(files, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", os.fspath(files["labels"]), "-o", os.fspath(out), "--workers",
                 "1"]) == 0
    err = capsys.readouterr().err
    assert "measured as labels" in err
    cells = pd.read_csv(out / "cells.csv")
    labels, _ = _tissue()
    assert len(cells) == len(np.unique(labels[labels > 0]))
    assert (~cells["is_border"]).sum() > 30


def _with_outside(labels, width=5):
    """The labels inside a frame of label 1 (the outside), cells renumbered from 2."""
    lab = labels.astype(np.int32) + 1
    lab[labels == 0] = 0
    lab[:width] = lab[-width:] = 1
    lab[:, :width] = lab[:, -width:] = 1
    return lab.astype(np.uint16)


def test_an_outside_label_is_treated_as_background_with_a_note(tmp_path, capsys):
    labels, _ = _tissue()
    f = tmp_path / "manual.tif"
    tifffile.imwrite(f, _with_outside(labels))
    assert main(["measure", os.fspath(f), "-o", os.fspath(tmp_path / "auto.csv")]) == 0
    err = capsys.readouterr().err
    assert "label 1" in err and "outside of the tissue" in err and "--background" in err
    assert main(["measure", os.fspath(f), "-o", os.fspath(tmp_path / "given.csv"),
                 "--background", "1"]) == 0
    auto = pd.read_csv(tmp_path / "auto.csv")
    given = pd.read_csv(tmp_path / "given.csv")
    pd.testing.assert_frame_equal(auto, given)
    assert 1 not in set(auto["label"])
    # --background 0 says every label is a cell: the outside is then counted, as asked
    assert main(["measure", os.fspath(f), "-o", os.fspath(tmp_path / "all.csv"),
                 "--background", "0"]) == 0
    assert 1 in set(pd.read_csv(tmp_path / "all.csv")["label"])


@pytest.mark.realdata
def test_the_embryo_manual_labels_without_background_1(shared_data, tmp_path, capsys):
    f = shared_data / "embryo_epidermis" / "first_few_frames" / "Segment_0_000.tif"
    assert main(["measure", os.fspath(f), "-o", os.fspath(tmp_path / "c.csv")]) == 0
    assert "label 1" in capsys.readouterr().err
    cells = pd.read_csv(tmp_path / "c.csv")
    interior = cells[~cells["is_border"]]
    assert 1 not in set(cells["label"])
    assert interior["n_neighbors"].min() >= 3 and interior["n_neighbors"].mode()[0] == 6
    assert main(["measure", os.fspath(f), "-o", os.fspath(tmp_path / "b.csv"),
                 "--background", "1"]) == 0
    pd.testing.assert_frame_equal(cells, pd.read_csv(tmp_path / "b.csv"))


@pytest.mark.realdata
def test_the_wing_disc_clabels_outside_regions_are_found_per_frame(shared_data, tmp_path,
                                                                     capsys):
    f = shared_data / "wing_disc_8bit" / "derived_CLabels_TYX.tif"
    assert main(["measure", os.fspath(f), "-o", os.fspath(tmp_path / "c.csv")]) == 0
    cells = pd.read_csv(tmp_path / "c.csv")
    # the outside regions (4 in frame 0, 1 in frame 2, per-frame ids) are not cells
    assert 4 not in set(cells[cells.frame == 0]["label"])
    assert 1 not in set(cells[cells.frame == 2]["label"])
    interior = cells[~cells["is_border"]]
    assert interior["area"].max() < 3 * cells["area"].median()
    assert interior["n_neighbors"].mode()[0] == 6


def test_segment_onto_its_own_input_is_refused_and_nothing_is_overwritten(files, capsys):
    _refused(capsys, ["segment", files["raw"], "-o", files["raw"]],
             names=[files["raw"]], says=["is also an input", "another output"],
             untouched=[files["raw"]])


def test_a_3d_stack_without_axis_metadata_says_how_it_was_read(files, tmp_path, capsys):
    _, raw = _tissue()
    f = tmp_path / "plain.tif"
    tifffile.imwrite(f, np.stack([raw] * 4), photometric="minisblack")  # no axes metadata
    assert main(["segment", os.fspath(f), "-o", os.fspath(tmp_path / "l.tif"),
                 "--cell-diameter", str(DIAMETER)]) == 0
    err = capsys.readouterr().err
    assert "read as 4 time frames" in err and "--axes ZYX" in err
    assert io.image_info(tmp_path / "l.tif").n_frames == 4
    # with --axes ZYX they are slices of one image: projected, no note
    assert main(["segment", os.fspath(f), "-o", os.fspath(tmp_path / "z.tif"),
                 "--axes", "ZYX", "--cell-diameter", str(DIAMETER)]) == 0
    assert "time frames" not in capsys.readouterr().err
    assert io.image_info(tmp_path / "z.tif").n_frames == 1
    # run says it too (dry run: nothing computed)
    assert main(["run", os.fspath(f), "-o", os.fspath(tmp_path / "out"), "--dry-run"]) == 0
    assert "read as 4 time frames" in capsys.readouterr().err


def test_a_two_channel_image_says_which_channel_is_used(tmp_path, capsys):
    _, raw = _tissue()
    f = tmp_path / "two.tif"
    tifffile.imwrite(f, np.stack([raw, np.zeros_like(raw)]), imagej=True,
                     metadata={"axes": "CYX"})
    assert main(["segment", os.fspath(f), "-o", os.fspath(tmp_path / "l.tif")]) == 0
    assert "2 channels" in capsys.readouterr().err
    assert main(["segment", os.fspath(f), "-o", os.fspath(tmp_path / "l1.tif"),
                 "--channel", "1"]) == 2  # the empty channel: no cells, one line
    assert "channel 1" in capsys.readouterr().err


def test_a_cell_diameter_far_from_the_cells_found_warns(files, tmp_path, capsys):
    assert main(["segment", os.fspath(files["raw"]), "-o", os.fspath(tmp_path / "l.tif"),
                 "--cell-diameter", "1"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "far from the cell diameter given (1 px)" in err
    assert main(["segment", os.fspath(files["raw"]), "-o", os.fspath(tmp_path / "m.tif"),
                 "--cell-diameter", str(DIAMETER)]) == 0
    assert "warning" not in capsys.readouterr().err


def test_a_cell_diameter_too_large_says_so(files, tmp_path, capsys):
    line = _refused(capsys, ["segment", files["raw"], "-o", tmp_path / "l.tif",
                             "--cell-diameter", "10000"],
                    names=[files["raw"]], says=["too large", "10000"])
    assert "give --cell-diameter" not in line


def _cli(*args, **kwargs):
    env = {**os.environ, "PYTHONWARNINGS": ""}
    env.pop("CI", None)
    return subprocess.run([sys.executable, "-m", "segtopo", *map(os.fspath, args)],
                          capture_output=True, text=True, env=env, cwd=REPO, **kwargs)


def test_a_closed_pipe_ends_quietly(files, tmp_path):
    # `segtopo model ... | head -c 1`: the reader goes away after one byte
    proc = subprocess.Popen(
        f"{sys.executable} -m segtopo model proliferation --steady-state --times 0 "
        f"--classes 3 40 | head -c 1 > /dev/null; exit ${{PIPESTATUS[0]}}",
        shell=True, executable="/bin/bash", stderr=subprocess.PIPE, text=True, cwd=REPO)
    _, err = proc.communicate(timeout=120)
    assert "Traceback" not in err and "BrokenPipe" not in err
    # measure's summary into a closed pipe
    proc = subprocess.run(
        f"{sys.executable} -m segtopo measure {files['labels']} -o {tmp_path / 'c.csv'} "
        "| true", shell=True, executable="/bin/bash", capture_output=True, text=True,
        cwd=REPO, timeout=120)
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr
    assert (tmp_path / "c.csv").exists()


def test_label_tiffs_keep_pixel_size_and_frame_interval(files, tmp_path, capsys):
    _, raw = _tissue()
    f = tmp_path / "movie.tif"
    tifffile.imwrite(f, np.stack([raw, raw]), imagej=True, resolution=(4.0, 4.0),
                     metadata={"axes": "TYX", "unit": "um", "finterval": 180.0})
    out = tmp_path / "labels.tif"
    assert main(["segment", os.fspath(f), "-o", os.fspath(out)]) == 0
    info = io.image_info(out)
    assert info.axes == "TYX" and info.pixel_size == pytest.approx(0.25)
    assert info.frame_interval == pytest.approx(180.0)
    # and measure reads the microns back
    assert main(["measure", os.fspath(out), "-o", os.fspath(tmp_path / "c.csv")]) == 0
    assert "area_um2" in pd.read_csv(tmp_path / "c.csv").columns


# --- more cases of the same kinds -----------------------------------------------------

@pytest.mark.parametrize("which", ["output", "cedh"])
def test_measure_onto_its_input_is_refused(files, capsys, which):
    other = files["labels"].with_name("c.csv")
    argv = ["measure", files["labels"], "-o", files["labels"] if which == "output" else other]
    if which == "cedh":
        argv += ["--cedh", files["labels"]]
    _refused(capsys, argv, names=[files["labels"]], says=["is also an input"],
             untouched=[files["labels"]])
    assert not other.exists()


def test_an_output_folder_holding_the_input_is_refused(files, tmp_path, capsys):
    _refused(capsys, ["track", files["label_stack"], "-o", tmp_path],
             names=[tmp_path], says=["holds the input", "another folder"],
             untouched=[files["label_stack"]])
    _refused(capsys, ["run", files["raw"], "-o", tmp_path, "--workers", "1"],
             names=[tmp_path], says=["holds the input"], untouched=[files["raw"]])
    _refused(capsys, ["measure", files["labels"], "-o", tmp_path / "c.csv", "--figures",
                      tmp_path], names=[tmp_path], says=["holds the input"])


def test_a_correction_mask_as_the_output_is_refused(files, tmp_path, capsys):
    corr = tmp_path / "corr.tif"
    tifffile.imwrite(corr, np.zeros(SHAPE, np.uint8))
    _refused(capsys, ["segment", files["raw"], "-o", corr, "--correction", corr],
             names=[corr], says=["is also an input"], untouched=[corr])


def test_a_label_stack_given_to_segment_through_a_symlink_is_refused(files, tmp_path, capsys):
    link = tmp_path / "link.tif"
    link.symlink_to(files["raw"])
    _refused(capsys, ["segment", files["raw"], "-o", link], names=[link],
             says=["is also an input"], untouched=[files["raw"]])


def test_a_png_label_image_given_to_segment_is_refused(tmp_path, capsys):
    import cv2

    labels, raw = _tissue()
    f = tmp_path / "cells_masks.png"
    cv2.imwrite(os.fspath(f), labels)
    _refused(capsys, ["segment", f, "-o", tmp_path / "l.tif"], names=[f],
             says=["label image"])
    g = tmp_path / "raw.png"
    cv2.imwrite(os.fspath(g), raw)
    _refused(capsys, ["measure", g, "-o", tmp_path / "c.csv"], names=[g],
             says=["raw intensities"])


def test_a_label_stack_given_to_segment_and_run_with_kind_raw_override(files, tmp_path,
                                                                       capsys):
    _refused(capsys, ["segment", files["label_stack"], "-o", tmp_path / "l.tif"],
             names=[files["label_stack"]], says=["label image", "--kind raw"])
    # --kind raw: the user insists; it is segmented (a label image has edges too)
    assert main(["segment", os.fspath(files["labels"]), "-o", os.fspath(tmp_path / "l.tif"),
                 "--kind", "raw", "--cell-diameter", str(DIAMETER)]) in (0, 2)
    assert "Traceback" not in capsys.readouterr().err


def test_a_skeleton_file_is_measured_as_a_skeleton_and_refused_by_segment(tmp_path, capsys):
    labels, _ = _tissue()
    sk = io.skeleton_from_labels(labels)
    f = tmp_path / "skeleton.tif"
    tifffile.imwrite(f, sk)
    assert main(["measure", os.fspath(f), "-o", os.fspath(tmp_path / "c.csv")]) == 0
    assert "read as a skeleton" in capsys.readouterr().err
    cells = pd.read_csv(tmp_path / "c.csv")
    assert len(cells) == len(np.unique(labels[labels > 0]))
    _refused(capsys, ["segment", f, "-o", tmp_path / "l.tif"], names=[f],
             says=["skeleton", "segtopo measure"])
    _refused(capsys, ["track", f, "-o", tmp_path / "t"], names=[f],
             says=["skeleton", "handCorrection.tif"])


def test_a_binary_noise_image_is_not_measured_as_a_skeleton(tmp_path, capsys):
    # two values, but the regions between the rarer one are specks, not cells: before,
    # this was read as a skeleton and measured into 837 "cells" of 0-25 sides, exit 0
    f = tmp_path / "thresholded.tif"
    tifffile.imwrite(f, np.random.default_rng(0).random((100, 120)) > 0.5)
    _refused(capsys, ["measure", f, "-o", tmp_path / "c.csv"], names=[f],
             says=["2-valued image without cells", "segtopo segment"])
    assert not (tmp_path / "c.csv").exists()


def test_a_label_stack_with_an_empty_frame_says_which(tmp_path, capsys):
    labels, _ = _tissue()
    stack = np.stack([labels] * 4)
    stack[2] = 0
    f = tmp_path / "lost_frame.tif"
    tifffile.imwrite(f, stack, imagej=True, metadata={"axes": "TYX"})
    assert main(["track", os.fspath(f), "-o", os.fspath(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert "1 frame(s) hold no cell, only background: 2;" in err and os.fspath(f) in err


def test_a_label_image_without_interior_cells_warns_that_the_cedh_is_empty(tmp_path, capsys):
    f = tmp_path / "one.tif"
    tifffile.imwrite(f, np.full((60, 70), 7, np.uint16))
    assert main(["measure", os.fspath(f), "-o", os.fspath(tmp_path / "c.csv")]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "no interior cell" in err and os.fspath(f) in err
    assert len(pd.read_csv(tmp_path / "c.csv")) == 1


def test_a_thick_membrane_mask_is_segmented_with_its_polarity(tmp_path, capsys):
    from scipy import ndimage as ndi

    labels, _ = _tissue()
    membrane = ndi.binary_dilation(labels == 0, iterations=1)
    ilastik = np.where(membrane, 1, 2).astype(np.uint8)  # ilastik: 1 = membrane, 2 = interior
    f = tmp_path / "seg.tif"
    tifffile.imwrite(f, ilastik)
    _refused(capsys, ["measure", f, "-o", tmp_path / "c.csv"], names=[f],
             says=["membrane mask", "segtopo segment"])
    assert main(["segment", os.fspath(f), "-o", os.fspath(tmp_path / "l.tif"),
                 "--cell-diameter", str(DIAMETER)]) == 0
    assert "inverted" in capsys.readouterr().err
    got = io.read_labels(tmp_path / "l.tif")
    n_true = len(np.unique(labels[labels > 0]))
    assert abs(int(got.max()) - n_true) <= 0.1 * n_true


def test_a_raw_image_in_a_scene_with_kind_auto_and_no_telling_name(files, tmp_path, capsys):
    """A scene input named neither *_labels nor *_masks: kind auto asks the pixels."""
    scene = tmp_path / "scene.toml"
    scene.write_text(f'[[inputs]]\npath = "{files["labels"]}"\n', encoding="utf-8")
    from segtopo import pipeline

    plan = pipeline.plan_batch(pipeline.load_scene(scene))
    assert [s.kind for s in plan.stacks] == ["labels"]


def test_no_traceback_for_any_misuse_from_a_real_process(files, tmp_path):
    proc = _cli("segment", files["labels"], "-o", files["labels"], timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    proc = _cli("measure", files["raw"], "-o", tmp_path / "c.csv", timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "segtopo segment" in proc.stderr


def test_fit_into_the_folder_of_its_cedh_is_refused(tmp_path, capsys):
    cedh = tmp_path / "cedh.csv"
    pd.DataFrame({"n_neighbors": [4, 5, 6, 7, 8], "count": [3, 25, 45, 20, 5]}).to_csv(
        cedh, index=False)
    _refused(capsys, ["fit", cedh, "-o", tmp_path], names=[tmp_path],
             says=["holds the input"], untouched=[cedh])


@pytest.mark.realdata
def test_run_on_labels_whose_outside_changes_label_is_refused(shared_data, tmp_path, capsys):
    f = shared_data / "wing_disc_8bit" / "derived_CLabels_TYX.tif"
    _refused(capsys, ["run", f, "-o", tmp_path / "out", "--workers", "1"], names=[f],
             says=["outside of the tissue", "segtopo track"])
    assert not (tmp_path / "out").exists()


def test_a_scene_with_an_outside_label_names_the_topology_key(tmp_path, capsys):
    labels, _ = _tissue()
    f = tmp_path / "manual.tif"
    tifffile.imwrite(f, _with_outside(labels))
    scene = tmp_path / "scene.toml"
    scene.write_text(f'[[inputs]]\npath = "{f}"\nkind = "labels"\n', encoding="utf-8")
    _refused(capsys, ["run", scene, "-o", tmp_path / "out", "--workers", "1"], names=[f],
             says=["[topology] background = 1"])
    scene.write_text(f'[[inputs]]\npath = "{f}"\nkind = "labels"\n[topology]\n'
                     'background = 1\n', encoding="utf-8")
    assert main(["run", os.fspath(scene), "-o", os.fspath(tmp_path / "out"), "--workers",
                 "1", "--quiet"]) == 0
