"""Polygon-class overlays drawn straight into pixels (Pillow), with outlines and a scale bar.

The report's overlays and time-lapse animations are images of images: drawing them with
numpy and Pillow instead of matplotlib takes a few tens of milliseconds rather than
seconds, and the text is laid out in output pixels, so it stays legible whatever the
image size. Each cell is coloured by its number of neighbours (the paper's Fig. 1b
colours), border cells (left out of the statistics) are drawn dimmed, and every cell is
outlined so neighbouring cells of one class stay apart.

* :func:`overlay_rgb` composites the membrane image, the class colours and the outlines
  (an array, also used by :func:`segtopo.figures.images.plot_polygon_overlay`);
* :func:`overlay_image` adds a title, the legend and a scale bar (a ``PIL.Image``);
* :func:`save_overlay` writes it as PNG; :func:`save_timelapse_animation` writes an
  animated GIF of a time-lapse with the divisions and T1 changes of each frame marked.
"""

from __future__ import annotations

import functools
import importlib.util
import os
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo.figures._colors import BORDER_COLOR, OTHER_COLOR, POLYGON_COLORS, class_lut

__all__ = ["overlay_rgb", "overlay_image", "save_overlay", "save_timelapse_animation",
           "timelapse_frames", "timelapse_pictures", "save_gif",
           "scale_bar_length"]

_OUTLINE_RGB = np.array([25, 25, 25], np.float32)
_DIVISION_RGB = (255, 0, 200)
_T1_GAINED_RGB = (255, 230, 0)
_T1_LOST_RGB = (255, 120, 0)


@functools.cache
def _font_path(bold: bool) -> str | None:
    spec = importlib.util.find_spec("matplotlib")  # DejaVu ships with matplotlib
    if spec is None or not spec.submodule_search_locations:
        return None
    name = "DejaVuSans-Bold.ttf" if bold else "DejaVuSans.ttf"
    path = os.path.join(spec.submodule_search_locations[0], "mpl-data", "fonts", "ttf", name)
    return path if os.path.isfile(path) else None


@functools.cache
def _font(size: int, bold: bool = False):
    from PIL import ImageFont

    path = _font_path(bold)
    return ImageFont.truetype(path, size) if path else ImageFont.load_default(size)


def _stretch(image) -> np.ndarray:
    """Grey values 0..1 from the 1st..99.5th percentiles (for display only)."""
    img = np.asarray(image, dtype=np.float32)
    lo, hi = np.percentile(img, [1, 99.5])
    return np.clip((img - lo) / max(float(hi - lo), 1e-12), 0, 1)


def _rgb255(colour) -> tuple[int, int, int]:
    return tuple(int(round(255 * c)) for c in colour)


def _upscale(a: np.ndarray, k: int) -> np.ndarray:
    return a if k == 1 else np.repeat(np.repeat(a, k, axis=0), k, axis=1)


def _zoom(shape, target: int) -> int:
    """Integer zoom that brings the larger side near ``target`` pixels (at least 1)."""
    return max(1, int(round(target / max(shape))))


