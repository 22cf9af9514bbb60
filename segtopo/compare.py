"""Compare master-equation models with a measured CEDH; fit their parameters.

The observed CEDH is a table of counts per polygon class, as ``segtopo.stats.cedh``
and ``segtopo run`` (``cedh.csv``) write it: columns ``n_neighbors, count`` (and
``fraction``, CIs, ``frame``). With a ``frame`` column the pooled rows (``frame == -1``)
are used, or the sum over frames when there are no pooled rows.

* :func:`observed_counts` reads such a table into ``(classes, counts)``;
* :func:`distances` gives L1, KL divergence, Pearson chi-square and G-test (with p-values)
  and the multinomial log-likelihood between counts and a model distribution;
* :func:`compare` returns the per-class comparison table;
* :func:`fit_model` fits ``lambda`` (proliferation models) or the T1 law exponent
  ``gamma`` by maximum likelihood, with a profile-likelihood confidence interval;
* :func:`compare_lambda` tests the lambda fitted from the CEDH against the lambda measured
  from divisions (``segtopo.stats.fit_sigma``), the paper's central test;
* :func:`distribution_fits` fits discretised normal and log-normal distributions to the
  CEDH and compares them by AIC (the paper's remark that the CEDH is log-normal).
"""

from __future__ import annotations

import os

import numpy as np
import pandas as pd
from scipy import optimize, stats
from scipy.special import xlogy

from segtopo import _columns as C
from segtopo._validate import InputError, check_choice
from segtopo.models import ModelResult, make_model, steady_state

__all__ = [
    "observed_counts",
    "distances",
    "compare",
    "fit_model",
    "compare_lambda",
    "distribution_fits",
    "distribution_probabilities",
    "FIT_PARAMETERS",
]

FIT_PARAMETERS = {
    "proliferation": "lambda",
    "proliferation_t1": "lambda",
    "t1": "gamma",
    "gibson": None,
}
"""Which parameter :func:`fit_model` fits for each model (None: nothing to fit)."""


def observed_counts(observed, *, classes=None, source=None):
    """Return ``(classes, counts)`` from a CEDH table or an array of counts.

    Parameters
    ----------
    observed : pandas.DataFrame, str, os.PathLike or (K,) array_like of float
        A table with columns ``n_neighbors, count`` (a ``frame`` column selects the
        pooled rows ``frame == -1``, or sums over frames), a CSV path to such a table,
        or counts (then ``classes`` is required).
    classes : (int, int), optional
        ``(n_min, n_max)`` the counts must cover; by default the table's own range.
    source : str, optional
        Name used in error messages.

    Returns
    -------
    classes : (K,) ndarray of int
    counts : (K,) ndarray of float

    Raises
    ------
    InputError
        Missing columns or classes, negative / NaN / all-zero counts, counts outside
        ``classes``.
    """
    where = f"{source}: " if source else ""
    if isinstance(observed, (str, os.PathLike)):
        where = f"{os.fspath(observed)}: "
        observed = pd.read_csv(observed)
    if isinstance(observed, pd.DataFrame):
        table = observed
        missing = [c for c in (C.N_NEIGHBORS, C.COUNT) if c not in table.columns]
        if missing:
            raise InputError(
                f"{where}CEDH table lacks column(s) {', '.join(missing)}; it needs "
                f"{C.N_NEIGHBORS} and {C.COUNT} (as written by segtopo run to cedh.csv)")
        if C.FRAME in table.columns and (table[C.FRAME] == -1).any():
            table = table[table[C.FRAME] == -1]
        n = pd.to_numeric(table[C.N_NEIGHBORS], errors="coerce").to_numpy(float)
        cnt = pd.to_numeric(table[C.COUNT], errors="coerce").to_numpy(float)
        if np.any(~np.isfinite(n)) or np.any(n != np.round(n)):
            raise InputError(f"{where}{C.N_NEIGHBORS} must hold whole numbers")
        if not np.all(np.isfinite(cnt)):
            raise InputError(f"{where}CEDH counts have NaN, infinite or non-numeric values: "
                             f"{table[C.COUNT].tolist()}")
        by = pd.Series(cnt).groupby(n.astype(int)).sum()
        present = by.index.to_numpy(int)
        if present.size == 0:
            raise InputError(f"{where}CEDH table is empty")
        lo, hi = (present.min(), present.max()) if classes is None else map(int, classes)
        cl = np.arange(lo, hi + 1)
        outside = present[(present < lo) | (present > hi)]
        if np.any(by.loc[outside] > 0) if outside.size else False:
            raise InputError(
                f"{where}CEDH has counts for classes {outside.tolist()} outside the model "
                f"range {lo}..{hi}; widen --classes or drop those rows")
        absent = np.setdiff1d(cl, present)
        if absent.size:
            raise InputError(
                f"{where}CEDH table has no row for class(es) {absent.tolist()} of {lo}..{hi}; "
                "give every class a row (count 0 is fine)")
        counts = by.reindex(cl).to_numpy(float)
    else:
        counts = np.asarray(observed, dtype=float)
        if classes is None:
            raise InputError(f"{where}counts given as an array need classes=(n_min, n_max)")
        lo, hi = map(int, classes)
        cl = np.arange(lo, hi + 1)
        if counts.shape != cl.shape:
            raise InputError(f"{where}{counts.size} counts given for {cl.size} classes {lo}..{hi}")
    if not np.all(np.isfinite(counts)):
        raise InputError(f"{where}CEDH counts have NaN or infinite values: {counts.tolist()}")
    if np.any(counts < 0):
        raise InputError(f"{where}CEDH counts must be >= 0, got {counts.tolist()}")
    if counts.sum() <= 0:
        raise InputError(f"{where}CEDH counts are all zero; nothing to compare")
    return cl, counts


