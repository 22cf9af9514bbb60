"""Stiff and extreme cases: every answer is physical and accurate, or says why it is not.

For each case: finite, sum p = 1 within 1e-12, p >= -1e-15 and a steady-state residual
<= 1e-10, or success False with a status and a message explaining why.
"""

import numpy as np
import pytest

from segtopo import models as M


def assert_physical(r, *, steady=True):
    assert np.all(np.isfinite(r.p)), r.message
    assert abs(r.p.sum() - 1) <= 1e-12
    assert r.p.min() >= -1e-15
    if r.y is not None:
        assert np.all(np.isfinite(r.y))
        np.testing.assert_allclose(r.y.sum(axis=1), 1, atol=1e-12)
        assert r.y.min() >= -1e-15
    if steady:
        assert r.residual <= 1e-10
        # the residual is recomputed independently of the solver's bookkeeping
        m = M.make_model(r.model, classes=(r.classes[0], r.classes[-1]), **_params(r))
        assert np.abs(m.rhs(0, r.p)).max() <= 1e-10 * m.rate_scale


def _params(r):
    return r["_params"]


def steady(name, classes=(4, 9), **params):
    r = M.solve(name, classes=classes, **params)
    r["_params"] = {("lambda" if k == "lambda_" else k): v for k, v in params.items()}
    return r


LAMBDAS = [-50, -20, -10, -5, -1, 0.5, 3, 5, 10, 20, 50]


@pytest.mark.parametrize("classes", [(4, 9), (3, 12), (3, 20)])
@pytest.mark.parametrize("lam", LAMBDAS)
def test_proliferation_steady_state_for_extreme_lambda(lam, classes):
    r = steady("proliferation", classes, lambda_=lam)
    assert r.success, r.message
    assert_physical(r)
    assert r.status in (0, 1)


def test_large_lambda_limit_is_the_five_six_seven_state():
    # only the largest populated class divides: 7 -> 5 + 6 with its neighbours
    for lam in (20, 50):
        r = steady("proliferation", lambda_=lam)
        np.testing.assert_allclose(r.p, [0, 0.2, 0.6, 0.2, 0, 0], atol=1e-8)


def test_large_negative_lambda_limit_has_closed_form():
    # only 4-sided cells divide (into two 4s): p4 = 1/3, then p_{i+1} = 2 p_i / 3, p9 = 2 p8
    r = steady("proliferation", lambda_=-50)
    expected = np.array([1 / 3, 2 / 9, 4 / 27, 8 / 81, 16 / 243, 32 / 243])
    np.testing.assert_allclose(r.p, expected, atol=1e-15)


def test_stiffness_grows_with_lambda_as_measured():
    s3 = steady("proliferation", lambda_=3).stiffness
    s5 = steady("proliferation", lambda_=5).stiffness
    s10 = steady("proliferation", lambda_=10).stiffness
    assert 5e2 < s3 < 2e3
    assert 3e4 < s5 < 1.2e5
    assert 5e8 < s10 < 5e9


@pytest.mark.parametrize("decades", [3, 6, 12])
@pytest.mark.parametrize("boundary", ["paper", "reflect"])
def test_t1_rate_ratios_up_to_1e12(decades, boundary):
    ap = np.logspace(0, -decades, 6)
    am = np.logspace(0, decades, 6)
    r = steady("t1", a_plus=ap, a_minus=am, boundary=boundary)
    assert r.success, r.message
    assert_physical(r)
    r2 = steady("t1", a_plus=am, a_minus=ap, boundary=boundary)  # and the other way round
    assert r2.success and r2.p.min() >= 0
    assert_physical(r2)


def test_unreachable_t1_steady_state_is_reported_not_pretended():
    r = M.solve("t1", a_plus=np.logspace(0, -6, 6), a_minus=np.logspace(0, 6, 6))
    assert r.success and r.status == 1
    assert 1.0e9 < r.relaxation_time < 2.5e9  # slowest mode about 6.5e-10
    assert "would not reach it" in r.message


@pytest.mark.parametrize("name,params", [
    ("proliferation", {"sigma": [1, 1e12, 1, 1e12, 1, 1e12]}),
    ("proliferation", {"sigma": [1e12, 1, 1e-12, 1, 1e12, 1]}),
    ("proliferation", {"sigma": [1e12, 1, 1e-12, 1, 1e12, 1], "boundary": "skip"}),
    ("t1", {"a_plus": [1e12, 1, 1e12, 1, 1e12, 1], "a_minus": [1, 1e12, 1, 1e12, 1, 1e-12]}),
    ("proliferation_t1", {"sigma": [1, 1e6, 1, 1e6, 1, 1e6], "t1_ratio": 1e3}),
    ("proliferation_t1", {"lambda": 3.0, "t1_ratio": 1e-6, "law": "edge"}),
    ("gibson", {"rate": 1e12}),
])
def test_rates_differing_by_1e12_between_classes(name, params):
    r = steady(name, **params)
    assert r.success, r.message
    assert_physical(r)


