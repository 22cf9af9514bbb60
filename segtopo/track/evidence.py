"""Evidence for divisions: whether a split the tracker saw is a mitosis or a flicker.

Imports: the ground floor (``segtopo._columns``, ``segtopo._validate``); never
``pipeline``, ``cli`` or ``report``.

:func:`division_evidence` takes the tables of a tracked movie and adds, per division, what
the movie shows of it:

* ``enlargement``: the mother's largest area in the last two frames before the division over
  the median area of the interior cells of that frame. A mitotic cell rounds up and grows
  (on the embryo epidermis to 1,100-2,000 px against about 400 for an ordinary cell, on the
  wing disc to about 6 x the median); two ordinary neighbours merged by the segmentation
  for a frame are about 2 x, a piece cut off a cell about 1 x.
* ``merged_back``: within ``persistence`` frames of the division one daughter vanishes and
  the other takes (>= 75 % of) the area both had, having grown by at least half of the
  vanished one: the split was a membrane seen for a frame, not a division.
* ``confidence`` (0..1): the two above and whether the new junction between the daughters
  lengthens in the next frame, as it does after a cytokinesis (weights 2 : 2 : 1),
  halved when the daughters merge back.
* ``confirmed``: the division counts (sigma_n, the CTC lineage): not merged back, and with
  ``evidence="mitotic"`` (the default) an enlarged mother (``enlargement >=
  min_enlargement``) that did not double in her last frame (a track that doubles at
  once took a neighbour in: two cells merged); with ``evidence="persistence"`` both
  daughters seen in the ``persistence`` frames from the division on (as far as the movie
  goes; a daughter that divides in turn, leaves the view at the image edge, or is lost
  into a neighbour other than her sister that grew by half her area (the segmentation
  merged them; needs ``pairs``) counts as seen) and a mother not shaped like two merged
  cells (circularity < 0.65 and grown >= 1.3 x in her last frame) instead, for movies
  whose cells do not round up (such as the synthetic ones). With ``evidence="auto"`` (the
  default) the movie decides: mitotic evidence when at least one interior mother of the
  movie is enlarged (the images show rounding), persistence when none is (a movie whose
  cells never round up would otherwise confirm no division at all).

Near the end of the movie the check for merging back sees fewer frames; the sigma_n table
leaves those frame intervals out for every cell (``stats.sigma_table``, ``censor``), so
the divisions that cannot be checked neither count nor bias the rate.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._validate import InputError

EVIDENCE_COLUMNS = ("enlargement", "merged_back", "confidence", "confirmed")
"""Columns :func:`division_evidence` adds to the divisions table."""

EVIDENCE_KINDS = ("auto", "mitotic", "persistence")

MERGE_BACK_SHARE = 0.75  # a lone daughter holding this share of both daughters' area
GROW_SHARE = 0.5  # ... and grown by at least this share of the daughter that vanished
TWO_CELLS = (0.65, 1.3)  # a mother this little round, grown this much in her last frame
MERGED_IN = 2.0  # a mother whose track grew this much in its last frame took a neighbour in


def _check(*, persistence, min_enlargement, evidence):
    if evidence not in EVIDENCE_KINDS:
        raise InputError(f"unknown division evidence {evidence!r}; valid values are: "
                         + ", ".join(repr(k) for k in EVIDENCE_KINDS))
    if isinstance(persistence, bool) or not isinstance(persistence, (int, np.integer)) \
            or persistence < 1:
        raise InputError(f"division persistence must be a whole number of frames >= 1, got "
                         f"{persistence!r}")
    if not (np.isfinite(min_enlargement) and min_enlargement >= 1):
        raise InputError(f"min_enlargement must be a number >= 1 (mother area over the "
                         f"median cell), got {min_enlargement!r}")


def division_evidence(tracks: pd.DataFrame, divisions: pd.DataFrame,
                      pairs: pd.DataFrame | None = None, *, persistence: int = 2,
                      min_enlargement: float = 2.5, evidence: str = "auto",
                      n_frames: int | None = None) -> pd.DataFrame:
    """Return ``divisions`` with ``enlargement``, ``merged_back``, ``confidence``, ``confirmed``.

    Parameters
    ----------
    tracks : DataFrame
        ``frame``, ``track_id``, ``area``, ``is_border`` per cell and frame.
    divisions : DataFrame
        ``frame`` (first frame of the daughters), ``parent_track_id``, ``daughter_a``,
        ``daughter_b``.
    pairs : DataFrame, optional
        Neighbour pairs in track ids (``frame``, ``track_a``, ``track_b``, ``contact``);
        without them the junction term of the confidence is 0.5.
    persistence : int
        Frames from the division on (its first frame included) in which the daughters
        must not merge back (and, with ``evidence="persistence"``, must both be seen).
    min_enlargement : float
        Smallest mother area, over the median interior cell, of a mitotic mother.
    evidence : {"auto", "mitotic", "persistence"}
        What confirms a division besides not merging back (see the module docstring);
        ``"auto"``: ``"mitotic"`` when some interior mother is enlarged, else
        ``"persistence"``. The kind used is in ``result.attrs["evidence"]``.
    n_frames : int, optional
        Frames in the movie (default: the last frame of ``tracks`` + 1).

    Returns
    -------
    DataFrame
        A copy of ``divisions`` with the four columns added.
    """
    _check(persistence=persistence, min_enlargement=min_enlargement, evidence=evidence)
    out = divisions.copy()
    if len(out) == 0:
        return out.assign(enlargement=pd.Series(dtype=float),
                          merged_back=pd.Series(dtype=bool),
                          confidence=pd.Series(dtype=float), confirmed=pd.Series(dtype=bool))
    last = int(tracks[C.FRAME].max()) if n_frames is None else int(n_frames) - 1
    median = tracks[~tracks[C.IS_BORDER].astype(bool)].groupby(C.FRAME)[C.AREA].median()

    area = _by_cell(tracks, C.AREA)

    def lookup(tid, frame):
        return _at(area, tid, frame)

    f = out[C.FRAME].to_numpy(np.int64)
    mother = out[C.PARENT_TRACK_ID].to_numpy(np.int64)
    da = out["daughter_a"].to_numpy(np.int64)
    db = out["daughter_b"].to_numpy(np.int64)
    m1, m2 = lookup(mother, f - 1), lookup(mother, f - 2)
    med = median.reindex(f - 1).to_numpy(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        enlargement = np.fmax(m1, m2) / med
    a0, b0 = np.nan_to_num(lookup(da, f)), np.nan_to_num(lookup(db, f))
    both0 = a0 + b0
    # a daughter that divides in turn, or leaves the view (ends at the image edge), is not
    # lost: it counts as seen after its last frame
    ends = tracks.sort_values(C.FRAME, kind="stable").groupby(C.TRACK_ID).tail(1)
    parents = set(tracks.loc[tracks[C.PARENT_TRACK_ID] > 0, C.PARENT_TRACK_ID].tolist()) \
        if C.PARENT_TRACK_ID in tracks.columns else set()
    gone_ok = ends[ends[C.IS_BORDER].astype(bool) | ends[C.TRACK_ID].isin(parents)]
    gone_ok = gone_ok.set_index(C.TRACK_ID)[C.FRAME]
    end_a = gone_ok.reindex(da).to_numpy(float)
    end_b = gone_ok.reindex(db).to_numpy(float)
    merged = np.zeros(len(out), bool)
    seen = np.ones(len(out), np.int64)  # frames both daughters are seen, from f on
    counting = np.ones(len(out), bool)
    for k in range(1, int(persistence)):
        a, b = np.nan_to_num(lookup(da, f + k)), np.nan_to_num(lookup(db, f + k))
        inside = f + k <= last
        lone = (a > 0) != (b > 0)
        # the lone daughter took the other's area: it holds most of both, and grew by at
        # least half of the one that vanished (a daughter that only leaves the view, or whose
        # track is lost while its sister rounds up for her own division, did not merge)
        grew = np.where(a > 0, a - a0, b - b0) >= GROW_SHARE * np.where(a > 0, b0, a0)
        merged |= inside & lone & (np.maximum(a, b) >= MERGE_BACK_SHARE * both0) & grew
        there_a = (a > 0) | (end_a < f + k)
        there_b = (b > 0) | (end_b < f + k)
        if pairs is not None and len(pairs):
            # a daughter lost into a neighbour other than her sister (the segmentation
            # merged them) was not a flicker of the mother: she counts as seen
            prev_a = np.nan_to_num(lookup(da, f + k - 1)) if k > 1 else a0
            prev_b = np.nan_to_num(lookup(db, f + k - 1)) if k > 1 else b0
            lost_a = inside & ~there_a & (prev_a > 0) & (b > 0)
            lost_b = inside & ~there_b & (prev_b > 0) & (a > 0)
            there_a |= _absorbed(pairs, area, da, db, f + k - 1, prev_a, lost_a)
            there_b |= _absorbed(pairs, area, db, da, f + k - 1, prev_b, lost_b)
        counting &= inside & there_a & there_b
        seen += counting
    window = np.minimum(int(persistence), last - f + 1)  # frames the movie has to show
    # the new junction: contact between the daughters at f and f + 1
    junction = np.full(len(out), 0.5)
    if pairs is not None and len(pairs):
        pk = pairs.set_index([C.FRAME, "track_a", "track_b"])[C.CONTACT]
        pk = pk[~pk.index.duplicated()]
        lo, hi = np.minimum(da, db), np.maximum(da, db)

        def contact(frame):
            idx = pd.MultiIndex.from_arrays([frame, lo, hi])
            return pk.reindex(idx).to_numpy(float)

        c0, c1 = contact(f), contact(f + 1)
        known = np.isfinite(c0) & np.isfinite(c1) & (c0 > 0)
        junction[known] = np.clip(c1[known] / c0[known], 0.0, 1.0)
        junction[np.isfinite(c0) & ~np.isfinite(c1) & (f + 1 <= last)] = 0.0
    s_enl = np.clip((np.nan_to_num(enlargement, nan=1.0) - 1) / (min_enlargement - 1 or 1), 0, 1)
    s_keep = np.where(merged, 0.0, seen / np.maximum(window, 1))
    confidence = (2 * s_enl + 2 * np.clip(s_keep, 0, 1) + junction) / 5
    confidence = np.where(merged, 0.5 * confidence, confidence)  # merging back speaks loudest
    enlarged = np.nan_to_num(enlargement) >= min_enlargement
    if evidence == "auto":
        border = _at(_by_cell(tracks, C.IS_BORDER), mother, f - 1)
        interior = np.nan_to_num(border, nan=1.0) == 0  # unknown counts as border
        evidence = "mitotic" if (enlarged & interior).any() else "persistence"
    if evidence == "mitotic":
        # a mother whose track at least doubled in its last frame took a neighbour in: two
        # cells merged by the segmentation, not a cell rounding up (which grows over frames)
        with np.errstate(invalid="ignore", divide="ignore"):
            merged_in = np.nan_to_num(m1 / m2, nan=0.0) >= MERGED_IN
        confirmed = ~merged & enlarged & ~merged_in
    else:
        confirmed = ~merged & (seen >= window) & ~_two_cells(tracks, mother, f, m1, m2)
    out = out.assign(enlargement=enlargement, merged_back=merged,
                     confidence=np.round(confidence, 4), confirmed=confirmed)
    out.attrs["evidence"] = evidence
    return out


def _two_cells(tracks, mother, f, m1, m2) -> np.ndarray:
    """Mothers that look like two cells merged: not round, and grown in their last frame.

    Circularity ``4 pi A / P^2`` of the mother in frame f - 1 below ``TWO_CELLS[0]`` (two
    cells side by side are about 0.6-0.7, a single cell 0.8-0.9) and her area grown >=
    ``TWO_CELLS[1]`` x since f - 2 (a neighbour taken in); a cell rounding up for its
    division is round. Needs the ``perimeter`` column (else no mother is judged so).
    """
    if C.PERIMETER not in tracks.columns:
        return np.zeros(len(f), bool)
    perimeter = _at(_by_cell(tracks, C.PERIMETER), mother, f - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        circ = 4 * np.pi * m1 / perimeter**2
        grown = m1 / m2
    return (np.nan_to_num(circ, nan=1.0) < TWO_CELLS[0]) & (np.nan_to_num(grown, nan=0.0)
                                                            >= TWO_CELLS[1])


def _absorbed(pairs, area, tid, sister, frame, size, which) -> np.ndarray:
    """Daughters ``tid`` (where ``which``) whose area a neighbour took in the next frame.

    A neighbour of the daughter in ``frame`` (from ``pairs``), other than her ``sister``,
    grew by at least ``GROW_SHARE`` of her area (``size``) from ``frame`` to ``frame + 1``.
    """
    out = np.zeros(len(tid), bool)
    idx = np.flatnonzero(which)
    if not idx.size:
        return out
    q = pd.DataFrame({"i": idx, C.FRAME: np.asarray(frame)[idx], "t": tid[idx],
                      "sister": sister[idx]})
    nb = pd.concat([pairs[[C.FRAME, "track_a", "track_b"]].set_axis([C.FRAME, "t", "u"], axis=1),
                    pairs[[C.FRAME, "track_b", "track_a"]].set_axis([C.FRAME, "t", "u"], axis=1)])
    m = q.merge(nb, on=[C.FRAME, "t"])
    m = m[m["u"] != m["sister"]]
    if not len(m):
        return out
    u, fr = m["u"].to_numpy(np.int64), m[C.FRAME].to_numpy(np.int64)
    grew = np.nan_to_num(_at(area, u, fr + 1)) - np.nan_to_num(_at(area, u, fr))
    i = m["i"].to_numpy()
    ok = (grew >= GROW_SHARE * np.asarray(size)[i]) & np.isfinite(_at(area, u, fr + 1))
    out[i[ok]] = True
    return out


def _by_cell(tracks: pd.DataFrame, column: str) -> pd.Series:
    """``column`` as float, indexed by (track id, frame), for :func:`_at`."""
    values = tracks.set_index([C.TRACK_ID, C.FRAME])[column]
    return values[~values.index.duplicated()].astype(float)


def _at(values: pd.Series, tid, frame) -> np.ndarray:
    """The values of each (track id, frame); NaN where the track has no cell then."""
    idx = pd.MultiIndex.from_arrays([np.asarray(tid, np.int64), np.asarray(frame, np.int64)])
    return values.reindex(idx).to_numpy(float)
