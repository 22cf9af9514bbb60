"""The one idiom every figure function shares: draw into a given Axes or a new Figure."""

from __future__ import annotations

from matplotlib.figure import Figure


def axes_or_new(ax, figsize: tuple[float, float]):
    """Return ``(figure, axes)``: ``ax`` and its figure, or a new single-axes figure."""
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=figsize)
    return fig, fig.add_subplot()


def fixed_margins(fig, *, left: float = 0.8, right: float = 0.2, bottom: float = 0.6,
                  top: float = 0.2) -> None:
    """Place a single-axes figure's axes with margins in inches.

    A fixed layout instead of ``tight_layout``, which lays every text out twice and is
    most of the cost of a small figure.
    """
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h)


def log_ticks_plain(ax) -> None:
    """Label a log-scaled y axis 0.01, 0.1, 1 (plain text, no mathtext to parse)."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())
