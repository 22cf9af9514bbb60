"""Cell lineages in the Cell Tracking Challenge (CTC) format, tables as CSV / Parquet.

CTC format (http://celltrackingchallenge.net, "naming and file content conventions"):

* one label image per frame, ``maskTTT.tif`` (results) or ``man_trackTTT.tif`` (ground
  truth), uint16, 0 = background, every other value is the label of one track;
* a text file, ``res_track.txt`` (results) or ``man_track.txt`` (ground truth), one line
  ``L B E P`` per track: label, first frame, last frame (0-based), parent label (0 = none).

The rules checked by :func:`validate_ctc`: four non-negative integers per line; unique
labels; ``B <= E``; a parent is a listed label that ends before its child begins; a label
is present in every mask from B to E and in no other mask; the masks are numbered
consecutively from 0.

Conventions. A division gives both daughters NEW labels whose parent is the mother (CTC,
and segtopo's ``tracks`` tables). A track missing from some frames (a closed gap) is split:
the segment after the gap gets a new label whose parent is the segment before it (a
parent with a single child is a gap, not a division). Tissue Analyzer keeps the mother's id
on one daughter instead: :func:`ctc_from_mother_id` / :func:`mother_id_from_ctc` convert.

Tracking metrics (:func:`evaluate_ctc`) come from the maintained ``py-ctcmetrics`` package
(``ctc_metrics``), the reference implementation of the CTC measures.
"""

from __future__ import annotations

import os
import re
import tempfile
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._atomic import atomic_path, write_csv, write_text, write_tiff
from segtopo._validate import InputError, check_labels

__all__ = [
    "CTCLineage",
    "ctc_table",
    "write_ctc",
    "write_ctc_frame",
    "write_ctc_tracks",
    "read_ctc_tracks",
    "validate_ctc",
    "read_ctc",
    "is_ctc_folder",
    "ctc_mask_files",
    "iter_ctc_masks",
    "write_table",
    "ctc_from_mother_id",
    "mother_id_from_ctc",
    "evaluate_ctc",
]

CTC_COLUMNS = ("L", "B", "E", "P")


class CTCLineage(NamedTuple):
    """What :func:`read_ctc` returns.

    Attributes
    ----------
    track_table : DataFrame
        ``L``, ``B``, ``E``, ``P`` as in the track file.
    tracks : DataFrame
        One row per cell per frame, segtopo's convention: the columns of
        :func:`segtopo.topology.cell_table` plus ``track_id`` (CTC gap segments joined
        into one track), ``parent_track_id`` (mother's track id for both daughters) and
        ``ctc_label`` (the value in the masks). ``label`` is the mask value too.
    divisions : DataFrame
        ``frame`` (first frame of the daughters), ``parent_track_id``, ``daughter_a``,
        ``daughter_b`` (track ids; the first two daughters when a mother has more),
        ``mother_n_neighbors``, ``mother_frame``, ``y``, ``x``.
    files : list of Path
        The mask files, in frame order.
    """

    track_table: pd.DataFrame
    tracks: pd.DataFrame
    divisions: pd.DataFrame
    files: list


# --------------------------------------------------------------------------- writing


