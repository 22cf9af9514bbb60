"""Master-equation models of the cell-edge distribution (CEDH) and how to solve them.

The state is ``p``, the fraction of cells with ``n`` sides for ``n`` in the classes
``n_min..n_max`` (default 4..9, any range with ``3 <= n_min`` and ``n_max - n_min >= 2``,
e.g. 3..12 or 3..20). Time is measured in events per cell: ``rate = 1`` means one
division (or one T1 transition) per cell per unit time.

Models (``MODELS``)
-------------------
``"proliferation"``
    The paper's growing tissue, ``dp_i/dt = rate (M_i + K_i - p_i)``. A dividing
    mother with ``m`` sides splits equally (``equal-split division``) into daughters with
    ``floor((m + 4) / 2)`` and ``ceil((m + 4) / 2)`` sides; the two neighbours at the ends
    of the new edge gain one side each. The mother is ``i``-sided with probability
    ``p*_i = sigma_i p_i / sum_j sigma_j p_j``: uniform ``sigma`` (the paper's linear
    model), ``lambda=L`` (``sigma_n = exp(L n)``) or a tabulated ``sigma`` (one weight per
    class, e.g. measured by ``segtopo.stats.sigma_table``).
``"gibson"``
    The Gibson et al. (2006) generation model: the cleavage leaves ``1 + Binomial(m - 4,
    1/2)`` of the mother's intact sides on each side of the new edge, each daughter gets
    the new edge and two half edges (so at least 4 sides), and then gains one side from
    neighbour divisions before it divides in turn. ``dp/dt = rate (P^T p - p)`` with the
    Markov matrix ``P``; its stationary state is about (0, 0.2888, 0.4640, 0.2085, 0.0359,
    0.0027) for 4..9 sides.
``"t1"``
    T1 transitions (no division): per event two cells lose a side and two gain one,
    ``dp_i/dt = rate F_i`` with ``p+_i = a+_i p_i / sum a+ p`` and ``p-_i = a-_i p_i /
    sum a- p``. ``a_plus`` / ``a_minus`` are tabulated (one value per class), uniform
    (the default), or from a law: ``law="edge"`` (``a-_n`` proportional to ``n``: every
    edge is equally likely to shrink, ``a+`` uniform) or ``law="power"`` with exponent
    ``gamma`` (``a+_n = (n/6)^-gamma``, ``a-_n = (n/6)^gamma``).
``"proliferation_t1"``
    Both processes; ``t1_ratio`` is the number of T1 events per division.

Boundary conventions (``boundary=``, ``t1_boundary=``)
-----------------------------------------------------
Proliferation, a neighbour of a division that already has ``n_max`` sides:

* ``"cap"`` (default, the paper's ``K_{n_max} = 2 p_{n_max - 1}``): it stays at
  ``n_max`` and the edge is lost, so the steady-state mean is below 6 (5.86 for 4..9 with
  uniform division). The lost probability flux is reported as ``boundary_flux``.
* ``"skip"``: the two neighbours are drawn among cells that can still gain an edge
  (``p_i / (1 - p_{n_max})`` for ``i < n_max``); every division then adds 6 edges and
  the steady-state mean is exactly 6 (nonlinear, solved by pseudo-transient Newton).

Daughters below ``n_min`` (only when ``n_min >= 5``) are counted at ``n_min``.

T1, a cell with ``n_max`` sides drawn to gain an edge / ``n_min`` sides drawn to lose one:

* ``"paper"`` (default, the printed ``F_i``): it is drawn with probability ``p+_{n_max}``
  (resp. ``p-_{n_min}``) but nothing happens; probability is conserved, the mean is not
  (its rate of change is ``2 rate (p-_{n_min} - p+_{n_max})``) and uniform rates give the
  uniform distribution.
* ``"reflect"``: an ``n_max``-sided cell cannot gain and an ``n_min``-sided cell cannot
  lose (``a+_{n_max} = a-_{n_min} = 0``); the mean number of sides is conserved, so the
  T1 steady state is a one-parameter family fixed by the mean (``mean=``, default the
  initial distribution's mean, else 6).

Gibson, a daughter that would have more than ``n_max`` sides: ``"cap"`` (counted at
``n_max``, default) or ``"renormalise"`` (such transitions are discarded: the chain
conditioned on staying in the range).

Solving
-------
:func:`steady_state` picks the method that is right for the model: the GTH (Grassmann-
Taksar-Heyman) elimination for linear models (subtraction-free, accurate to the last
digit even when rates differ by 1e12), the closed form ``p_{i+1}/p_i = c a+_i / a-_{i+1}``
for T1, for sigma-weighted proliferation one eigenvector of a constant matrix (``p = B q``
with ``B = -L0^-1 G``; accepted only when exactly one candidate polishes to rounding
level) backed by a bracketed one-dimensional root in ``S = sum sigma p`` (Perron vector
of the ``S``-dependent matrix), and pseudo-transient Newton otherwise; every answer is
polished by Newton with the analytic Jacobian (until the residual reaches the rounding
level of ``f`` itself) and checked (non-negative, sums to 1, residual) before it is
returned. Constants derived from a model (weights, linear generator and its spectrum,
the matrices above) are computed once per instance and cached; the model's arrays are
then read-only, so the cache cannot go stale. Reuse one model instance for repeated
solves (fits): a steady state then takes 40-110 microseconds for 4..9 classes.
:func:`evolve` integrates in time: exactly (matrix exponential) for linear models,
otherwise with scipy's ``LSODA`` and the analytic Jacobian (the fastest at equal
trajectory error in ``benchmarks/bench_models.py``): "try fast, verify, fall back". With
the default ``atol=None`` it first runs at ``atol = max(1e-14, 1e-3 rtol)`` on a short leash
(3000 evaluations; stopped once an evaluated state has a fraction below ``-100 atol`` or
20 evaluated states have one below ``-10 atol``)
and accepts the result only if every output time has ``min p >= -10 atol``, ``S > 0`` and
``|sum p - 1| <= 10 atol`` and the solver did not warn; otherwise it redoes the run at
``atol=1e-14``, far below every physical component, which keeps the solution away from the
spurious attractor with ``S < 0`` that explicit methods and loose tolerances fall into. A
run that fails, warns, or leaves the simplex is then redone with ``Radau`` (then with
``atol / 1000``) and otherwise reported as a failure with NaN in ``p``, never returned as
a success. An explicit ``atol`` is used as given (no loose first try).

Weights are handled in log space: ``lambda`` up to +-50 and weight ratios of 1e+-300
neither overflow nor lose the classes that matter.

Examples
--------
>>> from segtopo.models import solve
>>> r = solve("proliferation")            # the paper's linear model
>>> [round(float(x) * 57, 6) for x in r.p]
[9.0, 18.0, 14.0, 8.0, 4.0, 4.0]
>>> r = solve("t1")                       # uniform T1 rates: uniform distribution
>>> bool(abs(r.p - 1 / 6).max() < 1e-14)
True
>>> r = solve("proliferation", t=5.0, p0=[0, 0, 1, 0, 0, 0], **{"lambda": 1.0})
>>> r.success, round(float(r.sum_p), 12)
(True, 1.0)
"""

