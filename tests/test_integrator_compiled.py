"""The compiled RK45 for polynomial fields against the scipy path it stands in for.

Each case integrates the same field twice, once as a plain callable (scipy's RK45
stepped by ``lfdbench.integrate``) and once with its :class:`Polynomial`
description (the compiled kernel), and asks for the same statuses, goal times,
sample counts, messages and samples to rounding. No timing here: speed is
``benchmarks/bench_integration.py``'s.
"""

from __future__ import annotations

import numpy as np
import pytest

from lfdbench import IntegratorSettings, Polynomial, integrate_field
from lfdbench.integrate import ENGINE_COUNTS, compiled_engine_enabled, use_engine

E_LIN = np.array([[1, 0], [0, 1]])


def both(poly, x0, t, **kw):
    """(scipy, compiled) trajectories of the same field (agreeing to rounding, so compared
    to 1e-9 relative)."""
    with use_engine("scipy"):
        ref = integrate_field(poly, x0, t, polynomial=poly, **kw)
    with use_engine("compiled"):
        new = integrate_field(poly, x0, t, polynomial=poly, **kw)
    assert {tr.engine for tr in ref} == {"scipy"} and {tr.engine for tr in new} == {"compiled"}
    return ref, new


def assert_same(ref, new, tol=1e-9):
    for a, b in zip(ref, new, strict=True):
        assert (a.status, a.t_goal, len(a.t)) == (b.status, b.t_goal, len(b.t)), (a.message, b.message)
        assert a.message == b.message
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_allclose(b.x, a.x, rtol=1e-9, atol=tol)
        np.testing.assert_allclose(b.xdot, a.xdot, rtol=1e-9, atol=tol)
        assert a.info.keys() == b.info.keys()
        for key in ("t_end", "fallback_from_t"):
            if key in a.info:
                assert b.info[key] == pytest.approx(a.info[key], abs=1e-9)
        if "x_end" in a.info:
            np.testing.assert_allclose(b.info["x_end"], a.info["x_end"], rtol=1e-9, atol=tol)


def test_a_contracting_batch_reaches_the_goal_as_on_scipy():
    # x' = -x + a rotation + a cubic term: spirals into the goal ball, each start at its own time
    E = np.array([[1, 0], [0, 1], [3, 0], [1, 2], [0, 3]])
    C = np.array([[-1.0, 2.0], [-2.0, -1.0], [-0.1, 0.0], [-0.1, 0.0], [0.0, -0.1]])
    poly = Polynomial(E, C, input_scale=10.0, output_scale=10.0)
    x0 = np.array([[30.0, 5.0], [-12.0, 20.0], [0.5, 0.2], [3.0, -40.0]])
    t = np.linspace(0.0, 8.0, 801)
    ref, new = both(poly, x0, t, goal_radius=1.0, bound=1e4)
    assert [tr.status for tr in ref] == ["goal"] * 4
    assert_same(ref, new)


def test_a_diverging_start_stops_at_the_bound_as_on_scipy():
    # x' = x + x^3 leaves the bound in finite time (blow-up at t = ln(sqrt(1 + 1/x0^2)))
    E = np.array([[1, 0], [0, 1], [3, 0], [0, 3]])
    C = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    poly = Polynomial(E, C)
    x0 = np.array([[1.0, 0.5], [1e-3, -2e-3]])
    t = np.linspace(0.0, 2.0, 401)
    ref, new = both(poly, x0, t, goal_radius=1e-6, bound=1e3)
    assert ref[0].status == "diverged" and ref[1].status == "horizon"
    assert_same(ref, new)


def test_a_velocity_that_overflows_ends_the_start_as_nonfinite():
    # x_1^200 overflows at |x_1| = 40: f is not finite at the start of the first step
    E = np.array([[200, 0], [0, 1]])
    C = np.array([[1.0, 0.0], [0.0, -1.0]])
    poly = Polynomial(E, C)
    x0 = np.array([[40.0, 1.0], [0.5, 1.0]])
    t = np.linspace(0.0, 1.0, 101)
    ref, new = both(poly, x0, t, bound=1e6)
    assert ref[0].status == "nonfinite" and "velocity not finite" in ref[0].message
    assert ref[1].status == "horizon"
    assert_same(ref, new)


def test_a_state_that_overflows_ends_the_start_as_nonfinite():
    # x' = (1e308, 0), a constant: the velocity stays finite, the state overflows to inf
    # within the first 0.1 s (the step's samples are not finite)
    poly = Polynomial(np.array([[0, 0]]), np.array([[1e308, 0.0]]))
    t = np.linspace(0.0, 10.0, 101)
    with np.errstate(all="ignore"):  # scipy's own step overflows
        ref, new = both(poly, np.zeros((1, 2)), t)
    assert ref[0].status == "nonfinite" and ref[0].message.startswith("state not finite by t=")
    assert_same(ref, new)


