"""The napari plugin: reader and logic on a Qt-free ViewerModel; the dock widget in a real
napari viewer (pytest-qt, under Xvfb started by pytest-xvfb).

Qt tests skip with a reason when no display can be had, except under CI (``CI`` set),
where they fail instead.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tifffile

napari = pytest.importorskip("napari", reason="napari is not installed (the 'napari' extra)")

from napari.components import ViewerModel  # noqa: E402

from segtopo.cli import main  # noqa: E402
from segtopo.napari_plugin import _reader, apply_correction, find_suspects  # noqa: E402
from segtopo.napari_plugin._folder import t1_points  # noqa: E402
from segtopo.napari_plugin._widget import camera  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_images"
CORR = SAMPLES / "correction_example"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """``segtopo run movie.tif -o OUTDIR`` on the sample time-lapse: the stack's files in OUTDIR."""
    out = tmp_path_factory.mktemp("napari_run") / "out"
    movie = SAMPLES / "timelapse" / "membrane.tif"
    assert main(["run", str(movie), "-o", str(out), "--quiet", "--workers", "1"]) == 0
    return out


@pytest.fixture(scope="module")
def whole_run(tmp_path_factory):
    """A run of two single images (a raw one and a Tissue Analyzer one): a folder each."""
    tmp = tmp_path_factory.mktemp("napari_batch")
    scene = tmp / "scene.toml"
    scene.write_text(
        '[scene]\nskip = ["figures"]\n'
        f'[[inputs]]\npath = "{CORR / "raw.tif"}"\nkind = "raw"\nname = "single"\n'
        f'[[inputs]]\npath = "{SAMPLES / "hand_corrected"}"\nkind = "tissue_analyzer"\n'
        'name = "hand"\n')
    out = tmp / "out"
    assert main(["run", str(scene), "-o", str(out), "--quiet", "--workers", "1"]) == 0
    return out


@pytest.fixture(scope="module")
def model():
    from napari.plugins import _initialize_plugins

    _initialize_plugins()  # what napari.Viewer does; a bare ViewerModel needs it for plugins
    return ViewerModel


def test_reader_gives_labels_as_on_disk_and_one_point_per_division(run_dir, model):
    folder = run_dir
    viewer = model()
    viewer.open(str(folder), plugin="segtopo")
    names = [ly.name for ly in viewer.layers]
    assert names == ["raw", "classes", "labels", "divisions", "T1"]
    on_disk = tifffile.imread(folder / "labels.tif")
    assert on_disk.ndim == 3
    labels = viewer.layers["labels"]
    assert type(labels).__name__ == "Labels"
    assert labels.data.dtype == on_disk.dtype and np.array_equal(labels.data, on_disk)
    div = pd.read_csv(folder / "divisions.csv")
    assert len(div) > 0
    pts = viewer.layers["divisions"].data
    assert pts.shape == (len(div), 3)
    np.testing.assert_array_equal(pts, div[["frame", "y", "x"]].to_numpy(float))
    t1 = pd.read_csv(folder / "t1.csv")
    assert len(viewer.layers["T1"].data) == len(t1)
    raw = viewer.layers["raw"].data
    np.testing.assert_array_equal(raw, tifffile.imread(SAMPLES / "timelapse" / "membrane.tif"))


def test_reader_opens_labels_written_as_ome_zarr(run_dir, model, tmp_path):
    pytest.importorskip("zarr", reason="zarr is not installed (the 'zarr' extra)")
    out = tmp_path / "zarr_run"
    movie = SAMPLES / "timelapse" / "membrane.tif"
    assert main(["run", str(movie), "-o", str(out), "--quiet", "--workers", "1",
                 "--labels-format", "zarr"]) == 0
    assert (out / "labels.ome.zarr").is_dir() and not (out / "labels.tif").exists()
    viewer = model()
    viewer.open(str(out), plugin="segtopo")
    np.testing.assert_array_equal(viewer.layers["labels"].data,
                                  tifffile.imread(run_dir / "labels.tif"))


