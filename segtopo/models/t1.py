"""The ``"t1"`` family: T1 transitions without division (the paper's ``F_i``).

Also the T1 rates and terms that ``"proliferation_t1"`` shares.

Imports: the ground floor (``segtopo._validate``) and ``segtopo.models._weights`` /
``.base``; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np

from segtopo._validate import InputError, check_choice, check_unknown_keys
from segtopo.models._weights import (
    _as_float,
    _as_weights,
    _normalised,
    _scaled_weights,
    _shift_matrix,
)
from segtopo.models.base import Model


def _t1_rates(params, cl, name):
    a_plus = params.pop("a_plus", None)
    a_minus = params.pop("a_minus", None)
    law = params.pop("law", None)
    gamma = params.pop("gamma", None)
    n = cl.size
    if law is None:
        law = "power" if gamma is not None else "table"
    check_choice(law, ("table", "uniform", "edge", "power"), name=f"{name} law")
    if law in ("uniform", "edge", "power") and (a_plus is not None or a_minus is not None):
        raise InputError(f"{name}: law={law!r} sets a_plus and a_minus; do not give them too")
    if law == "power":
        g = _as_float(1.0 if gamma is None else gamma, name="gamma", bound=200)
        x = np.log(cl / 6.0)
        return -g * x, g * x, {"law": "power", "gamma": g}
    if gamma is not None:
        raise InputError(f"{name}: gamma only applies to law='power', got law={law!r}")
    if law == "edge":
        return np.zeros(n), np.log(cl.astype(float)), {"law": "edge"}
    lp = np.zeros(n) if a_plus is None else _as_weights(a_plus, n, name="a_plus")
    lm = np.zeros(n) if a_minus is None else _as_weights(a_minus, n, name="a_minus")
    info = {
        "a_plus": "uniform" if a_plus is None else np.asarray(a_plus, float).tolist(),
        "a_minus": "uniform" if a_minus is None else np.asarray(a_minus, float).tolist(),
    }
    return lp, lm, info


def _t1_terms(model: Model, lp, lm, rate: float, boundary: str):
    n = model.classes.size
    lp, lm = lp.copy(), lm.copy()
    if boundary == "reflect":
        lp[-1] = -np.inf
        lm[0] = -np.inf
        if not np.any(np.isfinite(lp)) or not np.any(np.isfinite(lm)):
            raise InputError("t1 rates: with boundary 'reflect' a_plus (below n_max) and "
                             "a_minus (above n_min) need a positive entry")
    model.terms.append((2.0 * rate, _shift_matrix(n, +1), lp))
    model.terms.append((2.0 * rate, _shift_matrix(n, -1), lm))
    model._t1 = (lp, lm, rate, boundary)


def _t1_boundary_flux(model, p):
    lp, lm, rate, boundary = model._t1
    if boundary == "reflect":
        return 0.0
    wp, wm = _scaled_weights(model, lp), _scaled_weights(model, lm)
    sp, sm = float(wp @ p), float(wm @ p)
    if abs(sp) > 1e-250 and abs(sm) > 1e-250:  # only the two boundary classes are needed
        return float(2.0 * rate * (wp[-1] * p[-1] / sp + wm[0] * p[0] / sm))
    qp, _ = _normalised(lp, p)
    qm, _ = _normalised(lm, p)
    return float(2.0 * rate * (qp[-1] + qm[0]))


class T1(Model):
    """T1 transitions without division (the paper's ``F_i``).

    Parameters (keyword): ``a_plus``, ``a_minus`` (one value per class; uniform when
    omitted), or ``law`` ``"uniform"`` / ``"edge"`` / ``"power"`` with ``gamma``;
    ``boundary`` ``"paper"`` (default) or ``"reflect"``; ``rate`` (T1 events per cell per
    unit time, default 1); ``mean`` (steady-state mean for ``"reflect"``).
    """

    name = "t1"
    params = ("a_plus", "a_minus", "law", "gamma", "boundary", "rate", "mean")
    _exact_steady = "closed_form"

    def __init__(self, *, classes=(4, 9), **params):
        super().__init__(classes=classes)
        params = dict(params)
        lp, lm, info = _t1_rates(params, self.classes, self.name)
        boundary = check_choice(params.pop("boundary", "paper"), ("paper", "reflect"),
                                name="boundary")
        rate = _as_float(params.pop("rate", 1.0), name="rate")
        if rate <= 0:
            raise InputError(f"rate must be > 0, got {rate!r}")
        mean = params.pop("mean", None)
        check_unknown_keys(params, self.params, where_=self.name)
        if mean is not None:
            mean = _as_float(mean, name="mean")
            if not self.classes[0] < mean < self.classes[-1]:
                raise InputError(f"mean must lie strictly between n_min and n_max "
                                 f"({self.classes[0]}, {self.classes[-1]}), got {mean!r}")
        _t1_terms(self, lp, lm, rate, boundary)
        self.rate_scale = rate
        self.boundary = boundary
        self.conserves_mean = boundary == "reflect"
        self.default_mean = mean
        self.settings = dict(info, boundary=boundary, rate=rate)
        if mean is not None:
            self.settings["mean"] = mean

    def boundary_flux(self, p) -> float:  # noqa: D102
        return _t1_boundary_flux(self, np.asarray(p, float))
