"""The ``"proliferation_t1"`` family: division and T1 transitions together.

Imports: the ground floor (``segtopo._validate``) and ``segtopo.models._weights``, ``.base``,
``.proliferation`` and ``.t1``; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np

from segtopo._validate import InputError, check_choice, check_unknown_keys
from segtopo.models._weights import _as_float
from segtopo.models.base import Model
from segtopo.models.proliferation import _division_boundary_flux, _division_terms, _sigma_from
from segtopo.models.t1 import _t1_boundary_flux, _t1_rates, _t1_terms


class ProliferationT1(Model):
    """Proliferation and T1 transitions together.

    Parameters (keyword): those of :class:`Proliferation` (``lambda`` / ``sigma`` /
    ``log_sigma``, ``boundary``, ``rate``), those of :class:`T1` for the T1 part
    (``a_plus``, ``a_minus``, ``law``, ``gamma``, ``t1_boundary``), and ``t1_ratio``
    (T1 events per division, default 1).
    """

    name = "proliferation_t1"
    params = ("lambda", "sigma", "log_sigma", "boundary", "rate", "t1_ratio", "a_plus",
              "a_minus", "law", "gamma", "t1_boundary")

    def __init__(self, *, classes=(4, 9), **params):
        super().__init__(classes=classes)
        params = dict(params)
        check_unknown_keys(params, self.params, where_=self.name)
        lw, info = _sigma_from(params, self.classes, self.name)
        lp, lm, info_t1 = _t1_rates(params, self.classes, self.name)
        boundary = check_choice(params.pop("boundary", "cap"), ("cap", "skip"), name="boundary")
        t1_boundary = check_choice(params.pop("t1_boundary", "paper"), ("paper", "reflect"),
                                   name="t1_boundary")
        rate = _as_float(params.pop("rate", 1.0), name="rate")
        ratio = _as_float(params.pop("t1_ratio", 1.0), name="t1_ratio")
        if rate <= 0:
            raise InputError(f"rate must be > 0, got {rate!r}")
        if ratio < 0:
            raise InputError(f"t1_ratio must be >= 0, got {ratio!r}")
        _division_terms(self, lw, rate, boundary)
        if ratio > 0:
            _t1_terms(self, lp, lm, rate * ratio, t1_boundary)
        self.rate_scale = rate * max(1.0, ratio)
        self.boundary = boundary
        self.settings = dict(info, **info_t1, boundary=boundary, t1_boundary=t1_boundary,
                             rate=rate, t1_ratio=ratio)

    def boundary_flux(self, p) -> float:  # noqa: D102
        p = np.asarray(p, float)
        flux = _division_boundary_flux(self, p, self.settings["rate"], self.boundary)
        if self.settings["t1_ratio"] > 0:
            flux += _t1_boundary_flux(self, p)
        return flux
