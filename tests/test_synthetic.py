import importlib.util
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tifffile
from scipy import ndimage as ndi

from segtopo import synthetic
from segtopo._validate import InputError

# ----------------------------------------------------------------------------- oracles


def oracle_pairs(labels):
    """Deliberately simple contact rule: 4-adjacent, or across one 0-pixel along a row/column."""
    found = set()
    lab = labels
    for a, b in ((lab[:, :-1], lab[:, 1:]), (lab[:-1, :], lab[1:, :])):
        keep = (a > 0) & (b > 0) & (a != b)
        lo, hi = np.minimum(a, b)[keep].tolist(), np.maximum(a, b)[keep].tolist()
        found |= set(zip(lo, hi, strict=True))
    for a, m, b in (
        (lab[:, :-2], lab[:, 1:-1], lab[:, 2:]),
        (lab[:-2, :], lab[1:-1, :], lab[2:, :]),
    ):
        keep = (m == 0) & (a > 0) & (b > 0) & (a != b)
        lo, hi = np.minimum(a, b)[keep].tolist(), np.maximum(a, b)[keep].tolist()
        found |= set(zip(lo, hi, strict=True))
    return found


def oracle_counts(labels):
    counts = np.zeros(labels.max() + 1, int)
    for a, b in oracle_pairs(labels):
        counts[a] += 1
        counts[b] += 1
    return counts


def resolvable(truth):
    return truth[~truth.is_border & (truth.min_edge_length > 4)]


# ----------------------------------------------------------------------------- static tissues


def test_voronoi_tissue_is_deterministic_given_seed_and_differs_between_seeds():
    a = synthetic.voronoi_tissue((120, 150), cell_diameter=18, seed=3)
    b = synthetic.voronoi_tissue((120, 150), cell_diameter=18, seed=3)
    c = synthetic.voronoi_tissue((120, 150), cell_diameter=18, seed=4)
    np.testing.assert_array_equal(a.labels, b.labels)
    pd.testing.assert_frame_equal(a.truth, b.truth)
    assert not np.array_equal(a.labels, c.labels)


def test_defaults_are_never_square_and_have_documented_dtypes_and_columns():
    t = synthetic.voronoi_tissue()
    assert t.labels.ndim == 2 and t.labels.shape[0] != t.labels.shape[1]
    assert t.labels.dtype == np.int32
    assert list(t.truth.columns) == list(synthetic.TRUTH_COLUMNS)
    assert t.truth.label.tolist() == list(range(1, t.labels.max() + 1))
    assert t.truth.is_border.dtype == bool
    h = synthetic.hexagonal_tissue()
    assert h.labels.shape[0] != h.labels.shape[1] and h.labels.dtype == np.int32


def test_truth_rows_describe_the_pixels_of_each_label():
    t = synthetic.voronoi_tissue((140, 170), cell_diameter=16, seed=2)
    area = np.bincount(t.labels.ravel(), minlength=t.labels.max() + 1)[1:]
    np.testing.assert_array_equal(t.truth.area.to_numpy(), area)
    assert (area > 0).all()
    yy, _ = np.indices(t.labels.shape)
    cy = ndi.mean(yy, t.labels, index=t.truth.label)
    np.testing.assert_allclose(t.truth.y, cy)
    # every pixel belongs to the cell whose seed is nearest (membrane pixels excepted)
    seeds = t.truth[["seed_y", "seed_x"]].to_numpy()
    lab = t.truth.label.to_numpy()
    ys, xs = np.nonzero(t.labels)
    pick = np.random.default_rng(0).choice(len(ys), 500, replace=False)
    d = np.hypot(ys[pick, None] - seeds[:, 0], xs[pick, None] - seeds[:, 1])
    inner = t.truth[~t.truth.is_border].label.to_numpy()
    ok = np.isin(t.labels[ys[pick], xs[pick]], inner)
    np.testing.assert_array_equal(lab[d.argmin(1)][ok], t.labels[ys[pick], xs[pick]][ok])


@pytest.mark.parametrize("membrane_width", [1.0, 0.0])
@pytest.mark.parametrize("cell_diameter", [12.0, 22.0, 34.0])
def test_raster_neighbour_counts_equal_geometric_truth_when_all_edges_exceed_4px(
    membrane_width, cell_diameter
):
    checked = 0
    for seed in range(3):
        t = synthetic.voronoi_tissue(
            (170, 230), cell_diameter=cell_diameter, seed=seed, membrane_width=membrane_width
        )
        counts = oracle_counts(t.labels)
        good = resolvable(t.truth)
        np.testing.assert_array_equal(counts[good.label], good.n_neighbors)
        checked += len(good)
    assert checked > 20


