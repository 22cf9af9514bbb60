"""A segtopo output folder as napari layer data (numpy / pandas; no napari, no Qt).

An output folder of ``segtopo run`` holds one folder per stack (``labels.tif``,
``cells.csv``, and for a time-lapse ``tracks.csv``, ``divisions.csv``, ``t1.csv``) and a
``manifest.json`` naming the inputs; for a single input given directly (``segtopo run
movie.tif -o out``) the stack's files sit in the output folder itself. ``segtopo track``
writes the tracking files without ``labels.tif`` (its labels are the ``maskTTT.tif``
frames). :func:`layer_data` turns one stack folder into napari's ``(data, kwargs,
layer_type)`` tuples.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._validate import InputError

LABEL_FILE = "labels.tif"
LABEL_ZARR = "labels.ome.zarr"
"""What ``segtopo run --labels-format zarr`` writes instead of ``labels.tif``."""
DIVISION_COLOR = (1.0, 0.0, 1.0, 1.0)
"""Face colour of a division point (magenta)."""
UNCONFIRMED_COLOR = (0.6, 0.6, 0.6, 1.0)
"""Face colour of a division that ``divisions.csv`` marks as not ``confirmed``."""
_CTC_MASK = re.compile(r"^mask(\d+)\.tif$")


def _natural(name: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)]


def is_stack_folder(folder: Path) -> bool:
    """True when ``folder`` holds a stack's labels (``labels.tif``, ``.ome.zarr``, CTC masks)."""
    folder = Path(folder)
    if (folder / LABEL_FILE).is_file() or (folder / LABEL_ZARR).is_dir():
        return True
    return (folder / "tracks.csv").is_file() and any(_CTC_MASK.match(p.name)
                                                     for p in folder.iterdir())


def find_stacks(path) -> list[Path]:
    """The stack folders of an output folder: itself, or its sub-folders, by natural name.

    Raises
    ------
    InputError
        ``path`` is not a folder or holds no stack of segtopo outputs.
    """
    path = Path(path)
    if not path.is_dir():
        raise InputError(f"{path}: not a folder; give an output folder of 'segtopo run' "
                         "or 'segtopo track'")
    if is_stack_folder(path):
        return [path]
    subs = sorted((p for p in path.iterdir() if p.is_dir() and is_stack_folder(p)),
                  key=lambda p: _natural(p.name))
    if not subs:
        raise InputError(f"{path}: no labels.tif, labels.ome.zarr (or mask*.tif and tracks.csv) "
                         "here or in its "
                         "sub-folders; give an output folder of 'segtopo run' or 'segtopo track'")
    return subs


def read_labels(folder: Path) -> np.ndarray:
    """The stack's labels as written: (T, Y, X), or (Y, X) for a single image."""
    import tifffile

    folder = Path(folder)
    if (folder / LABEL_FILE).is_file():
        return tifffile.imread(folder / LABEL_FILE)
    if (folder / LABEL_ZARR).is_dir():
        from segtopo import ngff

        frames = list(ngff.iter_label_frames(folder / LABEL_ZARR))
        return frames[0] if len(frames) == 1 else np.stack(frames)
    masks = sorted((p for p in folder.iterdir() if _CTC_MASK.match(p.name)),
                   key=lambda p: int(_CTC_MASK.match(p.name).group(1)))
    return np.stack([tifffile.imread(p) for p in masks])


def read_table(folder: Path, name: str) -> pd.DataFrame | None:
    """``folder/name`` as a DataFrame, or None when the file is absent."""
    p = Path(folder) / name
    return pd.read_csv(p) if p.is_file() else None


def _manifest_entry(folder: Path):
    """(manifest, stack entry) of the run that wrote ``folder``, or (None, None)."""
    for mf in (folder / "manifest.json", folder.parent / "manifest.json"):
        if not mf.is_file():
            continue
        try:
            manifest = json.loads(mf.read_text())
        except (OSError, ValueError):
            continue
        stacks = manifest.get("stacks") or {}
        if mf.parent == folder and len(stacks) == 1:
            return manifest, next(iter(stacks.values()))
        if folder.name in stacks:
            return manifest, stacks[folder.name]
    return None, None


