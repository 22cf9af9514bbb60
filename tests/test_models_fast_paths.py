"""Tests of the fast paths of segtopo.models.steady_state: cached constants, the direct
eigenvector for sigma-weighted proliferation, and the Newton polish at rounding level."""

from decimal import Decimal, localcontext

import numpy as np
import pytest

from segtopo import models as M
from segtopo._validate import InputError


def exact_t1_paper(a_plus, a_minus):
    """The T1 closed form (boundary 'paper') in 50-digit decimal arithmetic."""
    with localcontext() as ctx:
        ctx.prec = 50
        lp = [Decimal(float(x)).ln() for x in a_plus]
        lm = [Decimal(float(x)).ln() for x in a_minus]
        k = len(lp)
        logw = [Decimal(0)]
        for i in range(k - 1):
            logw.append(logw[-1] + lp[i] - lm[i + 1])
        logc = (lm[0] + logw[0] - lp[-1] - logw[-1]) / k
        lq = [logw[i] + i * logc for i in range(k)]
        top = max(lq)
        e = [(x - top).exp() for x in lq]
        z = sum(e)
        return np.array([float(x / z) for x in e])


def test_t1_steady_state_keeps_closed_form_accuracy_on_stiff_random_rates():
    # a Newton step from a point already at rounding level amplifies the noise by the
    # condition number (up to 1e12 here); the polish must stop there, not "improve"
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(60):
        k = int(rng.integers(3, 18))
        span = float(rng.choice([3, 6, 12]))
        a_plus = 10.0 ** rng.uniform(-span, span, k)
        a_minus = 10.0 ** rng.uniform(-span, span, k)
        r = M.steady_state("t1", classes=(3, 2 + k), a_plus=a_plus, a_minus=a_minus)
        assert r.success
        worst = max(worst, float(np.abs(r.p - exact_t1_paper(a_plus, a_minus)).max()))
    assert worst < 1e-12


@pytest.mark.parametrize("params", [{"lambda": lam} for lam in (-8.0, -2.0, 0.5, 1.0, 3.0,
                                                                  5.0, 8.0)]
                         + [{"sigma": [0.5, 3.0, 1.0, 7.0, 2.0, 0.1]}])
def test_direct_eigenvector_agrees_with_bracketed_root(monkeypatch, params):
    model = M.make_model("proliferation", **params)
    direct = M._perron_direct(M.make_model("proliferation", **params))
    assert direct is not None  # the fast path applies to these moderate weights
    fast = M.steady_state(model)
    monkeypatch.setattr(M, "_perron_direct", lambda model: None)
    slow = M.steady_state(M.make_model("proliferation", **params))
    assert fast.success and slow.success and fast.method == slow.method == "perron"
    assert np.abs(fast.p - slow.p).max() < 1e-13
    assert np.abs(direct[0] - slow.p).max() < 1e-13


@pytest.mark.parametrize("lam", [-50.0, -20.0, 20.0, 50.0])
def test_direct_eigenvector_declines_extreme_weights_and_the_fallback_answers(lam):
    model = M.make_model("proliferation", **{"lambda": lam})
    r = M.steady_state(model)
    assert r.success and r.residual <= 1e-10
    assert abs(r.p.sum() - 1) < 1e-12 and r.p.min() >= 0
    direct = M._perron_direct(model)
    if direct is not None:  # when it does answer, it is the same answer
        assert np.abs(direct[0] - r.p).max() < 1e-12


@pytest.mark.parametrize(("name", "params"), [
    ("proliferation", {}),
    ("proliferation", {"lambda": 1.0}),
    ("proliferation", {"lambda": 2.0, "boundary": "skip"}),
    ("t1", {"a_plus": np.logspace(0, -3, 6), "a_minus": np.logspace(0, 3, 6)}),
    ("t1", {"law": "edge", "boundary": "reflect"}),
    ("gibson", {}),
    ("proliferation_t1", {"lambda": 1.0, "t1_ratio": 2.0}),
])
def test_repeated_solves_on_one_instance_match_a_fresh_model(name, params):
    model = M.make_model(name, **params)
    first, second = M.steady_state(model), M.steady_state(model)
    fresh = M.steady_state(name, **params)
    for key in ("p", "residual", "relaxation_time", "stiffness", "mean_n", "boundary_flux"):
        assert np.array_equal(first[key], second[key]), key
        assert np.array_equal(first[key], fresh[key]), key
    assert first.status == second.status == fresh.status


