"""One call from a model name to its steady state or evolution, :func:`solve`.

Imports: the ground floor (``segtopo._validate``) and ``segtopo.models.registry``, ``.steady``,
``.evolution`` and ``.result``; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

from segtopo._validate import InputError
from segtopo.models.evolution import evolve
from segtopo.models.registry import make_model
from segtopo.models.result import ModelResult
from segtopo.models.steady import steady_state


def solve(name, *, classes=(4, 9), t=None, p0=None, method="auto", normalise=False,
          **options) -> ModelResult:
    """Build model ``name`` and return its steady state (``t=None``) or its evolution.

    Parameters
    ----------
    name : str
        One of :data:`MODELS`.
    classes : (int, int), optional
        ``(n_min, n_max)``, default ``(4, 9)``.
    t : float or (T,) array_like, optional
        Evolve to these times from ``p0`` (required then); None = steady state.
    p0 : (K,) array_like, optional
        Initial distribution (for ``t``), or the starting point / mean for a steady state.
    method : str, optional
        Passed to :func:`steady_state` or :func:`evolve`.
    normalise : bool, optional
        Rescale ``p0`` to sum 1 instead of raising (evolution).
    **options
        Model parameters (see the model classes); ``rtol``, ``atol`` for evolution;
        ``tol``, ``unreachable_time`` for a steady state.

    Returns
    -------
    ModelResult
    """
    solver_keys = ("rtol", "atol", "max_nfev") if t is not None else ("tol", "unreachable_time")
    solver_opts = {k: options.pop(k) for k in list(options) if k in solver_keys}
    model = make_model(name, classes=classes, **options)
    if t is None:
        if p0 is not None:
            from segtopo._validate import check_probability_vector

            p0 = check_probability_vector(p0, name="p0", normalise=normalise)
        return steady_state(model, method=method, p0=p0, **solver_opts)
    if p0 is None:
        raise InputError("evolution needs an initial distribution p0 (--initial p1,p2,...)")
    return evolve(model, p0, t, method=method, normalise=normalise, **solver_opts)
