"""Seeded watershed segmentation of membrane images, with manual corrections.

The convention is a bright membrane (junction) marker on darker cells; pass
``invert=True`` for dark membranes on bright cells. :func:`segment` returns an
``int32`` label image: 0 is membrane / background, every cell is one positive
integer. By default cells touch each other directly (as in hand-made label
images such as the embryo ground truth); ``watershed_line=True`` separates them
by 1-pixel membrane lines of label 0 instead. ``segtopo.topology`` counts
neighbours in both layouts; measured on the embryo ground truth, direct contact
reproduces the manual neighbour counts better (watershed lines break some
contacts at four-cell vertices).

The algorithm; every scale derives from the expected cell diameter ``D``
(estimated from the image when not given, :func:`estimate_cell_diameter`):

1. *Background and contrast flattening*: subtract a Gaussian background of
   scale ``D`` and divide by the local root-mean-square contrast at the same
   scale, so dim and bright parts of the tissue carry the same membrane
   contrast; ``h`` and ``merge_threshold`` are in these units.
2. *Coarse pass* on a grid where cells are 10-20 pixels across (blocks of
   ``k = D // 10`` pixels, 1 <= k <= 4): Gaussian smoothing of
   ``sigma = D / 12``; seeds = the h-minima (one per connected blob) or the
   user's seed image; watershed (``skimage.segmentation.watershed``).
3. *Clean-up*: neighbouring regions whose shared boundary is brighter than
   the darker-half mean of their interiors by less than ``merge_threshold`` x
   the image's median boundary contrast are merged (a cell split by noise),
   and regions smaller than ``min_area`` join the neighbour across their
   weakest boundary.
4. *Manual corrections* (optional), applied to the coarse cells.
5. *Fine pass* at full resolution: every cell is eroded to a core
   (``D / 24`` px, plus ``k // 2``) and only the band between cores is flooded
   again on a ridge map, which puts the boundaries, and so the four-cell
   vertices, on the membrane centrelines. The ridge map is a scale-matched
   difference of Gaussians: the flattened image smoothed at ``D / 18`` minus its
   surround at ``D / 7``. The surround removes the different cytoplasm levels of
   neighbouring cells and the halo of bright vertices, which otherwise push a
   boundary off the centreline towards the darker cell (measured on synthetic
   tissues at ``D = 20``, edge fragments kept: qualifying interior cells with a
   wrong class drop from 6.8 % to 5.7 %; on the embryo frames the CEDH L1
   drops from 0.057 / 0.041 to 0.041 / 0.034).
6. *Edge slivers*: a cell whose centre lies outside the field of view shows as a strip
   2 px to ``D / 4`` deep between a membrane and the image edge, too thin for a seed, so
   step 2 gives it to the cell across the membrane. Where the ridge map has a ridge in
   front of an edge pixel, that pixel seeds a sliver; the border cells are flooded again
   near the edge from their cores and these seeds, and a piece becomes a cell of its own
   when the boundary found is a membrane (mean ridge >= 0.5 x the median membrane ridge
   near that edge), it is 2 px to ``D / 4`` deep and at most half of what is left of its
   cell. Measured on synthetic tissues (``D = 20``, default noise): 17 of 20 true slivers
   2-4 px deep get their own cell (5 of 20 without this step), 20 of 21 slivers made are
   true cells; qualifying interior cells with their exact class 94.0 % -> 94.3 %; division
   F1 of tracking from noisy synthetic movies 0.833 -> 0.884, because a cell no longer
   covers a true sliver too (the CTC measures then map it to two true cells). On the
   embryo frames, where the annotator drew those slivers as outside, F1 0.947 / 0.945 ->
   0.939 / 0.940 and CEDH L1 0.047 / 0.044 -> 0.054 / 0.037. Off with
   ``edge_slivers=False``, and never with user seeds or in cells a correction touches.
7. *Edge fragments*: cells cut by the image edge, smaller than
   ``edge_fragments`` x the median cell area and at least 5 px thick, become
   background 0 (pieces of cells mostly outside the field of view; a 0-region
   that thick reads as outside in ``segtopo.topology``, so their neighbours
   become border cells, as in manual annotations; thinner slivers stay cells so
   that no interior cell loses a side). Each dropped fragment takes one side
   from an interior neighbour (which becomes a border cell): on synthetic
   tissues at ``D = 20`` 0.5 costs 4.5 % of the qualifying interior
   cells their class, the default 0.2 only 0.4 %. 0.2 also follows the embryo annotation
   more closely (14 of our 17 edge cells below 0.2 x the median area lie mostly
   in the annotator's outside region, most between 0.2 and 0.5 are cells there;
   F1 0.947 / 0.945 instead of 0.941 / 0.938, CEDH L1 0.047 / 0.044) and raises
   the division F1 of tracking from noisy synthetic movies from 0.837 to 0.859
   (TRA 0.890 -> 0.951; these figures were measured before step 6 existed). Its
   cost: more edge cells flicker in time-lapses, so
   ``segtopo.track`` reports more divisions of border mothers (which sigma_n
   leaves out). The tissue mask
   (optional) sets its outside to 0.
8. *Four-cell vertices* (optional, ``resolve_vertices=True``; applied before step 7).
   Where four cells meet within a pixel or two, the pixel grid decides almost by
   chance which opposite pair (A-B or C-D) touches, and a 1-pixel contact gives two
   cells a side each. For every pair touching by 1-2 pixel contacts next to two cells
   that touch both, the four edges around the vertex are fitted as sub-pixel ridge
   lines of the fine-pass ridge map (up to ``0.6 D`` from the vertex); their offsets
   give the signed length of the short edge. If the image shows no A-B edge, A and B
   stop touching: C and D are made to touch when their edge is resolved (offset >
   0.5 px), otherwise the vertex is left four-fold, as annotators draw unresolved
   vertices. Only the 1-4 contact pixels change. Measured on synthetic Voronoi
   tissues (``D = 20``, 400 x 480 px, default noise, 6 seeds): qualifying interior
   cells with their exact class 94.3 % -> 95.9 %; on the embryo frames F1 is
   unchanged (0.939 / 0.940) and the CEDH L1 moves from 0.054 / 0.037 to 0.063 /
   0.050 (before step 6 existed: 0.047 / 0.044 to 0.054 / 0.057, per-cell agreement
   of interior classes with the manual labels 0.831 -> 0.828). At the default SNR of
   4 the sub-pixel evidence is weak (edges
   shorter than about 0.3 px are not resolved), so this is off by default.

Manual-correction masks
-----------------------
An integer image of the same shape as the raw image (any integer dtype, e.g. an
8-bit TIFF or PNG painted in any editor or in napari as a labels layer):

====== ===============================================================
value  meaning
====== ===============================================================
0      no change
1      paint membrane: forces a boundary. A stroke drawn across a cell
       from membrane to membrane splits it into the pieces the stroke
       cuts it into; the stroke pixels become membrane (label 0).
2      erase membrane: every connected stroke merges all the cells it
       touches into one cell.
3      seed: every connected blob becomes exactly one cell. A blob
       replaces the cells it touches (so a blob over two cells merges
       them); paint one blob per wanted cell to add or re-draw cells.
====== ===============================================================

Marks are applied in the order seed, erase, paint. A hand-corrected skeleton
(Tissue Analyzer ``handCorrection.tif``: 8-bit, membrane = 255, cells =
4-connected regions of 0) is authoritative: :func:`segtopo.io.labels_from_skeleton`
turns it into labels without any recomputation (``segtopo.io.read_tissue_analyzer``
reads the folder).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator

import cv2
import numpy as np
from scipy import ndimage as ndi
from scipy import sparse
from scipy.sparse import csgraph

from segtopo._validate import (
    InputError,
    check_image,
    check_labels,
    check_positive,
    check_same_shape,
)

__all__ = [
    "segment",
    "segment_stack",
    "estimate_cell_diameter",
    "CORRECTION_VALUES",
]

CORRECTION_VALUES = {0: "no change", 1: "membrane", 2: "erase membrane", 3: "seed"}
"""Meaning of the values of a manual-correction mask."""

PAINT_MEMBRANE = 1
ERASE_MEMBRANE = 2
SEED = 3

_DIAMETER_RANGE = (4.0, 400.0)
_ACF_CROP = 512
_ACF_CALIBRATION = 1.2
_ACF_MIN_DEPTH = 0.01
_ACF_MIN_FACTOR = 1.9
_COARSE_CELL = 10  # cells are at least this many coarse pixels across
_SMOOTH_REL = 12  # smoothing sigma = diameter / _SMOOTH_REL
_PIECE_FRACTION = 0.15  # smallest piece of a cell cut by a painted membrane
_FINE_REL = 24  # fine-pass core erosion = diameter / _FINE_REL
_RIDGE_REL = 18  # fine-pass ridge map: Gaussian of sigma diameter / _RIDGE_REL ...
_SURROUND_REL = 7  # ... minus its surround, a Gaussian of sigma diameter / _SURROUND_REL
_SLIVER_DEPTH_REL = 4  # edge slivers up to diameter / _SLIVER_DEPTH_REL px deep are looked for
_SLIVER_RIDGE = 0.5  # ... behind a membrane ridge of >= this x the image's median membrane ridge
_SLIVER_DIP = 0.15  # ... which the edge pixel lies below by >= this x the median ridge
_VERTEX_KEEP = 0.0  # px: an A-B contact at a 4-cell vertex goes when the C-D offset exceeds this
_VERTEX_JOIN = 0.5  # px: ... and C-D are made to touch when it exceeds this
_VERTEX_REACH = 0.6  # edges around a four-cell vertex are fitted up to diameter x this from it
_VERTEX_INNER = 1.5  # px: ... and from this distance on (closer, the vertex blurs them)


# --------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------


def _blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of a float32 image (OpenCV, reflecting border)."""
    if sigma <= 0:
        return img.copy()
    return cv2.GaussianBlur(img, (0, 0), sigmaX=float(sigma), borderType=cv2.BORDER_REFLECT)


