"""Vertex model: T1, division, vertex merge and T2, each checked against the invariants."""

import numpy as np
import pytest

from segtopo.vertex import Mesh, hexagonal_sheet
from segtopo.vertex.mesh import OUTSIDE, topology_problems
from segtopo.vertex.topology_ops import divide, merge_vertex, remove_triangle, t1


def _counts(m):
    return len(np.unique(m.srce)), len(m.srce) // 2, m.n_cells


def _inner_edge(m):
    """An edge between two interior cells whose four cells are all interior hexagons."""
    twin = m.twin
    border = m.is_border()
    for h in np.flatnonzero((m.face >= 0) & (m.face[twin] >= 0)):
        ends = (m.srce == m.srce[h]) | (m.srce == m.trgt[h])
        cells = np.unique(m.face[ends])
        if np.all(cells >= 0) and not border[cells].any():
            return int(h)
    raise AssertionError("no interior edge")


def test_t1_swaps_neighbours_and_keeps_the_invariants():
    m = hexagonal_sheet(40)
    h = _inner_edge(m)
    sides, nn, counts = m.n_sides(), m.n_neighbors(), _counts(m)
    p, q, r, s = t1(m, h, new_length=0.1)
    assert topology_problems(m) == []
    assert _counts(m) == counts  # V, E, F unchanged
    new_sides = m.n_sides()
    assert new_sides[p] == sides[p] - 1 and new_sides[q] == sides[q] - 1
    assert new_sides[r] == sides[r] + 1 and new_sides[s] == sides[s] + 1
    assert new_sides.sum() == sides.sum()  # T1 keeps the total number of sides
    pairs = {tuple(x) for x in m.neighbor_pairs().tolist()}
    assert (min(p, q), max(p, q)) not in pairs and (min(r, s), max(r, s)) in pairs
    assert m.n_neighbors().sum() == nn.sum()


def test_t1_on_the_new_edge_restores_the_old_neighbours():
    m = hexagonal_sheet(40)
    pairs0 = {tuple(x) for x in m.neighbor_pairs().tolist()}
    h = _inner_edge(m)
    p, q, r, s = t1(m, h, new_length=0.1)
    h2 = int(np.flatnonzero((m.face == r) & (m.face[m.twin] == s))[0])
    assert t1(m, h2, new_length=0.1) is not None
    assert {tuple(x) for x in m.neighbor_pairs().tolist()} == pairs0
    assert topology_problems(m) == []


def test_t1_on_a_boundary_edge_moves_a_cell_off_the_boundary():
    m = hexagonal_sheet(40)
    deg = m.vertex_degree()
    out = np.flatnonzero((m.face == OUTSIDE) & (deg[m.srce] == 3) & (deg[m.trgt] == 3))
    done = None
    for h in out:
        trial = m.copy()
        done = t1(trial, int(h), new_length=0.1)
        if done is not None:
            break
    assert done is not None and done[0] == OUTSIDE
    assert topology_problems(trial) == []
    assert _counts(trial) == _counts(m)


def test_refused_t1_leaves_the_sheet_unchanged():
    m = hexagonal_sheet(40)
    deg = m.vertex_degree()
    h = int(np.flatnonzero((deg[m.srce] == 2) | (deg[m.trgt] == 2))[0])
    before = m.copy()
    assert t1(m, h, new_length=0.1) is None  # a two-fold vertex: no T1
    h = _inner_edge(m)
    assert t1(m, h, new_length=0.1, min_sides=6) is None  # hexagons may not lose a side
    for k in ("pos", "srce", "trgt", "face"):
        assert np.array_equal(getattr(m, k), getattr(before, k))


def test_division_adds_a_cell_and_one_side_to_the_two_cut_neighbours():
    m = hexagonal_sheet(40)
    cell = int(np.flatnonzero(~m.is_border())[0])
    sides, area, counts = m.n_sides(), m.areas(), _counts(m)
    new = divide(m, cell, [0.0, 1.0])
    assert new == counts[2]
    assert topology_problems(m) == []
    v, e, f = _counts(m)
    assert (v, e, f) == (counts[0] + 2, counts[1] + 3, counts[2] + 1)
    new_sides = m.n_sides()
    assert new_sides[cell] + new_sides[new] == sides[cell] + 4
    grown = np.flatnonzero(new_sides[: len(sides)] - sides == 1)
    assert len(grown) == 2
    assert m.areas()[[cell, new]].sum() == pytest.approx(area[cell])
    assert m.areas()[cell] == pytest.approx(m.areas()[new], rel=0.05)  # through the centroid


def test_division_never_makes_triangles():
    # a near-triangular quadrilateral: some cuts through its centroid would cut off a corner
    verts = [[0.0, 0.0], [0.0, 2.0], [0.1, 2.0], [2.0, 0.0]]
    refused = 0
    for ang in np.linspace(0, np.pi, 36, endpoint=False):
        m = Mesh.from_polygons(verts, [[0, 1, 2, 3]])
        new = divide(m, 0, [np.sin(ang), np.cos(ang)])
        if new is None:
            refused += 1
            assert m.n_cells == 1 and topology_problems(m) == []
        else:
            assert topology_problems(m) == []
            assert np.all(m.n_sides() >= 4)
    assert 0 < refused < 36


def test_merge_removes_a_two_fold_boundary_vertex():
    m = hexagonal_sheet(10)
    deg = m.vertex_degree()
    v = int(np.flatnonzero(deg == 2)[0])
    counts = _counts(m)
    assert merge_vertex(m, v)
    assert topology_problems(m) == []
    assert _counts(m) == (counts[0] - 1, counts[1] - 1, counts[2])
    assert not merge_vertex(m, int(np.flatnonzero(m.vertex_degree() == 3)[0]))


def test_t2_collapses_a_small_interior_triangle():
    m = hexagonal_sheet(60)
    # make a triangle: T1 on an edge of a cell until it has three sides
    cell = int(np.flatnonzero(~m.is_border())[10])
    while m.n_sides()[cell] > 3:
        for h in np.flatnonzero(m.face == cell):
            if t1(m, int(h), new_length=0.05) is not None:
                break
        else:
            pytest.fail("could not shrink the cell")
    assert topology_problems(m) == []
    counts = _counts(m)
    track = m.track_id[cell]
    assert remove_triangle(m, cell)
    assert topology_problems(m) == []
    assert _counts(m) == (counts[0] - 2, counts[1] - 3, counts[2] - 1)
    assert track not in m.track_id
