"""What kind of image a file holds: raw intensities, a label image or a membrane mask.

Commands call :func:`require_kind` before they work, so that a label image given to
``segtopo segment`` or a raw image given to ``segtopo measure`` is an error naming what the
file looks like and the command to use, instead of a wrong table with exit code 0.

The test is cheap: it reads the first frame only and looks at a central crop of at most
512 x 512 pixels. It was chosen by measurement on every kind of file the project ships or
reads (``benchmarks/measure_kinds.py`` prints the table below for the files present):

=================================== ============ ========== ========== ==============
file                                 kind         values     flat       regions/value
=================================== ============ ========== ========== ==============
raw uint16 (embryo, wing disc 16)    raw          796-11721  0.01-0.02  > 50
raw uint8 / float (wing disc 8-bit)  raw          161-163    0.14-0.16  > 30
synthetic raw (sample_images)        raw          5901-6491  0.01       > 50
manual / EpiTools / peer labels      labels       90-344     0.89-0.95  1.00-1.03
synthetic labels (0 = membrane)      labels       112-160    0.90-0.92  1.0-1.1
Tissue Analyzer skeleton             membrane     2          0.89       (2 values)
ilastik membrane / interior classes  membrane     2          0.90       (2 values)
=================================== ============ ========== ========== ==============

``flat`` is the fraction of 4-adjacent pixel pairs with equal values; ``regions/value`` the
number of 4-connected regions of equal value per distinct value (about 1 in a label image,
where each value is one cell; many in a raw image, where a value recurs all over it). An
image is a label image when it holds whole numbers, more than 2 values, flat >= 0.5 and
regions/value <= 3; a 2-valued image whose more common value forms several separate regions
of at least 10 px on average is a membrane mask (the rarer value is the membrane; the shipped
masks have 260-640 px regions, a thresholded noisy image 1-8 px); anything else is raw
intensities.

Outside regions. A label image may give the outside of the tissue a label of its own
(label 1 in the embryo's manual labels, per-frame labels in EpiTools' CLabels).
:func:`outside_labels` finds such a label: it covers at least 3 x the median cell, and it
touches the image edge along at least 2 x the square root of its area (a cell cut by the
edge touches it along at most about its diameter, 1.1 x the square root of its area).
Measured on the shipped label images: the embryo's label 1 is 14 x the median cell along
the whole image edge; the EpiTools outside regions are 5-10 x along 13-31 % of the edge;
no cell of the manual, peer-tool, Cellpose-style or synthetic labels comes within reach
(largest at the edge: 2.4 x the median).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

__all__ = ["KINDS", "KindGuess", "classify", "detect_kind", "require_kind", "outside_labels"]

KINDS = ("raw", "labels", "membrane")
"""Kinds of image told apart by :func:`detect_kind`."""

_CROP = 512
_FLAT_LABELS = 0.5
_REGION_PIXELS = 10.0
_THICK = 0.4  # membrane pixels starting a 2 x 2 membrane block: 0-0.3 in skeletons, 0.7 ilastik
_OUTSIDE_AREA = 3.0
_OUTSIDE_EDGE = 2.0


@dataclasses.dataclass(frozen=True)
class KindGuess:
    """The kind of an image and why.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`, or ``"empty"`` for a uniform image (left to the command,
        which finds no cells in it).
    why : str
        What the image looks like, in a few words (used in messages).
    membrane_value : int or None
        For a membrane mask, the value of the membrane pixels.
    thin : bool
        For a membrane mask, True when the membranes are 1-pixel lines (a skeleton, as
        Tissue Analyzer writes), False for a thick mask (a pixel classification).
    """

    kind: str
    why: str
    membrane_value: int | None = None
    thin: bool = False


def _crop(frame: np.ndarray) -> np.ndarray:
    y0 = max(0, (frame.shape[0] - _CROP) // 2)
    x0 = max(0, (frame.shape[1] - _CROP) // 2)
    return frame[y0:y0 + _CROP, x0:x0 + _CROP]


def _pixels_per_region(a: np.ndarray) -> float:
    """Mean size of the 4-connected regions of equal, non-zero value.

    0 is left out: it is the membrane of a label image, 8-connected lines that
    4-connectivity cuts up.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    idx = np.arange(a.size).reshape(a.shape)
    right = (a[:, 1:] == a[:, :-1]) & (a[:, 1:] != 0)
    down = (a[1:, :] == a[:-1, :]) & (a[1:, :] != 0)
    src = np.concatenate([idx[:, :-1][right], idx[:-1, :][down]])
    dst = np.concatenate([idx[:, 1:][right], idx[1:, :][down]])
    graph = coo_matrix((np.ones(src.size, np.int8), (src, dst)), shape=(a.size, a.size))
    n_zero = int(np.count_nonzero(a == 0))
    regions = int(connected_components(graph, directed=False)[0]) - n_zero
    return (a.size - n_zero) / max(regions, 1)


def classify(frame) -> KindGuess:
    """Tell what a 2-D frame holds: raw intensities, a label image or a membrane mask.

    Parameters
    ----------
    frame : (Y, X) ndarray
        One frame (or a 3-D array, of which the first plane is looked at).

    Returns
    -------
    KindGuess

    Examples
    --------
    >>> import numpy as np
    >>> labels = np.repeat(np.repeat(np.arange(1, 17).reshape(4, 4), 8, 0), 8, 1)
    >>> classify(labels).kind
    'labels'
    >>> classify(np.random.default_rng(0).normal(100, 10, (64, 64))).kind
    'raw'
    >>> skeleton = np.zeros((64, 64), np.uint8)
    >>> skeleton[::8] = 255; skeleton[:, ::8] = 255
    >>> g = classify(skeleton); g.kind, g.membrane_value, g.thin
    ('membrane', 255, True)
    """
    a = np.asarray(frame)
    while a.ndim > 2:
        a = a[0]
    a = _crop(a)
    if a.dtype == bool:
        a = a.astype(np.uint8)
    if not np.issubdtype(a.dtype, np.number) or a.size == 0:
        return KindGuess("raw", f"an image of dtype {a.dtype}")
    values, counts = np.unique(a, return_counts=True)
    if values.size == 1:
        return KindGuess("empty", f"a uniform image (every pixel {values[0]:g})")
    if not np.issubdtype(a.dtype, np.integer):
        finite = np.isfinite(a)
        if not finite.all() or not np.array_equal(a, np.round(a)):
            return KindGuess("raw", f"raw intensities (fractional values, dtype {a.dtype})")
    if values.size == 2:
        m = int(np.argmin(counts))
        membrane = a == values[m]
        from scipy import ndimage as ndi

        n_regions = ndi.label(~membrane)[1]
        cell_pixels = (~membrane).sum() / max(n_regions, 1)
        if n_regions >= 3 and cell_pixels < _REGION_PIXELS:
            # the regions between the rarer value are specks, not cells: a thresholded
            # noisy image (binary noise has 1-2 px regions; a skeleton's cells >= 50 px)
            return KindGuess("raw", f"a 2-valued image without cells ({n_regions} regions "
                             f"of {cell_pixels:.1f} px on average between its "
                             f"{values[m]:g} pixels)")
        if n_regions >= 3:
            blocks = membrane[:-1, :-1] & membrane[1:, :-1] & membrane[:-1, 1:] \
                & membrane[1:, 1:]
            thick = blocks.sum() / max(1, membrane.sum())
            thin = bool(thick < _THICK)
            what = ("a membrane skeleton (1-pixel lines" if thin
                    else "a membrane mask (thick membranes, e.g. a pixel classification")
            share = 100 * counts[m] / a.size
            return KindGuess("membrane", f"{what}: 2 values, {values[m]:g} on {share:.0f} % "
                             "of the pixels)", membrane_value=int(values[m]), thin=thin)
        return KindGuess("labels", f"a label image with {int(values.max() > 0)} cell(s)")
    flat = 0.5 * (np.mean(a[:, 1:] == a[:, :-1]) + np.mean(a[1:] == a[:-1]))
    if flat >= _FLAT_LABELS:
        if _pixels_per_region(a) >= _REGION_PIXELS:
            return KindGuess("labels", f"a label image ({values.size} flat regions of one "
                             "integer each)")
    return KindGuess("raw", f"raw intensities ({values.size} grey levels varying from "
                     "pixel to pixel)")


def _first_frame(source, axes):
    from segtopo import io, ngff

    path = Path(source)
    if ngff.is_zarr(path):  # an OME-Zarr store: its first frame, read lazily
        return next(ngff.iter_frames(path, axes=axes, stop=1)), None
    if path.is_dir():
        names = io.find_tissue_analyzer(path)
        if names:
            return None, KindGuess("membrane", "a Tissue Analyzer folder (membrane "
                                   "skeletons)", membrane_value=255, thin=True)
        path = io.list_frame_files(path)[0]
    return next(io.iter_frames(path, axes=axes)), None


def detect_kind(source, *, axes: str | None = None) -> KindGuess:
    """Return what an image file, a folder of frames or an array holds (see :func:`classify`).

    Parameters
    ----------
    source : str, Path or ndarray
        A file or a folder of frames (its first file is looked at); a Tissue Analyzer
        folder is a membrane skeleton.
    axes : str, optional
        Axes override for the file.

    Returns
    -------
    KindGuess
    """
    if isinstance(source, (str, os.PathLike)):
        frame, guess = _first_frame(source, axes)
        return guess if guess is not None else classify(frame)
    return classify(source)


_FIX = {
    # (found, wanted) -> what to do instead; {path} is replaced
    ("labels", "raw"): "it is already segmented: measure it with 'segtopo measure {path} -o "
                       "cells.csv' (or 'segtopo track' for a time-lapse)",
    ("membrane", "raw"): "it is already segmented: measure it with 'segtopo measure {path} -o "
                         "cells.csv'",
    ("raw", "labels"): "segment it first: 'segtopo segment {path} -o labels.tif' (or "
                       "'segtopo run {path} -o out/' to segment and measure)",
    ("membrane", "labels"): "segment it first: 'segtopo segment {path} -o labels.tif' "
                            "(it finds the cells between the membranes)",
}


def require_kind(source, want, *, command: str, axes: str | None = None,
                 guess: KindGuess | None = None) -> KindGuess:
    """Return the kind of ``source``, raising InputError unless it is one of ``want``.

    Parameters
    ----------
    source : str or Path
    want : str or tuple of str
        Accepted kinds.
    command : str
        The command that asks (named in the message with its ``--kind`` override).
    axes : str, optional
    guess : KindGuess, optional
        An earlier answer for ``source``, to avoid reading it twice.

    Raises
    ------
    InputError
        ``"<file>: looks like <what>, not <wanted>; <fix> (or --kind ... to override)"``.
    """
    from segtopo._validate import InputError

    want = (want,) if isinstance(want, str) else tuple(want)
    g = guess if guess is not None else detect_kind(source, axes=axes)
    if g.kind in want or g.kind == "empty":
        return g
    names = {"raw": "a raw membrane image", "labels": "a label image",
             "membrane": "a membrane mask"}
    fix = _FIX.get((g.kind, want[0]), "give the right kind of file")
    raise InputError(
        f"{os.fspath(source)}: looks like {g.why}, not {names[want[0]]} as "
        f"'segtopo {command}' needs; {fix.format(path=os.fspath(source))} "
        f"(or --kind {want[0]} if it really is one)"
    )


def outside_labels(labels, *, background: int = 0) -> list[tuple[int, str]]:
    """Labels that look like the outside of the tissue rather than a cell.

    A label covering at least 3 x the median cell and touching the image edge along at
    least 2 x the square root of its area (see the module docstring for the measurements).

    Parameters
    ----------
    labels : (Y, X) ndarray of int
        0 = membrane / background.
    background : int
        A label already known to be outside (not reported again).

    Returns
    -------
    list of (label, description)
        Largest first; empty when none.

    Examples
    --------
    >>> import numpy as np
    >>> lab = np.repeat(np.repeat(np.arange(2, 38).reshape(6, 6), 10, 0), 10, 1)
    >>> lab = np.pad(lab, 6, constant_values=1)   # a frame of label 1 around 36 cells
    >>> outside_labels(lab)[0][0]
    1
    >>> outside_labels(lab[6:-6, 6:-6])
    []
    >>> outside_labels(np.where(lab == 1, 2**40, lab))[0][0]   # large ids are fine
    1099511627776
    """
    lab = np.asarray(labels)
    if lab.ndim != 2 or lab.size == 0 or not np.issubdtype(lab.dtype, np.integer):
        return []
    flat = lab.ravel()
    if flat.min() < 0:
        return []
    values = None
    if flat.max() > 2**24:  # large ids: count over the values present, not up to the largest
        values, flat = np.unique(flat, return_inverse=True)
        lab = flat.reshape(lab.shape)
        background = int(np.searchsorted(values, background)) if background in values else -1
    area = np.bincount(flat)
    edge = np.concatenate([lab[0], lab[-1], lab[1:-1, 0], lab[1:-1, -1]])
    on_edge = np.bincount(edge, minlength=area.size)
    ids = np.nonzero(area)[0]
    ids = ids[((ids if values is None else values[ids]) != 0) & (ids != background)]
    if ids.size < 4:
        return []
    median = float(np.median(area[ids]))
    big = ids[(area[ids] >= _OUTSIDE_AREA * median)
              & (on_edge[ids] >= _OUTSIDE_EDGE * np.sqrt(area[ids]))]
    big = big[np.argsort(-area[big], kind="stable")]
    name = (lambda i: int(i)) if values is None else (lambda i: int(values[i]))
    return [(name(i), f"{100 * area[i] / lab.size:.1f} % of the image, "
             f"{area[i] / median:.0f} x the median cell, along "
             f"{100 * on_edge[i] / edge.size:.0f} % of the image edge") for i in big]