def _ctc_labels(tracks: pd.DataFrame) -> pd.DataFrame:
    """Return ``tracks`` (frame, track_id, parent_track_id, ctc_label) with CTC labels."""
    need = [C.FRAME, C.TRACK_ID, C.PARENT_TRACK_ID]
    missing = [c for c in need if c not in tracks.columns]
    if missing:
        raise InputError(f"tracks lacks column(s) {', '.join(missing)}")
    t = tracks[need + (["ctc_label"] if "ctc_label" in tracks.columns else [])].copy()
    if "ctc_label" not in t.columns:
        t = t.sort_values([C.TRACK_ID, C.FRAME], kind="stable")
        tid = t[C.TRACK_ID].to_numpy()
        f = t[C.FRAME].to_numpy()
        gap = np.zeros(len(t), bool)
        gap[1:] = (tid[1:] == tid[:-1]) & (f[1:] > f[:-1] + 1)
        # segment number within the track: gaps since the track's first row
        first = np.r_[True, tid[1:] != tid[:-1]]
        cg = np.cumsum(gap)
        seg = cg - np.maximum.accumulate(np.where(first, cg, 0))
        top = int(tid.max(initial=0))
        later = seg > 0
        codes = tid[later] * (int(seg.max(initial=0)) + 1) + seg[later]
        _, inv = np.unique(codes, return_inverse=True)
        lab = tid.copy()
        lab[later] = top + 1 + inv
        t["ctc_label"] = lab
        t = t.sort_index()
    return t


def ctc_table(tracks: pd.DataFrame) -> pd.DataFrame:
    """The CTC track table (``L B E P``) of a ``tracks`` table.

    Parameters
    ----------
    tracks : DataFrame
        ``frame``, ``track_id``, ``parent_track_id`` and, optionally, ``ctc_label`` (as
        :func:`segtopo.track.track` writes it); without it, tracks with gaps are split
        into segments labelled above the largest track id.

    Returns
    -------
    DataFrame
        Columns ``L``, ``B``, ``E``, ``P`` (int64), sorted by ``L``. ``P`` of a daughter is
        the label of the mother's last segment; ``P`` of a segment after a gap is the
        segment before it.
    """
    t = _ctc_labels(tracks)
    if len(t) == 0:
        return pd.DataFrame({c: pd.Series(dtype=np.int64) for c in CTC_COLUMNS})
    g = t.groupby("ctc_label")
    tab = pd.DataFrame({"B": g[C.FRAME].min(), "E": g[C.FRAME].max(),
                        "track": g[C.TRACK_ID].first(), "parent": g[C.PARENT_TRACK_ID].first()})
    tab.index.name = "L"
    tab = tab.reset_index().sort_values(["track", "B"], kind="stable")
    # previous segment of the same track, and the last segment of every track
    prev_same = tab["track"].to_numpy()[1:] == tab["track"].to_numpy()[:-1]
    p = np.zeros(len(tab), np.int64)
    p[1:] = np.where(prev_same, tab["L"].to_numpy()[:-1], 0)
    last_seg = tab.drop_duplicates("track", keep="last").set_index("track")["L"]
    first_seg = np.r_[True, ~prev_same]
    par = tab["parent"].to_numpy()
    has_par = first_seg & (par > 0)
    mapped = last_seg.reindex(par[has_par]).to_numpy()
    if np.any(pd.isna(mapped)):
        bad = par[has_par][pd.isna(mapped)][0]
        raise InputError(f"tracks: parent_track_id {int(bad)} is not a track of the table")
    p[has_par] = mapped.astype(np.int64)
    out = pd.DataFrame({"L": tab["L"].to_numpy(np.int64), "B": tab["B"].to_numpy(np.int64),
                        "E": tab["E"].to_numpy(np.int64), "P": p})
    return out.sort_values("L", ignore_index=True)


def write_ctc_frame(outdir, t: int, relabelled, *, prefix: str = "mask", digits: int = 3) -> Path:
    """Write one CTC mask ``<prefix>TTT.tif`` (uint16; uint32 if a label exceeds 65535)."""
    lab = check_labels(relabelled, name="relabelled frame")
    dtype = np.uint16 if int(lab.max(initial=0)) < 2**16 else np.uint32
    path = Path(outdir) / f"{prefix}{int(t):0{digits}d}.tif"
    return write_tiff(path, lab.astype(dtype, copy=False))


def write_ctc_tracks(path, table: pd.DataFrame) -> Path:
    """Write a CTC track file (``L B E P`` per line, space separated)."""
    lines = "".join(f"{a} {b} {c} {d}\n" for a, b, c, d in
                    table[list(CTC_COLUMNS)].to_numpy(np.int64).tolist())
    return write_text(path, lines)


