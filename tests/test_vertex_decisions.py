"""Four-cell vertices decided from the raw image, stored with the labels, read back."""

import numpy as np
import pandas as pd
import pytest
import tifffile

from segtopo import _columns as C
from segtopo import io, segment, synthetic, topology
from segtopo.cli import main


def _rendered(seed, shape=(300, 360), diameter=20, noise=1 / 8):
    t = synthetic.voronoi_tissue(shape, cell_diameter=diameter, seed=seed)
    return t, synthetic.render_membrane(t.labels, noise=noise, seed=seed)


def _to_truth(lab, gt):
    """Predicted label -> the true label it overlaps most."""
    m = (gt > 0) & (lab > 0)
    top = int(gt.max()) + 1
    u, cnt = np.unique(lab[m].astype(np.int64) * top + gt[m], return_counts=True)
    pl, tl = u // top, u % top
    o = np.lexsort((-cnt, pl))
    pl, tl = pl[o], tl[o]
    first = np.r_[True, pl[1:] != pl[:-1]]
    out = np.zeros(int(lab.max()) + 1, np.int64)
    out[pl[first]] = tl[first]
    return out


@pytest.fixture(scope="module")
def decided():
    """Segmented renders with their vertex decisions and the true short edge of each."""
    rows = []
    for seed in (0, 1):
        t, img = _rendered(seed)
        lab, v = segment.segment(img, return_vertices=True)
        to_true = _to_truth(lab, t.labels)
        length = {(a, b): x for a, b, x in zip(t.pairs.label_a, t.pairs.label_b, t.pairs.length,
                                               strict=True)}
        for r in v.itertuples():
            a, b, c, d = to_true[[r.label_a, r.label_b, r.label_c, r.label_d]]
            ab = length.get((min(a, b), max(a, b)))
            cd = length.get((min(c, d), max(c, d)))
            rows.append({"seed": seed, "ambiguous": r.ambiguous, "fitted": r.short_edge,
                         "true": -ab if ab is not None else cd})
    return pd.DataFrame(rows)


def test_the_image_resolves_long_short_edges_and_never_a_wrong_layout(decided):
    """An A-B edge the labels draw and the image shows (true length >= 1 px) is mostly
    resolved; a vertex the labels draw the wrong way round (the true short edge joins C
    and D, or A and B are no true pair) seldom is (measured: 14 of 17, 2 of 8)."""
    assert len(decided) >= 40
    long_ab = decided[decided.true <= -1.0]
    wrong = decided[~(decided.true < 0)]  # NaN: no true pair A-B or C-D
    assert len(long_ab) >= 12 and (~long_ab.ambiguous).mean() >= 0.7
    assert len(wrong) >= 5 and (~wrong.ambiguous).mean() <= 0.3
    # the fitted length follows the true one
    ok = decided.true.notna() & decided.fitted.notna()
    assert np.corrcoef(decided.true[ok], decided.fitted[ok])[0, 1] > 0.5


def test_raw_image_flags_a_subset_of_the_label_geometry_flags():
    t, img = _rendered(2)
    lab, v = segment.segment(img, return_vertices=True)
    np.testing.assert_array_equal(lab, segment.segment(img))  # the labels do not change
    only = topology.cell_table(lab)
    raw = topology.cell_table(lab, vertices=v)
    assert (raw.ambiguous_vertex <= only.ambiguous_vertex).all()
    assert raw.ambiguous_vertex.sum() < 0.8 * only.ambiguous_vertex.sum()
    # a vertex that stays ambiguous still gives its cells the other count
    cleared = only.ambiguous_vertex & ~raw.ambiguous_vertex
    assert (raw.n_neighbors_alt[cleared] == raw.n_neighbors[cleared]).all()
    assert (raw.n_neighbors_alt[raw.ambiguous_vertex]
            == only.n_neighbors_alt[raw.ambiguous_vertex]).mean() > 0.8
    # every decision names a vertex of the labels: no StaleVertexWarning (an error here)


def test_decisions_round_trip_through_the_label_tiff(tmp_path):
    t, img = _rendered(3, shape=(200, 240))
    lab, v = segment.segment(img, return_vertices=True)
    f = io.write_labels(tmp_path / "l.tif", lab, vertices=v, pixel_size=0.5)
    back = io.read_vertex_decisions(f)
    assert list(back.columns) == list(C.VERTEX_COLUMNS) and len(back) == len(v)
    pd.testing.assert_frame_equal(back.drop(columns=[C.SHORT_EDGE, C.SHORT_EDGE_SE]),
                                  v.drop(columns=[C.SHORT_EDGE, C.SHORT_EDGE_SE]),
                                  check_dtype=False)
    np.testing.assert_allclose(back.short_edge, v.short_edge, atol=1e-4)
    assert io.image_info(f).pixel_size == 0.5
    np.testing.assert_array_equal(io.read_labels(f), lab)
    pd.testing.assert_frame_equal(topology.cell_table(lab, vertices=back),
                                  topology.cell_table(lab, vertices=v))
    # files without them: None, and cell_table behaves as before
    tifffile.imwrite(tmp_path / "plain.tif", lab.astype(np.uint16))
    assert io.read_vertex_decisions(tmp_path / "plain.tif") is None
    io.write_labels(tmp_path / "stack.tif", np.stack([lab, lab]))
    assert io.read_vertex_decisions(tmp_path / "stack.tif") is None


