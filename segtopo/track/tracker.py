"""The tracker, :func:`track`: streams the label frames and runs the steps frame by frame.

Each frame is measured (``segtopo.topology``), linked to the previous one
(:mod:`.linking`), its divisions found (:mod:`.divisions`) and its ids made final; the
T1 transitions (:mod:`.t1`) come from the neighbour pairs of all frames at the end.

Imports: the ground floor (``segtopo._columns``, ``segtopo._drift``, ``segtopo._validate``),
the earlier stage ``segtopo.topology`` and the modules of this package;
never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._drift import _compact_labels, _global_shift, _overlaps, _phase_map
from segtopo._validate import InputError, check_labels, check_positive
from segtopo.topology import cell_table, neighbor_pairs, vertex_pairs
from segtopo.track.divisions import _find_divisions
from segtopo.track.evidence import EVIDENCE_COLUMNS, division_evidence
from segtopo.track.evidence import _check as _check_evidence
from segtopo.track.linking import (
    _as_frames,
    _assign,
    _close_gaps,
    _Frame,
    _gap_links,
    _link_scores,
    _warp_affine,
)
from segtopo.track.result import DIVISION_COLUMNS, TRACK_COLUMNS, TrackingResult
from segtopo.track.t1 import _check_persistence, find_t1


def track(
    label_frames: Iterable,
    *,
    background: int = 0,
    min_contact: int = 1,
    min_iou: float = 0.25,
    drift: bool = True,
    gap_closing: bool = True,
    division_coverage: float = 0.6,
    division_iou: float = 0.4,
    division_gain: float = 0.04,
    daughter_inside: float = 0.25,
    min_daughter_fraction: float = 0.15,
    daughter_balance: float = 0.4,
    persistence: int = 2,
    division_evidence: str = "auto",
    division_persistence: int = 2,
    min_enlargement: float = 2.5,
    pixel_size: float | None = None,
    on_frame: Callable[[int, np.ndarray], None] | None = None,
    frame_ids: str = "track",
) -> TrackingResult:
    """Track the cells of a segmented time-lapse; find divisions and T1 transitions.

    Parameters
    ----------
    label_frames : iterable of (M, N) ndarray of int
        The label images in time order (a (T, M, N) array, or a generator such as
        :func:`segtopo.io.iter_label_frames`); consumed one frame at a time. 0 is
        membrane / background.
    background : int
        Label of the region outside the tissue (besides 0); not a cell.
    min_contact : int
        Minimum contact length (pixels) for two cells to be neighbours.
    min_iou : float
        Smallest intersection-over-union of two cells that may be linked.
    drift : bool
        Compensate the global shift between frames (phase correlation) before linking.
    gap_closing : bool
        Continue tracks that miss one frame.
    division_coverage : float
        Fraction of the mother's area (the part in view at t+1) the two daughters must
        cover together (half of it for a mother at the image edge whose daughters lie
        >= 0.9 inside her: a rounded mother cut by the view).
    division_iou : float
        Smallest IoU of the mother with the union of the daughters (3/4 of it for mothers
        on the border of the image or tissue).
    division_gain : float
        How much better (in IoU) the mother must match the two daughters together than
        its single continuation.
    daughter_inside : float
        Fraction of each daughter's area that must lie inside the mother.
    min_daughter_fraction : float
        Fraction of the mother's area each daughter must cover.
    daughter_balance : float
        When both daughters are wholly in view (neither touches the image edge or the
        outside), the smaller must be at least this fraction of the larger (0 disables it).
    persistence : int
        Frames a neighbour change must persist to count as a T1 event (see :func:`find_t1`).
    division_evidence : {"auto", "mitotic", "persistence"}
        What confirms a division (``divisions`` columns ``confidence``, ``confirmed``; see
        :mod:`segtopo.track.evidence`): ``"mitotic"``, an enlarged (rounded) mother whose
        daughters do not merge back; ``"persistence"``, daughters both seen for
        ``division_persistence`` frames without merging back, for movies whose cells do not
        round up (such as the synthetic ones); ``"auto"`` (the default), mitotic when some
        interior mother of the movie is enlarged, else persistence. Both reject mothers
        that look like two merged cells (see :mod:`segtopo.track.evidence`).
    division_persistence : int
        Frames from a division on (its first frame included) in which the daughters must
        not merge back.
    min_enlargement : float
        Smallest area of a mitotic mother over the median interior cell (2.5, measured on
        the embryo movie; mitotic cells there reach 2-6 x).
    pixel_size : float, optional
        Microns per pixel; adds the physical-unit columns of the cell tables.
    on_frame : callable, optional
        ``on_frame(t, relabelled)`` is called once per frame, in order, with a (M, N)
        uint32 image whose values are the track ids (0 elsewhere), as soon as the frame's
        ids are final. Use it to write the frames: they are not kept.
    frame_ids : {"track", "ctc"}
        Values of the relabelled frames: track ids, or the CTC labels (``ctc_label``,
        which differ from the track ids only after a closed gap).

    Returns
    -------
    TrackingResult
        Named tuple of DataFrames ``tracks``, ``divisions``, ``t1``, ``pairs``, ``drift``;
        see :class:`TrackingResult` for their columns.

    Raises
    ------
    InputError
        Fewer than two frames, frames of different shapes, bad labels or options.

    Examples
    --------
    >>> import numpy as np
    >>> a = np.zeros((20, 30), int); a[:, :15] = 1; a[:, 15:] = 2
    >>> b = a.copy(); b[10:, :15] = 3          # cell 1 splits into 1 and 3
    >>> res = track([a, b])
    >>> res.divisions[["frame", "parent_track_id", "daughter_a", "daughter_b"]]
       frame  parent_track_id  daughter_a  daughter_b
    0      1                1           3           4
    """
    options = _check_track_options(
        frame_ids=frame_ids, background=background, min_contact=min_contact, min_iou=min_iou,
        division_coverage=division_coverage, division_iou=division_iou,
        division_gain=division_gain, daughter_inside=daughter_inside,
        min_daughter_fraction=min_daughter_fraction, daughter_balance=daughter_balance,
        persistence=persistence)
    evidence = {"evidence": division_evidence, "persistence": division_persistence,
                "min_enlargement": min_enlargement}
    _check_evidence(**evidence)
    frames = _as_frames(label_frames)
    tracker = _Tracker(drift=drift, gap_closing=gap_closing, pixel_size=pixel_size,
                       on_frame=on_frame, **options)
    t = -1
    for t, raw in enumerate(frames):
        cur = tracker.measure(t, raw)  # or a frame measured already (measure_frame)
        del raw
        tracker.add(cur)
    if t < 0:
        raise InputError("labels: the time-lapse has no frames; give >= 2 label frames")
    if t == 0:
        raise InputError(
            "labels: only 1 frame; the time-lapse stages (tracking, divisions, sigma_n, T1) "
            "need >= 2 frames"
        )
    return tracker.result(evidence)


def measure_frame(t: int, raw, *, background: int = 0, min_contact: int = 1,
                  pixel_size: float | None = None, drift: bool = True) -> _Frame:
    """Step 1 of :func:`track` for frame ``t`` on its own (it needs no state).

    Frames measured so, e.g. on other processes, may be given to :func:`track` in place of
    their label images, with the same options: the result is the same.
    """
    background = int(background)
    min_contact = int(check_positive(min_contact, name="min_contact"))
    lab = check_labels(raw, name=f"labels (frame {t})")
    return _measure(t, lab, background=background, min_contact=min_contact,
                    pixel_size=pixel_size, drift=drift)


def _measure(t, lab, *, background, min_contact, pixel_size, drift) -> _Frame:
    """The cell table, neighbour pairs, compact labels (and phase map) of one frame."""
    pairs = neighbor_pairs(lab, background=background, min_contact=1)
    cells = cell_table(lab, background=background, min_contact=min_contact,
                       pixel_size=pixel_size, frame=t, pairs=pairs)
    labels = cells[C.LABEL].to_numpy()
    compact = _compact_labels(lab, labels)
    area = np.concatenate([[1], cells[C.AREA].to_numpy()]).astype(np.int64)
    pp = pairs[pairs[C.CONTACT] >= min_contact]
    pa = np.searchsorted(labels, pp[C.LABEL_A].to_numpy()) + 1
    pb = np.searchsorted(labels, pp[C.LABEL_B].to_numpy()) + 1
    vp = vertex_pairs(lab, background=background, pairs=pairs)
    vertex_set = (np.searchsorted(labels, vp[C.LABEL_A].to_numpy()) + 1,
                  np.searchsorted(labels, vp[C.LABEL_B].to_numpy()) + 1)
    return _Frame(t, compact, labels, area, cells,
                  (pa, pb, pp[C.CONTACT].to_numpy().astype(np.int64)),
                  _phase_map(compact) if drift else None, vertex_set)


def _check_track_options(*, frame_ids, background, min_contact, min_iou, division_coverage,
                         division_iou, division_gain, daughter_inside, min_daughter_fraction,
                         daughter_balance, persistence) -> dict:
    """The options of :func:`track`, checked (``InputError`` naming the bad one)."""
    if frame_ids not in ("track", "ctc"):
        raise InputError(f"unknown frame_ids {frame_ids!r}; valid values are: 'track', 'ctc'")
    background = int(background)
    if background < 0:
        raise InputError(f"background label must be >= 0, got {background}")
    min_contact = int(check_positive(min_contact, name="min_contact"))
    min_iou = check_positive(min_iou, name="min_iou")
    for name, v in (("division_coverage", division_coverage), ("division_iou", division_iou),
                    ("division_gain", division_gain),
                    ("daughter_inside", daughter_inside),
                    ("min_daughter_fraction", min_daughter_fraction), ("min_iou", min_iou)):
        if not 0 < float(v) <= 1:
            raise InputError(f"{name} must be in (0, 1], got {v!r}")
    if not 0 <= float(daughter_balance) <= 1:
        raise InputError(f"daughter_balance must be in [0, 1], got {daughter_balance!r}")
    persistence = _check_persistence(persistence)
    return {"frame_ids": frame_ids, "background": background, "min_contact": min_contact,
            "min_iou": min_iou, "division_coverage": division_coverage,
            "division_iou": division_iou, "division_gain": division_gain,
            "daughter_inside": daughter_inside, "min_daughter_fraction": min_daughter_fraction,
            "daughter_balance": daughter_balance, "persistence": persistence}


class _Tracker:
    """The state of :func:`track` between frames, and its steps for each new frame.

    It holds the frames t-1 (``prev2``, for gap closing) and t (``prev``), the parent of
    every track id so far, and the rows of the output tables. :meth:`measure` makes the
    ``_Frame`` of a label image, :meth:`add` links it and makes its ids final (the
    frame's tables are then kept and the frame handed to ``on_frame``), :meth:`result`
    assembles the tables.
    """

    def __init__(self, *, frame_ids, background, min_contact, min_iou, drift, gap_closing,
                 division_coverage, division_iou, division_gain, daughter_inside,
                 min_daughter_fraction, daughter_balance, persistence, pixel_size, on_frame):
        self.frame_ids, self.background, self.min_contact = frame_ids, background, min_contact
        self.min_iou, self.drift, self.gap_closing = min_iou, drift, gap_closing
        self.division = (division_coverage, daughter_inside, min_daughter_fraction,
                         division_gain, division_iou, daughter_balance)
        self.persistence, self.pixel_size, self.on_frame = persistence, pixel_size, on_frame
        self.parent: list[int] = [0]  # parent[track_id]
        self.next_id = 1
        self.rows_cells, self.rows_pairs, self.rows_div, self.rows_drift = [], [], [], []
        self.rows_vertices = []
        self.shape = None
        self.prev2: _Frame | None = None
        self.prev: _Frame | None = None
        self.shift_prev = (0, 0)
        self.pending = None  # frame 0 is emitted once frame 1 has arrived

    def _emit(self, fr: _Frame):
        if self.on_frame is not None:
            lut = (fr.track if self.frame_ids == "track" else fr.ctc).astype(np.uint32)
            self.on_frame(fr.t, lut[fr.compact])

    def _finish(self, fr: _Frame):
        cells = fr.cells
        tid = fr.track[1:]
        cells.insert(2, C.TRACK_ID, tid)
        cells.insert(3, C.PARENT_TRACK_ID, np.asarray(self.parent, np.int64)[tid])
        cells["ctc_label"] = fr.ctc[1:]
        self.rows_cells.append(cells)
        pa, pb, pc = fr.pair_set
        ta, tb = fr.track[pa], fr.track[pb]
        self.rows_pairs.append(pd.DataFrame({
            C.FRAME: np.full(ta.size, fr.t, np.int64), "track_a": np.minimum(ta, tb),
            "track_b": np.maximum(ta, tb), C.CONTACT: pc}))
        va, vb = fr.vertex_set
        ta, tb = fr.track[va], fr.track[vb]
        self.rows_vertices.append(pd.DataFrame({
            C.FRAME: np.full(ta.size, fr.t, np.int64), "track_a": np.minimum(ta, tb),
            "track_b": np.maximum(ta, tb)}))

    def measure(self, t: int, raw) -> _Frame:
        """Step 1: the cell table, neighbour pairs and compact labels of frame ``t``.

        ``raw`` may be the :func:`measure_frame` of frame ``t`` already (with this
        tracker's options), e.g. computed on another process.
        """
        if isinstance(raw, _Frame):
            if raw.t != t:
                raise ValueError(f"measured frame {raw.t} given as frame {t}")
            fr = raw
        else:
            lab = check_labels(raw, name=f"labels (frame {t})")
            self._check_shape(t, lab.shape)
            fr = _measure(t, lab, background=self.background, min_contact=self.min_contact,
                          pixel_size=self.pixel_size, drift=self.drift)
        self._check_shape(t, fr.compact.shape)
        return fr

    def _check_shape(self, t: int, shape):
        if self.shape is None:
            self.shape = shape
        elif shape != self.shape:
            raise InputError(
                f"labels (frame {t}) has shape {shape} but frame 0 has shape "
                f"{self.shape}; all frames of a time-lapse must have one shape"
            )

    def _first(self, cur: _Frame):
        """The first frame: every cell starts a track."""
        ids = np.arange(self.next_id, self.next_id + cur.n, dtype=np.int64)
        self.next_id += cur.n
        self.parent.extend([0] * cur.n)
        cur.track[1:] = ids
        cur.ctc[1:] = ids
        self.pending = cur
        self.prev = cur

    def _link(self, prev: _Frame, cur: _Frame):
        """Step 2: drift and overlaps t -> t+1, and the optimal links between them."""
        min_iou, shape = self.min_iou, self.shape
        if self.drift:
            dy, dx = _global_shift(prev.compact, prev.n, cur.compact, cur.n, prev.membrane,
                                   cur.membrane)
        else:
            dy, dx = 0.0, 0.0
        shift = (int(round(dy)), int(round(dx)))
        ia, ib, inter, seen = _overlaps(prev.compact, prev.n, cur.compact, cur.n, shift)
        la, lb, iou = _link_scores(ia, ib, inter, np.maximum(seen, 1), cur.area, min_iou)
        mr, mc = _assign(la - 1, lb - 1, iou, prev.n, cur.n)
        if self.drift:
            warped, mat = _warp_affine(prev, cur, mr, la, lb, iou)
            if warped is not None:
                cy, cx = (shape[0] - 1) / 2, (shape[1] - 1) / 2
                dx, dy = mat @ [cx, cy, 1.0] - [cx, cy]
                ia, ib, inter, seen = _overlaps(warped, prev.n, cur.compact, cur.n, (0, 0))
                la, lb, iou = _link_scores(ia, ib, inter, np.maximum(seen, 1), cur.area, min_iou)
                mr, mc = _assign(la - 1, lb - 1, iou, prev.n, cur.n)
        return (dy, dx), shift, (ia, ib, inter, seen), (mr, mc)

    def _divide(self, prev: _Frame, cur: _Frame, overlaps, match_prev, new_mask):
        """Step 4: divisions t -> t+1; daughters get new ids. Returns (divided, count)."""
        ia, ib, inter, seen = overlaps
        t = cur.t
        divided = np.zeros(prev.n + 1, bool)
        n_div = 0
        if new_mask.any():
            divs = _find_divisions(prev, cur, ia, ib, inter, np.maximum(seen, 1), match_prev,
                                   new_mask, *self.division)
            for m, da, db, cov in divs:
                for d in (da, db):
                    cur.track[d] = self.next_id
                    cur.ctc[d] = self.next_id
                    self.parent.append(int(prev.track[m]))
                    self.next_id += 1
                    new_mask[d - 1] = False
                old = match_prev[m]
                if old > 0 and old not in (da, db):  # the mother's link was to another cell
                    new_mask[old - 1] = True
                    cur.track[old] = 0
                divided[m] = True
                row = prev.cells.iloc[m - 1]
                self.rows_div.append({
                    C.FRAME: t, C.PARENT_TRACK_ID: int(prev.track[m]),
                    "daughter_a": int(min(cur.track[da], cur.track[db])),
                    "daughter_b": int(max(cur.track[da], cur.track[db])),
                    "mother_n_neighbors": int(row[C.N_NEIGHBORS]), "mother_frame": t - 1,
                    C.Y: float(row[C.Y]), C.X: float(row[C.X]),
                    "mother_area": int(row[C.AREA]), "mother_is_border": bool(row[C.IS_BORDER]),
                    "coverage": float(cov),
                })
                n_div += 1
        return divided, n_div

    def add(self, cur: _Frame):
        """Steps 2-6 for a new frame: link, close gaps, divide, start tracks, emit."""
        prev, prev2 = self.prev, self.prev2
        if prev is None:
            self._first(cur)
            return
        (dy, dx), shift, overlaps, (mr, mc) = self._link(prev, cur)
        match_prev = np.concatenate([[-1], np.where(mr >= 0, mr + 1, -1)])  # prev idx -> cur idx
        match_cur = np.concatenate([[-1], np.where(mc >= 0, mc + 1, -1)])
        new_mask = match_cur[1:] < 0
        n_links = int((mr >= 0).sum())
        cur.track[1:] = np.where(match_cur[1:] > 0, prev.track[np.maximum(match_cur[1:], 0)], 0)
        cur.ctc[1:] = np.where(match_cur[1:] > 0, prev.ctc[np.maximum(match_cur[1:], 0)], 0)
        # step 3, gap closing t-1 -> t+1: sure closings (IoU >= 0.5) before divisions, so a
        # cell merged with a neighbour for one frame is not read as a division; the
        # others after divisions, for the cells no division took
        gaps = []
        if self.gap_closing and prev2 is not None and prev2.lost.size and new_mask.any():
            shift2 = (self.shift_prev[0] + shift[0], self.shift_prev[1] + shift[1])
            gaps = _gap_links(prev2, cur, new_mask, shift2, self.min_iou)

        n_gaps, self.next_id = _close_gaps(gaps, prev2, cur, new_mask, self.parent,
                                           self.next_id, sure=True)
        ended = np.flatnonzero(match_prev[1:] < 0) + 1
        divided, n_div = self._divide(prev, cur, overlaps, match_prev, new_mask)
        done, self.next_id = _close_gaps(gaps, prev2, cur, new_mask, self.parent, self.next_id,
                                         sure=False)
        n_gaps += done
        # step 5, new tracks for the rest
        fresh = np.flatnonzero(cur.track[1:] == 0) + 1
        ids = np.arange(self.next_id, self.next_id + fresh.size, dtype=np.int64)
        self.next_id += fresh.size
        self.parent.extend([0] * fresh.size)
        cur.track[fresh] = ids
        cur.ctc[fresh] = ids
        # tracks that ended at t (not divided) can be closed over the gap at t+2
        still_linked = np.zeros(prev.n + 1, bool)
        cont = np.flatnonzero(match_prev[1:] > 0) + 1
        still_linked[cont] = cur.track[match_prev[cont]] == prev.track[cont]
        prev.lost = np.flatnonzero(~still_linked[1:] & ~divided[1:]) + 1
        self.rows_drift.append({C.FRAME: cur.t, "dy": dy, "dx": dx, "links": n_links,
                                "new": int(fresh.size), "ended": int(ended.size),
                                "gaps_closed": n_gaps, "divisions": n_div})
        self._roll(cur, shift)

    def _roll(self, cur: _Frame, shift):
        """Step 6: emit the frames whose ids are final and move on by one frame."""
        if self.pending is not None:
            self._finish(self.pending)
            self._emit(self.pending)
            self.pending = None
        self._finish(cur)
        self._emit(cur)
        if self.prev2 is not None:
            self.prev2.compact = None
        self.prev2, self.prev = self.prev, cur
        self.prev2.membrane = None
        self.shift_prev = shift

    def result(self, evidence: dict | None = None) -> TrackingResult:
        """The tables of every frame, the T1 transitions and the evidence for each division.

        ``evidence``: options of ``division_evidence``.
        """
        tracks = pd.concat(self.rows_cells, ignore_index=True)
        tracks = tracks[[*TRACK_COLUMNS] + [c for c in tracks.columns if c not in TRACK_COLUMNS]]
        divisions = pd.DataFrame(self.rows_div, columns=[
            c for c in DIVISION_COLUMNS if c not in EVIDENCE_COLUMNS]).astype(
            {C.FRAME: np.int64, C.PARENT_TRACK_ID: np.int64, "daughter_a": np.int64,
             "daughter_b": np.int64, "mother_n_neighbors": np.int64, "mother_frame": np.int64,
             C.Y: float, C.X: float, "mother_area": np.int64, "mother_is_border": bool,
             "coverage": float})
        pairs_t = pd.concat(self.rows_pairs, ignore_index=True)
        divisions = division_evidence(tracks, divisions, pairs_t, **(evidence or {}))
        vertices_t = pd.concat(self.rows_vertices, ignore_index=True)
        t1 = find_t1(tracks, pairs_t, persistence=self.persistence, vertices=vertices_t)
        drift_t = pd.DataFrame(self.rows_drift, columns=[C.FRAME, "dy", "dx", "links", "new",
                                                         "ended", "gaps_closed", "divisions"])
        return TrackingResult(tracks, divisions, t1, pairs_t, drift_t, vertices_t)