def test_class_layer_colours_cells_by_class_dims_border_cells_and_draws_outlines(run_dir,
                                                                                 model):
    from segtopo.figures.images import POLYGON_COLORS

    folder = run_dir
    viewer = model()
    viewer.open(str(folder), plugin="segtopo")
    rgba = viewer.layers["classes"].data
    labels = viewer.layers["labels"].data
    cells = pd.read_csv(folder / "cells.csv")
    f0 = cells[cells.frame == 0]
    hexa = f0[(f0.n_neighbors == 6) & ~f0.is_border].iloc[0]
    edge = f0[f0.is_border].iloc[0]
    centre = np.round(np.array(POLYGON_COLORS[6]) * 255)
    inner = labels[0] == hexa.label
    from scipy import ndimage as ndi
    core = ndi.binary_erosion(inner, iterations=2)
    assert np.all(rgba[0][core][:, :3] == centre) and np.all(rgba[0][core][:, 3] == 255)
    border_core = ndi.binary_erosion(labels[0] == edge.label, iterations=1)
    assert np.all(rgba[0][border_core][:, 3] < 100)  # dimmed
    outline = inner & ~ndi.binary_erosion(inner)
    assert np.all(rgba[0][outline][:, :3] == 20)  # dark outline


def test_reader_opens_a_whole_run_and_a_track_folder(whole_run, model, tmp_path):
    viewer = model()
    viewer.open(str(whole_run), plugin="segtopo")
    names = [ly.name for ly in viewer.layers]
    assert {"single raw", "single labels", "hand labels", "hand classes"} <= set(names)
    assert "hand raw" not in names  # a hand-corrected skeleton has no raw image
    assert np.array_equal(viewer.layers["single labels"].data,
                          tifffile.imread(whole_run / "single" / "labels.tif"))
    assert viewer.layers["single labels"].visible is False  # under the classes
    # stacks in natural order; after the first they start hidden
    assert viewer.layers["hand classes"].visible and not viewer.layers["single classes"].visible
    # 'segtopo track' writes CTC masks and tables, no labels.tif
    out = tmp_path / "tracked"
    assert main(["track", str(SAMPLES / "timelapse" / "labels.tif"), "-o", str(out),
                 "--no-figures"]) == 0
    viewer = model()
    viewer.open(str(out), plugin="segtopo")
    masks = np.stack([tifffile.imread(p) for p in sorted(out.glob("mask*.tif"))])
    assert np.array_equal(viewer.layers["labels"].data, masks)
    assert len(viewer.layers["divisions"].data) == len(pd.read_csv(out / "divisions.csv"))


def test_unconfirmed_divisions_are_drawn_grey(run_dir, model, tmp_path):
    from segtopo.napari_plugin._folder import DIVISION_COLOR, UNCONFIRMED_COLOR

    folder = tmp_path / "copy"
    shutil.copytree(run_dir, folder, ignore=shutil.ignore_patterns("*.png", "report.html"))
    div = pd.read_csv(folder / "divisions.csv")
    div["confirmed"] = np.arange(len(div)) % 2 == 0
    div.to_csv(folder / "divisions.csv", index=False)
    viewer = model()
    viewer.open(str(folder), plugin="segtopo")
    face = viewer.layers["divisions"].face_color
    np.testing.assert_allclose(face[0], DIVISION_COLOR)
    np.testing.assert_allclose(face[1], UNCONFIRMED_COLOR)
    assert len(face) == len(div)


def test_reader_declines_what_is_not_an_output_folder(tmp_path):
    assert _reader.get_reader(str(tmp_path)) is None
    assert _reader.get_reader(str(CORR / "raw.tif")) is None
    assert _reader.get_reader([str(tmp_path), str(tmp_path)]) is None


def test_t1_points_sit_between_the_two_cells():
    tracks = pd.DataFrame({"frame": [0, 0, 1, 1], "track_id": [1, 2, 1, 2],
                           "y": [0.0, 10.0, 2.0, 12.0], "x": [0.0, 0.0, 4.0, 4.0]})
    t1 = pd.DataFrame({"frame": [1, 2], "track_a": [1, 1], "track_b": [2, 2],
                       "kind": ["gained", "lost"]})
    np.testing.assert_allclose(t1_points(t1, tracks), [[1, 7, 4], [2, 7, 4]])


# ------------------------------------------------------------------------ suspects

def _cells(n=30, seed=0):
    rng = np.random.default_rng(seed)
    return pd.DataFrame({"frame": 0, "label": np.arange(1, n + 1), "y": rng.uniform(0, 99, n),
                         "x": rng.uniform(0, 99, n), "area": rng.normal(400, 20, n).round(),
                         "n_neighbors": 6, "is_border": False})


