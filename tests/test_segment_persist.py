"""segment_stack's temporal layer: a junction faded for one frame is kept, a membrane seen
for one frame is dropped, a division is left alone (segtopo.segment.persist)."""

import numpy as np
import pytest
from scipy import ndimage as ndi

from segtopo.segment import segment_stack
from segtopo.synthetic import render_membrane, voronoi_tissue


@pytest.fixture(scope="module")
def tissue():
    return voronoi_tissue((150, 190), cell_diameter=22, seed=4, membrane_width=0).labels


def _inner_pair(lab):
    """Two neighbouring cells far from the image edge (labels a, b)."""
    h, w = lab.shape
    c = lab[h // 2, w // 2]
    right = lab[h // 2, w // 2:]
    b = right[right != c][0]
    return int(c), int(b)


def _split(lab, c):
    """Cell ``c`` cut in two along its vertical midline (the right part a new label)."""
    out = lab.copy()
    ys, xs = np.nonzero(lab == c)
    right = xs > np.median(xs)
    out[ys[right], xs[right]] = lab.max() + 1
    return out


def _render(frames):
    return [render_membrane(f, seed=i) for i, f in enumerate(frames)]


def _cells_at(labels, points):
    return [int(labels[p]) for p in points]


def _centres(lab, cells):
    return [tuple(np.round(np.argwhere(lab == c).mean(axis=0)).astype(int)) for c in cells]


def test_a_junction_faded_for_one_frame_is_kept(tissue):
    a, b = _inner_pair(tissue)
    merged = np.where(tissue == b, a, tissue)  # no membrane between a and b in frame 1
    images = _render([tissue, merged, tissue])
    pa, pb = _centres(tissue, (a, b))
    alone = list(segment_stack(images, temporal=False))
    assert len(set(_cells_at(alone[1], (pa, pb)))) == 1  # frame by frame: one cell
    mended = list(segment_stack(images))
    ca, cb = _cells_at(mended[1], (pa, pb))
    assert ca != cb and ca > 0 and cb > 0
    # the two parts are the two cells again
    for c, true in ((ca, a), (cb, b)):
        got, want = mended[1] == c, tissue == true
        assert (got & want).sum() / (got | want).sum() > 0.7


@pytest.mark.parametrize("lines", [False, True])
def test_a_membrane_seen_for_one_frame_is_dropped(tissue, lines):
    a, _ = _inner_pair(tissue)
    cut = _split(tissue, a)
    images = _render([tissue, cut, tissue])
    ys, xs = np.nonzero(tissue == a)
    left = (int(ys.mean()), int(np.percentile(xs, 20)))
    right = (int(ys.mean()), int(np.percentile(xs, 80)))
    alone = list(segment_stack(images, temporal=False, watershed_line=lines))
    assert alone[1][left] != alone[1][right]
    mended = list(segment_stack(images, watershed_line=lines))
    cell = mended[1][left]
    assert mended[1][right] == cell > 0
    if lines:  # the line between the two pieces is gone: one piece, no hole
        assert ndi.label(mended[1] == cell)[1] == 1
        assert not ndi.binary_fill_holes(mended[1] == cell)[mended[1] != cell].any()


def test_a_division_that_stays_divided_is_left_alone(tissue):
    a, _ = _inner_pair(tissue)
    cut = _split(tissue, a)
    images = _render([tissue, cut])
    images.append(images[1])  # the daughters seen apart again (the same picture)
    ys, xs = np.nonzero(tissue == a)
    left = (int(ys.mean()), int(np.percentile(xs, 20)))
    right = (int(ys.mean()), int(np.percentile(xs, 80)))
    mended = list(segment_stack(images))
    alone = list(segment_stack(images, temporal=False))
    assert alone[2][left] != alone[2][right]
    assert mended[1][left] != mended[1][right]
    np.testing.assert_array_equal(mended[1], alone[1])


def test_daughters_of_a_grown_mother_stay_apart_when_their_junction_fades_next(tissue):
    # frames 0-1: a mother twice an ordinary cell (a and b as one); frame 2: the two
    # daughters with their junction drawn; frame 3: the junction faded. The frames around
    # see one cell, the image of frame 2 a junction: the daughters stay two (the one-frame
    # membrane of an ordinary cell is merged, test above)
    a, b = _inner_pair(tissue)
    mother = np.where(tissue == b, a, tissue)
    images = _render([mother, mother, tissue, mother])
    pa, pb = _centres(tissue, (a, b))
    mended = list(segment_stack(images))
    assert len(set(_cells_at(mended[1], (pa, pb)))) == 1
    ca, cb = _cells_at(mended[2], (pa, pb))
    assert ca != cb and ca > 0 and cb > 0


def _boundaries(lab):
    """A ridge map with the membranes of ``lab`` only (1 on its cells' boundaries)."""
    edge = np.zeros(lab.shape, bool)
    edge[:, 1:] |= lab[:, 1:] != lab[:, :-1]
    edge[1:, :] |= lab[1:, :] != lab[:-1, :]
    return edge.astype(np.float32)


@pytest.mark.parametrize("whole", [True, False])
def test_a_daughter_merged_with_a_neighbour_in_her_first_frame_is_split_back(tissue, whole):
    # frame 0: a mother (cells a and c as one); frame 1: her daughters a and c, a merged
    # with her neighbour b and no trace of their junction on the ridge map; frame 2: all
    # apart. The mother lies only half in the merged cell (the frame before does not hold
    # two cells in it) but b, an ordinary cell, lies wholly in it: split along the next
    # frame's cells. Control: no ordinary cell wholly inside (b was one cell with another
    # neighbour d in the frame before): it is left as it is
    from segtopo.segment.persist import _mend

    a, c = _inner_pair(tissue)
    near = np.unique(tissue[ndi.binary_dilation(tissue == a) & (tissue != a) & (tissue != c)])
    area = np.bincount(tissue.ravel())
    b = int(near[np.argmin(area[near])])  # a's smallest other neighbour: an ordinary cell
    assert area[b] < 1.5 * np.median(area[1:])
    mother = np.where(tissue == c, a, tissue)
    merged = np.where(tissue == b, a, tissue)
    before = mother.copy()
    if not whole:  # b one cell with another of its neighbours in the frame before
        d = np.unique(tissue[ndi.binary_dilation(tissue == b)])
        d = int(d[~np.isin(d, [a, b, c])][0])
        before[tissue == d] = b
    lab, merges, splits = _mend(merged, before, tissue, (_boundaries(merged), 2, False))
    pa, pb, pc = _centres(tissue, (a, b, c))
    ca, cb, cc = _cells_at(lab, (pa, pb, pc))
    if not whole:
        assert splits == 0 and ca == cb
        return
    assert splits == 1 and merges == 0
    assert len({ca, cb, cc}) == 3
    for cell, true in ((ca, a), (cb, b)):
        got, want = lab == cell, tissue == true
        assert (got & want).sum() / (got | want).sum() > 0.9
