"""Figures of a vertex-model simulation (from :func:`segtopo.vertex.tables.simulation_tables`)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from segtopo import _columns as C
from segtopo.figures.images import plot_cedh


def plot_simulation(tables: dict, *, title: str | None = None) -> Figure:
    """Draw a simulation's CEDH, sigma_n and a_n^+ / a_n^- side by side.

    Panels: the last frame's CEDH against the published one, sigma_n with its
    exponential fit, a_n^+ and a_n^- (a panel says so when its table is empty).

    Parameters
    ----------
    tables : dict
        From :func:`segtopo.vertex.tables.simulation_tables` (``cedh``, ``sigma``,
        ``sigma_fit``, ``a_n``).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(13.0, 3.6))
    axes = fig.subplots(1, 3)
    cedh = tables["cedh"]
    last = int(cedh[C.FRAME].max())
    n_cells = int(cedh.loc[cedh[C.FRAME] == last, "n_cells"].iloc[0])
    # Wilson bounds can miss the estimate by a rounding error at fractions 0 and 1
    frac = cedh[C.FRACTION]
    safe = cedh.assign(**{C.CI_LOW: np.fmin(cedh[C.CI_LOW], frac),
                          C.CI_HIGH: np.fmax(cedh[C.CI_HIGH], frac)})
    plot_cedh(safe, ax=axes[0], frame=last, label=f"simulation, {n_cells} cells")
    sigma, fit = tables["sigma"], tables["sigma_fit"]
    ax = axes[1]
    s = sigma[sigma[C.CELLS] > 0]
    if s[C.DIVISIONS].sum() > 0:
        f = s[C.FRACTION].to_numpy(float)
        err = np.clip(np.vstack([f - s[C.CI_LOW], s[C.CI_HIGH] - f]), 0, None)
        ax.errorbar(s[C.N_NEIGHBORS], f, yerr=err, fmt="o", color="C0", capsize=3,
                    label="simulation")
        if fit.get("success"):
            n = np.linspace(s[C.N_NEIGHBORS].min(), s[C.N_NEIGHBORS].max(), 50)
            ax.plot(n, fit["A"] * np.exp(fit["lambda"] * n), "k-", lw=1,
                    label=f"A exp(lambda n), lambda = {fit['lambda']:.2f} "
                          f"[{fit['lambda_ci_low']:.2f}, {fit['lambda_ci_high']:.2f}]")
        ax.set_yscale("log")
        ax.legend(fontsize=8, frameon=False)
    else:
        ax.text(0.5, 0.5, "no divisions", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("number of sides n")
    ax.set_ylabel("sigma_n (divisions per cell per frame)")
    ax = axes[2]
    a = tables["a_n"]
    a = a[a[C.CELLS] > 0]
    if (a[C.GAINS].sum() + a[C.LOSSES].sum()) > 0:
        for col, lo, hi, color, name in ((C.A_PLUS, "a_plus_ci_low", "a_plus_ci_high", "C2",
                                          "a_n^+ (gain)"),
                                         (C.A_MINUS, "a_minus_ci_low", "a_minus_ci_high", "C3",
                                          "a_n^- (loss)")):
            f = a[col].to_numpy(float)
            err = np.clip(np.vstack([f - a[lo], a[hi] - f]), 0, None)
            ax.errorbar(a[C.N_NEIGHBORS], f, yerr=err,
                        fmt="-o", ms=4, color=color, capsize=3, label=name)
        ax.legend(fontsize=8, frameon=False)
    else:
        ax.text(0.5, 0.5, "no T1 transitions", ha="center", va="center",
                transform=ax.transAxes)
    ax.set_xlabel("number of sides n")
    ax.set_ylabel("events per cell per frame")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
