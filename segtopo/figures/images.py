"""Figures of single images: polygon-class overlays and CEDH bar charts.

The figures are :class:`matplotlib.figure.Figure` objects built without pyplot, so they
need no display and no global backend; save them with :func:`segtopo._atomic.save_figure`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.patches import Patch

from segtopo import _columns as C
from segtopo import stats
from segtopo.figures._axes import axes_or_new

__all__ = ["POLYGON_COLORS", "BORDER_COLOR", "polygon_color_image", "plot_polygon_overlay",
           "plot_cedh"]

POLYGON_COLORS = {
    4: (0.12, 0.35, 0.95),  # blue
    5: (0.10, 0.70, 0.15),  # green
    6: (0.90, 0.10, 0.10),  # red
    7: (0.05, 0.80, 0.85),  # cyan
    8: (0.95, 0.85, 0.05),  # yellow
}
"""Polygon-class colours of the paper's Fig. 1b (4 blue, 5 green, 6 red, 7 cyan, 8 yellow)."""

OTHER_COLOR = (0.6, 0.6, 0.6)
"""Colour of every other class."""

BORDER_COLOR = (0.15, 0.15, 0.15)
"""Border cells (left out of the statistics) are drawn dark, hatched by their class colour."""


def polygon_color_image(labels, cells: pd.DataFrame, *, border_alpha: float = 0.35) -> np.ndarray:
    """Return an RGBA image colouring every cell by its polygon class.

    Parameters
    ----------
    labels : (M, N) ndarray of int
    cells : DataFrame
        The cell table of ``labels`` (``label``, ``n_neighbors``, ``is_border``).
    border_alpha : float
        Opacity of border cells (interior cells are opaque).

    Returns
    -------
    (M, N, 4) ndarray of float
        Transparent on membrane / background pixels.
    """
    labels = np.asarray(labels)
    top = int(max(labels.max(initial=0), cells[C.LABEL].max() if len(cells) else 0))
    lut = np.zeros((top + 1, 4))
    lab = cells[C.LABEL].to_numpy().astype(np.int64)
    n = cells[C.N_NEIGHBORS].to_numpy()
    colors = np.array([POLYGON_COLORS.get(int(k), OTHER_COLOR) for k in n]).reshape(-1, 3)
    border = cells[C.IS_BORDER].to_numpy().astype(bool)
    rgb = np.where(border[:, None], 0.5 * colors + 0.5 * np.array(BORDER_COLOR), colors)
    lut[lab, :3] = rgb
    lut[lab, 3] = np.where(border, border_alpha, 1.0)
    return lut[labels]