def write_ctc(outdir, relabelled_frames, tracks: pd.DataFrame, *, ground_truth: bool = False
              ) -> list[Path]:
    """Write a lineage in CTC format: one mask per frame plus the track file.

    Parameters
    ----------
    outdir : str or Path
        Folder to write (created).
    relabelled_frames : iterable of (M, N) ndarray of int
        Label images whose values are the ``track_id`` of ``tracks`` (0 = background),
        e.g. collected from :func:`segtopo.track.track` with ``on_frame``.
    tracks : DataFrame
        ``frame``, ``track_id``, ``parent_track_id`` (and ``ctc_label``).
    ground_truth : bool
        Write ``man_trackTTT.tif`` / ``man_track.txt`` (CTC ground truth names) instead
        of ``maskTTT.tif`` / ``res_track.txt``.

    Returns
    -------
    list of Path
        The files written (masks, then the track file).
    """
    t = _ctc_labels(tracks)
    table = ctc_table(t)
    prefix, name = ("man_track", "man_track.txt") if ground_truth else ("mask", "res_track.txt")
    frames = list(relabelled_frames) if not isinstance(relabelled_frames, np.ndarray) else \
        relabelled_frames
    digits = max(3, len(str(len(frames) - 1)))
    written = []
    by_frame = {f: g for f, g in t.groupby(C.FRAME)}
    for k, lab in enumerate(frames):
        lab = check_labels(lab, name=f"relabelled frame {k}")
        g = by_frame.get(k)
        if g is not None and (g["ctc_label"] != g[C.TRACK_ID]).any():
            top = int(max(lab.max(initial=0), g[C.TRACK_ID].max()))
            lut = np.arange(top + 1, dtype=np.int64)
            lut[g[C.TRACK_ID].to_numpy()] = g["ctc_label"].to_numpy()
            lab = lut[lab]
        written.append(write_ctc_frame(outdir, k, lab, prefix=prefix, digits=digits))
    written.append(write_ctc_tracks(Path(outdir) / name, table))
    return written


def write_table(path, table: pd.DataFrame) -> Path:
    """Write a table as CSV or Parquet (by the suffix of ``path``), atomically."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return write_csv(path, table)
    if suffix in (".parquet", ".pq"):
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise InputError(f"{path}: writing Parquet needs pyarrow (pip install pyarrow); "
                             "or write .csv") from None
        with atomic_path(path) as tmp:
            table.to_parquet(tmp, index=False)
        return path
    raise InputError(f"{path}: unknown table format {suffix!r}; use .csv or .parquet")


# --------------------------------------------------------------------------- reading


def read_ctc_tracks(path) -> pd.DataFrame:
    """Read a CTC track file into a DataFrame ``L, B, E, P``; malformed lines are errors."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such track file; a CTC folder holds res_track.txt or "
                         "man_track.txt")
    rows = []
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 4 or not all(re.fullmatch(r"\d+", p) for p in parts):
            raise InputError(
                f"{path}: line {i} is {line.strip()!r}; every line of a CTC track file is "
                "four non-negative integers 'L B E P'"
            )
        rows.append([int(p) for p in parts])
    arr = np.array(rows, dtype=np.int64).reshape(-1, 4)
    return pd.DataFrame(arr, columns=list(CTC_COLUMNS))


def is_ctc_folder(path) -> bool:
    """True when ``path`` is a folder holding a CTC track file (result or ground truth).

    That is ``res_track.txt``, ``man_track.txt`` or ``TRA/man_track.txt``; the masks and
    the rules are checked when it is read (:func:`read_ctc`).
    """
    p = Path(path)
    return p.is_dir() and any((p / sub / name).is_file() for sub, name in _CTC_LAYOUTS)


