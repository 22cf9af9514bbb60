"""Figures of master-equation models: observed CEDH bars with model predictions.

Like the paper's Fig. 3a (proliferation models) and 3b (T1 models): the observed
fractions as bars with their 95 % confidence intervals, each model's steady state as a
line with markers. Also the evolution of a model in time. Figures are built without
pyplot; save them with :func:`segtopo._atomic.save_figure`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from segtopo import _columns as C
from segtopo.figures._axes import axes_or_new

__all__ = ["plot_cedh_models", "plot_cedh_panels", "plot_model_result"]

_MARKERS = ("o", "s", "^", "D", "v", "P", "X")


def plot_cedh_models(comparison: pd.DataFrame, models=None, *, ax=None, title=None) -> Figure:
    """Draw observed CEDH bars with CIs and model predictions (paper Fig. 3a/3b).

    Parameters
    ----------
    comparison : pandas.DataFrame
        From :func:`segtopo.compare.compare`: ``n_neighbors``, ``fraction``, ``ci_low``,
        ``ci_high`` and one probability column per model. ``fraction`` may be absent
        (then only models are drawn).
    models : list of str, optional
        Model columns to draw, default every column that is not a CEDH column or a
        ``*_residual``.
    ax : matplotlib Axes, optional
        Draw into this axes instead of a new figure.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = axes_or_new(ax, (5.2, 3.6))
    n = comparison[C.N_NEIGHBORS].to_numpy()
    fixed = {C.N_NEIGHBORS, C.COUNT, C.FRACTION, C.CI_LOW, C.CI_HIGH, C.FRAME}
    if models is None:
        models = [c for c in comparison.columns if c not in fixed and not c.endswith("_residual")]
    if C.FRACTION in comparison.columns:
        f = comparison[C.FRACTION].to_numpy(float)
        kw = {}
        if C.CI_LOW in comparison.columns and C.CI_HIGH in comparison.columns:
            err = np.vstack([f - comparison[C.CI_LOW].to_numpy(float),
                             comparison[C.CI_HIGH].to_numpy(float) - f])
            kw = {"yerr": np.maximum(err, 0), "capsize": 3, "ecolor": "0.25"}
        label = "observed"
        if C.COUNT in comparison.columns:
            label += f" (n = {int(round(comparison[C.COUNT].sum()))})"
        ax.bar(n, f, width=0.7, color="0.78", edgecolor="0.4", label=label, **kw)
    for i, name in enumerate(models):
        ax.plot(n, comparison[name].to_numpy(float), marker=_MARKERS[i % len(_MARKERS)],
                lw=1.5, ms=5, label=name)
    ax.set_xticks(n)
    ax.set_xlabel("number of neighbours n")
    ax.set_ylabel("fraction of cells")
    ax.set_ylim(bottom=0)
    ax.legend(frameon=False, fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def plot_cedh_panels(comparison: pd.DataFrame, panels: dict, *, title=None) -> Figure:
    """Draw side-by-side panels of observed bars and model groups (paper Fig. 3a and 3b).

    Parameters
    ----------
    comparison : pandas.DataFrame
        From :func:`segtopo.compare.compare` (see :func:`plot_cedh_models`).
    panels : dict of str -> list of str
        Panel title -> model columns drawn in it, e.g. ``{"a) proliferation": [...],
        "b) T1 transitions": [...]}``.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(5.0 * max(len(panels), 1), 3.8))
    for i, (name, cols) in enumerate(panels.items()):
        ax = fig.add_subplot(1, len(panels), i + 1)
        plot_cedh_models(comparison, cols, ax=ax, title=name)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def plot_model_result(result, *, ax=None, title=None) -> Figure:
    """Draw a model result: the steady state as bars, or the evolution per class.

    Parameters
    ----------
    result : segtopo.models.ModelResult
        From :func:`segtopo.models.steady_state` or :func:`segtopo.models.evolve`.
    ax : matplotlib Axes, optional
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = axes_or_new(ax, (5.2, 3.6))
    classes = np.asarray(result.classes)
    if result.t is None or result.y is None:
        ax.bar(classes, np.asarray(result.p, float), width=0.7, color="tab:blue")
        ax.set_xticks(classes)
        ax.set_xlabel("number of neighbours n")
        ax.set_ylabel("steady-state fraction")
    else:
        t = np.asarray(result.t, float)
        y = np.asarray(result.y, float)
        log = t.size > 2 and t[1] > 0 and t[-1] / t[1] > 100
        for j, c in enumerate(classes):
            ax.plot(t, y[:, j], label=f"n = {c}", marker="." if t.size < 30 else None)
        if log:
            ax.set_xscale("symlog", linthresh=t[1])
        ax.set_xlabel("time (events per cell)")
        ax.set_ylabel("fraction of cells")
        ax.legend(frameon=False, fontsize=7, ncol=2)
    ax.set_title(title or f"{result.model}: {result.message[:60]}", fontsize=9)
    fig.tight_layout()
    return fig
