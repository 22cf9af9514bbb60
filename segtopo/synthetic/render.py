"""Noisy fluorescence images of label images (the *Rendering* section), :func:`render_membrane`.

Imports: the ground floor (``segtopo._validate``) only; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from segtopo._validate import InputError, check_labels, check_positive

DEFAULT_NOISE = 0.25
"""Default ``noise`` of :func:`render_membrane`: 1 / SNR of the membrane (SNR 4)."""


def _membrane_mask(labels: np.ndarray) -> np.ndarray:
    """Label-0 pixels, plus a 1-px line where two labels touch directly."""
    m = labels == 0
    m[:, :-1] |= labels[:, :-1] != labels[:, 1:]
    m[:-1, :] |= labels[:-1, :] != labels[1:, :]
    return m


def _smooth_field(rng, shape, scale):
    """Zero-mean, unit-std smooth random field with correlation length ~ ``scale`` px."""
    f = ndi.gaussian_filter(rng.standard_normal(shape), max(scale, 0.5), mode="wrap")
    sd = f.std()
    return f / sd if sd > 0 else f


def _junction_gains(labels, mem, seed, gain, fade, fade_to) -> np.ndarray:
    """Per-pixel brightness factor of the membrane: one random factor per junction.

    A membrane pixel belongs to the junction of the lowest and highest cell label in its
    3 x 3 neighbourhood. The factors come from their own generator (derived from
    ``seed``), so the rest of the image is the one rendered without flicker.
    """
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    lab = labels.astype(np.int64)
    top = int(lab.max(initial=0)) + 1
    hi = ndi.maximum_filter(lab, size=3)
    lo = ndi.minimum_filter(np.where(lab > 0, lab, top), size=3)
    pair = mem & (lo < top) & (lo < hi)
    keys, inv = np.unique(lo[pair] * top + hi[pair], return_inverse=True)
    g = rng.uniform(*gain, keys.size) if gain is not None else np.ones(keys.size)
    if fade > 0:
        g[rng.random(keys.size) < fade] = fade_to
    out = np.ones(labels.shape)
    out[pair] = g[inv]
    return out


def _default_gain(dtype):
    """(counts of the membrane at full illumination above the offset, offset) for a dtype."""
    if np.issubdtype(dtype, np.integer):
        if np.iinfo(dtype).max > 255:
            return 4000.0, 100.0
        return 80.0, 10.0
    return None, 0.0


def _check_flicker(junction_gain, junction_fade, fade_to) -> None:
    """Raise InputError unless the junction flicker options of render_membrane are valid."""
    if junction_gain is not None:
        try:
            g_lo, g_hi = (float(v) for v in junction_gain)
        except (TypeError, ValueError):
            raise InputError(f"junction_gain must be a pair (low, high), got "
                             f"{junction_gain!r}") from None
        if not 0 <= g_lo <= g_hi:
            raise InputError(f"junction_gain must satisfy 0 <= low <= high, got {junction_gain!r}")
    for name, v in (("junction_fade", junction_fade), ("fade_to", fade_to)):
        if not 0 <= float(v) <= 1:
            raise InputError(f"{name} must be in [0, 1], got {v!r}")


def _check_dtype(dtype) -> np.dtype:
    """The output dtype of render_membrane: an unsigned integer or float numpy dtype."""
    try:
        dtype = np.dtype(dtype)
    except TypeError:
        raise InputError(f"dtype must be a numpy dtype such as 'uint16', got {dtype!r}") from None
    if not (np.issubdtype(dtype, np.unsignedinteger) or np.issubdtype(dtype, np.floating)):
        raise InputError(f"dtype must be an unsigned integer or float type, got {dtype}")
    return dtype


def _illumination(rng, shape, illumination: float) -> np.ndarray:
    """Uneven illumination: tilted plane + vignetting, rescaled to [1 - illumination, 1]."""
    yy, xx = np.indices(shape, dtype=float)
    yy = yy / max(shape[0] - 1, 1) - 0.5
    xx = xx / max(shape[1] - 1, 1) - 0.5
    ang = rng.uniform(0, 2 * np.pi)
    cy, cx = rng.uniform(-0.25, 0.25, 2)
    light = -(np.cos(ang) * yy + np.sin(ang) * xx) - 1.5 * ((yy - cy) ** 2 + (xx - cx) ** 2)
    span = light.max() - light.min()
    light = (light - light.min()) / span if span > 0 else np.ones(shape)
    return 1 - illumination + illumination * light


def render_membrane(
    labels,
    *,
    noise: float = DEFAULT_NOISE,
    blur_sigma: float = 1.0,
    illumination: float = 0.3,
    background: float = 0.3,
    cytoplasm_variation: float = 0.2,
    membrane_variation: float = 0.2,
    read_noise: float = 2.0,
    seed: int | None = 0,
    dtype=np.uint16,
    junction_gain: tuple[float, float] | None = None,
    junction_fade: float = 0.0,
    fade_to: float = 0.1,
) -> np.ndarray:
    """Render a label image as a noisy fluorescence image of a membrane marker.

    Model (in photons): bright membrane (label 0, or a 1-px line where labels touch) with a
    smooth +-``membrane_variation`` texture, on a cytoplasmic background of
    ``background`` x the membrane contrast (each cell's level varies by
    ``cytoplasm_variation``, log-normal); blurred by a Gaussian PSF of ``blur_sigma`` px
    (scaled so that a straight 1-px line peaks at contrast 1 above the background);
    multiplied by an uneven illumination that falls smoothly from 1 to
    ``1 - illumination`` across the field (a tilted plane plus vignetting); then Poisson
    (shot) noise and Gaussian read noise (``read_noise`` photons rms).

    The photon scale follows from ``noise``: at full illumination the membrane contrast
    (mean membrane-line peak minus mean cytoplasm) is ``1 / noise`` times the noise
    standard deviation in the cytoplasm, i.e. ``noise = 1 / SNR``. The default
    ``noise=0.25`` (SNR 4, about 7 photons of contrast over 2 of background) resembles a
    live spinning-disc / confocal E-cadherin image; in the dimmest corner the SNR is about
    ``4 * sqrt(1 - illumination)`` = 3.3. ``noise=0`` gives the expected image without
    noise.

    Parameters
    ----------
    labels : (Y, X) ndarray of int
        Cell labels, 0 = membrane.
    noise : float
        1 / SNR of the membrane at full illumination (>= 0).
    blur_sigma : float
        Standard deviation of the Gaussian PSF in pixels (>= 0).
    illumination : float
        Fractional fall-off of the illumination across the field, in [0, 1).
    background : float
        Mean cytoplasmic level relative to the membrane contrast (>= 0).
    cytoplasm_variation, membrane_variation : float
        Relative spread of the cytoplasmic level between cells, and of the membrane
        brightness along the membrane (>= 0).
    read_noise : float
        Camera read noise in photons rms (>= 0).
    junction_gain : (float, float), optional
        Junction flicker: each junction (the membrane between one pair of cells) gets its
        own brightness factor, uniform in this range (e.g. ``(0.4, 1.0)``), drawn anew at
        every call, so each frame of a movie differs, as real junctions do.
    junction_fade : float
        Fraction of the junctions that fade to ``fade_to`` x their brightness in this
        image (e.g. 0.06: a junction lost for a frame), in [0, 1].
    fade_to : float
        Brightness factor of a faded junction, in [0, 1].
    seed : int or None
        Seed of ``numpy.random.default_rng``.
    dtype : numpy dtype
        Output dtype. Integer types get a camera offset and gain: uint16 maps the
        membrane at full illumination to about 4000 counts over an offset of 100 (a 12-bit
        range; the brightest vertices reach about 12000), uint8 to 80 over 10 (a few vertex
        pixels may saturate); float types return photons.

    Returns
    -------
    image : (Y, X) ndarray of ``dtype``

    Examples
    --------
    >>> from segtopo.synthetic import voronoi_tissue
    >>> t = voronoi_tissue((120, 150), cell_diameter=20, seed=0)
    >>> img = render_membrane(t.labels, seed=0)
    >>> img.shape, img.dtype.name
    ((120, 150), 'uint16')
    """
    labels = check_labels(labels)
    noise = check_positive(noise, name="noise", allow_zero=True)
    blur_sigma = check_positive(blur_sigma, name="blur_sigma", allow_zero=True)
    illumination = check_positive(illumination, name="illumination", allow_zero=True)
    if illumination >= 1:
        raise InputError(
            f"illumination must be in [0, 1) (the fractional fall-off), got {illumination!r}"
        )
    background = check_positive(background, name="background", allow_zero=True)
    cytoplasm_variation = check_positive(
        cytoplasm_variation, name="cytoplasm_variation", allow_zero=True
    )
    membrane_variation = check_positive(
        membrane_variation, name="membrane_variation", allow_zero=True
    )
    read_noise = check_positive(read_noise, name="read_noise", allow_zero=True)
    _check_flicker(junction_gain, junction_fade, fade_to)
    dtype = _check_dtype(dtype)

    rng = np.random.default_rng(seed)
    shape = labels.shape
    mem = _membrane_mask(labels)
    ncell = max(1, len(np.unique(labels[~mem])))
    cell_scale = np.sqrt(labels.size / ncell)

    # membrane texture and per-cell cytoplasm
    texture = np.clip(1 + membrane_variation * _smooth_field(rng, shape, cell_scale / 3), 0.2, None)
    top = int(labels.max(initial=0))
    levels = background * np.exp(
        cytoplasm_variation * rng.standard_normal(top + 1) - cytoplasm_variation**2 / 2
    )
    levels[0] = background
    truth = levels[labels]
    signal = mem * texture
    flicker = None
    if junction_gain is not None or junction_fade > 0:
        flicker = signal * _junction_gains(labels, mem, seed, junction_gain, junction_fade,
                                           fade_to)
    if blur_sigma > 0:
        truth = ndi.gaussian_filter(truth, blur_sigma, mode="nearest")
        signal = ndi.gaussian_filter(signal, blur_sigma, mode="nearest")
        if flicker is not None:
            flicker = ndi.gaussian_filter(flicker, blur_sigma, mode="nearest")
    if mem.any():  # contrast 1 on the median membrane pixel after the blur (no flicker)
        peak = np.median(signal[mem])
        signal = signal / peak if peak > 0 else signal
        if flicker is not None:
            flicker = flicker / peak if peak > 0 else flicker
    if flicker is not None:
        signal = flicker
    truth = truth + signal

    light = _illumination(rng, shape, illumination)

    if noise > 0:
        # contrast k photons, cytoplasm variance k * background + read_noise^2
        b, r = background, read_noise
        k = (b + np.sqrt(b * b + 4 * noise * noise * r * r)) / (2 * noise * noise)
        photons = rng.poisson(k * light * truth).astype(float)
        photons += rng.normal(0.0, r, shape) if r > 0 else 0.0
    else:
        k = 1.0
        photons = light * truth

    gain, offset = _default_gain(dtype)
    if gain is None:
        return photons.astype(dtype)
    scale = gain / (k * (1 + background))
    out = np.rint(offset + scale * photons)
    info = np.iinfo(dtype)
    return np.clip(out, info.min, info.max).astype(dtype)
