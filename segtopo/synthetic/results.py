"""What the generators of :mod:`segtopo.synthetic` return: the truth columns and two dataclasses.

Imports: the ground floor (``segtopo._columns``) only; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from segtopo import _columns as C

MIN_EDGE_LENGTH = "min_edge_length"
SEED_Y = "seed_y"
SEED_X = "seed_x"

TRUTH_COLUMNS = (
    C.LABEL, C.Y, C.X, C.AREA, C.N_NEIGHBORS, MIN_EDGE_LENGTH, C.IS_BORDER, SEED_Y, SEED_X,
)
"""Columns of :attr:`SyntheticTissue.truth`."""

TRACK_COLUMNS = (
    C.FRAME, C.LABEL, C.TRACK_ID, C.PARENT_TRACK_ID, C.Y, C.X, C.AREA, C.N_NEIGHBORS,
    C.IS_BORDER, MIN_EDGE_LENGTH,
)
DIVISION_COLUMNS = (
    C.FRAME, C.PARENT_TRACK_ID, "daughter_a", "daughter_b", "mother_n_neighbors",
    "mother_frame", C.Y, C.X,
)
T1_COLUMNS = (C.FRAME, "track_a", "track_b", "kind")


@dataclass(frozen=True)
class SyntheticTissue:
    """A synthetic tissue: a label image and the true geometry of its cells.

    Attributes
    ----------
    labels : (Y, X) ndarray of int32
        One label per cell (1..K), 0 = membrane (none when ``membrane_width=0``).
    truth : DataFrame
        One row per cell present in ``labels``, columns
        ``label`` (value in ``labels``), ``y``, ``x`` (centroid of its pixels),
        ``area`` (pixels), ``n_neighbors`` (true polygon class from the exact Voronoi
        geometry), ``min_edge_length`` (px, its shortest true edge), ``is_border`` (its
        true region is cut by the image edge, or its pixels touch the edge),
        ``seed_y``, ``seed_x`` (its Voronoi seed, image coordinates).
    pairs : DataFrame
        True neighbour pairs among the cells of ``labels``: ``label_a < label_b``,
        ``length`` (px, the shared edge inside the field of view).
    """

    labels: np.ndarray
    truth: pd.DataFrame
    pairs: pd.DataFrame


@dataclass(frozen=True)
class SyntheticTimelapse:
    """A synthetic proliferating time-lapse with its full ground truth.

    Attributes
    ----------
    labels : (T, Y, X) ndarray of int32
        Per-frame cell labels (a random permutation of 1..K_t in each frame; they are
        *not* track ids), 0 = membrane.
    images : (T, Y, X) ndarray or None
        Noisy membrane frames from :func:`render_membrane` (None when ``render=False``).
    tracks : DataFrame
        One row per cell per frame: ``frame``, ``label``, ``track_id`` (>= 1, one
        contiguous frame range per track), ``parent_track_id`` (0 = none; Cell Tracking
        Challenge convention: both daughters get new ids whose parent is the mother's),
        ``y``, ``x``, ``area`` (pixels), ``n_neighbors`` (true class), ``is_border``,
        ``min_edge_length``.
    divisions : DataFrame
        One row per division seen in full (mother in view in ``mother_frame``, both
        daughters in view in ``frame``): ``frame`` (first frame of the daughters),
        ``parent_track_id``, ``daughter_a``, ``daughter_b`` (track ids, a < b),
        ``mother_n_neighbors`` (true class of the mother in ``mother_frame``),
        ``mother_frame`` (= frame - 1), ``y``, ``x`` (mother's centroid in
        ``mother_frame``).
    t1 : DataFrame
        True neighbour changes between cells that do not divide: ``frame`` (first frame
        of the new state), ``track_a < track_b``, ``kind`` (``"gained"`` or ``"lost"``).
        Only pairs of tracks present in both frames are listed.
    neighbors : DataFrame
        True neighbour pairs per frame between cells in view: ``frame``,
        ``track_a < track_b``, ``length`` (px, the whole shared Voronoi edge).
    law : dict
        The division law: ``A``, ``lambda`` (``sigma_n = min(1, A exp(lambda n))`` per
        frame, n = the mother's true class over the whole tissue, which equals
        ``n_neighbors`` for interior cells), and the other parameters of the run.
    """

    labels: np.ndarray
    images: np.ndarray | None
    tracks: pd.DataFrame
    divisions: pd.DataFrame
    t1: pd.DataFrame
    neighbors: pd.DataFrame
    law: dict = field(default_factory=dict)

    def track_id_frames(self):
        """Yield each frame's labels with the cells' track ids as values (0 elsewhere).

        The ground truth as tracked label frames, e.g. for
        ``segtopo.lineage.write_ctc(folder, list(movie.track_id_frames()), movie.tracks,
        ground_truth=True)``.

        Yields
        ------
        (Y, X) ndarray of int64
        """
        by_frame = dict(tuple(self.tracks.groupby(C.FRAME)))
        for t, lab in enumerate(self.labels):
            lut = np.zeros(int(lab.max()) + 1, np.int64)
            g = by_frame.get(t)
            if g is not None:
                lut[g[C.LABEL].to_numpy()] = g[C.TRACK_ID].to_numpy()
            yield lut[lab]
