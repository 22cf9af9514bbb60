"""Tests of segtopo.compare: distances, maximum-likelihood fits, lambda test, AIC."""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from segtopo import compare as Cm
from segtopo import models as M
from segtopo._validate import InputError

PUBLISHED = np.array([3, 25, 45, 20, 5, 1]) / 99.0  # Gibson et al. pooled fractions, 4..9


def cedh_table(counts, classes=(4, 9), *, frames=None):
    """A table shaped like segtopo.stats.cedh: per-frame rows plus pooled frame -1."""
    n = np.arange(classes[0], classes[1] + 1)
    rows = []
    if frames is not None:
        for f, c in enumerate(frames):
            rows.append(pd.DataFrame({"frame": f, "n_neighbors": n, "count": c}))
    rows.append(pd.DataFrame({"frame": -1, "n_neighbors": n, "count": counts}))
    t = pd.concat(rows, ignore_index=True)
    t["fraction"] = t["count"] / t.groupby("frame")["count"].transform("sum")
    return t


def test_observed_counts_uses_pooled_rows():
    frames = [np.array([1, 2, 3, 4, 5, 6]), np.array([6, 5, 4, 3, 2, 1])]
    pooled = frames[0] + frames[1]
    t = cedh_table(pooled, frames=frames)
    cl, counts = Cm.observed_counts(t)
    np.testing.assert_array_equal(cl, np.arange(4, 10))
    np.testing.assert_array_equal(counts, pooled)
    no_pool = t[t.frame >= 0]
    np.testing.assert_array_equal(Cm.observed_counts(no_pool)[1], pooled)  # summed over frames
    no_frame = t[t.frame == -1].drop(columns="frame")
    np.testing.assert_array_equal(Cm.observed_counts(no_frame)[1], pooled)


def test_observed_counts_reads_csv(tmp_path):
    path = tmp_path / "cedh.csv"
    cedh_table(np.array([1, 2, 3, 4, 5, 6])).to_csv(path, index=False)
    cl, counts = Cm.observed_counts(path)
    assert counts.sum() == 21 and cl[0] == 4


def test_observed_counts_errors():
    t = cedh_table(np.array([1, 2, 3, 4, 5, 6]))
    with pytest.raises(InputError, match=r"no row for class\(es\) \[6\]"):
        Cm.observed_counts(t[t.n_neighbors != 6])
    with pytest.raises(InputError, match=r"no row for class\(es\) \[3\] of 3..9"):
        Cm.observed_counts(t, classes=(3, 9))
    with pytest.raises(InputError, match=r"outside the model range 4..8"):
        Cm.observed_counts(t, classes=(4, 8))
    with pytest.raises(InputError, match="lacks column.*count"):
        Cm.observed_counts(t.drop(columns="count"))
    with pytest.raises(InputError, match="must be >= 0"):
        Cm.observed_counts(cedh_table(np.array([1, -2, 3, 4, 5, 6])))
    with pytest.raises(InputError, match="all zero"):
        Cm.observed_counts(cedh_table(np.zeros(6)))
    with pytest.raises(InputError, match="NaN"):
        Cm.observed_counts(cedh_table(np.array([1, np.nan, 3, 4, 5, 6])))
    with pytest.raises(InputError, match="need classes"):
        Cm.observed_counts([1, 2, 3])


def test_distances_agree_with_scipy():
    counts = np.array([3, 40, 90, 50, 12, 5], dtype=float)
    p = M.solve("proliferation", lambda_=1.0).p
    d = Cm.distances(counts, p)
    n = counts.sum()
    chi2, chi_p = stats.chisquare(counts, n * p)
    g, g_p = stats.power_divergence(counts, n * p, lambda_="log-likelihood")
    assert d["chi2"] == pytest.approx(chi2, rel=1e-12)
    assert d["chi2_pvalue"] == pytest.approx(chi_p, rel=1e-9)
    assert d["g"] == pytest.approx(g, rel=1e-12)
    assert d["g_pvalue"] == pytest.approx(g_p, rel=1e-9)
    assert d["loglik"] == pytest.approx(stats.multinomial.logpmf(counts, n=n, p=p), rel=1e-12)
    assert d["l1"] == pytest.approx(np.abs(counts / n - p).sum())
    assert d["kl"] == pytest.approx(np.sum(counts / n * np.log(counts / n / p)))


def test_distances_of_a_perfect_model_are_zero_and_impossible_model_infinite():
    counts = np.array([10, 20, 30, 20, 10, 10.0])
    d = Cm.distances(counts, counts / counts.sum())
    assert d["l1"] == 0 and abs(d["kl"]) < 1e-15 and abs(d["g"]) < 1e-12
    assert d["g_pvalue"] == pytest.approx(1.0)
    gib = M.solve("gibson").p  # p_4 = 0 exactly
    d = Cm.distances(counts, gib)
    assert d["kl"] == np.inf and d["loglik"] == -np.inf and d["g_pvalue"] == 0.0


def test_fit_recovers_lambda_from_exact_expected_counts():
    p = M.solve("proliferation", lambda_=0.8).p
    fit = Cm.fit_model(5000 * p, classes=(4, 9))
    assert fit["parameter"] == "lambda"
    assert fit["value"] == pytest.approx(0.8, abs=1e-5)
    assert fit["ci_low"] < 0.8 < fit["ci_high"]
    assert fit["g"] < 1e-6


