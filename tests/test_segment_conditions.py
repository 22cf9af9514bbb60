"""Defaults that hold across imaging conditions (issue 13): the noise-matched smoothing."""

import numpy as np
import pytest
from scipy import ndimage as ndi
from test_segment import matched

from segtopo import segment as seg
from segtopo import synthetic
from segtopo.segment.frame import _smoothing_rel
from segtopo.segment.watershed import _contrast_to_noise, _membrane_width, _open_lines, _spots


def f1(pred, truth):
    """Cell F1 with one-to-one matches at IoU >= 0.5."""
    tp, n_pred, n_true = matched(pred, truth)
    return 2 * tp / (n_pred + n_true)


def naive(image, diameter):
    from skimage import measure, morphology, segmentation

    s = ndi.gaussian_filter(image.astype(float), max(1.0, 1.5 * diameter / 14))
    markers = measure.label(morphology.h_minima(s, 0.02 * (s.max() - s.min())))
    return segmentation.watershed(s, markers)


def test_contrast_to_noise_rises_with_the_snr_and_sets_the_smoothing():
    t = synthetic.voronoi_tissue((200, 240), cell_diameter=20, seed=2)
    cnr = [_contrast_to_noise(synthetic.render_membrane(t.labels, noise=1 / s, seed=2)
                              .astype(np.float32), 20.0) for s in (3, 8, 16)]
    assert cnr[0] < 7 < cnr[1] < cnr[2]
    assert _smoothing_rel(cnr[0]) == 10.0 and _smoothing_rel(cnr[2]) == 12.0
    assert _smoothing_rel(8.0) == pytest.approx(11.0)


def test_membrane_width_grows_with_the_blur_and_caps_the_smoothing(monkeypatch):
    """PSF sigma 3 px on 20-px cells: the smoothing of noisy images would add to a blur that
    already fills the small cells; capped, the small cells keep their seeds."""
    t = synthetic.voronoi_tissue((240, 280), cell_diameter=20, seed=4)
    widths = [_membrane_width(synthetic.render_membrane(t.labels, blur_sigma=b, seed=4)
                              .astype(np.float32), 20.0) for b in (0.5, 1.0, 2.0, 3.0)]
    assert widths == sorted(widths) and widths[3] - widths[1] > 0.8
    image = synthetic.render_membrane(t.labels, blur_sigma=3.0, seed=4)
    ours = f1(seg.segment(image), t.labels)
    monkeypatch.setattr("segtopo.segment.frame._TOTAL_REL", 1.0)  # no cap
    uncapped = f1(seg.segment(image), t.labels)
    assert ours > uncapped + 0.005, (ours, uncapped)


def test_noisy_8bit_small_cells_beat_the_naive_watershed(monkeypatch):
    """A notum-like image (14-px cells, SNR 3, 8-bit, uneven light; every true cell scored,
    slivers at the edge too): 0.941 observed, 0.912 with the smoothing of clean images,
    0.902 for the naive watershed."""
    t = synthetic.voronoi_tissue((240, 280), cell_diameter=14, seed=5)
    image = synthetic.render_membrane(t.labels, noise=1 / 3, blur_sigma=1.2, illumination=0.5,
                                      dtype=np.uint8, seed=5)
    before = image.copy()
    ours = f1(seg.segment(image), t.labels)
    np.testing.assert_array_equal(image, before)
    assert ours >= 0.93
    assert ours > f1(naive(image, seg.estimate_cell_diameter(image)), t.labels) + 0.02
    # the smoothing rule, measured without the puncta filter (which narrows the gap to
    # 0.964 / 0.963: its linear openings also cut noise blobs down)
    plain = f1(seg.segment(image, puncta=False), t.labels)
    monkeypatch.setattr("segtopo.segment.frame._SMOOTH_REL_NOISY", 12)
    assert plain > f1(seg.segment(image, puncta=False), t.labels) + 0.02