def test_raster_pairs_never_join_cells_that_are_not_true_neighbours():
    for width in (1.0, 0.0):
        t = synthetic.voronoi_tissue((200, 260), cell_diameter=15, relax=0, seed=5,
                                     membrane_width=width)
        true = set(zip(t.pairs.label_a, t.pairs.label_b, strict=True))
        # at the image edge a cell just outside the view may separate two cells in view
        inner = set(t.truth.label[~t.truth.is_border])
        seen = {p for p in oracle_pairs(t.labels) if p[0] in inner or p[1] in inner}
        assert len(seen) > 100
        assert seen <= true


def test_truth_agrees_with_segtopo_topology_cell_table():
    topology = pytest.importorskip("segtopo.topology")
    t = synthetic.voronoi_tissue(seed=7)
    cells = topology.cell_table(t.labels).merge(t.truth, on="label", suffixes=("", "_true"))
    good = cells[~cells.is_border_true & (cells.min_edge_length > 4)]
    assert len(good) > 100
    np.testing.assert_array_equal(good.n_neighbors, good.n_neighbors_true)
    np.testing.assert_array_equal(cells.is_border, cells.is_border_true)
    np.testing.assert_array_equal(cells.area, cells.area_true)


def test_one_pixel_membrane_separates_4_connected_regions_like_tissue_analyzer():
    t = synthetic.voronoi_tissue((150, 190), cell_diameter=14, seed=1)
    regions, n = ndi.label(t.labels > 0)  # 4-connectivity
    assert n == t.labels.max()
    # each region holds exactly one label
    pairs = np.unique(np.c_[regions[t.labels > 0], t.labels[t.labels > 0]], axis=0)
    assert len(pairs) == n
    # and the membrane is thin: no 2x2 block of membrane away from vertices is common
    mem = t.labels == 0
    blocks = mem[:-1, :-1] & mem[1:, :-1] & mem[:-1, 1:] & mem[1:, 1:]
    assert blocks.sum() < 0.05 * mem.sum()


def test_cells_touch_directly_without_membrane():
    t = synthetic.voronoi_tissue((120, 150), cell_diameter=16, seed=0, membrane_width=0)
    assert (t.labels > 0).all()


def test_hexagonal_tissue_interior_cells_are_regular_hexagons():
    for membrane in (True, False):
        h = synthetic.hexagonal_tissue((150, 200), cell_diameter=20, membrane=membrane)
        inner = h.truth[~h.truth.is_border]
        assert len(inner) > 20
        assert (inner.n_neighbors == 6).all()
        a = 20 * np.sqrt(np.pi / (2 * np.sqrt(3)))
        np.testing.assert_allclose(inner.min_edge_length, a / np.sqrt(3), rtol=1e-9)
        counts = oracle_counts(h.labels)
        np.testing.assert_array_equal(counts[inner.label], 6)
        assert ((h.labels == 0).any()) == membrane


def test_lloyd_relaxation_gives_an_epithelial_cedh():
    hexes = []
    for relax in (0, 2, 6):
        inner = pd.concat(
            [synthetic.voronoi_tissue((200, 260), relax=relax, seed=s).truth for s in range(3)]
        )
        inner = inner[~inner.is_border]
        hexes.append((inner.n_neighbors == 6).mean())
        if relax == 2:
            assert 0.30 <= hexes[-1] <= 0.48
            assert abs(inner.n_neighbors.mean() - 6) < 0.1  # Euler: mean 6 in the bulk
    assert hexes[0] < hexes[1] < hexes[2]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(shape=(5, 100)), "shape"),
        (dict(shape="abc"), "shape"),
        (dict(cell_diameter=-1), "cell_diameter"),
        (dict(cell_diameter=2), "cell_diameter"),
        (dict(relax=-1), "relax"),
        (dict(membrane_width=-0.5), "membrane_width"),
    ],
)
def test_voronoi_tissue_bad_arguments_raise_input_error(kwargs, match):
    with pytest.raises(InputError, match=match):
        synthetic.voronoi_tissue(**kwargs)


# ----------------------------------------------------------------------------- rendering


@pytest.fixture(scope="module")
def tissue():
    return synthetic.voronoi_tissue((160, 210), cell_diameter=20, seed=11)


