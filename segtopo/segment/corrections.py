"""Manual-correction masks (step 4 of :mod:`segtopo.segment`).

Their values, their validation, and how paint / erase / seed marks change the cells.

Imports: the ground floor (``segtopo._validate``) and ``segtopo.segment._shared``;
never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from segtopo._validate import InputError
from segtopo.segment._shared import _merge_groups

CORRECTION_VALUES = {0: "no change", 1: "membrane", 2: "erase membrane", 3: "seed"}
"""Meaning of the values of a manual-correction mask."""

PAINT_MEMBRANE = 1
ERASE_MEMBRANE = 2
SEED = 3

_PIECE_FRACTION = 0.15  # smallest piece of a cell cut by a painted membrane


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
    """Relabel the first-pass cells according to the marks (see the package docs).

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
