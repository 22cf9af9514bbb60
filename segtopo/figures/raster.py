"""The pipeline's charts drawn with Pillow: CEDH, sigma_n and a_n PNGs in milliseconds.

matplotlib costs about half a second to import and a few tenths of a second per chart,
which made the figures most of a batch's run time. These charts draw the same series
(:mod:`segtopo.figures._series`) as :func:`segtopo.figures.images.plot_cedh`,
:func:`segtopo.figures.tracking.plot_sigma` and :func:`segtopo.figures.tracking.plot_a_n`
straight into pixels, supersampled twice for smooth lines. Use the matplotlib functions for
figures of your own; these write files.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo.figures._colors import OTHER_COLOR, POLYGON_COLORS
from segtopo.figures._series import a_n_series, cedh_series, sigma_curves
from segtopo.figures.overlay import _font, _rgb255

__all__ = ["save_cedh_chart", "save_sigma_chart", "save_a_n_chart", "nice_ticks"]

CYCLE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
         (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))
"""matplotlib's default colour cycle (C0..C9), so both renderers agree."""

_SS = 2  # supersampling


def nice_ticks(lo: float, hi: float, n: int = 6) -> list[float]:
    """Round tick values covering ``lo`` .. ``hi`` (about ``n`` of them).

    Examples
    --------
    >>> nice_ticks(0, 0.55)
    [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    """
    span = max(hi - lo, 1e-12)
    raw = span / n
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    out, v = [], first
    while v <= hi + 1e-9 * step:
        out.append(round(v, 12))
        v += step
    return out


def _label(v: float) -> str:
    return f"{v:g}"


