"""Read one stack's output folder of ``segtopo track`` / ``segtopo run`` (a "track folder")."""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._validate import InputError


class TrackDir(NamedTuple):
    """What :func:`read_trackdir` returns.

    Attributes
    ----------
    tracks : DataFrame
        ``tracks.csv`` as written (``frame``, ``label``, ``track_id``, ``parent_track_id``,
        ``y``, ``x``, ``area``, ``perimeter``, ``n_neighbors``, ``is_border``, ...).
    divisions : DataFrame
        ``divisions.csv`` (empty with its columns when the folder has none).
    pixel_size : float or None
        Microns per pixel, from the ``*_um`` columns of the tracks (None when absent).
    frame_interval : float or None
        Seconds per frame, from ``sigma.csv``'s per-hour rates (None when absent).
    shape : (int, int) or None
        (Y, X) of the label frames (from the CTC masks or ``labels.tif``).
    n_frames : int
        Number of frames (one more than the last frame of the tracks, at least the number
        of CTC masks).
    name : str
        The folder's name (used as the image name in exported files).
    """

    tracks: pd.DataFrame
    divisions: pd.DataFrame
    pixel_size: float | None
    frame_interval: float | None
    shape: tuple[int, int] | None
    n_frames: int
    name: str


_DIVISION_COLUMNS = (C.FRAME, C.PARENT_TRACK_ID, "daughter_a", "daughter_b",
                     "mother_n_neighbors", "mother_frame", C.Y, C.X)


def _pixel_size(tracks: pd.DataFrame) -> float | None:
    if C.Y_UM not in tracks.columns or C.X_UM not in tracks.columns:
        return None
    px = tracks[C.X].to_numpy(float)
    um = tracks[C.X_UM].to_numpy(float)
    ok = np.isfinite(px) & np.isfinite(um) & (px > 1)
    if not ok.any():
        return None
    return float(np.median(um[ok] / px[ok]))


def _frame_interval(sigma_csv: Path) -> float | None:
    if not sigma_csv.is_file():
        return None
    sigma = pd.read_csv(sigma_csv)
    if "rate_per_hour" not in sigma.columns:
        return None
    ok = (sigma[C.FRACTION] > 0) & (sigma["rate_per_hour"] > 0)
    if not ok.any():
        return None
    ratio = (3600.0 * sigma.loc[ok, C.FRACTION] / sigma.loc[ok, "rate_per_hour"]).median()
    return float(ratio) if math.isfinite(ratio) else None


def _frame_shape(folder: Path) -> tuple[tuple[int, int] | None, int]:
    import tifffile

    masks = sorted(folder.glob("mask*.tif"))
    source = masks[0] if masks else folder / "labels.tif"
    if not source.is_file():
        return None, len(masks)
    with tifffile.TiffFile(source) as tif:
        shape = tif.pages[0].shape
        n = len(masks) if masks else len(tif.pages)
    return (int(shape[0]), int(shape[1])), n


def read_trackdir(folder) -> TrackDir:
    """Read the tables and the calibration of one stack's output folder.

    Parameters
    ----------
    folder : str or Path
        The folder holding ``tracks.csv`` (written by ``segtopo track`` or ``segtopo run``).

    Returns
    -------
    TrackDir
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder; give one stack's output folder of "
                         "`segtopo track` or `segtopo run` (the folder holding tracks.csv)")
    path = folder / "tracks.csv"
    if not path.is_file():
        inside = sorted(p.parent.name for p in folder.glob("*/tracks.csv"))
        hint = (f"its stack folder(s) with tracks: {', '.join(inside)}" if inside else
                "for a batch give OUTDIR/<stack>/")
        raise InputError(f"{folder}: holds no tracks.csv; give one stack's output folder of "
                         f"`segtopo track` or `segtopo run` ({hint})")
    tracks = pd.read_csv(path)
    need = [C.FRAME, C.LABEL, C.TRACK_ID, C.PARENT_TRACK_ID, C.Y, C.X]
    missing = [c for c in need if c not in tracks.columns]
    if missing:
        raise InputError(f"{path}: lacks column(s) {', '.join(missing)}; was it written by "
                         "`segtopo track`?")
    div_path = folder / "divisions.csv"
    if div_path.is_file():
        divisions = pd.read_csv(div_path)
    else:
        divisions = pd.DataFrame({c: pd.Series(dtype=float if c in (C.Y, C.X) else np.int64)
                                  for c in _DIVISION_COLUMNS})
    shape, n_masks = _frame_shape(folder)
    n_frames = max(int(tracks[C.FRAME].max()) + 1 if len(tracks) else 0, n_masks)
    return TrackDir(tracks, divisions, _pixel_size(tracks), _frame_interval(folder / "sigma.csv"),
                    shape, n_frames, folder.resolve().name)