def test_a_start_that_stalls_the_kernel_goes_on_by_the_compiled_bdf_as_on_scipy():
    # a stiff linear field: with a small budget RK45 stalls on the first start, which the
    # compiled BDF integrates from there on (scipy's BDF on the scipy path); the other start
    # stays on the compiled RK45
    poly = Polynomial(E_LIN, np.array([[-2000.0, 0.0], [0.0, -1.0]]))
    x0 = np.array([[1.0, 1.0], [0.0, 2.0]])
    t = np.linspace(0.0, 3.0, 301)
    settings = IntegratorSettings(max_evals=200)
    before = ENGINE_COUNTS.copy()
    ref, new = both(poly, x0, t, goal_radius=1e-3, settings=settings)
    counted = ENGINE_COUNTS - before
    assert counted["fallback_scipy"] == 1 and counted["fallback_compiled"] == 1
    assert ref[0].info.get("fallback_windows", 0) >= 1 and "by BDF" in ref[0].message
    assert "fallback_windows" not in ref[1].info
    assert_same(ref, new, tol=1e-8)


def test_without_the_bdf_fallback_a_stalled_start_stops_as_on_scipy():
    poly = Polynomial(E_LIN, np.array([[-2000.0, 0.0], [0.0, -1.0]]))
    x0 = np.array([[1.0, 1.0], [0.0, 2.0]])
    t = np.linspace(0.0, 3.0, 301)
    for fallback in ("none", "radau"):
        before = ENGINE_COUNTS.copy()
        ref, new = both(poly, x0, t, goal_radius=1e-3,
                        settings=IntegratorSettings(max_evals=200, fallback=fallback))
        assert "fallback_compiled" not in ENGINE_COUNTS - before
        if fallback == "none":
            assert ref[0].status == "solver_failed" and "fallback_windows" not in ref[0].info
        else:
            assert ref[0].status == "horizon" and "by Radau" in ref[0].message
        assert_same(ref, new, tol=1e-8)


def test_a_batch_where_one_start_ends_early_restarts_with_the_step_carried():
    # the first start reaches the goal early; the others go on in a restarted solver
    poly = Polynomial(E_LIN, np.array([[-3.0, 0.0], [0.0, -0.5]]))
    x0 = np.array([[0.01, 0.01], [5.0, 5.0], [-8.0, 2.0]])
    t = np.linspace(0.0, 20.0, 2001)
    ref, new = both(poly, x0, t, goal_radius=0.05, bound=100.0)
    assert_same(ref, new)


def test_other_solvers_and_the_switch_stay_on_scipy(monkeypatch):
    poly = Polynomial(E_LIN, -np.eye(2))
    t = np.linspace(0.0, 1.0, 11)
    (tr,) = integrate_field(poly, [[1.0, 1.0]], t, polynomial=poly,
                            settings=IntegratorSettings(method="DOP853"))
    assert tr.engine == "scipy"
    monkeypatch.setenv("LFDBENCH_COMPILED_RK45", "0")
    (tr,) = integrate_field(poly, [[1.0, 1.0]], t, polynomial=poly)
    assert tr.engine == "scipy"
    monkeypatch.delenv("LFDBENCH_COMPILED_RK45")
    before = ENGINE_COUNTS["compiled"]
    (tr,) = integrate_field(poly, [[1.0, 1.0]], t, polynomial=poly)
    assert tr.engine == "compiled" and ENGINE_COUNTS["compiled"] == before + 1


@pytest.mark.parametrize("value, enabled", [
    ("0", False), ("off", False), (" OFF ", False), ("False", False), ("no", False),
    ("NO", False), ("1", True), ("on", True), ("", True)])
def test_the_environment_switch_and_its_spellings(monkeypatch, value, enabled):
    monkeypatch.setenv("LFDBENCH_COMPILED_RK45", value)
    assert compiled_engine_enabled() is enabled
    # use_engine overrides the environment either way
    with use_engine("compiled" if not enabled else "scipy"):
        assert compiled_engine_enabled() is (not enabled)
    monkeypatch.delenv("LFDBENCH_COMPILED_RK45")
    assert compiled_engine_enabled() is True