_CTC_LAYOUTS = ((".", "res_track.txt"), (".", "man_track.txt"), ("TRA", "man_track.txt"))


def _find_ctc(folder):
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder; give a CTC result or ground-truth folder")
    for sub, track_name, prefix in ((".", "res_track.txt", "mask"),
                                    (".", "man_track.txt", "man_track"),
                                    ("TRA", "man_track.txt", "man_track")):
        d = folder / sub
        if (d / track_name).is_file():
            return d.resolve() if sub != "." else folder, d / track_name, prefix
    raise InputError(f"{folder}: no res_track.txt, man_track.txt or TRA/man_track.txt; "
                     "this is not a Cell Tracking Challenge folder")


def _mask_files(folder: Path, prefix: str) -> list[Path]:
    pat = re.compile(rf"^{re.escape(prefix)}(\d+)\.tiff?$")
    found = []
    for p in folder.iterdir():
        m = pat.match(p.name)
        if m:
            found.append((int(m.group(1)), p))
    if not found:
        raise InputError(f"{folder}: no {prefix}TTT.tif masks; CTC masks are named "
                         f"{prefix}000.tif, {prefix}001.tif, ...")
    found.sort()
    numbers = [n for n, _ in found]
    if numbers != list(range(len(numbers))):
        missing = sorted(set(range(numbers[-1] + 1)) - set(numbers))
        what = f"frame {missing[0]} is missing" if missing else "numbers repeat"
        raise InputError(f"{folder}: CTC masks are not numbered consecutively from 0 "
                         f"({what}); add or renumber the {prefix}TTT.tif files")
    return [p for _, p in found]


def ctc_mask_files(folder) -> list:
    """The mask files of a CTC folder (result or ground truth), in frame order.

    Raises InputError when the folder is not a CTC folder or its masks are not numbered
    consecutively from 0.
    """
    d, _, prefix = _find_ctc(folder)
    return _mask_files(d, prefix)


def iter_ctc_masks(folder):
    """Yield the CTC masks of a folder (results or ground truth) in frame order."""
    import tifffile

    d, _, prefix = _find_ctc(folder)
    for p in _mask_files(d, prefix):
        yield check_labels(tifffile.imread(p), source=p)


def _check_table(table: pd.DataFrame, source) -> None:
    L, B, E, P = (table[c].to_numpy() for c in CTC_COLUMNS)
    uniq, counts = np.unique(L, return_counts=True)
    if np.any(counts > 1):
        raise InputError(f"{source}: label {int(uniq[counts > 1][0])} is listed twice; CTC "
                         "track labels are unique")
    if np.any(L == 0):
        raise InputError(f"{source}: label 0 is listed; 0 is the background in CTC masks")
    bad = np.flatnonzero(E < B)
    if bad.size:
        i = bad[0]
        raise InputError(f"{source}: track {int(L[i])} ends (E={int(E[i])}) before it begins "
                         f"(B={int(B[i])}); CTC needs B <= E")
    has = P > 0
    pos = np.searchsorted(uniq, P[has])
    known = (pos < uniq.size) & (uniq[np.minimum(pos, uniq.size - 1)] == P[has])
    if not known.all():
        i = np.flatnonzero(has)[~known][0]
        raise InputError(f"{source}: track {int(L[i])} has parent {int(P[i])}, which is not a "
                         "listed track; list the parent or set P to 0")
    end_of = dict(zip(L.tolist(), E.tolist(), strict=True))
    for i in np.flatnonzero(has):
        if end_of[int(P[i])] >= B[i]:
            raise InputError(
                f"{source}: track {int(L[i])} begins at frame {int(B[i])} but its parent "
                f"{int(P[i])} ends at frame {end_of[int(P[i])]}; a parent must end before its "
                "children begin"
            )


