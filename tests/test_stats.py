import numpy as np
import pandas as pd
import pytest

from segtopo import stats
from segtopo._validate import InputError


def cells_from(ns, border=None, frame=0):
    ns = np.asarray(ns)
    return pd.DataFrame({"frame": frame, "label": np.arange(1, ns.size + 1), "n_neighbors": ns,
                         "is_border": np.zeros(ns.size, bool) if border is None else border,
                         "area": 100 + 10 * (ns - 6)})


def test_cedh_counts_fractions_and_intervals():
    cells = cells_from([4, 5, 5, 6, 6, 6, 7, 3, 10], border=[0, 0, 0, 0, 0, 0, 0, 0, 1])
    t = stats.cedh(cells)
    pooled = t[t.frame == -1].set_index("n_neighbors")
    assert list(pooled.index) == [3, 4, 5, 6, 7, 8, 9]  # widened to 3, border 10 left out
    assert pooled["count"].sum() == 8
    assert pooled.fraction[6] == pytest.approx(3 / 8)
    assert (pooled.ci_low <= pooled.fraction).all() and (pooled.fraction <= pooled.ci_high).all()
    lo, hi = stats.wilson_interval(3, 8)
    assert pooled.ci_low[6] == pytest.approx(lo) and pooled.ci_high[6] == pytest.approx(hi)


def test_wilson_interval_known_value():
    lo, hi = stats.wilson_interval(10, 100)
    assert lo == pytest.approx(0.0552, abs=1e-4) and hi == pytest.approx(0.1744, abs=1e-4)


def test_cedh_per_frame_and_pooled():
    a = cells_from([5, 6, 6, 7], frame=0)
    b = cells_from([6, 6], frame=3)
    t = stats.cedh(pd.concat([a, b]))
    assert set(t.frame) == {0, 3, -1}
    assert t[(t.frame == 3) & (t.n_neighbors == 6)].fraction.item() == 1.0
    assert t[(t.frame == -1) & (t.n_neighbors == 6)].fraction.item() == pytest.approx(4 / 6)


def test_cedh_fixed_classes_keep_fractions_over_all_cells():
    t = stats.cedh(cells_from([3, 6, 6, 6]), classes=(4, 9))
    pooled = t[t.frame == -1].set_index("n_neighbors")
    assert list(pooled.index) == [4, 5, 6, 7, 8, 9]
    assert pooled.fraction[6] == pytest.approx(0.75)


def test_cedh_needs_the_columns():
    with pytest.raises(InputError, match="lacks column"):
        stats.cedh(pd.DataFrame({"n_neighbors": [6]}))


def test_lewis_law_recovers_a_linear_area_law():
    ns = np.repeat(np.arange(3, 10), 50)  # mean 6, as Lewis's law assumes
    cells = cells_from(ns)
    cells["area"] = 100 * (1 + 0.2 * (ns - 6))
    fit = stats.fit_lewis(stats.lewis_law(cells))
    assert fit["slope"] == pytest.approx(0.2, rel=1e-9)


def test_aboav_weaire_on_a_hexagonal_lattice_neighbourhood():
    # a 7-cell flower: centre hexagon, six neighbours with 3 contacts each (all border)
    cells = pd.DataFrame({"label": np.arange(1, 8), "n_neighbors": [6, 3, 3, 3, 3, 3, 3],
                          "is_border": [False] + [True] * 6})
    pairs = pd.DataFrame({"label_a": [1] * 6 + [2, 3, 4, 5, 6, 2],
                          "label_b": [2, 3, 4, 5, 6, 7, 3, 4, 5, 6, 7, 7]})
    table, fit = stats.aboav_weaire(cells, pairs)
    assert table.set_index("n_neighbors").m[6] == 3.0