def test_suspects_find_area_outliers_but_not_border_cells_or_ordinary_ones():
    cells = _cells()
    cells.loc[3, "area"] = 1600   # a merge
    cells.loc[7, "area"] = 60     # a fragment
    cells.loc[9, ["area", "is_border"]] = [30, True]  # edge cells may be small
    s = find_suspects(cells=cells)
    assert sorted(s["label"]) == [4, 8] and set(s["kind"]) == {"area outlier"}


def test_ambiguous_class_is_used_when_the_column_exists():
    cells = _cells()
    assert "ambiguous class" not in set(find_suspects(cells=cells)["kind"])
    cells["ambiguous_vertex"] = 0
    cells.loc[[2, 5], "ambiguous_vertex"] = [1, 2]
    s = find_suspects(cells=cells)
    assert sorted(s.loc[s.kind == "ambiguous class", "label"]) == [3, 6]


def _divisions(**extra):
    d = pd.DataFrame({"frame": [2, 3, 4], "parent_track_id": [5, 6, 7], "daughter_a": [8, 10, 12],
                      "daughter_b": [9, 11, 13], "y": [1.0, 2, 3], "x": [4.0, 5, 6],
                      "mother_is_border": [False, True, False]})
    return d.assign(**extra)


def test_division_suspects_with_and_without_confidence_and_confirmation():
    s = find_suspects(divisions=_divisions())
    assert list(s["track_id"]) == [5, 6, 7]  # no confidence: every division is a suspect
    assert "image edge" in s.loc[s.track_id == 6, "reason"].item()
    s = find_suspects(divisions=_divisions(confidence=[0.9, 0.2, np.nan]))
    assert list(s["track_id"]) == [6, 7]
    s = find_suspects(divisions=_divisions(confidence=[0.1, 0.2, 0.3],
                                           confirmed=[True, False, "false"]))
    assert list(s["track_id"]) == [6, 7]


def test_track_suspects_vanishing_daughters_and_gaps():
    rows = []
    for f in range(6):
        rows.append((f, 1, 1, 0, False))                  # lives throughout
        if f <= 2:
            rows.append((f, 2, 2, 0, False))              # mother, divides at 3
        if f == 3:
            rows.append((f, 3, 3, 2, False))              # daughter seen once: vanishes
        if f >= 3:
            rows.append((f, 4, 4, 2, False))              # the other daughter
        if f <= 1:
            rows.append((f, 5, 5, 0, False))              # ends inside at 1: lost
        if f >= 3:
            rows.append((f, 6, 6, 0, True))               # appears at the edge: fine
        if f in (0, 1, 4, 5):
            rows.append((f, 7, 7, 0, False))              # skips frames 2-3
    tracks = pd.DataFrame(rows, columns=["frame", "label", "track_id", "parent_track_id",
                                         "is_border"]).assign(y=1.0, x=2.0)
    s = find_suspects(tracks=tracks)
    got = sorted(zip(s["kind"], s["track_id"], s["frame"], strict=True))
    assert got == [("track gap", 5, 1), ("track gap", 7, 4), ("vanishing daughter", 3, 3)]


def test_find_suspects_on_nothing_is_an_empty_table_with_every_column():
    s = find_suspects()
    assert len(s) == 0 and list(s.columns) == ["kind", "frame", "y", "x", "track_id", "label",
                                               "score", "reason"]


# ------------------------------------------------------------------------ corrections

def _example():
    return (tifffile.imread(CORR / "raw.tif"), tifffile.imread(CORR / "labels_with_errors.tif"),
            tifffile.imread(CORR / "correction.tif"))


def test_correction_changes_the_cell_count_as_the_mask_says_and_only_around_the_marks():
    import json

    raw, wrong, corr = _example()
    errors = json.loads((CORR / "errors.json").read_text())
    out = apply_correction(raw, wrong, corr)
    n = len(np.unique(out[out > 0]))
    # one split (+1), one spurious membrane erased (-1), a cell cut in pieces seeded as one
    assert len(np.unique(wrong[wrong > 0])) == errors["cells_with_errors"]
    assert n == errors["cells_truth"]
    from scipy import ndimage as ndi
    far = ~ndi.binary_dilation(corr > 0, iterations=40)
    assert np.array_equal(out[far], wrong[far])
    truth = tifffile.imread(CORR / "labels_truth.tif")
    for cell in (errors["split"], errors["seeded"], *errors["merged"]):
        t = truth == cell
        ids, cnt = np.unique(out[t], return_counts=True)
        best = out == ids[np.argmax(cnt)]
        assert (best & t).sum() / (best | t).sum() > 0.85
    assert np.array_equal(wrong, tifffile.imread(CORR / "labels_with_errors.tif"))  # untouched