def raw_sources(folder) -> list[Path]:
    """The raw image file(s) a stack was segmented from, when the run's manifest names them.

    The manifest lists a stack's inputs (sources first, then a correction mask or tissue
    mask); the sources are the leading files whose frames add up to the stack's frames.
    Empty when the stack was not segmented (label inputs) or the files have moved.
    """
    from segtopo import io

    folder = Path(folder)
    manifest, entry = _manifest_entry(folder)
    if entry is None or entry.get("kind") != "raw":
        return []
    want = int(entry.get("n_frames") or 1)
    out, n = [], 0
    for name in entry.get("inputs", {}):
        p = Path(name)
        if not p.is_file():
            return []
        try:
            n += io.image_info(p).n_frames
        except Exception:  # noqa: BLE001 - an unreadable input: no raw layer
            return []
        out.append(p)
        if n >= want:
            break
    return out if n == want else []


def read_raw(folder) -> np.ndarray | None:
    """The stack's raw frames as one array ((T, Y, X) or (Y, X)), or None when unknown."""
    from segtopo import io

    sources = raw_sources(folder)
    if not sources:
        return None
    frames = [f for s in sources for f in io.iter_frames(s)]
    return frames[0] if len(frames) == 1 else np.stack(frames)


def segment_params(folder) -> dict:
    """The ``[segment]`` parameters of the run that wrote ``folder`` (empty when unknown)."""
    manifest, _ = _manifest_entry(Path(folder))
    if not manifest:
        return {}
    params = (manifest.get("scene") or {}).get("stages", {}).get("segment") or {}
    return {k: v for k, v in params.items() if v is not None}


def class_image(labels: np.ndarray, cells: pd.DataFrame) -> np.ndarray:
    """RGBA uint8 of every cell coloured by polygon class, border cells dimmed, outlines dark.

    ``labels`` is (Y, X) or (T, Y, X); ``cells`` the stack's cell table (``frame``,
    ``label``, ``n_neighbors``, ``is_border``). Colours are those of the report's overlays
    (:data:`segtopo.figures.images.POLYGON_COLORS`).
    """
    from skimage.segmentation import find_boundaries

    from segtopo.figures.images import polygon_color_image

    stack = labels[None] if labels.ndim == 2 else labels
    out = np.zeros((*stack.shape, 4), np.uint8)
    by_frame = dict(tuple(cells.groupby(C.FRAME))) if C.FRAME in cells else {0: cells}
    for t, lab in enumerate(stack):
        rows = by_frame.get(t)
        if rows is None or len(rows) == 0:
            continue
        rgba = polygon_color_image(lab, rows, border_alpha=0.3)
        rgba = np.round(rgba * 255).astype(np.uint8)
        edge = find_boundaries(lab, mode="inner") & (lab > 0)
        rgba[edge] = (20, 20, 20, 255)
        out[t] = rgba
    return out[0] if labels.ndim == 2 else out


def t1_points(t1: pd.DataFrame, tracks: pd.DataFrame) -> np.ndarray:
    """(frame, y, x) of every T1 change: the midpoint of its two cells (one row per change).

    Where a cell is not seen in the change's frame, its position in the frame before is
    used; a change whose cells are seen in neither gets NaN coordinates.
    """
    if t1 is None or len(t1) == 0:
        return np.zeros((0, 3))
    pos = tracks.set_index([C.TRACK_ID, C.FRAME])[[C.Y, C.X]]
    pos = pos[~pos.index.duplicated()]

    def at(track, frame):
        for f in (frame, frame - 1):
            key = (track, f)
            if key in pos.index:
                return pos.loc[key].to_numpy(float)
        return np.array([np.nan, np.nan])

    pts = [np.concatenate([[f], (at(a, f) + at(b, f)) / 2.0])
           for f, a, b in zip(t1[C.FRAME], t1["track_a"], t1["track_b"], strict=True)]
    return np.array(pts, float).reshape(-1, 3)