def simulated_tracks(lam, a, n_cells=4000, n_frames=30, seed=0):
    """Cells with a class drawn each frame; an n-sided cell divides w.p. a*exp(lam*n)."""
    rng = np.random.default_rng(seed)
    ids = np.arange(1, n_cells + 1)
    parents = np.zeros(n_cells, np.int64)
    next_id = n_cells + 1
    rows = []
    for t in range(n_frames):
        n = rng.integers(4, 10, ids.size)
        rows.append(pd.DataFrame({"frame": t, "track_id": ids, "parent_track_id": parents,
                                  "n_neighbors": n, "is_border": False}))
        divide = rng.random(ids.size) < a * np.exp(lam * n)
        k = int(divide.sum())
        daughters = np.arange(next_id, next_id + 2 * k)
        next_id += 2 * k
        ids, parents = (np.concatenate([ids[~divide], daughters]),
                        np.concatenate([parents[~divide], np.repeat(ids[divide], 2)]))
    return pd.concat(rows, ignore_index=True)


def test_sigma_fit_recovers_the_exponential_law():
    tracks = simulated_tracks(0.9, 2e-5, n_cells=20000)
    sigma = stats.sigma_table(tracks, frame_interval=600)
    assert (sigma.cells > 0).all()
    fit = stats.fit_sigma(sigma)
    assert fit["success"]
    assert abs(fit["lambda"] - 0.9) < 3 * fit["lambda_se"]
    assert fit["lambda_ci_low"] < 0.9 < fit["lambda_ci_high"]
    assert fit["A"] == pytest.approx(2e-5, rel=0.5)
    assert sigma.rate_per_hour.iloc[-1] == pytest.approx(sigma.fraction.iloc[-1] * 6)


def test_sigma_counts_trials_and_divisions_exactly():
    tracks = pd.DataFrame({
        "frame":           [0, 1, 0, 1, 2, 2, 0],
        "track_id":        [1, 1, 2, 2, 3, 4, 5],
        "parent_track_id": [0, 0, 0, 0, 2, 2, 0],
        "n_neighbors":     [6, 7, 5, 6, 5, 5, 6],
        "is_border":       [False] * 7,
    })
    sigma = stats.sigma_table(tracks).set_index("n_neighbors")
    # trials: track1 f0 (6, continues); track2 f0 (5, continues), f1 (6, divides);
    # track1 f1 and tracks 3-5 have no observed fate (end of movie or track ends)
    assert sigma.cells[6] == 2 and sigma.divisions[6] == 1
    assert sigma.cells[5] == 1 and sigma.divisions[5] == 0
    assert sigma.cells[7] == 0
    back2 = stats.sigma_table(tracks, lookback=2).set_index("n_neighbors")
    assert back2.divisions[5] == 1  # class taken one frame earlier


def test_sigma_fit_reports_failure_instead_of_inventing_lambda():
    sigma = pd.DataFrame({"n_neighbors": [5, 6, 7], "cells": [10, 10, 10],
                          "divisions": [0, 0, 0]})
    fit = stats.fit_sigma(sigma)
    assert not fit["success"] and np.isnan(fit["lambda"]) and "no divisions" in fit["message"]
    one_end = sigma.assign(divisions=[0, 0, 40])  # lambda would diverge: one class
    assert "in 1 polygon class" in stats.fit_sigma(one_end)["message"]


def test_a_n_counts_gains_and_losses_per_cell_frame():
    tracks = pd.DataFrame({
        "frame": [0, 1, 0, 1, 0, 1, 0, 1],
        "track_id": [1, 1, 2, 2, 3, 3, 4, 4],
        "parent_track_id": 0,
        "n_neighbors": [6, 7, 6, 5, 5, 6, 7, 6],
        "is_border": False,
    })
    t1 = pd.DataFrame({"frame": [1, 1], "track_a": [1, 2], "track_b": [3, 4],
                       "kind": ["gained", "lost"]})
    a = stats.a_n_table(tracks, t1).set_index("n_neighbors")
    assert a.cells[6] == 2 and a.gains[6] == 1 and a.losses[6] == 1
    assert a.a_plus[5] == 1.0 and a.a_minus[7] == 1.0
    ok = a.dropna()
    assert (ok.a_plus_ci_low <= ok.a_plus).all() and (ok.a_plus <= ok.a_plus_ci_high).all()


