"""Segmentation of a stack, streamed frame by frame, :func:`segment_stack`.

With the temporal layer of :mod:`segtopo.segment.persist` and :mod:`segtopo.segment.mitosis`.

Imports: the ground floor (``segtopo._validate``, ``segtopo._drift``) and
``segtopo.segment.frame``, ``.mitosis`` and ``.persist``; never ``pipeline``, ``cli`` or
``report``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from segtopo._validate import InputError
from segtopo.segment.frame import _segment_defaults, _segment_image
from segtopo.segment.mitosis import _MitosisTracker, _shift_labels
from segtopo.segment.persist import _mend


def _frame_shift(a: np.ndarray, b: np.ndarray) -> tuple[int, int]:
    """Whole-pixel shift (dy, dx) taking the content of raw frame ``a`` onto ``b``.

    Phase correlation of the two images (``cv2.phaseCorrelate``, Hanning window), each
    scaled to zero mean and unit variance.
    """
    import cv2

    def norm(x):
        x = np.asarray(x, np.float32)
        sd = float(x.std())
        return (x - float(x.mean())) / (sd if sd > 0 else 1.0)

    window = cv2.createHanningWindow((a.shape[1], a.shape[0]), cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(norm(a), norm(b), window)
    return int(round(dy)), int(round(dx))


def segment_stack(frames: Iterable, *, temporal: bool = True, carry_correction: bool = True,
                  **kwargs) -> Iterator[np.ndarray]:
    """Segment a stack frame by frame, streaming (three frames of labels in memory at most).

    Parameters
    ----------
    frames : iterable of (M, N) ndarray
        The frames, e.g. ``segtopo.io.iter_frames(path)`` or a 3D array (its
        first axis is iterated), in time order.
    temporal : bool
        Treat the frames as a time-lapse: each frame is mended by the frames before and
        after it (see *Frames around* below), and daughters of dividing cells that the
        single-frame segmentation merged with a neighbour are recovered (see *Mitotic
        daughters*). False segments every frame on its own, exactly as :func:`segment`.
    carry_correction : bool
        With one correction mask per frame: a frame whose mask is empty (all 0) takes the
        marks of the last frame that had some, moved by the drift of the tissue between
        the frames (phase correlation of the raw frames), so a cell fixed in frame k need
        not be fixed again in frame k+1. The carried marks hold until a frame has marks of
        its own; marks moved out of the image are dropped.
    **kwargs
        Options of :func:`segment`. ``correction``, ``seeds`` and ``mask`` may be
        one 2D array (used for every frame) or an iterable/stack giving one per
        frame.

    Yields
    ------
    labels : (M, N) ndarray of int32
        The labels of each frame, in order.

    Raises
    ------
    InputError
        Bad frames or options (see :func:`segment`); per-frame corrections, seeds or
        masks that run out before the frames.

    Notes
    -----
    The drift of the tissue between frames (for the mitosis step and carried corrections)
    is measured once per frame by phase correlation of the raw frames.

    *Frames around* (``temporal=True``). A frame is final once the next one is segmented
    (one frame of delay, three frames of labels in memory). Moved by the drift of the
    tissue, the previous frame (final) and the next one (as segmented) mend it where they
    agree against it (:mod:`segtopo.segment.persist`): a cell that holds most of two or
    more cells of the next frame is split again along its ridge map when it also holds
    two or more of the previous frame (a junction that faded for this frame), or when its
    own image shows a ridge where the next frame parts it (a weak junction read as none;
    a dividing mother shows no membrane where its daughters will part); cells that lie
    mostly in one cell of the previous frame and in one cell of the next one are merged
    (a membrane seen for this frame only), unless the membrane between them is as bright
    on the ridge map as a junction (the new junction of a division that fades in the next
    frame). The last frame, and frames with corrections or seeds, are
    left as segmented; the first one only has the next frame and its ridges.

    *Mitotic daughters* (``temporal=True``). A cell about to divide rounds up: in a
    projection of the apical junctions its outline becomes large and round. When it
    splits, the membrane between a daughter and a neighbour can be too faint to see for a
    frame or two (the new junction is still forming), so :func:`segment` reads the
    daughter and the neighbour as one cell, the tracker sees the neighbour's
    continuation and the division is lost. The stack function follows the cells in
    mitosis and splits such merges back, only where a division is expected:

    1. A cell *enters mitosis* when it rounds up: it is enlarged (area >= 2 x the median
       area of the cells that do not touch the image edge), round (circularity
       ``4 pi area / perimeter**2 >= 0.8``, and not touching the image edge) and was
       seen growing into that size: its predecessor (the cell of the previous frame it
       overlaps most, after drift compensation) was not enlarged, or was enlarged and
       had itself been seen growing. A cell that is large from the first frame on is not
       rounding. It stays in mitosis while its continuation (mutual best overlap with
       the next frame) is still enlarged and has not divided. A regular polygon from the
       square up is that round (0.79 for a square, 0.85 for a hexagon, 0.91 for a
       digital disc); two ordinary cells merged by the segmentation, which are enlarged
       too, are not (about 0.5).
    2. In the next frame, a cell that holds a daughter-sized piece of a cell in mitosis
       (0.3 to 0.7 of its area) and also >= 0.6 of another cell of the previous frame
       (so it continues that neighbour) is split in two: a marker watershed on the
       ridge map of the fine pass (:func:`segment` step 5), seeded by the cores of the
       two previous cells inside it (the drift between the frames compensated: phase
       correlation of the raw frames). The split is kept when the daughter's piece
       holds 0.3 to 0.7 of the mother's area.

    Frames with a correction mask or user seeds are never split (they are
    authoritative). On the real wing-disc time-lapse (``wing_disc_16bit_timelapse``) one cell
    in 11 frames is split, the daughter of the visible division, which tracking then
    finds.

    Examples
    --------
    >>> import numpy as np
    >>> yy, xx = np.mgrid[0:90, 0:120]
    >>> image = ((yy % 30 < 2) | (xx % 30 < 2)).astype(np.uint8) * 200
    >>> [int(lab.max()) for lab in segment_stack([image, image], cell_diameter=30)]
    [12, 12]
    """
    if not isinstance(temporal, bool | np.bool_):
        raise InputError(f"temporal must be True or False, got {temporal!r}")
    if not isinstance(carry_correction, bool | np.bool_):
        raise InputError(f"carry_correction must be True or False, got {carry_correction!r}")
    yield from temporal_pass(segment_frames(frames, drift=bool(temporal),
                                            carry_correction=carry_correction, **kwargs),
                             temporal=temporal)


def segment_frames(frames: Iterable, *, drift: bool = False, carry_correction: bool = True,
                   previous: np.ndarray | None = None, **kwargs) -> Iterator[tuple]:
    """The per-frame part of :func:`segment_stack`: every frame segmented on its own.

    :func:`segment_stack` is ``temporal_pass(segment_frames(frames, drift=temporal,
    **kwargs))``. The frames of a stack can be cut into windows, each given to this function
    on another worker (with the raw frame before the window as ``previous``), and the
    windows' results fed in time order to :func:`temporal_pass`: the labels are those of
    :func:`segment_stack`, byte for byte (``segtopo.pipeline.frames``), as long as no
    correction is carried across a window's start (per-frame correction stacks run as one
    window).

    Parameters
    ----------
    frames : iterable of (M, N) ndarray
    drift : bool
        Also measure the drift of the tissue from each frame to the next (phase correlation
        of the raw frames), which the temporal pass needs.
    carry_correction : bool
        As in :func:`segment_stack`.
    previous : (M, N) ndarray, optional
        The raw frame before the first one (for the drift onto the first frame).
    **kwargs
        As in :func:`segment_stack`.

    Yields
    ------
    (labels, ridge, drift, fixed)
        Per frame: its labels (as :func:`segment` gives them), the ridge data of its
        segmentation, the drift (dy, dx) from the previous frame (None for the first one
        without ``previous``, or without ``drift``) and whether the frame is authoritative
        (user seeds, or a correction mask with marks: never split).
    """
    if not isinstance(carry_correction, bool | np.bool_):
        raise InputError(f"carry_correction must be True or False, got {carry_correction!r}")
    per_frame = {}
    for key in ("correction", "seeds", "mask"):
        val = kwargs.get(key)
        if val is None or (isinstance(val, np.ndarray) and val.ndim == 2):
            continue
        per_frame[key] = iter(val)
        kwargs.pop(key)
    options = _segment_defaults()
    # a movie keeps the contrast-only merge rule (issue 13): the shape test of single
    # frames lets a faint junction merge in one frame and not the next, which the tracker
    # reads as divisions (embryo: confirmed precision 0.891 -> 0.714, README)
    options["merge_shape"] = False
    # ... and every edge sliver (a single frame keeps only those an interior cell touches;
    # movies stay as the tracking figures were measured). None is "the default" (a scene
    # passes every option of segment(), its defaults included)
    options["edge_slivers"] = True
    # ... and no puncta filter (single frames only, not yet measured on tracking)
    options["puncta"] = False
    for key in ("merge_shape", "edge_slivers", "puncta"):
        if key in kwargs and kwargs[key] is None:
            kwargs.pop(key)
    for key in kwargs:
        if key not in options:
            raise TypeError(f"segment_stack() got an unexpected keyword argument {key!r}")
    carried, shift = None, (0, 0)  # marks carried forward, their offset
    prev_frame = None if previous is None else np.asarray(previous)
    for i, frame in enumerate(frames):
        extra = {}
        for key, it in per_frame.items():
            try:
                extra[key] = next(it)
            except StopIteration:
                raise InputError(
                    f"{key} has fewer frames than the image stack (ran out at frame {i}); "
                    f"give one {key} per frame or a single 2D {key}"
                ) from None
        frame = np.asarray(frame)
        if frame.ndim != 2:
            raise InputError(
                f"frame {i} has shape {frame.shape}; segment_stack needs 2D (Y, X) frames "
                "(project Z-stacks first, e.g. segtopo.io.iter_frames)"
            )
        own = extra.get("correction")
        fixed = extra.get("seeds") is not None or kwargs.get("seeds") is not None or (
            own is not None and np.any(own)) or (
            kwargs.get("correction") is not None and np.any(kwargs["correction"]))
        step = None  # drift of the tissue since the previous frame (raw frames)
        if prev_frame is not None and prev_frame.shape == frame.shape and (
                drift or carried is not None):
            step = _frame_shift(prev_frame, frame)
        if carry_correction and "correction" in per_frame:
            if np.any(own):
                carried, shift = np.asarray(own), (0, 0)
            elif carried is not None and step is not None:
                shift = (shift[0] + step[0], shift[1] + step[1])
                extra["correction"] = _shift_labels(carried, *shift)
        prev_frame = frame
        user = {**kwargs, **extra}
        lab, ridge = _segment_image(frame, **{**options, **user})
        yield lab, ridge, step if drift else None, fixed


def temporal_pass(segmented: Iterable[tuple], *, temporal: bool = True) -> Iterator[np.ndarray]:
    """The sequential part of :func:`segment_stack`: the temporal layer, in time order.

    Parameters
    ----------
    segmented : iterable of (labels, ridge, drift, fixed)
        What :func:`segment_frames` yields, for every frame of the stack in time order
        (possibly from several calls, one per window of frames).
    temporal : bool
        False yields the labels as they are.

    Yields
    ------
    labels : (M, N) ndarray of int32

    Notes
    -----
    The temporal layer carries a state from frame to frame (the previous labels, the cells
    seen growing, the cells in mitosis) that reaches back over the whole movie, so it runs
    once, in order; it yields a frame once the next one has come (one frame of delay). It is
    cheap: the costly pairwise part, the drift between raw frames, is measured by
    :func:`segment_frames` (on the workers).
    """
    if not temporal:
        for lab, *_ in segmented:
            yield lab
        return
    mitosis = _MitosisTracker()
    prev = pending = None  # the last final labels; the frame waiting for its next one
    for item in segmented:
        if pending is not None:
            prev = _final(pending, prev, item, mitosis)
            yield prev
        pending = item
    if pending is not None:
        yield _final(pending, prev, None, mitosis)


def _final(item, prev, nxt, mitosis):
    """The final labels of a frame, from its own, the previous final and the next ones.

    First the frames around mend it (:mod:`segtopo.segment.persist`: a junction faded for
    this frame only is kept, a membrane seen in this frame only is dropped), then the
    mitosis step splits daughters merged with a neighbour.
    """
    lab, ridge, shift, fixed = item
    if not fixed and nxt is not None and lab.shape == nxt[0].shape:
        from segtopo._drift import estimate_drift

        if prev is not None and prev.shape == lab.shape:
            step_in = shift if shift is not None else estimate_drift(prev, lab)
            before = _shift_labels(prev, int(round(step_in[0])), int(round(step_in[1])))
        else:  # the first frame: only the next one and the image's own ridges speak
            before = np.zeros_like(lab)
        step_out = nxt[2] if nxt[2] is not None else estimate_drift(lab, nxt[0])
        after = _shift_labels(nxt[0], -int(round(step_out[0])), -int(round(step_out[1])))
        lab, *_ = _mend(lab, before, after, ridge)
    return mitosis.step(lab, ridge, split=not fixed, shift=shift)
