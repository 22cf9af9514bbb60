"""Topology statistics from cell and track tables.

* :func:`cedh` - cell-edge distribution histogram of interior cells, per frame and pooled,
  with Wilson 95 % confidence intervals;
* :func:`lewis_law` / :func:`fit_lewis` - mean area of n-sided cells against n;
* :func:`aboav_weaire` - mean sidedness of the neighbours of n-sided cells, with the
  fitted Aboav-Weaire parameter;
* :func:`sigma_table` / :func:`fit_sigma` - sigma_n, the fraction of n-sided cells that
  divide per frame interval, and the exponential law sigma_n = A exp(lambda n) fitted by
  maximum likelihood;
* :func:`a_n_table` - a_n^+ and a_n^-, the rates at which n-sided cells gain and lose an
  edge by T1 transitions.

Border cells are left out here (``interior_only=True``), never earlier.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._validate import InputError

__all__ = [
    "DEFAULT_CLASSES",
    "PUBLISHED_CEDH",
    "wilson_interval",
    "poisson_interval",
    "cedh",
    "lewis_law",
    "fit_lewis",
    "aboav_weaire",
    "sigma_table",
    "fit_sigma",
    "MIN_DIVISIONS",
    "MIN_DIVISION_CLASSES",
    "ROUNDING_SHRINK",
    "ROUNDING_MAX_FRAMES",
    "a_n_table",
]

DEFAULT_CLASSES = (4, 9)
"""Polygon classes reported by default (n_min, n_max), as in the paper."""

PUBLISHED_CEDH = pd.DataFrame(
    {C.N_NEIGHBORS: [4, 5, 6, 7, 8, 9], C.FRACTION: [0.03, 0.25, 0.45, 0.20, 0.05, 0.01]}
)
"""Published pooled polygon-class fractions (Drosophila wing disc, Hydra, Xenopus;
Gibson et al. 2006 / 2011 as quoted by the paper; BioNumbers 112080)."""


def _require(table: pd.DataFrame, columns, *, name: str):
    if not isinstance(table, pd.DataFrame):
        raise InputError(f"{name} must be a pandas DataFrame, got {type(table).__name__}")
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise InputError(
            f"{name} lacks column(s) {', '.join(missing)}; "
            f"it has {', '.join(map(str, table.columns))}"
        )


def wilson_interval(successes, trials, *, confidence: float = 0.95):
    """Wilson score interval of a binomial proportion (vectorised; NaN where trials = 0).

    Returns
    -------
    low, high : ndarray of float
    """
    from scipy import special  # the quantiles from scipy.special, not scipy.stats (0.6-1 s)

    k = np.asarray(successes, dtype=float)
    n = np.asarray(trials, dtype=float)
    z = special.ndtri(0.5 + confidence / 2)  # the normal quantile (scipy.stats.norm.ppf)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = k / n
        denom = 1 + z**2 / n
        centre = (p + z**2 / (2 * n)) / denom
        half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    # the interval always contains the observed proportion (rounding can miss it at k = 0, n)
    with np.errstate(invalid="ignore"):
        low = np.where(n > 0, np.clip(np.minimum(centre - half, p), 0, 1), np.nan)
        high = np.where(n > 0, np.clip(np.maximum(centre + half, p), 0, 1), np.nan)
    return low, high


def poisson_interval(events, exposure, *, confidence: float = 0.95):
    """Exact (Garwood) interval of a Poisson rate ``events / exposure`` (NaN where exposure = 0)."""
    from scipy import special

    k = np.asarray(events, dtype=float)
    e = np.asarray(exposure, dtype=float)
    alpha = 1 - confidence
    # half the chi-square quantile with 2 k degrees of freedom is the gamma quantile of shape
    # k (scipy.stats.chi2.ppf(q, 2 k) / 2, the same numbers)
    with np.errstate(invalid="ignore", divide="ignore"):
        low = np.where(k > 0, special.gammaincinv(k, alpha / 2), 0.0) / e
        high = special.gammaincinv(k + 1, 1 - alpha / 2) / e
    return np.where(e > 0, low, np.nan), np.where(e > 0, high, np.nan)


def _class_range(n_values, classes):
    lo, hi = (DEFAULT_CLASSES if classes is None else classes)
    if int(lo) > int(hi):
        raise InputError(f"classes must be (n_min, n_max) with n_min <= n_max, got {classes}")
    n_values = np.asarray(n_values)
    if classes is None and n_values.size:
        lo, hi = min(lo, int(n_values.min())), max(hi, int(n_values.max()))
    return np.arange(int(lo), int(hi) + 1)


def cedh(
    cells: pd.DataFrame,
    *,
    classes: tuple[int, int] | None = None,
    interior_only: bool = True,
    confidence: float = 0.95,
) -> pd.DataFrame:
    """Cell-edge distribution histogram: counts and fractions of n-sided cells.

    Parameters
    ----------
    cells : DataFrame
        A cell table (:func:`segtopo.topology.cell_table`), needs ``n_neighbors`` and
        ``is_border`` (and ``frame``, else one frame is assumed).
    classes : (int, int), optional
        The rows to report, n_min..n_max. By default 4..9, widened to every class observed,
        so no cell is ever left out of the table. Fractions are always over all counted cells.
    interior_only : bool
        Leave out border cells (the paper's rule).
    confidence : float
        Level of the Wilson intervals.

    Returns
    -------
    DataFrame
        Columns ``frame``, ``n_neighbors``, ``count``, ``fraction``, ``ci_low``, ``ci_high``,
        ``amb_low``, ``amb_high``: one row per frame and class, then the pooled rows with
        ``frame = -1``. Pooled intervals treat cell-frames as independent, which is
        optimistic for a time-lapse (the same cell is counted in several frames).
        ``amb_low`` / ``amb_high`` is the ambiguity band: the range of the fraction over the
        resolutions of the ambiguous four-cell vertices (each cell counted as
        ``n_neighbors`` or ``n_neighbors_alt`` of the cell table), beside the sampling CI;
        NaN when the table has no ``n_neighbors_alt``.

    Examples
    --------
    >>> import pandas as pd
    >>> cells = pd.DataFrame({"n_neighbors": [5, 6, 6, 7], "n_neighbors_alt": [6, 6, 6, 7],
    ...                       "is_border": False})
    >>> t = cedh(cells, classes=(5, 7))
    >>> t[t.frame == -1][["n_neighbors", "fraction", "amb_low", "amb_high"]]
       n_neighbors  fraction  amb_low  amb_high
    3            5      0.25     0.00      0.25
    4            6      0.50     0.50      0.75
    5            7      0.25     0.25      0.25
    """
    _require(cells, [C.N_NEIGHBORS, C.IS_BORDER], name="cells")
    data = cells[~cells[C.IS_BORDER].astype(bool)] if interior_only else cells
    frames = data[C.FRAME] if C.FRAME in data.columns else pd.Series(0, index=data.index)
    ns = _class_range(data[C.N_NEIGHBORS].to_numpy(), classes)
    frame_ids = np.unique(cells[C.FRAME]) if C.FRAME in cells.columns else np.array([0])
    n = data[C.N_NEIGHBORS].to_numpy().astype(np.int64)
    f = frames.to_numpy().astype(np.int64)
    inside = (n >= ns[0]) & (n <= ns[-1])
    fi = np.searchsorted(frame_ids, f[inside])
    counts = np.zeros((frame_ids.size, ns.size), dtype=np.int64)
    np.add.at(counts, (fi, n[inside] - ns[0]), 1)
    totals = np.bincount(np.searchsorted(frame_ids, f), minlength=frame_ids.size)
    pooled_counts = counts.sum(axis=0, keepdims=True)
    all_counts = np.vstack([counts, pooled_counts])
    all_totals = np.append(totals, totals.sum())
    frame_col = np.append(frame_ids, -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = all_counts / all_totals[:, None]
    frac = np.where(all_totals[:, None] > 0, frac, np.nan)
    low, high = wilson_interval(all_counts, all_totals[:, None] + 0 * all_counts,
                                confidence=confidence)
    amb_low, amb_high = _ambiguity_band(data, f, frame_ids, ns, all_totals)
    return pd.DataFrame(
        {
            C.FRAME: np.repeat(frame_col, ns.size).astype(np.int64),
            C.N_NEIGHBORS: np.tile(ns, frame_col.size).astype(np.int64),
            C.COUNT: all_counts.ravel(),
            C.FRACTION: frac.ravel(),
            C.CI_LOW: low.ravel(),
            C.CI_HIGH: high.ravel(),
            C.AMB_LOW: amb_low.ravel(),
            C.AMB_HIGH: amb_high.ravel(),
        }
    )


def _ambiguity_band(data: pd.DataFrame, f, frame_ids, ns, all_totals):
    """Range of each class fraction over the resolutions of ambiguous vertices.

    Each counted cell is ``n_neighbors`` or ``n_neighbors_alt``: a class fraction is
    lowest when every cell that may leave the class does, highest when every cell that may
    join it does. Rows of the pooled frame come last. NaN when the table has no
    ``n_neighbors_alt`` (the ambiguity is not known).
    """
    shape = (frame_ids.size + 1, ns.size)
    if C.N_NEIGHBORS_ALT not in data.columns:
        return np.full(shape, np.nan), np.full(shape, np.nan)
    n = data[C.N_NEIGHBORS].to_numpy().astype(np.int64)
    alt = data[C.N_NEIGHBORS_ALT].to_numpy().astype(np.int64)
    lo, hi = np.minimum(n, alt), np.maximum(n, alt)
    fi = np.searchsorted(frame_ids, f)
    ks = ns[None, :]
    sure = np.zeros(shape, np.int64)
    maybe = np.zeros(shape, np.int64)
    for counts, hit in ((sure, (lo[:, None] == ks) & (hi[:, None] == ks)),
                        (maybe, (lo[:, None] <= ks) & (hi[:, None] >= ks))):
        for j in range(ns.size):
            counts[:-1, j] = np.bincount(fi[hit[:, j]], minlength=frame_ids.size)
        counts[-1] = counts[:-1].sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        tot = np.where(all_totals > 0, all_totals, np.nan)[:, None]
        return sure / tot, maybe / tot


def lewis_law(cells: pd.DataFrame, *, interior_only: bool = True) -> pd.DataFrame:
    """Lewis's law: mean area of n-sided cells against n.

    Returns
    -------
    DataFrame
        Columns ``n_neighbors``, ``cells``, ``mean_area``, ``sem_area`` (standard error) and
        ``relative_area`` (mean area of n-sided cells over the mean area of all counted cells).
        Areas are in pixels, or in um^2 when the table has ``area_um2``.
    """
    _require(cells, [C.N_NEIGHBORS, C.IS_BORDER, C.AREA], name="cells")
    data = cells[~cells[C.IS_BORDER].astype(bool)] if interior_only else cells
    col = C.AREA_UM2 if C.AREA_UM2 in data.columns else C.AREA
    g = data.groupby(C.N_NEIGHBORS)[col]
    out = pd.DataFrame(
        {C.CELLS: g.size(), "mean_area": g.mean(), "sem_area": g.sem(ddof=1)}
    ).reset_index()
    out["relative_area"] = out["mean_area"] / data[col].mean() if len(data) else np.nan
    return out


def fit_lewis(table: pd.DataFrame) -> dict:
    """Fit the linear Lewis law ``relative_area = 1 + slope (n - 6)`` (weighted by cells).

    Returns
    -------
    dict
        ``slope``, ``slope_se`` and ``n0 = 6 - 1/slope`` (the n at which the area would
        vanish, Lewis's original parameter).
    """
    _require(table, [C.N_NEIGHBORS, C.CELLS, "relative_area"], name="Lewis table")
    t = table.dropna(subset=["relative_area"])
    x = t[C.N_NEIGHBORS].to_numpy(float) - 6
    y = t["relative_area"].to_numpy(float) - 1
    w = t[C.CELLS].to_numpy(float)
    if len(t) < 2 or np.sum(w * x * x) == 0:
        return {"slope": np.nan, "slope_se": np.nan, "n0": np.nan}
    slope = np.sum(w * x * y) / np.sum(w * x * x)
    resid = y - slope * x
    dof = max(len(t) - 1, 1)
    se = np.sqrt(np.sum(w * resid**2) / dof / np.sum(w * x * x))
    return {"slope": float(slope), "slope_se": float(se),
            "n0": float(6 - 1 / slope) if slope else np.nan}


def aboav_weaire(cells: pd.DataFrame, pairs: pd.DataFrame) -> tuple[pd.DataFrame, dict]:
    """Aboav-Weaire law: mean number of sides m(n) of the neighbours of n-sided cells.

    Parameters
    ----------
    cells : DataFrame
        Cell table(s) with ``label``, ``n_neighbors``, ``is_border`` (and ``frame``).
    pairs : DataFrame
        Neighbour pairs (:func:`segtopo.topology.neighbor_pairs`) of the same labels, with a
        ``frame`` column when ``cells`` has several frames.

    Returns
    -------
    table : DataFrame
        Columns ``n_neighbors``, ``cells``, ``m`` (mean sidedness of the neighbours of the
        interior n-sided cells; border neighbours included), ``n_m`` (= n * m).
    fit : dict
        ``a`` of the Aboav-Weaire law ``n m(n) = (6 - a) n + 6 a + mu2`` with ``mu2`` the
        measured variance of n (least squares weighted by cells), ``a_se`` and ``mu2``.
    """
    _require(cells, [C.LABEL, C.N_NEIGHBORS, C.IS_BORDER], name="cells")
    _require(pairs, [C.LABEL_A, C.LABEL_B], name="pairs")
    key = [C.FRAME] if C.FRAME in cells.columns and C.FRAME in pairs.columns else []
    both = pd.concat(
        [
            pairs[key + [C.LABEL_A, C.LABEL_B]].rename(columns={C.LABEL_A: "c", C.LABEL_B: "nb"}),
            pairs[key + [C.LABEL_A, C.LABEL_B]].rename(columns={C.LABEL_B: "c", C.LABEL_A: "nb"}),
        ],
        ignore_index=True,
    )
    info = cells[key + [C.LABEL, C.N_NEIGHBORS, C.IS_BORDER]]
    both = both.merge(info.rename(columns={C.LABEL: "c"}), on=key + ["c"])
    both = both.merge(
        info[key + [C.LABEL, C.N_NEIGHBORS]].rename(columns={C.LABEL: "nb", C.N_NEIGHBORS: "n_nb"}),
        on=key + ["nb"],
    )
    both = both[~both[C.IS_BORDER].astype(bool)]
    per_cell = both.groupby(key + ["c", C.N_NEIGHBORS])["n_nb"].mean().reset_index()
    g = per_cell.groupby(C.N_NEIGHBORS)["n_nb"]
    table = pd.DataFrame({C.CELLS: g.size(), "m": g.mean()}).reset_index()
    table["n_m"] = table[C.N_NEIGHBORS] * table["m"]
    interior = cells[~cells[C.IS_BORDER].astype(bool)][C.N_NEIGHBORS].to_numpy(float)
    mu2 = float(np.var(interior)) if interior.size else np.nan
    n = table[C.N_NEIGHBORS].to_numpy(float)
    w = table[C.CELLS].to_numpy(float)
    x = 6 - n  # n m = 6 n + mu2 + a (6 - n)
    y = table["n_m"].to_numpy(float) - 6 * n - mu2
    if len(table) < 2 or np.sum(w * x * x) == 0:
        return table, {"a": np.nan, "a_se": np.nan, "mu2": mu2}
    a = np.sum(w * x * y) / np.sum(w * x * x)
    resid = y - a * x
    se = np.sqrt(np.sum(w * resid**2) / max(len(table) - 1, 1) / np.sum(w * x * x))
    return table, {"a": float(a), "a_se": float(se), "mu2": mu2}


# --------------------------------------------------------------------------- time-lapse


ROUNDING_SHRINK = 0.6
"""``lookback="auto"``: a mother counts in the latest of her frames whose area is at most
this fraction of her area in her last frame (the frame before her mitotic rounding began);
see :func:`sigma_table`."""

ROUNDING_MAX_FRAMES = 4
"""``lookback="auto"``: the most frames before her last one a mother's rounding is looked
for in."""


def _check_lookback(lookback):
    """``lookback`` as an int >= 1 or the string ``"auto"``."""
    if isinstance(lookback, str):
        if lookback != "auto":
            raise InputError(f"lookback must be a whole number of frames >= 1 or 'auto', "
                             f"got {lookback!r}")
        return lookback
    if isinstance(lookback, bool) or int(lookback) != lookback or int(lookback) < 1:
        raise InputError(f"lookback must be >= 1 frame or 'auto', got {lookback}")
    return int(lookback)


def _before_rounding(tid, frame, area, divides, *, shrink, max_frames):
    """Per cell-frame: the row whose class and border flag it counts with (``"auto"``).

    Rows are sorted by track and frame; ``divides`` marks each dividing mother's last row.
    A dividing mother's rows from the frame after her
    pre-rounding frame up to her last one take the class of that frame: the latest frame
    k, at most ``max_frames`` before her last frame L and not before her track's start,
    with area(k) <= ``shrink`` x area(L). A mother with no such frame (she did not grow
    before dividing) counts in her own frames. Every other row counts in itself.
    """
    src = np.arange(tid.size)
    ends = np.flatnonzero(divides)
    back = np.zeros(ends.size, np.int64)
    alive = np.ones(ends.size, bool)  # the walk is still inside the mother's track
    for s in range(1, int(max_frames) + 1):
        i = ends - s
        ok = alive & (i >= 0)
        i = np.maximum(i, 0)
        ok &= (tid[i] == tid[ends]) & (frame[i] == frame[ends] - s)
        alive = ok
        hit = ok & (back == 0) & (area[i] <= shrink * area[ends])
        back[hit] = s
    for s in range(1, int(back.max(initial=0)) + 1):
        m = back >= s  # rows ends - s + 1 .. ends count with row ends - back
        src[ends[m] - s + 1] = ends[m] - back[m]
    return src


def _cell_frames_with_fate(tracks: pd.DataFrame, lookback, *, unconfirmed=(),
                           censor: int = 0):
    """Per cell-frame: class (``lookback`` frames back), border flag, and fate at t+1.

    Returns the cell-frames whose fate at t+1 is observed: the same track continues at t+1
    (``divides`` False) or the track ends at t and its daughters start at t+1 (True).
    Mothers (track ids) in ``unconfirmed`` have no observed fate at their last frame; the
    cell-frames of the last ``censor`` frame intervals (t + 1 > last frame - censor) are
    left out for every cell. ``lookback="auto"``: see :func:`_before_rounding`.
    """
    lookback = _check_lookback(lookback)
    auto = lookback == "auto"
    cols = [C.FRAME, C.TRACK_ID, C.PARENT_TRACK_ID, C.N_NEIGHBORS, C.IS_BORDER]
    _require(tracks, cols + ([C.AREA] if auto else []), name="tracks")
    t = tracks[cols + ([C.AREA] if auto else [])].copy()
    t = t.sort_values([C.TRACK_ID, C.FRAME], kind="stable")
    if t.duplicated([C.TRACK_ID, C.FRAME]).any():
        dup = t[t.duplicated([C.TRACK_ID, C.FRAME])].iloc[0]
        raise InputError(
            f"tracks: track {int(dup[C.TRACK_ID])} appears twice in frame {int(dup[C.FRAME])}; "
            "each track has at most one cell per frame"
        )
    frame = t[C.FRAME].to_numpy()
    tid = t[C.TRACK_ID].to_numpy()
    same_next = np.zeros(len(t), bool)
    same_next[:-1] = (tid[1:] == tid[:-1]) & (frame[1:] == frame[:-1] + 1)
    # class and border flag lookback-1 frames earlier in the same track
    shift = 0 if auto else lookback - 1
    n_cls = t[C.N_NEIGHBORS].to_numpy()
    border = t[C.IS_BORDER].to_numpy().astype(bool)
    if shift:
        ok = np.zeros(len(t), bool)
        ok[shift:] = (tid[shift:] == tid[:-shift]) & (frame[shift:] == frame[:-shift] + shift)
        n_cls = np.where(ok, np.roll(n_cls, shift), -1)
        border = np.where(ok, np.roll(border, shift), True)
    else:
        ok = np.ones(len(t), bool)
    # a track divides after its last frame when daughters start right after it
    starts = t.groupby(C.TRACK_ID)[C.FRAME].min()
    parents = t.drop_duplicates(C.TRACK_ID)[[C.TRACK_ID, C.PARENT_TRACK_ID]]
    parents = parents[parents[C.PARENT_TRACK_ID] > 0]
    daughter_start = parents.assign(start=starts.loc[parents[C.TRACK_ID]].to_numpy())
    first_daughter = daughter_start.groupby(C.PARENT_TRACK_ID)["start"].min()
    last = np.ones(len(t), bool)
    last[:-1] = tid[1:] != tid[:-1]
    mother_end = pd.Series(frame, index=tid)[last]
    div_after = first_daughter.reindex(mother_end.index)
    divides_tracks = set(mother_end.index[(div_after.to_numpy() == mother_end.to_numpy() + 1)])
    divides = last & np.isin(tid, list(divides_tracks))
    if auto:
        src = _before_rounding(tid, frame, t[C.AREA].to_numpy(float), divides,
                               shrink=ROUNDING_SHRINK, max_frames=ROUNDING_MAX_FRAMES)
        n_cls, border = n_cls[src], border[src]
    observed = (same_next | divides) & ok
    if len(unconfirmed):
        observed &= ~(divides & np.isin(tid, np.asarray(list(unconfirmed), np.int64)))
    if censor and frame.size:
        observed &= frame + 1 <= frame.max() - int(censor)
    return pd.DataFrame(
        {C.FRAME: frame, C.TRACK_ID: tid, C.N_NEIGHBORS: n_cls, C.IS_BORDER: border,
         "divides": divides, "continues": same_next}
    )[observed]


def sigma_table(
    tracks: pd.DataFrame,
    divisions: pd.DataFrame | None = None,
    *,
    classes: tuple[int, int] | None = None,
    lookback: int | Literal["auto"] = 1,
    frame_interval: float | None = None,
    interior_only: bool = True,
    confidence: float = 0.95,
    censor: int | None = None,
) -> pd.DataFrame:
    """sigma_n: the fraction of n-sided cells that divide, per frame interval.

    Every tracked cell-frame whose fate in the next frame is observed is one trial: it
    either divides (its track ends and daughter tracks whose parent it is start in the next
    frame) or goes on. The class n of a trial is the cell's number of neighbours
    ``lookback`` frames before the next frame (1 = the last frame before the division).
    With ``lookback="auto"`` it is the class in that frame, except for a mother who rounded
    up before dividing: her trials from the frame after her last frame
    before the rounding began up to her last frame take the class (and border flag) of that
    frame, the latest of her frames at most :data:`ROUNDING_MAX_FRAMES` (4) before her
    last one whose area is at most :data:`ROUNDING_SHRINK` (0.6) x her area in her last
    frame (her own last frame when there is none, e.g. she did not grow). A rounded cell
    reads too many sides: the junctions between her neighbours around her become a pixel
    or two long and the segmentation loses them, so the class of her last frame biases
    lambda up. Not the default: on synthetic movies with rounding it takes lambda from the
    images from 7 to 9 of 10 seeds within 2 SE, but on 8 further seeds it gains none there
    and loses one from the true tracks and one from the labels, whose classes it moves back
    in time for the mothers only (``benchmarks/bench_sigma_coverage.py --lookback auto``;
    README, sigma_n). Cells whose track ends without daughters (leaving the field of view,
    lost) at that frame are not trials.

    Parameters
    ----------
    tracks : DataFrame
        One row per cell per frame with ``frame``, ``track_id``, ``parent_track_id`` (0 = no
        parent; daughters carry new track ids, the Cell Tracking Challenge convention),
        ``n_neighbors``, ``is_border`` (and ``area``, px, for ``lookback="auto"``).
    divisions : DataFrame, optional
        Divisions are read from the parent links. When the divisions table has a
        ``confirmed`` column (``segtopo.track``), only confirmed divisions count: the mother
        of an unconfirmed one (segmentation flicker, or no mitotic evidence) has no observed
        fate in its last frame and is no trial.
    censor : int, optional
        Frame intervals at the end of the movie left out for every cell: a division there
        cannot yet be checked against merging back, so neither it nor the cells that did
        not divide count, and the rate is not biased. Default: 1 when ``divisions`` has a
        ``confirmed`` column (the default check of ``segtopo.track`` looks 2 frames from
        the division on), else 0.
    classes : (int, int), optional
        Rows to report; by default 4..9 widened to every class observed.
    lookback : int or "auto", optional
        Frames back from the division at which the class is taken, or ``"auto"``: a
        mother's class before her rounding began (above; needs ``area``).
    frame_interval : float, optional
        Seconds per frame; adds ``rate_per_hour``, ``rate_ci_low``, ``rate_ci_high``.
    interior_only : bool
        Count only cells that are not border cells in the frame the class is taken from.
    confidence : float
        Level of the Wilson intervals.

    Returns
    -------
    DataFrame
        Columns ``n_neighbors``, ``cells`` (trials), ``divisions``, ``fraction``
        (divisions / cells), ``ci_low``, ``ci_high`` (and the per-hour rates).
    """
    unconfirmed = ()
    has_confirmed = divisions is not None and "confirmed" in divisions.columns
    if has_confirmed:
        flag = divisions["confirmed"].astype(str).str.lower().isin(["true", "1"])
        unconfirmed = divisions.loc[~flag, C.PARENT_TRACK_ID].to_numpy(np.int64)
    if censor is None:
        censor = 1 if has_confirmed else 0
    if isinstance(censor, bool) or int(censor) != censor or censor < 0:
        raise InputError(f"censor must be a whole number of frame intervals >= 0, got "
                         f"{censor!r}")
    cf = _cell_frames_with_fate(tracks, lookback, unconfirmed=unconfirmed, censor=int(censor))
    if interior_only:
        cf = cf[~cf[C.IS_BORDER]]
    cf = cf[cf[C.N_NEIGHBORS] >= 0]
    ns = _class_range(cf[C.N_NEIGHBORS].to_numpy(), classes)
    n = cf[C.N_NEIGHBORS].to_numpy().astype(np.int64)
    inside = (n >= ns[0]) & (n <= ns[-1])
    cells_n = np.bincount(n[inside] - ns[0], minlength=ns.size)
    div_n = np.bincount(n[inside] - ns[0], weights=cf["divides"].to_numpy()[inside],
                        minlength=ns.size).astype(np.int64)
    if divisions is not None and C.PARENT_TRACK_ID in divisions.columns:
        n_parent_links = int(tracks.drop_duplicates(C.TRACK_ID)[C.PARENT_TRACK_ID].gt(0).sum())
        if len(divisions) and n_parent_links == 0:
            raise InputError(
                "tracks have no parent links but divisions were given; daughters need "
                "parent_track_id set to the mother's track_id"
            )
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(cells_n > 0, div_n / np.maximum(cells_n, 1), np.nan)
    low, high = wilson_interval(div_n, cells_n, confidence=confidence)
    out = pd.DataFrame(
        {C.N_NEIGHBORS: ns, C.CELLS: cells_n.astype(np.int64), C.DIVISIONS: div_n,
         C.FRACTION: frac, C.CI_LOW: low, C.CI_HIGH: high}
    )
    if frame_interval is not None:
        per_hour = 3600.0 / float(frame_interval)
        out["rate_per_hour"] = out[C.FRACTION] * per_hour
        out["rate_ci_low"] = out[C.CI_LOW] * per_hour
        out["rate_ci_high"] = out[C.CI_HIGH] * per_hour
    return out


MIN_DIVISIONS = 15
"""Fewest divisions :func:`fit_sigma` fits lambda from (see its ``min_divisions``)."""

MIN_DIVISION_CLASSES = 3
"""Fewest polygon classes with a division :func:`fit_sigma` fits lambda from."""


def fit_sigma(sigma: pd.DataFrame, *, confidence: float = 0.95,
              min_divisions: int = MIN_DIVISIONS,
              min_classes: int = MIN_DIVISION_CLASSES) -> dict:
    """Fit sigma_n = A exp(lambda n) to division counts by maximum likelihood.

    The model is Poisson with a log link: divisions_n ~ Poisson(cells_n A exp(lambda n)),
    which is the binomial likelihood for rare events (sigma_n << 1) and stays defined
    for any counts. ``A`` has a closed form given ``lambda``; ``lambda`` is the root of the
    profile score, found by a bracketed solver.

    The fit refuses too few data: it needs ``min_divisions`` divisions spread over at least
    ``min_classes`` polygon classes. The defaults (15 in 3) were chosen by measurement
    (``benchmarks/bench_sigma_coverage.py --few``: the divisions of synthetic movies with
    a known law, lambda = 0.4, thinned at random). The 2-SE interval keeps its coverage
    even for a few divisions, but the estimate is then uninformative: with 15-20 divisions
    in >= 3 classes the median error of lambda is 0.15 and nine fits in ten are within
    0.40; with 10-14 it is 0.20 (0.48), with 4-8 0.32 (0.70), and with divisions in one or
    two classes the 2-SE coverage drops to 0.93 at 4-8 divisions. Below the minimum the
    result has ``success`` False, NaN numbers and a message saying why.

    Parameters
    ----------
    sigma : DataFrame
        From :func:`sigma_table`: ``n_neighbors``, ``cells``, ``divisions``.
    confidence : float
        Level of the intervals.
    min_divisions : int
        Fewest divisions to fit from.
    min_classes : int
        Fewest polygon classes that must hold a division (at least 2: one class has no
        slope).

    Returns
    -------
    dict
        ``lambda``, ``lambda_se`` (from the observed information), ``lambda_ci_low``,
        ``lambda_ci_high`` (profile likelihood), ``A``, ``log_A_se``, ``n_cells``,
        ``n_divisions``, ``classes_used``, ``deviance``, ``dof``, ``p_value`` (goodness of
        fit, chi-square on the deviance), ``success`` and ``message``. Where lambda cannot
        be estimated (fewer than two classes with cells, too few divisions or too few
        classes with divisions, or divisions only in the extreme class) the numbers are NaN
        and ``success`` is False, with the reason.

    Examples
    --------
    >>> import pandas as pd
    >>> one = pd.DataFrame({"n_neighbors": [5, 6, 7], "cells": [300, 500, 200],
    ...                     "divisions": [0, 1, 0]})
    >>> fit = fit_sigma(one)
    >>> fit["success"], fit["lambda"]
    (False, nan)
    >>> print(fit["message"])  # doctest: +NORMALIZE_WHITESPACE
    too few divisions to fit lambda: 1 division in 1 polygon class;
    the fit needs >= 15 divisions in >= 3 classes (min_divisions, min_classes)
    """
    from scipy import optimize, special

    _require(sigma, [C.N_NEIGHBORS, C.CELLS, C.DIVISIONS], name="sigma table")
    for name, v, least in (("min_divisions", min_divisions, 1), ("min_classes", min_classes, 2)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < least:
            raise InputError(f"{name} must be a whole number >= {least}, got {v!r}")
    t = sigma[sigma[C.CELLS] > 0]
    n = t[C.N_NEIGHBORS].to_numpy(float)
    c = t[C.CELLS].to_numpy(float)
    d = t[C.DIVISIONS].to_numpy(float)
    base = {"n_cells": int(c.sum()), "n_divisions": int(d.sum()), "classes_used": len(t),
            "classes_with_divisions": int((d > 0).sum())}
    nan = {"lambda": np.nan, "lambda_se": np.nan, "lambda_ci_low": np.nan,
           "lambda_ci_high": np.nan, "A": np.nan, "log_A_se": np.nan, "deviance": np.nan,
           "dof": max(len(t) - 2, 0), "p_value": np.nan}
    if len(t) == 0:
        return {**nan, **base, "success": False,
                "message": "no interior cell has a frame at risk of dividing: sigma_n needs "
                           "cells followed over >= 2 frame intervals (the last interval is "
                           "left out: a division into the last frame cannot be confirmed)"}
    if len(t) < 2:
        return {**nan, **base, "success": False,
                "message": "fewer than two polygon classes have cells: lambda is not defined"}
    if d.sum() == 0:
        return {**nan, **base, "success": False,
                "message": "no divisions observed: lambda cannot be estimated"}
    n_div, n_cls = int(d.sum()), int((d > 0).sum())
    if n_div < min_divisions or n_cls < min_classes:
        return {**nan, **base, "success": False,
                "message": f"too few divisions to fit lambda: {n_div} division"
                           f"{'s' if n_div != 1 else ''} in {n_cls} polygon class"
                           f"{'es' if n_cls != 1 else ''}; the fit needs >= {min_divisions} "
                           f"divisions in >= {min_classes} classes (min_divisions, min_classes)"}
    n0 = np.sum(c * n) / c.sum()  # centre n for numerical conditioning
    x = n - n0

    def profile_score(lam):
        w = c * np.exp(lam * x - np.max(lam * x))
        return np.sum(d * x) - d.sum() * np.sum(w * x) / np.sum(w)

    def profile_loglik(lam):
        eta = lam * x
        m = np.max(eta)
        log_sum = m + np.log(np.sum(c * np.exp(eta - m)))
        log_a = np.log(d.sum()) - log_sum
        mu = c * np.exp(log_a + eta)
        with np.errstate(divide="ignore", invalid="ignore"):
            ll = np.sum(np.where(d > 0, d * np.log(mu), 0.0) - mu)
        return ll, log_a

    lo_s, hi_s = profile_score(-50.0), profile_score(50.0)
    if not (lo_s > 0 > hi_s):
        return {**nan, **base, "success": False,
                "message": "divisions only at one end of the class range: lambda diverges "
                           "(the likelihood has no maximum); observe more classes"}
    lam = optimize.brentq(profile_score, -50.0, 50.0, xtol=1e-13, rtol=1e-13)
    ll_max, log_a = profile_loglik(lam)
    mu = c * np.exp(log_a + lam * x)
    # observed information of (log A, lambda) at the maximum (Poisson, log link)
    info = np.array([[mu.sum(), np.sum(mu * x)], [np.sum(mu * x), np.sum(mu * x * x)]])
    cov = np.linalg.inv(info)
    lam_se = float(np.sqrt(cov[1, 1]))
    cut = special.gammaincinv(0.5, confidence)  # half the chi-square(1) quantile

    def drop(lv):
        return ll_max - profile_loglik(lv)[0] - cut

    def bound(direction):
        step = max(lam_se, 1e-3)
        edge = lam + direction * step
        for _ in range(200):
            if drop(edge) > 0:
                return optimize.brentq(drop, lam, edge) if direction > 0 else optimize.brentq(
                    drop, edge, lam)
            step *= 2
            edge = lam + direction * step
            if abs(edge) > 100:
                return direction * np.inf
        return direction * np.inf

    with np.errstate(divide="ignore", invalid="ignore"):
        dev_terms = np.where(d > 0, d * np.log(d / mu), 0.0) - (d - mu)
    deviance = float(2 * np.sum(dev_terms))
    dof = len(t) - 2
    return {
        "lambda": float(lam),
        "lambda_se": lam_se,
        "lambda_ci_low": float(bound(-1)),
        "lambda_ci_high": float(bound(+1)),
        "A": float(np.exp(log_a - lam * n0)),
        "log_A_se": float(np.sqrt(max(cov[0, 0] + n0**2 * cov[1, 1] - 2 * n0 * cov[0, 1], 0))),
        "deviance": deviance,
        "dof": dof,
        "p_value": float(special.chdtrc(dof, deviance)) if dof > 0 else np.nan,
        **base,
        "success": True,
        "message": "maximum-likelihood fit converged",
    }


def a_n_table(
    tracks: pd.DataFrame,
    t1: pd.DataFrame,
    *,
    classes: tuple[int, int] | None = None,
    interior_only: bool = True,
    confidence: float = 0.95,
) -> pd.DataFrame:
    """a_n^+ and a_n^-: edges gained and lost by T1 transitions per n-sided cell and interval.

    Trials are the cell-frames (t) of tracks that continue, undivided, into t+1; a T1 event
    seen first at frame t+1 that involves the cell counts as a gain or a loss of the
    cell-frame at t, whose class is its number of neighbours at t.

    Parameters
    ----------
    tracks : DataFrame
        As for :func:`sigma_table`.
    t1 : DataFrame
        One row per neighbour change: ``frame`` (first frame of the new state), ``track_a``,
        ``track_b``, ``kind`` (``"gained"`` or ``"lost"``).
    classes, interior_only, confidence
        As for :func:`sigma_table`.

    Returns
    -------
    DataFrame
        Columns ``n_neighbors``, ``cells``, ``gains``, ``losses``, ``a_plus``, ``a_minus``
        (events per cell per frame interval) and their exact Poisson intervals
        ``a_plus_ci_low``, ``a_plus_ci_high``, ``a_minus_ci_low``, ``a_minus_ci_high``.
    """
    _require(t1, [C.FRAME, "track_a", "track_b", "kind"], name="t1")
    bad = set(t1["kind"].unique()) - {"gained", "lost"}
    if bad:
        raise InputError(f"t1: kind must be 'gained' or 'lost', found {sorted(bad)}")
    cf = _cell_frames_with_fate(tracks, 1)
    cf = cf[cf["continues"]]
    if interior_only:
        cf = cf[~cf[C.IS_BORDER]]
    ev = pd.concat(
        [t1[[C.FRAME, "track_a", "kind"]].rename(columns={"track_a": C.TRACK_ID}),
         t1[[C.FRAME, "track_b", "kind"]].rename(columns={"track_b": C.TRACK_ID})],
        ignore_index=True,
    )
    ev = ev.assign(**{C.FRAME: ev[C.FRAME] - 1})
    counts = ev.groupby([C.FRAME, C.TRACK_ID, "kind"]).size().unstack("kind", fill_value=0)
    counts = counts.reindex(columns=["gained", "lost"], fill_value=0)
    cf = cf.merge(counts.reset_index(), on=[C.FRAME, C.TRACK_ID], how="left").fillna(
        {"gained": 0, "lost": 0})
    ns = _class_range(cf[C.N_NEIGHBORS].to_numpy(), classes)
    n = cf[C.N_NEIGHBORS].to_numpy().astype(np.int64)
    inside = (n >= ns[0]) & (n <= ns[-1])
    idx = n[inside] - ns[0]
    cells_n = np.bincount(idx, minlength=ns.size).astype(np.int64)
    gains = np.bincount(idx, weights=cf["gained"].to_numpy(float)[inside], minlength=ns.size)
    losses = np.bincount(idx, weights=cf["lost"].to_numpy(float)[inside], minlength=ns.size)
    with np.errstate(invalid="ignore", divide="ignore"):
        a_plus = np.where(cells_n > 0, gains / np.maximum(cells_n, 1), np.nan)
        a_minus = np.where(cells_n > 0, losses / np.maximum(cells_n, 1), np.nan)
    pl, ph = poisson_interval(gains, cells_n, confidence=confidence)
    ml, mh = poisson_interval(losses, cells_n, confidence=confidence)
    return pd.DataFrame(
        {C.N_NEIGHBORS: ns, C.CELLS: cells_n, C.GAINS: gains.astype(np.int64),
         C.LOSSES: losses.astype(np.int64), C.A_PLUS: a_plus, C.A_MINUS: a_minus,
         "a_plus_ci_low": pl, "a_plus_ci_high": ph, "a_minus_ci_low": ml, "a_minus_ci_high": mh}
    )