def test_empty_correction_changes_nothing():
    raw, wrong, corr = _example()
    assert np.array_equal(apply_correction(raw, wrong, np.zeros_like(corr)), wrong)


# ------------------------------------------------------------------------ segtopo view

def test_view_without_napari_says_how_to_install_it(run_dir):
    code = ("import sys; sys.modules['napari'] = None; from segtopo.cli import main; "
            f"sys.exit(main(['view', {str(run_dir)!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2
    assert "pip install 'segtopo[napari]'" in r.stderr and "Traceback" not in r.stderr


def test_view_without_a_display_is_a_one_line_error(run_dir):
    env = {k: v for k, v in os.environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")}
    r = subprocess.run([sys.executable, "-m", "segtopo", "view", str(run_dir)], env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "no display" in r.stderr and "xvfb-run" in r.stderr and "Traceback" not in r.stderr


def test_view_of_a_folder_without_outputs_is_a_one_line_error(tmp_path, capsys):
    assert main(["view", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path) in err and "labels.tif" in err and len(err.strip().splitlines()) == 1


# ------------------------------------------------------------------------ real Qt viewer

def _display_or_skip():
    ok = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    try:
        import PyQt5.QtWidgets  # noqa: F401
    except ImportError:
        ok = False
    if not ok:
        why = "no display for Qt (install xvfb and pytest-xvfb, or set DISPLAY)"
        if os.environ.get("CI"):
            pytest.fail(f"under CI the napari widget tests must run: {why}")
        pytest.skip(why)


@pytest.fixture
def viewer(request):
    """A real napari viewer (Qt window, not shown), closed after the test."""
    _display_or_skip()  # before any QApplication exists: without a display Qt aborts
    request.getfixturevalue("qtbot")
    v = napari.Viewer(show=False)
    yield v
    v.close()


def _widget(viewer):
    from segtopo.napari_plugin._widget import ReviewWidget

    w = ReviewWidget(viewer)
    viewer.window.add_dock_widget(w, name="segtopo")
    return w


def test_dock_widget_applies_the_correction_example_and_saves_the_mask(viewer, tmp_path):
    import json

    raw, wrong, corr = _example()
    shutil.copy(CORR / "raw.tif", tmp_path / "raw.tif")
    viewer.open(str(tmp_path / "raw.tif"))
    viewer.add_labels(wrong.copy(), name="labels")
    w = _widget(viewer)
    w.image_layer.value, w.labels_layer.value = "raw", "labels"
    w.new_correction_button.native.click()
    layer = viewer.layers["correction"]
    assert layer.mode == "paint" and layer.selected_label == 1
    w.mark.value = "3 seed (one cell)"
    assert layer.selected_label == 3
    layer.data = corr.copy()      # the marks a reviewer would paint
    w.apply_button.native.click()
    out = viewer.layers["labels"].data
    errors = json.loads((CORR / "errors.json").read_text())
    assert len(np.unique(out[out > 0])) == errors["cells_truth"] == 111
    assert "112 -> 111 cells" in w.status.value
    w.apply_button.native.click()  # nothing new: applying twice changes nothing
    assert np.array_equal(viewer.layers["labels"].data, out)
    w.save_button.native.click()
    saved = tmp_path / "raw_correction.tif"
    assert np.array_equal(tifffile.imread(saved), corr)
    # the saved mask is what a scene's correction = "{stem}_correction.tif" picks up
    scene = tmp_path / "s.toml"
    scene.write_text('[[inputs]]\npath = "raw.tif"\nkind = "raw"\n'
                     'correction = "{stem}_correction.tif"\n')
    from segtopo.pipeline import plan_batch
    assert plan_batch(scene).stacks[0].correction == str(saved)


def test_dock_widget_segments_an_image_and_a_stack_with_segtopo(viewer):
    from segtopo import segment

    raw = tifffile.imread(CORR / "raw.tif")
    viewer.add_image(raw, name="raw")
    w = _widget(viewer)
    w.image_layer.value = "raw"
    w.segment_button.native.click()
    assert np.array_equal(viewer.layers["raw labels"].data, segment.segment(raw))
    assert w.labels_layer.value == "raw labels"
    movie = tifffile.imread(SAMPLES / "timelapse" / "membrane.tif")[:3]  # a stack: in time
    viewer.add_image(movie, name="movie")
    w.image_layer.value = "movie"
    w.segment_button.native.click()
    assert np.array_equal(viewer.layers["movie labels"].data,
                          np.stack(list(segment.segment_stack(movie))))


def test_suspects_step_through_frames_and_centre_the_view(viewer, run_dir):
    viewer.open(str(run_dir), plugin="segtopo")
    w = _widget(viewer)
    w.labels_layer.value = "labels"
    w.find_button.native.click()
    s = w.suspects
    assert len(s) > 0 and len(viewer.layers["suspects"].data) == len(s)
    divisions = pd.read_csv(run_dir / "divisions.csv")
    # every unconfirmed division of low confidence is a suspect (all of them without the columns)
    doubtful = ~divisions["confirmed"] & (divisions["confidence"] < 0.5) \
        if "confirmed" in divisions else np.ones(len(divisions), bool)
    assert (s["kind"] == "division").sum() == doubtful.sum()
    for i in (0, 1):
        w.next_button.native.click()
        assert w.current == i
        assert viewer.dims.current_step[0] == s["frame"].iloc[i]
        np.testing.assert_allclose(camera(viewer).center[-2:], s[["y", "x"]].iloc[i], atol=1e-6)
    w.previous_button.native.click()
    w.previous_button.native.click()
    assert w.current == len(s) - 1  # wraps around
    assert viewer.dims.current_step[0] == s["frame"].iloc[-1]


def test_marks_are_carried_to_later_frames_and_applied_there(viewer, run_dir):
    viewer.open(str(run_dir), plugin="segtopo")
    w = _widget(viewer)
    w.image_layer.value, w.labels_layer.value = "raw", "labels"
    labels = viewer.layers["labels"]
    before = labels.data.copy()
    # merge two interior neighbours of frame 5 with an erase stroke across their edge
    cells = pd.read_csv(run_dir / "cells.csv")
    lab5 = before[5]
    # the first interior cell (from the 40th on) whose edge to its right neighbour is clear of
    # every third cell, so that the stroke touches exactly those two
    for c in cells[(cells.frame == 5) & ~cells.is_border].iloc[len(cells) // 40:].itertuples():
        cy, cx = int(round(c.y)), int(round(c.x))
        row = lab5[cy]
        right = np.nonzero(row[cx:] != lab5[cy, cx])[0][0] + cx  # first pixel past the cell
        touched = np.unique(lab5[cy - 3:cy + 4, right - 5:right + 5])
        if len(touched[touched > 0]) == 2:
            break
    w.new_correction_button.native.click()
    viewer.dims.set_current_step(0, 5)
    corr = viewer.layers["correction"]
    marks = np.zeros_like(corr.data)
    marks[5, cy - 1:cy + 2, right - 3:right + 3] = 2
    corr.data = marks
    w.carry.value = True
    w.apply_button.native.click()
    after = labels.data
    assert np.array_equal(after[:5], before[:5])  # earlier frames untouched
    carried = viewer.layers["correction"].data
    assert carried[6].any()  # the merge is redrawn where the two cells are in frame 6
    for f in (5, 6, 7):  # a merge stays one merge; a mark is dropped where a cell is lost
        n_after, n_before = (len(np.unique(x[f][x[f] > 0])) for x in (after, before))
        assert n_after == n_before - (1 if carried[f].any() else 0), f"frame {f}"


def test_segtopo_view_opens_the_folder_with_the_dock_widget(run_dir, request):
    _display_or_skip()
    request.getfixturevalue("qtbot")
    from segtopo.cli.view import open_viewer

    v = open_viewer(run_dir, show=False)
    try:
        assert {"raw", "classes", "labels", "divisions", "T1"} <= {ly.name for ly in v.layers}
        w = v.window.dock_widgets["segtopo"]
        assert w.labels_layer.value == "labels" and w.image_layer.value == "raw"
    finally:
        v.close()
