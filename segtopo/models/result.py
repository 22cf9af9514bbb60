"""The result object of the solvers, :class:`ModelResult`, and its table form.

Imports: scipy's ``OptimizeResult`` and the ground floor (``segtopo._columns``, lazily);
never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import OptimizeResult


class ModelResult(OptimizeResult):
    """Result of :func:`steady_state` or :func:`evolve` (a dict with attribute access).

    Attributes
    ----------
    model : str
        Registry name of the model.
    classes : (K,) ndarray of int
        Polygon classes ``n_min..n_max``.
    p : (K,) ndarray of float
        The steady state, or the distribution at the last time.
    t : (T,) ndarray of float or None
        Output times of :func:`evolve` (None for a steady state).
    y : (T, K) ndarray of float or None
        The distribution at each output time.
    success : bool
        True when ``p`` is trustworthy (finite, non-negative, sums to 1, and for a steady
        state residual below ``tol``).
    status : int
        0 success; 1 success with a caveat in ``message`` (e.g. the steady state is exact
        but too slow to reach by integration); -1 the solver failed; -2 the numerical
        solution left the simplex (negative components / ``S <= 0``, the spurious
        attractor); -3 no unique steady state.
    message : str
        What happened, in words.
    residual : float
        ``max_i |dp_i/dt| / rate_scale`` at ``p`` (dimensionless).
    elapsed : float
        Wall-clock run time in seconds.
    sum_p, min_p : float
        Invariants at ``p``: must be 1 and >= 0.
    mean_n : float
        Mean number of sides at ``p``.
    mean_rate : float
        ``d<n>/dt`` at ``p``.
    mean_drift : float
        Change of the mean from the initial distribution (``evolve``; NaN otherwise).
    boundary_flux : float
        Probability per unit time of transitions that would leave the class range and
        are handled by the boundary convention, at ``p``.
    relaxation_time, stiffness : float
        Steady state only: ``-1 / Re(slowest mode)`` and the ratio of fastest to slowest
        decay rates of the Jacobian there.
    method : str
        The method that produced ``p``.
    nfev, njev : int
        Right-hand side and Jacobian evaluations.
    """


def model_table(result: ModelResult):
    """Return a result as a table.

    Returns
    -------
    pandas.DataFrame
        Steady state: columns ``n_neighbors, fraction`` (one row per class). Evolution:
        columns ``time, n_neighbors, fraction`` (one row per time and class).
    """
    import pandas as pd

    from segtopo import _columns as C

    classes = np.asarray(result.classes)
    if result.t is None or result.y is None:
        return pd.DataFrame({C.N_NEIGHBORS: classes, C.FRACTION: np.asarray(result.p, float)})
    t = np.asarray(result.t)
    y = np.asarray(result.y)
    return pd.DataFrame({
        "time": np.repeat(t, classes.size),
        C.N_NEIGHBORS: np.tile(classes, t.size),
        C.FRACTION: y.ravel(),
    })