def validate_ctc(folder) -> pd.DataFrame:
    """Check a CTC folder against the format's rules; return its track table.

    Parameters
    ----------
    folder : str or Path
        A result folder (``res_track.txt`` + ``maskTTT.tif``) or a ground-truth folder
        (``man_track.txt`` + ``man_trackTTT.tif``, possibly inside ``TRA/``).

    Returns
    -------
    DataFrame
        ``L``, ``B``, ``E``, ``P``.

    Raises
    ------
    InputError
        The first rule broken, naming the file, the track or frame and the fix.
    """
    import tifffile

    d, track_file, prefix = _find_ctc(folder)
    table = read_ctc_tracks(track_file)
    _check_table(table, track_file)
    files = _mask_files(d, prefix)
    L, B, E = (table[c].to_numpy() for c in "LBE")
    if len(table) and E.max() >= len(files):
        i = int(np.argmax(E))
        raise InputError(f"{track_file}: track {int(L[i])} ends at frame {int(E[i])} but there "
                         f"are only {len(files)} masks")
    for t, p in enumerate(files):
        lab = check_labels(tifffile.imread(p), source=p)
        present = np.unique(lab)
        present = present[present > 0]
        expected = np.sort(L[(B <= t) & (E >= t)])
        extra = np.setdiff1d(present, expected)
        if extra.size:
            lbl = int(extra[0])
            where = table[table["L"] == lbl]
            why = ("is not listed in " + track_file.name) if where.empty else (
                f"is listed for frames {int(where['B'].iloc[0])}-{int(where['E'].iloc[0])}")
            raise InputError(f"{p}: label {lbl} is in this mask (frame {t}) but {why}; "
                             "every mask label must be a track alive in that frame")
        missing = np.setdiff1d(expected, present)
        if missing.size:
            raise InputError(f"{p}: track {int(missing[0])} is listed as alive in frame {t} "
                             "but is not in this mask; split the track at the gap (a new "
                             "label whose parent is the segment before)")
    return table


def read_ctc(folder, *, background: int = 0, min_contact: int = 1) -> CTCLineage:
    """Read (and validate) a CTC lineage: ground truth or a tracking result.

    Parameters
    ----------
    folder : str or Path
        See :func:`validate_ctc`.
    background, min_contact
        Passed to :func:`segtopo.topology.cell_table` for the per-frame tables.

    Returns
    -------
    CTCLineage
        ``track_table``, ``tracks``, ``divisions``, ``files``; see :class:`CTCLineage`.
    """
    return _read_lineage(folder, background=background, min_contact=min_contact)[0]


def _read_lineage(folder, *, background: int, min_contact: int, vertices: bool = False):
    """:func:`read_ctc`, plus each frame's neighbour pairs (label space), from one read.

    With ``vertices``, also each frame's :func:`segtopo.topology.vertex_pairs` (cells that
    meet at a membrane pixel without contact), returned third.
    """
    import tifffile

    from segtopo.topology import cell_table, neighbor_pairs, vertex_pairs

    table = validate_ctc(folder)
    d, _, prefix = _find_ctc(folder)
    files = _mask_files(d, prefix)
    L, P = table["L"].to_numpy(), table["P"].to_numpy()
    n_children = pd.Series(P[P > 0]).value_counts()
    # gap segments (a parent with one child) join their parent's track
    root = dict(zip(L.tolist(), L.tolist(), strict=True))
    parent_of = dict(zip(L.tolist(), P.tolist(), strict=True))
    for lbl in table.sort_values("B")["L"].tolist():
        p = parent_of[lbl]
        if p > 0 and n_children.get(p, 0) == 1:
            root[lbl] = root[p]
    track_parent = {}
    for lbl in L.tolist():
        p = parent_of[lbl]
        if p > 0 and n_children.get(p, 0) >= 2:
            track_parent[root[lbl]] = root[p]
    frames, pairs, verts = [], [], []
    for t, p in enumerate(files):
        lab = check_labels(tifffile.imread(p), source=p)
        pairs.append(neighbor_pairs(lab, background=background, min_contact=min_contact))
        frames.append(cell_table(lab, background=background, min_contact=min_contact, frame=t,
                                 pairs=pairs[-1]))
        if vertices:  # vertex_pairs needs every contact (min_contact 1)
            verts.append(vertex_pairs(lab, background=background,
                                      pairs=pairs[-1] if min_contact == 1 else None))
    cells = pd.concat(frames, ignore_index=True)
    lbl = cells[C.LABEL].to_numpy()
    tid = np.array([root[v] for v in lbl.tolist()], dtype=np.int64)
    cells.insert(2, C.TRACK_ID, tid)
    cells.insert(3, C.PARENT_TRACK_ID,
                 np.array([track_parent.get(v, 0) for v in tid.tolist()], dtype=np.int64))
    cells["ctc_label"] = lbl.astype(np.int64)
    divisions = _divisions_from_tracks(cells)
    lin = CTCLineage(table, cells, divisions, files)
    return (lin, pairs, verts) if vertices else (lin, pairs)


