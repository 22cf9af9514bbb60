"""Apply a correction mask to the labels a reviewer sees, locally (numpy; no napari, no Qt).

The dock widget paints marks with the codes of :data:`segtopo.segment.CORRECTION_VALUES`
(1 paint membrane, 2 erase membrane, 3 seed) on a layer of the image's shape.
:func:`apply_correction` re-segments a window around the marks with
:func:`segtopo.segment.segment`, seeded by the labels the reviewer saw (so earlier edits
are kept) and honouring the marks, then pastes back only the cells the marks touch:
every other cell keeps its pixels and its number.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from segtopo import segment as S
from segtopo._validate import InputError

MARGIN_CELLS = 2.0
"""Half-width of the re-segmented window beyond the touched cells, in cell diameters."""


def typical_diameter(labels: np.ndarray) -> float:
    """Diameter of a disc of the median cell area of ``labels`` (pixels; 0 without cells)."""
    area = np.bincount(np.asarray(labels).ravel().astype(np.int64))[1:]
    area = area[area > 0]
    return float(np.sqrt(4.0 * np.median(area) / np.pi)) if len(area) else 0.0


def _window(region: np.ndarray, pad: int, shape) -> tuple[slice, slice]:
    ys, xs = np.nonzero(region)
    return (slice(max(0, ys.min() - pad), min(shape[0], ys.max() + pad + 1)),
            slice(max(0, xs.min() - pad), min(shape[1], xs.max() + pad + 1)))


def apply_correction(image, labels, correction, **params) -> np.ndarray:
    """Return ``labels`` with the marks of ``correction`` applied around them.

    Parameters
    ----------
    image : (M, N) ndarray
        The membrane image the labels were segmented from.
    labels : (M, N) ndarray of int
        The labels as the reviewer sees them (0 = membrane / background). Not modified.
    correction : (M, N) ndarray of int
        The marks: 0 none, 1 paint membrane, 2 erase membrane, 3 seed.
    **params
        Options of :func:`segtopo.segment.segment` (``cell_diameter``, ``invert``,
        ``smoothing``, ``pixel_size``, ``watershed_line``, ...). ``seeds`` and
        ``correction`` are set here; the cell diameter defaults to that of ``labels``.

    Returns
    -------
    labels : (M, N) ndarray of the dtype of ``labels``
        Cells no mark touches keep their pixels and numbers; the cells that the marks
        make get numbers above the largest old one.

    Examples
    --------
    >>> import numpy as np
    >>> yy, xx = np.mgrid[0:90, 0:120]
    >>> image = ((yy % 30 < 2) | (xx % 30 < 2)).astype(np.uint8) * 200
    >>> labels = S.segment(image, cell_diameter=30)
    >>> marks = np.zeros_like(labels)
    >>> marks[44:46, 30:62] = 1          # a membrane across one cell: split it
    >>> out = apply_correction(image, labels, marks)
    >>> int(labels.max()), len(np.unique(out[out > 0]))
    (12, 13)
    """
    labels = np.asarray(labels)
    corr = np.asarray(correction)
    image = np.asarray(image)
    if corr.shape != labels.shape or image.shape != labels.shape:
        raise InputError(f"correction {corr.shape}, labels {labels.shape} and image "
                         f"{image.shape} must have one shape; paint on the image's pixels")
    marked = corr != 0
    if not marked.any():
        return labels.copy()
    for key in ("seeds", "correction", "mask"):
        params.pop(key, None)
    diameter = params.pop("cell_diameter", None) or typical_diameter(labels) or None
    if diameter is None:
        diameter = S.estimate_cell_diameter(image, invert=params.get("invert", False))
    if params.get("pixel_size"):
        diameter_px = diameter / params["pixel_size"]
    else:
        diameter_px = diameter
    # the cells the marks act on, as segment() reads them: under a seed blob, or within a
    # pixel of an erase or paint stroke (strokes are drawn on the membrane)
    near = (corr == 3) | ndi.binary_dilation((corr == 1) | (corr == 2), np.ones((3, 3), bool))
    touched = np.unique(labels[near])
    touched = touched[touched > 0]
    region = marked | np.isin(labels, touched)
    win = _window(region, int(np.ceil(MARGIN_CELLS * diameter_px)), labels.shape)
    old = labels[win]
    new = S.segment(image[win], seeds=old, correction=corr[win], cell_diameter=diameter,
                    **params).astype(np.int64)
    # the new cells of the marks: those under an erase or seed mark, and those lying mostly
    # in the old cells the marks touched (the pieces of a cell split by painted membrane,
    # which is 0 in the new labels)
    inside = np.isin(old, touched)
    area = np.bincount(new.ravel())
    share = np.bincount(new[inside], minlength=len(area))
    new_touched = np.union1d(np.unique(new[corr[win] > 1]), np.nonzero(share * 2 > area)[0])
    new_touched = new_touched[new_touched > 0]
    is_new = np.isin(new, new_touched)
    changed = is_new | inside | marked[win]
    out = old.astype(np.int64)
    top = int(labels.max())
    out[changed & is_new] = new[changed & is_new] + top
    out[changed & (new == 0)] = 0
    # pixels freed by a touched cell that an untouched cell took over: that cell's old number
    rest = changed & ~is_new & (new > 0)
    if rest.any():
        keep = ~changed & (new > 0) & (old > 0)
        pair = np.stack([new[keep], old[keep]], 1)
        uniq, count = np.unique(pair, axis=0, return_counts=True)
        best = {}
        for (n_id, o_id), c in zip(uniq.tolist(), count.tolist(), strict=True):
            if c > best.get(n_id, (0, 0))[0]:
                best[n_id] = (c, o_id)
        ids = np.unique(new[rest])
        lut = {int(i): best[int(i)][1] if int(i) in best else int(i) + top for i in ids}
        vals = new[rest]
        mapped = np.array([lut[int(v)] for v in ids])[np.searchsorted(ids, vals)]
        out[rest] = mapped
    # renumber the new cells compactly after the old maximum
    fresh = np.unique(out[out > top])
    if len(fresh):
        pos = out > top
        out[pos] = top + 1 + np.searchsorted(fresh, out[pos])
    result = labels.copy()
    dtype = labels.dtype if np.issubdtype(labels.dtype, np.integer) else np.int32
    if out.max(initial=0) > np.iinfo(dtype).max:
        dtype = np.int64
        result = result.astype(dtype)
    result[win] = out.astype(dtype)
    return result


def _shifted(mask: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """``mask`` moved by whole pixels (content at (y, x) goes to (y + dy, x + dx))."""
    out = np.zeros_like(mask)
    h, w = mask.shape
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    out[yd, xd] = mask[ys, xs]
    return out


def _successors(lab_a, lab_b, cells, dy: int, dx: int) -> np.ndarray:
    """The cell of ``lab_b`` holding most of each of ``cells`` of ``lab_a`` (shifted)."""
    out = []
    for cell in cells:
        moved = _shifted(lab_a == cell, dy, dx)
        ids, cnt = np.unique(lab_b[moved], return_counts=True)
        keep = ids > 0
        if keep.any() and cnt[keep].max() * 2 >= moved.sum():
            out.append(int(ids[keep][np.argmax(cnt[keep])]))
    return np.unique(out)


def _shared_edge(lab: np.ndarray, cells) -> np.ndarray:
    """Pixels of ``cells`` 4-adjacent to another of them, away from any other cell.

    That is the membrane between the cells, where an erase stroke merges only them.
    """
    inset = np.isin(lab, cells)
    edge = np.zeros(lab.shape, bool)
    dh = inset[:, 1:] & inset[:, :-1] & (lab[:, 1:] != lab[:, :-1])
    dv = inset[1:, :] & inset[:-1, :] & (lab[1:, :] != lab[:-1, :])
    edge[:, 1:] |= dh
    edge[:, :-1] |= dh
    edge[1:, :] |= dv
    edge[:-1, :] |= dv
    # not within a pixel of a third cell: an erase stroke merges every cell it comes near
    others = ndi.binary_dilation((lab > 0) & ~inset, np.ones((3, 3), bool))
    return edge & ~others


def _carry_one(src, lab_a, lab_b, dy: int, dx: int) -> np.ndarray:
    """The marks ``src`` of a frame with labels ``lab_a``, moved onto the next frame."""
    out = _shifted(np.where(src == 2, 0, src), dy, dx)
    strokes, n = ndi.label(src == 2, np.ones((3, 3), bool))
    for k in range(1, n + 1):
        near = ndi.binary_dilation(strokes == k, np.ones((3, 3), bool))
        cells = np.unique(lab_a[near])
        succ = _successors(lab_a, lab_b, cells[cells > 0], dy, dx)
        if len(succ) >= 2:
            out[_shared_edge(lab_b, succ) & (out == 0)] = 2
    return out


def carry_marks(correction, labels, frame: int) -> np.ndarray:
    """Copy the marks of ``frame`` onto the later frames that have none, following the cells.

    Parameters
    ----------
    correction : (T, M, N) ndarray of int
        The marks of every frame. Not modified.
    labels : (T, M, N) ndarray of int
        The labels (before correction), to follow the tissue from frame to frame.
    frame : int
        The frame whose marks are carried.

    Returns
    -------
    (T, M, N) ndarray
        A copy in which every later frame without marks of its own gets the marks of the
        frame before it, moved by the drift of the tissue between the two
        (:func:`segtopo._drift.estimate_drift`, rounded to whole pixels). An erase stroke
        (merge) is redrawn on the membrane between the continuations of the cells it
        merged (the cell of the next frame holding most of each), and is dropped when
        fewer than two of them remain; paint strokes and seeds are moved. Carrying stops
        at the first frame that has marks of its own.
    """
    from segtopo._drift import estimate_drift

    corr = np.array(correction, copy=True)
    for t in range(frame + 1, corr.shape[0]):
        if corr[t].any() or not corr[t - 1].any():
            break
        dy, dx = (int(round(v)) for v in estimate_drift(labels[t - 1], labels[t]))
        corr[t] = _carry_one(corr[t - 1], labels[t - 1], labels[t], dy, dx)
    return corr
