"""Tissue Analyzer files: membrane skeletons <-> label images, and their folder layout.

``<dir>/<name>/handCorrection.tif`` (or ``.png``): 8-bit, membrane = 255, cells the
4-connected regions of 0. :func:`skeleton_from_labels` writes what Tissue Analyzer writes
(1-px, 8-connected membranes between 4-connected cells, no 2 x 2 membrane blocks), so a
round trip keeps every interior cell's neighbours. The public names are re-exported by
:mod:`segtopo.io`, which is where users find them.

Imports: the ground floor (``segtopo._atomic``, ``segtopo._validate``) only; the reader of a
folder, which needs io's frame reader, is :func:`segtopo.io.read_tissue_analyzer`.
"""

from __future__ import annotations

import itertools
import re
import warnings
from pathlib import Path

import numpy as np
from scipy import ndimage as ndi

from segtopo._atomic import write_tiff
from segtopo._validate import InputError, check_labels

_TA_NAMES = ("handCorrection.tif", "handCorrection.png")

def labels_from_skeleton(skeleton, *, source=None) -> np.ndarray:
    """Label the cells of a membrane skeleton (Tissue Analyzer convention).

    Parameters
    ----------
    skeleton : (Y, X) or (Y, X, 3|4) ndarray
        Membrane = non-zero (255 in Tissue Analyzer), cells = the 4-connected regions of 0.
        RGB(A) input is read from channel 0.

    Returns
    -------
    labels : (Y, X) ndarray of int32
        0 on the membrane, 1..N for the cells in raster order.
    """
    sk = np.asarray(skeleton)
    if sk.ndim == 3 and sk.shape[2] in (3, 4):
        sk = sk[..., 0]
    if sk.ndim != 2:
        raise InputError(
            f"{source or 'skeleton'}: expected a 2D membrane skeleton, got shape {sk.shape}"
        )
    cells = sk == 0
    labels, n = ndi.label(cells, structure=ndi.generate_binary_structure(2, 1))
    if n == 0:
        raise InputError(
            f"{source or 'skeleton'}: has no cells (no pixel is 0); Tissue Analyzer skeletons "
            "have membrane = 255 and cells = 0"
        )
    return labels.astype(np.int32, copy=False)


_N4 = ((-1, 0), (1, 0), (0, -1), (0, 1))


def _shifted(a: np.ndarray, dy: int, dx: int, fill) -> np.ndarray:
    """``out[y, x] = a[y + dy, x + dx]``, ``fill`` outside the image."""
    k = max(abs(dy), abs(dx), 1)
    p = np.pad(a, k, constant_values=fill)
    return p[k + dy:k + dy + a.shape[0], k + dx:k + dx + a.shape[1]]


def _pair_set(lab: np.ndarray, background: int = 0) -> set:
    """Cell pairs in contact, by the rule of :func:`segtopo.topology.neighbor_pairs`.

    Direct 4-adjacency, or facing each other across one 0 pixel along a row or a column;
    pairs with ``background`` are left out. (Kept here so that io does not import the
    topology stage; the tests check both give the same pairs.)
    """
    mem_h = lab[:, 1:-1] == 0
    mem_v = lab[1:-1, :] == 0
    a = np.concatenate([lab[:, :-1].ravel(), lab[:-1, :].ravel(),
                        lab[:, :-2][mem_h], lab[:-2, :][mem_v]])
    b = np.concatenate([lab[:, 1:].ravel(), lab[1:, :].ravel(),
                        lab[:, 2:][mem_h], lab[2:, :][mem_v]])
    keep = (a != b) & (a > 0) & (b > 0)
    if background > 0:
        keep &= (a != background) & (b != background)
    lo, hi = np.minimum(a[keep], b[keep]), np.maximum(a[keep], b[keep])
    return set(zip(lo.tolist(), hi.tolist(), strict=True))


