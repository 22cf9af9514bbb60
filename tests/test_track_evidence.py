"""Division evidence: enlarged mothers, daughters that merge back, confidence, confirmed."""

import pandas as pd
import pytest

from segtopo._validate import InputError
from segtopo.track.evidence import division_evidence


def _movie(mother_area, *, merge_back=False, n_frames=5, split=2, grown_from=None):
    """Ten ordinary cells of 400 px plus a mother (track 1) dividing into 2 and 3 at ``split``.

    The mother grows over two frames (``grown_from`` the frame before her last; default
    half-way from 400 px), as a rounding cell does.
    """
    rows = []
    before = (400 + mother_area) // 2 if grown_from is None else grown_from
    for t in range(n_frames):
        for k in range(10, 20):
            rows.append((t, k, 400))
        if t < split:
            rows.append((t, 1, mother_area if t == split - 1 else
                         before if t == split - 2 else 400))
        else:
            half = mother_area // 2
            if merge_back and t > split:
                rows.append((t, 2, mother_area))
            else:
                rows += [(t, 2, half), (t, 3, half)]
    tracks = pd.DataFrame(rows, columns=["frame", "track_id", "area"]).assign(is_border=False)
    divisions = pd.DataFrame({"frame": [split], "parent_track_id": [1], "daughter_a": [2],
                              "daughter_b": [3]})
    return tracks, divisions


def test_an_enlarged_mother_whose_daughters_stay_apart_is_confirmed():
    tracks, divisions = _movie(1200)
    d = division_evidence(tracks, divisions)
    assert d["enlargement"].iloc[0] == pytest.approx(3.0)
    assert d["confirmed"].iloc[0] and not d["merged_back"].iloc[0]
    assert 0.7 <= d["confidence"].iloc[0] <= 1
    assert list(d.columns[-4:]) == ["enlargement", "merged_back", "confidence", "confirmed"]


def test_an_ordinary_cell_split_in_two_is_not_a_mitosis():
    tracks, divisions = _movie(420)
    d = division_evidence(tracks, divisions, evidence="mitotic")
    assert not d["confirmed"].iloc[0] and d["enlargement"].iloc[0] < 1.1
    # without the mitotic requirement (cells that do not round up) it counts
    assert division_evidence(tracks, divisions, evidence="persistence")["confirmed"].iloc[0]


def test_daughters_that_merge_back_are_flicker_not_a_division():
    tracks, divisions = _movie(1200, merge_back=True)
    d = division_evidence(tracks, divisions)
    assert d["merged_back"].iloc[0] and not d["confirmed"].iloc[0]
    assert d["confidence"].iloc[0] < 0.5
    # persistence 1 looks at the division frame only: nothing to merge back into
    assert division_evidence(tracks, divisions, persistence=1)["confirmed"].iloc[0]


def test_a_mother_that_doubled_in_one_frame_took_a_neighbour_in():
    # 400 -> 1200 px in one frame: two cells merged by the segmentation, not a rounding
    tracks, divisions = _movie(1200, grown_from=400)
    d = division_evidence(tracks, divisions, evidence="mitotic")
    assert d["enlargement"].iloc[0] == pytest.approx(3.0) and not d["confirmed"].iloc[0]
    # growing 1.9 x in the last frame is still a rounding
    d = division_evidence(*_movie(1200, grown_from=632), evidence="mitotic")
    assert d["confirmed"].iloc[0]


def test_a_daughter_lost_while_her_sister_keeps_her_size_did_not_merge_back():
    tracks, divisions = _movie(1200)
    big = (tracks["track_id"] == 2) & (tracks["frame"] >= 2)
    tracks.loc[big, "area"] = 1000  # uneven daughters: 1000 and 200 px
    tracks.loc[(tracks["track_id"] == 3), "area"] = 200
    # the small one vanishes after the division frame (leaves the view, or her track is
    # lost); the big one alone holds >= 75 % of both, but she did not take the other's area
    tracks = tracks[~((tracks["track_id"] == 3) & (tracks["frame"] > 2))].copy()
    d = division_evidence(tracks, divisions)
    assert not d["merged_back"].iloc[0] and d["confirmed"].iloc[0]
    tracks.loc[big & (tracks["frame"] > 2), "area"] = 1200  # she took it: merged back
    assert division_evidence(tracks, divisions)["merged_back"].iloc[0]


