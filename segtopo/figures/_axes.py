"""The one idiom every figure function shares: draw into a given Axes or a new Figure."""

from __future__ import annotations

from matplotlib.figure import Figure


def axes_or_new(ax, figsize: tuple[float, float]):
    """Return ``(figure, axes)``: ``ax`` and its figure, or a new single-axes figure."""
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=figsize)
    return fig, fig.add_subplot()