def layer_data(folder, *, prefix: str = "", visible: bool = True) -> list[tuple]:
    """Napari layer-data tuples for one stack folder.

    Layers (their names start with ``prefix``): ``raw`` (image, when the manifest names
    it), ``labels`` (the labels as written), ``classes`` (RGBA polygon classes, border
    cells dimmed, outlines), and for a time-lapse ``divisions`` (one point per row of
    ``divisions.csv`` at (frame, y, x)) and ``T1`` (one point per row of ``t1.csv``).
    Every layer's metadata has ``segtopo_folder``.
    """
    folder = Path(folder)
    labels = read_labels(folder)
    meta = {"segtopo_folder": str(folder)}
    sources = raw_sources(folder)
    if sources:
        meta["segtopo_source"] = str(sources[0])
    layers = []
    raw = read_raw(folder)
    if raw is not None and raw.shape == labels.shape:
        layers.append((raw, {"name": f"{prefix}raw", "colormap": "gray", "visible": visible,
                             "metadata": dict(meta)}, "image"))
    cells = read_table(folder, "cells.csv")
    if cells is None:  # a 'segtopo track' folder: mask*.tif are numbered by ctc_label
        cells = read_table(folder, "tracks.csv")
        if cells is not None and "ctc_label" in cells and not (folder / LABEL_FILE).is_file():
            cells = cells.assign(**{C.LABEL: cells["ctc_label"]})
    if cells is not None and len(cells):
        layers.append((class_image(labels, cells),
                       {"name": f"{prefix}classes", "opacity": 0.55, "rgb": True,
                        "visible": visible, "metadata": dict(meta)}, "image"))
    # the labels start hidden under the classes layer (which draws the outlines); the dock
    # widget corrects them and redraws the classes of the frames it changes
    layers.append((labels, {"name": f"{prefix}labels", "opacity": 0.5, "visible": False,
                            "metadata": dict(meta)}, "labels"))
    size = max(4.0, 0.6 * _diameter(cells))
    divisions = read_table(folder, "divisions.csv")
    tracks = read_table(folder, "tracks.csv")
    if divisions is not None:
        pts = divisions[[C.FRAME, C.Y, C.X]].to_numpy(float).reshape(-1, 3)
        face = np.tile(DIVISION_COLOR, (len(divisions), 1))
        if "confirmed" in divisions:  # the tracker's unconfirmed divisions are drawn grey
            from segtopo.napari_plugin._suspects import _as_bool

            face[~_as_bool(divisions["confirmed"])] = UNCONFIRMED_COLOR
        layers.append((pts if labels.ndim == 3 else pts[:, 1:],
                       {"name": f"{prefix}divisions", "features": divisions, "size": size,
                        "symbol": "star", "face_color": face, "border_color": "white",
                        "visible": visible, "metadata": dict(meta)}, "points"))
    t1 = read_table(folder, "t1.csv")
    if t1 is not None and tracks is not None:
        pts = t1_points(t1, tracks)
        layers.append((pts if labels.ndim == 3 else pts[:, 1:],
                       {"name": f"{prefix}T1", "features": t1, "size": 0.6 * size,
                        "symbol": "diamond", "face_color": "orange", "border_color": "black",
                        "visible": visible, "metadata": dict(meta)}, "points"))
    return layers


def _diameter(cells) -> float:
    if cells is None or C.AREA not in cells or len(cells) == 0:
        return 10.0
    return float(np.sqrt(4.0 * cells[C.AREA].median() / np.pi))


def read_output(path) -> list[tuple]:
    """Layer data of every stack under ``path`` (stacks after the first start hidden)."""
    stacks = find_stacks(path)
    if len(stacks) == 1:
        return layer_data(stacks[0])
    out = []
    for i, folder in enumerate(stacks):
        out.extend(layer_data(folder, prefix=f"{folder.name} ", visible=i == 0))
    return out