def test_two_cells_make_a_pinched_union_and_two_halves_a_convex_one():
    """The merge step's shape test: the union of two neighbouring hexagons is pinched at
    the two vertices where their membrane ends; the two halves of one hexagon are not."""
    from segtopo.segment.watershed import _convex_unions

    lab = synthetic.hexagonal_tissue((160, 200), cell_diameter=30, membrane=False).labels
    lab = lab.astype(np.int32)
    a = int(lab[80, 100])
    ys, xs = np.nonzero(lab == a)
    b = int(lab[80, xs.max() + 2])  # the neighbour to the right
    assert b not in (0, a)
    halves = lab.copy()
    top = int(lab.max()) + 1
    halves[(lab == a) & (np.indices(lab.shape)[1] > xs.mean())] = top
    got = _convex_unions(halves, np.array([a, a]), np.array([b, top]))
    assert got.tolist() == [False, True]


def test_a_firmer_boundary_merges_only_into_a_union_as_convex_as_one_cell():
    from segtopo.segment.watershed import _convex_unions

    lab = np.zeros((40, 90), np.int32)
    lab[5:35, 5:20], lab[5:35, 20:35] = 1, 2  # a rectangle cut in two halves
    lab[5:20, 45:60], lab[18:33, 58:73] = 3, 4  # two squares meeting at a corner
    pa, pb = np.array([1, 3]), np.array([2, 4])
    assert _convex_unions(lab, pa, pb, strict=True).tolist() == [True, False]


def test_a_dim_stretch_of_membrane_keeps_its_two_cells(monkeypatch):
    """Membranes whose brightness falls to 0.2-0.5 x along stretches of a third of a cell
    (26-px cells, SNR 8, illumination -50 %): the weak-boundary merge used to join the two
    cells of a dim stretch (measured F1 0.827 here, every true cell scored); with the
    convex-union test it keeps them (0.912), while noise splits of one cell still merge
    (family benchmark, README). Measured without the dim-membrane adaptation (the test
    below), which keeps more of them either way (0.942 here)."""
    from segtopo.segment import frame, watershed

    monkeypatch.setattr(frame, "_dim_ramp", lambda dim: 1.0)
    t = synthetic.voronoi_tissue((260, 312), cell_diameter=26, seed=1)
    image = synthetic.render_membrane(t.labels, noise=1 / 8, illumination=0.5,
                                      membrane_variation=0.5, seed=1)
    ours = f1(seg.segment(image), t.labels)
    assert ours >= 0.9
    monkeypatch.setattr(watershed, "_CONVEX_UNION", 0.0)  # every weak boundary merges
    monkeypatch.setattr(watershed, "_CONVEX_SLACK", 1.0)
    assert ours > f1(seg.segment(image), t.labels) + 0.05


def test_a_movie_keeps_the_contrast_only_merge_rule():
    """segment_stack merges every weak boundary (merge_shape=False), as before the shape
    test: in a movie the shape test made faint junctions merge in some frames only."""
    t = synthetic.voronoi_tissue((200, 240), cell_diameter=26, seed=1)
    image = synthetic.render_membrane(t.labels, noise=1 / 8, illumination=0.5,
                                      membrane_variation=0.5, seed=1)
    (movie,) = list(seg.segment_stack([image]))  # movies keep every edge sliver too
    np.testing.assert_array_equal(movie, seg.segment(image, merge_shape=False,
                                                     edge_slivers=True, puncta=False))
    assert not np.array_equal(movie, seg.segment(image, edge_slivers=True, puncta=False))
    (shaped,) = list(seg.segment_stack([image], merge_shape=True))
    np.testing.assert_array_equal(shaped, seg.segment(image, edge_slivers=True, puncta=False))


def test_line_openings_remove_blobs_and_keep_lines():
    img = np.zeros((40, 40), np.float32)
    img[10, 5:35] = 1.0  # a membrane: a line 30 px long
    img[25:28, 20:23] = 1.0  # a punctum: 3 x 3 px
    out = _open_lines(img, 7)
    assert np.array_equal(out[10, 7:33], img[10, 7:33])
    assert out[25:28, 20:23].max() == 0.0



