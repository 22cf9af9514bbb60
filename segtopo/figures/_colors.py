"""The polygon-class colours, in one place for the matplotlib and the Pillow figures."""

from __future__ import annotations

import numpy as np

from segtopo import _columns as C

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
"""Border cells (left out of the statistics) are drawn dark, mixed with their class colour."""


def class_lut(labels: np.ndarray, cells, *, border_alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Colour (0..1 RGB) and opacity of every label value; 0 and unknown labels transparent."""
    top = int(max(np.asarray(labels).max(initial=0), cells[C.LABEL].max() if len(cells) else 0))
    rgb = np.zeros((top + 1, 3))
    alpha = np.zeros(top + 1)
    if len(cells):
        lab = cells[C.LABEL].to_numpy().astype(np.int64)
        col = np.array([POLYGON_COLORS.get(int(k), OTHER_COLOR) for k in cells[C.N_NEIGHBORS]],
                       float).reshape(-1, 3)
        border = cells[C.IS_BORDER].to_numpy().astype(bool)
        rgb[lab] = np.where(border[:, None], 0.5 * col + 0.5 * np.array(BORDER_COLOR), col)
        alpha[lab] = np.where(border, border_alpha, 1.0)
    return rgb, alpha
