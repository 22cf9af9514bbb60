"""One folder per time-lapse: tracking (or a given CTC lineage) with every table written.

:func:`track_labels_to_dir` and :func:`lineage_to_dir` write the CTC lineage, the tables,
sigma_n, a_n and, when asked, the tracking figures.

Imports: the ground floor (``segtopo._atomic``, ``segtopo._columns``, ``segtopo._validate``),
the stages ``segtopo.lineage`` and ``segtopo.stats``, the figures of
``segtopo.figures.tracking`` (only when figures are asked for) and the modules of this
package; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._validate import InputError
from segtopo.track.result import TrackingResult
from segtopo.track.t1 import find_t1
from segtopo.track.tracker import track


def track_labels_to_dir(
    label_frames: Iterable,
    outdir: str | os.PathLike,
    *,
    n_frames: int | None = None,
    frame_interval: float | None = None,
    lookback: int | str = 1,
    classes: tuple[int, int] | None = None,
    figures: bool = True,
    parquet: bool = False,
    statistics: bool = True,
    **track_options,
) -> TrackingResult:
    """Track a label time-lapse and write every time-lapse output into ``outdir``.

    This is the single public entry point of the time-lapse stage (``segtopo track`` and
    ``segtopo run`` call it). Frames are streamed: each relabelled frame is written as a
    CTC mask as soon as it is final.

    Parameters
    ----------
    label_frames : iterable of (M, N) ndarray of int
        Label images in time order (a (T, M, N) array or a generator).
    outdir : str or Path
        Output folder (created).
    n_frames : int, optional
        Number of frames, when known, to size the mask file numbers (``mask000.tif`` for
        up to 1000 frames, ``mask0000.tif`` beyond).
    frame_interval : float, optional
        Seconds per frame; adds per-hour rates to ``sigma.csv``.
    lookback : int or "auto", optional
        Frames back from a division at which the mother's class is taken (sigma_n), or
        ``"auto"``: her class before her mitotic rounding (``stats.sigma_table``).
    classes : (int, int), optional
        Polygon classes of the sigma / a_n tables (default 4..9 widened to those observed).
    figures : bool
        Write ``sigma.png`` and ``a_n.png``.
    parquet : bool
        Also write ``tracks.parquet`` and ``divisions.parquet`` (needs pyarrow).
    statistics : bool
        Also write ``sigma.csv``, ``sigma_fit.json`` and ``a_n.csv`` (and their figures).
        ``segtopo run`` passes False: its sigma and a_n stages make them with the scene's
        options, and a scene that skips them gets none.
    **track_options
        Options of :func:`track` (``background``, ``min_contact``, ``persistence``, ...).

    Returns
    -------
    TrackingResult

    Notes
    -----
    Files written: ``maskTTT.tif`` (uint16 label images whose values are the CTC labels =
    track ids), ``res_track.txt`` (CTC ``L B E P``; the parent links of confirmed divisions
    only), ``tracks.csv``, ``divisions.csv``,
    ``t1.csv``, ``sigma.csv``, ``sigma_fit.json`` (NaN written as null), ``a_n.csv``,
    ``drift.csv`` and, with ``figures``, ``sigma.png`` and ``a_n.png``.
    """
    from segtopo import lineage

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    width = max(3, len(str(int(n_frames) - 1))) if n_frames else 3
    written: list[Path] = []

    def on_frame(t, relabelled):
        written.append(lineage.write_ctc_frame(outdir, t, relabelled, digits=width))

    track_options.setdefault("frame_ids", "ctc")
    if track_options["frame_ids"] != "ctc":
        raise InputError("track_labels_to_dir writes CTC masks: frame_ids must be 'ctc'")
    result = track(label_frames, on_frame=on_frame, **track_options)
    if len(str(len(written) - 1)) > width:  # more frames than the file numbers allowed for
        wider = len(str(len(written) - 1))
        for t, p in enumerate(written):
            os.replace(p, outdir / f"mask{t:0{wider}d}.tif")
    lineage.write_ctc_tracks(outdir / "res_track.txt",
                             lineage.ctc_table(confirmed_lineage(result.tracks, result.divisions)))
    _write_timelapse_tables(outdir, result, frame_interval=frame_interval, lookback=lookback,
                            classes=classes, figures=figures, parquet=parquet,
                            statistics=statistics)
    return result


def confirmed_lineage(tracks, divisions):
    """``tracks`` with the parent links of unconfirmed divisions removed (for the CTC lineage).

    The daughters of a division that is not ``confirmed`` become tracks without a parent;
    ``tracks.csv`` keeps every link the tracker made, and ``divisions.csv`` says which count.
    """
    if "confirmed" not in divisions.columns or divisions["confirmed"].all():
        return tracks
    bad = divisions.loc[~divisions["confirmed"].astype(bool), ["daughter_a", "daughter_b"]]
    cut = np.isin(tracks[C.TRACK_ID].to_numpy(), bad.to_numpy().ravel())
    return tracks.assign(**{C.PARENT_TRACK_ID: np.where(cut, 0, tracks[C.PARENT_TRACK_ID])})


def _write_timelapse_tables(outdir: Path, result: TrackingResult, *, frame_interval, lookback,
                            classes, figures, parquet, statistics=True) -> None:
    """Write the tables (and figures) of a time-lapse result into ``outdir``."""
    from segtopo import lineage, stats
    from segtopo._atomic import write_csv, write_json

    lineage.write_table(outdir / "tracks.csv", result.tracks)
    lineage.write_table(outdir / "divisions.csv", result.divisions)
    if parquet:
        lineage.write_table(outdir / "tracks.parquet", result.tracks)
        lineage.write_table(outdir / "divisions.parquet", result.divisions)
    write_csv(outdir / "t1.csv", result.t1)
    write_csv(outdir / "drift.csv", result.drift)
    if not statistics:
        return
    sigma = stats.sigma_table(result.tracks, result.divisions, classes=classes,
                              lookback=lookback, frame_interval=frame_interval)
    fit = stats.fit_sigma(sigma)
    write_csv(outdir / "sigma.csv", sigma)
    write_json(outdir / "sigma_fit.json", _json_safe(fit))
    a_n = stats.a_n_table(result.tracks, result.t1, classes=classes)
    write_csv(outdir / "a_n.csv", a_n)
    if figures:
        from segtopo._atomic import save_figure
        from segtopo.figures import tracking as tfig

        save_figure(outdir / "sigma.png", tfig.plot_sigma(sigma, fit))
        save_figure(outdir / "a_n.png", tfig.plot_a_n(a_n))


def lineage_to_dir(
    folder: str | os.PathLike,
    outdir: str | os.PathLike,
    *,
    frame_interval: float | None = None,
    lookback: int | str = 1,
    classes: tuple[int, int] | None = None,
    figures: bool = True,
    parquet: bool = False,
    statistics: bool = True,
    background: int = 0,
    min_contact: int = 1,
    persistence: int = 2,
) -> TrackingResult:
    """Write the time-lapse outputs of a given Cell Tracking Challenge lineage.

    The counterpart of :func:`track_labels_to_dir` for tracks that exist already (CTC
    ground truth, or another tracker's result): the lineage is taken as it is (read and
    validated by :func:`segtopo.lineage.read_ctc`), nothing is re-tracked. Divisions come
    from its parent links, T1 transitions from the neighbour pairs of its masks
    (:func:`find_t1`), and the same files are written: ``maskTTT.tif`` (the masks, as
    given), ``res_track.txt`` (the lineage), ``tracks.csv``, ``divisions.csv``, ``t1.csv``,
    ``drift.csv`` (no drift is estimated: counts only), ``sigma.csv``, ``sigma_fit.json``,
    ``a_n.csv`` and, with ``figures``, ``sigma.png`` and ``a_n.png``.

    Parameters
    ----------
    folder : str or Path
        A CTC result (``res_track.txt`` + ``maskTTT.tif``) or ground-truth folder
        (``man_track.txt`` + ``man_trackTTT.tif``, or its ``TRA`` subfolder).
    outdir : str or Path
        Output folder (created).
    frame_interval, lookback, classes, figures, parquet, statistics
        As in :func:`track_labels_to_dir`.
    background, min_contact
        Neighbour rule of :func:`segtopo.topology.cell_table`.
    persistence : int
        Frames a neighbour change must hold to count as a T1 (:func:`find_t1`).

    Returns
    -------
    TrackingResult
        ``divisions`` has the columns of :func:`segtopo.lineage.read_ctc` (no
        ``mother_area``, ``mother_is_border`` or ``coverage``: no overlap was measured).
    """
    import shutil

    from segtopo import lineage
    from segtopo._atomic import atomic_path

    lin, label_pairs, label_vertices = lineage._read_lineage(
        folder, background=background, min_contact=min_contact, vertices=True)
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    width = max(3, len(str(len(lin.files) - 1)))
    tracks = lin.tracks
    pair_tables, vertex_tables = [], []
    by_frame = dict(tuple(tracks.groupby(C.FRAME)))
    for t, (path, pr, vp) in enumerate(zip(lin.files, label_pairs, label_vertices,
                                           strict=True)):
        with atomic_path(outdir / f"mask{t:0{width}d}.tif") as tmp:
            shutil.copyfile(path, tmp)
        rows = by_frame.get(t, tracks.iloc[:0])
        lut = dict(zip(rows[C.LABEL].tolist(), rows[C.TRACK_ID].tolist(), strict=True))

        def in_tracks(pp, t=t, lut=lut):
            ta = np.array([lut[v] for v in pp[C.LABEL_A].tolist()], dtype=np.int64)
            tb = np.array([lut[v] for v in pp[C.LABEL_B].tolist()], dtype=np.int64)
            return {C.FRAME: np.full(ta.size, t, np.int64), "track_a": np.minimum(ta, tb),
                    "track_b": np.maximum(ta, tb)}

        pair_tables.append(pd.DataFrame({**in_tracks(pr),
                                         C.CONTACT: pr[C.CONTACT].to_numpy(np.int64)}))
        # cells that meet at a vertex without sharing an edge: undecided for find_t1, as in
        # track() (the 1-px membrane of a mask hides an edge of a pixel or two)
        vertex_tables.append(pd.DataFrame(in_tracks(vp)))
    pairs = pd.concat(pair_tables, ignore_index=True).sort_values(
        [C.FRAME, "track_a", "track_b"], kind="stable").reset_index(drop=True)
    vertices = pd.concat(vertex_tables, ignore_index=True)
    t1 = find_t1(tracks, pairs, persistence=persistence, vertices=vertices)
    groups = {int(t): set(g.tolist()) for t, g in tracks.groupby(C.FRAME)[C.TRACK_ID]}
    ids = [groups.get(t, set()) for t in range(len(lin.files))]
    n_div = lin.divisions[C.FRAME].value_counts()
    frames = list(range(1, len(lin.files)))
    drift = pd.DataFrame({  # the same columns as track()'s: counts per frame interval
        C.FRAME: np.array(frames, dtype=np.int64),
        "dy": np.full(len(frames), np.nan), "dx": np.full(len(frames), np.nan),
        "links": np.array([len(ids[t] & ids[t - 1]) for t in frames], dtype=np.int64),
        "new": np.array([len(ids[t] - ids[t - 1]) for t in frames], dtype=np.int64),
        "ended": np.array([len(ids[t - 1] - ids[t]) for t in frames], dtype=np.int64),
        "gaps_closed": np.zeros(len(frames), np.int64),
        "divisions": np.array([int(n_div.get(t, 0)) for t in frames], dtype=np.int64),
    })
    result = TrackingResult(tracks, lin.divisions, t1, pairs, drift, vertices)
    lineage.write_ctc_tracks(outdir / "res_track.txt", lin.track_table)
    _write_timelapse_tables(outdir, result, frame_interval=frame_interval, lookback=lookback,
                            classes=classes, figures=figures, parquet=parquet,
                            statistics=statistics)
    return result


def _json_safe(obj):
    """Replace NaN / inf by None and numpy scalars by Python ones, recursively."""
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj
