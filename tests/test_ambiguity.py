"""Ambiguous four-cell vertices: the cell-table flags and the CEDH ambiguity band."""

import numpy as np
import pandas as pd
import pytest

from segtopo import stats, synthetic, topology


def table(lab, **kw):
    return topology.cell_table(np.array(lab), **kw).set_index("label")


def test_one_pixel_contact_at_a_four_cell_vertex_is_ambiguous():
    # 1 and 4 touch by two pixel contacts where 2 and 3 touch both: the other resolution
    # separates 1 and 4 and joins 2 and 3
    t = table([[1, 1, 1, 2, 2],
               [1, 1, 1, 2, 2],
               [3, 3, 1, 4, 4],
               [3, 3, 4, 4, 4]])
    assert t.ambiguous_vertex.all()
    assert t.n_neighbors.to_dict() == {1: 3, 2: 2, 3: 2, 4: 3}
    assert t.n_neighbors_alt.to_dict() == {1: 2, 2: 3, 3: 3, 4: 2}


def test_four_fold_vertex_lets_either_diagonal_pair_join():
    direct = table([[1, 1, 2, 2], [1, 1, 2, 2], [3, 3, 4, 4], [3, 3, 4, 4]])
    lines = table([[1, 1, 0, 2, 2], [1, 1, 0, 2, 2], [0, 0, 0, 0, 0],
                   [3, 3, 0, 4, 4], [3, 3, 0, 4, 4]])
    for t in (direct, lines):
        assert t.ambiguous_vertex.all()
        assert (t.n_neighbors == 2).all() and (t.n_neighbors_alt == 3).all()


def test_long_contacts_and_three_cell_vertices_are_not_ambiguous():
    t = table([[1, 1, 1, 2, 2, 2],
               [1, 1, 1, 2, 2, 2],
               [1, 1, 1, 2, 2, 2],
               [3, 3, 3, 3, 3, 3]])
    assert not t.ambiguous_vertex.any()
    assert (t.n_neighbors_alt == t.n_neighbors).all()
    for membrane in (True, False):
        hexes = synthetic.hexagonal_tissue((120, 150), cell_diameter=20, membrane=membrane)
        assert not topology.cell_table(hexes.labels).ambiguous_vertex.any()


def test_contact_length_bound_and_switch_off():
    lab = [[1, 1, 1, 2, 2], [1, 1, 1, 2, 2], [3, 3, 1, 4, 4], [3, 3, 4, 4, 4]]
    assert not table(lab, ambiguity_contact=1).ambiguous_vertex.any()  # 1-4 touch by 2
    off = table(lab, ambiguity_contact=0)
    assert not off.ambiguous_vertex.any() and (off.n_neighbors_alt == off.n_neighbors).all()


def test_background_label_is_never_part_of_a_vertex():
    t = table([[1, 1, 9, 9], [1, 1, 9, 9], [3, 3, 4, 4], [3, 3, 4, 4]], background=9)
    assert not t.ambiguous_vertex.any()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_flags_catch_every_wrong_class_and_spare_clean_geometry(seed):
    """On exact Voronoi labels (cells touching directly), every interior cell whose count
    differs from its true class is flagged, and no cell further than 3 px from a short
    true edge is."""
    t = synthetic.voronoi_tissue((300, 360), cell_diameter=20, seed=seed, membrane_width=0)
    cells = topology.cell_table(t.labels).set_index("label")
    truth = t.truth[~t.truth.is_border].set_index("label")
    nb = {}
    for a, b in zip(t.pairs.label_a, t.pairs.label_b, strict=True):
        nb.setdefault(a, set()).add(b)
        nb.setdefault(b, set()).add(a)
    near = set()
    for a, b, length in zip(t.pairs.label_a, t.pairs.label_b, t.pairs.length, strict=True):
        if length < 3:
            near |= {a, b} | (nb[a] & nb[b])
    c = cells.loc[truth.index]
    wrong = c.n_neighbors.to_numpy() != truth.n_neighbors.to_numpy()
    flagged = c.ambiguous_vertex.to_numpy()
    far = ~np.isin(truth.index, list(near))
    assert wrong.sum() >= 5 and flagged[wrong].all()
    assert far.sum() >= 50 and flagged[far].sum() <= 1
    # the other resolution fixes more than a third of the wrong ones
    alt, true_n = c.n_neighbors_alt.to_numpy()[wrong], truth.n_neighbors.to_numpy()[wrong]
    assert (alt == true_n).mean() > 1 / 3


def test_flags_do_not_depend_on_label_values_or_rotation():
    t = synthetic.voronoi_tissue((200, 240), cell_diameter=16, seed=4, membrane_width=0)
    lab = t.labels
    rng = np.random.default_rng(0)
    perm = np.concatenate([[0], rng.permutation(np.arange(1, lab.max() + 1)) * 5 + 2])
    a = topology.cell_table(lab).set_index("label")
    b = topology.cell_table(perm[lab]).set_index("label").loc[perm[a.index]]
    r = topology.cell_table(np.rot90(lab)).set_index("label").loc[a.index]
    for other in (b, r):
        np.testing.assert_array_equal(a.ambiguous_vertex, other.ambiguous_vertex)
        np.testing.assert_array_equal(a.n_neighbors_alt, other.n_neighbors_alt)
    big = topology.cell_table(lab.astype(np.uint64) * np.uint64(2**40))
    np.testing.assert_array_equal(a.n_neighbors_alt.sort_index(), big.n_neighbors_alt)


def test_cedh_band_spans_the_resolutions_and_contains_the_fraction():
    t = synthetic.voronoi_tissue((300, 360), cell_diameter=20, seed=1, membrane_width=0)
    cells = topology.cell_table(t.labels)
    table = stats.cedh(pd.concat([cells, cells.assign(frame=1)]))
    assert (table.amb_low <= table.fraction + 1e-12).all()
    assert (table.fraction <= table.amb_high + 1e-12).all()
    pooled = table[table.frame == -1].set_index("n_neighbors")
    interior = cells[~cells.is_border]
    lo = np.minimum(interior.n_neighbors, interior.n_neighbors_alt)
    hi = np.maximum(interior.n_neighbors, interior.n_neighbors_alt)
    assert pooled.amb_low[6] == pytest.approx(((lo == 6) & (hi == 6)).mean())
    assert pooled.amb_high[6] == pytest.approx(((lo <= 6) & (hi >= 6)).mean())
    assert (pooled.amb_high - pooled.amb_low).max() > 0.05
    # the other resolution alone gives a CEDH inside the band
    alt = stats.cedh(cells.assign(n_neighbors=cells.n_neighbors_alt))
    alt = alt[alt.frame == -1].set_index("n_neighbors").fraction.reindex(pooled.index,
                                                                         fill_value=0)
    assert ((pooled.amb_low <= alt + 1e-12) & (alt <= pooled.amb_high + 1e-12)).all()


def test_cedh_band_is_unknown_without_the_alternative_counts():
    cells = pd.DataFrame({"n_neighbors": [5, 6, 6, 7], "is_border": False})
    t = stats.cedh(cells)
    assert t.amb_low.isna().all() and t.amb_high.isna().all()
