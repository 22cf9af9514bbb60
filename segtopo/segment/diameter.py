"""The typical cell diameter of a membrane image, from its autocorrelation.

Imports: the ground floor (``segtopo._validate``) and ``segtopo.segment._shared``;
never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np

from segtopo._validate import InputError, check_image
from segtopo.segment._shared import _smooth

_DIAMETER_RANGE = (4.0, 400.0)
_ACF_CROP = 512
_ACF_CALIBRATION = 1.2
_ACF_MIN_DEPTH = 0.01
_ACF_MIN_FACTOR = 1.9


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