def _release(m: np.ndarray, lab: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    """Give membrane pixels back to their cell wherever the cells stay 4-separated.

    A membrane pixel is released when each 4-neighbour is membrane or of its own label,
    and at least one is a (non-membrane) pixel of its label. Done on the two colours of a
    checkerboard in turn, so that no two 4-adjacent pixels are released at once.
    """
    parity = np.add.outer(np.arange(lab.shape[0]), np.arange(lab.shape[1])) % 2
    while True:
        changed = False
        for colour in (0, 1):
            ok = m & ~fixed & (parity == colour)
            joins = np.zeros(lab.shape, bool)
            for dy, dx in _N4:
                nm = _shifted(m, dy, dx, True)
                same = _shifted(lab, dy, dx, -1) == lab
                ok &= nm | same
                joins |= ~nm & same
            ok &= joins
            if ok.any():
                m[ok] = False
                changed = True
        if not changed:
            return m


def _unmark(m, lab, fixed, y, x) -> bool:
    """Give pixel (y, x) back to its cell; 4-neighbours of other cells become membrane."""
    if fixed[y, x]:
        return False
    h, w = lab.shape
    m[y, x] = False
    own = False
    for dy, dx in _N4:
        q = (y + dy, x + dx)
        if 0 <= q[0] < h and 0 <= q[1] < w and not m[q]:
            if lab[q] != lab[y, x]:
                m[q] = True
            else:
                own = True
    if not own:  # an island: join it to its cell through its own membrane neighbours
        for dy, dx in _N4:
            q = (y + dy, x + dx)
            if 0 <= q[0] < h and 0 <= q[1] < w and m[q] and lab[q] == lab[y, x] \
                    and not fixed[q]:
                m[q] = False
                for ey, ex in _N4:
                    r = (q[0] + ey, q[1] + ex)
                    if 0 <= r[0] < h and 0 <= r[1] < w and not m[r] and lab[r] != lab[q]:
                        m[r] = True
    return True


def _blocks(m: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    """Upper-left corners of 2 x 2 blocks of membrane between cells.

    Blocks with a pixel that is 0 / outside in the labels do not count: there a thick
    membrane region is what the labels say.
    """
    free = ~(fixed[:-1, :-1] | fixed[1:, :-1] | fixed[:-1, 1:] | fixed[1:, 1:])
    return m[:-1, :-1] & m[1:, :-1] & m[:-1, 1:] & m[1:, 1:] & free


def _window_score(m, lab, fixed, target) -> int:
    """Score of a window: the higher, the closer its skeleton is to the labels.

    True pairs minus twice the false ones, minus three per extra piece of a cell and one
    per 2 x 2 block of membrane (not counting the outside / 0 regions).
    """
    rw = np.where(m | fixed, 0, lab)
    pairs = _pair_set(rw)
    n_pieces = ndi.label(rw > 0)[1]  # cells never 4-touch, so this counts pieces
    n_cells = np.unique(rw[rw > 0]).size
    blocks = int(_blocks(m, fixed).sum())
    return len(pairs & target) - 2 * len(pairs - target) - 3 * (n_pieces - n_cells) - blocks


def _improve(m, lab, fixed, target, y, x, *, thorough: bool = False, reach: int = 2,
             margin: int = 5) -> bool:
    """Try flipping one or two membrane pixels near (y, x); keep the best that helps.

    Pairs of flips are tried only when no single flip helps; ``thorough`` tries them
    all, and then three or four membrane pixels given back at once.

    Works on a window around (y, x): a flip and the pixels it forces change at most
    ``reach + 2`` pixels away, well inside the ``margin`` the score looks at.
    """
    y0, x0 = max(0, y - reach - margin), max(0, x - reach - margin)
    sl = (slice(y0, y + reach + margin + 1), slice(x0, x + reach + margin + 1))
    ms, ls, fs = m[sl], lab[sl], fixed[sl]
    cy, cx = y - y0, x - x0
    labs_before = np.unique(np.where(ms | fs, 0, ls))
    base = _window_score(ms, ls, fs, target)
    moves = [(py, px)
             for py in range(max(0, cy - reach), min(ms.shape[0], cy + reach + 1))
             for px in range(max(0, cx - reach), min(ms.shape[1], cx + reach + 1))
             if not fs[py, px]]

    def apply(trial, p):
        if trial[p]:
            return _unmark(trial, ls, fs, *p)
        trial[p] = True
        return True

    best, best_m = base, None
    singles = [(p,) for p in moves]
    doubles = list(itertools.combinations(moves, 2))
    groups = [singles, doubles]
    if thorough:  # up to four cell pixels given back at once (a vertex redrawn)
        marked = [p for p in moves if ms[p]]
        groups += [list(itertools.combinations(marked, 3)),
                   list(itertools.combinations(marked, 4))]
    for group in groups:  # more flips only when fewer do not help
        for flips in group:
            trial = ms.copy()
            if not all(apply(trial, p) for p in flips):
                continue
            sc = _window_score(trial, ls, fs, target)
            if sc > best and np.isin(labs_before, np.where(trial | fs, 0, ls)).all():
                best, best_m = sc, trial
        if best_m is not None and not thorough:
            break
    if best_m is None:
        return False
    m[sl] = best_m
    return True


def _trouble_spots(m, lab, fixed, target):
    """Pixels where the skeleton goes wrong.

    Where a pair is lost or invented, a cell is cut in pieces, or a 2 x 2 block of
    membrane sits.
    """
    rw = np.where(m | fixed, 0, lab)
    have = _pair_set(rw)
    spots = []
    for a, b in sorted((target - have) | (have - target)):
        near = ndi.binary_dilation(lab == b, iterations=2)
        ys, xs = np.nonzero((lab == a) & near)
        if ys.size:
            spots.append((int(ys[ys.size // 2]), int(xs[ys.size // 2])))
    ys, xs = np.nonzero(_blocks(m, fixed))
    spots += list(zip(ys.tolist(), xs.tolist(), strict=True))
    pieces, n = ndi.label(rw > 0)
    if n > np.unique(rw[rw > 0]).size:
        counts = np.bincount(pieces.ravel())
        first = {}
        for piece in np.argsort(-counts[1:], kind="stable") + 1:  # largest piece first
            ys, xs = np.nonzero(pieces == piece)
            v = int(rw[ys[0], xs[0]])
            if v in first:
                spots.append((int(ys[0]), int(xs[0])))
            first.setdefault(v, piece)
    return spots


def _repair(m, lab, fixed, target, *, rounds: int = 6):
    """Local search around every lost or invented pair, cut cell and 2 x 2 block.

    First the quick search, then the thorough one where trouble remains.
    """
    for thorough in (False, True):
        for _ in range(rounds):
            spots = _trouble_spots(m, lab, fixed, target)
            if not spots:
                return m
            changed = False
            for y, x in spots:
                changed |= _improve(m, lab, fixed, target, y, x, thorough=thorough)
            if not changed:
                break
    return m


def skeleton_from_labels(labels, *, background: int = 0) -> np.ndarray:
    """Return an 8-bit Tissue Analyzer skeleton (membrane 255) separating every cell.

    Written as Tissue Analyzer writes: the cells are the 4-connected regions of 0, the
    membranes 1-pixel, 8-connected lines between them, with no 2 x 2 block of membrane
    between cells. Read back (:func:`labels_from_skeleton`), every cell keeps its
    neighbours by the rule of :func:`segtopo.topology.neighbor_pairs` (cells touching
    directly or across one membrane pixel): the membrane goes on one side of each
    boundary, pixels that are not needed to separate two cells are given back to their
    cell, and where a contact of one or two pixels is lost at a vertex (or two cells
    would face each other across one pixel without touching), the membrane of a few
    pixels around it is chosen by trying every pattern.

    Parameters
    ----------
    labels : (Y, X) ndarray of int
        0 = membrane / background (kept as membrane).
    background : int
        Label of an outside region besides 0 (written as membrane, not as a cell).

    Returns
    -------
    skeleton : (Y, X) ndarray of uint8
        255 on the membrane, 0 in the cells.

    Examples
    --------
    >>> import numpy as np
    >>> lab = np.repeat(np.repeat(np.array([[1, 2], [3, 4]]), 3, 0), 3, 1)
    >>> (skeleton_from_labels(lab) // 255)
    array([[0, 0, 1, 0, 0, 0],
           [0, 0, 1, 0, 0, 0],
           [1, 1, 1, 1, 1, 1],
           [0, 0, 1, 0, 0, 0],
           [0, 0, 1, 0, 0, 0],
           [0, 0, 1, 0, 0, 0]], dtype=uint8)
    """
    lab = check_labels(labels).astype(np.int64)
    fixed = lab == 0
    if background:
        fixed |= lab == int(background)
    cells = np.where(fixed, 0, lab)
    # the membrane on the upper / left side of every boundary between two cells
    m = fixed.copy()
    m[:, :-1] |= (cells[:, :-1] != cells[:, 1:]) & (cells[:, :-1] > 0) & (cells[:, 1:] > 0)
    m[:-1, :] |= (cells[:-1, :] != cells[1:, :]) & (cells[:-1, :] > 0) & (cells[1:, :] > 0)
    m = _release(m, lab, fixed)
    target = _pair_set(lab, int(background))
    m = _repair(m, lab, fixed, target)
    have = _pair_set(np.where(m | fixed, 0, lab))
    if have != target:
        bad = sorted((target - have) | (have - target))
        warnings.warn(
            f"{len(bad)} cell pair(s) could not keep their contact in a 1-pixel skeleton "
            f"(cells only a few pixels wide there): {bad[:5]}; their neighbour counts will "
            "differ when the skeleton is read back", UserWarning, stacklevel=2)
    return np.where(m, 255, 0).astype(np.uint8)


def find_tissue_analyzer(folder) -> list[str]:
    """Return the names of the Tissue Analyzer image folders inside ``folder`` (sorted).

    A folder counts when it holds ``handCorrection.tif`` or ``handCorrection.png``. When
    ``folder`` itself is such an image folder, ``["."]`` is returned.
    """
    folder = Path(folder)
    if any((folder / n).is_file() for n in _TA_NAMES):
        return ["."]
    names = [
        d.name for d in folder.iterdir()
        if d.is_dir() and any((d / n).is_file() for n in _TA_NAMES)
    ]
    return sorted(names, key=lambda s: [int(t) if t.isdigit() else t
                                        for t in re.split(r"(\d+)", s)])


def write_tissue_analyzer(folder, name: str, labels_or_skeleton, *, background: int = 0) -> Path:
    """Write ``<folder>/<name>/handCorrection.tif`` (8-bit, membrane 255) for Tissue Analyzer.

    Parameters
    ----------
    folder : str or Path
    name : str
        The image name (the sub-folder).
    labels_or_skeleton : (Y, X) ndarray
        A label image (converted with :func:`skeleton_from_labels`, which keeps every
        cell's neighbours) or an 8-bit skeleton with values 0 and 255.
    background : int
        Label of an outside region besides 0 (e.g. 1), written as membrane.

    Returns
    -------
    Path of the written file.
    """
    arr = np.asarray(labels_or_skeleton)
    if arr.dtype == np.uint8 and set(np.unique(arr).tolist()) <= {0, 255}:
        sk = arr
    else:
        sk = skeleton_from_labels(arr, background=background)
    out = Path(folder) / name / "handCorrection.tif"
    return write_tiff(out, sk, compression=None)