def _model_p(model_p, k):
    if isinstance(model_p, ModelResult):
        model_p = model_p.p
    p = np.asarray(model_p, dtype=float)
    if p.shape != (k,):
        raise InputError(f"model distribution has {p.size} values for {k} observed classes")
    if not np.all(np.isfinite(p)) or np.any(p < 0) or p.sum() <= 0:
        raise InputError(f"model distribution must be finite and >= 0, got {p.tolist()}")
    return p / p.sum()


def distances(counts, model_p, *, n_params=0) -> dict:
    """Return distances between observed counts and a model distribution.

    Parameters
    ----------
    counts : (K,) array_like of float
        Observed counts per class.
    model_p : (K,) array_like of float or ModelResult
        Model probabilities for the same classes.
    n_params : int, optional
        Parameters fitted to these counts (reduces the degrees of freedom).

    Returns
    -------
    dict
        ``n`` (total count), ``l1`` (sum |f_obs - p|), ``kl`` (KL(observed || model), nats),
        ``chi2``, ``dof``, ``chi2_pvalue`` (Pearson), ``g``, ``g_pvalue`` (G-test),
        ``loglik`` (multinomial log-likelihood), ``loglik_saturated``. A model zero where
        counts are positive gives infinite statistics and p-values 0.
    """
    counts = np.asarray(counts, dtype=float)
    p = _model_p(model_p, counts.size)
    n = counts.sum()
    f = counts / n
    expected = n * p
    with np.errstate(divide="ignore", invalid="ignore"):
        impossible = np.any((p == 0) & (counts > 0))
        kl = np.inf if impossible else float(np.sum(xlogy(f, f) - xlogy(f, p)))
        use = expected > 0
        chi2 = np.inf if impossible else float(np.sum((counts[use] - expected[use]) ** 2
                                                     / expected[use]))
        g = 2.0 * n * kl
        loglik = -np.inf if impossible else float(
            stats.multinomial.logpmf(counts, n=n, p=p) if np.all(counts == np.round(counts))
            else np.sum(xlogy(counts, p)))
        saturated = float(stats.multinomial.logpmf(counts, n=n, p=f)
                          if np.all(counts == np.round(counts)) else np.sum(xlogy(counts, f)))
    dof = max(int(np.count_nonzero(use)) - 1 - int(n_params), 1)
    return {
        "n": float(n),
        "l1": float(np.abs(f - p).sum()),
        "kl": kl,
        "chi2": chi2,
        "dof": dof,
        "chi2_pvalue": float(stats.chi2.sf(chi2, dof)),
        "g": float(g),
        "g_pvalue": float(stats.chi2.sf(g, dof)),
        "loglik": loglik,
        "loglik_saturated": saturated,
    }


