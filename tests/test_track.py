"""Tests of segtopo.track: linking, drift, gaps, divisions, T1 transitions, streaming."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from segtopo import lineage, stats, synthetic
from segtopo._validate import InputError
from segtopo.track import estimate_drift, find_t1, track


@pytest.fixture(scope="module")
def movie():
    return synthetic.proliferating_timelapse((220, 270), n_frames=7, seed=4, render=False,
                                             sigma_A=0.003, sigma_lambda=0.5)


@pytest.fixture(scope="module")
def tracked(movie):
    return track(movie.labels)


def _split_left_right(shape=(40, 60)):
    """Two frames: cells 1 | 2; then cell 1 splits into a top and a bottom half."""
    a = np.zeros(shape, np.int32)
    a[:, : shape[1] // 2] = 1
    a[:, shape[1] // 2 :] = 2
    b = a.copy()
    b[shape[0] // 2 :, : shape[1] // 2] = 3
    return a, b


def test_tracking_ground_truth_labels_reaches_tra_and_division_f1(movie, tracked, tmp_path):
    lineage.write_ctc(tmp_path / "gt", list(movie.track_id_frames()), movie.tracks,
                      ground_truth=True)
    frames = []
    res = track(movie.labels, on_frame=lambda t, f: frames.append(f), frame_ids="ctc")
    lineage.write_ctc(tmp_path / "res", frames, res.tracks)
    scores = lineage.evaluate_ctc(tmp_path / "res", tmp_path / "gt")
    assert scores["valid"] == 1
    assert scores["gt_divisions"] >= 15
    assert scores["division_f1"] >= 0.98
    assert scores["TRA"] >= 0.99


def test_division_f1_from_noisy_images_on_the_hardest_benchmark_seeds(tmp_path):
    # benchmarks/bench_track_accuracy.py pools 6 seeds; seeds 4 and 5 are its hardest
    # (F1 0.812 / 0.773 before edge slivers had cells of their own, 0.884 / 0.848 after)
    from segtopo.segment import segment_stack

    tp = fp = fn = 0
    for seed in (4, 5):
        m = synthetic.proliferating_timelapse((300, 360), n_frames=10, seed=seed,
                                              sigma_A=0.002, sigma_lambda=0.5)
        lineage.write_ctc(tmp_path / f"gt{seed}", list(m.track_id_frames()), m.tracks,
                          ground_truth=True)
        frames = []
        res = track(segment_stack(m.images), on_frame=lambda t, f, out=frames: out.append(f),
                    frame_ids="ctc")
        lineage.write_ctc(tmp_path / f"res{seed}", frames, res.tracks)
        s = lineage.evaluate_ctc(tmp_path / f"res{seed}", tmp_path / f"gt{seed}")
        assert s["valid"] == 1 and s["gt_divisions"] >= 80
        tp, fp, fn = tp + s["division_tp"], fp + s["division_fp"], fn + s["division_fn"]
    assert 2 * tp / (2 * tp + fp + fn) >= 0.85


def _grid_split(cut):
    """A 5 x 5 grid of 20-px cells; in the second frame the centre cell is cut at ``cut`` px."""
    a = (np.arange(100)[:, None] // 20 * 5 + np.arange(100)[None, :] // 20 + 1).astype(np.int32)
    b = a.copy()
    b[40:60, 40 + cut : 60] = 26
    return a, b


def test_daughters_wholly_in_view_must_be_of_comparable_size():
    for cut, divides in ((8, True), (5, False)):  # daughters 8:12 (0.67) and 5:15 (0.33)
        d = track(list(_grid_split(cut)), drift=False).divisions
        assert len(d) == int(divides), cut
    assert len(track(list(_grid_split(5)), drift=False, daughter_balance=0).divisions) == 1
    with pytest.raises(InputError, match="daughter_balance must be in"):
        track(list(_grid_split(5)), daughter_balance=1.5)


def test_daughters_get_new_ids_whose_parent_is_the_mother():
    a, b = _split_left_right()
    res = track([a, b], drift=False)
    assert len(res.divisions) == 1
    div = res.divisions.iloc[0]
    t1 = res.tracks[res.tracks["frame"] == 1]
    t0 = res.tracks[res.tracks["frame"] == 0]
    mother = int(t0[t0["label"] == 1]["track_id"].iloc[0])
    daughters = t1[t1["label"].isin([1, 3])]
    assert set(daughters["parent_track_id"]) == {mother}
    assert mother not in set(daughters["track_id"])
    assert {div["daughter_a"], div["daughter_b"]} == set(daughters["track_id"])
    assert div["frame"] == 1 and div["mother_frame"] == 0
    assert div["mother_n_neighbors"] == 1
    other = t1[t1["label"] == 2]
    assert other["parent_track_id"].iloc[0] == 0


def test_division_table_matches_truth_positions(movie, tracked):
    d = tracked.divisions
    g = movie.divisions
    assert len(d) == pytest.approx(len(g), abs=1)
    # every true division has a detected one within 1 frame and one cell radius
    for row in g.itertuples():
        near = d[(d["frame"] == row.frame)]
        dist = np.hypot(near["y"] - row.y, near["x"] - row.x)
        assert dist.min() < 12


def test_drift_is_compensated(movie, tracked):
    dr = tracked.drift
    true = np.array(movie.law["drift"])
    assert np.median(dr["dy"]) == pytest.approx(true[0], abs=0.3)
    assert np.median(dr["dx"]) == pytest.approx(true[1], abs=0.3)


def test_large_drift_still_tracks(tmp_path):
    m = synthetic.proliferating_timelapse((180, 230), n_frames=4, seed=2, render=False,
                                          drift=(6.0, -9.0), sigma_A=0.0)
    res = track(m.labels)
    lineage.write_ctc(tmp_path / "gt", list(m.track_id_frames()), m.tracks, ground_truth=True)
    frames = []
    res = track(m.labels, on_frame=lambda t, f: frames.append(f), frame_ids="ctc")
    lineage.write_ctc(tmp_path / "res", frames, res.tracks)
    assert lineage.evaluate_ctc(tmp_path / "res", tmp_path / "gt")["TRA"] >= 0.98
    no_drift = track(m.labels, drift=False)
    # without compensation a 10 px jump breaks many links
    assert no_drift.tracks["track_id"].nunique() > res.tracks["track_id"].nunique()


def test_estimate_drift_recovers_a_shift_and_rejects_bad_shapes():
    m = synthetic.voronoi_tissue((150, 190), cell_diameter=18, seed=1)
    lab = m.labels
    moved = np.zeros_like(lab)
    moved[4:, :-7] = lab[:-4, 7:]
    dy, dx = estimate_drift(lab, moved)
    assert (round(dy), round(dx)) == (4, -7)
    with pytest.raises(InputError, match="must have one shape"):
        estimate_drift(lab, lab[:-1])


def test_gap_closing_keeps_the_track_id_and_splits_ctc_labels(movie, tmp_path):
    labels = movie.labels.copy()
    t = 3
    counts = np.bincount(labels[t].ravel())
    counts[0] = 0
    victim = int(np.argmax(counts))  # a large cell vanishes for one frame
    labels[t][labels[t] == victim] = 0
    frames = []
    res = track(labels, on_frame=lambda k, f: frames.append(f), frame_ids="ctc")
    assert res.drift["gaps_closed"].sum() >= 1
    tr = res.tracks
    before = tr[(tr["frame"] == t - 1)]
    gt_before = movie.tracks[(movie.tracks["frame"] == t - 1)]
    # the victim's track at t-1 continues at t+1
    gt_track = movie.tracks[(movie.tracks["frame"] == t) & (movie.tracks["label"] == victim)]
    tid_gt = int(gt_track["track_id"].iloc[0])
    lab_before = int(gt_before[gt_before["track_id"] == tid_gt]["label"].iloc[0])
    tid = int(before[before["label"] == lab_before]["track_id"].iloc[0])
    rows = tr[tr["track_id"] == tid]
    present = set(rows["frame"])
    assert t - 1 in present and t + 1 in present and t not in present
    after = rows[rows["frame"] > t]
    assert (after["ctc_label"] != tid).all()
    lineage.write_ctc(tmp_path, frames, tr)
    table = lineage.validate_ctc(tmp_path)
    seg = table[table["L"] == int(after["ctc_label"].iloc[0])].iloc[0]
    assert seg["P"] == tid and seg["B"] == t + 1


def test_cells_entering_and_leaving_the_view_start_and_end_tracks(tracked, movie):
    tr = tracked.tracks
    first = tr.groupby("track_id")["frame"].min()
    last = tr.groupby("track_id")["frame"].max()
    born_late = first[(first > 0)].index
    orphans = tr[tr["track_id"].isin(born_late) & (tr["parent_track_id"] == 0)]
    starts = orphans.sort_values("frame").drop_duplicates("track_id")
    assert len(starts) > 0
    assert starts["is_border"].mean() > 0.9  # new tracks without parent begin at the edge
    n_frames = movie.labels.shape[0]
    ended = last[last < n_frames - 1].index
    mothers = set(tracked.divisions["parent_track_id"])
    lost = tr[tr["track_id"].isin(ended) & ~tr["track_id"].isin(mothers)]
    ends = lost.sort_values("frame").drop_duplicates("track_id", keep="last")
    assert ends["is_border"].mean() > 0.9


def test_result_is_unchanged_when_labels_are_permuted(movie, tracked):
    rng = np.random.default_rng(0)
    permuted = []
    for lab in movie.labels:
        perm = np.concatenate([[0], rng.permutation(np.arange(1, lab.max() + 1)) + 1000])
        permuted.append(perm[lab].astype(np.int64))
    res = track(permuted)
    assert len(res.divisions) == len(tracked.divisions)
    assert res.tracks["track_id"].nunique() == tracked.tracks["track_id"].nunique()
    assert len(res.t1) == len(tracked.t1)


def test_inputs_are_not_modified_and_dtypes_work(movie):
    stack = movie.labels.astype(np.uint16)
    copy = stack.copy()
    res16 = track(stack[:3])
    assert np.array_equal(stack, copy)
    res64 = track([f.astype(np.int64) for f in movie.labels[:3]])
    pd.testing.assert_frame_equal(res16.tracks, res64.tracks)


def test_streaming_hands_out_final_frames_in_order(movie, tracked):
    seen = []

    def on_frame(t, relabelled):
        seen.append(t)
        rows = tracked.tracks[tracked.tracks["frame"] == t]
        lab = movie.labels[t]
        # the relabelled value at each cell's pixels is its track id
        lut = np.zeros(int(lab.max()) + 1, np.int64)
        lut[rows["label"].to_numpy()] = rows["track_id"].to_numpy()
        assert np.array_equal(relabelled, lut[lab])
        assert relabelled.dtype == np.uint32

    track(movie.labels, on_frame=on_frame)
    assert seen == list(range(movie.labels.shape[0]))


def test_background_label_is_not_a_cell():
    a, b = _split_left_right((40, 60))
    a2, b2 = a.copy(), b.copy()
    a2[:, -8:] = 9
    b2[:, -8:] = 9
    res = track([a2, b2], background=9, drift=False)
    assert 9 not in set(res.tracks["label"])


def test_tracks_have_the_documented_columns(tracked):
    from segtopo.track import DIVISION_COLUMNS, T1_COLUMNS, TRACK_COLUMNS

    assert list(tracked.tracks.columns[: len(TRACK_COLUMNS)]) == list(TRACK_COLUMNS)
    assert list(tracked.divisions.columns) == list(DIVISION_COLUMNS)
    assert list(tracked.t1.columns) == list(T1_COLUMNS)
    assert (tracked.t1["track_a"] < tracked.t1["track_b"]).all()
    assert set(tracked.t1["kind"]) <= {"gained", "lost"}
    assert tracked.tracks["track_id"].min() >= 1


def test_lambda_recovered_from_a_tracked_synthetic_movie():
    m = synthetic.proliferating_timelapse((300, 360), n_frames=10, seed=3, render=False)
    # synthetic cells divide without rounding up: confirm divisions by persistence
    res = track(m.labels, division_evidence="persistence")
    fit = stats.fit_sigma(stats.sigma_table(res.tracks, res.divisions))
    assert fit["success"]
    assert abs(fit["lambda"] - m.law["lambda"]) <= 2 * fit["lambda_se"]


# ----------------------------------------------------------------------------- T1


def _t1_tables(states, *, extra_tracks=()):
    """tracks + pairs for cells 1..4 over len(states) frames; states[t] = set of pairs."""
    rows = [(t, c, 0) for t in range(len(states)) for c in (1, 2, 3, 4)]
    rows += list(extra_tracks)
    tracks = pd.DataFrame(rows, columns=["frame", "track_id", "parent_track_id"])
    pairs = pd.DataFrame([(t, a, b) for t, s in enumerate(states) for a, b in sorted(s)],
                         columns=["frame", "track_a", "track_b"])
    return tracks, pairs


def test_t1_counts_a_persistent_exchange_once_each_way():
    before = {(1, 2), (1, 3), (2, 4), (3, 4), (1, 4)}
    after = {(1, 2), (1, 3), (2, 4), (3, 4), (2, 3)}
    tracks, pairs = _t1_tables([before, before, after, after, after])
    t1 = find_t1(tracks, pairs, persistence=2)
    assert t1.to_dict("records") == [
        {"frame": 2, "track_a": 1, "track_b": 4, "kind": "lost"},
        {"frame": 2, "track_a": 2, "track_b": 3, "kind": "gained"},
    ]


def test_t1_flicker_of_a_short_edge_is_not_counted():
    on = {(1, 2), (1, 4)}
    off = {(1, 2)}
    tracks, pairs = _t1_tables([on, on, off, on, on, on])
    assert len(find_t1(tracks, pairs, persistence=2)) == 0
    assert len(find_t1(tracks, pairs, persistence=1, blink=0)) == 2  # lost at 2, gained at 3
    # a lone loss undone within `blink` frames is an edge that went out of sight
    assert len(find_t1(tracks, pairs, persistence=1)) == 0


def test_t1_a_contact_made_by_a_cell_that_doubles_is_no_exchange():
    # cell 1 swallows its neighbour for four frames (a merge, or a track moved onto a larger
    # cell): its area doubles, it touches 4 across the cell it took in, then it is back.
    # Persistent (and longer than `blink`), so the old rule counted a gain and a loss.
    near, far = {(1, 2), (2, 4)}, {(1, 2), (2, 4), (1, 4)}
    states = [near] * 3 + [far] * 4 + [near] * 3
    tracks, pairs = _t1_tables(states)
    area = np.full(len(tracks), 400.0)
    merged = (tracks["track_id"] == 1) & tracks["frame"].isin([3, 4, 5, 6])
    area[merged.to_numpy()] = 820.0
    with_area = tracks.assign(area=area)
    assert len(find_t1(tracks, pairs)) == 2  # without areas: gained at 3, lost at 7
    assert len(find_t1(with_area, pairs, area_jump=None)) == 2
    assert len(find_t1(with_area, pairs)) == 0
    # a cell growing by 1.3 x a frame (no jump) keeps the change
    grow = np.where(tracks["track_id"] == 1, 400.0 * 1.3 ** tracks["frame"], 400.0)
    assert len(find_t1(tracks.assign(area=grow), pairs)) == 2


def test_t1_change_at_the_end_cannot_be_confirmed():
    on, off = {(1, 2), (1, 4)}, {(1, 2)}
    tracks, pairs = _t1_tables([on, on, on, off])
    assert len(find_t1(tracks, pairs, persistence=2)) == 0
    assert len(find_t1(tracks, pairs, persistence=1)) == 1


def test_t1_a_division_is_never_a_neighbour_exchange():
    # cell 4 divides after frame 1 into 5 and 6; cell 1 touched 4, then touches 5 only
    rows = [(t, c, 0) for t in range(4) for c in (1, 2, 3)]
    rows += [(0, 4, 0), (1, 4, 0)] + [(t, d, 4) for t in (2, 3) for d in (5, 6)]
    tracks = pd.DataFrame(rows, columns=["frame", "track_id", "parent_track_id"])
    states = [{(1, 4), (2, 4), (1, 2)}, {(1, 4), (2, 4), (1, 2)},
              {(1, 5), (2, 6), (5, 6), (1, 2)}, {(1, 5), (2, 6), (5, 6), (1, 2)}]
    pairs = pd.DataFrame([(t, a, b) for t, s in enumerate(states) for a, b in sorted(s)],
                         columns=["frame", "track_a", "track_b"])
    assert len(find_t1(tracks, pairs, persistence=1)) == 0


def test_t1_loss_just_before_a_division_is_confirmed_through_the_daughters():
    # 1 loses 4 at frame 2; 4 divides after frame 2 into 5, 6; 1 touches neither later
    rows = [(t, c, 0) for t in range(5) for c in (1, 2, 3)]
    rows += [(t, 4, 0) for t in range(3)] + [(t, d, 4) for t in (3, 4) for d in (5, 6)]
    tracks = pd.DataFrame(rows, columns=["frame", "track_id", "parent_track_id"])
    states = [{(1, 4), (2, 4)}, {(1, 4), (2, 4)}, {(2, 4)}, {(2, 5), (5, 6)}, {(2, 5), (5, 6)}]
    pairs = pd.DataFrame([(t, a, b) for t, s in enumerate(states) for a, b in sorted(s)],
                         columns=["frame", "track_a", "track_b"])
    t1 = find_t1(tracks, pairs, persistence=3)
    assert t1.to_dict("records") == [{"frame": 2, "track_a": 1, "track_b": 4, "kind": "lost"}]


def _contact_tables(contacts):
    """tracks + pairs (with ``contact``) for cells 1..4; contacts[t] = {(a, b): px}."""
    tracks, _ = _t1_tables([set()] * len(contacts))
    pairs = pd.DataFrame([(t, a, b, c) for t, s in enumerate(contacts)
                          for (a, b), c in sorted(s.items()) if c > 0],
                         columns=["frame", "track_a", "track_b", "contact"])
    return tracks, pairs


def test_t1_both_halves_of_an_exchange_are_dated_at_the_middle_of_the_vertex():
    # (1, 4) is lost at frame 2, (2, 3) gained at frame 4; 1 and 4 each touch 2 and 3
    ring = {(1, 2), (1, 3), (2, 4), (3, 4)}
    states = [ring | {(1, 4)}] * 2 + [ring] * 2 + [ring | {(2, 3)}] * 3
    tracks, pairs = _t1_tables(states)
    t1 = find_t1(tracks, pairs, persistence=2)
    assert t1.to_dict("records") == [
        {"frame": 3, "track_a": 1, "track_b": 4, "kind": "lost"},
        {"frame": 3, "track_a": 2, "track_b": 3, "kind": "gained"},
    ]
    # more than 4 frames apart: two events, each at its own frame
    states = [ring | {(1, 4)}] * 2 + [ring] * 5 + [ring | {(2, 3)}] * 3
    t1 = find_t1(*_t1_tables(states), persistence=2)
    assert t1[["frame", "kind"]].to_dict("records") == [
        {"frame": 2, "kind": "lost"}, {"frame": 7, "kind": "gained"}]
    # a loss and a gain of cells that do not form a quartet are not paired
    other = [{(1, 2), (1, 4), (3, 5)}] * 2 + [{(1, 2), (3, 5)}] * 2 + [{(1, 2), (3, 5), (2, 3)}] * 3
    tracks, pairs = _t1_tables(other, extra_tracks=[(t, 5, 0) for t in range(7)])
    t1 = find_t1(tracks, pairs, persistence=2)
    assert t1[["frame", "kind"]].to_dict("records") == [
        {"frame": 2, "kind": "lost"}, {"frame": 4, "kind": "gained"}]


def test_t1_gain_in_the_last_frame_counts_as_the_other_half_of_a_confirmed_loss():
    ring = {(1, 2), (1, 3), (2, 4), (3, 4)}
    # (1, 4) lost at frame 2 and held; (2, 3) appears only in the last frame (4)
    states = [ring | {(1, 4)}] * 2 + [ring] * 2 + [ring | {(2, 3)}]
    t1 = find_t1(*_t1_tables(states), persistence=2)
    assert t1.to_dict("records") == [
        {"frame": 3, "track_a": 1, "track_b": 4, "kind": "lost"},
        {"frame": 3, "track_a": 2, "track_b": 3, "kind": "gained"}]
    # alone (no loss it could complete), a gain in the last frame cannot be confirmed
    states = [ring] * 4 + [ring | {(2, 3)}]
    assert len(find_t1(*_t1_tables(states), persistence=2)) == 0
    # nor can two unconfirmed halves confirm each other
    states = [ring | {(1, 4)}] * 4 + [ring | {(2, 3)}]
    assert len(find_t1(*_t1_tables(states), persistence=2)) == 0


def test_t1_an_exchange_is_not_paired_with_a_daughter_born_after_the_loss():
    # (1, 4) lost at frame 2; cell 3 divides at frame 3 into 5 and 6; (2, 5) gained at 4
    rows = [(t, c, 0) for t in range(7) for c in (1, 2, 4)]
    rows += [(t, 3, 0) for t in range(3)] + [(t, d, 3) for t in range(3, 7) for d in (5, 6)]
    tracks = pd.DataFrame(rows, columns=["frame", "track_id", "parent_track_id"])
    ring = [{(1, 2), (1, 3), (2, 4), (3, 4), (1, 4)}] * 2 + [{(1, 2), (1, 3), (2, 4), (3, 4)}]
    later = {(1, 2), (1, 5), (2, 4), (4, 5), (5, 6)}
    states = ring + [later] + [later | {(2, 5)}] * 3
    pairs = pd.DataFrame([(t, a, b) for t, st in enumerate(states) for a, b in sorted(st)],
                         columns=["frame", "track_a", "track_b"])
    t1 = find_t1(tracks, pairs, persistence=2)
    assert t1[["frame", "track_a", "track_b", "kind"]].to_dict("records") == [
        {"frame": 2, "track_a": 1, "track_b": 4, "kind": "lost"},
        {"frame": 4, "track_a": 2, "track_b": 5, "kind": "gained"}]


def test_t1_an_edge_out_of_sight_for_a_few_frames_is_no_change_unless_others_meet():
    ring = {(1, 2), (1, 3), (2, 4), (3, 4)}
    on, off = ring | {(1, 4)}, ring
    # (1, 4) gone for 3 frames, nobody else meets: no change with blink >= 3
    states = [on] * 2 + [off] * 3 + [on] * 3
    tracks, pairs = _t1_tables(states)
    assert len(find_t1(tracks, pairs, persistence=2)) == 0
    assert len(find_t1(tracks, pairs, persistence=2, blink=2)) == 2
    # the same, but (2, 3) meets while (1, 4) is apart: two exchanges, all four changes
    states = [on] * 2 + [off | {(2, 3)}] * 3 + [on] * 3
    t1 = find_t1(*_t1_tables(states), persistence=2)
    assert t1["kind"].tolist() == ["lost", "gained", "gained", "lost"]
    with pytest.raises(InputError, match="blink must be a whole number of frames"):
        find_t1(tracks, pairs, blink=-1)


def test_t1_min_edge_ignores_a_blinking_short_contact_and_dates_a_gain_early():
    blink = [0, 0, 1, 0, 2, 0, 0]
    tracks, pairs = _contact_tables([{(1, 2): 5, (1, 3): c} for c in blink])
    assert len(find_t1(tracks, pairs, persistence=1, blink=0)) == 4
    assert len(find_t1(tracks, pairs, persistence=1, blink=0, min_edge=3)) == 0
    grow = [0, 0, 1, 2, 4, 5, 5]
    tracks, pairs = _contact_tables([{(1, 2): 5, (1, 3): c} for c in grow])
    assert find_t1(tracks, pairs, persistence=2, min_edge=3).to_dict("records") == [
        {"frame": 2, "track_a": 1, "track_b": 3, "kind": "gained"}]
    shrink = [6, 4, 2, 1, 0, 0, 0]
    tracks, pairs = _contact_tables([{(1, 2): 5, (1, 3): c} for c in shrink])
    assert find_t1(tracks, pairs, persistence=2, min_edge=3).to_dict("records") == [
        {"frame": 4, "track_a": 1, "track_b": 3, "kind": "lost"}]
    with pytest.raises(InputError, match="min_edge must be a whole number of pixels"):
        find_t1(tracks, pairs, min_edge=0)


def test_t1_contact_under_min_edge_does_not_confirm_a_gain():
    # a contact of 1-2 px for two frames and one frame of a 4 px edge, then apart: the edge
    # was seen once; dated from the first contact it would have held 3 frames
    tracks, pairs = _contact_tables([{(1, 2): 5, (1, 3): c} for c in [0, 0, 1, 2, 4, 0, 0, 0]])
    assert len(find_t1(tracks, pairs, persistence=2, blink=0, min_edge=3)) == 0
    tracks, pairs = _contact_tables([{(1, 2): 5, (1, 3): c} for c in [0, 0, 1, 2, 4, 4, 0, 0]])
    assert find_t1(tracks, pairs, persistence=2, blink=0, min_edge=3)[
        ["frame", "kind"]].to_dict("split")["data"] == [[2, "gained"], [6, "lost"]]


def test_t1_on_synthetic_tissue_agrees_with_truth_within_a_frame(movie, tracked):
    mp = movie.tracks[["frame", "label", "track_id"]].merge(
        tracked.tracks[["frame", "label", "track_id"]], on=["frame", "label"],
        suffixes=("_g", "_r"))
    r2g = dict(zip(zip(mp["frame"], mp["track_id_r"], strict=True), mp["track_id_g"],
                   strict=True))
    border = set(zip(movie.tracks.loc[movie.tracks["is_border"], "frame"],
                     movie.tracks.loc[movie.tracks["is_border"], "track_id"], strict=True))

    def interior(f, a, b):
        return not any((g, x) in border for g in (f - 1, f) for x in (a, b))

    truth = {(e.frame + d, e.track_a, e.track_b, e.kind) for e in movie.t1.itertuples()
             for d in (-1, 0, 1) if interior(e.frame, e.track_a, e.track_b)}
    found = []
    for e in track(movie.labels, persistence=1).t1.itertuples():
        a, b = sorted((r2g[(e.frame, e.track_a)], r2g[(e.frame, e.track_b)]))
        if interior(e.frame, a, b):
            found.append((e.frame, a, b, e.kind) in truth)
    assert len(found) >= 10
    # pixel contacts resolve edges shorter than ~1 px differently from the exact geometry
    assert np.mean(found) >= 0.5


def test_a_n_from_tracked_t1_has_counts(tracked):
    a_n = stats.a_n_table(tracked.tracks, tracked.t1)
    assert a_n["gains"].sum() + a_n["losses"].sum() > 0


# ----------------------------------------------------------------------------- errors


def test_single_frame_is_an_error():
    a, _ = _split_left_right()
    with pytest.raises(InputError, match="need >= 2 frames"):
        track(a)
    with pytest.raises(InputError, match="only 1 frame"):
        track([a])
    with pytest.raises(InputError, match="no frames"):
        track([])


def test_frames_of_different_shapes_are_an_error():
    a, b = _split_left_right()
    with pytest.raises(InputError, match=r"frame 1\) has shape .* all frames"):
        track([a, b[:-2]])


def test_bad_stack_shape_and_options_are_errors():
    a, b = _split_left_right()
    with pytest.raises(InputError, match="must be a \\(T, Y, X\\) label stack"):
        track(np.zeros((2, 2, 3, 4), int))
    with pytest.raises(InputError, match="min_iou must be"):
        track([a, b], min_iou=0)
    with pytest.raises(InputError, match="division_coverage must be in"):
        track([a, b], division_coverage=1.5)
    with pytest.raises(InputError, match="persistence must be a whole number"):
        track([a, b], persistence=0)
    with pytest.raises(InputError, match="unknown frame_ids"):
        track([a, b], frame_ids="labels")
    with pytest.raises(InputError, match="background label must be >= 0"):
        track([a, b], background=-1)
    with pytest.raises(InputError, match="non-integer dtype"):
        track([a.astype(float) + 0.5, b])
    with pytest.raises(InputError, match="pairs lacks column"):
        find_t1(pd.DataFrame({"frame": [], "track_id": [], "parent_track_id": []}),
                pd.DataFrame({"frame": []}))


@pytest.fixture(scope="module")
def wing_disc(shared_data):
    """The projected wing-disc movie and its tracking from ``segment_stack`` (temporal)."""
    tifffile = pytest.importorskip("tifffile")
    from segtopo.segment import segment_stack

    path = Path(shared_data) / "wing_disc_16bit_timelapse" / "derived_ProjIm_TYX.tif"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    img = tifffile.imread(path)
    return img, track(segment_stack(img))


@pytest.mark.realdata
def test_wing_disc_timelapse_has_few_divisions(wing_disc):
    _, res = wing_disc
    assert res.tracks["frame"].nunique() == 11
    links = res.drift["links"].to_numpy()
    cells = res.tracks.groupby("frame").size().to_numpy()[:-1]
    assert np.all(links >= 0.85 * cells)  # most cells are followed frame to frame
    # "a handful" of false divisions over 11 frames among interior mothers; cells cut by
    # the image edge (whose visible part changes as the tissue drifts) add more, flagged
    # mother_is_border and left out of sigma_n
    interior = res.divisions[~res.divisions["mother_is_border"]]
    assert len(interior) <= 5  # 2 observed: the visible division and 1 unverified
    assert len(res.divisions) <= 22  # 18 observed, 16 of border mothers


@pytest.mark.realdata
def test_wing_disc_visible_division_is_found(wing_disc):
    # the upper daughter has no visible membrane towards its neighbour in frame 9; the
    # temporal step of segment_stack splits it back because its mother was seen rounded
    from segtopo.segment import segment_stack

    img, res = wing_disc
    d = res.divisions
    near = d[d["frame"].between(7, 9) & (np.hypot(d["y"] - 56, d["x"] - 120) < 25)]
    assert len(near) >= 1
    # frame by frame it is lost
    d0 = track(segment_stack(img, temporal=False)).divisions
    assert not (d0["frame"].between(7, 9) & (np.hypot(d0["y"] - 56, d0["x"] - 120) < 25)).any()
    assert len(d) - len(near) <= len(d0)  # and no false division is added


def _quartet(rl, rr, n=40):
    """Four cells around a short vertical edge at column n // 2: the left cells meet at row
    rl, the right ones at row rr (rl < rr: top-right and bottom-left share rr - rl - 1 px;
    rl == rr: the four meet at a membrane cross; rl > rr: top-left and bottom-right)."""
    y, x = np.mgrid[:n, :n]
    c = n // 2
    r = np.where(x < c, rl, rr)
    lab = np.where(x < c, np.where(y < r, 1, 3), np.where(y < r, 2, 4)).astype(np.uint16)
    lab[(y == r) | ((x == c) & (y >= min(rl, rr)) & (y <= max(rl, rr)))] = 0
    return lab


def test_t1_an_edge_at_a_four_cell_vertex_for_longer_than_blink_is_no_change():
    from segtopo.topology import vertex_pairs

    edge, cross = _quartet(18, 22), _quartet(20, 20)
    assert vertex_pairs(cross).to_dict("list") == {"label_a": [1, 2], "label_b": [4, 3]}
    assert len(vertex_pairs(edge)) == 0
    # top-right and bottom-left share 3 px, then only a vertex for 5 frames, then the edge
    res = track(np.stack([edge] * 3 + [cross] * 5 + [edge] * 4))
    assert len(res.t1) == 0
    assert len(res.vertices) == 10  # 2 pairs in each of the 5 frames of the cross
    # without the vertex relation the vertex reads as a loss and a regain 5 frames apart
    assert len(find_t1(res.tracks, res.pairs)) == 2
    # an exchange through the same vertex is still one, dated at its middle
    res = track(np.stack([edge] * 4 + [cross] * 2 + [_quartet(22, 18)] * 6))
    assert res.t1[["frame", "kind"]].to_dict("records") == [
        {"frame": 5, "kind": "gained"}, {"frame": 5, "kind": "lost"}]


def test_t1_a_state_seen_for_fewer_frames_than_persistence_between_vertex_frames_is_none():
    # top-right and bottom-left share an edge, meet at a vertex for 3 frames, the other pair
    # shares an edge for one frame, the vertex again, then the first edge is back: the new
    # state was seen in one frame only, the vertex frames show neither state
    edge, cross, other = _quartet(18, 22), _quartet(20, 20), _quartet(22, 18)
    res = track(np.stack([edge] * 3 + [cross] * 3 + [other] + [cross] + [edge] * 4))
    assert len(res.t1) == 0
    # with persistence 1 one frame suffices: two exchanges (as persistence 2 found when it
    # counted frames from the date, the vertex's first frame, instead of frames seen)
    assert len(find_t1(res.tracks, res.pairs, vertices=res.vertices, persistence=1)) == 4
    # seen in 2 frames, the exchange holds (then undone by the second one, 5 frames on)
    res = track(np.stack([edge] * 3 + [cross] * 3 + [other] * 2 + [cross] + [edge] * 4))
    assert res.t1[["frame", "track_a", "track_b", "kind"]].to_dict("split")["data"] == [
        [5, 1, 4, "gained"], [5, 2, 3, "lost"], [9, 1, 4, "lost"], [9, 2, 3, "gained"]]


def test_a_ctc_folder_takes_the_vertex_relation_too(tmp_path):
    # `segtopo track` on a CTC folder (lineage_to_dir) must judge neighbour changes as
    # track() does: a vertex held for 5 frames is no loss and regain
    from segtopo import lineage
    from segtopo.track import lineage_to_dir

    edge, cross = _quartet(18, 22), _quartet(20, 20)
    frames = [edge] * 3 + [cross] * 5 + [edge] * 4
    tracks = pd.DataFrame([{"frame": t, "label": k, "track_id": k, "parent_track_id": 0}
                           for t in range(len(frames)) for k in (1, 2, 3, 4)])
    lineage.write_ctc(tmp_path / "gt", frames, tracks, ground_truth=True)
    res = lineage_to_dir(tmp_path / "gt", tmp_path / "out", figures=False)
    assert len(res.t1) == 0
    assert len(find_t1(res.tracks, res.pairs)) == 2  # without the vertex relation


def test_vertex_pairs_never_pair_a_cell_with_the_background_label():
    from segtopo.topology import vertex_pairs

    cross = _quartet(20, 20)
    lab = np.where(cross == 4, 9, cross).astype(np.uint16)  # the bottom-right cell is outside
    got = vertex_pairs(lab, background=9)
    assert got.to_dict("list") == {"label_a": [2], "label_b": [3]}
