"""The model contract, :class:`Model`: ``L0`` and weighted terms, right-hand side, Jacobian.

Subclasses (one module per family) fill ``L0`` and ``terms``; everything else follows.

Imports: ``segtopo.models._weights``, ``.result`` and ``.steady_methods`` (the solvers that
:meth:`Model.steady_state` runs); never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import time

import numpy as np

from segtopo.models._weights import _classes, _normalised
from segtopo.models.result import ModelResult
from segtopo.models.steady_methods import _steady_state_of


class Model:
    """Base class of the master-equation models.

    A model is ``dp/dt = f(p) = L0 p + sum_k s_k G_k (w_k p / (w_k . p))``: a linear part
    ``L0`` plus terms in which an event picks an ``i``-sided cell with probability
    proportional to ``w_k,i p_i`` and changes classes by the columns of ``G_k`` (each
    column sums to the net number of cells added per event). Subclasses fill ``L0`` and
    ``terms`` in ``__init__``; everything else (right-hand side, analytic Jacobian,
    invariants, steady state) follows from them.

    Parameters
    ----------
    classes : (int, int), optional
        ``(n_min, n_max)``, default ``(4, 9)``.

    Attributes
    ----------
    name : str
        Registry name.
    params : tuple of str
        Valid parameter names.
    classes : (K,) ndarray of int
        The polygon classes.
    L0 : (K, K) ndarray of float
        Linear part.
    terms : list of (float, (K, K) ndarray, (K,) ndarray)
        ``(s_k, G_k, log w_k)``; log weights are ``-inf`` for classes never picked.
    rate_scale : float
        Overall rate used to make the residual dimensionless.
    """

    name = "base"
    params: tuple = ()
    _exact_steady = None  # an exact steady-state method of the family's own (see steady_methods)

    def __init__(self, *, classes=(4, 9)):
        self.classes = _classes(classes)
        n = self.classes.size
        self.L0 = np.zeros((n, n))
        self.terms: list = []
        self.rate_scale = 1.0
        self.settings: dict = {}
        self.sum_rate = 0.0  # 1^T J = sum_rate 1^T (-rate with division, 0 without)
        self.default_mean = None  # a conserved mean fixes the steady state (T1 reflect)

    # -- the contract -------------------------------------------------------------------
    @property
    def n_classes(self) -> int:
        """Number of polygon classes ``K``."""
        return int(self.classes.size)

    def _prepared(self):
        """Constants derived from ``L0`` and ``terms``, computed once per model.

        Returns ``(terms, linear, extra)``: ``terms`` is a list of ``(s_k, G_k, log w_k,
        w_k / max w_k)``, ``linear`` the matrix of :meth:`linear_matrix` (or None) and
        ``extra`` a dict for further constants the solvers derive (by name). On first
        use the arrays of ``L0`` and ``terms`` are made read-only, so the cache cannot go
        stale by an in-place change (that raises); replacing ``L0`` or ``terms`` (or
        appending a term) rebuilds it.
        """
        cache = self.__dict__.get("_prep_cache")
        if (cache is not None and cache[0] is self.L0 and cache[1] is self.terms
                and cache[2] == len(self.terms)):
            return cache[3]
        prepared = []
        for s, g, lw in self.terms:
            for arr in (g, lw):
                if isinstance(arr, np.ndarray):
                    arr.setflags(write=False)
            lw_arr = np.asarray(lw, dtype=float)
            wt = np.exp(lw_arr - lw_arr[np.isfinite(lw_arr)].max())  # exp(-inf) = 0 quietly
            wt.setflags(write=False)
            prepared.append((s, g, lw_arr, wt))
        if isinstance(self.L0, np.ndarray):
            self.L0.setflags(write=False)
        linear = np.array(self.L0, dtype=float)
        for s, g, lw, _ in prepared:
            if not np.all(lw == lw[0]):
                linear = None
                break
            linear += s * g
        if linear is not None:
            linear.setflags(write=False)
        out = (prepared, linear, {})  # the dict: further per-model constants, by name
        self._prep_cache = (self.L0, self.terms, len(self.terms), out)
        return out

    def rhs(self, t, p) -> np.ndarray:
        """Return ``dp/dt`` at ``p``, a (K,) ndarray of float (``t`` is unused)."""
        p = np.asarray(p, dtype=float)
        f = self.L0 @ p
        for s, g, lw, wt in self._prepared()[0]:
            total = wt @ p
            q = wt * p / total if abs(total) > 1e-250 else _normalised(lw, p)[0]
            f = f + s * (g @ q)
        return f

    def jacobian(self, t, p) -> np.ndarray:
        """Return the analytic Jacobian ``df_i/dp_j`` at ``p``, a (K, K) ndarray."""
        p = np.asarray(p, dtype=float)
        terms, _, extra = self._prepared()
        if not terms:
            return np.array(self.L0, dtype=float)
        if len(terms) == 1:  # one term: no stacking
            s, g, lw, wt = terms[0]
            total = wt @ p
            if abs(total) > 1e-250:
                ws = wt / total
                return self.L0 + (s * (g - (g @ (ws * p))[:, None])) * ws
        stacked = extra.get("stacked_terms")
        if stacked is None:  # (T, K, K) s_k G_k and (T, K) scaled weights
            stacked = extra["stacked_terms"] = (
                np.stack([s * g for s, g, _, _ in terms]), np.stack([wt for *_, wt in terms]))
        sg, wts = stacked
        totals = wts @ p
        if np.abs(totals).min() > 1e-250:  # all terms at once: J = L0 + sum_k J_k with
            ws = wts / totals[:, None]     # J_k = s_k (G_k diag(ws_k) - (G_k q_k) ws_k^T)
            gq = (sg @ (ws * p)[:, :, None])[:, :, 0]
            return self.L0 + (sg * ws[:, None, :]).sum(axis=0) - gq.T @ ws
        jac = np.array(self.L0, dtype=float)
        for s, g, lw, _ in terms:
            q, ws = _normalised(lw, p)
            jac += (s * (g - (g @ q)[:, None])) * ws  # s (G diag(ws) - (G q) ws^T)
        return jac

    def linear_matrix(self):
        """Return ``A`` with ``f(p) = A p`` on the simplex if the model is linear, else None."""
        a = self._prepared()[1]
        return None if a is None else a.copy()

    def boundary_flux(self, p) -> float:
        """Probability per unit time of transitions handled by the boundary convention."""
        return 0.0

    def steady_state(self, **options) -> ModelResult:
        """Return the steady state; see :func:`steady_state` for the options."""
        return _steady_state_of(self, time.perf_counter(), **options)

    def describe(self) -> dict:
        """Return the model name, classes and resolved parameters (JSON-friendly)."""
        out = {"model": self.name, "classes": self.classes.tolist()}
        out.update(self.settings)
        return out

    def __repr__(self):
        return f"{type(self).__name__}(classes=({self.classes[0]}, {self.classes[-1]}))"