def _wilson(counts, n, z=1.959963984540054):
    f = counts / n
    den = 1 + z**2 / n
    centre = (f + z**2 / (2 * n)) / den
    half = z * np.sqrt(f * (1 - f) / n + z**2 / (4 * n**2)) / den
    return np.clip(centre - half, 0, 1), np.clip(centre + half, 0, 1)


def compare(observed, models, *, classes=None) -> pd.DataFrame:
    """Return the per-class comparison of an observed CEDH with model distributions.

    Parameters
    ----------
    observed : pandas.DataFrame, path or (K,) array_like
        See :func:`observed_counts`.
    models : dict of str -> ModelResult or (K,) array_like
        Model predictions by name (a single ModelResult or array is named ``"model"``).
    classes : (int, int), optional
        Class range, default the table's.

    Returns
    -------
    pandas.DataFrame
        Columns ``n_neighbors, count, fraction, ci_low, ci_high`` (Wilson 95 %), then for
        each model ``<name>`` (probability) and ``<name>_residual`` (Pearson residual
        ``(count - n p) / sqrt(n p)``).
    """
    if not isinstance(models, dict):
        models = {"model": models}
    if classes is None:
        for m in models.values():
            if isinstance(m, ModelResult):
                classes = (int(m.classes[0]), int(m.classes[-1]))
                break
    cl, counts = observed_counts(observed, classes=classes)
    n = counts.sum()
    lo, hi = _wilson(counts, n)
    out = pd.DataFrame({C.N_NEIGHBORS: cl, C.COUNT: counts, C.FRACTION: counts / n,
                        C.CI_LOW: lo, C.CI_HIGH: hi})
    for name, m in models.items():
        p = _model_p(m, cl.size)
        out[name] = p
        with np.errstate(divide="ignore", invalid="ignore"):
            out[f"{name}_residual"] = (counts - n * p) / np.sqrt(n * p)
    return out


def _loglik(counts, p):
    with np.errstate(divide="ignore", invalid="ignore"):
        if np.any((p <= 0) & (counts > 0)):
            return -np.inf
        return float(np.sum(xlogy(counts, p)))