def test_polynomial_rejects_bad_descriptions():
    with pytest.raises(ValueError, match="non-negative integers"):
        Polynomial(np.array([[1.5, 0.0]]), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="coef must have shape"):
        Polynomial(E_LIN, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="input_scale"):
        Polynomial(E_LIN, np.zeros((2, 2)), input_scale=0.0)
    with pytest.raises(ValueError, match="3 dimensions"):
        integrate_field(lambda X: -X, [[1.0, 1.0]], [0.0, 1.0],
                        polynomial=Polynomial(np.eye(3, dtype=int), np.zeros((3, 3))))


def test_polynomial_evaluation_matches_the_polyfield_field():
    from lfdbench.methods.polyfield.basis import monomial_exponents
    from lfdbench.methods.polyfield.field import PolynomialField

    rng = np.random.default_rng(0)
    E = monomial_exponents(2, 5, False)
    coef = rng.normal(size=(len(E), 2))
    field = PolynomialField(E, coef, 40.0)
    X = rng.normal(scale=30.0, size=(50, 2))
    poly = Polynomial(E, coef, 40.0, 40.0)
    np.testing.assert_allclose(poly(X), field(X), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(poly.compiled_field().evaluate(X)[0], field(X), rtol=1e-12,
                               atol=1e-12)  # the kernels' own field


def test_vfp_hands_the_integrator_its_own_field():
    from lfdbench.methods.polyfield import VFP
    from lfdbench.tasks.lasa import LASA

    task = LASA(shape="Angle").load()
    model = VFP().fit(task.train_)
    X = np.random.default_rng(1).uniform(-40.0, 40.0, size=(64, 2))
    np.testing.assert_allclose(model.polynomial()(X), model.predict(X), rtol=1e-10, atol=1e-9)
    d = task.demos_[0]
    (tr,) = model.rollout(d.x[:1], d.t - d.t[0], bound=1e3 * task.extent_)
    assert tr.engine == "compiled"
    with use_engine("scipy"):
        (ref,) = model.rollout(d.x[:1], d.t - d.t[0], bound=1e3 * task.extent_)
    assert_same([ref], [tr], tol=1e-6)


@pytest.fixture(scope="module")
def angle_demos():
    from lfdbench.tasks.lasa import LASA

    return LASA(shape="Angle").load().fit_sets()["main"]


def test_a_method_s_compiled_field_runs_its_rollouts_compiled_as_on_scipy(angle_demos):
    # SEDS describes its GMR field as compiled functions (compiled_field): its explicit RK45
    # and its stiff fallback then run compiled, to rounding what the scipy path gives
    from lfdbench.methods.gmr import SEDS

    model = SEDS().fit(angle_demos)
    x0 = np.vstack([d.x[0] for d in angle_demos] + [angle_demos[0].x[0] + 5.0])
    t = np.linspace(0.0, 6.0, 1200)
    with use_engine("scipy"):
        ref = model.rollout(x0, t, goal_radius=1.0, bound=1e5)
    before = ENGINE_COUNTS.copy()
    new = model.rollout(x0, t, goal_radius=1.0, bound=1e5)
    assert (ENGINE_COUNTS - before)["compiled"] == 1
    assert {tr.engine for tr in ref} == {"scipy"} and {tr.engine for tr in new} == {"compiled"}
    assert_same(ref, new, tol=1e-7)
    # a budget small enough to stall RK45 hands the starts to the compiled BDF
    settings = IntegratorSettings(max_evals=20)
    with use_engine("scipy"):
        ref = model.rollout(x0, t, goal_radius=1.0, integrator=settings)
    before = ENGINE_COUNTS.copy()
    new = model.rollout(x0, t, goal_radius=1.0, integrator=settings)
    assert (ENGINE_COUNTS - before)["fallback_compiled"] == 1
    assert all("by BDF" in tr.message for tr in new)
    for a, b in zip(ref, new, strict=True):
        assert (a.status, len(a.t)) == (b.status, len(b.t))
        np.testing.assert_allclose(b.x, a.x, rtol=1e-6, atol=1e-6)


def test_the_contract_check_catches_a_compiled_field_that_is_not_the_method_s(angle_demos,
                                                                          monkeypatch):
    from lfdbench.checks import check_method
    from lfdbench.methods.gmr import SEDS

    def label(results):
        return next(r for r in results if "compiled_field" in r.name)

    assert label(check_method("seds")).passed
    other = Polynomial(E_LIN, -np.eye(2)).compiled_field()  # x' = -x, not SEDS's field
    monkeypatch.setattr(SEDS, "compiled_field", lambda self: other)
    result = label(check_method("seds"))
    assert not result.passed and "compiled_field()'s field differs" in result.message
