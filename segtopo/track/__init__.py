"""Cell tracking in segmented time-lapses: linking, divisions, T1 transitions.

Linking
-------
Cells of consecutive frames are linked by their overlap. The global shift of the tissue
between two frames is estimated first by phase correlation of the two frames' membrane
maps (:func:`estimate_drift`, OpenCV's ``phaseCorrelate``), and the earlier frame is
shifted by it before overlaps are counted. Each pair of overlapping cells gets the score
IoU = |a & b| / |a | b| and one global optimal assignment maximises the summed IoU of the
links (pairs below ``min_iou`` are never linked), solved as a sparse linear assignment
problem with "no link" alternatives (``scipy.sparse.csgraph.min_weight_full_bipartite_matching``,
the LAPJVsp algorithm; the same construction as laptrack's, which is not needed here:
laptrack's overlap tracker links by IoU frame by frame but offers neither drift
compensation nor our division rule). Cells that find no partner start or end a track (cells
entering or leaving the field of view, or appearing / vanishing through segmentation).

Gap closing: a track that ended at t-1 is continued by a cell at t+1 that no other track
took, when the two overlap with IoU >= ``min_iou`` (after the drift of both intervals).
The track keeps its ``track_id`` across the gap.

Divisions
---------
A division is one cell at t whose area is taken over at t+1 by two cells that are
neighbours at t+1, each lying mostly (>= ``daughter_inside``) inside the mother, each
holding at least ``min_daughter_fraction`` of the mother's area, and together covering at
least ``division_coverage`` of it. Daughters wholly in view must be of comparable size:
the smaller holds at least ``daughter_balance`` (0.4) of the larger's area (epithelial
divisions are close to symmetric; measured on synthetic movies, every division of an
interior mother found from the true labels has a ratio of 0.4 or more, while the false
ones of segmented movies and of the wing disc include pieces of 0.3 of their sister). At
the image edge a daughter may show only a sliver
(less than ``min_daughter_fraction`` of the mother, its rest outside the view): it counts
when it lies mostly (>= 0.5) inside the mother, its sister touches the image edge too,
and the sister overlaps the mother with an IoU below 0.8. Otherwise the sliver is a piece
of a neighbour coming into view: a sister that alone matches the mother that well is the
mother itself, and a division plane cuts across the mother, never between it and the
image edge (measured on synthetic movies: all 14 sliver divisions found from the true
labels have a sister at the edge and a sister IoU of 0.5-0.8; the edge flicker of
segmented movies mostly 0.7-0.9). Both daughters get NEW track ids whose
``parent_track_id`` is the mother's ``track_id``; the mother's track ends at t. This is the
Cell Tracking Challenge (CTC) convention. Tissue Analyzer keeps the mother's id on one
daughter instead: convert such lineages with :func:`segtopo.lineage.ctc_from_mother_id`
(and back with :func:`segtopo.lineage.mother_id_from_ctc`).

T1 transitions
--------------
:func:`find_t1` compares the neighbour pairs of tracked cells from frame to frame. Only
changes between two cells that both continue, undivided, from t to t+1 are events, so a
division is never counted as a neighbour exchange. A change must persist for
``persistence`` frames (the flicker of a short edge is not counted); for that check a
mother that divides is represented by its daughters (a pair's state after the division is
"in contact with either daughter"). The loss of (a, b) and the gain of (c, d) of one
exchange (within 4 frames, a and b each touching c and d) are both dated at the middle of
the four-fold vertex: a label image loses the old edge early and shows the new one late.

Streaming
---------
:func:`track` reads the label frames one at a time and holds three frames (t-1, t, t+1)
at most. Relabelled frames (values = track ids) are handed to ``on_frame`` as soon as
they are final; the label images are not kept. :func:`track_labels_to_dir` is the single
entry point that writes everything a time-lapse produces (CTC lineage, tables, sigma_n,
a_n, figures) into one folder.
"""

from __future__ import annotations

from segtopo._drift import estimate_drift
from segtopo._package import forward_assignments
from segtopo.topology import cell_table as cell_table
from segtopo.topology import neighbor_pairs as neighbor_pairs
from segtopo.track import divisions, evidence, folders, linking, result, t1, tracker
from segtopo.track.folders import lineage_to_dir, track_labels_to_dir
from segtopo.track.result import DIVISION_COLUMNS, T1_COLUMNS, TRACK_COLUMNS, TrackingResult
from segtopo.track.result import PAIR_TRACK_COLUMNS as PAIR_TRACK_COLUMNS
from segtopo.track.t1 import find_t1
from segtopo.track.tracker import track

__all__ = [
    "TrackingResult",
    "TRACK_COLUMNS",
    "DIVISION_COLUMNS",
    "T1_COLUMNS",
    "estimate_drift",
    "track",
    "find_t1",
    "track_labels_to_dir",
    "lineage_to_dir",
]

# benchmarks wrap ``cell_table``, ``neighbor_pairs`` and ``find_t1`` on the package with timers
forward_assignments(__name__, [
    result,
    linking,
    divisions,
    evidence,
    t1,
    tracker,
    folders,
])
