"""Vertex model: data model, invariants, energy/forces, time step, rasterisation."""

import numpy as np
import pytest

from segtopo._validate import InputError
from segtopo.vertex import Mesh, VertexParams, energy, forces, hexagonal_sheet, single_cell
from segtopo.vertex.dynamics import check_dt, euler_step, max_stable_dt
from segtopo.vertex.mesh import self_intersecting, topology_problems
from segtopo.vertex.tables import cell_table, rasterise


def _perturbed(seed=0, n=40):
    rng = np.random.default_rng(seed)
    m = hexagonal_sheet(n)
    m.pos += rng.normal(0, 0.04, m.pos.shape)
    m.noise = np.where(m.face >= 0, rng.normal(0, 0.1, len(m.face)), 0.0)
    m.target_area = m.target_area * rng.uniform(0.8, 1.6, m.n_cells)
    return m


def test_hexagonal_sheet_is_a_valid_disc_of_hexagons():
    m = hexagonal_sheet(100)
    assert m.n_cells >= 100
    assert topology_problems(m) == []
    assert np.allclose(m.areas(), 1.0, atol=1e-5)
    assert np.all(m.n_sides() == 6)
    interior = ~m.is_border()
    assert interior.sum() > 40 and np.all(m.n_neighbors()[interior] == 6)
    n_v = len(np.unique(m.srce))
    assert n_v - len(m.srce) // 2 + m.n_cells == 1  # Euler characteristic of a disc


def test_clockwise_polygons_are_reoriented():
    verts = [[0, 0], [0, 1], [1, 1], [1, 0]]  # (y, x): clockwise in x-right, y-up
    m = Mesh.from_polygons(verts, [[0, 1, 2, 3]])
    assert m.areas()[0] == pytest.approx(1.0)


@pytest.mark.parametrize(
    "verts, cells, match",
    [
        # an edge (0, 1) shared by three cells
        ([[0, 0], [0, 1], [1, 0.5], [-1, 0.5], [0.5, 2]], [[0, 1, 2], [1, 0, 3], [0, 1, 4]],
         "broken topology"),
        # two cells meeting at one vertex only: the boundary passes twice through it
        ([[0, 0], [0, 1], [1, 0], [0, -1], [-1, 0]], [[0, 1, 2], [0, 3, 4]], "pinched"),
        # two separate cells: not one disc
        ([[0, 0], [0, 1], [1, 0], [5, 5], [5, 6], [6, 5]], [[0, 1, 2], [3, 4, 5]],
         "boundary is not a single closed polygon"),
        # a bow-tie
        ([[0, 0], [2, 2], [2, 0], [0, 1]], [[0, 1, 2, 3]], "self-intersecting"),
        ([[0, 0], [0, 1], [1, 0]], [[0, 1, 7]], "valid indices"),
        ([[0, 0], [0, 1], [1, 0]], [[0, 1]], ">= 3"),
        ([[0, 0], [0, np.nan], [1, 0]], [[0, 1, 2]], "finite"),
    ],
)
def test_broken_starting_tissue_is_refused(verts, cells, match):
    with pytest.raises(InputError, match=match):
        Mesh.from_polygons(verts, cells)


def test_forces_are_minus_the_energy_gradient():
    m = _perturbed()
    p = VertexParams(line_tension=0.1, contractility=0.05, boundary_tension=0.3)
    f = forces(m, p)
    used = np.unique(m.srce)[::7]
    eps = 1e-6
    for v in used:
        for k in range(2):
            hi, lo = m.copy(), m.copy()
            hi.pos[v, k] += eps
            lo.pos[v, k] -= eps
            num = -(energy(hi, p) - energy(lo, p)) / (2 * eps)
            assert f[v, k] == pytest.approx(num, abs=1e-6)


def test_forces_sum_to_zero_and_do_not_modify_the_mesh():
    m = _perturbed(seed=3)
    before = m.pos.copy()
    f = forces(m, VertexParams())
    assert np.allclose(f.sum(axis=0), 0.0, atol=1e-10)  # translation invariance
    assert np.array_equal(m.pos, before)


def test_relaxation_lowers_the_energy_at_the_accepted_time_step():
    m = _perturbed(seed=1)
    m.noise[:] = 0.0
    p = VertexParams()
    dt = max_stable_dt(p, max_area=m.target_area.max(), min_length=0.05)
    energies = []
    for _ in range(200):
        energies.append(energy(m, p))
        euler_step(m, p, dt)
    assert np.all(np.diff(energies) <= 1e-12)
    assert topology_problems(m) == []


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"area_elasticity": 0}, "area_elasticity"),
        ({"area_elasticity": -1}, "area_elasticity"),
        ({"contractility": -0.1}, "contractility"),
        ({"friction": 0}, "friction"),
        ({"line_tension": np.inf}, "line_tension"),
    ],
)
def test_non_positive_moduli_are_refused(kwargs, match):
    with pytest.raises(InputError, match=match):
        VertexParams(**kwargs)


def test_unstable_time_step_is_refused_with_the_limit():
    p = VertexParams()
    limit = max_stable_dt(p, max_area=2.0, min_length=0.05)
    assert check_dt(limit, p, max_area=2.0, min_length=0.05) == limit
    with pytest.raises(InputError, match=r"above the stable time step .*use dt <="):
        check_dt(10 * limit, p, max_area=2.0, min_length=0.05)
    with pytest.raises(InputError, match="dt must be"):
        check_dt(0, p, max_area=2.0, min_length=0.05)
    # stiffer sheets need smaller steps
    assert max_stable_dt(VertexParams(area_elasticity=10), max_area=2, min_length=0.05) < limit


def test_self_intersection_is_detected_per_cell():
    m = single_cell()
    assert self_intersecting(m).size == 0
    v = np.unique(m.srce)
    m.pos[v[0]], m.pos[v[1]] = m.pos[v[1]].copy(), m.pos[v[0]].copy()
    assert list(self_intersecting(m)) == [0]


def test_rasterised_sheet_gives_the_same_cell_table_as_the_image_pipeline():
    topology = pytest.importorskip("segtopo.topology")
    m = _perturbed(seed=2, n=60)
    m.pos[:, 1] *= 1.3  # never square
    ps = 0.05
    origin = m.pos[np.unique(m.srce)].min(axis=0) - 3 * ps
    extent = m.pos[np.unique(m.srce)].max(axis=0) - origin
    shape = tuple(int(s) for s in np.ceil(extent / ps) + 4)
    img = rasterise(m, shape=shape, origin=origin, pixel_size=ps)
    assert img.dtype == np.uint16 and img.shape == shape
    sim = cell_table(m, origin=origin, pixel_size=ps).set_index("label")
    seen = topology.cell_table(img).set_index("label")
    assert set(seen.index) == set(sim.index)
    both = sim.merge(seen, left_index=True, right_index=True, suffixes=("", "_img"))
    assert (both["n_neighbors"] == both["n_neighbors_img"]).all()
    assert (both["is_border"] == both["is_border_img"]).all()
    assert np.allclose(both["area_img"], both["area"], rtol=0.05)
    assert np.allclose(both["y_img"], both["y"], atol=0.5)
    assert np.allclose(both["x_img"], both["x"], atol=0.5)