class _Chart:
    """One axes in a white canvas; coordinates in final pixels, drawn at ``_SS`` x."""

    def __init__(self, *, xlim, ylim, log_y=False, width=460, height=340, left=78, bottom=58,
                 top=18, right=18, legend_width=0):
        from PIL import Image, ImageDraw

        self.w, self.h = width + legend_width, height
        self.box = (left, top, width - right, height - bottom)
        self.xlim, self.ylim, self.log_y = xlim, ylim, log_y
        self.img = Image.new("RGB", (self.w * _SS, self.h * _SS), (255, 255, 255))
        self.draw = ImageDraw.Draw(self.img)
        self.font = _font(14 * _SS)
        self.small = _font(12 * _SS)

    # coordinates ---------------------------------------------------------------------
    def x(self, v):
        x0, _, x1, _ = self.box
        lo, hi = self.xlim
        return (x0 + (np.asarray(v, float) - lo) / (hi - lo) * (x1 - x0)) * _SS

    def y(self, v):
        _, y0, _, y1 = self.box
        lo, hi = self.ylim
        v = np.asarray(v, float)
        if self.log_y:
            v, lo, hi = np.log10(np.maximum(v, 1e-300)), math.log10(lo), math.log10(hi)
        return (y1 - (v - lo) / (hi - lo) * (y1 - y0)) * _SS

    # furniture -----------------------------------------------------------------------
    def axes(self, xticks, xlabel: str, ylabel: str) -> None:
        x0, y0, x1, y1 = (c * _SS for c in self.box)
        d = self.draw
        if self.log_y:
            lo, hi = self.ylim
            yt = [10.0 ** k for k in range(math.ceil(math.log10(lo)),
                                           math.floor(math.log10(hi)) + 1)]
        else:
            yt = nice_ticks(*self.ylim)
        for v in yt:
            yy = float(self.y(v))
            d.line([(x0 - 5 * _SS, yy), (x0, yy)], fill=(0, 0, 0), width=_SS)
            text = _label(v)
            tw = d.textlength(text, font=self.font)
            d.text((x0 - 8 * _SS - tw, yy - 8 * _SS), text, fill=(0, 0, 0), font=self.font)
        for v in xticks:
            xx = float(self.x(v))
            d.line([(xx, y1), (xx, y1 + 5 * _SS)], fill=(0, 0, 0), width=_SS)
            text = _label(v)
            tw = d.textlength(text, font=self.font)
            d.text((xx - tw / 2, y1 + 7 * _SS), text, fill=(0, 0, 0), font=self.font)
        d.rectangle([x0, y0, x1, y1], outline=(0, 0, 0), width=_SS)
        tw = d.textlength(xlabel, font=self.font)
        d.text(((x0 + x1) / 2 - tw / 2, y1 + 28 * _SS), xlabel, fill=(0, 0, 0), font=self.font)
        self._vertical_text(ylabel, 6 * _SS, (y0 + y1) / 2)

    def _vertical_text(self, text: str, x: float, ymid: float) -> None:
        from PIL import Image, ImageDraw

        tw = int(self.draw.textlength(text, font=self.font)) + 4
        th = 18 * _SS
        tmp = Image.new("RGB", (tw, th), (255, 255, 255))
        ImageDraw.Draw(tmp).text((2, 0), text, fill=(0, 0, 0), font=self.font)
        rot = tmp.rotate(90, expand=True)
        self.img.paste(rot, (int(x), int(ymid - rot.size[1] / 2)))

    # marks ---------------------------------------------------------------------------
    def bars(self, x, h, width, colours) -> None:
        for xi, hi, c in zip(x, h, colours, strict=True):
            if not np.isfinite(hi):
                continue
            xa, xb = float(self.x(xi - width / 2)), float(self.x(xi + width / 2))
            ya, yb = float(self.y(hi)), float(self.y(self.ylim[0]))
            self.draw.rectangle([xa, min(ya, yb), xb, max(ya, yb)], fill=c, outline=(0, 0, 0),
                                width=_SS)

    def ranges(self, x, lo, hi, width, colour) -> None:
        """Boxes from ``lo`` to ``hi`` centred on ``x`` (e.g. a range over resolutions)."""
        for xi, a, b in zip(x, lo, hi, strict=True):
            if not (np.isfinite(a) and np.isfinite(b)):
                continue
            xa, xb = float(self.x(xi - width / 2)), float(self.x(xi + width / 2))
            ya, yb = float(self.y(min(b, self.ylim[1]))), float(self.y(max(a, self.ylim[0])))
            self.draw.rectangle([xa, min(ya, yb), xb, max(ya, yb) + _SS], fill=colour,
                                outline=(0, 0, 0), width=_SS)

    def errorbars(self, x, y, below, above, colour, cap=4) -> None:
        for xi, yi, b, a in zip(x, y, below, above, strict=True):
            xx = float(self.x(xi))
            ya, yb = float(self.y(max(yi - b, self.ylim[0]))), float(self.y(min(yi + a,
                                                                                self.ylim[1])))
            self.draw.line([(xx, ya), (xx, yb)], fill=colour, width=int(1.5 * _SS))
            for yy, v in ((ya, yi - b), (yb, yi + a)):
                if self.ylim[0] <= v <= self.ylim[1]:
                    self.draw.line([(xx - cap * _SS, yy), (xx + cap * _SS, yy)], fill=colour,
                                   width=int(1.5 * _SS))

    def markers(self, x, y, shape: str, colour, *, size=5, fill=None) -> None:
        for xi, yi in zip(x, y, strict=True):
            if not (np.isfinite(yi) and self.ylim[0] <= yi <= self.ylim[1]):
                continue
            self._marker(float(self.x(xi)), float(self.y(yi)), shape, colour, size, fill)

    def _marker(self, cx, cy, shape, colour, size, fill) -> None:
        r = size * _SS
        face = colour if fill is None else fill
        if shape == "o":
            self.draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=face, outline=colour,
                              width=_SS)
        elif shape == "D":
            pts = [(cx, cy - r), (cx + r, cy), (cx, cy + r), (cx - r, cy)]
            self.draw.polygon(pts, fill=face, outline=colour, width=int(1.5 * _SS))
        elif shape == "v":
            pts = [(cx - r, cy - r), (cx + r, cy - r), (cx, cy + r)]
            self.draw.polygon(pts, fill=face, outline=colour, width=_SS)

    def line(self, x, y, colour, width=2.0) -> None:
        ok = np.isfinite(np.asarray(y, float))
        pts = list(zip(self.x(np.asarray(x)[ok]).tolist(),
                       self.y(np.clip(np.asarray(y, float)[ok], *self.ylim)).tolist(),
                       strict=True))
        if len(pts) >= 2:
            self.draw.line(pts, fill=colour, width=int(width * _SS), joint="curve")

    def band(self, x, lo, hi, colour, alpha=0.18) -> None:
        from PIL import Image, ImageDraw

        lo = np.clip(np.asarray(lo, float), *self.ylim)
        hi = np.clip(np.asarray(hi, float), *self.ylim)
        xs = self.x(x)
        pts = list(zip(xs.tolist(), self.y(hi).tolist(), strict=True)) + list(
            zip(xs[::-1].tolist(), self.y(lo)[::-1].tolist(), strict=True))
        layer = Image.new("L", self.img.size, 0)
        ImageDraw.Draw(layer).polygon(pts, fill=int(255 * alpha))
        self.img.paste(Image.new("RGB", self.img.size, colour), (0, 0), layer)

    def legend(self, entries, *, at: str = "right") -> None:
        """Draw the legend beside (``right``) or inside (``upper left``) the axes.

        ``entries``: (kind, colour or colours, text); kinds ``swatches``, ``marker:<shape>``,
        ``line``, ``band``, ``errmarker``.
        """
        x0, y0, x1, _ = (c * _SS for c in self.box)
        px, py = (x1 + 14 * _SS, y0) if at == "right" else (x0 + 10 * _SS, y0 + 8 * _SS)
        d = self.draw
        for kind, colour, text in entries:
            cy = py + 9 * _SS
            if kind == "swatches":  # the bars' class colours side by side
                step = 24.0 / max(len(colour), 1)
                for i, c in enumerate(colour):
                    d.rectangle([px + i * step * _SS, cy - 6 * _SS, px + (i + 1) * step * _SS,
                                 cy + 6 * _SS], fill=c, outline=(0, 0, 0), width=1)
            elif kind.startswith("marker:"):
                self._marker(px + 12 * _SS, cy, kind.split(":")[1], colour, 4,
                             (255, 255, 255) if kind.endswith("D") else None)
            elif kind == "errmarker":
                d.line([(px + 12 * _SS, cy - 7 * _SS), (px + 12 * _SS, cy + 7 * _SS)],
                       fill=colour, width=int(1.5 * _SS))
                self._marker(px + 12 * _SS, cy, "o", colour, 4, None)
            elif kind == "line":
                d.line([(px, cy), (px + 24 * _SS, cy)], fill=colour, width=2 * _SS)
            elif kind == "band":
                d.rectangle([px, cy - 6 * _SS, px + 24 * _SS, cy + 6 * _SS],
                            fill=tuple(int(255 - 0.18 * (255 - c)) for c in colour))
            lines = text.split("\n")
            for k, ln in enumerate(lines):
                d.text((px + 30 * _SS, py + k * 16 * _SS), ln, fill=(0, 0, 0), font=self.small)
            py += (16 * len(lines) + 7) * _SS

    def save(self, path) -> Path:
        from PIL import Image

        from segtopo._atomic import atomic_path

        out = self.img.resize((self.w, self.h), Image.Resampling.BOX)  # 2 x 2 mean
        with atomic_path(path) as tmp:
            out.save(tmp, format="PNG", compress_level=3)
        return Path(path)