def test_a_division_into_the_last_frame_is_judged_on_what_the_movie_shows():
    tracks, divisions = _movie(1200, n_frames=3, split=2)
    d = division_evidence(tracks, divisions)
    assert d["confirmed"].iloc[0]
    assert division_evidence(tracks, divisions, evidence="persistence")["confirmed"].iloc[0]


def test_auto_evidence_asks_for_rounding_only_in_movies_that_show_it():
    # one enlarged mother: the movie shows rounding, so the ordinary split does not count
    tracks, divisions = _movie(1200)
    small_t, small_d = _movie(420)
    split = small_t[small_t["track_id"] <= 3].assign(track_id=lambda t: t["track_id"] + 100)
    both_t = pd.concat([tracks, split], ignore_index=True)  # mother 101 -> 102 + 103
    both_d = pd.concat([divisions, small_d + [0, 100, 100, 100]], ignore_index=True)
    d = division_evidence(both_t, both_d)
    assert d.attrs["evidence"] == "mitotic"
    assert d["confirmed"].tolist() == [True, False]
    # no cell of the movie rounds up: daughters that persist are what confirms
    d = division_evidence(*_movie(420))
    assert d.attrs["evidence"] == "persistence" and d["confirmed"].iloc[0]


def test_no_divisions_gives_the_columns():
    tracks, divisions = _movie(1200)
    d = division_evidence(tracks, divisions.iloc[:0])
    assert len(d) == 0 and {"confidence", "confirmed"} <= set(d.columns)


@pytest.mark.parametrize("kw, match", [({"evidence": "round"}, "unknown division evidence"),
                                       ({"persistence": 0}, "whole number"),
                                       ({"min_enlargement": 0.5}, "min_enlargement")])
def test_bad_options_are_clear_errors(kw, match):
    tracks, divisions = _movie(1200)
    with pytest.raises(InputError, match=match):
        division_evidence(tracks, divisions, **kw)


def test_persistence_rejects_a_mother_shaped_like_two_cells_that_grew_in_one_frame():
    import numpy as np

    tracks, divisions = _movie(600, grown_from=400)  # 400 -> 600 px: grown 1.5 x
    disc = 2 * np.sqrt(np.pi * tracks["area"])  # the perimeter of a disc of that area
    tracks = tracks.assign(perimeter=disc)
    assert division_evidence(tracks, divisions, evidence="persistence")["confirmed"].iloc[0]
    # two discs side by side: circularity 4 pi A / P^2 = 0.5
    last = (tracks["track_id"] == 1) & (tracks["frame"] == 1)
    tracks.loc[last, "perimeter"] = disc[last] * np.sqrt(2)
    assert not division_evidence(tracks, divisions, evidence="persistence")["confirmed"].iloc[0]
    # the same shape without the growth is kept (a cell of that shape that divided)
    steady = tracks.copy()
    steady.loc[(steady["track_id"] == 1) & (steady["frame"] == 0), "area"] = 600
    assert division_evidence(steady, divisions, evidence="persistence")["confirmed"].iloc[0]


@pytest.mark.parametrize("grows, confirmed", [(True, True), (False, False)])
def test_a_daughter_lost_into_a_neighbour_that_grew_counts_as_seen(grows, confirmed):
    # persistence evidence: daughter 2 is gone the frame after the division; her neighbour
    # 10 (not her sister) took her area, so the segmentation merged them and the division
    # stands; a daughter that only vanishes (nobody grew) is not seen (control)
    tracks, divisions = _movie(800, n_frames=4, split=2)
    gone = (tracks["frame"] == 3) & (tracks["track_id"] == 2)
    tracks = tracks[~gone].copy()
    if grows:
        tracks.loc[(tracks["frame"] == 3) & (tracks["track_id"] == 10), "area"] = 800
    pairs = pd.DataFrame({"frame": [2, 2, 3], "track_a": [2, 2, 3], "track_b": [3, 10, 10],
                          "contact": [20, 15, 5]})
    d = division_evidence(tracks, divisions, pairs, evidence="persistence")
    assert not d["merged_back"].iloc[0]
    assert d["confirmed"].iloc[0] == confirmed
    # without the neighbour pairs nothing says where she went
    assert not division_evidence(tracks, divisions, evidence="persistence")["confirmed"].iloc[0]
