"""Edge slivers: ``segment(..., edge_slivers=True)``, step 6 of ``segtopo.segment``."""

import numpy as np
import pytest
from scipy import ndimage as ndi

from segtopo import segment as seg
from segtopo import synthetic

FOUR = ndi.generate_binary_structure(2, 1)


def edge_distance(shape):
    h, w = shape
    yy, xx = np.arange(h), np.arange(w)
    return np.minimum(np.minimum(yy, h - 1 - yy)[:, None], np.minimum(xx, w - 1 - xx)[None, :])


@pytest.fixture(scope="module")
def tissues():
    out = []
    for s in range(3):
        t = synthetic.voronoi_tissue((200, 240), cell_diameter=20, seed=s)
        image = synthetic.render_membrane(t.labels, seed=s)
        on = seg.segment(image, cell_diameter=20, edge_slivers=True)
        off = seg.segment(image, cell_diameter=20, edge_slivers=False)
        inner = seg.segment(image, cell_diameter=20)  # default: "interior"
        out.append((t.labels, image, on, off, inner))
    return out


def true_slivers(truth):
    """Cells of the truth cut by the image edge whose part in view is 3-5 px deep."""
    top = int(truth.max())
    edge = np.zeros(top + 1, bool)
    edge[np.concatenate([truth[0], truth[-1], truth[:, 0], truth[:, -1]])] = True
    edge[0] = False
    ids = np.flatnonzero(edge)
    depth = np.asarray(ndi.maximum(edge_distance(truth.shape), truth, ids))
    return ids[(depth >= 2) & (depth <= 4)]


def has_own_cell(truth, labels, i):
    m = truth == i
    v, c = np.unique(labels[m], return_counts=True)
    j = v[np.argmax(c)]
    return bool(j > 0 and c.max() > 0.5 * m.sum() and c.max() > 0.5 * (labels == j).sum())


def test_true_slivers_at_the_image_edge_get_their_own_cells(tissues):
    found = {True: 0, False: 0}
    n = 0
    for truth, _, on, off, _ in tissues:
        for i in true_slivers(truth):
            n += 1
            found[True] += has_own_cell(truth, on, i)
            found[False] += has_own_cell(truth, off, i)
    assert n >= 15  # the case is exercised
    # measured: 17 of 20 with the step, 5 of 20 without
    assert found[True] >= 0.7 * n
    assert found[False] <= 0.4 * n


def test_slivers_made_are_true_cells(tissues):
    made = right = 0
    for truth, _, on, off, _ in tissues:
        for j in range(1, int(on.max()) + 1):
            m = on == j
            v, c = np.unique(off[m], return_counts=True)
            src = v[np.argmax(c)]
            if src == 0 or (off == src).sum() < 1.8 * m.sum():
                continue  # not a piece cut from a bigger cell
            made += 1
            gv, gc = np.unique(truth[m], return_counts=True)
            rv, rc = np.unique(truth[(off == src) & ~m], return_counts=True)
            g = gv[np.argmax(gc)]
            right += bool(g > 0 and gc.max() > 0.5 * m.sum() and g != rv[np.argmax(rc)])
    assert made >= 10
    assert right >= 0.85 * made  # measured 20 of 21


def test_output_contract_with_slivers(tissues):
    for _, _, on, _, _ in tissues:
        assert on.dtype == np.int32
        assert np.array_equal(np.unique(on[on > 0]), np.arange(1, on.max() + 1))
        assert all(ndi.label(on == k, FOUR)[1] == 1 for k in range(1, on.max() + 1))
    _, image, _, _, _ = tissues[0]
    lines = seg.segment(image, cell_diameter=20, watershed_line=True)
    assert all(ndi.label(lines == k, FOUR)[1] == 1 for k in range(1, lines.max() + 1))


def test_no_sliver_where_no_membrane_runs_along_the_edge():
    # a grid of 30-px cells whose first membranes lie 15 px from the edges (deeper than D/4)
    yy, xx = np.mgrid[0:150, 0:180]
    image = (((yy - 15) % 30 < 2) | ((xx - 15) % 30 < 2)).astype(np.uint8) * 200
    image = image + np.random.default_rng(0).integers(0, 30, image.shape).astype(np.uint8)
    off = seg.segment(image, cell_diameter=30, edge_slivers=False)
    for rule in (True, "interior"):
        np.testing.assert_array_equal(seg.segment(image, cell_diameter=30, edge_slivers=rule),
                                      off)