def test_zero_division_weights_in_some_classes():
    r = steady("proliferation", sigma=[0, 0, 1, 1, 0, 0])
    assert r.success, r.message
    assert_physical(r)


@pytest.mark.parametrize("classes", [(3, 20), (3, 12)])
def test_wide_class_ranges_for_every_model(classes):
    k = classes[1] - classes[0] + 1
    rng = np.random.default_rng(k)
    for name, params in [("proliferation", {}), ("gibson", {}), ("t1", {"law": "edge"}),
                         ("t1", {"a_plus": rng.uniform(0.1, 1, k),
                                 "a_minus": rng.uniform(1, 10, k)}),
                         ("proliferation_t1", {"lambda": 1.0, "t1_ratio": 2.0})]:
        r = steady(name, classes, **params)
        assert r.success, (name, r.message)
        assert_physical(r)


# --------------------------------------------------------------------------------------
# time evolution: empty classes, all mass in one class, to t = 1e6

TIMES = np.array([0, 1e-6, 1e-2, 1, 10, 1e3, 1e6])


@pytest.mark.parametrize("lam", [-50, -10, 1, 5, 10, 20])
def test_evolve_all_hexagons_to_t_1e6(lam):
    r = M.solve("proliferation", lambda_=lam, t=TIMES, p0=[0, 0, 1, 0, 0, 0])
    assert r.success, r.message
    assert_physical(r, steady=False)
    np.testing.assert_allclose(r.p, M.solve("proliferation", lambda_=lam).p, atol=1e-8)


def test_evolve_at_lambda_50_is_honest():
    r = M.solve("proliferation", lambda_=50, t=TIMES, p0=[0, 0, 1, 0, 0, 0], max_nfev=20_000)
    if r.success:
        assert_physical(r, steady=False)
        np.testing.assert_allclose(r.p, [0, 0.2, 0.6, 0.2, 0, 0], atol=1e-8)
    else:
        assert r.status in (-1, -2)
        assert "simplex" in r.message or "gave up" in r.message
        assert np.all(np.isnan(r.p))  # no number that could be mistaken for an answer


@pytest.mark.parametrize("name,params,classes", [
    ("proliferation", {}, (3, 20)),
    ("gibson", {}, (4, 9)),
    ("t1", {}, (3, 20)),
    ("t1", {"a_plus": np.logspace(0, -12, 6), "a_minus": np.logspace(0, 12, 6)}, (4, 9)),
    ("proliferation_t1", {"lambda": 2.0, "t1_ratio": 5.0}, (4, 9)),
    ("proliferation", {"lambda": 3.0}, (3, 20)),
])
def test_evolve_from_a_single_class_with_empty_classes(name, params, classes):
    k = classes[1] - classes[0] + 1
    for start in (0, k - 1):
        p0 = np.zeros(k)
        p0[start] = 1
        r = M.solve(name, classes=classes, t=TIMES, p0=p0, **params)
        assert r.success, r.message
        assert_physical(r, steady=False)


def test_slow_t1_relaxation_is_visible_in_the_evolution():
    ap, am = np.logspace(0, -6, 6), np.logspace(0, 6, 6)
    ss = M.solve("t1", a_plus=ap, a_minus=am)
    ev = M.solve("t1", a_plus=ap, a_minus=am, t=[0, 1e6], p0=[0, 0, 0, 0, 0, 1.0])
    assert ev.success
    assert np.abs(ev.p - ss.p).max() > 1e-2  # not there yet at t = 1e6: as reported


def test_spurious_attractor_of_explicit_solvers_is_detected():
    # RK45 at default tolerances falls into p = (0, 0, 1/3, 5/9, 10/27, -7/27) at lambda >= 5
    r = M.solve("proliferation", lambda_=8, t=[0, 30], p0=[0, 0, 1, 0, 0, 0], method="RK45",
                rtol=1e-3, atol=1e-6, max_nfev=100_000)
    assert not r.success
    assert r.status in (-1, -2)
    assert np.all(np.isnan(r.p))
