"""Steady states, :func:`steady_state`: a model (instance or registry name), solved and checked.

Imports: ``segtopo.models.base``, ``.registry``, ``.result`` and ``.steady_methods``;
never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import time

from segtopo.models.base import Model
from segtopo.models.registry import make_model
from segtopo.models.result import ModelResult
from segtopo.models.steady_methods import _steady_state_of


def steady_state(model, *, method="auto", p0=None, tol=1e-10, unreachable_time=1e6,
                 **params) -> ModelResult:
    """Return the steady state of a model, checked, with its invariants.

    Parameters
    ----------
    model : Model or str
        A model instance or a registry name (then ``params`` and ``classes`` build it).
    method : {"auto", "gth", "closed_form", "perron", "ptc"}, optional
        ``"auto"`` (default) uses GTH for linear models, the closed form for T1, the
        bracketed Perron root for sigma-weighted proliferation and pseudo-transient
        Newton otherwise, falling back to pseudo-transient Newton when a check fails.
    p0 : (K,) array_like of float, optional
        Starting point for ``"ptc"``; for T1 with ``boundary="reflect"`` its mean fixes
        the steady state.
    tol : float, optional
        Largest accepted residual (dimensionless), default 1e-10.
    unreachable_time : float, optional
        When the slowest relaxation time exceeds this, the result carries ``status`` 1 and
        says that integration would not get there in practice.

    Returns
    -------
    ModelResult
        ``p``, ``success``, ``status``, ``message``, ``residual``, ``elapsed``, the
        invariants, ``relaxation_time`` and ``stiffness``.
    """
    start = time.perf_counter()
    if not isinstance(model, Model):
        model = make_model(model, **params)
        params = {}
    return _steady_state_of(model, start, method=method, p0=p0, tol=tol,
                            unreachable_time=unreachable_time, **params)
