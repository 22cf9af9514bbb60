"""Figures of single images: polygon-class overlays and CEDH bar charts.

The figures are :class:`matplotlib.figure.Figure` objects built without pyplot, so they
need no display and no global backend; save them with :func:`segtopo._atomic.save_figure`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.legend_handler import HandlerTuple
from matplotlib.patches import Patch

from segtopo import _columns as C
from segtopo import stats
from segtopo.figures._axes import axes_or_new, fixed_margins
from segtopo.figures._colors import BORDER_COLOR, OTHER_COLOR, POLYGON_COLORS, class_lut
from segtopo.figures._series import cedh_series

__all__ = ["POLYGON_COLORS", "OTHER_COLOR", "BORDER_COLOR", "polygon_color_image",
           "plot_polygon_overlay", "plot_cedh"]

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
    rgb, alpha = class_lut(labels, cells, border_alpha=border_alpha)
    return np.concatenate([rgb, alpha[:, None]], axis=1)[labels]


def plot_polygon_overlay(
    image, labels, cells: pd.DataFrame, *, ax=None, alpha: float = 0.55, title: str | None = None,
    pixel_size: float | None = None,
):
    """Draw cells coloured by polygon class, outlined, over the image (the paper's Fig. 1b).

    The pixels come from :func:`segtopo.figures.overlay.overlay_rgb` (the same picture as
    the report's overlays); this function adds the legend and a scale bar in a
    matplotlib figure, for use in your own panels.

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
    pixel_size : float, optional
        Microns per pixel, for the scale bar (pixels when absent).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from segtopo.figures.overlay import overlay_rgb, scale_bar_length

    labels = np.asarray(labels)
    h, w = labels.shape
    scale = 7.0 / max(h, w)
    fig, ax = axes_or_new(ax, (max(w * scale, 3.5) + 1.8, max(h * scale, 3.0)))
    zoom = max(1, int(round(900 / max(h, w))))
    ax.imshow(overlay_rgb(image, labels, cells, alpha=alpha, zoom=zoom), interpolation="nearest",
              extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    ax.set_axis_off()
    n_int = int((~cells[C.IS_BORDER].astype(bool)).sum()) if len(cells) else 0
    ax.set_title(title or f"{len(cells)} cells, {n_int} interior", fontsize=11)
    length, text = scale_bar_length(w, pixel_size)
    x0, y0 = 0.04 * w, 0.95 * h
    ax.plot([x0, x0 + length], [y0, y0], color="white", lw=4, solid_capstyle="butt")
    ax.text(x0, y0 - 0.02 * h, text, color="white", fontsize=10, va="bottom",
            bbox={"facecolor": "black", "alpha": 0.6, "lw": 0, "pad": 2})
    handles = [Patch(color=c, label=f"{k}") for k, c in POLYGON_COLORS.items()]
    handles += [Patch(color=OTHER_COLOR, label="other"),
                Patch(color=BORDER_COLOR, alpha=0.5, label="border")]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=10,
              frameon=False, title="neighbours n", title_fontsize=10)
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
    own = ax is None
    fig, ax = axes_or_new(ax, (5.0, 3.4))
    bars = cedh_series(cedh_table, frame)
    n, f, err, total = bars["n"], bars["f"], bars["err"], bars["total"]
    colours = [POLYGON_COLORS.get(int(k), OTHER_COLOR) for k in n]
    ax.bar(n, f, width=0.7, color=colours, edgecolor="black", linewidth=0.6, alpha=0.85)
    ax.errorbar(n, f, yerr=err, fmt="none", ecolor="black", capsize=3, lw=1)
    # the bars' legend entry shows their class colours side by side
    swatch = tuple(Patch(facecolor=c, edgecolor="black", linewidth=0.6, alpha=0.85)
                   for c in dict.fromkeys(colours))
    handles = [swatch]
    names = [f"{label} (N = {total})" if total is not None else label]
    # ambiguity band (issue 13): the range of each fraction over the resolutions of the
    # ambiguous four-cell vertices, drawn beside the bar when the table has it
    tallest = np.append(f + err[1], 0)
    if bars["amb"] is not None:
        lo_a, hi_a = bars["amb"]
        handles.append(ax.bar(n + 0.43, np.nan_to_num(hi_a - lo_a), bottom=np.nan_to_num(lo_a),
                              width=0.14, color="0.55", edgecolor="black", linewidth=0.4))
        names.append("range over ambiguous vertices")
        tallest = np.append(tallest, hi_a)
    if reference is not None:
        handles += ax.plot(reference[C.N_NEIGHBORS], reference[C.FRACTION], "kD", ms=5,
                           mfc="white")
        names.append("published (Gibson et al.)")
    for i, (name, table) in enumerate((models or {}).items()):
        col = C.FRACTION if C.FRACTION in table.columns else "p"
        handles += ax.plot(table[C.N_NEIGHBORS], table[col], "-o", ms=3, lw=1.4,
                           color=f"C{i + 2}")
        names.append(name)
    ax.set_xlabel("number of neighbours n")
    ax.set_ylabel("fraction of cells")
    ax.set_xticks(n)
    ax.set_ylim(0, max(0.55, float(np.nanmax(tallest)) * 1.1))
    # the legend beside the axes (above them in a panel), never over the bars or lines
    where = ({"loc": "upper left", "bbox_to_anchor": (1.02, 1.0)} if own else
             {"loc": "lower left", "bbox_to_anchor": (0.0, 1.01), "ncol": 2})
    ax.legend(handles, names, fontsize=9 if own else 8, frameon=False,
              handler_map={tuple: HandlerTuple(ndivide=None, pad=0)}, **where)
    if own:
        legend_w = 0.75 + 0.068 * max(len(s) for s in names)
        fig.set_size_inches(4.6 + legend_w, 3.4)
        fixed_margins(fig, left=0.75, right=legend_w + 0.1)
    return fig
