"""Small helpers shared by the steps of :mod:`segtopo.segment`.

Gaussian smoothing, sequential relabelling, unit conversion, contact pairs, merge groups,
4-connected pieces.

Imports: numpy, scipy, OpenCV; no segtopo module (the bottom of the package).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import sparse
from scipy.sparse import csgraph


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
    # horizontal contacts, then vertical ones, each in row-major order
    r, c = np.nonzero((lab[:, :-1] != lab[:, 1:]) & (lab[:, :-1] > 0) & (lab[:, 1:] > 0))
    ha = r.astype(np.int64) * w + c
    r, c = np.nonzero((lab[:-1] != lab[1:]) & (lab[:-1] > 0) & (lab[1:] > 0))
    va = r.astype(np.int64) * w + c
    ia = np.concatenate([ha, va])
    ib = np.concatenate([ha + 1, va + w])
    return flat[ia], flat[ib], ia, ib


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
