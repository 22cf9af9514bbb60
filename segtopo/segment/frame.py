"""Segmentation of one image, :func:`segment`.

Checks the options, then runs the steps of :mod:`segtopo.segment` in order (watershed
core, corrections, slivers, vertices, edge fragments, lines).

Imports: the ground floor (``segtopo._validate``) and the step modules of
``segtopo.segment`` (``_shared``, ``diameter``, ``watershed``, ``corrections``, ``slivers``,
``vertices``); never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import pandas as pd

from segtopo._validate import (
    InputError,
    check_image,
    check_labels,
    check_positive,
    check_same_shape,
)
from segtopo.segment._shared import _blur, _relabel_sequential, _to_pixels
from segtopo.segment.corrections import _apply_corrections, _check_correction
from segtopo.segment.diameter import estimate_cell_diameter
from segtopo.segment.slivers import _split_edge_slivers, _split_needed_slivers
from segtopo.segment.vertices import _resolve_vertices, _vertex_decisions
from segtopo.segment.watershed import (
    _FINE_REL,
    _LINE_FRAC,
    _RIDGE_WIDTH_SLACK,
    _add_lines,
    _auto_seeds,
    _band_watershed,
    _block_expand,
    _block_reduce,
    _boundary_contrast,
    _coarse_factor,
    _contrast_to_noise,
    _cores,
    _drop_edge_fragments,
    _flat_crop,
    _flatten,
    _membrane_width,
    _merge_flat,
    _merge_weak,
    _open_lines,
    _restore_vanished,
    _ridge_map,
    _spots,
)

_SMOOTH_REL = 12  # smoothing sigma = diameter / _SMOOTH_REL on clean images ...
_SMOOTH_REL_NOISY = 10  # ... and diameter / _SMOOTH_REL_NOISY on noisy ones:
_CNR_NOISY, _CNR_CLEAN = 6.0, 10.0  # contrast-to-noise ratios of the two ends (linear between)
_TOTAL_REL = 6.44  # smoothing and membrane width add up to at most diameter / _TOTAL_REL
_TOTAL_REL_NOISY = 7.75  # ... on noisy images, less the width a sharp membrane reads


def segment(
    image,
    *,
    cell_diameter: float | None = None,
    pixel_size: float | None = None,
    invert: bool = False,
    smoothing: float | None = None,
    h: float = 0.15,
    merge_threshold: float = 0.3,
    merge_shape: bool | None = None,
    puncta: bool | None = None,
    seeds=None,
    mask=None,
    correction=None,
    min_area: float | None = None,
    edge_fragments: float = 0.2,
    edge_slivers: bool | Literal["interior"] | None = None,
    watershed_line: bool = False,
    resolve_vertices: bool = False,
    return_vertices: bool = False,
) -> np.ndarray | tuple[np.ndarray, pd.DataFrame]:
    """Segment a membrane image into cells with a seeded watershed.

    Parameters
    ----------
    image : (M, N) ndarray of uint8, uint16, int or float
        Membrane image, bright membranes on darker cells (see ``invert``).
        Not modified; any numeric dtype works, no rescaling is needed.
    cell_diameter : float, optional
        Typical cell diameter, in pixels (in microns when ``pixel_size`` is
        given). Estimated from the image when omitted
        (:func:`estimate_cell_diameter`). All scales below derive from it.
    pixel_size : float, optional
        Microns per pixel. When given, ``cell_diameter`` and ``smoothing`` are
        in microns and ``min_area`` in square microns.
    invert : bool
        The image has dark membranes on bright cells.
    smoothing : float, optional
        Gaussian sigma of the smoothing before seeding (pixels, or microns with
        ``pixel_size``); default ``cell_diameter / 10`` to ``/ 12`` from the image's
        contrast-to-noise ratio, less for wide membranes (on noisy images only for the
        width beyond a sharp membrane's) and, on clean images, where the dimmest
        membranes are far dimmer than the typical one (steps 2-3 of the package
        documentation; ``merge_threshold`` is then lowered too); at least 0.7 px.
    h : float
        Seed depth (h-minima) in units of the local membrane contrast: minima
        of the smoothed image less deep than ``h`` do not start a cell.
        Larger values merge more, smaller values split more.
    merge_threshold : float
        Neighbouring regions are merged when their shared boundary rises above
        their interiors by less than this fraction of the median boundary
        contrast of the image (so it adapts to stain and smoothing). 0 disables
        merging.
    merge_shape : bool or None
        None (default): True for one image, False in :func:`segment_stack` (below).
        True: a weak boundary is merged only when its two regions make a
        convex union, as the two halves of a cell split by noise do; two cells meeting at
        three-fold vertices make a union pinched where their membrane ends, so a dim
        stretch of membrane keeps its two cells (family benchmark, README). False: every
        weak boundary merges (the rule :func:`segment_stack` keeps: in a movie the shape
        test lets a faint junction be merged in one frame and not the next, which the
        tracker reads as divisions).
    puncta : bool or None
        None (default): True for one image, False in :func:`segment_stack`. True: bright
        blobs shorter than 0.3 x ``cell_diameter`` in every direction (cytoplasmic
        puncta, vesicles) are cut down to their surroundings before seeding, by the union
        of linear openings; membranes, lines longer than that, are kept. Without it a
        punctum or a chain of them splits its cell (family benchmark ``puncta``: cell F1
        0.806 -> 0.837, README). And, with ``merge_shape``, compact bright spots off the
        membrane network (:func:`segtopo.segment.watershed._spots`) do not count as
        membrane when the fine pass decides which of its boundaries have none under them,
        so a cell cut across a punctum is made whole again (0.863 -> 0.897; the embryo
        frames unchanged). Off in movies until it is measured on tracking.
    seeds : (M, N) ndarray of int, optional
        User seed labels (0 = none); each positive label grows into one cell.
        Replaces the automatic seeds; merging of weak boundaries is then off.
        Seeds are placed on the coarse grid (``cell_diameter // 10`` px), so
        two seeds must be at least that far apart.
    mask : (M, N) ndarray of bool, optional
        Tissue mask; pixels outside it (False / 0) are background 0.
    correction : (M, N) ndarray of int, optional
        Manual-correction mask: 0 no change, 1 paint membrane (split), 2 erase
        membrane (merge the cells a stroke touches), 3 seed (each blob becomes
        exactly one cell). See the package documentation.
    min_area : float, optional
        Regions smaller than this (pixels, or square microns with
        ``pixel_size``) are merged into their neighbour across the weakest
        boundary; default 10 % of the area of a disc of ``cell_diameter``.
        Corrections are applied afterwards and are never undone.
    edge_fragments : float
        Cells cut by the image edge whose area is below this fraction of the
        median cell area (and which are at least 5 px thick) become background
        0; their neighbours then count as border cells. 0 keeps every fragment.
    edge_slivers : bool, "interior" or None
        Give their own label to slivers of cells mostly outside the field of view:
        strips 2 px to ``cell_diameter / 4`` deep between a membrane and the image edge
        (step 6 of the package documentation). ``"interior"``: only the slivers that
        touch an interior cell (one meeting the image edge along at most a third of
        ``cell_diameter`` px, at a corner), whose
        neighbour count needs them; a sliver between cut cells changes no count that is
        kept, shows too little to tell a cell from the blur beyond a membrane, and goes
        back to its cell (the embryo's annotator draws those as outside). True: every
        sliver. False: none. None (default): ``"interior"`` here, True in
        :func:`segment_stack` (the rule its tracking figures were measured with). Not done
        with user ``seeds``, nor for cells that a correction mark touches.
    watershed_line : bool
        False (default): cells touch directly. True: cells are separated by
        1-pixel membrane lines of label 0.
    resolve_vertices : bool
        Re-decide contacts of 1-2 pixels at four-cell vertices from the sub-pixel
        position of the four edges around them (step 8 of the package documentation):
        the contact is removed when the image shows no edge between the two cells,
        and the other pair of cells is made to touch when its edge is resolved.
        Off by default (at a signal-to-noise ratio of 4 it gains 1.6 points of exact
        polygon classes on synthetic tissues, leaves the embryo F1 unchanged but moves
        its CEDH away from the manual one, L1 0.054 / 0.037 -> 0.063 / 0.050; about 1 s
        per 10,000 cells).
    return_vertices : bool
        Also return what the image says at the four-cell vertices the labels draw with a
        contact of 1-2 pixels (:func:`segtopo.segment.vertices._vertex_decisions`): a
        table with :data:`segtopo._columns.VERTEX_COLUMNS`, one row per vertex, which
        ``topology.cell_table(labels, vertices=...)`` uses to flag only the vertices the
        image does not resolve, and which ``segtopo segment`` stores in the label TIFF
        (:func:`segtopo.io.write_labels`). Empty with ``watershed_line``.

    Returns
    -------
    labels : (M, N) ndarray of int32
        0 = membrane / background, cells numbered 1..n.
    vertices : DataFrame
        Only with ``return_vertices``.

    Raises
    ------
    InputError
        Bad image, option, seed image, mask or correction mask.

    Examples
    --------
    >>> import numpy as np
    >>> yy, xx = np.mgrid[0:120, 0:150]
    >>> image = ((yy % 30 < 2) | (xx % 30 < 2)).astype(np.uint8) * 200
    >>> labels = segment(image, cell_diameter=30)
    >>> labels.dtype, labels.shape, int(labels.max())
    (dtype('int32'), (120, 150), 20)
    """
    options = locals()
    want = options.pop("return_vertices")
    labels, (_, _, lines) = _segment_image(**options)
    if not want:
        return labels
    raw = np.asarray(image, dtype=np.float32)
    if lines:  # no direct contacts: nothing to decide
        return labels, _vertex_decisions(np.zeros((1, 1), np.int32), raw[:1, :1], 3.0)
    return labels, _vertex_decisions(labels, -raw if invert else raw, _label_diameter(labels))


def _label_diameter(labels: np.ndarray) -> float:
    """Diameter (px) of a disc of the median cell area of ``labels``."""
    area = np.bincount(labels.ravel())[1:]
    area = area[area > 0]
    return float(2.0 * np.sqrt(np.median(area) / np.pi)) if area.size else 3.0


def _segment_image(
    image, *, cell_diameter, pixel_size, invert, smoothing, h, merge_threshold, merge_shape,
    puncta, seeds, mask, correction, min_area, edge_fragments, edge_slivers, watershed_line,
    resolve_vertices,
):
    """:func:`segment` (same arguments, all given), returning ``(labels, ridge)``.

    ``ridge`` is ``(g, r, lines)``: the fine-pass ridge map, the core radius of the fine
    pass and the ``watershed_line`` option, which :func:`segment_stack` reuses to split
    mitotic daughters on the same membranes.
    """
    image = check_image(image, name="image")
    if image.dtype == bool:
        image = image.astype(np.uint8)
    if np.issubdtype(image.dtype, np.floating) and not np.all(np.isfinite(image)):
        raise InputError("image has NaN or infinite pixels; replace them (e.g. np.nan_to_num)")
    if pixel_size is not None:
        pixel_size = check_positive(pixel_size, name="pixel_size")
    if cell_diameter is not None:
        cell_diameter = _to_pixels(check_positive(cell_diameter, name="cell_diameter"), pixel_size)
    if smoothing is not None:
        smoothing = _to_pixels(
            check_positive(smoothing, name="smoothing", allow_zero=True), pixel_size
        )
    if min_area is not None:
        min_area = _to_pixels(
            check_positive(min_area, name="min_area", allow_zero=True), pixel_size, power=2
        )
    h = check_positive(h, name="h", allow_zero=True)
    merge_threshold = check_positive(merge_threshold, name="merge_threshold", allow_zero=True)
    edge_fragments = check_positive(edge_fragments, name="edge_fragments", allow_zero=True)
    if merge_shape is None:
        merge_shape = True
    elif not isinstance(merge_shape, bool | np.bool_):
        raise InputError(f"merge_shape must be True, False or None, got {merge_shape!r}")
    if puncta is None:
        puncta = True
    elif not isinstance(puncta, bool | np.bool_):
        raise InputError(f"puncta must be True, False or None, got {puncta!r}")
    if edge_slivers is None:
        edge_slivers = "interior"
    elif not (isinstance(edge_slivers, bool | np.bool_)
              or (isinstance(edge_slivers, str) and edge_slivers == "interior")):
        raise InputError(
            f"edge_slivers must be True, False or 'interior', got {edge_slivers!r}")
    if seeds is not None:
        seeds = check_labels(seeds, name="seeds")
        check_same_shape(image, seeds, name_a="image", name_b="seeds")
    if mask is not None:
        mask = check_image(mask, name="mask")
        check_same_shape(image, mask, name_a="image", name_b="mask")
        mask = mask.astype(bool)
    corr = None if correction is None else _check_correction(correction, image.shape)

    f = image.astype(np.float32)  # a copy: the input is never touched
    if invert:
        f = -f
    if float(f.max()) == float(f.min()):
        raise InputError(
            "image is constant; there are no membranes to segment (check the channel / frame)"
        )
    diameter = cell_diameter if cell_diameter is not None else estimate_cell_diameter(f)
    diameter = float(max(diameter, 3.0))
    fn = _flat_crop(f, diameter)
    width = _membrane_width(f, diameter, fn)  # also widens the fine pass's ridge map
    cnr = np.inf
    if smoothing is None:
        cnr = _contrast_to_noise(f, diameter, fn)
        sigma = diameter / _smoothing_rel(cnr)
        # the membrane's own blur adds to the smoothing: together at most D / _TOTAL_REL
        room = (diameter / _TOTAL_REL) ** 2 - width**2
        # on noisy images the width a sharp membrane reads (the ridge map's slack) does
        # not count, the total is tighter: noise needs the smoothing more than a blur
        noisy = (diameter / _TOTAL_REL_NOISY) ** 2 - (width**2 - _RIDGE_WIDTH_SLACK**2)
        room = max(room, (1.0 - _cleanness(cnr)) * noisy)
        sigma = max(0.7, min(sigma, np.sqrt(max(room, 0.0))))
    else:
        sigma = smoothing
    if min_area is None:
        min_area = 0.1 * np.pi * diameter**2 / 4.0
    return _segment(
        f,
        diameter=diameter,
        sigma=sigma,
        h=h,
        merge_threshold=merge_threshold,
        merge_shape=bool(merge_shape),
        puncta=bool(puncta),
        min_area=min_area,
        seeds=seeds,
        mask=mask,
        corr=corr,
        edge_fragments=edge_fragments,
        lines=watershed_line,
        vertices=resolve_vertices,
        adapt=smoothing is None,
        width=width,
        clean=_cleanness(cnr),
        slivers=(edge_slivers if isinstance(edge_slivers, str) else bool(edge_slivers))
        if seeds is None else False,
    )


def _smoothing_rel(cnr: float) -> float:
    """Cell diameters per smoothing sigma of the coarse pass, from the contrast-to-noise ratio.

    Noisy images need more smoothing before the h-minima, or noise splits cells; clean
    ones less, or small cells among large ones merge. Chosen on the family benchmark and
    the embryo frames together (``benchmarks/bench_segment_family.py``, README).
    """
    t = _cleanness(cnr)
    return float(_SMOOTH_REL_NOISY + t * (_SMOOTH_REL - _SMOOTH_REL_NOISY))


def _cleanness(cnr: float) -> float:
    """How clean an image is, from its contrast-to-noise ratio: 0 to 1.

    0 at ``_CNR_NOISY`` and below, 1 at ``_CNR_CLEAN`` and above, linear between.
    """
    return float(np.clip((cnr - _CNR_NOISY) / (_CNR_CLEAN - _CNR_NOISY), 0.0, 1.0))


_DIM_LOW, _DIM_HIGH = 0.52, 0.58  # weakest-decile boundary / typical boundary: the ramp
_DIM_MERGE = 2 / 3  # the merge threshold's factor at the low end of the ramp
_DIM_FLOOR = 0.7  # ... where the coarse smoothing falls to this (coarse pixels)


def _dim_boundaries(lab: np.ndarray, fs: np.ndarray) -> float:
    """How dim the dimmest membranes are, against the typical one.

    The 10th percentile of the coarse boundaries' contrast over their median (1 when there
    are too few boundaries to tell).
    """
    contrast = _boundary_contrast(lab, fs)[2]
    typical = float(np.median(contrast)) if len(contrast) >= 20 else 0.0
    if typical <= 0:
        return 1.0
    return float(np.percentile(contrast, 10)) / typical


def _dim_ramp(dim: float) -> float:
    """Share of the contrast-chosen smoothing kept (1) or given up for the floor (0).

    From :func:`_dim_boundaries`: 0 at ``_DIM_LOW`` and below, 1 at ``_DIM_HIGH`` and above.
    """
    return float(np.clip((dim - _DIM_LOW) / (_DIM_HIGH - _DIM_LOW), 0.0, 1.0))


def _segment(
    f, *, diameter, sigma, h, merge_threshold, min_area, seeds, mask, corr, edge_fragments, lines,
    vertices=False, slivers=False, merge_shape=True, puncta=False, adapt=False, width=0.0,
    clean=1.0,
):
    """The pipeline of :func:`segment` on a validated float32 image: ``(labels, ridge)``."""
    from skimage.segmentation import watershed

    shape = f.shape
    fn = _flatten(f, diameter)
    # coarse pass: find the cells on a grid where they are 10-20 pixels across
    k = _coarse_factor(diameter)
    mask_c = None if mask is None else _block_reduce(mask.view(np.uint8), k, "max") > 0

    def coarse(sigma, mt=merge_threshold):
        fs = _blur(_block_reduce(fn, k), max(0.7, sigma / k))
        if puncta:
            fs = _open_lines(fs, round(_LINE_FRAC * diameter / k))
        if seeds is not None:
            markers = _block_reduce(_relabel_sequential(seeds), k, "max")
        else:
            markers = _auto_seeds(fs, h)
        if mask_c is not None:
            markers = np.where(mask_c, markers, 0)
            fs = fs.copy()
            fs[~mask_c] = float(fs.max())
        lab = watershed(fs, markers, mask=mask_c).astype(np.int32, copy=False)
        if seeds is None:
            lab = _merge_weak(lab, fs, mt, min_area / k**2, shape=merge_shape)
        return lab, fs

    lab, fs = coarse(sigma)
    if adapt and seeds is None:
        # membranes much dimmer than the typical one in places: the smoothing that suits
        # the typical membrane erases the dim ones, and their two cells share one seed
        # ... on clean images only: in noise, the dimmest boundaries read dim whatever the
        # membranes, and less smoothing and merging split cells (`_cleanness`)
        t = 1.0 - clean * (1.0 - _dim_ramp(_dim_boundaries(lab, fs)))
        low = _DIM_FLOOR * k  # the floor of the coarse smoothing, in pixels
        if t < 1 and sigma > low:
            # ... and merging must spare them: a lower threshold (noise splits read near 0)
            lab, fs = coarse(low + t * (sigma - low),
                             mt=merge_threshold * (_DIM_MERGE + t * (1 - _DIM_MERGE)))
    lab = _block_expand(lab, k, shape)
    if mask is not None:
        lab = np.where(mask, lab, 0)
    # fine pass: re-draw every boundary at full resolution, on a lightly smoothed image
    g = _ridge_map(fn, diameter, width)
    r = max(1, round(diameter / _FINE_REL)) + k // 2
    cores = _cores(lab, r)
    lab = _band_watershed(g, _restore_vanished(lab, cores), mask)
    if merge_shape and seeds is None:
        # false splits the fine pass shows with no membrane; a bright punctum on the
        # boundary is no membrane either (off the ridge network), and does not count
        gm = np.where(_spots(fn, diameter, k), np.minimum(g, 0), g) if puncta else g
        lab = _merge_flat(lab, gm)
    paint = None
    if corr is not None and corr.any():
        # corrections act on the cells the user saw; only what they free is flooded again
        lab, paint, erase = _apply_corrections(lab, corr)
        g[erase] = float(g.min())
        g[paint] = float(g.max()) + 1.0
        lab = _band_watershed(g, lab, mask)
    if mask is not None:
        lab[~mask] = 0
    if slivers:
        keep = None if corr is None else np.unique(lab[corr != 0])
        split = _split_needed_slivers if slivers == "interior" else _split_edge_slivers
        lab = split(lab, g, diameter, keep)
    if vertices:
        lab = _resolve_vertices(lab, g, diameter)
    if edge_fragments > 0:
        lab = _drop_edge_fragments(lab, edge_fragments)
    if lines:
        lab = _add_lines(lab)
    if paint is not None:
        lab[paint] = 0
    return _relabel_sequential(lab), (g, r, lines)


def _segment_defaults() -> dict:
    """The options of :func:`segment` with their defaults (its signature is the one source)."""
    import inspect

    return {k: p.default for k, p in inspect.signature(segment).parameters.items()
            if p.kind is p.KEYWORD_ONLY and k != "return_vertices"}
