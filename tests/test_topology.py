import numpy as np
import pandas as pd
import pytest
from scipy.spatial import cKDTree
from skimage import graph, measure, segmentation
from skimage.morphology import skeletonize

from segtopo import topology
from segtopo._validate import InputError


def voronoi_labels(shape=(150, 190), n=80, seed=0, membrane=False):
    rng = np.random.default_rng(seed)
    pts = rng.uniform((0, 0), shape, size=(n, 2))
    yy, xx = np.indices(shape)
    dist, idx = cKDTree(pts).query(np.c_[yy.ravel(), xx.ravel()], k=2)
    labels = (idx[:, 0] + 1).reshape(shape).astype(np.int32)
    if membrane:  # a thin (1-pixel, 8-connected) membrane line between the cells
        line = skeletonize(segmentation.find_boundaries(labels, mode="thick"))
        labels = np.where(line, 0, labels)
    return labels, pts


def rag_pairs(labels, background=0):
    """Oracle: skimage's RAG (8-connectivity boundary), restricted to 4-adjacent contacts."""
    g = graph.RAG(labels, connectivity=1)
    pairs = {tuple(sorted(e)) for e in g.edges if 0 not in e and background not in e}
    return pairs


def test_direct_contacts_match_skimage_rag():
    labels, _ = voronoi_labels()
    pairs = topology.neighbor_pairs(labels)
    ours = set(zip(pairs.label_a, pairs.label_b, strict=True))
    assert ours == rag_pairs(labels)


def test_contacts_across_a_one_pixel_membrane_line():
    labels, _ = voronoi_labels(membrane=True)
    assert (labels == 0).any()
    touching, _ = voronoi_labels(membrane=False)
    # cells separated by a watershed line are neighbours exactly where they touched before
    a = topology.neighbor_pairs(labels)
    b = topology.neighbor_pairs(touching)
    sa = set(zip(a.label_a, a.label_b, strict=True))
    sb = set(zip(b.label_a, b.label_b, strict=True))
    # only pairs meeting over a very short contact may differ
    short = set()
    for t in (a, b):
        s = t[t.contact <= 3]
        short |= set(zip(s.label_a, s.label_b, strict=True))
    assert (sa ^ sb) <= short
    assert len(sa & sb) > 0.95 * len(sb)


def test_contact_length_counts_pixel_contacts():
    lab = np.array([[1, 1, 0, 2, 2],
                    [1, 1, 0, 2, 2],
                    [1, 1, 0, 2, 2],
                    [3, 3, 3, 3, 3]])
    pairs = topology.neighbor_pairs(lab)
    got = {(a, b): c for a, b, c in pairs.itertuples(index=False)}
    assert got == {(1, 2): 3, (1, 3): 2, (2, 3): 2}


def test_corner_touch_at_a_four_cell_vertex_is_not_a_contact():
    lab = np.array([[1, 1, 2, 2],
                    [1, 1, 2, 2],
                    [3, 3, 4, 4],
                    [3, 3, 4, 4]])
    pairs = topology.neighbor_pairs(lab)
    got = set(zip(pairs.label_a, pairs.label_b, strict=True))
    assert (1, 4) not in got and (2, 3) not in got
    assert got == {(1, 2), (1, 3), (2, 4), (3, 4)}


def test_min_contact_removes_short_contacts():
    lab = np.array([[1, 1, 2, 2],
                    [1, 1, 1, 2],
                    [3, 3, 3, 3]])
    one = topology.cell_table(lab, min_contact=1).set_index("label").n_neighbors
    two = topology.cell_table(lab, min_contact=2).set_index("label").n_neighbors
    assert one[2] == 2 and two[2] == 1


def test_cell_table_matches_regionprops():
    labels, _ = voronoi_labels(seed=3)
    cells = topology.cell_table(labels, pixel_size=0.5)
    props = pd.DataFrame(measure.regionprops_table(labels, properties=("label", "area",
                                                                        "centroid")))
    merged = cells.merge(props, on="label")
    assert len(merged) == len(props) == len(cells)
    np.testing.assert_array_equal(merged.area_x, merged.area_y)
    np.testing.assert_allclose(merged.y, merged["centroid-0"])
    np.testing.assert_allclose(merged.x, merged["centroid-1"])
    np.testing.assert_allclose(cells.area_um2, cells.area * 0.25)
    for lab in cells.label[:10]:
        ref = measure.perimeter_crofton(labels == lab, directions=4)
        assert cells.set_index("label").perimeter[lab] == pytest.approx(ref, rel=1e-9)


def test_border_cells_are_flagged_and_keep_their_place_in_neighbour_counts():
    labels, _ = voronoi_labels(seed=1)
    cells = topology.cell_table(labels).set_index("label")
    edge = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    assert set(cells.index[cells.is_border]) == set(edge)
    pairs = topology.neighbor_pairs(labels)
    deg = pd.concat([pairs.label_a, pairs.label_b]).value_counts()
    np.testing.assert_array_equal(cells.n_neighbors.sort_index(), deg.sort_index())