def test_profile_interval_is_where_the_likelihood_drops_by_chi2_over_two():
    rng = np.random.default_rng(1)
    p = M.solve("proliferation", lambda_=1.2).p
    counts = rng.multinomial(3000, p).astype(float)
    fit = Cm.fit_model(counts, classes=(4, 9))
    assert fit["ci_low"] < 1.2 < fit["ci_high"]

    def ll(lam):
        q = M.solve("proliferation", lambda_=lam).p
        return np.sum(counts * np.log(q))

    drop = ll(fit["value"]) - ll(fit["ci_low"]), ll(fit["value"]) - ll(fit["ci_high"])
    np.testing.assert_allclose(drop, stats.chi2.ppf(0.95, 1) / 2, atol=1e-5)
    assert fit["se"] == pytest.approx((fit["ci_high"] - fit["ci_low"]) / (2 * 1.959964), rel=1e-5)


def test_fit_t1_law_exponent():
    p = M.solve("t1", law="power", gamma=2.0).p
    fit = Cm.fit_model(10000 * p, "t1", classes=(4, 9))
    assert fit["parameter"] == "gamma"
    assert fit["value"] == pytest.approx(2.0, abs=1e-4)


def test_fit_of_published_cedh_favours_sigma_weighted_division():
    counts = 1000 * PUBLISHED
    fit = Cm.fit_model(counts, classes=(4, 9))
    linear = Cm.distances(counts, M.solve("proliferation").p)
    assert 0.6 < fit["value"] < 1.6  # the paper's lambda is about 1
    assert fit["l1"] < 0.5 * linear["l1"]
    assert fit["loglik"] > linear["loglik"] + 50


def test_fit_without_free_parameter_and_fit_errors():
    fit = Cm.fit_model(1000 * PUBLISHED, "gibson", classes=(4, 9))
    assert fit["value"] is None and np.isfinite(fit["l1"])
    with pytest.raises(InputError, match="unknown model"):
        Cm.fit_model(1000 * PUBLISHED, "vertex", classes=(4, 9))
    with pytest.raises(InputError, match="is the fitted parameter"):
        Cm.fit_model(1000 * PUBLISHED, classes=(4, 9), params={"lambda": 1.0})


def test_compare_lambda_consistent_and_not():
    fit = {"parameter": "lambda", "value": 1.0, "se": 0.1}
    same = Cm.compare_lambda(fit, {"lambda": 1.1, "lambda_se": 0.1})
    assert same["consistent"] and same["z"] == pytest.approx(-0.1 / np.sqrt(0.02))
    far = Cm.compare_lambda(fit, {"lambda": 2.0, "lambda_se": 0.05})
    assert not far["consistent"] and far["p_value"] < 1e-10
    with pytest.raises(InputError, match="lacks key.*lambda_se"):
        Cm.compare_lambda(fit, {"lambda": 1.0})
    with pytest.raises(InputError, match="must be finite"):
        Cm.compare_lambda(fit, {"lambda": float("nan"), "lambda_se": 0.1})
    with pytest.raises(InputError, match="needs a fit of lambda"):
        Cm.compare_lambda({"parameter": "gamma", "value": 1.0}, {"lambda": 1, "lambda_se": 1})


def test_distribution_fits_pick_the_generating_family():
    cl = np.arange(4, 10)
    logn = Cm.distribution_probabilities(cl, "lognormal", np.log(6.0), 0.2)
    norm = Cm.distribution_probabilities(cl, "normal", 6.0, 1.2)
    t_log = Cm.distribution_fits(1e5 * logn, classes=(4, 9)).set_index("distribution")
    t_norm = Cm.distribution_fits(1e5 * norm, classes=(4, 9)).set_index("distribution")
    assert t_log.loc["lognormal", "delta_aic"] == 0 and t_log.loc["normal", "delta_aic"] > 10
    assert t_norm.loc["normal", "delta_aic"] == 0 and t_norm.loc["lognormal", "delta_aic"] > 10
    assert t_log.loc["lognormal", "sigma"] == pytest.approx(0.2, rel=1e-3)
    assert list(t_log.reset_index().columns[:7]) == [
        "distribution", "mu", "sigma", "loglik", "aic", "delta_aic", "l1"]
    np.testing.assert_allclose(t_norm.loc["normal", [f"p_{n}" for n in cl]].to_numpy(float),
                               norm, atol=1e-6)


def test_compare_table_columns_and_residuals():
    counts = 1000 * PUBLISHED
    r = M.solve("proliferation", lambda_=1.0)
    t = Cm.compare(cedh_table(counts), {"fit": r, "linear": M.solve("proliferation")})
    assert list(t.columns) == ["n_neighbors", "count", "fraction", "ci_low", "ci_high", "fit",
                               "fit_residual", "linear", "linear_residual"]
    n = counts.sum()
    np.testing.assert_allclose(t["fit_residual"], (counts - n * r.p) / np.sqrt(n * r.p))
    assert np.all(t["ci_low"] <= t["fraction"]) and np.all(t["fraction"] <= t["ci_high"])


def test_figure_of_observed_bars_and_models():
    from segtopo.figures.models import plot_cedh_models, plot_model_result

    t = Cm.compare(1000 * PUBLISHED, {"lambda 1": M.solve("proliferation", lambda_=1.0)})
    fig = plot_cedh_models(t, title="test")
    ax = fig.axes[0]
    assert len(ax.patches) == 6 and len(ax.lines) >= 1
    fig2 = plot_model_result(M.solve("t1", t=[0, 1, 2], p0=np.full(6, 1 / 6)))
    assert len(fig2.axes[0].lines) == 6