def _legend_width(texts, px_per_char: float = 7.0) -> int:
    return int(50 + px_per_char * max(len(line) for t in texts for line in t.split("\n")))


def save_cedh_chart(path, cedh_table: pd.DataFrame, *, label: str = "this data", frame: int = -1,
                    reference: pd.DataFrame | None = None, models: dict | None = None) -> Path:
    """Write a CEDH bar chart (the series of :func:`segtopo.figures.images.plot_cedh`).

    Parameters
    ----------
    path : str or Path
        PNG to write.
    cedh_table : DataFrame
        From :func:`segtopo.stats.cedh`.
    label : str
        Legend entry of the bars.
    frame : int
        Which rows to draw (-1 = pooled).
    reference : DataFrame, optional
        Default: the published pooled CEDH (:data:`segtopo.stats.PUBLISHED_CEDH`).
    models : dict of str -> DataFrame, optional
        Model predictions (``n_neighbors``, ``fraction``) drawn as lines.

    Returns
    -------
    Path
    """
    from segtopo import _columns as C
    from segtopo import stats

    reference = stats.PUBLISHED_CEDH if reference is None else reference
    bars = cedh_series(cedh_table, frame)
    n, f, err, total = bars["n"], bars["f"], bars["err"], bars["total"]
    amb = bars["amb"]
    tallest = np.append(f + err[1], 0) if amb is None else np.concatenate([f + err[1], amb[1]])
    top = max(0.55, float(np.nanmax(tallest)) * 1.1)
    amb_name = "range over ambiguous vertices"
    names = [f"{label} (N = {total})" if total is not None else label,
             "published (Gibson et al.)", *list(models or {}), *([amb_name] if amb else [])]
    chart = _Chart(xlim=(float(n.min()) - 0.6, float(n.max()) + 0.6) if len(n) else (3, 10),
                   ylim=(0.0, top), legend_width=_legend_width(names))
    colours = [_rgb255(POLYGON_COLORS.get(int(k), OTHER_COLOR)) for k in n]
    chart.bars(n, f, 0.7, colours)
    chart.errorbars(n, f, err[0], err[1], (0, 0, 0))
    entries = [("swatches", list(dict.fromkeys(colours)), names[0])]
    if amb is not None:  # issue 13: each fraction's range over ambiguous-vertex resolutions
        chart.ranges(n + 0.43, amb[0], amb[1], 0.14, (140, 140, 140))
        entries.append(("swatches", [(140, 140, 140)], amb_name))
    chart.markers(reference[C.N_NEIGHBORS], reference[C.FRACTION], "D", (0, 0, 0), size=4,
                  fill=(255, 255, 255))
    entries.append(("marker:D", (0, 0, 0), names[1]))
    for i, (name, table) in enumerate((models or {}).items()):
        col = C.FRACTION if C.FRACTION in table.columns else "p"
        colour = CYCLE[(i + 2) % len(CYCLE)]
        chart.line(table[C.N_NEIGHBORS], table[col], colour, width=1.6)
        chart.markers(table[C.N_NEIGHBORS], table[col], "o", colour, size=2.5)
        entries.append(("line", colour, name))
    chart.axes(n, "number of neighbours n", "fraction of cells")
    chart.legend(entries)
    return chart.save(path)