def _divisions_from_tracks(tracks: pd.DataFrame) -> pd.DataFrame:
    """Division table from parent links (CTC convention)."""
    cols = [C.FRAME, C.PARENT_TRACK_ID, "daughter_a", "daughter_b", "mother_n_neighbors",
            "mother_frame", C.Y, C.X]
    first = tracks.sort_values(C.FRAME).drop_duplicates(C.TRACK_ID)
    kids = first[first[C.PARENT_TRACK_ID] > 0]
    if kids.empty:
        return pd.DataFrame({c: pd.Series(dtype=float if c in (C.Y, C.X) else np.int64)
                             for c in cols})
    g = kids.sort_values(C.TRACK_ID).groupby(C.PARENT_TRACK_ID)
    pairs = g.agg(frame=(C.FRAME, "min"), daughter_a=(C.TRACK_ID, "first"),
                  daughter_b=(C.TRACK_ID, lambda s: s.iloc[1] if len(s) > 1 else 0),
                  n=(C.TRACK_ID, "size")).reset_index()
    pairs = pairs[pairs["n"] >= 2]
    last = tracks.sort_values(C.FRAME).drop_duplicates(C.TRACK_ID, keep="last").set_index(
        C.TRACK_ID)
    m = last.loc[pairs[C.PARENT_TRACK_ID].to_numpy()]
    return pd.DataFrame({
        C.FRAME: pairs[C.FRAME].to_numpy(np.int64),
        C.PARENT_TRACK_ID: pairs[C.PARENT_TRACK_ID].to_numpy(np.int64),
        "daughter_a": pairs["daughter_a"].to_numpy(np.int64),
        "daughter_b": pairs["daughter_b"].to_numpy(np.int64),
        "mother_n_neighbors": m[C.N_NEIGHBORS].to_numpy(np.int64) if C.N_NEIGHBORS in m
        else np.zeros(len(m), np.int64),
        "mother_frame": m[C.FRAME].to_numpy(np.int64),
        C.Y: m[C.Y].to_numpy(float), C.X: m[C.X].to_numpy(float),
    })


# --------------------------------------------------------------------------- conventions


