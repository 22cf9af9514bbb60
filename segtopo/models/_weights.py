"""Small helpers of :mod:`segtopo.models`: weights in log space, classes, shift matrices.

Imports: the ground floor (``segtopo._validate``) only; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from segtopo._validate import InputError

_EXP_MAX = 700.0


def _as_weights(values, n, *, name, allow_zero=True) -> np.ndarray:
    """Return validated log weights (``-inf`` for zero weights) from positive values."""
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.ndim != 1 or arr.size != n:
        raise InputError(
            f"{name} must have one value per class ({n} values), got {arr.size}: "
            f"{np.atleast_1d(arr).tolist()}"
        )
    low, high = arr.min(), arr.max()  # NaN propagates into both
    if np.isfinite(low) and np.isfinite(high) and 0 <= low and 0 < high and (
            allow_zero or low > 0):  # valid: the checks below only name the problem
        with np.errstate(divide="ignore"):
            return np.log(arr)  # -inf for zero weights
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} has NaN or infinite entries: {arr.tolist()}; give finite weights")
    if np.any(arr < 0):
        raise InputError(f"{name} has negative entries: {arr.tolist()}; weights must be >= 0")
    if not np.any(arr > 0):
        raise InputError(f"{name} is all zeros; give at least one positive weight")
    if not allow_zero and np.any(arr == 0):
        raise InputError(f"{name} has zero entries: {arr.tolist()}; weights must be > 0")
    out = np.full(n, -np.inf)
    pos = arr > 0
    out[pos] = np.log(arr[pos])
    return out


def _as_log_weights(values, n, *, name) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1 or arr.size != n:
        raise InputError(f"{name} must have one value per class ({n} values), got {arr.size}")
    if np.any(np.isnan(arr)) or np.any(arr == np.inf):
        raise InputError(f"{name} has NaN or +inf entries: {arr.tolist()}")
    if not np.any(np.isfinite(arr)):
        raise InputError(f"{name} is all -inf (all weights zero); give a positive weight")
    return arr


def _as_float(value, *, name, bound=None) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(v):
        raise InputError(f"{name} must be finite, got {value!r}")
    if bound is not None and abs(v) > bound:
        raise InputError(f"{name} must be within +-{bound:g}, got {v!r}")
    return v


def _normalised(lw: np.ndarray, p: np.ndarray):
    """Return ``(w p / S, w / S)`` for log weights ``lw`` without overflow or underflow.

    ``S = sum w p``. When no weighted class holds probability (``S == 0``) both are zero
    (no event of this kind can happen).
    """
    finite = np.isfinite(lw)
    m = lw[finite].max()
    wt = np.exp(lw - m)  # exp(-inf) = 0 quietly
    s = wt @ p
    if abs(s) > 1e-250:
        return wt * p / s, wt / s
    if np.all(p >= 0) and np.any(p[finite] > 0):
        good = finite & (p > 0)
        lq = np.full(p.shape, -np.inf)
        lq[good] = lw[good] + np.log(p[good])
        ls = logsumexp(lq)
        return np.exp(lq - ls), np.exp(np.minimum(lw - ls, _EXP_MAX))
    return np.zeros_like(p), np.zeros_like(p)


def _normalised_w(lw: np.ndarray, wt: np.ndarray, p: np.ndarray):
    """:func:`_normalised` with the scaled weights ``wt = exp(lw - max lw)`` precomputed."""
    s = wt @ p
    if abs(s) > 1e-250:
        return wt * p / s, wt / s
    return _normalised(lw, p)


def _scaled_weights(model, lw) -> np.ndarray:
    """``exp(lw - max lw)`` for a term's log weights, from the model's cache."""
    for _, _, lw_k, wt in model._prepared()[0]:
        if lw_k is lw:
            return wt
    return np.exp(lw - lw[np.isfinite(lw)].max())


def _softmax(lq: np.ndarray) -> np.ndarray:
    """``exp(lq - logsumexp(lq))`` for finite ``lq`` (a distribution from log weights)."""
    e = np.exp(lq - lq.max())
    return e / e.sum()


def _drop_nearest(values: np.ndarray, target: float) -> np.ndarray:
    """``values`` without the entry nearest ``target`` (``np.delete`` without overhead)."""
    keep = np.ones(values.size, dtype=bool)
    keep[int(np.argmin(np.abs(values - target)))] = False
    return values[keep]


def _shift_matrix(n: int, step: int) -> np.ndarray:
    """Matrix moving class ``i`` to ``i + step`` minus the identity; edge columns zero."""
    g = np.eye(n, k=-step) - np.eye(n)  # +1 at (j + step, j), -1 on the diagonal
    edge = np.arange(max(n - step, 0), n) if step > 0 else np.arange(0, min(-step, n))
    g[edge, edge] = 0.0  # columns whose target is outside the range
    return g


def _classes(classes) -> np.ndarray:
    try:
        lo, hi = (int(c) for c in classes)
    except (TypeError, ValueError):
        raise InputError(f"classes must be two integers (n_min, n_max), got {classes!r}") from None
    if lo < 3 or hi - lo < 2 or hi > 60:
        raise InputError(
            f"classes must satisfy 3 <= n_min, n_max - n_min >= 2, n_max <= 60; "
            f"got ({lo}, {hi}); the default is (4, 9)"
        )
    return np.arange(lo, hi + 1)
