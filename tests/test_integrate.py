import numpy as np
import pytest

from lfdbench import ConfigError, IntegratorSettings, integrate_field
from lfdbench.integrate import finalize_trajectory


def test_linear_decay_matches_the_exact_solution():
    t = np.linspace(0, 3, 301)
    x0 = np.array([[10.0, -5.0], [1.0, 2.0]])
    out = integrate_field(lambda X: -X, x0, t)
    for tr, start in zip(out, x0):
        assert tr.status == "horizon" and len(tr.t) == len(t)
        np.testing.assert_allclose(tr.x, np.exp(-t)[:, None] * start, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(tr.xdot, -tr.x)


def test_goal_ball_stops_each_start_at_its_own_time():
    t = np.linspace(0, 10, 1001)
    out = integrate_field(lambda X: -X, np.array([[2.0, 0.0], [8.0, 0.0]]), t, goal_radius=1.0)
    assert [tr.status for tr in out] == ["goal", "goal"]
    assert out[0].t_goal == pytest.approx(np.log(2), abs=0.011)
    assert out[1].t_goal == pytest.approx(np.log(8), abs=0.011)
    assert np.linalg.norm(out[1].x[-1]) <= 1.0 < np.linalg.norm(out[1].x[-2])


def test_divergence_is_bounded_marked_and_isolated():
    t = np.linspace(0, 5, 501)
    f = lambda X: X ** 3  # noqa: E731  (finite-time blow-up from 1, fixed point at 0)
    x0 = np.array([[1.0, 1.0], [0.0, 0.0], [0.1, 0.0]])
    out = integrate_field(f, x0, t, bound=1e3)
    assert out[0].status == "diverged" and "bound" in out[0].message
    assert np.linalg.norm(out[0].x[-1]) <= 1e3 and len(out[0].t) < len(t)
    alone = integrate_field(f, x0[2:], t, bound=1e3)[0]
    np.testing.assert_allclose(out[2].x, alone.x, rtol=1e-6)
    assert out[1].status == "horizon"


def test_non_finite_velocity_stops_the_start():
    def f(X):
        V = -X.copy()
        V[np.linalg.norm(X, axis=1) < 0.5] = np.nan
        return V
    out = integrate_field(f, np.array([[2.0, 0.0], [50.0, 0.0]]), np.linspace(0, 2, 201))
    assert out[0].status == "nonfinite"
    assert out[1].status == "horizon" and np.all(np.isfinite(out[1].x))


def test_a_start_outside_the_bound_ends_at_once():
    out = integrate_field(lambda X: -X, np.array([[1e6, 0.0]]), np.linspace(0, 1, 11), bound=10)
    assert out[0].status == "diverged" and len(out[0].t) == 1


def test_finalize_trajectory_applies_the_same_rules():
    t = np.linspace(0, 1, 11)
    x = np.stack([np.linspace(5, 0, 11), np.zeros(11)], 1)
    tr = finalize_trajectory(t, x, np.gradient(x, t, axis=0), goal_radius=1.0)
    assert tr.status == "goal" and tr.t_goal == pytest.approx(0.8)
    x[6:] = np.nan
    tr = finalize_trajectory(t, x, np.zeros_like(x), goal_radius=0.1)
    assert tr.status == "nonfinite" and len(tr.t) == 6


@pytest.mark.parametrize("kwargs", [{"method": "Euler"}, {"rtol": 0}, {"atol": -1}, {"windows": 0}])
def test_bad_integrator_settings(kwargs):
    with pytest.raises(ConfigError):
        IntegratorSettings(**kwargs)


def test_a_stiff_start_is_stopped_without_stalling_the_batch():
    # outside |x| = 4 the field oscillates violently: steps shrink without bound
    def f(X):
        r = np.linalg.norm(X, axis=1, keepdims=True)
        return np.where(r > 4.0, 1e4 * np.sin(1e4 * X) * r ** 8, -X)

    starts = np.array([[4.5, 0.0], [1.0, 0.0]])
    t = np.linspace(0, 2, 201)
    out = integrate_field(f, starts, t, settings=IntegratorSettings(max_evals=2000, fallback="none"))
    assert out[0].status == "solver_failed" and "more than 2000 field evaluations" in out[0].message
    assert out[1].status == "horizon"
    np.testing.assert_allclose(out[1].x[-1], [np.exp(-2.0), 0.0], rtol=1e-5)
    # with the stiff fallback the stalled start goes on from where it stalled (how far BDF
    # gets in this field depends on the last bits of numpy's sin, which vary by CPU), its
    # record says so, and the other start is untouched
    out = integrate_field(f, starts, t, settings=IntegratorSettings(max_evals=2000, fallback="bdf"))
    assert out[0].info["fallback_windows"] >= 1 and "integrated from there by BDF" in out[0].message
    if out[0].failed:
        assert out[0].info["t_end"] >= out[0].info["fallback_from_t"]
    assert out[1].info == {}
    np.testing.assert_allclose(out[1].x[-1], [np.exp(-2.0), 0.0], rtol=1e-5)


def test_a_stiff_layer_is_integrated_by_the_bdf_fallback():
    # x2 relaxes onto sin(x1) at rate 1e6: an explicit solver needs ~1e6 steps, BDF a few dozen
    def f(X):
        return np.column_stack([-X[:, 0], -1e6 * (X[:, 1] - np.sin(X[:, 0]))])

    starts = np.array([[1.0, 0.0], [0.5, 2.0]])
    t = np.linspace(0, 2, 51)
    stopped = integrate_field(f, starts, t, settings=IntegratorSettings(fallback="none"))
    assert [tr.status for tr in stopped] == ["solver_failed"] * 2
    out = integrate_field(f, starts, t, settings=IntegratorSettings())
    for tr, x1 in zip(out, starts[:, 0]):
        assert tr.status == "horizon" and len(tr.t) == len(t)
        # protocol 1.1: the fallback takes over at the explicit solver's last accepted state
        # (inside the first window), not at the window's start as before
        assert 0.0 <= tr.info["fallback_from_t"] < t[2] and "by BDF" in tr.message
        exact = x1 * np.exp(-t[1:])
        np.testing.assert_allclose(tr.x[1:, 0], exact, rtol=1e-4)
        np.testing.assert_allclose(tr.x[5:, 1], np.sin(exact[4:]), atol=1e-4)


def test_harness_integrator_moves_the_angle_numbers_by_less_than_0_1_mm():
    """The protocol's condition for using a more accurate integrator than the paper's."""
    from lfdbench import registry
    from lfdbench.tasks.lasa import LASA

    task = LASA(shape="Angle", horizon_factor=3).load()
    model = registry.make("method", "cvfp").fit(task.fit_sets()["main"])
    ours = task.evaluate({"main": model}).metrics
    tight = task.evaluate({"main": model}, integrator=IntegratorSettings(
        method="DOP853", rtol=1e-10, atol=1e-10)).metrics
    paper = task.evaluate({"main": model}, integrator=IntegratorSettings(rtol=1e-2, atol=1e-4)).metrics
    for metric in ("TrainingTrajectoryError", "TestTrajectoryError", "DistanceToGoal",
                   "GridDistanceToGoal", "FrechetDistance"):
        assert abs(ours[metric] - tight[metric]) < 0.1, metric
        assert abs(ours[metric] - paper[metric]) < 0.1, metric


@pytest.mark.parametrize("fallback", ["bdf", "radau"])
def test_an_analytic_jacobian_serves_the_stiff_fallback(fallback):
    """The optional ``jac`` hook: the implicit fallback uses it (one start: a dense block;
    several: block-diagonal) and reaches the same solution as with finite differences."""
    def f(X):
        return np.column_stack([-X[:, 0], -1e6 * (X[:, 1] - np.sin(X[:, 0]))])

    calls = []

    def jac(X):
        calls.append(len(X))
        J = np.zeros((len(X), 2, 2))
        J[:, 0, 0] = -1.0
        J[:, 1, 0] = 1e6 * np.cos(X[:, 0])
        J[:, 1, 1] = -1e6
        return J

    starts = np.array([[1.0, 0.0], [0.5, 2.0], [0.2, -1.0]])
    t = np.linspace(0, 2, 51)
    settings = IntegratorSettings(fallback=fallback)
    plain = integrate_field(f, starts, t, settings=settings)
    with_jac = integrate_field(f, starts, t, settings=settings, jac=jac)
    assert calls and set(calls) <= {1, 2, 3}
    for a, b in zip(plain, with_jac):
        assert a.status == b.status == "horizon" and len(b.t) == len(t)
        assert b.info["fallback_windows"] >= 1
        np.testing.assert_allclose(b.x, a.x, rtol=1e-5, atol=1e-6)
    # a non-finite Jacobian row is zeroed, not passed to the solver
    bad = integrate_field(f, starts[:1], t, settings=settings, jac=lambda X: np.full((len(X), 2, 2), np.nan))
    assert bad[0].status in ("horizon", "solver_failed") and np.all(np.isfinite(bad[0].x))
