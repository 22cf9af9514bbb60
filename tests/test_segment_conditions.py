"""Defaults that hold across imaging conditions (issue 13): the noise-matched smoothing."""

import numpy as np
import pytest
from scipy import ndimage as ndi

from segtopo import segment as seg
from segtopo import synthetic
from segtopo.segment.frame import _smoothing_rel
from segtopo.segment.watershed import _contrast_to_noise
from test_segment import matched


def f1(pred, truth):
    """Cell F1 with one-to-one matches at IoU >= 0.5."""
    tp, n_pred, n_true = matched(pred, truth)
    return 2 * tp / (n_pred + n_true)


def naive(image, diameter):
    from skimage import measure, morphology, segmentation

    s = ndi.gaussian_filter(image.astype(float), max(1.0, 1.5 * diameter / 14))
    markers = measure.label(morphology.h_minima(s, 0.02 * (s.max() - s.min())))
    return segmentation.watershed(s, markers)


def test_contrast_to_noise_rises_with_the_snr_and_sets_the_smoothing():
    t = synthetic.voronoi_tissue((200, 240), cell_diameter=20, seed=2)
    cnr = [_contrast_to_noise(synthetic.render_membrane(t.labels, noise=1 / s, seed=2)
                              .astype(np.float32), 20.0) for s in (3, 8, 16)]
    assert cnr[0] < 7 < cnr[1] < cnr[2]
    assert _smoothing_rel(cnr[0]) == 10.0 and _smoothing_rel(cnr[2]) == 12.0
    assert _smoothing_rel(8.0) == pytest.approx(11.0)


def test_noisy_8bit_small_cells_beat_the_naive_watershed(monkeypatch):
    """A notum-like image (14-px cells, SNR 3, 8-bit, uneven light; every true cell scored,
    slivers at the edge too): 0.941 observed, 0.912 with the smoothing of clean images,
    0.902 for the naive watershed."""
    t = synthetic.voronoi_tissue((240, 280), cell_diameter=14, seed=5)
    image = synthetic.render_membrane(t.labels, noise=1 / 3, blur_sigma=1.2, illumination=0.5,
                                      dtype=np.uint8, seed=5)
    before = image.copy()
    ours = f1(seg.segment(image), t.labels)
    np.testing.assert_array_equal(image, before)
    assert ours >= 0.93
    assert ours > f1(naive(image, seg.estimate_cell_diameter(image)), t.labels) + 0.02
    monkeypatch.setattr("segtopo.segment.frame._SMOOTH_REL_NOISY", 12)
    assert ours > f1(seg.segment(image), t.labels) + 0.02
