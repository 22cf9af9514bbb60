"""The watershed core of :mod:`segtopo.segment` (steps 1-3, 5 and 7 of its documentation).

Contrast flattening, the coarse grid, h-minima seeds, merging of weak boundaries, the
fine-pass ridge map and band watershed, edge fragments and watershed lines.

Imports: ``segtopo.segment._shared`` only; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage as ndi

from segtopo.segment._shared import _blur, _contact_pairs, _merge_groups, _pieces, _smooth

_COARSE_CELL = 10  # cells are at least this many coarse pixels across

_FINE_REL = 24  # fine-pass core erosion = diameter / _FINE_REL
_RIDGE_REL = 18  # fine-pass ridge map: Gaussian of sigma diameter / _RIDGE_REL ...
_SURROUND_REL = 7  # ... minus its surround, a Gaussian of sigma diameter / _SURROUND_REL


def _flatten(f: np.ndarray, diameter: float) -> np.ndarray:
    """Background-subtracted, contrast-normalised image (float32, local RMS = 1)."""
    bg = _smooth(f, diameter)
    g = f - bg
    rms = np.sqrt(np.maximum(_smooth(g * g, diameter), 0))
    floor = max(float(np.median(rms)) * 0.05, np.finfo(np.float32).tiny)
    g /= np.maximum(rms, floor)
    return g


_CNR_CROP = 512  # the contrast-to-noise ratio is measured on at most a central crop this big


def _flat_crop(f: np.ndarray, diameter: float) -> np.ndarray:
    """The central ``_CNR_CROP`` square of an image, flattened: what the two probes below read."""
    h, w = f.shape
    y0, x0 = max(0, (h - _CNR_CROP) // 2), max(0, (w - _CNR_CROP) // 2)
    return _flatten(f[y0 : y0 + _CNR_CROP, x0 : x0 + _CNR_CROP], diameter)


def _contrast_to_noise(f: np.ndarray, diameter: float, fn: np.ndarray | None = None) -> float:
    """Membrane contrast over pixel noise of an image, measured in its flattened form.

    On a central crop: the noise is the robust spread of the flattened image minus its
    3 x 3 mean over the darker 40 % of pixels (cytoplasm, where the signal is smooth),
    the contrast is its 95th percentile (membrane) minus its median. It reads 5-6 on
    synthetic images of SNR 2-4 (the flattening caps it there), 8.8 at SNR 8, 15 at
    SNR 16, 14 on the embryo frames and 20-100 on the wing-disc movies.
    """
    fn = _flat_crop(f, diameter) if fn is None else fn  # fn: _flat_crop, when already made
    low = fn < np.percentile(fn, 40)
    r = (fn - cv2.blur(fn, (3, 3)))[low]
    noise = 1.4826 * float(np.median(np.abs(r - np.median(r)))) / np.sqrt(8 / 9)
    contrast = float(np.percentile(fn, 95) - np.median(fn))
    return contrast / noise if noise > 0 else np.inf


_WIDTH_SIGMA = 1.5  # the membrane width is read from the Hessian of the image smoothed this much


def _membrane_width(f: np.ndarray, diameter: float, fn: np.ndarray | None = None) -> float:
    """Gaussian width (sigma, px) of the membrane profile: the PSF and the membrane itself.

    On the central crop of :func:`_contrast_to_noise`, flattened and smoothed by
    ``_WIDTH_SIGMA``: at the ridge pixels (brightest 8 %, curving down across), a
    Gaussian profile of width ``S`` has height / curvature ``= -S**2``; the median of that
    over the ridges, less the smoothing's own ``_WIDTH_SIGMA**2``. It reads 1.3-1.6 px on
    synthetic images of PSF sigma 1 (1-px membranes; 1.7 for 4-px ones), 2.0 at PSF 2,
    2.5 at PSF 3 (it reads wide profiles short) and 1.85 on the embryo frames.
    """
    fn = _flat_crop(f, diameter) if fn is None else fn
    fs = _blur(fn, _WIDTH_SIGMA)
    across, _ = _curvatures(fs)
    ridge = (fs > np.percentile(fs, 92)) & (across < 0)
    if not ridge.any():
        return 0.0
    s2 = float(np.median((fs - np.median(fs))[ridge] / -across[ridge]))
    return float(np.sqrt(max(s2 - _WIDTH_SIGMA**2, 0.0)))


def _curvatures(fs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two eigenvalues of the Hessian of ``fs`` per pixel, ``(lower, higher)``.

    On a bright ridge the lower one is the curvature across it (strongly negative) and the
    higher one about 0; on a compact bright spot both are strongly negative.
    """
    gy, gx = np.gradient(fs)
    gyy, gyx = np.gradient(gy)
    _, gxx = np.gradient(gx)
    mean = 0.5 * (gxx + gyy)
    spread = np.sqrt(0.25 * (gxx - gyy) ** 2 + gyx**2)
    return mean - spread, mean + spread