def ctc_from_mother_id(tracks: pd.DataFrame) -> pd.DataFrame:
    """Convert a lineage where one daughter keeps the mother's id (Tissue Analyzer) to CTC.

    Parameters
    ----------
    tracks : DataFrame
        ``frame``, ``track_id``, ``parent_track_id``: at a division one daughter goes on
        with the mother's ``track_id``; the other starts a new track whose
        ``parent_track_id`` is the mother.

    Returns
    -------
    DataFrame
        A copy with ``track_id`` / ``parent_track_id`` in the CTC convention: the mother's
        track ends before the division and both daughters carry new ids (the continuing
        daughter gets an id above the largest input id) whose parent is the mother.
    """
    out = tracks.copy()
    tid = out[C.TRACK_ID].to_numpy(np.int64).copy()
    par = out[C.PARENT_TRACK_ID].to_numpy(np.int64).copy()
    f = out[C.FRAME].to_numpy(np.int64)
    first = out.assign(_f=f).sort_values("_f").drop_duplicates(C.TRACK_ID)
    births = first[first[C.PARENT_TRACK_ID] > 0][[C.TRACK_ID, C.PARENT_TRACK_ID, C.FRAME]]
    births = births.sort_values(C.FRAME, kind="stable")
    next_id = int(tid.max(initial=0)) + 1
    orig = out[C.TRACK_ID].to_numpy(np.int64)
    current = {}
    for d, p, fb in births.itertuples(index=False):
        seg = current.get(p, p)
        rows = (orig == p) & (f >= fb)
        if not rows.any():
            par[orig == d] = seg
            continue
        tid[rows] = next_id
        par[rows] = seg
        par[orig == d] = seg
        current[p] = next_id
        next_id += 1
    out[C.TRACK_ID] = tid
    out[C.PARENT_TRACK_ID] = par
    if "ctc_label" in out.columns:
        out = out.drop(columns="ctc_label")
    return out


def mother_id_from_ctc(tracks: pd.DataFrame) -> pd.DataFrame:
    """Convert a CTC lineage to the mother-keeps-its-id convention (Tissue Analyzer).

    At each division the daughter with the larger area in its first frame (the smaller id
    on ties, or when there is no ``area``) takes over the mother's id and has no parent
    link; the other keeps its id and its parent link (to the mother's id). Inverse of
    :func:`ctc_from_mother_id` up to the choice of daughter.
    """
    out = tracks.copy()
    first = out.sort_values(C.FRAME, kind="stable").drop_duplicates(C.TRACK_ID)
    kids = first[first[C.PARENT_TRACK_ID] > 0].copy()
    key = kids[C.AREA] if C.AREA in kids.columns else pd.Series(0, index=kids.index)
    kids = kids.assign(_k=-key).sort_values([C.FRAME, C.PARENT_TRACK_ID, "_k", C.TRACK_ID])
    rename: dict[int, int] = {}
    keep_parent = {}
    for p, g in kids.groupby([C.FRAME, C.PARENT_TRACK_ID], sort=True):
        mother = rename.get(int(p[1]), int(p[1]))
        ids = g[C.TRACK_ID].tolist()
        rename[ids[0]] = mother
        keep_parent[ids[0]] = 0
        for other in ids[1:]:
            keep_parent[other] = mother
    # resolve chains (a continuing daughter that divides again)
    def resolve(x):
        while x in rename and rename[x] != x:
            x = rename[x]
        return x

    tid = out[C.TRACK_ID].to_numpy(np.int64)
    new_tid = np.array([resolve(int(v)) for v in tid], dtype=np.int64)
    par = out[C.PARENT_TRACK_ID].to_numpy(np.int64)
    new_par = np.array([keep_parent.get(int(v), resolve(int(p)) if p else 0)
                        for v, p in zip(tid.tolist(), par.tolist(), strict=True)], np.int64)
    out[C.TRACK_ID] = new_tid
    out[C.PARENT_TRACK_ID] = new_par
    if "ctc_label" in out.columns:
        out = out.drop(columns="ctc_label")
    return out


# --------------------------------------------------------------------------- metrics


def _padded_copies(files: list, folder: Path) -> list:
    """Copies of the mask ``files`` in ``folder`` with a 1-pixel border of 0 (for the metrics)."""
    import tifffile

    folder.mkdir(parents=True)
    out = []
    for k, f in enumerate(files):
        dst = folder / f"mask{k:04d}.tif"
        tifffile.imwrite(dst, np.pad(tifffile.imread(f), 1))
        out.append(os.fspath(dst))
    return out