def test_a_n_rejects_unknown_kinds():
    tracks = pd.DataFrame({"frame": [0], "track_id": [1], "parent_track_id": [0],
                           "n_neighbors": [6], "is_border": [False]})
    with pytest.raises(InputError, match="kind must be"):
        stats.a_n_table(tracks, pd.DataFrame({"frame": [1], "track_a": [1], "track_b": [2],
                                              "kind": ["swapped"]}))


def test_duplicate_track_frames_are_an_error():
    tracks = pd.DataFrame({"frame": [0, 0], "track_id": [1, 1], "parent_track_id": [0, 0],
                           "n_neighbors": [6, 6], "is_border": [False, False]})
    with pytest.raises(InputError, match="appears twice"):
        stats.sigma_table(tracks)


def test_sigma_fit_refuses_too_few_divisions_and_says_why():
    cells = [400, 900, 1200, 600, 200]
    sigma = pd.DataFrame({"n_neighbors": [4, 5, 6, 7, 8], "cells": cells,
                          "divisions": [0, 0, 1, 0, 0]})
    fit = stats.fit_sigma(sigma)
    assert fit["success"] is False and np.isnan(fit["lambda"]) and np.isnan(fit["lambda_se"])
    assert "too few divisions" in fit["message"]
    assert "1 division in 1 polygon class" in fit["message"]
    assert fit["n_divisions"] == 1 and fit["classes_with_divisions"] == 1
    # enough divisions but in two classes only
    two = sigma.assign(divisions=[0, 0, 12, 8, 0])
    fit = stats.fit_sigma(two)
    assert not fit["success"] and "in 2 polygon classes" in fit["message"]
    # the minimum itself fits
    ok = sigma.assign(divisions=[0, 3, 6, 4, 2])
    assert stats.fit_sigma(ok)["success"]
    assert not stats.fit_sigma(ok, min_divisions=16)["success"]


def test_sigma_fit_of_a_two_frame_movie_says_that_no_interval_is_left():
    # two frames: the one interval is the last, left out (censor=1, the default with
    # confirmed divisions), so the sigma table is empty; the message used to say "fewer
    # than two polygon classes have cells"
    tracks = pd.DataFrame({"frame": [0, 0, 1, 1], "track_id": [1, 2, 1, 2],
                           "parent_track_id": 0, "n_neighbors": [5, 6, 5, 6],
                           "is_border": False})
    sigma = stats.sigma_table(tracks, censor=1)
    assert int(sigma["cells"].sum()) == 0
    fit = stats.fit_sigma(sigma)
    assert not fit["success"] and "at risk of dividing" in fit["message"]
    assert "last frame" in fit["message"]


@pytest.mark.parametrize("kw", [{"min_divisions": 0}, {"min_classes": 1},
                                {"min_divisions": 2.5}, {"min_classes": True}])
def test_sigma_fit_minimum_options_are_checked(kw):
    sigma = pd.DataFrame({"n_neighbors": [5, 6, 7], "cells": [10, 10, 10],
                          "divisions": [1, 2, 3]})
    with pytest.raises(InputError, match="must be a whole number"):
        stats.fit_sigma(sigma, **kw)


