"""The ``"proliferation"`` family: growing tissue with equal-split division.

Also the division terms and the sigma weights that ``"proliferation_t1"`` shares.

Imports: the ground floor (``segtopo._validate``) and ``segtopo.models._weights`` /
``.base``; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np

from segtopo._validate import InputError, check_choice, check_unknown_keys
from segtopo.models._weights import (
    _as_float,
    _as_log_weights,
    _as_weights,
    _normalised_w,
    _scaled_weights,
    _shift_matrix,
)
from segtopo.models.base import Model


def _division_terms(model: Model, lw_sigma: np.ndarray, rate: float, boundary: str):
    """Fill the proliferation part of ``model`` (equal-split division)."""
    cl = model.classes
    n = cl.size
    lo, hi = cl[0], cl[-1]
    daughters = np.zeros((n, n))
    clipped = np.zeros(n)
    cols = np.arange(n)
    for d in ((cl + 4) // 2, (cl + 5) // 2):  # the two daughters of every mother class
        dc = np.minimum(np.maximum(d, lo), hi)
        clipped += dc != d
        daughters[dc - lo, cols] += 1.0  # one entry per column: no repeated index
    model._clipped_daughters = clipped
    model.sum_rate = -rate
    model.terms.append((rate, daughters - np.eye(n), lw_sigma))
    if boundary == "cap":
        model.L0 += rate * (2.0 * _shift_matrix(n, +1) - np.eye(n))
    else:  # skip: neighbours drawn among cells that can still gain an edge
        model.L0 += -rate * np.eye(n)
        lw_nb = np.zeros(n)
        lw_nb[-1] = -np.inf
        model.terms.append((2.0 * rate, _shift_matrix(n, +1), lw_nb))


def _sigma_from(params, cl, name):
    lam = params.pop("lambda", None)
    sigma = params.pop("sigma", None)
    log_sigma = params.pop("log_sigma", None)
    pairs = (("lambda", lam), ("sigma", sigma), ("log_sigma", log_sigma))
    given = [k for k, v in pairs if v is not None]
    if len(given) > 1:
        raise InputError(
            f"{name}: give only one of lambda, sigma, log_sigma (got {', '.join(given)})")
    if lam is not None:
        lam = _as_float(lam, name="lambda", bound=1e3)
        return lam * cl.astype(float), {"lambda": lam}
    if sigma is not None:
        lw = _as_weights(sigma, cl.size, name="sigma")
        return lw, {"sigma": np.asarray(sigma, dtype=float).tolist()}
    if log_sigma is not None:
        lw = _as_log_weights(log_sigma, cl.size, name="log_sigma")
        return lw, {"log_sigma": lw.tolist()}
    return np.zeros(cl.size), {"sigma": "uniform"}


def _division_boundary_flux(model, p, rate, boundary):
    lw = model.terms[0][2]
    q, _ = _normalised_w(lw, _scaled_weights(model, lw), p)
    flux = float(rate * (q @ model._clipped_daughters))
    if boundary == "cap":
        flux += float(2.0 * rate * p[-1])
    return flux


class Proliferation(Model):
    """Growing tissue with equal-split division (the paper's ``M_i`` and ``K_i``).

    Parameters (keyword): ``lambda`` (``sigma_n = exp(lambda n)``), ``sigma`` (one
    weight per class) or ``log_sigma``; none of them = uniform division (linear model);
    ``boundary`` ``"cap"`` (default) or ``"skip"``; ``rate`` (divisions per cell per unit
    time, default 1).
    """

    name = "proliferation"
    params = ("lambda", "sigma", "log_sigma", "boundary", "rate")
    _exact_steady = "perron"

    def __init__(self, *, classes=(4, 9), **params):
        super().__init__(classes=classes)
        params = dict(params)
        lw, info = _sigma_from(params, self.classes, self.name)
        boundary = check_choice(params.pop("boundary", "cap"), ("cap", "skip"), name="boundary")
        rate = _as_float(params.pop("rate", 1.0), name="rate")
        if rate <= 0:
            raise InputError(f"rate must be > 0, got {rate!r}")
        check_unknown_keys(params, self.params, where_=self.name)
        _division_terms(self, lw, rate, boundary)
        self.rate_scale = rate
        self.boundary = boundary
        self.settings = dict(info, boundary=boundary, rate=rate)

    def boundary_flux(self, p) -> float:  # noqa: D102
        return _division_boundary_flux(self, np.asarray(p, float), self.settings["rate"],
                                       self.boundary)