def _smooth(img: np.ndarray, sigma: float) -> np.ndarray:
    """Wide Gaussian blur, computed on a grid ``sigma / 4`` coarser and interpolated back.

    The result is smooth at the scale ``sigma``, so the coarse grid loses nothing that
    matters, and the cost no longer grows with ``sigma**2``.
    """
    step = int(sigma // 4)
    if step < 2:
        return _blur(img, sigma)
    h, w = img.shape
    small = cv2.resize(
        img, (max(1, w // step), max(1, h // step)), interpolation=cv2.INTER_AREA
    )
    small = _blur(small, sigma / step)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _relabel_sequential(labels: np.ndarray) -> np.ndarray:
    """Renumber positive labels 1..n (in order of first value), 0 stays 0; int32."""
    top = int(labels.max(initial=0))
    if top == 0:
        return labels.astype(np.int32, copy=False)
    present = np.zeros(top + 1, bool)
    present[labels.ravel()] = True
    present[0] = False
    lut = np.zeros(top + 1, np.int32)
    lut[present] = np.arange(1, int(present.sum()) + 1, dtype=np.int32)
    return lut[labels]


def _to_pixels(value, pixel_size, *, power: int = 1):
    if value is None or pixel_size is None:
        return value
    return value / pixel_size**power


def _contact_pairs(lab: np.ndarray):
    """4-adjacent pixel pairs with different positive labels: (label_a, label_b, idx_a, idx_b).

    ``idx_*`` are flat pixel indices of the two pixels of each contact.
    """
    h, w = lab.shape
    flat = lab.ravel()
    idx = np.arange(lab.size, dtype=np.int64).reshape(h, w)
    ia = np.concatenate([idx[:, :-1].ravel(), idx[:-1, :].ravel()])
    ib = np.concatenate([idx[:, 1:].ravel(), idx[1:, :].ravel()])
    la, lb = flat[ia], flat[ib]
    keep = (la != lb) & (la > 0) & (lb > 0)
    return la[keep], lb[keep], ia[keep], ib[keep]


def _merge_groups(n_labels: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Lookup table label -> representative label after merging the pairs (a, b)."""
    if len(a) == 0:
        return np.arange(n_labels + 1, dtype=np.int32)
    g = sparse.coo_matrix(
        (np.ones(len(a), np.int8), (a, b)), shape=(n_labels + 1, n_labels + 1)
    )
    _, comp = csgraph.connected_components(g, directed=False)
    # representative = smallest label of the component (0 stays 0: it is never paired)
    rep = np.full(comp.max() + 1, n_labels + 1, np.int64)
    np.minimum.at(rep, comp, np.arange(n_labels + 1))
    return rep[comp].astype(np.int32)


# --------------------------------------------------------------------------------------
# cell size
# --------------------------------------------------------------------------------------


def estimate_cell_diameter(image, *, invert: bool = False) -> float:
    """Estimate the typical cell diameter, in pixels, of a membrane image.

    The radially averaged autocorrelation of the membrane signal (after
    removing a smooth background) falls to a minimum about half a cell away
    and rises to a broad peak one cell spacing away. The lag where it turns
    positive again, times 1.2, is the estimate (calibrated on synthetic Voronoi
    tissues of 7-40 px cells and on real embryo and wing-disc images, within
    about 10 %; 1.9 x the lag of the minimum when that minimum is shallow). At most
    a central 512 x 512 crop is used, so the cost does not grow with the image.

    Parameters
    ----------
    image : (M, N) ndarray of numbers
        Membrane image (bright membrane, unless ``invert``).
    invert : bool
        The image has dark membranes on bright cells.

    Returns
    -------
    float
        Cell diameter in pixels, clipped to [4, 400] (the centre-to-centre
        distance of neighbouring cells, close to the equivalent-disc diameter).

    Examples
    --------
    >>> from segtopo.synthetic import render_membrane, voronoi_tissue
    >>> tissue = voronoi_tissue((200, 260), cell_diameter=20, seed=1)
    >>> d = estimate_cell_diameter(render_membrane(tissue.labels, seed=1))
    >>> bool(17 < d < 23)
    True
    """
    image = check_image(image, name="image")
    f = np.asarray(image, dtype=np.float64)
    if invert:
        f = -f
    h, w = f.shape
    cy, cx = max(0, (h - _ACF_CROP) // 2), max(0, (w - _ACF_CROP) // 2)
    f = f[cy : cy + _ACF_CROP, cx : cx + _ACF_CROP]
    h, w = f.shape
    if min(h, w) < 16:
        raise InputError(
            f"image is too small to estimate the cell size (shape {image.shape}); "
            "pass cell_diameter"
        )
    f = f - _smooth(f.astype(np.float32), min(h, w) / 8.0).astype(np.float64)
    f = f - f.mean()
    spec = np.fft.rfft2(f, s=(2 * h, 2 * w))
    acf = np.fft.irfft2(np.abs(spec) ** 2, s=(2 * h, 2 * w))
    if acf[0, 0] <= 0:
        raise InputError("image is constant; there is no membrane signal to segment")
    acf = np.fft.fftshift(acf)
    yy, xx = np.indices(acf.shape)
    r = np.rint(np.hypot(yy - h, xx - w)).astype(np.int64)
    rmax = min(h, w) // 2
    inside = r < rmax
    prof = np.bincount(r[inside], acf[inside]) / np.bincount(r[inside])
    prof = prof / prof[0]
    d = np.diff(prof)
    mins = np.nonzero((d[:-1] < 0) & (d[1:] >= 0))[0] + 1
    if len(mins) == 0:
        return float(np.clip(rmax, *_DIAMETER_RANGE))
    i = int(mins[0])
    up = np.nonzero(prof[i:] > 0)[0]
    if prof[i] < -_ACF_MIN_DEPTH and len(up):
        # the autocorrelation turns positive again between the first minimum (half a
        # cell) and the peak (one cell spacing); that crossing is well defined even when
        # the peak is broad. Calibrated on synthetic Voronoi tissues and on the real
        # data: cell diameter (equivalent disc) = 1.2 x crossing lag.
        z = i + int(up[0])
        lag = (z - 1) + (-prof[z - 1]) / (prof[z] - prof[z - 1])
        diameter = _ACF_CALIBRATION * lag
    else:
        # a shallow minimum (irregular or faint network): its lag is half a spacing
        diameter = _ACF_MIN_FACTOR * i
    return float(np.clip(diameter, *_DIAMETER_RANGE))


# --------------------------------------------------------------------------------------
# the pipeline pieces
# --------------------------------------------------------------------------------------


def _flatten(f: np.ndarray, diameter: float) -> np.ndarray:
    """Background-subtracted, contrast-normalised image (float32, local RMS = 1)."""
    bg = _smooth(f, diameter)
    g = f - bg
    rms = np.sqrt(np.maximum(_smooth(g * g, diameter), 0))
    floor = max(float(np.median(rms)) * 0.05, np.finfo(np.float32).tiny)
    g /= np.maximum(rms, floor)
    return g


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


def _ridge_map(fn: np.ndarray, diameter: float) -> np.ndarray:
    """Membrane ridge map of the fine pass: a scale-matched difference of Gaussians.

    The membrane smoothed at ``diameter / 18`` (about the width of a blurred 1-px
    membrane at 20-px cells) minus its surround at ``diameter / 7``. Subtracting the
    surround removes what a plain blur keeps: the different cytoplasm levels of
    neighbouring cells (which shift a boundary towards the darker cell) and the halo
    of the bright four-cell vertices; what is left peaks on the membrane centreline.
    """
    g = _blur(fn, max(0.7, diameter / _RIDGE_REL))
    g -= _blur(fn, max(1.5, diameter / _SURROUND_REL))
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


def _merge_weak(lab: np.ndarray, fs: np.ndarray, threshold: float, min_area: float):
    """Merge neighbours separated by a weak boundary, and regions below ``min_area``."""
    top = int(lab.max(initial=0))
    if top == 0:
        return lab
    flat_f = fs.ravel()
    flat_l = lab.ravel()
    la, lb, ia, ib = _contact_pairs(lab)
    if len(la) == 0:
        return lab
    lo = np.minimum(la, lb).astype(np.int64)
    hi = np.maximum(la, lb).astype(np.int64)
    code = lo * (top + 1) + hi
    codes, inv, n_px = np.unique(code, return_inverse=True, return_counts=True)
    pa, pb = codes // (top + 1), codes % (top + 1)
    edge_val = np.maximum(flat_f[ia], flat_f[ib])
    boundary = np.bincount(inv, edge_val, minlength=len(codes)) / n_px
    # interior level of a cell: its mean over the darker half is approximated by the
    # mean of the pixels below the cell's own mean (two bincount passes)
    area = np.bincount(flat_l, minlength=top + 1).astype(np.float64)
    mean = np.bincount(flat_l, flat_f, minlength=top + 1) / np.maximum(area, 1)
    below = flat_f <= mean[flat_l]
    interior = np.bincount(flat_l[below], flat_f[below], minlength=top + 1) / np.maximum(
        np.bincount(flat_l[below], minlength=top + 1), 1
    )
    contrast = boundary - np.maximum(interior[pa], interior[pb])
    # relative to the typical boundary of this image: most boundaries are real, so the
    # median contrast is that of a real membrane, whatever the smoothing and the stain
    typical = float(np.median(contrast)) if len(contrast) else 0.0
    weak = contrast < threshold * max(typical, 0.0)
    merge_a, merge_b = [pa[weak]], [pb[weak]]
    if min_area and min_area > 0:
        small = area < min_area
        # each small region joins the neighbour across its weakest boundary
        cand = np.concatenate([pa, pb]), np.concatenate([pb, pa]), np.concatenate(
            [contrast, contrast]
        )
        s = small[cand[0]]
        src, dst, con = cand[0][s], cand[1][s], cand[2][s]
        if len(src):
            order = np.lexsort((con, src))
            src, dst = src[order], dst[order]
            first = np.ones(len(src), bool)
            first[1:] = src[1:] != src[:-1]
            merge_a.append(src[first])
            merge_b.append(dst[first])
    lut = _merge_groups(top, np.concatenate(merge_a), np.concatenate(merge_b))
    return lut[lab]


def _split_edge_slivers(lab: np.ndarray, g: np.ndarray, diameter: float, keep=None):
    """Give their own label to slivers of cells that lie beyond a membrane along the image edge.

    A cell whose centre is outside the field of view shows as a strip a few pixels deep
    between a membrane and the image edge: too thin for a seed of its own, so the watershed
    gives it to the cell on the other side of the membrane, which then reaches the edge
    across a membrane. On each side of the image in turn (a strip ``2 w + 1`` px deep,
    ``w = diameter / _SLIVER_DEPTH_REL``), an edge pixel seeds a sliver where the ridge map
    ``g`` has a ridge within ``w`` px in front of it that the edge pixel lies below; the
    border cells are flooded again in the strip from their cores (``w`` px and more from
    the edge) and from those seeds, and a flooded piece becomes a cell when the boundary
    found between it and its cell is a membrane (mean ridge >= ``_SLIVER_RIDGE`` x the
    strip's median membrane ridge), it is 2 to ``w`` px deep and at least ``w`` px large,
    and it is at most half of what is left of its cell. Labels in ``keep`` (e.g. cells a
    correction touched) are left as they are. New slivers are numbered after the existing
    labels, side by side (top, bottom, left, right) in raster order of the strip.
    """
    w = max(2, int(round(diameter / _SLIVER_DEPTH_REL)))
    depth = 2 * w + 1
    if lab.max(initial=0) == 0 or min(lab.shape) < 2 * depth:
        return lab
    out = lab.copy()
    area = np.bincount(lab.ravel())
    for view in (lambda a: a, lambda a: a[::-1], lambda a: a.T, lambda a: a.T[::-1]):
        strip = view(out)[:depth]
        top = int(out.max())
        new = _slivers_in_strip(np.ascontiguousarray(strip), view(g)[:depth], w, top, area,
                                keep)
        if new is not None:
            strip[...] = new
            area = np.bincount(out.ravel(), minlength=int(out.max()) + 1)
    return out


def _slivers_in_strip(lab, g, w, top, area, keep):
    """:func:`_split_edge_slivers` on one side: ``lab`` / ``g`` are its strip, row 0 the edge.

    Returns the new strip labels (slivers numbered from ``top + 1``), or None if no sliver.
    """
    from skimage.segmentation import watershed

    la, lb, ia, ib = _contact_pairs(lab)
    if len(la) == 0:
        return None
    flat_g = np.ascontiguousarray(g).ravel()
    typical = float(np.median(np.maximum(flat_g[ia], flat_g[ib])))
    if typical <= 0:
        return None
    peak = g[1 : w].max(axis=0)
    seed = (peak >= _SLIVER_RIDGE * typical) & (g[0] <= peak - _SLIVER_DIP * typical)
    seed &= lab[0] > 0
    if keep is not None and len(keep):
        seed &= ~np.isin(lab[0], keep)
    if not seed.any():
        return None
    border = np.zeros(max(top, int(lab.max())) + 1, bool)
    border[lab[0][seed]] = True
    near = border[lab]
    markers = np.where(near & (_cores(lab, 1) > 0), lab, 0)
    markers[:w] = 0
    markers[0][seed] = lab[0][seed] + top
    flood = watershed(g, markers, mask=near)
    # a pixel flooded from another cell's marker goes back to its own cell
    own = np.where(flood > top, flood - top, flood)
    flood = np.where(near & (own == lab), flood, lab)
    # each 4-connected piece flooded from sliver seeds is a candidate (a cell can meet the
    # edge twice), numbered top + 1, top + 2, ... in raster order
    pieces, parent = _pieces(np.where(flood > top, flood, 0))
    n = len(parent) - 1
    if n == 0:
        return None
    parent[1:] -= top
    cand = np.where(pieces > 0, pieces + top, lab)
    pa, pb, qa, qb = _contact_pairs(cand)
    lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
    pair = (hi > top) & (lo == parent[np.clip(hi - top, 0, n)])
    k = hi[pair] - top
    n_contact = np.bincount(k, minlength=n + 1)
    ridge = np.bincount(k, np.maximum(flat_g[qa[pair]], flat_g[qb[pair]]), n + 1)
    ridge = ridge / np.maximum(n_contact, 1)
    rows = np.broadcast_to(np.arange(lab.shape[0])[:, None], lab.shape)
    deep = np.zeros(n + 1)
    deep[1:] = ndi.maximum(rows, pieces, np.arange(1, n + 1))
    size = np.bincount(pieces.ravel(), minlength=n + 1)
    # a sliver: behind a membrane, 2 px to w deep, at least w px, and at most half of what
    # is left of its cell
    ok = (n_contact > 0) & (ridge >= _SLIVER_RIDGE * typical) & (deep >= 1) & (deep < w)
    ok &= (size >= w) & (size * 2 <= area[parent] - size)
    ok[0] = False
    # a cell that its slivers would cut in two (in the strip) keeps them
    before = _n_pieces(lab)
    for _ in range(2):
        if not ok.any():
            return None
        lut = np.concatenate([np.arange(top + 1), np.where(ok[1:], 0, parent[1:])])
        lut[top + 1 :][ok[1:]] = top + np.arange(1, int(ok.sum()) + 1)
        res = lut[cand].astype(np.int32)
        after = _n_pieces(res)
        cut = after[: len(before)] > before
        if not cut.any():
            return res
        ok[1:] &= ~cut[parent[1:]]
    return None


def _pieces(lab: np.ndarray):
    """4-connected pieces of every label: piece image (0 = background), label of each piece."""
    from skimage.measure import label as connected

    pieces = connected(lab, background=0, connectivity=1)
    owner = np.zeros(int(pieces.max()) + 1, np.int64)
    owner[pieces.ravel()] = lab.ravel()
    return pieces, owner


def _n_pieces(lab: np.ndarray) -> np.ndarray:
    """Number of 4-connected pieces of every label (index = label)."""
    _, owner = _pieces(lab)
    return np.bincount(owner[1:], minlength=int(lab.max()) + 1)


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


# --------------------------------------------------------------------------------------
# four-cell vertices
# --------------------------------------------------------------------------------------


def _short_contacts(lab: np.ndarray, max_contact: int):
    """Pairs of cells touching by at most ``max_contact`` pixel contacts.

    Returns ``(a, b, cy, cx, start, stop, ia, ib, codes)``: the pairs, the mean position
    of their contacts (midpoints of the two pixels), the slice ``start:stop`` of each
    pair into the flat pixel indices ``ia`` (the pixel of ``a``) / ``ib`` (of ``b``) of
    its contacts, and the sorted packed codes ``lo * (top + 1) + hi`` of every touching
    pair (for look-ups).
    """
    h, w = lab.shape
    top = int(lab.max(initial=0))
    la, lb, ia, ib = _contact_pairs(lab)
    swap = la > lb
    la, lb = np.where(swap, lb, la), np.where(swap, la, lb)
    ia, ib = np.where(swap, ib, ia), np.where(swap, ia, ib)
    code = la.astype(np.int64) * (top + 1) + lb
    order = np.argsort(code, kind="stable")
    code, ia, ib = code[order], ia[order], ib[order]
    codes, first, counts = np.unique(code, return_index=True, return_counts=True)
    short = counts <= max_contact
    my = (ia // w + ib // w) / 2.0
    mx = (ia % w + ib % w) / 2.0
    cum_y = np.concatenate([[0.0], np.cumsum(my)])
    cum_x = np.concatenate([[0.0], np.cumsum(mx)])
    start, stop = first[short], first[short] + counts[short]
    n = counts[short]
    cy = (cum_y[stop] - cum_y[start]) / n
    cx = (cum_x[stop] - cum_x[start]) / n
    a, b = codes[short] // (top + 1), codes[short] % (top + 1)
    return a, b, cy, cx, start, stop, ia, ib, codes


def _fit_line(pts: np.ndarray, weights=None):
    """Total-least-squares line through ``pts`` (K, 2): (point, unit direction)."""
    w = np.ones(len(pts)) if weights is None else weights
    m = (pts * w[:, None]).sum(0) / w.sum()
    q = pts - m
    syy, sxx = (w * q[:, 0] ** 2).sum(), (w * q[:, 1] ** 2).sum()
    sxy = (w * q[:, 0] * q[:, 1]).sum()
    angle = 0.5 * np.arctan2(2 * sxy, syy - sxx)  # principal axis of the 2 x 2 scatter
    return m, np.array([np.cos(angle), np.sin(angle)])


_PROFILE = np.linspace(-2.0, 2.0, 17)  # offsets (px) across an edge searched for the ridge


def _ridge_line(g: np.ndarray, pts: np.ndarray):
    """Line of the membrane ridge near the boundary points ``pts`` (K, 2), sub-pixel.

    Starts from the line through the pixel boundary, moves every point to the ridge
    maximum of ``g`` along the normal (within 2 px, parabolic refinement) and re-fits,
    weighting points by the ridge height; twice.
    """
    m, u = _fit_line(pts)
    step = _PROFILE[1] - _PROFILE[0]
    idx = np.arange(len(pts))
    for _ in range(2):
        n = np.array([-u[1], u[0]])
        s = pts[:, None, :] + _PROFILE[None, :, None] * n
        v = ndi.map_coordinates(g, [s[..., 0].ravel(), s[..., 1].ravel()], order=1,
                                mode="nearest").reshape(s.shape[:2])
        k = np.clip(v.argmax(1), 1, len(_PROFILE) - 2)
        f0, f1, f2 = v[idx, k - 1], v[idx, k], v[idx, k + 1]
        curv = f0 - 2 * f1 + f2
        off = np.where(curv < 0, 0.5 * (f0 - f2) / np.where(curv < 0, curv, -1.0), 0.0)
        t = _PROFILE[k] + off * step
        m, u = _fit_line(pts + t[:, None] * n, np.maximum(f1, 1e-6))
    return m, u


def _vertex_shift(g, win, y0, x0, abcd, centre, reach):
    """Signed sub-pixel offset of the edges around a four-cell vertex; > 0 favours C-D.

    ``win`` is a window of the labels with origin ``(y0, x0)``; A, B touch at the vertex
    ``centre`` and C, D touch both. The four edges A-C, A-D, B-C, B-D are fitted as
    straight ridge lines (:func:`_ridge_line`) from their boundary pixels between
    ``_VERTEX_INNER`` (1.5 px) and ``reach`` from the vertex. If C and D share the
    short edge, A-C and A-D leave its A end and B-C, B-D its B end, so the lines B-D and
    B-C lie beyond the lines A-C and A-D in the direction of B; if A and B share it, they
    lie short of them. The result is the mean of the two
    offsets (B-D against A-C, B-C against A-D) at the vertex, about 0.7 x the length of
    a C-D edge (negative: of an A-B edge). None when an edge has fewer than 3 boundary
    pixels in reach.
    """
    a, b, c, d = abcd
    yy, xx = np.mgrid[y0 : y0 + win.shape[0], x0 : x0 + win.shape[1]].astype(np.float64)
    pa = np.concatenate([win[:, :-1].ravel(), win[:-1, :].ravel()])
    pb = np.concatenate([win[:, 1:].ravel(), win[1:, :].ravel()])
    my = np.concatenate([yy[:, :-1].ravel(), yy[:-1, :].ravel() + 0.5])
    mx = np.concatenate([xx[:, :-1].ravel() + 0.5, xx[:-1, :].ravel()])
    near = np.hypot(my - centre[0], mx - centre[1])
    near = (near >= _VERTEX_INNER) & (near <= reach)
    in_b = win == b
    towards_b = np.array([yy[in_b].mean(), xx[in_b].mean()])
    off = {}
    for p, q in ((a, c), (a, d), (b, c), (b, d)):
        sel = near & (((pa == p) & (pb == q)) | ((pa == q) & (pb == p)))
        if sel.sum() < 3:
            return None
        m, u = _ridge_line(g, np.c_[my[sel], mx[sel]])
        n = np.array([-u[1], u[0]])
        if n @ (towards_b - m) < 0:
            n = -n
        off[p, q] = n @ (m - centre)
    return 0.5 * (off[b, d] - off[a, c] + off[b, c] - off[a, d])


def _touch(win: np.ndarray, p: int, q: int) -> bool:
    """Whether labels ``p`` and ``q`` are 4-adjacent somewhere in ``win``."""
    h = ((win[:, :-1] == p) & (win[:, 1:] == q)) | ((win[:, :-1] == q) & (win[:, 1:] == p))
    v = ((win[:-1] == p) & (win[1:] == q)) | ((win[:-1] == q) & (win[1:] == p))
    return bool(h.any() or v.any())


_FOUR = ndi.generate_binary_structure(2, 1)


def _redraw_vertex(sub: np.ndarray, core: np.ndarray, abcd, join_cd: bool):
    """Relabel the contact pixels of A and B at a four-cell vertex.

    The ``core`` pixels of ``sub`` (those of A and B that touch) are relabelled so that
    A and B no longer touch, and C and D touch if ``join_cd`` (else do not). Each core
    pixel keeps its label or takes C or D; the fewest changes win (then the most compact
    result: most 4-neighbours with the same label); a change must not split or remove
    a cell (its number of 4-connected pieces in the window stays). Returns the new
    window, or None when no relabelling of the core pixels gives that layout.
    """
    a, b, c, d = abcd
    ys, xs = np.nonzero(core)
    old = sub[ys, xs]
    n_comp = {lab: ndi.label(sub == lab, _FOUR)[1] for lab in (a, b, c, d)}
    best, best_key = None, None
    for choice in itertools.product((0, c, d), repeat=len(ys)):
        new_vals = np.where(np.array(choice) == 0, old, choice)
        changes = int((new_vals != old).sum())
        if changes == 0 or (best_key is not None and changes > best_key[0]):
            continue
        trial = sub.copy()
        trial[ys, xs] = new_vals
        if _touch(trial, a, b) or _touch(trial, c, d) != join_cd:
            continue
        if any(ndi.label(trial == lab, _FOUR)[1] != n_comp[lab] for lab in (a, b, c, d)):
            continue
        pad = np.pad(trial, 1, mode="edge")
        same = sum(
            int((pad[1 + dy + ys, 1 + dx + xs] == new_vals).sum())
            for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1))
        )
        key = (changes, -same)
        if best_key is None or key < best_key:
            best, best_key = trial, key
    return best


def _has_pair(codes: np.ndarray, p: np.ndarray, q: np.ndarray, top: int) -> np.ndarray:
    """Whether each (p, q) is among the sorted packed pair ``codes`` (vectorised)."""
    key = np.minimum(p, q).astype(np.int64) * top + np.maximum(p, q)
    pos = np.clip(np.searchsorted(codes, key), 0, len(codes) - 1)
    return codes[pos] == key


def _four_cell_vertices(lab: np.ndarray, a, b, cy, cx, codes):
    """The short contacts A-B that sit at a vertex of exactly four cells.

    For each pair, the labels within 2-3 px of its contact that touch both A and B are
    collected (all pairs at once); the pair is kept when there are exactly two, C and D.
    Returns the indices of the kept pairs and their C, D.
    """
    h, w = lab.shape
    top = int(lab.max(initial=0)) + 1
    off = np.arange(-2, 4)
    ys = np.clip(np.floor(cy).astype(np.int64)[:, None] + off, 0, h - 1)
    xs = np.clip(np.floor(cx).astype(np.int64)[:, None] + off, 0, w - 1)
    near = lab[ys[:, :, None], xs[:, None, :]].reshape(len(a), -1).astype(np.int64)
    aa, bb = a[:, None], b[:, None]
    ok = (near > 0) & (near != aa) & (near != bb)
    ok &= _has_pair(codes, np.broadcast_to(aa, near.shape), near, top)
    ok &= _has_pair(codes, np.broadcast_to(bb, near.shape), near, top)
    near = np.sort(np.where(ok, near, 0), axis=1)
    distinct = (near > 0) & np.concatenate(
        [np.ones((len(a), 1), bool), near[:, 1:] != near[:, :-1]], axis=1
    )
    keep = np.nonzero(distinct.sum(1) == 2)[0]
    # the two distinct labels of each kept row: the largest, and the largest below it
    d = near[keep, -1]
    c = np.where(near[keep] < d[:, None], near[keep], 0).max(1)
    return keep, c, d


def _resolve_vertices(lab: np.ndarray, g: np.ndarray, diameter: float):
    """Re-decide, from the ridge map, which cells touch at four-cell vertices.

    Candidates: pairs A, B touching by 1 or 2 pixel contacts next to two cells C, D that
    touch both (four cells meeting within a pixel or two, where the pixel grid decides
    the contact almost by chance). :func:`_vertex_shift` measures from the four edges
    around the vertex, at sub-pixel precision, the signed length of its short edge
    (> 0: C-D). When it finds no A-B edge (shift > ``_VERTEX_KEEP``), the contact pixels
    of A and B are relabelled (:func:`_redraw_vertex`) so that A and B no longer touch;
    C and D are made to touch when their edge is resolved (shift > ``_VERTEX_JOIN``),
    otherwise the vertex is left four-fold (no pair touches across it, as annotators
    draw unresolved vertices); when the grid cannot draw the chosen layout there, the
    other one is drawn. Returns a copy (``lab`` itself when there is no short contact).
    """
    a, b, cy, cx, start, stop, ia, ib, codes = _short_contacts(lab, 2)
    if len(a) == 0:
        return lab
    out = lab.copy()
    w = lab.shape[1]
    reach = max(6, int(round(diameter * _VERTEX_REACH)))
    ks, cs, ds = _four_cell_vertices(lab, a, b, cy, cx, codes)
    for k, c, d in zip(ks, cs, ds, strict=True):
        ya, xa = int(np.floor(cy[k])), int(np.floor(cx[k]))
        y0, x0 = max(0, ya - reach), max(0, xa - reach)
        win = out[y0 : ya + reach + 2, x0 : xa + reach + 2]
        shift = _vertex_shift(g, win, y0, x0, (a[k], b[k], c, d), (cy[k], cx[k]), reach)
        if shift is None or shift <= _VERTEX_KEEP:
            continue
        px = np.unique(np.concatenate([ia[start[k] : stop[k]], ib[start[k] : stop[k]]]))
        py, pxx = px // w, px % w
        sy0, sx0 = max(0, py.min() - 2), max(0, pxx.min() - 2)
        sub = out[sy0 : py.max() + 3, sx0 : pxx.max() + 3]
        if not _touch(sub, a[k], b[k]):  # an earlier vertex already took these pixels
            continue
        core = np.zeros(sub.shape, bool)
        core[py - sy0, pxx - sx0] = True
        # the resolved layout first; if the grid cannot draw it here, the other one
        join = shift > _VERTEX_JOIN
        new = _redraw_vertex(sub, core, (a[k], b[k], c, d), join)
        if new is None:
            new = _redraw_vertex(sub, core, (a[k], b[k], c, d), not join)
        if new is not None:
            sub[...] = new
    return out


# --------------------------------------------------------------------------------------
# corrections
# --------------------------------------------------------------------------------------


def _check_correction(correction, shape) -> np.ndarray:
    corr = np.asarray(correction)
    if corr.shape != tuple(shape):
        raise InputError(
            f"correction mask has shape {corr.shape} but the image has shape {tuple(shape)}; "
            "paint the correction mask on the same pixels as the raw image"
        )
    if not (np.issubdtype(corr.dtype, np.integer) or corr.dtype == bool):
        if not (np.issubdtype(corr.dtype, np.floating) and np.all(corr == np.round(corr))):
            raise InputError(
                f"correction mask has non-integer dtype {corr.dtype}; "
                "use integers 0 (no change), 1 (membrane), 2 (erase membrane), 3 (seed)"
            )
    bad = np.setdiff1d(np.unique(corr), list(CORRECTION_VALUES))
    if len(bad):
        raise InputError(
            f"correction mask has values {bad[:5].tolist()}; valid values are "
            "0 (no change), 1 (membrane), 2 (erase membrane), 3 (seed)"
        )
    return corr.astype(np.uint8)


def _apply_corrections(lab: np.ndarray, corr: np.ndarray):
    """Relabel the first-pass cells according to the marks (see the module docs).

    Returns the corrected labels (0 where the final pass must flood: released
    cells, stroke pixels) and the boolean images of painted membrane and erased
    membrane, which the final pass makes a barrier / a valley.
    """
    lab = lab.copy()
    paint = corr == PAINT_MEMBRANE
    erase = corr == ERASE_MEMBRANE
    seedm = corr == SEED
    top = int(lab.max(initial=0))
    # 1) seeds: the cells a blob touches are released, each blob becomes one cell
    if seedm.any():
        blobs, nb = ndi.label(seedm, structure=np.ones((3, 3)))
        touched = np.unique(lab[seedm])
        lab[np.isin(lab, touched[touched > 0])] = 0
        lab[seedm] = blobs[seedm] + top
        top += nb
    # 2) erase membrane: the cells each stroke touches become one cell
    if erase.any():
        strokes, ns = ndi.label(erase, structure=np.ones((3, 3)))
        grown = ndi.grey_dilation(strokes, size=(3, 3))
        under = (grown > 0) & (lab > 0)
        lut = _merge_groups(
            top + ns, lab[under].astype(np.int64), grown[under].astype(np.int64) + top
        )
        # the stroke pixels themselves belong to the merged cell
        stroke_owner = lut[np.arange(ns + 1) + top]
        stroke_owner[0] = 0
        lab = lut[lab]
        free = erase & ~seedm
        owner = stroke_owner[strokes[free]]
        lab[free] = np.where(owner <= top, owner, 0)
    # 3) paint membrane: each cell a stroke crosses is cut into the pieces it leaves
    if paint.any():
        # the stroke, thickened by one pixel so that it closes small gaps at its ends
        wall = ndi.binary_dilation(paint, structure=np.ones((3, 3), bool))
        crossed = np.unique(lab[wall])
        crossed = crossed[crossed > 0]
        in_crossed = np.isin(lab, crossed)
        # pieces must not connect across the boundary of two touching crossed cells
        rim = np.zeros(lab.shape, bool)
        dh = lab[:, 1:] != lab[:, :-1]
        dv = lab[1:, :] != lab[:-1, :]
        rim[:, 1:] |= dh
        rim[:, :-1] |= dh
        rim[1:, :] |= dv
        rim[:-1, :] |= dv
        inside = in_crossed & ~wall & ~rim
        pieces, npieces = ndi.label(inside, structure=ndi.generate_binary_structure(2, 1))
        # a piece is a new cell only if it is a real part of its cell (>= 15 % of it);
        # crumbs where a stroke overshoots into a neighbour are flooded back instead
        cell_area = np.bincount(lab.ravel(), minlength=top + 1)
        piece_area = np.bincount(pieces.ravel(), minlength=npieces + 1)
        piece_cell = np.zeros(npieces + 1, np.int64)
        piece_cell[pieces[inside]] = lab[inside]
        real = piece_area >= _PIECE_FRACTION * cell_area[piece_cell]
        real[0] = False
        lab[in_crossed] = 0
        keep = inside & real[pieces]
        lab[keep] = pieces[keep] + top
        lab[paint] = 0
    return lab, paint, erase


# --------------------------------------------------------------------------------------
# public functions
# --------------------------------------------------------------------------------------


def segment(
    image,
    *,
    cell_diameter: float | None = None,
    pixel_size: float | None = None,
    invert: bool = False,
    smoothing: float | None = None,
    h: float = 0.15,
    merge_threshold: float = 0.3,
    seeds=None,
    mask=None,
    correction=None,
    min_area: float | None = None,
    edge_fragments: float = 0.2,
    edge_slivers: bool = True,
    watershed_line: bool = False,
    resolve_vertices: bool = False,
) -> np.ndarray:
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
        ``pixel_size``); default ``cell_diameter / 12`` (at least 0.7 px).
    h : float
        Seed depth (h-minima) in units of the local membrane contrast: minima
        of the smoothed image less deep than ``h`` do not start a cell.
        Larger values merge more, smaller values split more.
    merge_threshold : float
        Neighbouring regions are merged when their shared boundary rises above
        their interiors by less than this fraction of the median boundary
        contrast of the image (so it adapts to stain and smoothing). 0 disables
        merging.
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
        exactly one cell). See the module documentation.
    min_area : float, optional
        Regions smaller than this (pixels, or square microns with
        ``pixel_size``) are merged into their neighbour across the weakest
        boundary; default 10 % of the area of a disc of ``cell_diameter``.
        Corrections are applied afterwards and are never undone.
    edge_fragments : float
        Cells cut by the image edge whose area is below this fraction of the
        median cell area (and which are at least 5 px thick) become background
        0; their neighbours then count as border cells. 0 keeps every fragment.
    edge_slivers : bool
        Give their own label to slivers of cells mostly outside the field of view:
        strips 2 px to ``cell_diameter / 4`` deep between a membrane and the image edge
        (step 6 of the module documentation). Not done with user ``seeds``, nor for
        cells that a correction mark touches.
    watershed_line : bool
        False (default): cells touch directly. True: cells are separated by
        1-pixel membrane lines of label 0.
    resolve_vertices : bool
        Re-decide contacts of 1-2 pixels at four-cell vertices from the sub-pixel
        position of the four edges around them (step 8 of the module documentation):
        the contact is removed when the image shows no edge between the two cells,
        and the other pair of cells is made to touch when its edge is resolved.
        Off by default (at a signal-to-noise ratio of 4 it gains 1.6 points of exact
        polygon classes on synthetic tissues, leaves the embryo F1 unchanged but moves
        its CEDH away from the manual one, L1 0.054 / 0.037 -> 0.063 / 0.050; about 1 s
        per 10,000 cells).

    Returns
    -------
    labels : (M, N) ndarray of int32
        0 = membrane / background, cells numbered 1..n.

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
    return _segment_image(**locals())[0]


def _segment_image(
    image, *, cell_diameter, pixel_size, invert, smoothing, h, merge_threshold, seeds, mask,
    correction, min_area, edge_fragments, edge_slivers, watershed_line, resolve_vertices,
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
    sigma = smoothing if smoothing is not None else max(0.7, diameter / _SMOOTH_REL)
    if min_area is None:
        min_area = 0.1 * np.pi * diameter**2 / 4.0
    return _segment(
        f,
        diameter=diameter,
        sigma=sigma,
        h=h,
        merge_threshold=merge_threshold,
        min_area=min_area,
        seeds=seeds,
        mask=mask,
        corr=corr,
        edge_fragments=edge_fragments,
        lines=watershed_line,
        vertices=resolve_vertices,
        slivers=edge_slivers and seeds is None,
    )


def _segment(
    f, *, diameter, sigma, h, merge_threshold, min_area, seeds, mask, corr, edge_fragments, lines,
    vertices=False, slivers=False,
):
    """The pipeline of :func:`segment` on a validated float32 image: ``(labels, ridge)``."""
    from skimage.segmentation import watershed

    shape = f.shape
    fn = _flatten(f, diameter)
    # coarse pass: find the cells on a grid where they are 10-20 pixels across
    k = _coarse_factor(diameter)
    fs = _blur(_block_reduce(fn, k), max(0.7, sigma / k))
    mask_c = None if mask is None else _block_reduce(mask.view(np.uint8), k, "max") > 0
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
        lab = _merge_weak(lab, fs, merge_threshold, min_area / k**2)
    lab = _block_expand(lab, k, shape)
    if mask is not None:
        lab = np.where(mask, lab, 0)
    # fine pass: re-draw every boundary at full resolution, on a lightly smoothed image
    g = _ridge_map(fn, diameter)
    r = max(1, round(diameter / _FINE_REL)) + k // 2
    cores = _cores(lab, r)
    lab = _band_watershed(g, _restore_vanished(lab, cores), mask)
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
        lab = _split_edge_slivers(lab, g, diameter, keep)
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
            if p.kind is p.KEYWORD_ONLY}


def segment_stack(frames: Iterable, *, temporal: bool = True, **kwargs) -> Iterator[np.ndarray]:
    """Segment a stack frame by frame, streaming (two frames of labels in memory at most).

    Parameters
    ----------
    frames : iterable of (M, N) ndarray
        The frames, e.g. ``segtopo.io.iter_frames(path)`` or a 3D array (its
        first axis is iterated), in time order.
    temporal : bool
        Treat the frames as a time-lapse and recover daughters of dividing cells that the
        single-frame segmentation merged with a neighbour (see *Mitotic daughters* below).
        False segments every frame on its own, exactly as :func:`segment`.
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
       two previous cells inside it (the drift between the frames compensated by
       ``segtopo.track.estimate_drift``). The split is kept when the daughter's piece
       holds 0.3 to 0.7 of the mother's area.

    Frames with a correction mask or user seeds are never split (they are
    authoritative). Synthetic time-lapses, whose cells divide without rounding, are
    unchanged. On the real wing-disc time-lapse (``wing_disc_16bit_timelapse``) one cell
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
    per_frame = {}
    for key in ("correction", "seeds", "mask"):
        val = kwargs.get(key)
        if val is None or (isinstance(val, np.ndarray) and val.ndim == 2):
            continue
        per_frame[key] = iter(val)
        kwargs.pop(key)
    options = _segment_defaults()
    for key in kwargs:
        if key not in options:
            raise TypeError(f"segment_stack() got an unexpected keyword argument {key!r}")
    mitosis = _MitosisTracker() if temporal else None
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
        user = {**kwargs, **extra}
        lab, ridge = _segment_image(frame, **{**options, **user})
        if mitosis is not None:
            fixed = user.get("seeds") is not None or (
                user.get("correction") is not None and np.any(user["correction"])
            )
            lab = mitosis.step(lab, ridge, split=not fixed)
        yield lab


# --------------------------------------------------------------------------------------
# time-lapses: daughters of rounded (mitotic) cells
# --------------------------------------------------------------------------------------

_MITOTIC_AREA = 2.0  # a cell in mitosis is enlarged: area >= this x the median cell area
_ROUND = 0.8  # ... and round: 4 pi A / P^2 >= this (square 0.79, two cells ~0.5)
_DAUGHTER = (0.3, 0.7)  # a daughter holds this fraction of its mother's area
_CONTINUES = 0.6  # a cell holding this fraction of a previous cell continues it


def _cell_areas(lab: np.ndarray):
    """Areas (index = label), cells touching the image edge, median area of the others."""
    top = int(lab.max(initial=0))
    area = np.bincount(lab.ravel(), minlength=top + 1)
    edge = np.zeros(top + 1, bool)
    edge[np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])] = True
    inner = (area > 0) & ~edge
    inner[0] = False
    median = float(np.median(area[inner])) if inner.any() else float("inf")
    return area, edge, median


def _circularity(lab: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """``4 pi area / perimeter**2`` of the given cells (skimage's perimeter), one by one."""
    from skimage.measure import regionprops

    sub = np.where(np.isin(lab, cells), lab, 0)
    circ = {r.label: 4 * np.pi * r.area / max(r.perimeter, 1.0) ** 2 for r in regionprops(sub)}
    return np.array([circ.get(int(c), 0.0) for c in cells])


def _shift_labels(lab: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """``lab`` moved by (dy, dx) pixels (array order), 0 where nothing moved in."""
    out = np.zeros_like(lab)
    h, w = lab.shape
    if abs(dy) >= h or abs(dx) >= w:
        return out
    out[max(0, dy) : h + min(0, dy), max(0, dx) : w + min(0, dx)] = lab[
        max(0, -dy) : h + min(0, -dy), max(0, -dx) : w + min(0, -dx)
    ]
    return out


class _MitosisTracker:
    """State of :func:`segment_stack` between frames (one frame of labels).

    The previous frame's labels, areas and median area, its enlarged cells that were seen
    growing into that size (``grew``) and, among them, its cells in mitosis (see the
    Notes of :func:`segment_stack`).
    """

    def __init__(self):
        self.prev = None  # labels of the previous frame
        self.prev_area = None
        self.prev_median = np.inf
        self.grew = np.zeros(0, np.int64)  # labels of the previous frame
        self.mitotic = np.zeros(0, np.int64)  # labels of the previous frame

    def step(self, lab: np.ndarray, ridge, *, split: bool) -> np.ndarray:
        """Labels of the next frame, after the split (when ``split``); updates the state.

        ``ridge`` is the frame's ``(ridge map, core radius, lines)`` from its segmentation.
        """
        prev = self.prev if self.prev is not None and self.prev.shape == lab.shape else None
        sp = None
        divided = np.zeros(0, np.int64)
        if prev is not None and self.mitotic.size:
            sp = self._moved_prev(lab)
            lab, divided = self._split(lab, sp, ridge, split)
        area, edge, median = _cell_areas(lab)
        big = np.flatnonzero(area >= _MITOTIC_AREA * median)
        big = big[big > 0]
        grew_prev, mitotic_prev = self.grew, self.mitotic
        self.grew = self.mitotic = np.zeros(0, np.int64)
        if prev is not None and big.size:
            if sp is None:
                sp = self._moved_prev(lab)
            pred, mutual = _predecessors(lab, sp, big)
            seen = pred > 0
            was_big = self.prev_area[pred] >= _MITOTIC_AREA * self.prev_median
            undivided = seen & ~np.isin(pred, divided)
            # enlarged cells seen growing into that size (a cell always large is not rounding)
            grew = undivided & (~was_big | np.isin(pred, grew_prev))
            # mitosis lasts while the cell's continuation stays enlarged and undivided ...
            inherit = grew & mutual & np.isin(pred, mitotic_prev)
            # ... and starts when a cell that grew is round
            cand = grew & ~inherit & ~edge[big]
            rounded = np.zeros(big.size, bool)
            if cand.any():
                rounded[cand] = _circularity(lab, big[cand]) >= _ROUND
            self.grew, self.mitotic = big[grew], big[inherit | rounded]
        self.prev, self.prev_area, self.prev_median = lab, area, median
        return lab

    def _moved_prev(self, lab):
        """The previous labels moved by the drift of the tissue onto ``lab``."""
        from segtopo._drift import estimate_drift  # drift of the tissue between frames

        dy, dx = estimate_drift(self.prev, lab)
        return _shift_labels(self.prev, int(round(dy)), int(round(dx)))

    def _split(self, lab, sp, ridge, split):
        """Split the merges of daughters with neighbours (when ``split``).

        ``sp`` holds the previous labels moved onto ``lab``. Returns the labels (a copy if
        a cell was split) and the previous cells in mitosis that divided. The work is
        done in the bounding boxes of the few cells in mitosis and of the cells holding a
        piece of them.
        """
        prev = self.prev
        top_p, top = int(prev.max(initial=0)), int(lab.max(initial=0))
        seen = np.bincount(sp.ravel(), minlength=top_p + 1)  # area of each cell in view
        box_p = ndi.find_objects(sp, max_label=top_p)
        out = lab
        box_c = None
        done, divided = set(), []
        g, r, lines = ridge
        for b in self.mitotic.tolist() if split else []:
            if seen[b] == 0:
                continue
            wb = box_p[b - 1]
            share = np.bincount(out[wb][sp[wb] == b], minlength=top + 1)[: top + 1] / seen[b]
            share[0] = 0.0
            for c in np.flatnonzero((share >= _DAUGHTER[0]) & (share <= _DAUGHTER[1])).tolist():
                if c in done:
                    continue
                if box_c is None:
                    box_c = ndi.find_objects(lab)  # a split stays inside its cell's box
                win = _pad_box(box_c[c - 1], r + 1, lab.shape)
                cm = out[win] == c
                held = np.bincount(sp[win][cm], minlength=top_p + 1) / np.maximum(seen, 1)
                held[[0, b]] = 0.0
                a = int(held.argmax())
                if held[a] < _CONTINUES:
                    continue
                piece = _daughter_piece(cm, sp[win], a, b, g[win], r,
                                        (_DAUGHTER[0] * seen[b], _DAUGHTER[1] * seen[b]))
                if piece is None:
                    continue
                if out is lab:
                    out = lab.copy()
                new = int(out.max()) + 1
                w = out[win]
                w[piece] = new
                if lines:  # a 1-pixel membrane line between the two parts
                    both = np.where(np.isin(w, (c, new)), w, 0)
                    w[(_add_lines(both) == 0) & (both > 0)] = 0
                done.add(c)
                divided.append(b)
        return out, np.asarray(divided, np.int64)


def _predecessors(lab: np.ndarray, sp: np.ndarray, cells: np.ndarray):
    """For each of ``cells`` (labels of ``lab``): the previous cell overlapping it most.

    ``sp`` holds the previous labels moved onto ``lab``. Returns the predecessors (0 when
    none overlaps) and whether each cell is in turn the cell of ``lab`` overlapping its
    predecessor most (a mutual best match: the predecessor continues as that cell).
    Vectorised over the pixels of ``cells`` and of their predecessors.
    """
    top_p = int(sp.max(initial=0))
    pred = np.zeros(cells.size, np.int64)
    sel = np.isin(lab, cells) & (sp > 0)
    if not sel.any():
        return pred, np.zeros(cells.size, bool)

    def best(keys, vals, n_vals):
        # the most frequent value per key: (keys, values) sorted by key, count descending
        u, n = np.unique(keys.astype(np.int64) * (n_vals + 1) + vals, return_counts=True)
        k, v = u // (n_vals + 1), u % (n_vals + 1)
        order = np.lexsort((-n, k))
        k, v = k[order], v[order]
        first = np.ones(k.size, bool)
        first[1:] = k[1:] != k[:-1]
        return k[first], v[first]

    k, p = best(lab[sel], sp[sel], top_p)
    pred[np.searchsorted(cells, k)] = p
    # the cell of lab holding most of each predecessor
    back = np.isin(sp, p) & (lab > 0)
    bp, bk = best(sp[back], lab[back], int(lab.max(initial=0)))
    holder = np.zeros(top_p + 1, np.int64)
    holder[bp] = bk
    return pred, (pred > 0) & (holder[pred] == cells)


def _pad_box(box, pad: int, shape) -> tuple[slice, slice]:
    """The slices ``box`` widened by ``pad`` pixels on every side, clipped to ``shape``."""
    return tuple(slice(max(0, sl.start - pad), min(n, sl.stop + pad))
                 for sl, n in zip(box, shape, strict=True))


def _daughter_piece(cm, sp, a, b, g, r, piece_range):
    """The part of cell ``cm`` (a mask) that belongs to the previous cell ``b``, not ``a``.

    ``sp`` holds the previous labels moved onto the current frame (same window as
    ``cm``). The cores (``r`` px erosion) of ``a`` and ``b`` inside the cell seed a
    watershed of the ridge map ``g`` restricted to the cell. Returns ``b``'s part (a
    mask), or None when a core is missing or the part is not within ``piece_range``
    (pixels).
    """
    from skimage.segmentation import watershed

    cores = _cores(sp, r)
    markers = np.where(cm & (cores == a), 1, 0) + np.where(cm & (cores == b), 2, 0)
    if not ((markers == 1).any() and (markers == 2).any()):
        return None
    piece = watershed(g, markers, mask=cm) == 2
    if not piece_range[0] <= int(piece.sum()) <= piece_range[1]:
        return None
    return piece