def fit_model(observed, model="proliferation", *, classes=None, params=None, bounds=None,
              level=0.95) -> dict:
    """Fit a model's free parameter to an observed CEDH by maximum likelihood.

    The free parameter is :data:`FIT_PARAMETERS` ``[model]``: ``lambda`` of the
    proliferation models (``sigma_n = exp(lambda n)``) or the exponent ``gamma`` of the
    T1 power law (``a+_n = (n/6)^-gamma``, ``a-_n = (n/6)^gamma``). The likelihood is
    multinomial in the counts with the model's steady state as probabilities; the
    maximum is found by a grid scan followed by bounded Brent, and the confidence interval
    from the profile likelihood ``2 (L_max - L(theta)) = chi2_1(level)``.

    Parameters
    ----------
    observed : pandas.DataFrame, path or (K,) array_like
        See :func:`observed_counts`.
    model : str, optional
        Registry name, default ``"proliferation"``.
    classes : (int, int), optional
        Class range, default the table's.
    params : dict, optional
        Fixed model parameters (e.g. ``{"t1_ratio": 2}`` or ``{"boundary": "reflect"}``).
    bounds : (float, float), optional
        Search range of the parameter, default (-10, 10) for lambda and (-5, 10) for gamma.
    level : float, optional
        Confidence level of the interval, default 0.95.

    Returns
    -------
    dict
        ``model``, ``parameter``, ``value``, ``ci_low``, ``ci_high`` (NaN when the
        interval reaches a bound), ``se`` (from the interval width), ``at_bound``,
        ``loglik``, ``p`` (fitted steady state, list), ``classes`` (list), ``params``, and
        the :func:`distances` of the fit (with one fitted parameter). For a model without
        a free parameter (``gibson``) ``value`` is None and only distances are given.
    """
    check_choice(model, FIT_PARAMETERS, name="model")
    params = dict(params or {})
    cl, counts = observed_counts(observed, classes=classes)
    cls = (int(cl[0]), int(cl[-1]))
    name = FIT_PARAMETERS[model]
    if name is not None and name in params:
        raise InputError(f"fit_model: {name!r} is the fitted parameter; do not fix it in params")

    def solve_at(theta):
        kw = dict(params)
        if name == "gamma":
            kw["law"] = "power"
        if name is not None:
            kw[name] = theta
        return steady_state(make_model(model, classes=cls, **kw))

    base = {"model": model, "parameter": name, "classes": cl.tolist(), "params": params}
    if name is None:
        r = solve_at(None)
        d = distances(counts, r.p, n_params=0)
        return {**base, "value": None, "ci_low": np.nan, "ci_high": np.nan, "se": np.nan,
                "at_bound": False, "p": r.p.tolist(), **d}

    lo, hi = bounds if bounds is not None else ((-10.0, 10.0) if name == "lambda" else (-5.0, 10.0))
    cache = {}

    def nll(theta):
        # a finite stand-in for "impossible" keeps scipy's bounded Brent free of warnings
        theta = float(theta)
        if theta not in cache:
            r = solve_at(theta)
            v = -_loglik(counts, r.p) if r.success else np.inf
            cache[theta] = v if np.isfinite(v) else 1e300
        return cache[theta]

    grid = np.linspace(lo, hi, 41)
    vals = np.array([nll(g) for g in grid])
    if not np.any(vals < 1e300):
        raise InputError(f"fit_model: the {model} model gives zero probability to observed "
                         f"classes for every {name} in [{lo}, {hi}]")
    i = int(np.nanargmin(vals))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    opt = optimize.minimize_scalar(nll, bounds=(a, b), method="bounded",
                                   options={"xatol": 1e-8})
    theta_hat = float(opt.x) if opt.fun <= vals[i] else float(grid[i])
    nll_hat = nll(theta_hat)
    at_bound = bool(min(theta_hat - lo, hi - theta_hat) < 1e-3 * (hi - lo))
    crit = stats.chi2.ppf(level, 1) / 2.0

    def excess(theta):
        return nll(theta) - nll_hat - crit

    def side(end):
        if not excess(end) > 0:
            return np.nan
        return float(optimize.brentq(excess, theta_hat, end, xtol=1e-8)
                     if end > theta_hat else optimize.brentq(excess, end, theta_hat, xtol=1e-8))

    ci_low, ci_high = side(lo), side(hi)
    z = stats.norm.ppf(0.5 + level / 2.0)
    se = (ci_high - ci_low) / (2.0 * z) if np.isfinite(ci_low) and np.isfinite(ci_high) else np.nan
    r = solve_at(theta_hat)
    d = distances(counts, r.p, n_params=1)
    return {**base, "value": theta_hat, "ci_low": ci_low, "ci_high": ci_high, "se": float(se),
            "level": level, "at_bound": at_bound, "p": r.p.tolist(), **d}


def compare_lambda(fit, sigma_fit, *, level=0.95) -> dict:
    """Compare lambda fitted from the CEDH with lambda measured from divisions.

    Parameters
    ----------
    fit : dict
        The result of :func:`fit_model` for a proliferation model (keys ``value``, ``se``).
    sigma_fit : dict
        The result of ``segtopo.stats.fit_sigma`` (keys ``lambda``, ``lambda_se``).
    level : float, optional
        Level of the consistency test, default 0.95.

    Returns
    -------
    dict
        ``lambda_cedh``, ``lambda_cedh_se``, ``lambda_divisions``, ``lambda_divisions_se``,
        ``difference``, ``z`` (difference over the combined standard error), ``p_value``
        (two-sided), ``consistent`` (p_value >= 1 - level).
    """
    if fit.get("parameter") != "lambda":
        raise InputError("compare_lambda needs a fit of lambda (a proliferation model fit)")
    missing = [k for k in ("lambda", "lambda_se") if k not in sigma_fit]
    if missing:
        raise InputError(f"sigma fit lacks key(s) {', '.join(missing)}; pass the dict from "
                         "segtopo.stats.fit_sigma (sigma_fit.json)")
    try:
        lam_d = float(sigma_fit["lambda"])
        se_d = float(sigma_fit["lambda_se"])
    except (TypeError, ValueError):
        raise InputError(f"sigma fit lambda / lambda_se must be numbers, got "
                         f"{sigma_fit['lambda']!r}, {sigma_fit['lambda_se']!r}") from None
    if not np.isfinite(lam_d) or not (se_d >= 0):
        raise InputError(f"sigma fit lambda must be finite and lambda_se >= 0, got {lam_d}, {se_d}")
    lam_c = float(fit["value"])
    se_c = float(fit.get("se", np.nan))
    diff = lam_c - lam_d
    se = np.sqrt((se_c if np.isfinite(se_c) else 0.0) ** 2 + se_d**2)
    z = diff / se if se > 0 else (np.inf if diff else 0.0)
    p = float(2 * stats.norm.sf(abs(z)))
    return {"lambda_cedh": lam_c, "lambda_cedh_se": se_c, "lambda_divisions": lam_d,
            "lambda_divisions_se": se_d, "difference": diff, "z": float(z), "p_value": p,
            "consistent": bool(p >= 1 - level)}