def _coarse_factor(diameter: float) -> int:
    """Block size of the coarse grid: cells are 10-20 coarse pixels across (at most 4)."""
    return int(max(1, min(4, diameter // _COARSE_CELL)))


def _block_reduce(img: np.ndarray, k: int, how: str = "mean") -> np.ndarray:
    """Reduce ``img`` by ``k x k`` blocks (edge-padded to a multiple of ``k``)."""
    if k == 1:
        return img
    h, w = img.shape
    ph, pw = -h % k, -w % k
    if ph or pw:
        img = np.pad(img, ((0, ph), (0, pw)), mode="edge")
    blocks = img.reshape(img.shape[0] // k, k, img.shape[1] // k, k)
    if how == "mean":
        return blocks.mean(axis=(1, 3), dtype=np.float32)
    return blocks.max(axis=(1, 3))


def _block_expand(img: np.ndarray, k: int, shape) -> np.ndarray:
    if k == 1:
        return img
    return np.repeat(np.repeat(img, k, axis=0), k, axis=1)[: shape[0], : shape[1]]


_LINE_FRAC = 0.3  # puncta filter: bright structures shorter than this x the diameter go
_LINE_ANGLES = 8  # ... in every one of this many directions


def _open_lines(fs: np.ndarray, length: int) -> np.ndarray:
    """Bright blobs removed, bright lines kept: the union of linear openings of ``fs``.

    The maximum over ``_LINE_ANGLES`` directions of a grey opening by a line segment of
    ``length`` px. A membrane is a line longer than that in one direction and survives;
    a cytoplasmic punctum is compact, shorter than the segment in every direction, and is
    cut down to its surroundings, so it no longer splits its cell into two basins. The
    passes of the membranes (their dimmest points, where h-minima and merging decide)
    are kept: the segment along the membrane has its minimum there.
    """
    n = max(3, int(length) | 1)
    c = n // 2
    out = None
    for a in np.arange(_LINE_ANGLES) * np.pi / _LINE_ANGLES:
        ker = np.zeros((n, n), np.uint8)
        dx, dy = c * np.cos(a), c * np.sin(a)
        cv2.line(ker, (round(c - dx), round(c - dy)), (round(c + dx), round(c + dy)), 1)
        o = cv2.morphologyEx(fs, cv2.MORPH_OPEN, ker, borderType=cv2.BORDER_REPLICATE)
        out = o if out is None else np.maximum(out, o, out=out)
    return out


_SPOT_SIGMA = 1.2  # px: the puncta detector reads the Hessian of the image smoothed this much
_SPOT_DEPTH = 0.25  # a spot curves down both ways by more than this x a membrane's across
_SPOT_RIDGE = 0.5  # ridge pixels: curving down across by more than this x a membrane's ...
_SPOT_PIECE = 0.6  # ... a spot off the network: its ridge piece under this x diameter**2 / 4 px
_SPOT_LINE = 0.7  # ... and no line of this x the diameter through it stays bright ...
_SPOT_LEVEL = 0.5  # ... above this share of the way from cytoplasm to membrane
_SPOT_GROW = 2  # px the spots are widened by


def _spots(fn: np.ndarray, diameter: float, k: int) -> np.ndarray:
    """Compact bright spots off the membrane network (cytoplasmic puncta): a mask.

    A spot curves down in both directions (both Hessian eigenvalues of the image smoothed
    by ``_SPOT_SIGMA`` below ``-_SPOT_DEPTH`` x the typical curvature across a membrane, its
    5th percentile); a membrane only across. Of those, kept are the ones off the ridge
    network: the connected piece of spot and ridge pixels is small (a bead on a membrane,
    a three-fold vertex, joins the long membranes around it), and no line of ``_SPOT_LINE``
    x the diameter through the spot stays brighter than halfway to the membrane level (the
    union of linear openings, on the coarse grid of factor ``k``: a membrane bead keeps
    the line along its membrane). Widened by ``_SPOT_GROW`` px.
    """
    s = _blur(fn, _SPOT_SIGMA)
    across, along = _curvatures(s)
    typical = -float(np.percentile(across[::2, ::2], 5))  # a quarter of the pixels is plenty
    spot = along < -_SPOT_DEPTH * typical
    if typical <= 0 or not spot.any():
        return np.zeros(fn.shape, bool)
    piece, _ = ndi.label(spot | (across < -_SPOT_RIDGE * typical))
    small = np.bincount(piece.ravel()) < _SPOT_PIECE * diameter**2 / 4
    small[0] = False
    spot &= small[piece]
    blobs, n = ndi.label(spot)
    if n == 0:
        return spot
    opened = _open_lines(_block_reduce(s, k), round(_SPOT_LINE * diameter / k))
    lo, hi = np.percentile(opened, [30, 95])
    yy, xx = np.nonzero(spot)  # few pixels: the brightest line through each, per blob
    level = np.full(n + 1, -np.inf, np.float32)
    np.maximum.at(level, blobs[yy, xx], opened[yy // k, xx // k])
    spot = (level < lo + _SPOT_LEVEL * (hi - lo))[blobs] & spot
    size = 2 * _SPOT_GROW + 1
    return cv2.dilate(spot.view(np.uint8), np.ones((size, size), np.uint8)) > 0


def _auto_seeds(fs: np.ndarray, h: float) -> np.ndarray:
    """Seeds: the h-minima of the smoothed, contrast-normalised image, one label per blob."""
    from skimage.morphology import h_minima

    if h > 0:
        low = h_minima(fs, h).astype(bool)
    else:
        from skimage.morphology import local_minima

        low = local_minima(fs)
    seeds, _ = ndi.label(low, structure=np.ones((3, 3)))
    return seeds.astype(np.int32, copy=False)


_RIDGE_WIDTH_SLACK = 1.6  # px of membrane width (sigma) the fine pass's centre ignores


def _ridge_map(fn: np.ndarray, diameter: float, width: float = 0.0) -> np.ndarray:
    """Membrane ridge map of the fine pass: a scale-matched difference of Gaussians.

    The membrane smoothed at ``diameter / 18`` (about the width of a blurred 1-px
    membrane at 20-px cells) minus its surround at ``diameter / 7``. Subtracting the
    surround removes what a plain blur keeps: the different cytoplasm levels of
    neighbouring cells (which shift a boundary towards the darker cell) and the halo
    of the bright four-cell vertices; what is left peaks on the membrane centreline.
    A membrane wider than that (``width``, the Gaussian sigma of its profile from
    :func:`_membrane_width`) widens both, centre to ``sqrt(width**2 - 1.6**2)`` when that
    is larger, surround in proportion: a centre far narrower than a blurred membrane
    follows the noise along its flat top (family benchmark, PSF sigma 3 px on 20-px
    cells: F1 0.984 -> 0.991; the embryo frames, 1.85 px, are left as they were).
    """
    centre = max(0.7, diameter / _RIDGE_REL)
    surround = max(1.5, diameter / _SURROUND_REL)
    wide = np.sqrt(max(width**2 - _RIDGE_WIDTH_SLACK**2, 0.0))
    if wide > centre:
        centre, surround = wide, surround * wide / centre
    g = _blur(fn, centre)
    g -= _blur(fn, surround)
    return g


def _cores(lab: np.ndarray, r: int) -> np.ndarray:
    """Each region eroded by ``r`` px (square): pixels whose neighbourhood holds one label."""
    kernel = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    top = int(lab.max(initial=0))
    if top < 2**24:  # exact in float32, which OpenCV filters fast
        lf = lab.astype(np.float32)
        same = cv2.dilate(lf, kernel, borderType=cv2.BORDER_REPLICATE) == cv2.erode(
            lf, kernel, borderType=cv2.BORDER_REPLICATE
        )
    else:
        same = ndi.maximum_filter(lab, 2 * r + 1) == ndi.minimum_filter(lab, 2 * r + 1)
    return np.where(same, lab, 0).astype(np.int32, copy=False)


def _restore_vanished(lab: np.ndarray, cores: np.ndarray) -> np.ndarray:
    """Give back their whole region to the cells the erosion removed (small or thin)."""
    top = int(lab.max(initial=0))
    if top == 0:
        return cores
    had = np.bincount(lab.ravel(), minlength=top + 1) > 0
    kept = np.bincount(cores.ravel(), minlength=top + 1) > 0
    gone = had & ~kept
    gone[0] = False
    if not gone.any():
        return cores
    back = gone[lab]
    return np.where(back, lab, cores)


def _band_watershed(g: np.ndarray, cores: np.ndarray, mask=None) -> np.ndarray:
    """Flood the pixels between the cores (only there: the cores keep their labels)."""
    from skimage.segmentation import watershed

    free = cores == 0
    if mask is not None:
        free &= mask
    band = cv2.dilate(free.view(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    if mask is not None:
        band &= mask
    out = watershed(g, np.where(band, cores, 0), mask=band)
    return np.where(free, out, cores).astype(np.int32, copy=False)


_MERGE_ROUNDS = 3  # rounds of merging weak boundaries (a cell split in three needs two)
_CONVEX_UNION = 0.9  # a weak boundary merges when the union of its regions is this convex ...
_CONVEX_SLACK = 0.03  # ... or no less convex (by more than this) than the less convex region
_FIRM_REL = 4 / 3  # boundaries up to this x the merge threshold merge too when the union ...
_CONVEX_STRICT = 0.94  # ... is at least this convex (a cell split by noise or a punctum)


def _boundary_contrast(lab: np.ndarray, fs: np.ndarray):
    """Pairs of touching regions and how far their shared boundary rises above them.

    Returns ``(pa, pb, contrast, area)``: the pairs (``pa < pb``), the boundary's mean
    (the brighter pixel of each contact) minus the mean of the two cells' interior levels,
    and the area of every label.
    """
    top = int(lab.max(initial=0))
    flat_f = fs.ravel()
    flat_l = lab.ravel()
    area = np.bincount(flat_l, minlength=top + 1).astype(np.float64)
    la, lb, ia, ib = _contact_pairs(lab)
    if len(la) == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty, np.zeros(0), area
    lo = np.minimum(la, lb).astype(np.int64)
    hi = np.maximum(la, lb).astype(np.int64)
    code = lo * (top + 1) + hi
    codes, inv, n_px = np.unique(code, return_inverse=True, return_counts=True)
    pa, pb = codes // (top + 1), codes % (top + 1)
    edge_val = np.maximum(flat_f[ia], flat_f[ib])
    boundary = np.bincount(inv, edge_val, minlength=len(codes)) / n_px
    # interior level of a cell: its mean over the darker half is approximated by the
    # mean of the pixels below the cell's own mean (two bincount passes)
    mean = np.bincount(flat_l, flat_f, minlength=top + 1) / np.maximum(area, 1)
    below = flat_f <= mean[flat_l]
    interior = np.bincount(flat_l[below], flat_f[below], minlength=top + 1) / np.maximum(
        np.bincount(flat_l[below], minlength=top + 1), 1
    )
    # against the mean of the two sides: a blurred membrane fills a small cell, whose
    # interior then reads nearly as bright as its boundary; the brighter side (the
    # rule before) merged small cells into their neighbours at blur >= D / 10 (family
    # benchmark: blur sigma 2 px at D = 20, F1 0.982 -> 0.990; 3 px 0.938 -> 0.956)
    return pa, pb, boundary - 0.5 * (interior[pa] + interior[pb]), area


def _solidity(mask: np.ndarray) -> float:
    """Pixels of ``mask`` over the pixels of its convex hull (1 = convex)."""
    ys, xs = np.nonzero(mask)
    hull = cv2.convexHull(np.column_stack([xs, ys]).astype(np.int32))
    canvas = np.zeros(mask.shape, np.uint8)
    cv2.fillConvexPoly(canvas, hull, 1)
    return len(ys) / max(int(canvas.sum()), 1)


def _convex_unions(lab: np.ndarray, pa: np.ndarray, pb: np.ndarray, *,
                   strict: bool = False, at: float = _CONVEX_STRICT) -> np.ndarray:
    """Whether each pair of regions joins into one convex-looking region.

    Two halves of one cell make a convex union; two cells meeting along a membrane
    make a union pinched at the two vertices where that membrane ends. True when the
    union's solidity is >= ``_CONVEX_UNION`` or within ``_CONVEX_SLACK`` of its less
    convex part's; with ``strict``, when it is >= ``at`` (``_CONVEX_STRICT``). One small crop per
    pair: called on the weak boundaries only.
    """
    if len(pa) == 0:
        return np.zeros(0, bool)
    boxes = ndi.find_objects(lab, max_label=int(max(pa.max(), pb.max())))
    part = {}
    ok = np.zeros(len(pa), bool)
    for i, (a, b) in enumerate(zip(pa.tolist(), pb.tolist(), strict=True)):
        ba, bb = boxes[a - 1], boxes[b - 1]
        y0, y1 = min(ba[0].start, bb[0].start), max(ba[0].stop, bb[0].stop)
        x0, x1 = min(ba[1].start, bb[1].start), max(ba[1].stop, bb[1].stop)
        crop = lab[y0:y1, x0:x1]
        union = _solidity((crop == a) | (crop == b))
        if strict:
            ok[i] = union >= at
            continue
        for c in (a, b):
            if c not in part:
                part[c] = _solidity(crop == c)
        ok[i] = union >= min(_CONVEX_UNION, min(part[a], part[b]) - _CONVEX_SLACK)
    return ok


def _one_partner_each(pa: np.ndarray, pb: np.ndarray, order: np.ndarray) -> np.ndarray:
    """The pairs of ``order`` (weakest first) taken greedily so that no region is in two.

    A region merges with one partner per round, so every union a round makes is one whose
    shape :func:`_convex_unions` has checked (a chain A-B, B-C would otherwise join three
    cells, each pair convex but their union not).
    """
    used = set()
    keep = []
    for i in order.tolist():
        a, b = int(pa[i]), int(pb[i])
        if a not in used and b not in used:
            used.update((a, b))
            keep.append(i)
    return np.asarray(keep, dtype=np.int64)


def _merge_weak(lab: np.ndarray, fs: np.ndarray, threshold: float, min_area: float, *,
                shape: bool = True):
    """Merge neighbours separated by a weak boundary, and regions below ``min_area``.

    A boundary is weak when it rises above its two regions by less than ``threshold`` x
    the image's median boundary contrast. With ``shape`` (the default) it is merged only
    when the two regions also make a convex union (:func:`_convex_unions`): a dim stretch
    of a real membrane between two cells is kept, a noise split of one cell is undone; a
    boundary up to ``_FIRM_REL`` x as strong is merged when the union is as convex as a
    cell (solidity >= ``_CONVEX_STRICT``: a cell split by noise or across a bright
    punctum, which two cells at three-fold vertices never make). A
    region then merges with one partner per round, across its weakest such boundary, for
    up to ``_MERGE_ROUNDS`` rounds, each on the regions the round before left (a cell
    split in three joins in two); afterwards each region below ``min_area`` joins the
    neighbour across its weakest boundary. Without ``shape`` (the rule before, which
    :func:`segment_stack` keeps) every weak boundary and every small region merge at once.
    """
    top = int(lab.max(initial=0))
    if top == 0:
        return lab
    pa, pb, contrast, area = _boundary_contrast(lab, fs)
    if len(pa) == 0:
        return lab
    # relative to the typical boundary of this image: most boundaries are real, so the
    # median contrast is that of a real membrane, whatever the smoothing and the stain
    typical = max(float(np.median(contrast)), 0.0)
    if not shape:
        weak = contrast < threshold * typical
        src, dst = _small_joins(pa, pb, contrast, area, min_area)
        return _merge_groups(top, np.concatenate([pa[weak], src]),
                             np.concatenate([pb[weak], dst]))[lab]
    for _ in range(_MERGE_ROUNDS):
        weak = np.flatnonzero(contrast < threshold * typical)
        weak = weak[_convex_unions(lab, pa[weak], pb[weak])]
        # a firmer boundary merges only into a union as convex as one cell
        firm = np.flatnonzero((contrast >= threshold * typical)
                              & (contrast < _FIRM_REL * threshold * typical))
        firm = firm[_convex_unions(lab, pa[firm], pb[firm], strict=True)]
        weak = np.concatenate([weak, firm])
        weak = weak[np.argsort(contrast[weak], kind="stable")]
        weak = _one_partner_each(pa, pb, weak)
        if not len(weak):
            break
        lab = _merge_groups(top, pa[weak], pb[weak])[lab]
        pa, pb, contrast, area = _boundary_contrast(lab, fs)
    src, dst = _small_joins(pa, pb, contrast, area, min_area)
    if not len(src):
        return lab
    return _merge_groups(top, src, dst)[lab]


_FLAT_REL = 0.15  # a fine-pass boundary this weak on the ridge map, against the typical one ...
_FLAT_CONVEX = 0.92  # ... merges when the union of its two cells is at least this convex


def _merge_flat(lab: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Merge neighbours whose fine-pass boundary has no membrane under it.

    The coarse merge step reads a boundary on the smoothed image, where a path through
    noise or texture can stand as high as a faint membrane. The fine pass's ridge map
    ``g`` (:func:`_ridge_map`, a difference of Gaussians, about 0 off membranes) shows
    what lies under the boundary it drew: a false split across a cell reads near 0
    along it, a membrane, however dim, reads positive. A boundary whose mean of ``g``
    (the brighter pixel of each contact) is below ``_FLAT_REL`` x the median boundary's
    is merged when its two cells make a convex union (:func:`_convex_unions`; a dim
    membrane between two cells keeps them, pinched where it ends). One partner per
    cell, one round.
    """
    top = int(lab.max(initial=0))
    la, lb, ia, ib = _contact_pairs(lab)
    if top == 0 or len(la) == 0:
        return lab
    lo = np.minimum(la, lb).astype(np.int64)
    hi = np.maximum(la, lb).astype(np.int64)
    codes, inv, n_px = np.unique(lo * (top + 1) + hi, return_inverse=True, return_counts=True)
    flat = g.ravel()
    mean = np.bincount(inv, np.maximum(flat[ia], flat[ib]), minlength=len(codes)) / n_px
    typical = float(np.median(mean))
    weak = np.flatnonzero(mean < _FLAT_REL * typical) if typical > 0 else np.zeros(0, np.int64)
    if not len(weak):
        return lab
    pa, pb = codes // (top + 1), codes % (top + 1)
    weak = weak[_convex_unions(lab, pa[weak], pb[weak], strict=True, at=_FLAT_CONVEX)]
    weak = _one_partner_each(pa, pb, weak[np.argsort(mean[weak], kind="stable")])
    if not len(weak):
        return lab
    return _merge_groups(top, pa[weak], pb[weak])[lab]


def _small_joins(pa, pb, contrast, area, min_area):
    """Each region below ``min_area`` and the neighbour across its weakest boundary.

    Returns ``(src, dst)`` label arrays, from the pairs ``pa``-``pb`` and their ``contrast``.
    """
    if not (min_area and min_area > 0) or len(pa) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    small = area < min_area
    src = np.concatenate([pa, pb])
    dst = np.concatenate([pb, pa])
    con = np.concatenate([contrast, contrast])
    s = small[src]
    src, dst, con = src[s], dst[s], con[s]
    order = np.lexsort((con, src))
    src, dst = src[order], dst[order]
    first = np.ones(len(src), bool)
    first[1:] = src[1:] != src[:-1]
    return src[first], dst[first]


def _drop_edge_fragments(lab: np.ndarray, fraction: float) -> np.ndarray:
    """Set to 0 the thick edge cells smaller than ``fraction`` x the median area.

    These are slivers of cells mostly outside the field of view: border cells whose
    shape and neighbours are unknown.
    """
    top = int(lab.max(initial=0))
    if top == 0:
        return lab
    area = np.bincount(lab.ravel(), minlength=top + 1)
    edge = np.zeros(top + 1, bool)
    edge[np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])] = True
    edge[0] = False
    inner = (area > 0) & ~edge
    inner[0] = False
    if not inner.any():
        return lab
    typical = float(np.median(area[inner]))
    drop = edge & (area < fraction * typical)
    if not drop.any():
        return lab
    # only fragments thick enough to read as outside tissue (segtopo.topology treats a
    # 0-region >= 5 px across as outside, so their neighbours become border cells); thin
    # slivers stay cells, otherwise an interior neighbour would silently lose a side
    gone = drop[lab]
    thick = ndi.binary_opening(gone, structure=np.ones((5, 5), bool))
    thick_area = np.bincount(lab[thick], minlength=top + 1)
    drop &= thick_area >= 0.5 * area
    lut = np.arange(top + 1, dtype=np.int32)
    lut[drop] = 0
    return lut[lab]


def _add_lines(lab: np.ndarray) -> np.ndarray:
    """Turn direct contacts into 1-pixel membrane lines (label 0), in place on a copy."""
    out = lab.copy()
    right = (lab[:, :-1] != lab[:, 1:]) & (lab[:, :-1] > 0) & (lab[:, 1:] > 0)
    down = (lab[:-1, :] != lab[1:, :]) & (lab[:-1, :] > 0) & (lab[1:, :] > 0)
    # the higher-labelled pixel of each contact becomes membrane: one side only, so the
    # line is one pixel wide
    hr = np.where(lab[:, :-1] > lab[:, 1:], 0, 1)
    hd = np.where(lab[:-1, :] > lab[1:, :], 0, 1)
    ys, xs = np.nonzero(right)
    out[ys, xs + hr[ys, xs]] = 0
    ys, xs = np.nonzero(down)
    out[ys + hd[ys, xs], xs] = 0
    # a line can cut a thin strip (an edge sliver's 1-px tail) off its cell: the cell keeps
    # its largest 4-connected piece, the cut-off pixels become membrane
    pieces, owner = _pieces(out)
    if len(np.unique(owner[1:])) == len(owner) - 1:
        return out
    size = np.bincount(pieces.ravel(), minlength=len(owner))
    order = np.lexsort((-size[1:], owner[1:])) + 1
    first = np.ones(len(order), bool)
    first[1:] = owner[order][1:] != owner[order][:-1]
    keep = np.zeros(len(owner), bool)
    keep[order[first]] = True
    out[~keep[pieces]] = 0
    return out