def test_render_is_deterministic_and_leaves_labels_unchanged(tissue):
    labels = tissue.labels.copy()
    a = synthetic.render_membrane(labels, seed=1)
    b = synthetic.render_membrane(labels, seed=1)
    c = synthetic.render_membrane(labels, seed=2)
    np.testing.assert_array_equal(labels, tissue.labels)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.shape == labels.shape and a.dtype == np.uint16


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_render_dtypes_and_bright_membrane_on_dark_cytoplasm(tissue, dtype):
    img = synthetic.render_membrane(tissue.labels, seed=0, dtype=dtype)
    assert img.dtype == dtype
    mem = tissue.labels == 0
    cyt = ndi.binary_erosion(tissue.labels > 0, iterations=3)
    assert np.median(img[mem]) > 2 * np.mean(img[cyt])
    if np.issubdtype(dtype, np.integer):
        # (almost) no saturation at the default gain
        assert np.mean(img == np.iinfo(dtype).max) < 1e-3


@pytest.mark.parametrize("noise", [0.1, synthetic.DEFAULT_NOISE, 0.5])
def test_measured_membrane_snr_is_one_over_noise(tissue, noise):
    img = synthetic.render_membrane(
        tissue.labels, noise=noise, illumination=0, cytoplasm_variation=0,
        membrane_variation=0, seed=3, dtype=np.float64,
    )
    mem = tissue.labels == 0
    cyt = ndi.binary_erosion(tissue.labels > 0, iterations=3)
    snr = (np.median(img[mem]) - img[cyt].mean()) / img[cyt].std()
    assert snr == pytest.approx(1 / noise, rel=0.15)


def test_uneven_illumination_dims_one_side_by_the_requested_fraction(tissue):
    kw = dict(noise=0, blur_sigma=0, cytoplasm_variation=0, membrane_variation=0, seed=4,
              dtype=np.float64)
    flat = synthetic.render_membrane(tissue.labels, illumination=0, **kw)
    uneven = synthetic.render_membrane(tissue.labels, illumination=0.4, **kw)
    ratio = uneven / flat
    assert ratio.max() == pytest.approx(1.0, abs=1e-9)
    assert ratio.min() == pytest.approx(0.6, abs=1e-9)
    # smooth: neighbouring pixels differ by far less than the total fall-off
    assert np.abs(np.diff(ratio, axis=1)).max() < 0.02


def test_render_accepts_touching_labels(tissue):
    t = synthetic.voronoi_tissue((100, 130), cell_diameter=16, seed=0, membrane_width=0)
    img = synthetic.render_membrane(t.labels, noise=0, dtype=np.float64)
    edge = (t.labels[:, :-1] != t.labels[:, 1:])
    assert img[:, :-1][edge].mean() > 2 * img[:, :-1][~edge].mean()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(noise=-1), "noise"),
        (dict(blur_sigma=-1), "blur_sigma"),
        (dict(illumination=1.0), "illumination"),
        (dict(dtype=np.int8), "dtype"),
        (dict(dtype="no-such-type"), "dtype"),
    ],
)
def test_render_bad_arguments_raise_input_error(tissue, kwargs, match):
    with pytest.raises(InputError, match=match):
        synthetic.render_membrane(tissue.labels, **kwargs)


def test_render_rejects_float_labels():
    with pytest.raises(InputError, match="non-integer"):
        synthetic.render_membrane(np.full((20, 30), 1.5))


# ----------------------------------------------------------------------------- time-lapse


ROUNDING = (1.4, 2.0, 3.0)


# every check of the time-lapse truth runs on a movie without and one with mitotic rounding
@pytest.fixture(scope="module", params=[None, ROUNDING], ids=["plain", "rounding"])
def movie(request):
    return synthetic.proliferating_timelapse(
        (180, 230), n_frames=7, cell_diameter=20, sigma_A=0.004, sigma_lambda=0.35, seed=5,
        mitotic_rounding=request.param,
    )


def test_timelapse_is_deterministic_and_has_documented_shapes(movie):
    again = synthetic.proliferating_timelapse(
        (180, 230), n_frames=7, cell_diameter=20, sigma_A=0.004, sigma_lambda=0.35, seed=5,
        mitotic_rounding=movie.law.get("mitotic_rounding"),
    )
    np.testing.assert_array_equal(movie.labels, again.labels)
    np.testing.assert_array_equal(movie.images, again.images)
    pd.testing.assert_frame_equal(movie.tracks, again.tracks)
    pd.testing.assert_frame_equal(movie.t1, again.t1)
    assert movie.labels.shape == (7, 180, 230) and movie.labels.dtype == np.int32
    assert movie.images.shape == movie.labels.shape and movie.images.dtype == np.uint16
    assert list(movie.tracks.columns) == list(synthetic.TRACK_COLUMNS)
    assert list(movie.divisions.columns) == list(synthetic.DIVISION_COLUMNS)
    assert list(movie.t1.columns) == list(synthetic.T1_COLUMNS)
    assert movie.law["A"] == 0.004 and movie.law["lambda"] == 0.35


