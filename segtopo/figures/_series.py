"""What the CEDH, sigma_n and a_n charts draw, computed once for both renderers.

:mod:`segtopo.figures.images` / :mod:`segtopo.figures.tracking` draw these series with
matplotlib (figures to embed in your own panels), :mod:`segtopo.figures.raster` with Pillow
(the pipeline's PNGs, in milliseconds). Nothing here draws.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from segtopo import _columns as C


def cedh_series(cedh_table: pd.DataFrame, frame: int = -1) -> dict:
    """Bars of a CEDH: ``n``, ``f``, ``err`` (2, K) below / above, ``total`` (or None).

    ``amb`` is ``(amb_low, amb_high)``, the range of each fraction over the resolutions of
    ambiguous vertices, or None when the table has no such band.
    """
    t = cedh_table
    if C.FRAME in t.columns:
        t = t[t[C.FRAME] == frame]
    n = t[C.N_NEIGHBORS].to_numpy()
    f = t[C.FRACTION].to_numpy(float)
    err = np.clip(np.vstack([f - t[C.CI_LOW].to_numpy(float), t[C.CI_HIGH].to_numpy(float) - f]),
                  0, None)
    total = int(t[C.COUNT].sum()) if C.COUNT in t.columns else None
    amb = None
    if C.AMB_LOW in t.columns and t[C.AMB_LOW].notna().any():
        amb = (t[C.AMB_LOW].to_numpy(float), t[C.AMB_HIGH].to_numpy(float))
    return {"n": n, "f": f, "err": np.nan_to_num(err), "total": total, "amb": amb}


def per_frame(rate):
    """The chance of dividing within one frame at a Poisson ``rate``: ``1 - exp(-rate)``."""
    return -np.expm1(-np.asarray(rate, float))


def sigma_curves(sigma: pd.DataFrame, fit: dict | None) -> dict:
    """Points, upper bounds, fitted law and its lambda band of a sigma_n chart.

    Returns
    -------
    dict
        ``points``: (n, f, below, above) of the classes with divisions; ``zero``: (n, upper
        95 % bound) of the classes with cells but no division; ``law``: (grid, y, label) or
        None, the fitted rate ``A exp(lambda n)`` as the chance of dividing within a frame
        (:func:`per_frame`: never above 1 like the fractions; the same for small rates),
        over the classes that had cells, its deviance in the label; ``band``: (grid, low,
        high) or None, laws with lambda in its CI pivoting about the cell-weighted mean
        class (where the fit is best determined).
    """
    t = sigma[sigma[C.FRACTION] > 0]
    f = t[C.FRACTION].to_numpy(float)
    out = {"points": (t[C.N_NEIGHBORS].to_numpy(float), f,
                      np.maximum(f - t[C.CI_LOW].to_numpy(float), 0),
                      np.maximum(t[C.CI_HIGH].to_numpy(float) - f, 0)),
           "law": None, "band": None}
    zero = sigma[(sigma[C.FRACTION] == 0) & (sigma[C.CI_HIGH] > 0)]
    out["zero"] = (zero[C.N_NEIGHBORS].to_numpy(float), zero[C.CI_HIGH].to_numpy(float))
    lam = None if fit is None else fit.get("lambda")
    if lam is None or not np.isfinite(lam):
        return out
    span = sigma[C.N_NEIGHBORS].to_numpy(float)
    if C.CELLS in sigma and (sigma[C.CELLS] > 0).any():
        span = span[sigma[C.CELLS].to_numpy(float) > 0]
    grid = np.linspace(span.min() - 0.3, span.max() + 0.3, 100)
    lam, a = float(lam), float(fit["A"])
    label = f"fit: {a:.2g} exp({lam:.2f} n)"
    if fit.get("deviance") is not None and fit.get("dof"):
        label += f"\ndeviance {float(fit['deviance']):.3g} on {int(fit['dof'])} dof"
        if fit.get("p_value") is not None:
            label += f", p = {float(fit['p_value']):.2g}"
    out["law"] = (grid, per_frame(a * np.exp(lam * grid)), label)
    lo, hi = fit.get("lambda_ci_low"), fit.get("lambda_ci_high")
    if lo is not None and hi is not None and np.isfinite(lo) and np.isfinite(hi):
        every = sigma[C.N_NEIGHBORS].to_numpy(float)
        w = sigma[C.CELLS].to_numpy(float) if C.CELLS in sigma else np.ones(len(sigma))
        n0 = float(np.sum(w * every) / np.sum(w)) if np.sum(w) > 0 else float(every.mean())
        s0 = a * np.exp(lam * n0)
        out["band"] = (grid, per_frame(s0 * np.exp(lo * (grid - n0))),
                       per_frame(s0 * np.exp(hi * (grid - n0))))
    return out


A_N_SERIES = ((C.A_PLUS, -0.08, "aₙ⁺ (gain)"), (C.A_MINUS, 0.08, "aₙ⁻ (loss)"))
"""Column, x offset and legend label of the two a_n series."""


def a_n_series(a_n: pd.DataFrame) -> tuple[list, float | None]:
    """The two a_n series, (name, n, value, below, above) each, and the y-axis top.

    The top follows the classes with at least 10 cells: the open-ended intervals of a class
    of two cells would squash every other point to the axis (they run off the top).
    """
    n = a_n[C.N_NEIGHBORS].to_numpy(float)
    series = []
    for col, shift, name in A_N_SERIES:
        v = a_n[col].to_numpy(float)
        ok = np.isfinite(v)
        lo_c, hi_c = f"{col}_ci_low", f"{col}_ci_high"
        if lo_c in a_n and hi_c in a_n:
            below = np.maximum(v - a_n[lo_c].to_numpy(float), 0)[ok]
            above = np.maximum(a_n[hi_c].to_numpy(float) - v, 0)[ok]
        else:
            below = above = np.zeros(int(ok.sum()))
        series.append((name, n[ok] + shift, v[ok], below, above))
    cols = [c for c in ("a_plus_ci_high", "a_minus_ci_high", C.A_PLUS, C.A_MINUS) if c in a_n]
    big = a_n[a_n[C.CELLS] >= 10] if C.CELLS in a_n else a_n
    top = np.nanmax(big[cols].to_numpy(float)) if len(big) and cols else np.nan
    return series, (1.15 * float(top) if np.isfinite(top) and top > 0 else None)