def test_spots_are_found_off_the_membrane_network_only():
    """A bright punctum inside a cell is a spot; a bead of the same brightness on a
    membrane and a bright vertex are on the ridge network and are not."""
    yy, xx = np.mgrid[0:120, 0:120]
    img = ((yy % 20 == 0) | (xx % 20 == 0)).astype(np.float32)  # 20-px cells
    img[60, 50] = 3.0  # a bead on a membrane
    img[40, 40] = 3.0  # a bright vertex
    img = ndi.gaussian_filter(img, 1.0)
    img += 0.6 * np.exp(-((yy - 70) ** 2 + (xx - 90) ** 2) / (2 * 1.2**2)).astype(np.float32)
    found = _spots(img, 20.0, 2)
    assert found[70, 90]  # the punctum, 10 px from every membrane
    assert not found[55:66, 45:56].any() and not found[35:46, 35:46].any()


def puncta_image(seed):
    """20-px cells with two bright cytoplasmic puncta per cell (Gaussian spots of sigma
    1.2 px, 1.5 x the membrane contrast, at least 3 px inside a cell): the family
    benchmark's ``puncta`` condition."""
    t = synthetic.voronoi_tissue((240, 280), cell_diameter=20, seed=seed)
    img = synthetic.render_membrane(t.labels, seed=seed).astype(np.float64)
    mem = ndi.binary_dilation(t.labels == 0) | (
        ndi.maximum_filter(t.labels, 3) != ndi.minimum_filter(t.labels, 3))
    contrast = np.median(img[mem]) - np.median(img[~mem])
    inside = np.flatnonzero(ndi.distance_transform_edt(~mem) >= 3)
    rng = np.random.default_rng(seed)
    spots = np.zeros(img.shape)
    spots.ravel()[rng.choice(inside, 2 * int(t.labels.max()), replace=False)] = 1.0
    spots = ndi.gaussian_filter(spots, 1.2) * 2 * np.pi * 1.2**2
    return np.clip(img + 1.5 * contrast * spots, 0, 65535).astype(np.uint16), t


def test_a_boundary_across_a_punctum_is_no_membrane(monkeypatch):
    """A punctum anchors a false boundary across its cell, which then reads bright on the
    fine ridge map; off the membrane network, its pixels do not count as membrane and the
    two pieces merge (0.852 observed; 0.804 with every spot counted, 0.744 with no
    puncta rule at all)."""
    image, t = puncta_image(2)
    ours = f1(seg.segment(image), t.labels)
    monkeypatch.setattr("segtopo.segment.frame._spots",
                        lambda fn, diameter, k: np.zeros(fn.shape, bool))
    counted = f1(seg.segment(image), t.labels)
    assert ours > 0.83 and ours > counted + 0.03, (ours, counted)


def test_membranes_dim_in_stretches_get_less_smoothing_and_a_lower_merge_threshold(
        monkeypatch):
    """Membrane brightness varying +-50 % along the membranes (the family's foreign_like:
    26-px cells, SNR 8, light falling by half): the dimmest tenth of the coarse boundaries
    reads about half the typical contrast (0.7 with even membranes), and the dim stretches
    keep their two cells only with less smoothing and a lower merge threshold."""
    from segtopo.segment import frame

    t = synthetic.voronoi_tissue((320, 380), cell_diameter=26, seed=3)
    args = dict(noise=1 / 8, illumination=0.5, seed=3)
    uneven = synthetic.render_membrane(t.labels, membrane_variation=0.5, **args)
    even = synthetic.render_membrane(t.labels, **args)
    dims = []
    monkeypatch.setattr(frame, "_dim_ramp", lambda d: dims.append(d) or 1.0)
    fixed = f1(seg.segment(uneven), t.labels)  # what the smoothing of the contrast alone gives
    seg.segment(even)
    monkeypatch.undo()
    assert dims[0] < frame._DIM_LOW < frame._DIM_HIGH < dims[1], dims
    ours = f1(seg.segment(uneven), t.labels)
    assert ours > fixed + 0.01, (ours, fixed)  # 0.958 vs 0.941 observed
    # the even image is left as it was: its ramp reads 1
    assert frame._dim_ramp(dims[1]) == 1.0