def test_no_slivers_with_user_seeds_or_in_corrected_cells(tissues):
    truth, image, on, off, _ = tissues[0]
    assert on.max() > off.max()  # this image has slivers
    seeds = ndi.label(ndi.binary_erosion(off > 0, iterations=3))[0]
    a = seg.segment(image, cell_diameter=20, seeds=seeds, edge_slivers=True)
    b = seg.segment(image, cell_diameter=20, seeds=seeds, edge_slivers=False)
    np.testing.assert_array_equal(a, b)
    # a seed mark (correction 3) on every cell that has a sliver cut from it: those stay whole
    corr = np.zeros(image.shape, np.uint8)
    parents = []
    for j in range(int(off.max()) + 1, int(on.max()) + 1):
        v, c = np.unique(off[on == j], return_counts=True)
        parents.append(int(v[np.argmax(c)]))
    for p in set(parents) - {0}:
        ys, xs = np.nonzero(ndi.binary_erosion(off == p, iterations=3))
        if len(ys):
            corr[ys[len(ys) // 2], xs[len(xs) // 2]] = seg.SEED
    assert corr.any()
    fixed_on = seg.segment(image, cell_diameter=20, correction=corr, edge_slivers=True)
    fixed_off = seg.segment(image, cell_diameter=20, correction=corr, edge_slivers=False)
    for y, x in zip(*np.nonzero(corr), strict=True):
        np.testing.assert_array_equal(fixed_on == fixed_on[y, x], fixed_off == fixed_off[y, x])
    assert fixed_on.max() > fixed_off.max()  # slivers are still made elsewhere


def _cells_by_pixels(lab):
    """{frozenset of flat pixel indices: label} of every cell."""
    order = np.argsort(lab, axis=None, kind="stable")
    cuts = np.cumsum(np.bincount(lab.ravel()))[:-1]
    return {frozenset(p.tolist()): k for k, p in enumerate(np.split(order, cuts)) if k}


def test_default_keeps_the_slivers_an_interior_cell_needs(tissues):
    from segtopo import topology

    kept = dropped = 0
    for _, _, on, off, inner in tissues:
        in_on, in_inner = _cells_by_pixels(on), _cells_by_pixels(inner)
        rim = np.bincount(np.concatenate([on[0], on[-1], on[:, 0], on[:, -1]]),
                          minlength=int(on.max()) + 1)
        pairs = topology.neighbor_pairs(on)
        nb = {}
        for a, b in zip(pairs.label_a, pairs.label_b, strict=True):
            nb.setdefault(a, set()).add(b)
            nb.setdefault(b, set()).add(a)
        slivers = [k for p, k in in_on.items() if p not in _cells_by_pixels(off)
                   and rim[k] > 0 and len(p) < 0.2 * np.median(np.bincount(on.ravel())[1:])]
        for k in slivers:
            needed = any(rim[j] <= 20 / 3 for j in nb.get(k, ()))
            pix = next(p for p, j in in_on.items() if j == k)
            assert (pix in in_inner) == needed
            kept += needed
            dropped += not needed
        # no cell meeting the image edge along <= D / 3 px changes its neighbour count
        t_on = topology.cell_table(on).set_index("label")
        t_in = topology.cell_table(inner).set_index("label")
        for p, k in in_on.items():
            if rim[k] <= 20 / 3 and p in in_inner:
                assert t_on.n_neighbors[k] == t_in.n_neighbors[in_inner[p]]
    assert kept >= 3 and dropped >= 3  # both cases are exercised


def test_stacks_keep_every_sliver(tissues):
    _, image, _, _, _ = tissues[0]
    (lab,) = seg.segment_stack([image], cell_diameter=20, temporal=False)
    np.testing.assert_array_equal(lab, seg.segment(image, cell_diameter=20, edge_slivers=True,
                                                   merge_shape=False, puncta=False))
    (lab,) = seg.segment_stack([image], cell_diameter=20, temporal=False, edge_slivers=None)
    np.testing.assert_array_equal(lab, seg.segment(image, cell_diameter=20, edge_slivers=True,
                                                   merge_shape=False, puncta=False))


def test_bad_edge_slivers_value():
    from segtopo._validate import InputError

    with pytest.raises(InputError, match="edge_slivers must be True, False or 'interior'"):
        seg.segment(np.eye(40), cell_diameter=10, edge_slivers="some")