def test_model_arrays_are_read_only_once_the_cache_is_built():
    model = M.make_model("proliferation", **{"lambda": 1.0})
    before = M.steady_state(model).p
    with pytest.raises(ValueError, match="read-only"):
        model.L0[0, 0] = 5.0
    with pytest.raises(ValueError, match="read-only"):
        model.terms[0][2][0] = 0.0
    assert np.array_equal(M.steady_state(model).p, before)


def test_replacing_the_model_arrays_rebuilds_the_cache():
    uniform = M.make_model("proliferation")
    weighted = M.make_model("proliferation", **{"lambda": 1.0})
    p_uniform = M.steady_state(uniform).p
    uniform.L0, uniform.terms = weighted.L0, list(weighted.terms)
    assert np.array_equal(M.steady_state(uniform).p, M.steady_state(weighted).p)
    assert not np.allclose(M.steady_state(uniform).p, p_uniform)
    assert uniform.linear_matrix() is None  # no longer linear


def test_linear_matrix_returns_a_copy():
    model = M.make_model("proliferation")
    a = model.linear_matrix()
    a[0, 0] = 123.0
    assert model.linear_matrix()[0, 0] != 123.0


# --------------------------------------------------------------------------------------
# evolve: "try fast, verify, fall back" with atol=None

_TIMES = np.concatenate([[0.0], np.geomspace(1e-3, 30, 59)])
_HEX = [0, 0, 1, 0, 0, 0]


def _reference(lam):
    return M.evolve("proliferation", _HEX, _TIMES, method="Radau", rtol=1e-12, atol=1e-18,
                    lambda_=lam)


@pytest.mark.parametrize("lam,rtol", [(5.0, 1e-3), (5.0, 1e-6), (10.0, 1e-3), (10.0, 1e-6)])
def test_loose_first_try_is_accepted_only_when_verified(lam, rtol):
    ref = _reference(lam)
    r = M.evolve("proliferation", _HEX, _TIMES, rtol=rtol, lambda_=lam)
    assert r.success, r.message
    assert r.y.min() >= 0 and np.abs(r.y.sum(axis=1) - 1).max() <= 1e-12
    # the loose try is kept or replaced by the safe run; either way the trajectory is right
    assert np.abs(r.y - ref.y).max() <= 1e3 * rtol
    if "after:" in r.message:  # the loose try was rejected and said so
        assert f"atol={max(1e-14, 1e-3 * rtol):g}" in r.message and "atol=1e-14" in r.message


def test_loose_try_falling_into_the_spurious_attractor_is_redone():
    # at lambda = 10 LSODA at atol = 1e-3 rtol heads for p = (0, 0, 1/3, 5/9, 10/27, -7/27)
    trial, msg, _ = M._ivp(M.make_model("proliferation", lambda_=10.0), np.asarray(_HEX, float),
                           _TIMES, "LSODA", 1e-6, 1e-9, 5000, guard=1e-8)
    assert trial is None and "below" in msg
    r = M.evolve("proliferation", _HEX, _TIMES, rtol=1e-6, lambda_=10.0)
    assert r.success and "atol=1e-09 failed" in r.message and "atol=1e-14" in r.message
    assert np.abs(r.y - _reference(10.0).y).max() <= 1e-5


def test_explicit_atol_is_used_as_given():
    r = M.evolve("proliferation", _HEX, _TIMES, rtol=1e-6, atol=1e-14, lambda_=5.0)
    assert r.success and "after:" not in r.message and "atol=1e-14" in r.message
    r = M.evolve("proliferation", _HEX, _TIMES, rtol=1e-6, lambda_=5.0)
    assert r.success and "atol=1e-09" in r.message  # the verified loose run


@pytest.mark.parametrize("key,value,match", [("rtol", 0.0, "rtol must be in"),
                                              ("rtol", 2.0, "rtol must be in"),
                                              ("rtol", np.nan, "rtol must be finite"),
                                              ("atol", -1e-9, "atol must be > 0"),
                                              ("atol", "x", "atol must be a number")])
def test_evolve_rejects_bad_tolerances(key, value, match):
    with pytest.raises(InputError, match=match):
        M.evolve("proliferation", _HEX, 1.0, lambda_=1.0, **{key: value})