def test_a_blurred_membrane_widens_the_fine_ridge_map(monkeypatch):
    """PSF sigma 3 px on 20-px cells: a fine-pass centre of D / 18 (1.1 px) is far narrower
    than the membrane (2.5 px measured) and its boundaries follow the noise along the
    membrane's flat top; widened to sqrt(w^2 - 1.6^2) they keep to the centreline. A
    membrane of 1.85 px or less (the embryo frames, every PSF of 1 px) keeps the old map."""
    from segtopo.segment import watershed

    t = synthetic.voronoi_tissue((240, 280), cell_diameter=20, seed=4)
    image = synthetic.render_membrane(t.labels, blur_sigma=3.0, seed=4)
    ours = f1(seg.segment(image), t.labels)
    monkeypatch.setattr(watershed, "_RIDGE_WIDTH_SLACK", 1e3)  # never widened
    narrow = f1(seg.segment(image), t.labels)
    assert ours > narrow + 0.005, (ours, narrow)  # 0.957 vs 0.947 observed
    fn = np.random.default_rng(0).standard_normal((64, 64)).astype(np.float32)
    np.testing.assert_array_equal(watershed._ridge_map(fn, 22.0, 1.85),
                                  watershed._ridge_map(fn, 22.0))


def _uneven_membranes(shape, diameter, *, snr, seed):
    """An 8-bit notum-like tissue whose membranes vary +-50 % along their length (the
    family's ``notum_real_*`` / ``uneven_snr_3``): ``(tissue, image)``."""
    t = synthetic.voronoi_tissue(shape, cell_diameter=diameter, seed=seed)
    return t, synthetic.render_membrane(t.labels, noise=1 / snr, blur_sigma=1.2,
                                        illumination=0.5, membrane_variation=0.5,
                                        dtype=np.uint8, seed=seed)


def test_noisy_small_cells_with_uneven_membranes_are_not_split_by_noise(monkeypatch):
    """The real notum's failure (issue 13: cells split by membranes that are not there):
    14-px cells, SNR 3, 8-bit, membranes varying +-50 % along their length. The width
    cap (smoothing^2 + width^2 <= (D / 6.44)^2) took the smoothing to its 0.7-px floor
    on cells read as 11-12 px with 1.6-px membranes, and noise minima seeded extra cells.
    On noisy images only the width beyond the 1.6 px a sharp membrane reads counts now
    (``_TOTAL_REL_NOISY``): F1 0.717 -> 0.877 here, 636 -> 455 cells for 480 (naive 0.843;
    family ``notum_real_like``, 2 seeds: 0.614 -> 0.927, naive 0.905)."""
    from segtopo.segment import frame

    t, image = _uneven_membranes((240, 280), 14, snr=3, seed=4)
    labels = seg.segment(image)
    ours = f1(labels, t.labels)
    assert ours >= 0.85, ours
    assert ours > f1(naive(image, seg.estimate_cell_diameter(image)), t.labels)
    monkeypatch.setattr(frame, "_TOTAL_REL_NOISY", 1e9)  # the rule before: one cap
    split = seg.segment(image)
    assert split.max() > labels.max() + 100  # noise splits: more cells, not fewer
    assert ours > f1(split, t.labels) + 0.1


def _ridge_of(lab, level=1.0):
    """A ridge map with ``level`` on every boundary pixel of ``lab`` and -0.5 elsewhere."""
    edge = (ndi.maximum_filter(lab, 3) != ndi.minimum_filter(lab, 3))
    return np.where(edge, level, -0.5).astype(np.float32)


def test_a_fine_boundary_with_no_membrane_under_it_is_merged():
    """After the fine pass: a boundary across a cell (the ridge map reads as inside cells
    along it) merges its two halves; a boundary as dark but between two cells that meet
    at three-fold vertices (a pinched union) and ordinary membranes stay."""
    from segtopo.segment.watershed import _merge_flat

    lab = synthetic.hexagonal_tissue((200, 240), cell_diameter=30, membrane=False).labels
    lab = lab.astype(np.int32)
    g = _ridge_of(lab)
    a = int(lab[100, 120])
    ys, xs = np.nonzero(lab == a)
    b = int(lab[100, xs.max() + 2])  # the neighbour to the right
    top = int(lab.max()) + 1
    split = lab.copy()
    split[(lab == a) & (np.indices(lab.shape)[0] > ys.mean())] = top  # no ridge under it
    # and the membrane between a's neighbours c, d below: as dark as the cytoplasm
    c, d = int(lab[160, 120]), int(lab[160, xs.max() + 14])
    assert len({a, b, c, d, 0}) == 5
    dim = (ndi.binary_dilation(lab == c, iterations=2) & ndi.binary_dilation(lab == d,
                                                                             iterations=2))
    g[dim] = -0.5
    merged = _merge_flat(split, g)
    assert merged[ys.min() + 2, int(xs.mean())] == merged[ys.max() - 2, int(xs.mean())]
    assert len(np.unique(merged)) == len(np.unique(lab))  # only the split went
    assert len(np.unique(merged[(lab == c) | (lab == d)])) == 2


