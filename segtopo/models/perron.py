"""The steady state of sigma-weighted proliferation as a Perron vector.

One eigenvector of a constant matrix (the direct path), backed by a bracketed root in
``S = sum sigma p`` and a Newton iteration on it.

Imports: ``segtopo.models._numerics`` only; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np

from segtopo.models._numerics import _clean, _eigvals, _geev, _newton_polish


def _perron(a):
    """(rightmost eigenvalue, its eigenvector scaled to sum 1) of a real square matrix."""
    with np.errstate(all="ignore"):
        ev, vec = np.linalg.eig(a)
    i = int(np.argmax(np.real(ev)))
    v = np.real(vec[:, i])
    v = v * np.sign(v.sum()) if v.sum() != 0 else v
    return float(np.real(ev[i])), v / v.sum() if v.sum() != 0 else v


def _ss_perron(model):
    """Sigma-weighted proliferation: one eigenproblem, else a bracketed root in log S.

    First :func:`_perron_direct` (one constant eigenproblem); when it is unsure, the
    safeguarded Newton and the bracketed root described here.

    For a trial ``S`` the steady state solves ``A(S) p = 0`` with the Metzler matrix
    ``A(S) = L0 + s G diag(sigma / S)``. Its columns span e^{+-100} at large ``|lambda|``,
    so each class ``j`` is written in the better scaled of ``p_j`` and ``p*_j = sigma_j
    p_j / S``: ``B(S) = A(S) diag(c)`` with ``c_j = min(1, S / sigma_j)``, whose entries
    are all O(1). A positive diagonal scaling keeps the sign of the Perron eigenvalue, so
    the root of ``mu(S)`` (bracketed: ``mu >= 0`` at ``S = min sigma``, ``<= 0`` at ``max
    sigma``) is the physical ``S``; ``p = c x`` with ``x`` the Perron vector of ``B``.
    """
    direct = _perron_direct(model)
    if direct is not None:  # already polished: hand over the residual and f too
        return direct[0], direct[1:]
    s, g, lw = model.terms[0]
    lws = lw - lw[np.isfinite(lw)].max()

    def scaled(logs):
        col_p = np.exp(np.minimum(lws - logs, 0.0))  # min(1, sigma / S)
        col_c = np.exp(np.minimum(logs - lws, 0.0))  # min(1, S / sigma)
        return s * g * col_p[None, :] + model.L0 * col_c[None, :], col_c

    def mu(logs):
        with np.errstate(all="ignore"):
            return float(np.max(_eigvals(scaled(logs)[0])))

    fast = _perron_newton(model, s, g, lws, scaled)
    if fast is not None:
        return fast, "perron"
    hi = 0.0
    lo = -2.0
    while mu(lo) < 0:
        lo -= 8.0
        if lo < -2000:
            return None, "perron"
    if mu(hi) > 0:
        return None, "perron"
    # a loose root first: Newton on the full system (quadratic) usually polishes it to
    # rounding; when the Jacobian is too badly scaled for that (|lambda| ~ 50), a tight root
    from scipy.optimize import brentq  # only when needed: slow to import

    out = None
    for xtol in (1e-3, 1e-13):
        logs = brentq(mu, lo, hi, xtol=xtol, rtol=max(xtol, 4 * np.finfo(float).eps),
                      maxiter=300)
        b, c = scaled(logs)
        _, x = _perron(b)
        out = _clean(c * x / (c * x).sum(), 1e-10)
        if out is not None:
            out, res = _newton_polish(model, out, iters=5)
            if res < 1e-14:
                break
    return out, "perron"


def _perron_direct(model):
    """One eigenproblem for the sigma-weighted steady state (fast path; None if unsure).

    With ``boundary="cap"`` the linear part ``L0`` is triangular with a non-zero
    diagonal, so ``f(p) = L0 p + s G q = 0`` gives ``p = B q`` with the constant ``B =
    -s L0^-1 G`` and the mother distribution ``q = w p / (w . p)``: the steady state is an
    eigenvector of the constant matrix ``B diag(w / max w)`` with eigenvalue ``S / max w``.
    Every real positive eigenpair whose vector is a distribution is polished by Newton;
    the answer is accepted only when exactly one reaches a residual at rounding level
    (else the caller falls back to the safeguarded root in ``S``). For large ``|lambda|``
    the matrix spans too many decades for this and the fallback takes over.
    """
    terms, _, extra = model._prepared()
    a = extra.get("perron_direct")
    if a is None:
        s, g, lw, wt = terms[0]
        # (np.linalg.solve, not LAPACK dtrtrs: OpenBLAS threads its triangular solve,
        # which costs milliseconds on a busy machine)
        with np.errstate(all="ignore"):
            try:
                a = -s * np.linalg.solve(model.L0, g) * wt[None, :]
            except np.linalg.LinAlgError:
                a = np.full(g.shape, np.nan)
        if not np.all(np.isfinite(a)):
            a = False
        extra["perron_direct"] = a
    if a is False:
        return None
    wr, wi, vr, info = _geev(a, right=True)
    if info != 0:
        return None
    vr = np.real(vr)  # exact for the columns of real eigenvalues, the only ones kept
    wt = terms[0][3]
    # all eigenvectors at once, scaled to sum 1; a steady state needs a real positive
    # eigenvalue equal to w.p / max w and a (nearly) non-negative vector: the others
    # (complex, rounding-level eigenvalues, mixed signs) are dropped before the polish
    with np.errstate(all="ignore"):
        cands = vr / vr.sum(axis=0)
        keep = ((wi == 0) & (wr > 0) & (np.abs(wr - wt @ cands) <= 1e-6 * wr)
                & (cands.min(axis=0) >= -1e-10))
    found = []
    for i in np.flatnonzero(keep):
        cand = _clean(np.ascontiguousarray(cands[:, i]), 1e-10)
        if cand is None:
            continue
        cand, res, f = _newton_polish(model, cand, iters=2, return_rhs=True)
        if res < 1e-14:
            found.append((cand, res, f))
    if len(found) != 1:
        return None
    return found[0]


def _perron_newton(model, s, g, lws, scaled, *, max_iter=12):
    """Safeguarded Newton on ``mu(log S)`` with the eigenvector derivative (fast path).

    ``d mu / d log S = u^T B' v / u^T v`` with the left and right Perron vectors ``u``,
    ``v``. The bracket ``[lo, hi]`` is kept from the signs of ``mu``; a step leaving it,
    or no convergence in ``max_iter`` steps, returns None and the caller bisects.
    Accepted only when the polished residual is at rounding level.
    """
    # left and right vectors in one call: numpy.linalg has no left vectors, so this
    # fallback path (not taken by the direct solve) pays the import of scipy.linalg
    from scipy.linalg import lapack

    lo, hi = -np.inf, 0.0
    # start from S at the uniform-division steady state weighted by sigma
    x = float(np.log(np.exp(lws) @ np.full(lws.size, 1.0 / lws.size)))
    x = min(max(x, -50.0), 0.0)
    v = None
    with np.errstate(all="ignore"):
        for _ in range(max_iter):
            b, c = scaled(x)
            wr, wi, vl, vr, info = lapack.dgeev(b, compute_vl=1, compute_vr=1)
            if info != 0:
                return None
            i = int(np.argmax(wr))
            if wi[i] != 0:
                return None
            mu, u, v = wr[i], vl[:, i], vr[:, i]
            if mu > 0:
                lo = x
            else:
                hi = x
            below = lws < x
            dcol_p = np.where(below, -np.exp(lws - x), 0.0)
            dcol_c = np.where(below, 0.0, np.exp(x - lws))
            db = s * g * dcol_p[None, :] + model.L0 * dcol_c[None, :]
            dmu = (u @ db @ v) / (u @ v)
            if not np.isfinite(dmu) or dmu >= 0:
                return None
            step = -mu / dmu
            if abs(step) < 1e-8:
                # converged (quadratically: x + step is within ~1e-16 of the root); the
                # Perron vector at x is within ~1e-8, and one Newton step on the full
                # system below takes it to rounding (else the caller bisects)
                break
            x_new = x + step
            if not (lo < x_new < hi):
                x_new = 0.5 * (lo + hi) if np.isfinite(lo) else x - 4.0
            x = x_new
        else:
            return None
    out = _clean(c * v / (c * v).sum(), 1e-10)
    if out is None:
        return None
    out, res = _newton_polish(model, out, iters=2)
    return out if res < 1e-14 else None
