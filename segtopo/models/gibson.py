"""The ``"gibson"`` family: the Gibson et al. (2006) generation model (a Markov chain).

Imports: the ground floor (``segtopo._validate``) and ``segtopo.models._weights`` /
``.base``; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import binom

from segtopo._validate import InputError, check_choice, check_unknown_keys
from segtopo.models._weights import _as_float
from segtopo.models.base import Model


class Gibson(Model):
    """The Gibson et al. (2006) generation model (random split of the mother's sides).

    Parameters (keyword): ``boundary`` ``"cap"`` (default) or ``"renormalise"``; ``rate``
    (generations per unit time, default 1).
    """

    name = "gibson"
    params = ("boundary", "rate")

    def __init__(self, *, classes=(4, 9), **params):
        super().__init__(classes=classes)
        params = dict(params)
        boundary = check_choice(params.pop("boundary", "cap"), ("cap", "renormalise"),
                                name="boundary")
        rate = _as_float(params.pop("rate", 1.0), name="rate")
        if rate <= 0:
            raise InputError(f"rate must be > 0, got {rate!r}")
        check_unknown_keys(params, self.params, where_=self.name)
        cl = self.classes
        n, lo, hi = cl.size, cl[0], cl[-1]
        trans = np.zeros((n, n))
        self._leak = np.zeros(n)
        for a, s in enumerate(cl):
            if s >= 4:
                k = np.arange(0, s - 3)
                w = binom.pmf(k, s - 4, 0.5)
                d = 5 + k
            else:  # a triangle: daughters of 3 and 4 sides before the gain
                w = np.array([0.5, 0.5])
                d = np.array([4, 5])
            for di, wi in zip(d, w, strict=True):
                if lo <= di <= hi:
                    trans[a, di - lo] += wi
                else:
                    self._leak[a] += wi
                    if boundary == "cap":
                        trans[a, min(max(di, lo), hi) - lo] += wi
            if boundary == "renormalise":
                trans[a] /= trans[a].sum()
        self.P = trans
        self.L0 = rate * (trans.T - np.eye(n))
        self.rate_scale = rate
        self.settings = {"boundary": boundary, "rate": rate}

    def boundary_flux(self, p) -> float:  # noqa: D102
        return float(self.settings["rate"] * (self._leak @ np.asarray(p, float)))