@pytest.mark.realdata
def test_embryo_cells_split_with_no_membrane_are_whole_again():
    """Embryo frame 1: a false split of a manual cell (a boundary across it with no
    membrane under it, README "Measured accuracy") that the coarse merge step kept; the
    fine pass merges its two halves; F1 0.949 -> 0.951."""
    from test_segment import EMBRYO

    if not EMBRYO.is_dir():
        pytest.skip(f"real data not available ({EMBRYO} is absent)")
    import tifffile

    raw = tifffile.imread(EMBRYO / "image_data" / "CropStack20001.tif")
    manual = tifffile.imread(EMBRYO / "first_few_frames" / "Segment_0_001.tif")
    ours = seg.segment(raw)
    cell = ours[manual == manual[154, 56]]
    assert np.bincount(cell).max() >= 0.9 * cell.size


def test_the_dim_membrane_rule_stays_off_on_noisy_images(monkeypatch):
    """20-px cells, SNR 3, 8-bit, membranes varying +-50 % along their length: in noise the
    dimmest tenth of the boundaries reads under half the typical one whatever the
    membranes (0.49-0.51 here), and the dim-membrane rule's lower smoothing and merge
    threshold split the cells (family ``uneven_snr_3``: F1 0.412 before, naive 0.936).
    The rule now scales with the image's cleanness (0 at a contrast-to-noise ratio of 6
    and below): 0.584 with it forced on here, 0.896 off, as without the rule."""
    from segtopo.segment import frame

    t, image = _uneven_membranes((240, 280), 20, snr=3, seed=2)
    labels = seg.segment(image)
    ours = f1(labels, t.labels)
    assert ours >= 0.88, ours
    assert ours > f1(naive(image, seg.estimate_cell_diameter(image)), t.labels) + 0.03
    monkeypatch.setattr(frame, "_dim_ramp", lambda dim: 1.0)  # the rule off: the same
    np.testing.assert_array_equal(seg.segment(image), labels)
    monkeypatch.setattr(frame, "_dim_ramp", lambda dim: 0.0)  # fully on, as it was here
    monkeypatch.setattr(frame, "_cleanness", lambda cnr: 1.0)
    assert ours > f1(seg.segment(image), t.labels) + 0.2


def test_on_noisy_images_a_sharp_membrane_leaves_the_smoothing_uncapped(monkeypatch):
    """14-px cells at SNR 4, 8-bit, membranes +-50 % along their length (family
    ``notum_real_snr_4``: main 0.594, naive 0.942). Their 1.2-px blur reads 1.63 px wide
    on cells read as 11-12 px, and the width cap left 0.5-0.8 px of smoothing: noise
    splits. On noisy images only the width beyond the 1.6 px a
    sharp membrane reads counts (``_TOTAL_REL_NOISY``): 1357 -> 808 cells for 845 here, F1
    0.593 -> 0.907 (naive 0.871; family 2 seeds 0.594 -> 0.950, naive 0.942; 6 seeds 0.936,
    naive 0.933)."""
    from segtopo.segment import frame

    t, image = _uneven_membranes((320, 384), 14, snr=4, seed=5)
    labels = seg.segment(image)
    ours = f1(labels, t.labels)
    assert ours >= 0.89, ours
    assert ours > f1(naive(image, seg.estimate_cell_diameter(image)), t.labels) + 0.02
    monkeypatch.setattr(frame, "_TOTAL_REL_NOISY", 1e9)  # the cap of clean images only
    capped = seg.segment(image)
    assert capped.max() > labels.max() + 300
    assert ours > f1(capped, t.labels) + 0.2