def test_background_label_and_tissue_mask_make_border_cells():
    labels, _ = voronoi_labels(seed=2)
    inner = topology.cell_table(labels)
    # declare a central cell the outside region: its neighbours become border cells
    centre = labels[75, 95]
    with_bg = topology.cell_table(labels, background=centre).set_index("label")
    assert centre not in with_bg.index
    pairs = topology.neighbor_pairs(labels)
    nb = set(pairs.label_b[pairs.label_a == centre]) | set(pairs.label_a[pairs.label_b == centre])
    assert all(with_bg.is_border[list(nb)])
    mask = np.ones(labels.shape, bool)
    mask[:, 150:] = False
    masked = topology.cell_table(labels, mask=mask)
    assert masked.is_border.sum() > inner.is_border.sum()


def test_thick_empty_region_is_outside_but_membrane_lines_are_not():
    labels, _ = voronoi_labels(membrane=True, seed=4)
    thin = topology.cell_table(labels)
    holed = labels.copy()
    holed[50:90, 60:110] = 0
    thick = topology.cell_table(holed)
    near = set(np.unique(labels[48:92, 58:112])) - {0}
    flagged = set(thick.label[thick.is_border]) - set(thin.label[thin.is_border])
    assert flagged and flagged <= near


def test_results_do_not_depend_on_label_values_or_rotation():
    labels, _ = voronoi_labels(seed=5)
    rng = np.random.default_rng(0)
    perm = np.concatenate([[0], rng.permutation(np.arange(1, labels.max() + 1)) * 7 + 3])
    relabelled = perm[labels]
    a = topology.cell_table(labels).set_index("label")
    b = topology.cell_table(relabelled).set_index("label")
    np.testing.assert_array_equal(a.n_neighbors.to_numpy(), b.n_neighbors[perm[a.index]].to_numpy())
    rot = topology.cell_table(np.rot90(labels)).set_index("label")
    np.testing.assert_array_equal(a.n_neighbors.sort_index(), rot.n_neighbors.sort_index())
    np.testing.assert_array_equal(a.is_border.sort_index(), rot.is_border.sort_index())


def test_huge_label_values_are_handled():
    labels, _ = voronoi_labels(seed=6)
    big = labels.astype(np.uint64) * np.uint64(2**40)
    a = topology.cell_table(labels)
    b = topology.cell_table(big)
    np.testing.assert_array_equal(a.n_neighbors, b.n_neighbors)
    assert b.label.iloc[0] == a.label.iloc[0] * 2**40


def test_input_is_not_modified_and_dtypes_work():
    labels, _ = voronoi_labels(seed=7)
    for dtype in (np.uint8, np.uint16, np.int32, np.int64, np.uint32):
        arr = labels.astype(dtype)
        before = arr.copy()
        cells = topology.cell_table(arr)
        np.testing.assert_array_equal(arr, before)
        assert len(cells) == labels.max()


def test_empty_image_gives_empty_table_with_every_column():
    cells = topology.cell_table(np.zeros((20, 30), np.uint16), pixel_size=1.0)
    assert len(cells) == 0
    for col in ("frame", "label", "y", "x", "area", "perimeter", "n_neighbors", "is_border",
                "area_um2"):
        assert col in cells.columns


def test_stack_function_adds_frames_and_streams():
    labels, _ = voronoi_labels(seed=8)
    frames = (labels for _ in range(3))
    cells = topology.cell_table_stack(frames)
    assert sorted(cells.frame.unique()) == [0, 1, 2]
    assert len(cells) == 3 * labels.max()


def test_neighbor_graph_has_cells_as_nodes_and_contacts_as_edges():
    labels, _ = voronoi_labels(seed=9)
    g = topology.neighbor_graph(labels)
    cells = topology.cell_table(labels).set_index("label")
    assert g.number_of_nodes() == len(cells)
    assert dict(g.degree()) == cells.n_neighbors.to_dict()
    u, v = next(iter(g.edges))
    assert g.edges[u, v]["contact"] >= 1


@pytest.mark.parametrize(
    ("labels", "match"),
    [
        (np.zeros((3, 4, 5, 6), np.int32), "must be 2D"),
        (np.full((10, 10), 1.5), "non-integer dtype float64"),
        (np.full((10, 10), -1), "negative values"),
        (np.ones((10, 10), bool), "boolean mask"),
    ],
)
def test_bad_labels_raise_clear_errors(labels, match):
    with pytest.raises(InputError, match=match):
        topology.cell_table(labels)


def test_float_labels_with_whole_numbers_suggest_conversion():
    with pytest.raises(InputError, match=r"astype\(int\)"):
        topology.neighbor_pairs(np.ones((5, 5)))


def test_mask_of_another_shape_is_an_error():
    with pytest.raises(InputError, match="mask has shape"):
        topology.cell_table(np.ones((5, 5), int), mask=np.ones((4, 5), bool))


@pytest.mark.realdata
def test_peer_tool_counts_are_reproduced_on_wing_disc_labels(shared_data):
    import tifffile

    d = shared_data / "wing_disc_8bit"
    labels = tifffile.imread(d / "test_image-projected-segmented.tif")
    peer = pd.read_csv(d / "test_image-projected-segmented-stats.csv")
    cells = topology.cell_table(labels, background=1).merge(peer[["label", "neighbours"]],
                                                            on="label")
    interior = cells[~cells.is_border]
    assert len(interior) >= 50
    assert (interior.n_neighbors == interior.neighbours).all()
    assert interior.n_neighbors.mean() == pytest.approx(5.93, abs=0.01)
    two = topology.cell_table(labels, background=1, min_contact=2)
    assert two[~two.is_border].n_neighbors.mean() == pytest.approx(5.68, abs=0.01)
