"""Places of a time-lapse worth a second look (pure pandas; no napari, no Qt).

A reviewer does not read 2,000 cells frame by frame: like EpiCure's list of
suspects, :func:`find_suspects` ranks the few places where the segmentation or the
tracking is most likely wrong, and the dock widget steps through them.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from segtopo import _columns as C

SUSPECT_COLUMNS = ("kind", "frame", "y", "x", "track_id", "label", "score", "reason")
"""Columns of the suspects table (``score``: higher = more suspicious, within a kind)."""

KINDS = ("division", "vanishing daughter", "ambiguous class", "area outlier", "track gap")
"""Kinds of suspect, in the order they are listed."""


def _empty() -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype="float64" if c in ("y", "x", "score") else
                                      "object" if c in ("kind", "reason") else "int64")
                         for c in SUSPECT_COLUMNS})


def _as_bool(values) -> np.ndarray:
    """``confirmed`` / ``ambiguous_vertex`` columns as booleans (bools, 0/1, counts, text)."""
    s = pd.Series(values)
    if s.dtype == object:
        return s.astype(str).str.strip().str.lower().isin(("true", "1", "yes")).to_numpy()
    return s.fillna(0).to_numpy().astype(float) > 0


def division_suspects(divisions: pd.DataFrame, *, min_confidence: float = 0.5) -> pd.DataFrame:
    """Divisions to check: unconfirmed ones of low confidence.

    With a ``confidence`` column, the divisions below ``min_confidence`` that are not
    ``confirmed``; without one, every division not ``confirmed`` (a division detected
    from labels alone is worth a look), those of border mothers first.
    """
    if divisions is None or len(divisions) == 0:
        return _empty()
    d = divisions
    keep = np.ones(len(d), bool)
    if "confirmed" in d:
        keep &= ~_as_bool(d["confirmed"])
    if "confidence" in d:
        conf = pd.to_numeric(d["confidence"], errors="coerce").to_numpy(float)
        keep &= ~(conf >= min_confidence)  # NaN confidence stays a suspect
        score = 1.0 - np.nan_to_num(conf, nan=0.0)
        why = [f"division of track {p} (confidence {c:.2f})"
               for p, c in zip(d["parent_track_id"], conf, strict=True)]
    else:
        border = (_as_bool(d["mother_is_border"]) if "mother_is_border" in d
                  else np.zeros(len(d), bool))
        score = border.astype(float)
        why = [f"division of track {p}" + (" (mother cut by the image edge)" if b else "")
               for p, b in zip(d["parent_track_id"], border, strict=True)]
    out = pd.DataFrame({"kind": "division", "frame": d[C.FRAME].astype(int), "y": d[C.Y],
                        "x": d[C.X], "track_id": d["parent_track_id"].astype(int), "label": 0,
                        "score": score, "reason": why})
    return out[keep]


def _track_spans(tracks: pd.DataFrame) -> pd.DataFrame:
    g = tracks.sort_values(C.FRAME).groupby(C.TRACK_ID, sort=True)
    spans = g.agg(first=(C.FRAME, "min"), last=(C.FRAME, "max"), n=(C.FRAME, "size"),
                  parent=(C.PARENT_TRACK_ID, "first"))
    ends = g.tail(1).set_index(C.TRACK_ID)
    starts = g.head(1).set_index(C.TRACK_ID)
    for col in (C.Y, C.X, C.LABEL, C.IS_BORDER):
        spans["end_" + col] = ends[col]
        spans["start_" + col] = starts[col]
    return spans


def track_suspects(tracks: pd.DataFrame, *, min_daughter_frames: int = 2) -> pd.DataFrame:
    """Daughters that vanish and tracks broken inside the tissue.

    - *vanishing daughter*: a daughter track seen for fewer than ``min_daughter_frames``
      frames that ends before the last frame without dividing (a false division, or a
      daughter lost by the segmentation);
    - *track gap*: a track of an interior cell that skips frames, ends before the last
      frame without dividing, or starts after the first frame without a parent: the
      cell was lost or found again by the linking (or the segmentation dropped it).
    """
    if tracks is None or len(tracks) == 0:
        return _empty()
    t_first, t_last = int(tracks[C.FRAME].min()), int(tracks[C.FRAME].max())
    spans = _track_spans(tracks)
    parents = set(tracks.loc[tracks[C.PARENT_TRACK_ID] > 0, C.PARENT_TRACK_ID].unique())
    divides = spans.index.isin(list(parents))
    ends_early = (spans["last"] < t_last) & ~divides
    rows = []

    def add(mask, kind, when, score, why):
        sel = spans[mask]
        pre = "end_" if when == "last" else "start_"
        rows.append(pd.DataFrame({
            "kind": kind, "frame": sel[when].astype(int), "y": sel[pre + C.Y],
            "x": sel[pre + C.X], "track_id": sel.index.astype(int),
            "label": sel[pre + C.LABEL].astype(int), "score": score(sel),
            "reason": [why(i, r) for i, r in sel.iterrows()]}))

    vanish = (spans["parent"] > 0) & (spans["n"] < min_daughter_frames) & ends_early
    add(vanish, "vanishing daughter", "last", lambda s: 1.0 / s["n"],
        lambda i, r: f"daughter track {i} of {int(r['parent'])} lasts {int(r['n'])} frame(s)")
    interior_end = ends_early & ~spans["end_" + C.IS_BORDER].astype(bool) & ~vanish
    add(interior_end, "track gap", "last", lambda s: 1.0 + 0 * s["n"],
        lambda i, r: f"track {i} ends at frame {int(r['last'])} inside the tissue")
    interior_start = ((spans["first"] > t_first) & (spans["parent"] == 0)
                      & ~spans["start_" + C.IS_BORDER].astype(bool))
    add(interior_start, "track gap", "first", lambda s: 1.0 + 0 * s["n"],
        lambda i, r: f"track {i} starts at frame {int(r['first'])} inside the tissue, "
                     "no parent")
    holes = spans["n"] < spans["last"] - spans["first"] + 1
    if holes.any():
        fr = tracks[tracks[C.TRACK_ID].isin(spans.index[holes])].sort_values(C.FRAME)
        step = fr.groupby(C.TRACK_ID)[C.FRAME].diff()
        gap = fr[step > 1]
        rows.append(pd.DataFrame({
            "kind": "track gap", "frame": gap[C.FRAME].astype(int), "y": gap[C.Y],
            "x": gap[C.X], "track_id": gap[C.TRACK_ID].astype(int),
            "label": gap[C.LABEL].astype(int), "score": step[step > 1].to_numpy(float),
            "reason": [f"track {i} missing for {int(s) - 1} frame(s) before frame {f}"
                       for i, s, f in zip(gap[C.TRACK_ID], step[step > 1], gap[C.FRAME],
                                          strict=True)]}))
    rows = [r for r in rows if len(r)]
    return pd.concat(rows, ignore_index=True) if rows else _empty()


def cell_suspects(cells: pd.DataFrame, *, max_log_z: float = 3.5) -> pd.DataFrame:
    """Interior cells of an ambiguous class, and interior cells of outlying area.

    - *ambiguous class*: ``ambiguous_vertex`` is true (or a count > 0), when the cell
      table has that column (cells whose class hangs on a near-four-fold vertex);
    - *area outlier*: per frame, a robust z-score of log(area) (median, 1.4826 MAD)
      beyond ``max_log_z``: a merge (too large) or a fragment (too small).
    """
    if cells is None or len(cells) == 0:
        return _empty()
    inner = cells[~_as_bool(cells[C.IS_BORDER])]
    if C.FRAME not in inner:
        inner = inner.assign(**{C.FRAME: 0})
    rows = []
    if "ambiguous_vertex" in inner:
        amb = inner[_as_bool(inner["ambiguous_vertex"])]
        rows.append(pd.DataFrame({
            "kind": "ambiguous class", "frame": amb[C.FRAME].astype(int), "y": amb[C.Y],
            "x": amb[C.X], "track_id": 0, "label": amb[C.LABEL].astype(int), "score": 1.0,
            "reason": [f"cell {lab}: {n} sides, hangs on a four-cell vertex"
                       for lab, n in zip(amb[C.LABEL], amb[C.N_NEIGHBORS], strict=True)]}))
    la = np.log(inner[C.AREA].clip(lower=1).astype(float))
    med = la.groupby(inner[C.FRAME]).transform("median")
    mad = (la - med).abs().groupby(inner[C.FRAME]).transform("median") * 1.4826
    z = (la - med) / mad.where(mad > 0, np.inf)
    out = inner[z.abs() > max_log_z]
    zo = z[z.abs() > max_log_z]
    rows.append(pd.DataFrame({
        "kind": "area outlier", "frame": out[C.FRAME].astype(int), "y": out[C.Y],
        "x": out[C.X], "track_id": 0, "label": out[C.LABEL].astype(int),
        "score": zo.abs().to_numpy(float),
        "reason": [f"cell {lab}: area {a} px, {'large' if s > 0 else 'small'} "
                   f"(robust z {s:+.1f})"
                   for lab, a, s in zip(out[C.LABEL], out[C.AREA], zo, strict=True)]}))
    rows = [r for r in rows if len(r)]
    return pd.concat(rows, ignore_index=True) if rows else _empty()


def find_suspects(*, cells=None, tracks=None, divisions=None) -> pd.DataFrame:
    """Every suspect of a stack, ordered by frame, then kind, then score (highest first).

    Parameters
    ----------
    cells, tracks, divisions : DataFrame, optional
        The stack's ``cells.csv``, ``tracks.csv`` and ``divisions.csv`` (any may be
        missing; optional columns ``confidence``, ``confirmed`` and
        ``ambiguous_vertex`` are used when present).

    Returns
    -------
    DataFrame
        Columns ``kind`` (one of :data:`KINDS`), ``frame``, ``y``, ``x`` (pixels),
        ``track_id`` (0 = none), ``label`` (in that frame; 0 = none), ``score``,
        ``reason`` (one line for a person).

    Examples
    --------
    >>> import pandas as pd
    >>> cells = pd.DataFrame({"frame": 0, "label": [1, 2, 3, 4, 5, 6, 7],
    ...                       "y": 5.0, "x": 5.0, "area": [100, 98, 103, 99, 101, 97, 900],
    ...                       "n_neighbors": 6, "is_border": False})
    >>> find_suspects(cells=cells)[["kind", "label"]].to_dict("records")
    [{'kind': 'area outlier', 'label': 7}]
    """
    parts = [division_suspects(divisions), track_suspects(tracks), cell_suspects(cells)]
    parts = [p for p in parts if len(p)]
    if not parts:
        return _empty()
    out = pd.concat(parts, ignore_index=True)
    order = {k: i for i, k in enumerate(KINDS)}
    out = out.assign(_k=out["kind"].map(order)).sort_values(
        [C.FRAME, "_k", "score"], ascending=[True, True, False], kind="stable")
    return out.drop(columns="_k").reset_index(drop=True)[list(SUSPECT_COLUMNS)]