def _zoom_at_most(shape, target: int) -> int:
    """Integer zoom that keeps the larger side at most ``target`` pixels (at least 1)."""
    return max(1, int(target // max(shape)))


def overlay_rgb(image, labels, cells: pd.DataFrame, *, alpha: float = 0.55,
                zoom: int = 1) -> np.ndarray:
    """Composite the membrane image, the polygon-class colours and the cell outlines.

    Parameters
    ----------
    image : (M, N) ndarray or None
        Drawn in grey underneath (percentile-stretched); None gives a white background
        and opaque colours.
    labels : (M, N) ndarray of int
        0 = membrane / background.
    cells : DataFrame
        The cell table of ``labels`` (``label``, ``n_neighbors``, ``is_border``).
    alpha : float
        Opacity of the colours over the image.
    zoom : int
        Integer upscaling (nearest neighbour) before the 1-pixel outlines are drawn.

    Returns
    -------
    (M * zoom, N * zoom, 3) ndarray of uint8

    Examples
    --------
    >>> import numpy as np, pandas as pd
    >>> lab = np.array([[1, 1, 2, 2]] * 3)
    >>> cells = pd.DataFrame({"label": [1, 2], "n_neighbors": [6, 5], "is_border": [0, 0]})
    >>> rgb = overlay_rgb(None, lab, cells)
    >>> rgb.shape, rgb.dtype.name, rgb[0, 0].tolist(), rgb[0, 1].tolist()  # 6: red; outline
    ((3, 4, 3), 'uint8', [230, 26, 26], [76, 25, 25])
    """
    labels = np.asarray(labels)
    rgb_lut, a_lut = class_lut(labels, cells, border_alpha=0.45)
    rgb_lut = rgb_lut * 255.0
    if image is None:  # colours over white: one colour per label, looked up
        lut = np.clip(255.0 * (1 - a_lut[:, None]) + rgb_lut * a_lut[:, None] + 0.5, 0, 255)
        out = lut.astype(np.uint8)[labels]
    else:
        a_lut = (a_lut * float(alpha)).astype(np.float32)
        a = a_lut[labels][..., None]
        grey = _stretch(image)[..., None] * np.float32(255.0)
        out = np.clip(grey * (1 - a) + rgb_lut.astype(np.float32)[labels] * a + 0.5, 0,
                      255).astype(np.uint8)
    out = _upscale(out, zoom)
    lab = _upscale(labels, zoom)
    edge = np.zeros(lab.shape, bool)
    diff_r = lab[:, :-1] != lab[:, 1:]
    diff_d = lab[:-1, :] != lab[1:, :]
    edge[:, :-1] |= diff_r & (lab[:, :-1] > 0)
    edge[:, 1:] |= diff_r & (lab[:, 1:] > 0) & (lab[:, :-1] == 0)
    edge[:-1, :] |= diff_d & (lab[:-1, :] > 0)
    edge[1:, :] |= diff_d & (lab[1:, :] > 0) & (lab[:-1, :] == 0)
    if image is None:
        edge |= lab == 0
    out[edge] = (0.25 * out[edge] + 0.75 * _OUTLINE_RGB + 0.5).astype(np.uint8)
    return out


def scale_bar_length(width_px: float, pixel_size: float | None) -> tuple[float, str]:
    """A round scale-bar length near a fifth of the width: (length in pixels, its label).

    Examples
    --------
    >>> scale_bar_length(360, 0.25)
    (40.0, '10 µm')
    >>> scale_bar_length(500, None)
    (100.0, '100 px')
    """
    unit = pixel_size if pixel_size else 1.0
    target = width_px * unit / 5.0
    mag = 10 ** np.floor(np.log10(target))
    nice = max(m * mag for m in (1, 2, 5) if m * mag <= target)
    label = f"{nice:g} µm" if pixel_size else f"{nice:g} px"
    return float(nice / unit), label


def _legend_entries(markers: bool):
    items = [(f"{k}", _rgb255(c), "box") for k, c in POLYGON_COLORS.items()]
    items += [("other", _rgb255(OTHER_COLOR), "box"),
              ("border", _rgb255(0.5 * np.array(OTHER_COLOR) + 0.5 * np.array(BORDER_COLOR)),
               "box")]
    if markers:
        items += [("division", _DIVISION_RGB, "ring"), ("T1 new contact", _T1_GAINED_RGB, "line"),
                  ("T1 lost contact", _T1_LOST_RGB, "line")]
    return items


def _draw_markers(draw, zoom: float, marks: dict, radius: float, top: int) -> None:
    lw = max(2, int(round(zoom * 1.2)))
    for y0, x0, y1, x1, gained in marks.get("t1", []):
        colour = _T1_GAINED_RGB if gained else _T1_LOST_RGB
        pts = [(x0 * zoom, top + y0 * zoom), (x1 * zoom, top + y1 * zoom)]
        draw.line(pts, fill=(0, 0, 0), width=lw + 2)
        draw.line(pts, fill=colour, width=lw)
    for y, x in marks.get("divisions", []):
        r = radius * zoom
        box = [x * zoom - r, top + y * zoom - r, x * zoom + r, top + y * zoom + r]
        draw.ellipse(box, outline=(0, 0, 0), width=lw + 2)
        draw.ellipse(box, outline=_DIVISION_RGB, width=lw)


def overlay_image(image, labels, cells: pd.DataFrame, *, title: str | None = None,
                  pixel_size: float | None = None, alpha: float = 0.55, width: int = 720,
                  marks: dict | None = None, subtitle: str | None = None,
                  zoom: int | None = None):
    """The overlay as a picture: title, legend of the classes and a scale bar.

    Parameters
    ----------
    image, labels, cells, alpha
        As in :func:`overlay_rgb`.
    title : str, optional
        Default: ``"<cells> cells, <interior> interior"``.
    pixel_size : float, optional
        Microns per pixel; the scale bar is in microns when given, in pixels otherwise.
    width : int
        About the width of the image part in output pixels (the zoom is an integer).
    marks : dict, optional
        ``divisions``: list of (y, x); ``t1``: list of (y0, x0, y1, x1, gained) in image
        pixels; drawn as rings and lines, and added to the legend.
    zoom : int, optional
        Integer upscaling of the image; default: the one that brings it near ``width``.
    subtitle : str, optional
        A second, smaller line under the title.

    Returns
    -------
    PIL.Image.Image
    """
    from PIL import Image, ImageDraw

    labels = np.asarray(labels)
    h, w = labels.shape
    zoom = _zoom((h, w), width) if zoom is None else int(zoom)
    rgb = overlay_rgb(image, labels, cells, alpha=alpha, zoom=zoom)
    if rgb.shape[1] > 2 * width:  # a large image: shrink (outlines may thin out)
        f = 2 * width / rgb.shape[1]
        pic = Image.fromarray(rgb).resize((int(rgb.shape[1] * f), int(rgb.shape[0] * f)),
                                          Image.Resampling.BOX)
        scale = zoom * f
    else:
        pic, scale = Image.fromarray(rgb), float(zoom)
    iw, ih = pic.size
    fs = max(14, int(round(iw / 38)))
    title_font, text_font = _font(fs + 2, bold=True), _font(fs)
    n_int = int((~cells[C.IS_BORDER].astype(bool)).sum()) if len(cells) else 0
    title = title or f"{len(cells)} cells, {n_int} interior"
    head = int(fs * 2.2) + (int(fs * 1.4) if subtitle else 0)
    entries = _legend_entries(bool(marks))
    legend_w = int(fs * 3.2 + max(text_font.getlength(e[0]) for e in
                                  [("neighbours n", None, None), *entries]))
    canvas = Image.new("RGB", (iw + legend_w, max(ih + head, head + int(fs * 1.6) *
                                                    (len(entries) + 2))), (255, 255, 255))
    canvas.paste(pic, (0, head))
    draw = ImageDraw.Draw(canvas)
    draw.text((4, int(fs * 0.4)), title, fill=(0, 0, 0), font=title_font)
    if subtitle:
        draw.text((4, int(fs * 2.0)), subtitle, fill=(60, 60, 60), font=text_font)
    if marks:
        radius = (float(np.sqrt(np.median(cells[C.AREA]) / np.pi))
                  if len(cells) and C.AREA in cells.columns else 8.0)
        _draw_markers(draw, scale, marks, radius, head)
    # legend
    x0, y = iw + int(fs * 0.6), head
    draw.text((x0, y), "neighbours n", fill=(0, 0, 0), font=text_font)
    y += int(fs * 1.6)
    sw = int(fs * 1.2)
    for text, colour, kind in entries:
        if kind == "box":
            draw.rectangle([x0, y, x0 + sw, y + sw], fill=colour, outline=(25, 25, 25))
        elif kind == "ring":
            draw.ellipse([x0, y, x0 + sw, y + sw], outline=colour, width=max(2, fs // 6))
        else:
            draw.line([(x0, y + sw), (x0 + sw, y)], fill=colour, width=max(3, fs // 5))
        draw.text((x0 + sw + int(fs * 0.5), y - 1), text, fill=(0, 0, 0), font=text_font)
        y += int(fs * 1.6)
    # scale bar, bottom left of the image
    length, label = scale_bar_length(w, pixel_size)
    bar = length * scale
    bx, by = int(fs * 0.8), head + ih - int(fs * 1.0)
    tw = draw.textlength(label, font=text_font)
    draw.rectangle([bx - 6, by - int(fs * 1.9), bx + max(bar, tw) + 6, by + 10],
                   fill=(0, 0, 0))
    draw.rectangle([bx, by, bx + bar, by + 5], fill=(255, 255, 255))
    draw.text((bx, by - int(fs * 1.6)), label, fill=(255, 255, 255), font=text_font)
    return canvas


def overlay_png(image, labels, cells: pd.DataFrame, **kwargs) -> bytes:
    """:func:`overlay_image` encoded as PNG bytes (what :func:`save_overlay` writes)."""
    import io

    buf = io.BytesIO()
    overlay_image(image, labels, cells, **kwargs).save(buf, format="PNG", compress_level=2)
    return buf.getvalue()


def save_overlay(path, image, labels, cells: pd.DataFrame, **kwargs) -> Path:
    """Write :func:`overlay_image` as a PNG (atomically); ``kwargs`` as there."""
    from segtopo._atomic import write_bytes

    return write_bytes(path, overlay_png(image, labels, cells, **kwargs))


def _frame_marks(t: int, tracks: pd.DataFrame, divisions: pd.DataFrame, t1: pd.DataFrame,
                 since: int) -> dict:
    """Marks of the events of frames ``since`` < f <= ``t`` drawn on frame ``t``."""
    marks = {"divisions": [], "t1": []}
    if divisions is not None and len(divisions):
        d = divisions[(divisions[C.FRAME] > since) & (divisions[C.FRAME] <= t)]
        marks["divisions"] = list(zip(d[C.Y].tolist(), d[C.X].tolist(), strict=True))
    if t1 is not None and len(t1):
        e = t1[(t1[C.FRAME] > since) & (t1[C.FRAME] <= t)]
        if len(e):
            pos = tracks[tracks[C.FRAME] == t].set_index(C.TRACK_ID)[[C.Y, C.X]]
            a = pos.reindex(e["track_a"].to_numpy())
            b = pos.reindex(e["track_b"].to_numpy())
            ok = a[C.Y].notna().to_numpy() & b[C.Y].notna().to_numpy()
            gained = (e["kind"] == "gained").to_numpy()
            marks["t1"] = [(ya, xa, yb, xb, bool(g)) for ya, xa, yb, xb, g, k in zip(
                a[C.Y], a[C.X], b[C.Y], b[C.X], gained, ok, strict=True) if k]
    return marks


def save_timelapse_animation(path, frames, cells: pd.DataFrame, *, tracks=None,
                             divisions=None, t1=None, pixel_size=None, frame_interval=None,
                             n_frames: int, name: str = "", max_frames: int = 40,
                             width: int = 640, ms_per_frame: int = 700,
                             show_image: bool = False) -> Path:
    """Write an animated GIF of a time-lapse with its divisions and T1 changes marked.

    Parameters
    ----------
    path : str or Path
        The ``.gif`` to write (atomically).
    frames : iterable of (image or None, labels)
        The frames in time order, streamed; only the frames drawn are kept (small copies).
    cells : DataFrame
        The cell table of the whole stack (``frame`` column).
    tracks, divisions, t1 : DataFrame, optional
        segtopo's tables: a division is drawn as a ring on the mother's position in the
        first frame of its daughters; a T1 change as a line between the two cells' centres
        (yellow: new contact, orange: lost contact) in the first frame of the new state.
    pixel_size, frame_interval : float, optional
        For the scale bar and the time stamps.
    n_frames : int
        Frames in the stack; at most ``max_frames`` evenly spaced ones are drawn, and the
        events of skipped frames are drawn on the next frame shown.
    name : str
        Stack name for the titles.
    width, ms_per_frame
        Size of the image part and display time of a frame.
    show_image : bool
        Draw the membrane image under the colours (default: flat colours and outlines, a
        GIF a tenth of the size).

    Returns
    -------
    Path
    """
    shown = timelapse_frames(n_frames, max_frames)
    pics = timelapse_pictures(
        ((t, image, labels) for t, (image, labels) in enumerate(frames) if t in shown), cells,
        tracks=tracks, divisions=divisions, t1=t1, pixel_size=pixel_size,
        frame_interval=frame_interval, n_frames=n_frames, name=name, width=width,
        show_image=show_image)
    return save_gif(path, pics, ms_per_frame=ms_per_frame, divisions=divisions, t1=t1)


def timelapse_frames(n_frames: int, max_frames: int = 40) -> list[int]:
    """The frames an animation of ``n_frames`` frames draws: at most ``max_frames``, evenly spaced.

    Examples
    --------
    >>> timelapse_frames(5, 3)
    [0, 2, 4]
    """
    return np.unique(np.linspace(0, max(n_frames - 1, 0), min(n_frames, max_frames)).round()
                     .astype(int)).tolist()


def timelapse_pictures(frames, cells: pd.DataFrame, *, tracks=None, divisions=None, t1=None,
                       pixel_size=None, frame_interval=None, n_frames: int, name: str = "",
                       width: int = 640, show_image: bool = False, since: int = -1) -> list:
    """The pictures of :func:`save_timelapse_animation` (palette images), frame by frame.

    ``frames``: (frame index, image or None, labels) of the frames to draw, in time order;
    ``since``: the frame drawn before the first of them (-1: none), whose events are not
    marked again. So the pictures of an animation can be drawn in parts (on several
    workers) and saved together with :func:`save_gif`, the same bytes.
    """
    by_frame = dict(tuple(cells.groupby(C.FRAME)))
    pics, prev = [], since
    n_div = len(divisions) if divisions is not None else 0
    n_t1 = len(t1) if t1 is not None else 0
    for t, image, labels in frames:
        marks = _frame_marks(t, tracks, divisions, t1, prev) if tracks is not None else None
        when = f", {t * frame_interval / 60:g} min" if frame_interval else ""
        if marks is None:
            sub = None
        elif prev < 0:
            sub = f"first frame; {n_div} divisions and {n_t1} T1 changes follow"
        else:
            sub = (f"{len(marks['divisions'])} division(s), {len(marks['t1'])} T1 change(s) "
                   "since the last frame shown")
        pic = overlay_image(image if show_image else None, labels,
                            by_frame.get(t, cells.iloc[:0]), pixel_size=pixel_size,
                            width=width, marks=marks or {"divisions": [], "t1": []},
                            title=f"{name} frame {t} of {n_frames - 1}{when}", subtitle=sub,
                            zoom=_zoom_at_most(labels.shape, width))
        pics.append(pic.quantize(colors=255, method=2, dither=0))
        prev = t
    return pics


def save_gif(path, pics: list, *, ms_per_frame: int = 700, divisions=None, t1=None) -> Path:
    """Write the pictures of :func:`timelapse_pictures` as an animated GIF (atomically)."""
    from segtopo._atomic import atomic_path

    if not pics:
        raise ValueError("no frame to draw")
    n_div = len(divisions) if divisions is not None else 0
    n_t1 = len(t1) if t1 is not None else 0
    with atomic_path(path) as tmp:
        pics[0].save(tmp, format="GIF", save_all=True, append_images=pics[1:],
                     duration=ms_per_frame, loop=0, optimize=False,
                     comment=f"segtopo: {n_div} divisions, {n_t1} T1 changes")
    return Path(path)