def test_tracks_match_the_label_stack(movie):
    for f, g in movie.tracks.groupby("frame"):
        lab = movie.labels[f]
        assert sorted(g.label) == list(range(1, lab.max() + 1))
        area = np.bincount(lab.ravel(), minlength=lab.max() + 1)
        np.testing.assert_array_equal(g.area, area[g.label])
        assert g.track_id.is_unique
        # the labels are per-frame labels, not track ids
    assert not (movie.tracks.label == movie.tracks.track_id).all()


def test_each_track_is_one_contiguous_frame_range_with_one_parent(movie):
    spans = movie.tracks.groupby("track_id").frame.agg(["min", "max", "count"])
    assert (spans["max"] - spans["min"] + 1 == spans["count"]).all()
    assert (movie.tracks.groupby("track_id").parent_track_id.nunique() == 1).all()
    assert (movie.tracks.track_id >= 1).all()


def test_divisions_follow_the_ctc_convention(movie):
    dv, tr = movie.divisions, movie.tracks
    assert len(dv) >= 5
    first = tr.groupby("track_id").agg(start=("frame", "min"), end=("frame", "max"),
                                       parent=("parent_track_id", "first"))
    assert (first.parent > 0).sum() == 2 * len(dv)
    for r in dv.itertuples():
        assert r.mother_frame == r.frame - 1
        assert first.loc[r.parent_track_id, "end"] == r.mother_frame
        for d in (r.daughter_a, r.daughter_b):
            assert first.loc[d, "start"] == r.frame
            assert first.loc[d, "parent"] == r.parent_track_id
        m = tr[(tr.frame == r.mother_frame) & (tr.track_id == r.parent_track_id)].iloc[0]
        assert m.n_neighbors == r.mother_n_neighbors
        assert (m.y, m.x) == (r.y, r.x)


def test_daughters_are_neighbours_inside_the_mothers_previous_area(movie):
    dv, tr = movie.divisions, movie.tracks
    dy, dx = movie.law["drift"]
    inside = []
    for r in dv.itertuples():
        before, after = movie.labels[r.mother_frame], movie.labels[r.frame]

        def lab(frame, track):
            return tr[(tr.frame == frame) & (tr.track_id == track)].label.item()

        la, lb = lab(r.frame, r.daughter_a), lab(r.frame, r.daughter_b)
        assert (min(la, lb), max(la, lb)) in oracle_pairs(after)
        mother = ndi.shift((before == lab(r.mother_frame, r.parent_track_id)).astype(float),
                           (dy, dx), order=0) > 0.5
        mother = ndi.binary_dilation(mother)
        for d in (la, lb):
            inside.append(mother[after == d].mean())
    assert min(inside) > 0.5 and np.median(inside) > 0.8


def test_true_classes_match_the_labels_in_every_frame(movie):
    checked = 0
    for f, g in movie.tracks.groupby("frame"):
        counts = oracle_counts(movie.labels[f])
        good = resolvable(g)
        np.testing.assert_array_equal(counts[good.label], good.n_neighbors)
        checked += len(good)
    assert checked > 100


def test_t1_events_are_true_neighbour_changes_between_non_dividing_tracks(movie):
    nb, tr = movie.neighbors, movie.tracks
    pairs = {f: set(zip(g.track_a, g.track_b, strict=True)) for f, g in nb.groupby("frame")}
    present = {f: set(g.track_id) for f, g in tr.groupby("frame")}
    assert len(movie.t1) > 0 and set(movie.t1.kind) <= {"gained", "lost"}
    for r in movie.t1.itertuples():
        assert r.track_a < r.track_b
        for tid in (r.track_a, r.track_b):
            assert tid in present[r.frame - 1] and tid in present[r.frame]
        now, before = pairs[r.frame], pairs[r.frame - 1]
        p = (r.track_a, r.track_b)
        assert (p in now and p not in before) if r.kind == "gained" else (
            p in before and p not in now
        )
    # and every such change is listed
    for f in range(1, movie.labels.shape[0]):
        both = present[f - 1] & present[f]
        old = {p for p in pairs[f - 1] if p[0] in both and p[1] in both}
        new = {p for p in pairs[f] if p[0] in both and p[1] in both}
        listed = movie.t1[movie.t1.frame == f]
        assert len(listed) == len(old ^ new)