def test_segment_then_measure_on_the_command_line_uses_the_decisions(tmp_path, capsys):
    t, img = _rendered(4, shape=(200, 240))
    io.write_tiff(tmp_path / "img.tif", img)
    assert main(["segment", str(tmp_path / "img.tif"), "-o", str(tmp_path / "l.tif")]) == 0
    assert main(["measure", str(tmp_path / "l.tif"), "-o", str(tmp_path / "c.csv")]) == 0
    cells = pd.read_csv(tmp_path / "c.csv")
    lab, v = segment.segment(img, return_vertices=True)
    expect = topology.cell_table(lab, vertices=v)
    np.testing.assert_array_equal(cells.ambiguous_vertex, expect.ambiguous_vertex)
    assert cells.ambiguous_vertex.sum() < topology.cell_table(lab).ambiguous_vertex.sum()
    # the same labels without the tag: the contact geometry alone, as before
    tifffile.imwrite(tmp_path / "bare.tif", lab.astype(np.uint16))
    assert main(["measure", str(tmp_path / "bare.tif"), "-o", str(tmp_path / "b.csv")]) == 0
    np.testing.assert_array_equal(pd.read_csv(tmp_path / "b.csv").ambiguous_vertex,
                                  topology.cell_table(lab).ambiguous_vertex)
    assert "warning" not in capsys.readouterr().err


def _edited(lab, v):
    """Labels with one resolved vertex's cell A merged into its neighbour C."""
    r = v[~v.ambiguous].iloc[0]
    out = lab.copy()
    out[out == r.label_a] = r.label_c
    return out, r


def test_stale_decisions_after_an_edit_fall_back_to_the_contact_geometry(tmp_path, capsys):
    t, img = _rendered(5, shape=(200, 240))
    lab, v = segment.segment(img, return_vertices=True)
    edited, r = _edited(lab, v)
    with pytest.warns(topology.StaleVertexWarning, match="no longer match the labels"):
        cells = topology.cell_table(edited, vertices=v).set_index("label")
    geometry = topology.cell_table(edited).set_index("label")
    ok = topology.cell_table(lab, vertices=v).set_index("label")
    # cells away from the edit keep the raw-image decisions, and none is flagged that
    # the contact geometry would not flag
    far = [k for k in ok.index if k not in (r.label_a, r.label_b, r.label_c, r.label_d)
           and k in cells.index]
    assert (cells.ambiguous_vertex <= geometry.ambiguous_vertex).all()
    assert (cells.loc[far].ambiguous_vertex != ok.loc[far].ambiguous_vertex).sum() <= 8
    # the CLI says it in one line and measures
    io.write_labels(tmp_path / "e.tif", edited, vertices=v)
    assert main(["measure", str(tmp_path / "e.tif"), "-o", str(tmp_path / "c.csv")]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(err) == 1 and "e.tif" in err[0] and "contact geometry" in err[0]


def test_vertex_table_checks():
    lab = np.array([[1, 1, 2], [3, 4, 4]])
    with pytest.raises(Exception, match="lack the columns"):
        topology.cell_table(lab, vertices=pd.DataFrame({"label_a": [1]}))
    with pytest.raises(Exception, match="2-D"):
        io.write_labels("unused.tif", np.stack([lab, lab]),
                        vertices=pd.DataFrame(columns=list(C.VERTEX_COLUMNS)))
    _, v = segment.segment(np.zeros((40, 40), np.uint8) + np.eye(40, dtype=np.uint8) * 200,
                           cell_diameter=10, watershed_line=True, return_vertices=True)
    assert list(v.columns) == list(C.VERTEX_COLUMNS) and len(v) == 0


def test_other_contact_bounds_are_not_read_as_stale(tmp_path):
    t, img = _rendered(6, shape=(200, 240))
    lab, v = segment.segment(img, return_vertices=True)
    assert (v.contact == 2).any()
    one = topology.cell_table(lab, vertices=v, ambiguity_contact=1)  # no warning
    assert (one.ambiguous_vertex <= topology.cell_table(lab, ambiguity_contact=1)
            .ambiguous_vertex).all()
    assert (v.contact == 1).any()
    topology.cell_table(lab, vertices=v, min_contact=2)  # contacts of 1 are no pairs there
    # 32-bit labels (OME-TIFF) carry them too
    big = np.where(lab > 0, lab + 70000, 0)
    f = io.write_labels(tmp_path / "big.tif", big,
                        vertices=v.assign(**{c: v[c] + 70000 for c in
                                             (C.LABEL_A, C.LABEL_B, C.LABEL_C, C.LABEL_D)}))
    pd.testing.assert_frame_equal(topology.cell_table(io.read_labels(f),
                                                      vertices=io.read_vertex_decisions(f))
                                  .drop(columns="label"),
                                  topology.cell_table(lab, vertices=v).drop(columns="label"))