def plot_polygon_overlay(
    image, labels, cells: pd.DataFrame, *, ax=None, alpha: float = 0.55, title: str | None = None
):
    """Draw cells coloured by polygon class over the image (the paper's Fig. 1b).

    Parameters
    ----------
    image : (M, N) ndarray or None
        The membrane image shown in grey underneath (percentile-stretched for display only).
    labels : (M, N) ndarray of int
    cells : DataFrame
        Cell table of ``labels``.
    ax : matplotlib Axes, optional
        Draw into it; otherwise a new figure is made.
    alpha : float
        Opacity of the colours over the image.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    labels = np.asarray(labels)
    h, w = labels.shape
    scale = 7.0 / max(h, w)
    fig, ax = axes_or_new(ax, (max(w * scale, 3.5) + 1.6, max(h * scale, 3.0)))
    if image is not None:
        img = np.asarray(image, dtype=float)
        lo, hi = np.percentile(img, [1, 99.5])
        ax.imshow(np.clip((img - lo) / max(hi - lo, 1e-12), 0, 1), cmap="gray",
                  interpolation="nearest")
    rgba = polygon_color_image(labels, cells)
    rgba[..., 3] *= alpha if image is not None else 1.0
    ax.imshow(rgba, interpolation="nearest")
    ax.set_axis_off()
    n_int = int((~cells[C.IS_BORDER].astype(bool)).sum()) if len(cells) else 0
    ax.set_title(title or f"{len(cells)} cells, {n_int} interior", fontsize=9)
    handles = [Patch(color=c, label=f"{k}") for k, c in POLYGON_COLORS.items()]
    handles += [Patch(color=OTHER_COLOR, label="other"),
                Patch(color=BORDER_COLOR, alpha=0.5, label="border")]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
              frameon=False, title="sides", title_fontsize=8)
    fig.tight_layout()
    return fig


def plot_cedh(
    cedh_table: pd.DataFrame,
    *,
    reference: pd.DataFrame | None = stats.PUBLISHED_CEDH,
    ax=None,
    label: str = "this data",
    frame: int = -1,
    models: dict | None = None,
):
    """Bar chart of a CEDH with its confidence intervals, against the published one.

    Parameters
    ----------
    cedh_table : DataFrame
        From :func:`segtopo.stats.cedh` (``frame``, ``n_neighbors``, ``count``, ``fraction``,
        ``ci_low``, ``ci_high``; ``amb_low``, ``amb_high`` drawn as a grey bar beside each
        class when present).
    reference : DataFrame or None
        ``n_neighbors``, ``fraction`` drawn as black markers; by default the published pooled
        CEDH (:data:`segtopo.stats.PUBLISHED_CEDH`).
    ax : matplotlib Axes, optional
    label : str
        Legend entry of the bars.
    frame : int
        Which rows to draw (-1 = pooled).
    models : dict of str -> DataFrame, optional
        Model predictions (``n_neighbors``, ``fraction`` or ``p``) drawn as lines.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = axes_or_new(ax, (5.0, 3.4))
    t = cedh_table
    if C.FRAME in t.columns:
        t = t[t[C.FRAME] == frame]
    n = t[C.N_NEIGHBORS].to_numpy()
    f = t[C.FRACTION].to_numpy(float)
    err = np.clip(np.vstack([f - t[C.CI_LOW].to_numpy(float), t[C.CI_HIGH].to_numpy(float) - f]),
                  0, None)
    total = int(t[C.COUNT].sum()) if C.COUNT in t.columns else None
    ax.bar(n, f, width=0.7, color=[POLYGON_COLORS.get(int(k), OTHER_COLOR) for k in n],
           edgecolor="black", linewidth=0.6, alpha=0.85,
           label=f"{label} (N = {total})" if total is not None else label)
    ax.errorbar(n, f, yerr=np.nan_to_num(err), fmt="none", ecolor="black", capsize=3, lw=1)
    # ambiguity band (issue 13): the range of each fraction over the resolutions of the
    # ambiguous four-cell vertices, drawn beside the bar when the table has it
    tallest = np.append(f, 0)
    if C.AMB_LOW in t.columns and t[C.AMB_LOW].notna().any():
        lo_a, hi_a = t[C.AMB_LOW].to_numpy(float), t[C.AMB_HIGH].to_numpy(float)
        ax.bar(n + 0.43, np.nan_to_num(hi_a - lo_a), bottom=np.nan_to_num(lo_a), width=0.14,
               color="0.55", edgecolor="black", linewidth=0.4,
               label="range over ambiguous vertices")
        tallest = np.append(tallest, hi_a)
    if reference is not None:
        ax.plot(reference[C.N_NEIGHBORS], reference[C.FRACTION], "kD", ms=5, mfc="white",
                label="published (Gibson et al.)")
    for i, (name, table) in enumerate((models or {}).items()):
        col = C.FRACTION if C.FRACTION in table.columns else "p"
        ax.plot(table[C.N_NEIGHBORS], table[col], "-o", ms=3, lw=1.4, label=name,
                color=f"C{i + 2}")
    ax.set_xlabel("number of sides n")
    ax.set_ylabel("fraction of cells")
    ax.set_xticks(n)
    ax.set_ylim(0, max(0.55, float(np.nanmax(tallest)) * 1.2))
    ax.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    return fig
