"""Read the output folder of EpiCure (the napari plugin for curating epithelial movies).

EpiCure saves into its output folder (``epics/`` beside the movie by default):

* ``<movie>_labels.tif``: the curated label movie (T, Y, X), one value per **track** (a
  cell keeps its value from frame to frame; at a division the mother's value ends and
  both daughters get new ones), 0 = junctions / background; saved as integers or as
  float32 holding integers;
* ``<movie>_features*.csv`` (optional): the features table of its "Measure cell features"
  panel, one row per cell and frame (``label``, ``frame``, ``centroid-0``, ``area``, ...);
* ``<movie>_epidata.pkl``: groups, suspects and the lineage graph, as a **pickle**.
  segtopo never opens it: unpickling runs whatever code the file names.

:func:`read_epicure` therefore takes the division graph from a GEFF export found in the
folder (``*.geff`` / ``*.zarr`` groups holding GEFF metadata) and, when there is none,
from the labels themselves: a value that starts in frame t (t > 0) and overlaps, in frame
t - 1, a value that ends there is that value's daughter; a mother with two such daughters
is a division. The cells are measured by :func:`segtopo.topology.cell_table`, so the
tracks have the same columns as ``segtopo track``'s.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._validate import InputError

__all__ = ["EpiCureFolder", "find_epicure", "read_epicure", "iter_label_movie",
           "divisions_from_track_labels"]


class EpiCureFolder(NamedTuple):
    """What :func:`read_epicure` returns.

    Attributes
    ----------
    tracks : DataFrame
        One row per cell per frame: the columns of :func:`segtopo.topology.cell_table`
        plus ``track_id`` (the value in EpiCure's labels) and ``parent_track_id`` (0 = none).
    divisions : DataFrame
        ``frame`` (first frame of the daughters), ``parent_track_id``, ``daughter_a``,
        ``daughter_b``, ``mother_n_neighbors``, ``mother_frame``, ``y``, ``x``.
    features : DataFrame or None
        EpiCure's features table as it is (None when the folder has none).
    labels_path : Path
        The label movie read.
    divisions_from : str
        ``"geff"`` (a GEFF file of the folder) or ``"labels"`` (inferred from the overlaps).
    """

    tracks: pd.DataFrame
    divisions: pd.DataFrame
    features: pd.DataFrame | None
    labels_path: Path
    divisions_from: str


def find_epicure(folder) -> Path | None:
    """Return the ``*_labels.tif`` of an EpiCure output folder, or None when it is not one.

    ``folder`` may be the output folder itself or the movie's folder holding ``epics/``.
    """
    folder = Path(folder)
    for cand in (folder, folder / "epics"):
        if cand.is_dir():
            hits = sorted(cand.glob("*_labels.tif"))
            if hits and (any(cand.glob("*_epidata.pkl")) or any(cand.glob("*_features*.csv"))
                         or cand.name.startswith("epics")):
                return hits[0]
    return None


def iter_label_movie(path):
    """Yield the frames of an EpiCure label movie as int64 (float32 integer values allowed)."""
    from segtopo import io

    for t, frame in enumerate(io.iter_frames(path)):
        arr = np.asarray(frame)
        if arr.dtype.kind == "f":
            if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
                raise InputError(f"{path}: frame {t} holds non-integer label values; an "
                                 "EpiCure label movie holds whole track ids")
        arr = arr.astype(np.int64)
        if arr.min(initial=0) < 0:
            raise InputError(f"{path}: frame {t} holds negative labels; track ids are >= 1")
        yield arr


def divisions_from_track_labels(prev, cur, *, min_overlap: float = 0.3) -> list[tuple]:
    """Divisions between two frames of a label movie whose values are track ids.

    Parameters
    ----------
    prev, cur : (M, N) ndarray of int
        Consecutive frames; 0 = background.
    min_overlap : float
        Fraction of a new cell's area that must lie on its mother in ``prev``.

    Returns
    -------
    list of (mother, daughter_a, daughter_b)
        Values that end in ``prev`` and whose area splits into two values new in ``cur``
        (the two with the largest overlap when there are more).

    Examples
    --------
    >>> import numpy as np
    >>> prev = np.zeros((4, 6), int); prev[:, :] = 5
    >>> cur = np.zeros((4, 6), int); cur[:, :3] = 7; cur[:, 3:] = 8
    >>> divisions_from_track_labels(prev, cur)
    [(5, 7, 8)]
    """
    prev = np.asarray(prev)
    cur = np.asarray(cur)
    ended = np.setdiff1d(np.unique(prev), np.unique(cur))
    new = np.setdiff1d(np.unique(cur), np.unique(prev))
    ended, new = ended[ended > 0], new[new > 0]
    if not len(ended) or not len(new):
        return []
    sel = np.isin(prev, ended) & np.isin(cur, new)
    pairs, counts = np.unique(np.stack([prev[sel], cur[sel]]), axis=1, return_counts=True)
    new_area = dict(zip(*np.unique(cur[np.isin(cur, new)], return_counts=True), strict=True))
    table = pd.DataFrame({"mother": pairs[0], "daughter": pairs[1], "n": counts})
    table = table.sort_values(["daughter", "n"], ascending=[True, False]).drop_duplicates(
        "daughter")
    table = table[table["n"] >= min_overlap * table["daughter"].map(new_area)]
    out = []
    for mother, g in table.sort_values(["mother", "n"], ascending=[True, False]).groupby(
            "mother"):
        if len(g) >= 2:
            a, b = sorted(g["daughter"].iloc[:2].tolist())
            out.append((int(mother), int(a), int(b)))
    return out


def _geff_in(folder: Path) -> Path | None:
    for cand in sorted([*folder.glob("*.geff"), *folder.glob("*.zarr")]):
        if cand.is_dir() and ((cand / ".zattrs").is_file() or (cand / "zarr.json").is_file()):
            text = ((cand / ".zattrs") if (cand / ".zattrs").is_file()
                    else cand / "zarr.json").read_text(encoding="utf-8", errors="replace")
            if '"geff"' in text:
                return cand
    return None


def read_epicure(folder, *, background: int = 0, min_contact: int = 1,
                 pixel_size: float | None = None) -> EpiCureFolder:
    """Read an EpiCure output folder: its labels, its features table and its divisions.

    Parameters
    ----------
    folder : str or Path
        EpiCure's output folder (holding ``<movie>_labels.tif``), or the movie's folder
        holding ``epics/``.
    background, min_contact, pixel_size
        Options of :func:`segtopo.topology.cell_table`.

    Returns
    -------
    EpiCureFolder
    """
    from segtopo import topology
    from segtopo.lineage import _divisions_from_tracks

    folder = Path(folder)
    labels_path = find_epicure(folder)
    if labels_path is None:
        raise InputError(f"{folder}: no EpiCure output here (a folder holding "
                         "<movie>_labels.tif, usually epics/ beside the movie)")
    out_dir = labels_path.parent
    tables, links = [], {}
    prev = None
    for t, frame in enumerate(iter_label_movie(labels_path)):
        tables.append(topology.cell_table(frame, background=background, min_contact=min_contact,
                                          pixel_size=pixel_size, frame=t))
        if prev is not None:
            for mother, a, b in divisions_from_track_labels(prev, frame):
                links[a] = links[b] = mother
        prev = frame
    if not tables:
        raise InputError(f"{labels_path}: the label movie has no frames")
    cells = pd.concat(tables, ignore_index=True)
    cells.insert(2, C.TRACK_ID, cells[C.LABEL].to_numpy(np.int64))
    divisions_from = "labels"
    geff_path = _geff_in(out_dir)
    if geff_path is not None:
        from segtopo.exchange.geff import read_geff

        g_tracks, _ = read_geff(geff_path)
        first = g_tracks.sort_values(C.FRAME).drop_duplicates(C.TRACK_ID)
        kids = first[first[C.PARENT_TRACK_ID] > 0]
        if C.LABEL in g_tracks.columns and (g_tracks[C.LABEL] > 0).all():
            # the GEFF's nodes name the label values; map its tracklets onto them
            lab_of = dict(zip(first[C.TRACK_ID].tolist(), first[C.LABEL].tolist(), strict=True))
            links = {int(lab_of[k]): int(lab_of[p]) for k, p in
                     zip(kids[C.TRACK_ID].tolist(), kids[C.PARENT_TRACK_ID].tolist(),
                         strict=True)}
        else:
            links = dict(zip(kids[C.TRACK_ID].astype(int).tolist(),
                             kids[C.PARENT_TRACK_ID].astype(int).tolist(), strict=True))
        divisions_from = "geff"
    tid = cells[C.TRACK_ID].to_numpy(np.int64)
    cells.insert(3, C.PARENT_TRACK_ID,
                 np.array([links.get(int(v), 0) for v in tid.tolist()], dtype=np.int64))
    divisions = _divisions_from_tracks(cells)
    features = None
    feats = sorted(out_dir.glob(f"{labels_path.name[:-len('_labels.tif')]}_features*.csv"))
    if feats:
        features = pd.read_csv(feats[0])
    return EpiCureFolder(cells, divisions, features, labels_path, divisions_from)