def test_sigma_counts_confirmed_divisions_only_and_censors_the_end():
    # track 2 divides into 3, 4 after frame 1; track 5 "divides" into 6, 7 (unconfirmed)
    tracks = pd.DataFrame({
        "frame":           [0, 1, 2, 3, 0, 1, 2, 3, 2, 3, 0, 1, 2, 3, 2, 3],
        "track_id":        [1, 1, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7],
        "parent_track_id": [0, 0, 0, 0, 0, 0, 2, 2, 2, 2, 0, 0, 5, 5, 5, 5],
        "n_neighbors":     6,
        "is_border":       False,
    })
    divisions = pd.DataFrame({"frame": [2, 2], "parent_track_id": [2, 5],
                              "daughter_a": [3, 6], "daughter_b": [4, 7],
                              "confirmed": [True, False]})
    plain = stats.sigma_table(tracks).set_index("n_neighbors")
    assert plain.divisions[6] == 2
    sig = stats.sigma_table(tracks, divisions, censor=0).set_index("n_neighbors")
    # trials: track 1 f0-2, track 2 f0-1, track 5 f0 (its last frame is no trial), 3/4/6/7 f2
    assert sig.divisions[6] == 1 and sig.cells[6] == 3 + 2 + 1 + 4
    # default censor = 1: the last interval (2 -> 3) is no trial for anyone
    cen = stats.sigma_table(tracks, divisions).set_index("n_neighbors")
    assert cen.divisions[6] == 1 and cen.cells[6] == 2 + 2 + 1
    with pytest.raises(InputError, match="censor must be"):
        stats.sigma_table(tracks, divisions, censor=-1)


def _rounding_mother_tracks():
    """Track 1 grows over her last 3 frames (100 -> 200, 250, 300 px) and reads 7 sides
    then (a rounded cell's short edges lost), 5 before; track 2 an ordinary 7-sided cell
    that goes on; tracks 3, 4 her daughters."""
    return pd.DataFrame({
        "frame":           [0, 1, 2, 3, 4, 5] + [0, 1, 2, 3, 4, 5, 6] + [6, 6],
        "track_id":        [1] * 6 + [2] * 7 + [3, 4],
        "parent_track_id": [0] * 13 + [1, 1],
        "n_neighbors":     [5, 5, 5, 7, 7, 7] + [7] * 7 + [5, 5],
        "area":            [100, 104, 98, 200, 250, 300] + [100] * 7 + [150, 150],
        "is_border":       False,
    })


def test_sigma_auto_lookback_counts_a_rounded_mother_before_she_rounded():
    tracks = _rounding_mother_tracks()
    last = stats.sigma_table(tracks, lookback=1).set_index("n_neighbors")
    assert last.divisions[7] == 1 and last.divisions[5] == 0
    auto = stats.sigma_table(tracks, lookback="auto").set_index("n_neighbors")
    # her last frame before the growth is frame 2 (98 <= 0.6 x 300 < 200): she divides as
    # a 5-sided cell, and her rounding frames 3, 4 are trials of class 5 too
    assert auto.divisions[5] == 1 and auto.divisions[7] == 0
    assert auto.cells[5] == 6 and auto.cells[7] == 6
    # a mother that does not grow counts in her last frame, as with lookback 1
    flat = tracks.assign(area=100)
    pd.testing.assert_frame_equal(stats.sigma_table(flat, lookback="auto"),
                       stats.sigma_table(flat, lookback=1))


def test_sigma_auto_lookback_walk_stays_in_the_mother_track():
    # the mother's track starts when she is already rounded: no frame before, her own class
    tracks = _rounding_mother_tracks()
    short = tracks[(tracks.track_id != 1) | (tracks.frame >= 4)]
    auto = stats.sigma_table(short, lookback="auto").set_index("n_neighbors")
    assert auto.divisions[7] == 1


@pytest.mark.parametrize("bad", [0, "last", 1.5, True])
def test_sigma_lookback_rejects_bad_values(bad):
    with pytest.raises(InputError, match="lookback"):
        stats.sigma_table(_rounding_mother_tracks(), lookback=bad)


def test_sigma_auto_lookback_needs_areas():
    with pytest.raises(InputError, match="area"):
        stats.sigma_table(_rounding_mother_tracks().drop(columns="area"), lookback="auto")