def test_division_frequency_follows_the_law():
    m = synthetic.proliferating_timelapse(
        (160, 200), n_frames=6, cell_diameter=18, sigma_A=0.06, sigma_lambda=0.0, seed=2,
        render=False,
    )
    tr = m.tracks
    cells = tr[~tr.is_border & (tr.frame < tr.frame.max())]
    mothers = set(zip(m.divisions.mother_frame, m.divisions.parent_track_id, strict=True))
    k = sum((f, t) in mothers for f, t in zip(cells.frame, cells.track_id, strict=True))
    n = len(cells)
    se = np.sqrt(n * 0.06 * 0.94)
    assert abs(k - 0.06 * n) < 4 * se


def test_rounding_mothers_grow_before_dividing_and_daughters_fill_them():
    m = synthetic.proliferating_timelapse(
        (200, 240), n_frames=8, cell_diameter=20, sigma_A=0.004, sigma_lambda=0.35, seed=3,
        render=False, mitotic_rounding=ROUNDING)
    area = m.tracks.set_index(["track_id", "frame"]).area
    dv = m.divisions[m.divisions.frame >= 4]
    assert len(dv) >= 8
    before = area.reindex(list(zip(dv.parent_track_id, dv.frame - 4, strict=True))).to_numpy()
    last = area.reindex(list(zip(dv.parent_track_id, dv.frame - 1, strict=True))).to_numpy()
    both = area.reindex(list(zip(dv.daughter_a, dv.frame, strict=True))).to_numpy() + \
        area.reindex(list(zip(dv.daughter_b, dv.frame, strict=True))).to_numpy()
    ok = np.isfinite(before) & np.isfinite(last)
    growth = last[ok] / before[ok]
    # the mothers grow (as far as the tissue's structure lets them: about 1.8 x here) ...
    assert np.median(growth) > 1.5 and np.percentile(growth, 90) > 1.7
    # ... and their daughters start by filling most of the rounded mother
    assert 0.6 < np.nanmedian(both / last) < 1.1


def test_rounding_keeps_the_division_law():
    m = synthetic.proliferating_timelapse(
        (160, 200), n_frames=6, cell_diameter=18, sigma_A=0.06, sigma_lambda=0.0, seed=2,
        render=False, mitotic_rounding=ROUNDING,
    )
    tr = m.tracks
    cells = tr[~tr.is_border & (tr.frame < tr.frame.max())]
    mothers = set(zip(m.divisions.mother_frame, m.divisions.parent_track_id, strict=True))
    k = sum((f, t) in mothers for f, t in zip(cells.frame, cells.track_id, strict=True))
    assert abs(k - 0.06 * len(cells)) < 4 * np.sqrt(len(cells) * 0.06 * 0.94)


def test_no_divisions_without_proliferation():
    m = synthetic.proliferating_timelapse(
        (120, 150), n_frames=3, cell_diameter=18, sigma_A=0.0, render=False, seed=0
    )
    assert m.images is None
    assert len(m.divisions) == 0 and (m.tracks.parent_track_id == 0).all()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_frames=1), "n_frames"),
        (dict(sigma_A=-0.1), "sigma_A"),
        (dict(sigma_lambda=float("nan")), "sigma_lambda"),
        (dict(drift=(1, 2, 3)), "drift"),
        (dict(relax=1.5), "relax"),
        (dict(motility=-1), "motility"),
        (dict(mitotic_rounding=(0.5, 2)), "mitotic_rounding"),
        (dict(mitotic_rounding=(), ), "mitotic_rounding"),
        (dict(mitotic_rounding=(2,), daughter_share="x"), "daughter_share"),
    ],
)
def test_timelapse_bad_arguments_raise_input_error(kwargs, match):
    with pytest.raises(InputError, match=match):
        synthetic.proliferating_timelapse((60, 80), cell_diameter=12, render=False, **kwargs)


# ----------------------------------------------------------------------------- sample images

SAMPLES = Path(__file__).resolve().parents[1] / "sample_images"


