"""Figures of the time-lapse statistics: sigma_n (paper Fig. 3c) and a_n^+/a_n^- (Fig. 3d).

Both functions draw from the tables of :mod:`segtopo.stats` and compute nothing else.
"""

from __future__ import annotations

import pandas as pd

from segtopo import _columns as C
from segtopo._validate import InputError
from segtopo.figures._axes import fixed_margins, log_ticks_plain
from segtopo.figures._series import a_n_series, sigma_curves

__all__ = ["plot_sigma", "plot_a_n"]


def _figure(ax):
    if ax is not None:
        return ax.figure, ax
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.6, 3.4))
    return fig, fig.add_subplot(1, 1, 1)


def _need(table, cols, name):
    if not isinstance(table, pd.DataFrame):
        raise InputError(f"{name} must be a pandas DataFrame, got {type(table).__name__}")
    missing = [c for c in cols if c not in table.columns]
    if missing:
        raise InputError(f"{name} lacks column(s) {', '.join(missing)}")


def plot_sigma(sigma: pd.DataFrame, fit: dict | None = None, *, ax=None, label: str = "observed"):
    """sigma_n on a log scale with its 95 % intervals and the fitted exponential law.

    Parameters
    ----------
    sigma : DataFrame
        :func:`segtopo.stats.sigma_table` (``n_neighbors``, ``fraction``, ``ci_low``,
        ``ci_high``, ``divisions``).
    fit : dict, optional
        :func:`segtopo.stats.fit_sigma`; draws the fitted rate ``A exp(lambda n)`` as the
        chance of dividing within a frame, ``1 - exp(-rate)`` (the same for small rates;
        it never exceeds 1 like the plotted fractions), over the classes that had cells,
        with its deviance in the legend and, when present, the band of laws with lambda in
        ``lambda_ci_low`` .. ``lambda_ci_high``, pivoting about the cell-weighted mean class
        (where the fit is best determined).
    ax : matplotlib Axes, optional
        Axes to draw in; a new figure otherwise.
    label : str
        Legend label of the points.

    Returns
    -------
    matplotlib.figure.Figure
    """
    _need(sigma, [C.N_NEIGHBORS, C.FRACTION, C.CI_LOW, C.CI_HIGH], "sigma")
    own = ax is None
    fig, ax = _figure(ax)
    cur = sigma_curves(sigma, fit)
    n, f, lo, hi = cur["points"]
    ax.errorbar(n, f, yerr=[lo, hi], fmt="o", color="C0", capsize=3, label=label)
    if len(cur["zero"][0]):
        ax.plot(*cur["zero"], "v", color="C0", alpha=0.5, label="no division (95 % upper bound)")
    if cur["law"] is not None:
        grid, y, text = cur["law"]
        ax.plot(grid, y, "-", color="C3", label=text)
    if cur["band"] is not None:
        ax.fill_between(*cur["band"], color="C3", alpha=0.15, lw=0, label="95 % CI of lambda")
    ax.set_yscale("log")
    log_ticks_plain(ax)
    ax.set_xlabel("number of neighbours n")
    ax.set_ylabel("σₙ (divisions per cell per frame)")
    ax.set_xticks(sigma[C.N_NEIGHBORS].to_numpy())
    # beside the axes in a figure of its own; in a panel, lower right (sigma_n rises with n)
    where = ({"loc": "upper left", "bbox_to_anchor": (1.02, 1.0)} if own else
             {"loc": "lower right"})
    if len(n) or len(cur["zero"][0]):
        ax.legend(fontsize=8, frameon=False, **where)
    else:
        ax.text(0.5, 0.5, "no divisions observed", transform=ax.transAxes, ha="center")
    if own:
        fig.set_size_inches(7.0, 3.4)
        fixed_margins(fig, left=0.85, right=2.5)
    return fig


def plot_a_n(a_n: pd.DataFrame, *, ax=None):
    """a_n^+ and a_n^- (edges gained / lost by T1 per cell and frame) with 95 % intervals.

    Parameters
    ----------
    a_n : DataFrame
        :func:`segtopo.stats.a_n_table` (``n_neighbors``, ``a_plus``, ``a_minus`` and their
        ``*_ci_low`` / ``*_ci_high``).
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    _need(a_n, [C.N_NEIGHBORS, C.A_PLUS, C.A_MINUS], "a_n")
    own = ax is None
    fig, ax = _figure(ax)
    series, top = a_n_series(a_n)
    for (name, n, v, below, above), colour in zip(series, ("C2", "C1"), strict=True):
        ax.errorbar(n, v, yerr=[below, above], fmt="o-", color=colour, capsize=3, label=name)
    ax.set_xlabel("number of neighbours n")
    ax.set_ylabel("edges per cell per frame")
    ax.set_xticks(a_n[C.N_NEIGHBORS].to_numpy())
    if top is not None:
        ax.set_ylim(0, top)
    else:
        ax.set_ylim(bottom=0)
    ax.legend(fontsize=8, frameon=False)
    if own:
        fixed_margins(fig, left=0.8)
    return fig
