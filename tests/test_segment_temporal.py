"""segment_stack(temporal=True): daughters of rounded cells merged with a neighbour."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from segtopo import segment as S
from segtopo._validate import InputError
from segtopo.segment import segment, segment_stack
from segtopo.synthetic import proliferating_timelapse, render_membrane
from segtopo.track import track

SHAPE = (150, 190)
SPACING = 20.0  # lattice spacing: cells of about 350 px


def _lattice(hole: float, seed: int = 0):
    """Voronoi cells of a jittered hexagonal lattice; the points within ``hole`` of the
    one nearest the centre are removed, so that the centre cell is large and round
    (``hole=0``: an ordinary cell). Returns (labels, (cy, cx) of the centre point)."""
    rng = np.random.default_rng(seed)
    h, w = SHAPE
    rows = np.arange(-SPACING, h + SPACING, SPACING * np.sqrt(3) / 2)
    pts = np.array([(y, x + (SPACING / 2 if i % 2 else 0.0)) for i, y in enumerate(rows)
                    for x in np.arange(-SPACING, w + SPACING, SPACING)])
    pts = pts + rng.normal(0, 1.0, pts.shape)
    centre = pts[np.argmin(np.hypot(*(pts - [h / 2, w / 2]).T))]
    d = np.hypot(*(pts - centre).T)
    pts = pts[(d == 0) | (d > hole)]
    yy, xx = np.mgrid[:h, :w]
    _, near = cKDTree(pts).query(np.c_[yy.ravel(), xx.ravel()])
    lab = np.unique(near, return_inverse=True)[1].reshape(h, w) + 1
    return lab.astype(np.int32), (int(round(centre[0])), int(round(centre[1])))


def _frames(hole=30.0, cut=4, mother=None, grows=True):
    """Label frames of a division. Frame 0: ordinary cells (``grows``; else already frame
    1). Frame 1: the centre cell rounded up (large and round: the lattice points within
    ``hole`` of it removed; or ``mother``, the cells at these lattice steps along its row
    drawn as one cell). Frame 2: it divides across y = cy - cut and its upper daughter
    carries the label of the neighbour above (no membrane between them). Returns the
    three frames, the upper-daughter mask, the neighbour mask and the mother mask."""
    f0, _ = _lattice(0.0)
    f1, (cy, cx) = _lattice(hole)
    m = f1 == f1[cy, cx]
    if mother is not None:
        m = np.isin(f1, [f1[cy, cx + k * int(SPACING)] for k in mother])
        f1[m] = f1[cy, cx]
    yy = np.mgrid[: SHAPE[0], : SHAPE[1]][0]
    nb = f1[yy[m].min() - 6, cx]  # the neighbour above the mother
    f2 = f1.copy()
    up = m & (yy < cy - cut)
    f2[up] = nb
    return [f0 if grows else f1, f1, f2], up, f1 == nb, m


def _movie(**kw):
    """The frames of :func:`_frames` rendered as noisy membrane images (first item)."""
    frames, up, nb, m = _frames(**kw)
    return [render_membrane(f, seed=i + 1) for i, f in enumerate(frames)], up, nb, m


def _given_labels(monkeypatch, frames):
    """Make segment_stack's per-frame segmentation return ``frames`` (to test the
    temporal step on known labels); the ridge map still comes from the image."""
    it = iter(frames)
    real = S._segment_image

    def given(image, **kw):
        _, ridge = real(image, **kw)
        return next(it).copy(), ridge

    monkeypatch.setattr(S, "_segment_image", given)


def _same_cell(lab, a, b):
    """Whether the masks ``a`` and ``b`` lie mostly in one cell of ``lab``."""
    return np.bincount(lab[a]).argmax() == np.bincount(lab[b]).argmax()


def _unchanged(out, plain):
    return all(np.array_equal(a, b) for a, b in zip(out, plain, strict=True))


def test_daughter_merged_with_neighbour_after_rounding_is_split_back():
    images, up, nb, mother = _movie()
    plain = list(segment_stack(images, cell_diameter=20, temporal=False))
    assert _same_cell(plain[2], up, nb)  # the single-frame segmentation merges them
    ys, xs = np.nonzero(mother)

    def found(frames):
        d = track(frames).divisions
        return int(((d["frame"] == 2) & (np.hypot(d["y"] - ys.mean(), d["x"] - xs.mean()) < 5))
                   .sum())

    assert found(plain) == 0
    out = list(segment_stack(images, cell_diameter=20))
    assert _unchanged(out[:2], plain[:2])
    assert np.array_equal(out[1], segment(images[1], cell_diameter=20, puncta=False))
    assert not _same_cell(out[2], up, nb)
    daughter = np.bincount(out[2][up]).argmax()
    assert daughter == out[2].max()  # a new cell, numbered after the others
    changed = out[2] != plain[2]  # only the merged cell changed
    assert np.isin(plain[2][changed], [np.bincount(plain[2][up]).argmax()]).all()
    assert found(out) == 1


def test_merge_without_rounding_is_left_alone():
    # an ordinary cell divides and its daughter merges with the neighbour: no mitotic
    # rounding was seen, so nothing marks it as a division
    images, up, nb, _ = _movie(hole=0.0, cut=2)
    plain = list(segment_stack(images, cell_diameter=20, temporal=False))
    assert _same_cell(plain[2], up, nb)
    assert _unchanged(list(segment_stack(images, cell_diameter=20)), plain)


@pytest.mark.parametrize("mother, split", [(None, True), ([-1, 0, 1], False)])
def test_enlarged_elongated_cell_is_not_taken_for_a_rounded_one(monkeypatch, mother, split):
    # three ordinary cells in a row read as one (an under-segmentation): as large as the
    # rounded mother (control, split) but far from round, so no division is expected
    frames, up, nb, m = _frames(hole=30.0 if mother is None else 0.0, cut=2, mother=mother)
    assert m.sum() >= 2.5 * np.median(np.bincount(frames[1].ravel())[1:])
    images = [render_membrane(f, seed=i) for i, f in enumerate(frames)]
    _given_labels(monkeypatch, frames)
    out = list(segment_stack(images, cell_diameter=20))
    assert _unchanged(out[:1], frames[:1])
    # frame 1 as given, or its merge of three cells split back into frame 0's cells (the
    # frames-around step: frame 0 and frame 2 show them apart)
    changed = np.unique(out[1][out[1] != frames[1]])
    for c in changed[changed > 0].tolist():
        cell = out[1] == c
        best = np.bincount(frames[0][cell]).argmax()
        assert (cell & (frames[0] == best)).sum() / (cell | (frames[0] == best)).sum() > 0.7
    assert _same_cell(out[2], up, nb) != split
    if not split:
        assert np.array_equal(out[2], frames[2])


@pytest.mark.parametrize("grows, split", [(True, True), (False, False)])
def test_cell_that_was_always_large_is_not_in_mitosis(monkeypatch, grows, split):
    # rounding is a change: a cell as large and round in the frame before is not rounding
    frames, up, nb, _ = _frames(grows=grows)
    images = [render_membrane(f, seed=i) for i, f in enumerate(frames)]
    _given_labels(monkeypatch, frames)
    out = list(segment_stack(images, cell_diameter=20))
    assert _same_cell(out[2], up, nb) != split


@pytest.mark.parametrize("cut, split", [(4, True), (-30, False)])
def test_whole_mother_inside_a_neighbour_is_not_split(monkeypatch, cut, split):
    # the piece of the rounded cell inside the neighbour must be daughter-sized (0.3-0.7
    # of it): a daughter is (control, split), the whole cell is not
    frames, up, nb, m = _frames(cut=cut)
    images = [render_membrane(f, seed=i) for i, f in enumerate(frames)]
    _given_labels(monkeypatch, frames)
    out = list(segment_stack(images, cell_diameter=20))
    assert _same_cell(out[2], up, nb) != split
    if not split:
        assert np.array_equal(out[2], frames[2])


def test_frames_with_a_correction_are_not_split():
    images, up, nb, _ = _movie()
    corr = np.zeros(SHAPE, np.uint8)
    corr[140:143, 5:8] = 3  # a seed in a corner cell: the frame is hand-corrected
    none = np.zeros_like(corr)
    out = list(segment_stack(images, cell_diameter=20, correction=[none, none, corr]))
    assert _same_cell(out[2], up, nb)


def test_split_keeps_the_membrane_line_layout():
    images, up, nb, _ = _movie()
    lab = list(segment_stack(images, cell_diameter=20, watershed_line=True))[2]
    a, b = np.bincount(lab[up]).argmax(), np.bincount(lab[nb]).argmax()
    assert a != b
    touch = ((lab[:, :-1] == a) & (lab[:, 1:] == b)) | ((lab[:, :-1] == b) & (lab[:, 1:] == a))
    touch_v = ((lab[:-1] == a) & (lab[1:] == b)) | ((lab[:-1] == b) & (lab[1:] == a))
    assert not touch.any() and not touch_v.any()  # separated by a line of 0
    assert (lab == 0).any()


def _matched(seg, truth):
    """Cells of ``seg`` matching a true cell with IoU > 0.5 (one-to-one by construction)."""
    top = int(truth.max()) + 1
    both = (seg > 0) & (truth > 0)
    pairs, n = np.unique(seg[both].astype(np.int64) * top + truth[both], return_counts=True)
    a_seg = np.bincount(seg.ravel())
    a_true = np.bincount(truth.ravel())
    s, t = pairs // top, pairs % top
    return int((n / (a_seg[s] + a_true[t] - n) > 0.5).sum())


def test_synthetic_movie_with_flicker_is_mended_not_damaged():
    # without rounding the mitosis step finds nothing; the frames around mend the frames
    # where a junction faded
    m = proliferating_timelapse((150, 190), n_frames=5, seed=4, sigma_A=0.01,
                                junction_gain=(0.4, 1.0), junction_fade=0.1)
    out = list(segment_stack(m.images))
    alone = list(segment_stack(m.images, temporal=False))
    got = sum(_matched(s, t) for s, t in zip(out, m.labels, strict=True))
    base = sum(_matched(s, t) for s, t in zip(alone, m.labels, strict=True))
    assert got > base
    assert _unchanged(out[-1:], alone[-1:])  # the last frame has no next one


def test_inputs_are_not_modified():
    images, *_ = _movie()
    before = [im.copy() for im in images]
    list(segment_stack(images, cell_diameter=20))
    assert _unchanged(images, before)


def test_temporal_must_be_a_boolean():
    with pytest.raises(InputError, match="temporal must be True or False, got 'yes'"):
        list(segment_stack([np.zeros((20, 20))], temporal="yes"))


def test_pipeline_segments_a_time_lapse_as_one(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    from segtopo.pipeline.plan import Stack
    from segtopo.pipeline.stage_segment import _run_segment

    images, up, nb, _ = _movie()
    path = tmp_path / "movie.tif"
    tifffile.imwrite(path, np.stack(images), photometric="minisblack")
    stack = Stack(name="movie", kind="raw", sources=(str(path),), n_frames=3,
                  shape=SHAPE, axes="TYX")
    assert _run_segment(stack, tmp_path, {"cell_diameter": 20}) == ["labels.tif"]
    lab = tifffile.imread(tmp_path / "labels.tif")
    assert lab.shape == (3, *SHAPE)
    assert not _same_cell(lab[2], up, nb)
    plain = list(segment_stack(images, cell_diameter=20, temporal=False))
    assert _same_cell(plain[2], up, nb)


def _grid_with_a_missing_wall(shift=(0, 0)):
    yy, xx = np.mgrid[0:150, 0:180]
    yy, xx = yy - shift[0], xx - shift[1]
    wall = ((yy % 30 < 2) | (xx % 30 < 2))
    gap = (xx % 30 < 2) & (xx // 30 == 3) & (yy // 30 == 2)  # the wall between two cells
    return (wall & ~gap).astype(np.uint8) * 200, gap


def test_a_correction_of_one_frame_is_carried_to_the_next_frames():
    frames, gaps = zip(*[_grid_with_a_missing_wall((2 * t, 3 * t)) for t in range(3)], strict=True)
    corr = np.zeros((3, 150, 180), np.uint8)
    corr[0][gaps[0]] = 1  # paint the missing membrane in frame 0 only
    carried = list(segment_stack(np.stack(frames), cell_diameter=30, correction=corr))
    plain = list(segment_stack(np.stack(frames), cell_diameter=30, correction=corr,
                               carry_correction=False))
    for t in range(3):
        y, x = np.argwhere(gaps[t])[len(np.argwhere(gaps[t])) // 2]
        left, right = carried[t][y, x - 6], carried[t][y, x + 6]
        assert left != right and left > 0 and right > 0, t
        if t:  # without carrying, frames 1 and 2 keep the two cells merged
            assert plain[t][y, x - 6] == plain[t][y, x + 6]
    with pytest.raises(InputError, match="carry_correction must be True or False"):
        next(segment_stack(np.stack(frames), carry_correction="yes"))
