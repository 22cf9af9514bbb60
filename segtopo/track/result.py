"""What :func:`segtopo.track.track` returns: the columns of its tables and the result tuple.

Imports: the ground floor (``segtopo._columns``) only; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

from typing import NamedTuple

import pandas as pd

from segtopo import _columns as C

TRACK_COLUMNS = (
    C.FRAME, C.LABEL, C.TRACK_ID, C.PARENT_TRACK_ID, C.Y, C.X, C.AREA, C.PERIMETER,
    C.N_NEIGHBORS, C.IS_BORDER, "ctc_label",
)
"""Columns of the ``tracks`` table (physical-unit columns follow when a pixel size is given)."""

DIVISION_COLUMNS = (
    C.FRAME, C.PARENT_TRACK_ID, "daughter_a", "daughter_b", "mother_n_neighbors",
    "mother_frame", C.Y, C.X, "mother_area", "mother_is_border", "coverage",
    "enlargement", "merged_back", "confidence", "confirmed",
)
"""Columns of the ``divisions`` table."""

T1_COLUMNS = (C.FRAME, "track_a", "track_b", "kind")
"""Columns of the ``t1`` table."""

PAIR_TRACK_COLUMNS = (C.FRAME, "track_a", "track_b", C.CONTACT)


class TrackingResult(NamedTuple):
    """What :func:`track` returns: plain DataFrames.

    Attributes
    ----------
    tracks : DataFrame
        One row per cell per frame: ``frame``, ``label`` (value in the input frame),
        ``track_id`` (>= 1), ``parent_track_id`` (0 = none; the mother's track id for both
        daughters of a division), ``y``, ``x``, ``area``, ``perimeter``, ``n_neighbors``,
        ``is_border`` (as :func:`segtopo.topology.cell_table`) and ``ctc_label`` (the label
        of the cell in the CTC export: the track id, except after a closed gap, where CTC
        needs a new label whose parent is the segment before the gap).
    divisions : DataFrame
        One row per division: ``frame`` (first frame of the daughters),
        ``parent_track_id``, ``daughter_a`` < ``daughter_b`` (track ids),
        ``mother_n_neighbors`` (class in the last frame before the division),
        ``mother_frame``, ``y``, ``x`` (mother's centroid there), ``mother_area``,
        ``mother_is_border``, ``coverage`` (fraction of the mother covered by the daughters),
        and the evidence (:mod:`segtopo.track.evidence`): ``enlargement`` (the mother's
        area before the division over the median interior cell), ``merged_back`` (the
        daughters merge back within ``division_persistence`` frames), ``confidence`` (0..1)
        and ``confirmed`` (the division counts in sigma_n and the CTC lineage).
    t1 : DataFrame
        One row per neighbour change between non-dividing tracked cells: ``frame`` (first
        frame of the new state), ``track_a`` < ``track_b``, ``kind`` (``"gained"`` or
        ``"lost"``).
    pairs : DataFrame
        Neighbour pairs of every frame in track ids: ``frame``, ``track_a`` < ``track_b``,
        ``contact`` (pixel contacts).
    drift : DataFrame
        ``frame`` (t+1), ``dy``, ``dx``: estimated shift of the tissue from t to t+1 at
        the image centre (pixels, array order; from the affine fit when there was one, else
        from phase correlation), ``links``, ``new``, ``ended``, ``gaps_closed``,
        ``divisions``: counts per frame interval.
    vertices : DataFrame or None
        Pairs that meet at a four-cell vertex without contact, per frame, in track ids
        (``frame``, ``track_a`` < ``track_b``; :func:`segtopo.topology.vertex_pairs`):
        undecided states for :func:`segtopo.track.find_t1`.
    """

    tracks: pd.DataFrame
    divisions: pd.DataFrame
    t1: pd.DataFrame
    pairs: pd.DataFrame
    drift: pd.DataFrame
    vertices: pd.DataFrame | None = None
