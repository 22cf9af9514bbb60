"""Time evolution, :func:`evolve`: matrix exponential, LSODA with "try fast, verify, fall back".

Imports: the ground floor (``segtopo._validate``) and ``segtopo.models.result``, ``.base``,
``.registry``, ``._numerics`` and ``._weights``; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from scipy import linalg
from scipy.integrate import odeint, solve_ivp
from scipy.optimize import OptimizeResult

from segtopo._validate import InputError, check_choice
from segtopo.models._numerics import _invariants
from segtopo.models._weights import _as_float
from segtopo.models.base import Model
from segtopo.models.registry import make_model
from segtopo.models.result import ModelResult


def _check_times(t):
    arr = np.atleast_1d(np.asarray(t, dtype=float))
    if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)):
        raise InputError(f"t must be a finite time or 1-D array of times, got {t!r}")
    if arr.min() < 0 or np.any(np.diff(arr) < 0):
        raise InputError(f"t must be >= 0 and non-decreasing, got {arr.tolist()[:8]}")
    if arr.size == 1:
        arr = np.array([0.0, arr[0]])
    return arr


_IVP_METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
_ODEINT = "LSODA (odeint)"  # "auto": the same LSODA code, driven from Fortran (see _ivp)
_SAFE_ATOL = 1e-14  # far below every physical component: no run fell into S < 0 with it
_FAST_ATOL = 1e-3  # first try of "auto" with atol=None: atol = max(_SAFE_ATOL, 1e-3 rtol)
_FAST_NFEV = 3_000  # its budget (successful runs of the benchmark cases take 100-1200)
_FAST_GUARD = 100  # it stops at any evaluated state with a fraction below -100 atol,
_FAST_STRIKES = 20  # or after 20 evaluated states below -10 atol (a few are Newton overshoots)


def evolve(model, p0, t, *, method="auto", rtol=1e-8, atol=None, normalise=False,
           max_nfev=300_000, **params) -> ModelResult:
    """Integrate the master equation from ``p0`` and return the distribution at times ``t``.

    Parameters
    ----------
    model : Model or str
        A model instance or a registry name (then ``params`` build it).
    p0 : (K,) array_like of float
        Initial distribution; must sum to 1 unless ``normalise=True``. Empty classes and
        all mass in one class are fine.
    t : float or (T,) array_like of float
        End time (output times ``[0, t]``) or non-decreasing output times >= 0; the
        integration starts from ``p0`` at ``t[0]``.
    method : {"auto", "expm", "RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA"}
        ``"auto"``: the exact matrix exponential for linear models; otherwise LSODA
        with the analytic Jacobian, driven by ``scipy.integrate.odeint`` (the fastest at
        equal error in the benchmark: ``solve_ivp``'s LSODA takes the same steps with a
        Python round trip each), checked,
        and if it fails or leaves the simplex ``"Radau"`` (then with ``atol / 1000``); with
        ``atol=None`` LSODA first tries ``atol = max(1e-14, 1e-3 rtol)``, accepted only if
        the whole output trajectory passes the checks (``min p >= -10 atol``, ``S > 0``,
        ``|sum p - 1| <= 10 atol``, no solver warning), else redone at ``atol=1e-14``.
        Implicit scipy methods always get the analytic Jacobian.
    rtol : float, optional
        Relative tolerance for the scipy methods, in (0, 1) (default 1e-8).
    atol : float or None, optional
        Absolute tolerance, > 0. None (default): ``"auto"`` tries the loose value above
        and falls back to 1e-14; the other methods use 1e-14. A given ``atol`` must stay
        far below the smallest component that matters; with looser values the nonlinear
        models can fall into the spurious attractor with ``S < 0``.
    normalise : bool, optional
        Rescale ``p0`` to sum 1 instead of raising.
    max_nfev : int, optional
        Give up (``status`` -1, saying so) after this many right-hand-side evaluations.

    Returns
    -------
    ModelResult
        ``t`` (T,), ``y`` (T, K), ``p`` = ``y[-1]``, ``success``, ``status``, ``message``,
        ``elapsed``, invariants at the end (``mean_drift`` from ``p0``), ``nfev``, ``njev``.
        If the solution leaves the simplex even after tightening ``atol``, ``success`` is
        False and ``status`` is -2.
    """
    from segtopo._validate import check_probability_vector

    start = time.perf_counter()
    if not isinstance(model, Model):
        model = make_model(model, **params)
    elif params:
        raise InputError(f"evolve: unknown option(s) {', '.join(params)} for a model instance")
    p0 = check_probability_vector(p0, name="initial distribution p0", normalise=normalise)
    if p0.size != model.n_classes:
        raise InputError(
            f"initial distribution p0 has {p0.size} values but the model has "
            f"{model.n_classes} classes ({model.classes[0]}..{model.classes[-1]})")
    p0 = p0 / p0.sum()
    times = _check_times(t)
    check_choice(method, ("auto", "expm") + _IVP_METHODS, name="method")
    a = model.linear_matrix()
    if method == "expm" and a is None:
        raise InputError("method 'expm' needs a linear model (uniform weights)")
    rtol = _as_float(rtol, name="rtol")
    if not 0 < rtol < 1:
        raise InputError(f"rtol must be in (0, 1), got {rtol!r}")
    safe = _SAFE_ATOL if atol is None else _as_float(atol, name="atol")
    if not safe > 0:
        raise InputError(f"atol must be > 0, got {atol!r}")
    trial = False  # True: attempts[0] is the loose-atol try, verified strictly
    if method == "auto":
        if a is not None:
            attempts = [("expm", safe)]
        else:  # fastest at equal error in benchmarks/bench_models.py, then the safest
            attempts = [(_ODEINT, safe), ("Radau", safe), ("Radau", safe * 1e-3)]
            # LSODA gets a short leash: when it struggles, Radau is the better bet
            fast = max(_SAFE_ATOL, _FAST_ATOL * rtol)
            if atol is None and fast > safe:  # try fast, verify, else the safe setting
                attempts.insert(0, (_ODEINT, fast))
                trial = True
    else:
        attempts = [(method, safe)] if method == "expm" else [(method, safe), (method, safe * 1e-3)]
    nfev = njev = 0
    message = ""
    status = 0
    y = None
    notes = []
    use = attempts[0][0]
    for k, (use, cur_atol) in enumerate(attempts):
        strict = trial and k == 0
        if use == "expm":
            # one batched call: scipy's expm takes a stack of matrices
            y = linalg.expm(a[None] * (times - times[0])[:, None, None]) @ p0
            message = "exact solution (matrix exponential)"
            break
        budget = max_nfev if use != _ODEINT else min(max_nfev, 20_000)
        if strict:  # the loose try must be cheap when it goes wrong: a short leash
            budget = min(budget, _FAST_NFEV)
        sol, msg, warned = _ivp(model, p0, times, use, rtol, cur_atol, budget,
                                guard=_FAST_GUARD * cur_atol if strict else None)
        nfev += sol.nfev if sol is not None else 0
        njev += sol.njev if sol is not None else 0
        if sol is None or not sol.success or warned:
            status, message = -1, f"{use} failed: {msg}"
            notes.append(f"{use} at atol={cur_atol:g} failed")
            continue
        yy = sol.y.T
        bad = (_left_simplex(model, yy, max(10 * cur_atol, 1e-13), strict=strict)
               if sol.y.shape[1] == times.size else "missing output times")
        if bad is None:
            y, status = yy, 0
            message = f"{use} (rtol={rtol:g}, atol={cur_atol:g}): {msg}"
            if notes:
                message += " (after: " + "; ".join(notes) + ")"
            break
        status, message = -2, (
            f"the numerical solution left the simplex ({bad}) with {use} at atol={cur_atol:g}: "
            "it is falling into the spurious attractor with S = sum sigma p <= 0 or a "
            "negative fraction; no answer is returned (try a smaller atol or rtol)")
        notes.append(f"{use} at atol={cur_atol:g} left the simplex ({bad})")
    if y is None and len(notes) > 1:
        message += " [tried: " + "; ".join(notes) + "]"
    elapsed = time.perf_counter() - start
    n = model.n_classes
    if y is None:
        return ModelResult(
            model=model.name, classes=model.classes, p=np.full(n, np.nan), t=times, y=None,
            success=False, status=status, message=message, residual=np.nan, elapsed=elapsed,
            sum_p=np.nan, min_p=np.nan, mean_n=np.nan, mean_rate=np.nan, mean_drift=np.nan,
            boundary_flux=np.nan, relaxation_time=np.nan, stiffness=np.nan, method=use,
            nfev=nfev, njev=njev)
    y = np.where(y < 0, 0.0, y)
    y = y / y.sum(axis=1, keepdims=True)
    p = y[-1].copy()
    inv = _invariants(model, p, p0)
    return ModelResult(
        model=model.name, classes=model.classes, p=p, t=times, y=y, success=status == 0,
        status=status, message=message, elapsed=elapsed, relaxation_time=np.nan,
        stiffness=np.nan, method=use, nfev=nfev, njev=njev, **inv)


def _left_simplex(model, y, tol, *, strict=False):
    """Why the trajectory ``y`` (T, K) is not physical, or None.

    ``strict`` (the loose-``atol`` first try of :func:`evolve`): also ``S > 0`` at every
    output time and ``|sum p - 1| <= tol``.
    """
    if not np.all(np.isfinite(y)):
        return "non-finite values"
    if y.min() < -tol:
        return f"min p = {y.min():.3g}"
    if strict:
        drift = np.abs(y.sum(axis=1) - 1).max()
        if drift > tol:
            return f"|sum p - 1| = {drift:.3g}"
    for _, _, lw in model.terms:
        wt = np.exp(lw - lw[np.isfinite(lw)].max())
        s = y @ wt
        if np.any(s <= 0) if strict else np.any(s < -tol):
            return f"S = {s.min():.3g} <= 0"
    return None


def _fast_calls(model):
    """``(rhs, jac)``: :meth:`Model.rhs` / :meth:`Model.jacobian` specialised for a solver.

    The constants are bound once (``s_k G_k``, scaled weights), which halves the Python
    overhead of a call on these 6-20 dimensional systems; a state with a vanishing
    weighted sum (``|S| <= 1e-250``) goes through the general methods.
    """
    terms, _, _ = model._prepared()
    l0 = np.array(model.L0, dtype=float)
    sg = [(s * np.asarray(g, dtype=float), wt) for s, g, _, wt in terms]

    def rhs(t, p):
        f = l0 @ p
        for g, wt in sg:
            total = wt @ p
            if not abs(total) > 1e-250:
                return model.rhs(t, p)
            f += (g @ (wt * p)) / total
        return f

    def jac(t, p):
        out = l0.copy()
        for g, wt in sg:
            total = wt @ p
            if not abs(total) > 1e-250:
                return model.jacobian(t, p)
            ws = wt / total
            out += (g - (g @ (ws * p))[:, None]) * ws
        return out

    return rhs, jac


def _odeint(fun, jac, p0, times, rtol, atol):
    """LSODA through ``scipy.integrate.odeint``, returned like ``solve_ivp``'s result.

    The same ODEPACK code as ``solve_ivp(method="LSODA")``, but its step loop and the
    interpolation to the output times run in Fortran instead of one Python round trip per
    step: at equal tolerances (equal steps and error) it takes about half the time
    (``benchmarks/bench_models.py``). The step count is bounded by ``fun``'s budget, not
    by ``mxstep``. A failure shows as an ``ODEintWarning``, which :func:`_ivp` records.
    """
    y, info = odeint(fun, p0, times, Dfun=jac, tfirst=True, rtol=rtol, atol=atol,
                     full_output=True, mxstep=10**8)
    return OptimizeResult(y=y.T, t=times, success=True, message=info["message"],
                          nfev=int(info["nfe"][-1]) if times.size > 1 else 0,
                          njev=int(info["nje"][-1]) if times.size > 1 else 0)


class _Budget(Exception):
    pass


class _Unphysical(Exception):
    pass


def _ivp(model, p0, times, method, rtol, atol, max_nfev, *, guard=None):
    """``solve_ivp`` with a budget of ``max_nfev`` right-hand-side calls.

    ``guard`` (the loose first try of :func:`evolve`): give up as soon as the solver
    evaluates the right-hand side or the Jacobian at a state with ``min p < -guard``, or
    evaluates more than ``_FAST_STRIKES`` states with ``min p < -guard / 10``: such a run
    is on its way out of the simplex and would be redone anyway, so stop paying for it.
    """
    kwargs = {}
    model_rhs, model_jac = _fast_calls(model)
    if method in ("Radau", "BDF", "LSODA", _ODEINT):
        if guard is None:
            kwargs["jac"] = model_jac
        else:
            def jac(t, p):
                if not p.min() >= -guard:
                    raise _Unphysical
                return model_jac(t, p)
            kwargs["jac"] = jac
    count = [0]

    near = None if guard is None else 0.1 * guard
    strikes = [0]

    def fun(t, p):  # (runs inside the np.errstate below)
        count[0] += 1
        if count[0] > max_nfev:
            raise _Budget
        if near is not None and not p.min() >= -near:  # a few are Newton overshoots
            strikes[0] += 1
            if strikes[0] > _FAST_STRIKES or not p.min() >= -guard:
                raise _Unphysical
        return model_rhs(t, p)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with np.errstate(all="ignore"):
            try:
                if method == _ODEINT:
                    sol = _odeint(fun, kwargs["jac"], p0, times, rtol, atol)
                else:
                    sol = solve_ivp(fun, (times[0], times[-1]), p0, method=method,
                                    t_eval=times, rtol=rtol, atol=atol, **kwargs)
            except _Budget:
                return None, (f"gave up after {max_nfev} right-hand-side evaluations: the "
                              "problem is too stiff or too nonlinear at these tolerances"), False
            except _Unphysical:
                return None, (f"stopped: the solver evaluated states with fractions below "
                              f"-{near:g} (on its way out of the simplex)"), False
    msg = sol.message
    if caught:
        msg += "; solver warnings: " + "; ".join(sorted({str(w.message) for w in caught}))
    return sol, msg, bool(caught)
