"""Figures of a vertex-model simulation (from :func:`segtopo.vertex.tables.simulation_tables`)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from segtopo import _columns as C
from segtopo.figures.images import plot_cedh
from segtopo.figures.tracking import plot_a_n, plot_sigma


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
    fig = Figure(figsize=(16.0, 3.8))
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
    if s[C.DIVISIONS].sum() > 0:  # the same panel as a tracked movie's (CI band, bounds)
        plot_sigma(s, fit if fit.get("success") else None, ax=ax, label="simulation")
    else:
        ax.text(0.5, 0.5, "no divisions", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel("number of neighbours n")
    ax = axes[2]
    a = tables["a_n"]
    a = a[a[C.CELLS] > 0]
    if (a[C.GAINS].sum() + a[C.LOSSES].sum()) > 0:
        plot_a_n(a, ax=ax)
    else:
        ax.text(0.5, 0.5, "no T1 transitions", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_xlabel("number of neighbours n")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
