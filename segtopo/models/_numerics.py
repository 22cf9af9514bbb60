"""Numerics shared by the solvers: residual, spectra, invariants, clean-up, Newton polish.

Imports: ``segtopo.models._weights`` only; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import math

import numpy as np

from segtopo.models._weights import _drop_nearest

_CLIP = 1e-12  # negative components down to -_CLIP (times the tolerance scale) are rounding

_EPS = float(np.finfo(float).eps)


def _residual(model, p) -> float:
    return float(np.max(np.abs(model.rhs(0.0, p))) / model.rate_scale)


def _geev(a, *, right=False):
    """``(wr, wi, vr, info)`` of a real square matrix, as LAPACK ``dgeev`` gives them.

    Through ``numpy.linalg`` (the same ``geev``): importing ``scipy.linalg`` for it costs
    0.3 s, more than a steady state from the command line takes. ``vr`` (with ``right``)
    is complex, its columns of real eigenvalues real; ``info`` is 1 when ``geev`` did not
    converge or ``a`` holds a NaN or an infinity, else 0.
    """
    try:
        if right:
            w, vr = np.linalg.eig(a)
        else:
            w, vr = np.linalg.eigvals(a), None
    except np.linalg.LinAlgError:
        return None, None, None, 1
    return np.real(w), np.imag(w), vr, 0


def _linear_spectrum(model, lin):
    """(relaxation time, stiffness) of a linear generator: its spectrum minus the zero."""
    wr, wi, _, info = _geev(lin)
    if info != 0:
        return np.nan, np.nan
    keep = np.ones(wr.size, dtype=bool)
    keep[int(np.argmin(np.hypot(wr, wi)))] = False
    rates = -wr[keep]
    if rates.size == 0:
        return np.inf, np.inf
    slow, fast = float(rates.min()), float(rates.max())
    if slow <= 1e-14 * max(fast, model.rate_scale):
        return np.inf, np.inf
    return 1.0 / slow, fast / slow


def _tangent_spectrum(model, p):
    """Decay rates of the Jacobian on sum-zero perturbations: (relaxation time, stiffness).

    ``1^T J = c 1^T`` for every model here (``c = -1`` with division, 0 without), and
    ``n^T J = 0`` when the mean is conserved. A rank-one (two) update moves those modes to
    -1 (Brauer's theorem) without touching the others; the slow rates then come from the
    spectrum of the inverse, which stays accurate when the Jacobian has entries of 1e40
    (``|lambda| = 50``), and the fastest from the direct spectrum.
    """
    _, lin, extra = model._prepared()
    if lin is not None:  # the generator itself, a per-model constant: computed once
        if "linear_spectrum" not in extra:
            extra["linear_spectrum"] = _linear_spectrum(model, lin)
        return extra["linear_spectrum"]
    jac = model.jacobian(0.0, p)
    big = float(np.abs(jac).max())
    if not math.isfinite(big):  # NaN or inf entries
        return np.nan, np.nan
    if big < 1e6 * model.rate_scale and not getattr(model, "conserves_mean", False):
        # well scaled: the balanced spectrum of J itself, minus the mode 1^T J = c 1^T
        wr, _, _, info = _geev(jac)
        if info == 0 and math.isfinite(float(wr.sum())):  # |wr| <= K big: no overflow
            rates = -wr
            # drop the mode 1^T J = c 1^T (rate -c): overwrite it by another entry, which
            # leaves min and max over the rest unchanged
            i = int(np.abs(rates + float(model.sum_rate)).argmin())
            rates[i] = rates[i - 1]
            slow, fast = float(rates.min()), float(rates.max())
            if slow > 1e-14 * max(fast, model.rate_scale):
                return 1.0 / slow, fast / slow
    # too badly scaled to tell a zero mode from rounding: say "not available", not "inf"
    undecided = (np.nan, np.nan) if big > 1e10 * model.rate_scale else (
        np.inf, np.inf)
    k = model.n_classes
    mean_too = bool(getattr(model, "conserves_mean", False))
    shift = extra.get("deflation")
    if shift is None:  # the rank-one (two) update, a per-model constant
        one = np.ones(k)
        nn = model.classes.astype(float)
        c = float(model.sum_rate)
        if mean_too:
            gram = np.array([[k, nn.sum()], [nn.sum(), nn @ nn]])
            ax, bx = np.linalg.solve(gram, [-1.0 - c, 0.0])
            ay, by = np.linalg.solve(gram, [0.0, -1.0])
            shift = np.outer(ax * one + bx * nn, one) + np.outer(ay * one + by * nn, nn)
        else:
            shift = np.outer((-1.0 - c) / k * one, one)
        shift.setflags(write=False)
        extra["deflation"] = shift
    defl = jac + shift
    drop = 2 if mean_too else 1
    with np.errstate(all="ignore"):
        try:
            inv_ev = _eigvals(np.linalg.inv(defl))
            # the fastest rate: from the direct spectrum when badly scaled, else below
            fast = float(np.max(-_eigvals(jac))) if big >= 1e6 * model.rate_scale else None
        except np.linalg.LinAlgError:
            return undecided
        rates = -1.0 / inv_ev
    if not np.all(np.isfinite(rates)):
        return undecided
    for _ in range(drop):  # the deflated modes sit at rate 1
        rates = _drop_nearest(rates, 1.0)
    if fast is None:  # well scaled: the inverse's spectrum is accurate for every mode
        fast = float(rates.max())
    pos = rates[rates > 0]
    if pos.size == 0:
        return undecided
    slow = float(pos.min())
    neg = rates[rates <= 0]
    if np.any(np.abs(neg) < 1e8 * slow) or slow < 1e-14 * max(fast, model.rate_scale):
        return undecided
    return 1.0 / slow, max(fast, slow) / slow


def _invariants(model, p, p0=None, *, f=None, res=None) -> dict:
    """Invariants at ``p`` (``f``, ``res``: right-hand side and residual there, if known)."""
    if f is None:
        f = model.rhs(0.0, p)
        res = None
    if res is None:
        res = float(np.max(np.abs(f)) / model.rate_scale)
    extra = model._prepared()[2]
    cl = extra.get("classes_float")
    if cl is None:
        cl = extra["classes_float"] = model.classes.astype(float)
    total = float(p.sum())
    mean = float(cl @ p) / total if total != 0 else np.nan
    return {
        "sum_p": total,
        "min_p": float(p.min()),
        "mean_n": mean,
        "mean_rate": float(cl @ f),
        "mean_drift": float(mean - cl @ p0) if p0 is not None else np.nan,
        "boundary_flux": float(model.boundary_flux(p)),
        "residual": res,
    }


def _clean(p, tol):
    """Clip components in [-tol, 0) to 0 and renormalise; None if not physical."""
    if p is None:
        return None
    low, total = p.min(), p.sum()  # NaN fails both tests, +-inf the second
    if not (low >= -tol and 0.0 < total < np.inf):
        return None
    if low >= 0:
        return p / total
    q = np.maximum(p, 0.0)
    return q / q.sum()


def _solve_small(a, b):
    """``a x = b`` (LAPACK ``gesv``); None if ``a`` is singular."""
    try:
        return np.linalg.solve(a, b)
    except np.linalg.LinAlgError:
        return None


def _newton_polish(model, p, res=None, *, iters=4, f=None, return_rhs=False):
    """A few Newton steps on ``f(p) = 0, sum p = 1``; keeps only improving physical steps.

    ``res`` and ``f``: the residual and right-hand side at ``p`` if already known.
    Returns ``(p, residual)``, or ``(p, residual, f(p))`` with ``return_rhs=True``.
    """
    best = p
    best_f = f
    if res is None or (return_rhs and f is None):
        best_f = model.rhs(0.0, p)
        best_res = float(np.max(np.abs(best_f)) / model.rate_scale)
    else:
        best_res = res
    n = model.n_classes
    for _ in range(iters):
        if best_res < 1e-15:
            break
        a = model.jacobian(0.0, best)
        # at the rounding level of f itself (~eps sum_j |J_ij| p_j) a Newton step only
        # amplifies the noise by the condition number (1e12 for stiff T1 rates): stop
        if best_res <= 8 * _EPS * float(np.max(np.abs(a) @ np.abs(best))) / model.rate_scale:
            break
        # the rows of J are dependent (1^T J = c 1^T): replace the last by sum p = 1
        a[-1] = 1.0
        b = -(model.rhs(0.0, best) if best_f is None else best_f)
        b[-1] = 1.0 - best.sum()
        with np.errstate(all="ignore"):
            step = _solve_small(a, b) if np.all(np.isfinite(a)) else None
            if step is None:
                a = np.vstack([model.jacobian(0.0, best), np.ones((1, n))])
                b = np.concatenate([-model.rhs(0.0, best), [1.0 - best.sum()]])
                try:
                    step = np.linalg.lstsq(a, b, rcond=None)[0]
                except (np.linalg.LinAlgError, ValueError):
                    break
        cand = _clean(best + step, 1e-13)
        if cand is None:
            break
        f = model.rhs(0.0, cand)
        res = float(np.max(np.abs(f)) / model.rate_scale)
        if not res < best_res:
            break
        best, best_res, best_f = cand, res, f
    if return_rhs:
        return best, best_res, best_f
    return best, best_res


def _eigvals(a):
    """Eigenvalues (real parts) of a real square matrix (LAPACK ``geev``, balanced)."""
    return np.real(np.linalg.eigvals(a))