def _load_make_samples():
    spec = importlib.util.spec_from_file_location("make_samples", SAMPLES / "make_samples.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("part", ["timelapse", "hand_corrected", "correction_example"])
def test_committed_sample_images_are_what_the_script_makes(tmp_path, part):
    if not (SAMPLES / part).is_dir():
        pytest.skip(f"{SAMPLES / part} has not been generated")
    make = getattr(_load_make_samples(), f"make_{part}")
    make(tmp_path)
    made = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    committed = sorted(
        p.relative_to(SAMPLES / part) for p in (SAMPLES / part).rglob("*") if p.is_file()
    )
    assert made == committed
    # tolerant to the last bits of Qhull / random streams of other numpy-scipy versions,
    # not to a change of the generator: regenerate with sample_images/make_samples.py
    for rel in made:
        new, old = tmp_path / rel, SAMPLES / part / rel
        if rel.suffix == ".tif":
            a, b = tifffile.imread(new), tifffile.imread(old)
            assert a.shape == b.shape and a.dtype == b.dtype
            assert np.mean(a == b) > 0.999, f"{old} is stale"
        elif rel.suffix == ".csv":
            a, b = pd.read_csv(new), pd.read_csv(old)
            assert list(a.columns) == list(b.columns) and a.shape == b.shape
            num = a.select_dtypes("number").columns
            close = np.isclose(a[num].to_numpy(float), b[num].to_numpy(float), rtol=1e-6)
            assert close.mean() > 0.99, f"{old} is stale"
        else:
            assert json.loads(new.read_text()).keys() == json.loads(old.read_text()).keys()


def test_sample_time_lapse_carries_pixel_size_and_frame_interval():
    path = SAMPLES / "timelapse" / "membrane.tif"
    if not path.is_file():
        pytest.skip(f"{path} has not been generated")
    with tifffile.TiffFile(path) as tif:
        assert tif.series[0].axes == "TYX"
        assert tif.imagej_metadata["finterval"] == 300.0
        assert tif.imagej_metadata["unit"] == "um"
        xres = tif.pages[0].tags["XResolution"].value
        assert xres[1] / xres[0] == pytest.approx(0.25)


def test_sample_hand_correction_is_a_tissue_analyzer_skeleton():
    path = SAMPLES / "hand_corrected" / "tissue" / "handCorrection.tif"
    if not path.is_file():
        pytest.skip(f"{path} has not been generated")
    sk = tifffile.imread(path)
    assert sk.dtype == np.uint8 and set(np.unique(sk)) == {0, 255}
    truth = pd.read_csv(SAMPLES / "hand_corrected" / "truth.csv")
    _, n = ndi.label(sk == 0)  # 4-connected regions of 0
    assert n == len(truth)


def test_track_id_frames_carry_the_track_ids_of_each_frame():
    m = synthetic.proliferating_timelapse((120, 150), n_frames=3, seed=1, render=False)
    for t, ids in enumerate(m.track_id_frames()):
        want = m.tracks[m.tracks["frame"] == t]
        assert set(np.unique(ids[ids > 0]).tolist()) == set(want["track_id"].tolist())
        one = want.iloc[0]
        assert np.all(ids[m.labels[t] == one["label"]] == one["track_id"])


def test_junction_flicker_dims_junctions_one_by_one():
    from segtopo.synthetic import render_membrane, voronoi_tissue

    lab = voronoi_tissue((120, 150), cell_diameter=20, seed=0).labels
    plain = render_membrane(lab, seed=3, noise=0)
    # gain 1 everywhere is no flicker at all: the same bytes
    assert np.array_equal(render_membrane(lab, seed=3, noise=0, junction_gain=(1, 1)), plain)
    faded = render_membrane(lab, seed=3, noise=0, junction_fade=1.0, fade_to=0.1)
    mem = lab == 0
    off = 100.0  # the camera offset of uint16
    ratio = (faded[mem].astype(float) - off).mean() / (plain[mem].astype(float) - off).mean()
    assert 0.3 < ratio < 0.7  # membrane down to a tenth, cytoplasm unchanged
    a = render_membrane(lab, seed=3, noise=0, junction_gain=(0.4, 1.0))
    b = render_membrane(lab, seed=4, noise=0, junction_gain=(0.4, 1.0))
    assert not np.array_equal(a[mem], b[mem])  # each frame (seed) its own brightness
    with pytest.raises(InputError, match="junction_gain"):
        render_membrane(lab, junction_gain=(1.0, 0.5))
    with pytest.raises(InputError, match="junction_fade"):
        render_membrane(lab, junction_fade=2)
