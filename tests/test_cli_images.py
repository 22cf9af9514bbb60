import numpy as np
import pandas as pd
import pytest
import tifffile
from scipy.spatial import cKDTree

from segtopo.cli import main


def voronoi(shape=(120, 150), n=60, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.uniform((0, 0), shape, (n, 2))
    yy, xx = np.indices(shape)
    _, idx = cKDTree(pts).query(np.c_[yy.ravel(), xx.ravel()])
    return (idx + 1).reshape(shape).astype(np.uint16)


def test_measure_writes_cells_cedh_and_figures(tmp_path, capsys):
    lab = voronoi()
    tifffile.imwrite(tmp_path / "l.tif", lab)
    rc = main(["measure", str(tmp_path / "l.tif"), "-o", str(tmp_path / "cells.csv"),
               "--cedh", str(tmp_path / "cedh.csv"), "--figures", str(tmp_path / "fig")])
    assert rc == 0
    cells = pd.read_csv(tmp_path / "cells.csv")
    for col in ("frame", "label", "n_neighbors", "is_border", "area"):
        assert col in cells.columns
    assert len(cells) == lab.max()
    assert set(cells.label) == set(np.unique(lab))
    cedh = pd.read_csv(tmp_path / "cedh.csv")
    assert cedh[cedh.frame == -1]["count"].sum() == (~cells.is_border).sum()
    assert (tmp_path / "fig" / "polygon_classes.png").stat().st_size > 1000
    assert "interior" in capsys.readouterr().out


def test_measure_label_stack_and_background(tmp_path):
    lab = voronoi()
    stack = np.stack([lab, lab])
    tifffile.imwrite(tmp_path / "s.tif", stack, imagej=True, metadata={"axes": "TYX"})
    assert main(["measure", str(tmp_path / "s.tif"), "-o", str(tmp_path / "c.csv"),
                 "--background", "1"]) == 0
    cells = pd.read_csv(tmp_path / "c.csv")
    assert sorted(cells.frame.unique()) == [0, 1]
    assert 1 not in set(cells.label)


def test_measure_tissue_analyzer_folder(tmp_path):
    from segtopo import io

    io.write_tissue_analyzer(tmp_path / "ta", "img", voronoi())
    assert main(["measure", str(tmp_path / "ta"), "-o", str(tmp_path / "c.csv")]) == 0
    assert len(pd.read_csv(tmp_path / "c.csv")) > 40


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda p: None, "no such file"),
        (lambda p: p.write_bytes(b"garbage"), "not a readable TIFF"),
        (lambda p: tifffile.imwrite(p, np.full((9, 9), 0.5, np.float32)), "non-integer dtype"),
        (lambda p: tifffile.imwrite(p, np.random.default_rng(0).random((9, 9), np.float32)),
         "fractional values, dtype float32"),
        (lambda p: tifffile.imwrite(p, np.full((9, 9), -2, np.int16)), "negative values"),
        (lambda p: tifffile.imwrite(p, np.zeros((9, 9), np.uint16)), "has no cells"),
    ],
)
def test_measure_bad_input_is_one_line_exit_2(tmp_path, capsys, make, match):
    f = tmp_path / "bad.tif"
    make(f)
    rc = main(["measure", str(f), "-o", str(tmp_path / "c.csv")])
    err = capsys.readouterr().err
    assert rc == 2
    assert match in err and "bad.tif" in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "c.csv").exists()


def test_unknown_option_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["measure", "x.tif", "-o", "y.csv", "--frobnicate"])
    assert exc.value.code == 2
    assert "unrecognized arguments: --frobnicate" in capsys.readouterr().err


def test_segment_writes_labels_for_an_image_and_a_stack(tmp_path):
    from segtopo import synthetic

    tissue = synthetic.voronoi_tissue((140, 170), cell_diameter=16, seed=1)
    img = synthetic.render_membrane(tissue.labels, seed=1)
    tifffile.imwrite(tmp_path / "img.tif", img)
    assert main(["segment", str(tmp_path / "img.tif"), "-o", str(tmp_path / "l.tif"),
                 "--cell-diameter", "16"]) == 0
    lab = tifffile.imread(tmp_path / "l.tif")
    assert lab.shape == img.shape and lab.max() > 40
    tifffile.imwrite(tmp_path / "stack.tif", np.stack([img, img]), imagej=True,
                     metadata={"axes": "TYX"})
    assert main(["segment", str(tmp_path / "stack.tif"), "-o", str(tmp_path / "ls.tif")]) == 0
    assert tifffile.imread(tmp_path / "ls.tif").shape == (2, *img.shape)


def test_segment_no_edge_slivers_flag(tmp_path):
    from segtopo import segment, synthetic

    tissue = synthetic.voronoi_tissue((200, 240), cell_diameter=20, seed=0)
    img = synthetic.render_membrane(tissue.labels, seed=0)
    tifffile.imwrite(tmp_path / "img.tif", img)
    for flag, out in (([], "on.tif"), (["--no-edge-slivers"], "off.tif")):
        assert main(["segment", str(tmp_path / "img.tif"), "-o", str(tmp_path / out),
                     "--cell-diameter", "20", *flag]) == 0
    on, off = tifffile.imread(tmp_path / "on.tif"), tifffile.imread(tmp_path / "off.tif")
    np.testing.assert_array_equal(off, segment.segment(img, cell_diameter=20, edge_slivers=False))
    assert on.max() > off.max()  # this image has slivers at its edges


def test_segment_wrong_dimensions_and_correction_shape(tmp_path, capsys):
    tifffile.imwrite(tmp_path / "img.tif", np.zeros((40, 50), np.uint16))
    tifffile.imwrite(tmp_path / "corr.tif", np.zeros((41, 50), np.uint8))
    rc = main(["segment", str(tmp_path / "img.tif"), "-o", str(tmp_path / "l.tif"),
               "--correction", str(tmp_path / "corr.tif")])
    err = capsys.readouterr().err
    assert rc == 2 and "correction" in err and err.count("\n") == 1
    assert not (tmp_path / "l.tif").exists()


def test_segment_image_with_no_cells_is_an_error(tmp_path, capsys):
    tifffile.imwrite(tmp_path / "flat.tif", np.full((60, 70), 100, np.uint16))
    rc = main(["segment", str(tmp_path / "flat.tif"), "-o", str(tmp_path / "l.tif"),
               "--cell-diameter", "12"])
    err = capsys.readouterr().err
    assert rc == 2 and "flat.tif" in err and ("no cells" in err or "no membranes" in err)
    assert not (tmp_path / "l.tif").exists()
