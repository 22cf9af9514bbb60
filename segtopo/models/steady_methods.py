"""The steady-state methods of a model instance: the plan, GTH, the T1 closed form, PTC.

A model class says which exact method of its own applies through ``_exact_steady``
(``"closed_form"`` for T1, ``"perron"`` for proliferation), so the solvers need no
model class and :class:`~segtopo.models.base.Model` can call them.

Imports: the ground floor (``segtopo._validate``) and ``segtopo.models.result``,
``._numerics``, ``._weights`` and ``.perron``; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
from scipy.optimize import brentq

from segtopo._validate import InputError, check_choice
from segtopo.models._numerics import (
    _clean,
    _invariants,
    _newton_polish,
    _residual,
    _solve_small,
    _tangent_spectrum,
)
from segtopo.models._weights import _softmax
from segtopo.models.perron import _ss_perron
from segtopo.models.result import ModelResult


def _gth(q: np.ndarray):
    """Stationary vector of a generator ``q`` (rows = from) by GTH state reduction.

    Returns None when there is no unique closed class.
    """
    n = len(q)
    off = np.where(np.eye(n, dtype=bool), 0.0, np.maximum(q, 0.0))
    reach = (off > 0) | np.eye(n, dtype=bool)
    for k in range(n):
        reach |= reach[:, [k]] & reach[[k], :]
    roots = np.flatnonzero(reach.all(axis=0))  # states every state can reach
    if roots.size == 0:
        return None
    root = roots[0]
    order = np.concatenate([[root], np.delete(np.arange(n), root)])
    a = off[np.ix_(order, order)].copy()
    s = np.zeros(n)
    for k in range(n - 1, 0, -1):
        s[k] = a[k, :k].sum()
        if s[k] <= 0:
            return None
        a[:k, :k] += np.outer(a[:k, k], a[k, :k]) / s[k]
    pi = np.zeros(n)
    pi[0] = 1.0
    for k in range(1, n):
        pi[k] = pi[:k] @ a[:k, k] / s[k]
    out = np.empty(n)
    out[order] = pi / pi.sum()
    return out


def _ss_linear(model):
    """Null vector of a generator: a direct solve when it is clean, else GTH."""
    _, a, extra = model._prepared()
    direct = extra.get("linear_direct")
    if direct is None:  # per-model constants: the bordered matrix and the checks' scales
        off = a[~np.eye(a.shape[0], dtype=bool)]
        pos = off[off > 0]
        direct = False
        if pos.size and pos.max() < 1e6 * pos.min():  # benign rates: one LU solve suffices
            m = a.copy()
            m[-1] = 1.0
            rhs = np.zeros(a.shape[0])
            rhs[-1] = 1.0
            direct = (m, rhs, 1e-15 * max(1.0, np.abs(a).max()))
        extra["linear_direct"] = direct
    if direct is not False:
        m, rhs, bound = direct
        p = _solve_small(m, rhs) if np.all(np.isfinite(m)) else None
        if p is not None and np.all(np.isfinite(p)) and p.min() >= 0 and (
                np.abs(a @ p).max() <= bound):
            return p, "gth"
    return _gth(a.T), "gth"


def _ss_t1(model, mean):
    lp, lm, _, boundary = model._t1
    extra = model._prepared()[2]
    if "t1_logw" not in extra:  # per-model constants
        if not (np.all(np.isfinite(lp[:-1])) and np.all(np.isfinite(lm[1:]))):
            extra["t1_logw"] = None
        else:  # p_{i+1} / p_i = c a+_i / a-_{i+1}: log p_i = logw_i + i log c
            extra["t1_logw"] = (np.concatenate([[0.0], np.cumsum(lp[:-1] - lm[1:])]),
                                np.arange(model.n_classes, dtype=float))
    if extra["t1_logw"] is None:
        return None, "closed_form"
    logw, k = extra["t1_logw"]
    if boundary == "paper":
        if not (np.isfinite(lm[0]) and np.isfinite(lp[-1])):
            return None, "closed_form"
        logc = (lm[0] + logw[0] - lp[-1] - logw[-1]) / model.n_classes
    else:
        target = (model.default_mean if mean is None else mean) - model.classes[0]

        def mean_of(lc):
            lq = logw + k * lc
            return float(_softmax(lq) @ k) - target

        lo, hi = -1.0, 1.0
        while mean_of(lo) > 0 and lo > -1e4:
            lo *= 2
        while mean_of(hi) < 0 and hi < 1e4:
            hi *= 2
        if mean_of(lo) > 0 or mean_of(hi) < 0:
            return None, "closed_form"
        logc = brentq(mean_of, lo, hi, xtol=1e-15, rtol=4 * np.finfo(float).eps)
    lq = logw + k * logc
    return _softmax(lq), "closed_form"


def _ss_ptc(model, p0=None, *, max_iter=400):
    """Pseudo-transient continuation (implicit Euler with growing steps, then Newton)."""
    n = model.n_classes
    p = np.full(n, 1.0 / n) if p0 is None else np.asarray(p0, float).copy()
    dt = 1e-2 / model.rate_scale
    res = _residual(model, p)
    eye = np.eye(n)
    for _ in range(max_iter):
        if res < 1e-15 or not np.isfinite(dt):
            break
        f = model.rhs(0.0, p)
        jac = model.jacobian(0.0, p)
        with np.errstate(all="ignore"):
            try:
                step = np.linalg.solve(eye / dt - jac, f)
            except np.linalg.LinAlgError:
                step = np.full(n, np.nan)
        cand = _clean(p + step, 1e-14)
        if cand is None:
            dt /= 4.0
            if dt < 1e-12 / model.rate_scale:
                return None, "ptc"
            continue
        new_res = _residual(model, cand)
        dt *= min(10.0, max(0.5, res / max(new_res, 1e-300)))
        p, res = cand, new_res
    return p, "ptc"


def _steady_state_of(model, start, *, method="auto", p0=None, tol=1e-10, unreachable_time=1e6,
                     **params) -> ModelResult:
    """:func:`segtopo.models.steady_state` of a model instance; ``start``: when the call began.

    Checks the options, makes the plan of methods that apply to the model and runs it.
    """
    if params:
        raise InputError(
            f"steady_state: unknown option(s) {', '.join(params)} for a model instance")
    check_choice(method, ("auto", "gth", "closed_form", "perron", "ptc"), name="method")
    mean = None
    if p0 is not None:
        p0 = np.asarray(p0, float)
        if p0.shape != (model.n_classes,):
            raise InputError(f"p0 must have {model.n_classes} values, got {p0.size}")
        mean = float(model.classes @ p0 / p0.sum())
    if model._exact_steady == "closed_form" and model.boundary == "reflect" and mean is None:
        mean = model.default_mean if model.default_mean is not None else 6.0
        if not model.classes[0] < mean < model.classes[-1]:
            mean = float(model.classes.mean())

    linear = model._prepared()[1] is not None
    single_division = (model._exact_steady == "perron" and model.boundary == "cap")
    plan = []
    if method == "auto":
        if linear:
            plan.append("gth")
        elif model._exact_steady == "closed_form":
            plan.append("closed_form")
        elif single_division:
            plan.append("perron")
        plan.append("ptc")
    else:  # (the automatic plan only holds methods that apply)
        plan.append(method)
        if method == "gth" and not linear:
            raise InputError("method 'gth' needs a linear model (uniform weights)")
        if method == "closed_form" and model._exact_steady != "closed_form":
            raise InputError("method 'closed_form' applies to the 't1' model only")
        if method == "perron" and not single_division:
            raise InputError("method 'perron' applies to the 'proliferation' model with "
                             "boundary 'cap' only")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = _steady_plan(model, plan, p0, mean, tol, unreachable_time, start)
    return result


def _steady_plan(model, plan, p0, mean, tol, unreachable_time, start):
    """Run the methods of ``plan`` in turn and assemble the checked result."""
    tried = []
    p, used, best_res, f_p = None, None, np.inf, None
    for m in plan:
        if m == "gth":
            cand, info = _ss_linear(model)
        elif m == "closed_form":
            model_mean = mean if model.boundary == "reflect" else None
            cand, info = _ss_t1(model, model_mean)
        elif m == "perron":
            cand, info = _ss_perron(model)
        else:
            cand, info = _ss_ptc(model, None if p0 is None else p0 / p0.sum())
        res = np.inf
        if isinstance(info, tuple):  # polished and checked (clean) already: residual and f
            cand, res, f_c = _newton_polish(model, cand, info[0], f=info[1], return_rhs=True)
        else:
            cand = _clean(cand, 1e-10) if cand is not None else None
            if cand is not None:
                cand, res, f_c = _newton_polish(model, cand, return_rhs=True)
        ok = cand is not None and res <= tol
        tried.append(f"{m}: " + ("ok" if ok else ("no physical solution" if cand is None else
                                 f"residual {res:.2e}")))
        if cand is not None and (p is None or res < best_res):
            p, used, best_res, f_p = cand, m, res, f_c
        if ok:
            break

    elapsed = time.perf_counter() - start
    n = model.n_classes
    if p is None:
        res = ModelResult(
            model=model.name, classes=model.classes, p=np.full(n, np.nan), t=None, y=None,
            success=False, status=-3,
            message="no physical steady state found (" + "; ".join(tried) + ")",
            residual=np.nan, elapsed=elapsed, sum_p=np.nan, min_p=np.nan, mean_n=np.nan,
            mean_rate=np.nan, mean_drift=np.nan, boundary_flux=np.nan,
            relaxation_time=np.nan, stiffness=np.nan, method=",".join(plan), nfev=0, njev=0)
        return res
    inv = _invariants(model, p, f=f_p, res=best_res)
    relax, stiff = _tangent_spectrum(model, p)
    success = inv["residual"] <= tol
    if not success:
        status, message = -1, (f"steady state not converged: residual {inv['residual']:.3g} > "
                               f"tol {tol:g} (" + "; ".join(tried) + ")")
    elif math.isfinite(relax) and relax * model.rate_scale > unreachable_time:
        status = 1
        message = (f"steady state found by {used}; note: the slowest relaxation time is "
                   f"{relax:.3g} time units (stiffness {stiff:.2g}), so integrating from another "
                   f"state would not reach it before t = {unreachable_time:g}")
    elif math.isinf(relax):
        status = 1
        message = (f"steady state found by {used}; it is not attracting from every state "
                   "(a zero or growing mode: the class range splits into parts that never mix)")
    elif math.isnan(relax):
        status = 0
        message = (f"steady state found by {used} (relaxation time not available: the "
                   f"Jacobian has entries up to {np.abs(model.jacobian(0.0, p)).max():.1e})")
    else:
        status, message = 0, f"steady state found by {used}"
    return ModelResult(
        model=model.name, classes=model.classes, p=p, t=None, y=None, success=bool(success),
        status=status, message=message, elapsed=elapsed, relaxation_time=float(relax),
        stiffness=float(stiff), method=used, nfev=0, njev=0, **inv)