def distribution_probabilities(classes, kind, mu, sigma) -> np.ndarray:
    """Return a discretised normal or log-normal distribution over ``classes``.

    Class ``n`` gets the probability of ``(n - 1/2, n + 1/2)``, renormalised over the
    range. ``kind`` is ``"normal"`` (mean ``mu``, sd ``sigma`` of ``n``) or
    ``"lognormal"`` (``ln n ~ N(mu, sigma)``).

    Returns
    -------
    (K,) ndarray of float
    """
    cl = np.asarray(classes, dtype=float)
    edges = np.concatenate([cl - 0.5, [cl[-1] + 0.5]])
    if kind == "normal":
        cdf = stats.norm.logcdf(edges, mu, sigma)
        sf = stats.norm.logsf(edges, mu, sigma)
    elif kind == "lognormal":
        cdf = stats.norm.logcdf(np.log(edges), mu, sigma)
        sf = stats.norm.logsf(np.log(edges), mu, sigma)
    else:
        check_choice(kind, ("normal", "lognormal"), name="distribution")
    # interval probabilities from whichever tail is more accurate
    with np.errstate(divide="ignore"):
        left = np.exp(cdf[1:]) - np.exp(cdf[:-1])
        right = np.exp(sf[:-1]) - np.exp(sf[1:])
    prob = np.where(edges[1:] <= (mu if kind == "normal" else np.exp(mu)), left, right)
    prob = np.maximum(prob, 0.0)
    total = prob.sum()
    if total <= 0:
        return np.full(cl.size, 1.0 / cl.size)
    return prob / total


def distribution_fits(observed, *, classes=None) -> pd.DataFrame:
    """Fit discretised normal and log-normal distributions to a CEDH; compare by AIC.

    Parameters
    ----------
    observed : pandas.DataFrame, path or (K,) array_like
        See :func:`observed_counts`.
    classes : (int, int), optional
        Class range, default the table's.

    Returns
    -------
    pandas.DataFrame
        One row per distribution (``normal``, ``lognormal``), columns ``distribution, mu,
        sigma, loglik, aic, delta_aic, l1`` and ``p_<n>`` (the fitted probability of each
        class ``n``). ``delta_aic`` is relative to the better fit (0 for it).
    """
    cl, counts = observed_counts(observed, classes=classes)
    n = counts.sum()
    mean = float(cl @ counts / n)
    sd = float(np.sqrt(max(((cl - mean) ** 2) @ counts / n, 1e-4)))
    rows = []
    for kind in ("normal", "lognormal"):
        if kind == "normal":
            x0 = [mean, np.log(sd)]
        else:
            lm = float(np.log(cl) @ counts / n)
            ls = float(np.sqrt(max(((np.log(cl) - lm) ** 2) @ counts / n, 1e-6)))
            x0 = [lm, np.log(ls)]

        def nll(x, kind=kind):
            return -_loglik(counts, distribution_probabilities(cl, kind, x[0], np.exp(x[1])))

        best = optimize.minimize(nll, x0, method="Nelder-Mead",
                                 options={"xatol": 1e-9, "fatol": 1e-10, "maxiter": 4000})
        mu, sig = float(best.x[0]), float(np.exp(best.x[1]))
        prob = distribution_probabilities(cl, kind, mu, sig)
        ll = -float(best.fun)
        row = {"distribution": kind, "mu": mu, "sigma": sig, "loglik": ll,
               "aic": 2 * 2 - 2 * ll, "l1": float(np.abs(counts / n - prob).sum())}
        row.update({f"p_{c}": float(v) for c, v in zip(cl, prob, strict=True)})
        rows.append(row)
    out = pd.DataFrame(rows)
    out.insert(5, "delta_aic", out["aic"] - out["aic"].min())
    return out