def save_sigma_chart(path, sigma: pd.DataFrame, fit: dict | None = None, *,
                     label: str = "observed") -> Path:
    """Write a sigma_n chart (the series of :func:`segtopo.figures.tracking.plot_sigma`).

    Returns
    -------
    Path
    """
    from segtopo import _columns as C

    cur = sigma_curves(sigma, fit)
    n, f, below, above = cur["points"]
    values = [*(f - below)[(f - below) > 0], *(f + above), *cur["zero"][1]]
    if cur["law"] is not None:
        values += list(cur["law"][1])
    values = [v for v in values if np.isfinite(v) and v > 0]
    lo = 10 ** math.floor(math.log10(min(values))) if values else 1e-3
    hi = 10 ** math.ceil(math.log10(max(values))) if values else 1.0
    names = [label]
    if len(cur["zero"][0]):
        names.append("no division (95 % upper bound)")
    if cur["law"] is not None:
        names.append(cur["law"][2])
    if cur["band"] is not None:
        names.append("95 % CI of lambda")
    xs = sigma[C.N_NEIGHBORS].to_numpy(float)
    chart = _Chart(xlim=(xs.min() - 0.6, xs.max() + 0.6), ylim=(lo, hi), log_y=True,
                   legend_width=_legend_width(names))
    entries = []
    if cur["band"] is not None:
        chart.band(*cur["band"], CYCLE[3])
    if cur["law"] is not None:
        chart.line(cur["law"][0], cur["law"][1], CYCLE[3])
    chart.errorbars(n, f, below, above, CYCLE[0])
    chart.markers(n, f, "o", CYCLE[0], size=4.5)
    entries.append(("errmarker", CYCLE[0], label))
    if len(cur["zero"][0]):
        chart.markers(*cur["zero"], "v", (140, 180, 215), size=4.5)
        entries.append(("marker:v", (140, 180, 215), "no division (95 % upper bound)"))
    if cur["law"] is not None:
        entries.append(("line", CYCLE[3], cur["law"][2]))
    if cur["band"] is not None:
        entries.append(("band", CYCLE[3], "95 % CI of lambda"))
    chart.axes(xs, "number of neighbours n", "σₙ (divisions per cell per frame)")
    chart.legend(entries)
    return chart.save(path)


def save_a_n_chart(path, a_n: pd.DataFrame) -> Path:
    """Write an a_n^+ / a_n^- chart (the series of :func:`segtopo.figures.tracking.plot_a_n`).

    Returns
    -------
    Path
    """
    from segtopo import _columns as C

    series, top = a_n_series(a_n)
    if top is None:
        vals = [v for _, _, v, _, a in series for v in (v + a) if np.isfinite(v)]
        top = 1.15 * max(vals) if vals and max(vals) > 0 else 1.0
    xs = a_n[C.N_NEIGHBORS].to_numpy(float)
    names = [s[0] for s in series]
    chart = _Chart(xlim=(xs.min() - 0.6, xs.max() + 0.6), ylim=(0.0, top),
                   legend_width=_legend_width(names))
    entries = []
    for (name, n, v, below, above), colour in zip(series, (CYCLE[2], CYCLE[1]), strict=True):
        chart.line(n, v, colour, width=1.6)
        chart.errorbars(n, v, below, above, colour)
        chart.markers(n, v, "o", colour, size=4)
        entries.append(("errmarker", colour, name))
    chart.axes(xs, "number of neighbours n", "edges per cell per frame")
    chart.legend(entries)
    return chart.save(path)