from __future__ import annotations

from segtopo._package import forward_assignments
from segtopo.models import (
    _numerics,
    _weights,
    base,
    evolution,
    gibson,
    perron,
    proliferation,
    proliferation_t1,
    registry,
    result,
    solving,
    steady,
    steady_methods,
    t1,
)
from segtopo.models.base import Model
from segtopo.models.evolution import _fast_calls as _fast_calls
from segtopo.models.evolution import _ivp as _ivp
from segtopo.models.evolution import evolve
from segtopo.models.gibson import Gibson
from segtopo.models.perron import _perron_direct as _perron_direct
from segtopo.models.proliferation import Proliferation
from segtopo.models.proliferation_t1 import ProliferationT1
from segtopo.models.registry import MODELS, make_model
from segtopo.models.result import ModelResult, model_table
from segtopo.models.solving import solve
from segtopo.models.steady import steady_state
from segtopo.models.t1 import T1

__all__ = [
    "MODELS",
    "Model",
    "Proliferation",
    "Gibson",
    "T1",
    "ProliferationT1",
    "ModelResult",
    "make_model",
    "solve",
    "steady_state",
    "evolve",
    "model_table",
]

# tests replace ``_perron_direct`` on the package to run the bracketed fall-back
forward_assignments(__name__, [
    result,
    _weights,
    _numerics,
    perron,
    steady_methods,
    base,
    proliferation,
    gibson,
    t1,
    proliferation_t1,
    registry,
    steady,
    evolution,
    solving,
])