def evaluate_ctc(result, ground_truth, *, division_tolerance: int = 1) -> dict:
    """CTC tracking measures of a result folder against a ground-truth folder.

    Uses ``py-ctcmetrics`` (``ctc_metrics``; the maintained implementation of the Cell
    Tracking Challenge measures; in segtopo's ``test`` extras).

    Parameters
    ----------
    result : str or Path
        Folder with ``res_track.txt`` and ``maskTTT.tif``.
    ground_truth : str or Path
        Folder with ``man_track.txt`` and ``man_trackTTT.tif`` (or its ``TRA`` subfolder).
    division_tolerance : int
        Frames by which a detected division may be off (``BC(i)`` of py-ctcmetrics).

    Returns
    -------
    dict
        ``valid`` (1 when the result follows the CTC rules), ``TRA``, ``DET``, ``AOGM``,
        ``division_tp``, ``division_fp``, ``division_fn``, ``division_precision``,
        ``division_recall``, ``division_f1`` (= ``BC(division_tolerance)``; NaN when neither
        side has a division),
        ``gt_divisions``.
    """
    try:
        from ctc_metrics.metrics import valid as ctc_valid
        from ctc_metrics.scripts.evaluate import (
            calculate_metrics,
            match_computed_to_reference_masks,
        )
        from ctc_metrics.utils.filesystem import read_tracking_file
    except ImportError:  # pragma: no cover
        raise InputError("evaluate_ctc needs py-ctcmetrics: pip install py-ctcmetrics") from None
    validate_ctc(result)
    validate_ctc(ground_truth)
    rd, rfile, rprefix = _find_ctc(result)
    gd, gfile, gprefix = _find_ctc(ground_truth)
    rmasks = [os.fspath(p) for p in _mask_files(rd, rprefix)]
    gmasks = [os.fspath(p) for p in _mask_files(gd, gprefix)]
    if len(rmasks) != len(gmasks):
        raise InputError(f"{result}: {len(rmasks)} masks but the ground truth has "
                         f"{len(gmasks)}; evaluate the same frames")
    comp = read_tracking_file(os.fspath(rfile)).reshape(-1, 4).astype(np.int64)
    ref = read_tracking_file(os.fspath(gfile)).reshape(-1, 4).astype(np.int64)
    i = int(division_tolerance)
    with tempfile.TemporaryDirectory(prefix="segtopo-ctc-") as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # py-ctcmetrics' mask matching takes the smallest label of each mask for the
        # background; a mask without 0 (cells touching everywhere, no membrane line)
        # loses its first cell and the result is called invalid. Every mask is scored
        # from a copy with a 1-pixel border of 0, which changes no cell.
        gmasks = _padded_copies(gmasks, Path(tmp) / "gt")
        rmasks = _padded_copies(rmasks, Path(tmp) / "res")
        traj = match_computed_to_reference_masks(gmasks, rmasks, threads=1)
        ok = ctc_valid(rmasks, comp, traj["labels_comp"])
        res = calculate_metrics(comp, ref, traj, {}, metrics=["Valid", "DET", "TRA", f"BC({i})"],
                                is_valid=ok)
    if not ok:  # pragma: no cover - validate_ctc raised already for what CTC rejects
        return {"valid": 0}
    tp, fp, fn = (int(res[f"{k}_div({i})"]) for k in ("tp", "fp", "fn"))
    return {
        "valid": int(res.get("Valid", ok)), "TRA": float(res["TRA"]), "DET": float(res["DET"]),
        "AOGM": float(res["AOGM"]), "division_tp": tp, "division_fp": fp, "division_fn": fn,
        "division_precision": tp / max(tp + fp, 1), "division_recall": tp / max(tp + fn, 1),
        "division_f1": float(res[f"BC({i})"]) if res.get(f"BC({i})") is not None
        else (float("nan") if tp + fp + fn == 0 else 2 * tp / (2 * tp + fp + fn)),
        "gt_divisions": int(res["gt_divisions"]),
    }
