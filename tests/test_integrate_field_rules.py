"""``integrate_field``'s own rules (lfdbench/integrate.py, issue #20): its input checks, the
types and times of what it returns, the ``info`` of a stopped rollout, the fallback's note
and the windows. Each expected value is read off the docstrings of ``integrate_field`` and
``IntegratorSettings`` (README, "Integrator"), on fields whose solution is known exactly:
x' = (1, 0) from the origin is x(t) = (t, 0) (exact for any Runge-Kutta step), x' = -(x - g)
is g + (x0 - g) e^{-t}. Fast: each test integrates a few seconds of a 2-D field.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from lfdbench import IntegratorSettings, Polynomial, integrate_field

T0 = 10.0  # output times start at 10: every time in a Trajectory counts from t[0]


def _drift(X):
    """x' = (1, 0): x(t) = x0 + (t, 0)."""
    return np.tile([1.0, 0.0], (len(X), 1))


def _stiff(X):
    """x' = -3000 (x - (1, 0)): a 1 s window takes RK45 ~6400 evaluations (more than the
    default 2000: tests/test_integrator_rules.py measures it), BDF a few dozen."""
    return -3000.0 * (np.asarray(X, float) - np.array([1.0, 0.0]))


# -- input checks ------------------------------------------------------------------------------
@pytest.mark.parametrize("t", [[0.0], [[0.0, 1.0], [2.0, 3.0]], [0.0, 1.0, 1.0], [0.0, 2.0, 1.0]],
                         ids=["one sample", "2-D", "repeated time", "decreasing"])
def test_rollout_times_must_be_strictly_increasing_and_at_least_two(t):
    with pytest.raises(ValueError) as err:
        integrate_field(lambda X: -X, [[1.0, 0.0]], t)
    assert str(err.value) == ("rollout times must be a strictly increasing array of at least 2 "
                              "samples")


def test_a_polynomial_of_another_type_is_a_type_error_naming_that_type():
    with pytest.raises(TypeError) as err:
        integrate_field(lambda X: -X, [[1.0, 0.0]], [0.0, 1.0], polynomial={"coef": [1.0]})
    assert str(err.value) == "polynomial must be an lfdbench.integrate.Polynomial, got dict"


# -- what a rollout returns ----------------------------------------------------------------
def test_integer_times_starts_and_velocities_come_back_as_floats():
    """x' = 0 given as integers: the start held for the whole horizon, everything float."""
    (tr,) = integrate_field(lambda X: np.zeros(np.shape(X), dtype=int), [[2, 3]],
                            np.arange(4))
    assert tr.status == "horizon" and tr.message == "" and tr.info == {}
    assert tr.t.dtype == tr.x.dtype == tr.xdot.dtype == np.float64
    assert tr.t.tolist() == [0.0, 1.0, 2.0, 3.0]
    assert tr.x.tolist() == [[2.0, 3.0]] * 4 and tr.xdot.tolist() == [[0.0, 0.0]] * 4


@pytest.mark.parametrize("engine_poly", [False, True], ids=["scipy", "compiled"])
def test_a_goal_away_from_the_origin_is_reached_at_its_time_counted_from_t0(engine_poly):
    """x' = -(x - g), g = (3, 4), from g + (2, 0): |x - g| = 2 e^{-(t - t0)} <= 1 first at the
    sample t - t0 = 0.70 (ln 2 = 0.693); the velocities are f at the samples."""
    g = np.array([3.0, 4.0])

    def f(X):
        return -(np.asarray(X, float) - g)

    # the same field as a polynomial: -x + g (terms x1, x2 and the constant)
    poly = Polynomial(np.array([[1, 0], [0, 1], [0, 0]]),
                      np.array([[-1.0, 0.0], [0.0, -1.0], [3.0, 4.0]])) if engine_poly else None
    t = T0 + np.linspace(0.0, 2.0, 201)
    (tr,) = integrate_field(f, [g + [2.0, 0.0]], t, goal=g, goal_radius=1.0, polynomial=poly)
    assert tr.engine == ("compiled" if engine_poly else "scipy")
    assert tr.status == "goal" and tr.t_goal == pytest.approx(0.70, abs=1e-9)
    assert tr.message == "" and tr.info == {}
    assert len(tr.t) == 71 and tr.t[-1] == t[70]
    np.testing.assert_allclose(tr.x[:, 0], 3.0 + 2.0 * np.exp(-(tr.t - T0)), rtol=1e-6)
    np.testing.assert_allclose(tr.x[:, 1], 4.0, rtol=1e-9)
    np.testing.assert_allclose(tr.xdot, f(tr.x), rtol=1e-12, atol=1e-12)


def test_a_diverged_rollout_records_where_it_last_was_inside_the_bound():
    """x(t) = (t - t0, 0) leaves |x| <= 5.5 at t - t0 = 5.5: the last state inside is the
    sample at 5 (one window, so one long step reaches past the bound)."""
    t = T0 + np.arange(21.0)
    (tr,) = integrate_field(_drift, np.zeros((1, 2)), t, bound=5.5,
                            settings=IntegratorSettings(windows=1))
    assert tr.status == "diverged" and tr.failed
    # the message names the first output time beyond the bound (t - t0 = 6), as a time of t
    assert tr.message == "|x| exceeded the bound 5.5 by t=16"
    assert set(tr.info) == {"t_end", "x_end", "samples_kept"}
    assert tr.info["t_end"] == pytest.approx(5.0, abs=1e-9)
    assert tr.info["x_end"] == pytest.approx([5.0, 0.0], abs=1e-9)
    assert all(type(v) is float for v in tr.info["x_end"])
    assert tr.info["samples_kept"] == 6 == len(tr.t)


def test_a_nonfinite_rollout_records_its_last_state():
    """x' = (1, 0) while x1 <= 2.5, NaN beyond: the rollout ends at a state reached before the
    NaN, x_end = (t_end, 0), at or after its last kept sample and before x1 = 2.5."""
    def f(X):
        V = _drift(X)
        V[X[:, 0] > 2.5] = np.nan
        return V

    t = T0 + np.arange(6.0)
    (tr,) = integrate_field(f, np.zeros((1, 2)), t)
    assert tr.status == "nonfinite" and set(tr.info) == {"t_end", "x_end", "samples_kept"}
    n = tr.info["samples_kept"]
    assert n == len(tr.t) >= 1
    assert tr.t[-1] - T0 <= tr.info["t_end"] <= 2.5
    assert tr.info["x_end"] == pytest.approx([tr.info["t_end"], 0.0], abs=1e-9)


def test_a_stalled_rollout_without_fallback_records_its_last_state():
    """fallback "none": the stiff start stops as solver_failed in the first 1 s window, at
    RK45's last accepted state (x - (1, 0) = (2, 2) e^{-3000 (t - t0)})."""
    t = T0 + np.arange(4.0)
    (tr,) = integrate_field(_stiff, [[3.0, 2.0]], t, settings=IntegratorSettings(fallback="none"))
    assert tr.status == "solver_failed" and set(tr.info) == {"t_end", "x_end", "samples_kept"}
    assert 0.0 < tr.info["t_end"] < 1.0 and tr.info["samples_kept"] == 1 == len(tr.t)
    # by then relaxed onto (1, 0) to within RK45's stability-limited wobble
    assert tr.info["x_end"] == pytest.approx([1.0, 0.0], abs=1e-4)


@pytest.mark.parametrize("fallback, name", [("bdf", "BDF"), ("radau", "Radau")])
def test_the_fallback_note_names_the_solver_and_the_time_from_t0(fallback, name):
    t = T0 + np.arange(4.0)
    (tr,) = integrate_field(_stiff, [[3.0, 2.0]], t,
                            settings=IntegratorSettings(fallback=fallback))
    assert tr.status == "horizon" and set(tr.info) == {"fallback_windows", "fallback_from_t"}
    s = tr.info["fallback_from_t"]
    assert 0.0 < s < 1.0  # RK45 stalled inside the first window
    # it stays with the fallback for the rest of the horizon: all three windows
    assert tr.info["fallback_windows"] == 3
    assert tr.message == (f"RK45 stalled at t={s:.4g}; integrated from there by {name} "
                          f"(implicit, tolerances x0.001; 3 window(s))")
    np.testing.assert_allclose(tr.x[-1], [1.0, 0.0], atol=1e-5)


def test_a_failed_fallback_keeps_its_reason_before_the_note():
    """A stalled start whose fallback also gives up (budget 1) is solver_failed; its message
    gives that reason, then the note."""
    t = T0 + np.arange(3.0)
    (tr,) = integrate_field(_stiff, [[3.0, 2.0]], t,
                            settings=IntegratorSettings(fallback_max_evals=1))
    assert tr.status == "solver_failed" and len(tr.t) == 1
    # it ends where the fallback gave up: at once, at RK45's last state (relaxed onto (1, 0))
    assert 0.0 < tr.info["t_end"] < 1.0
    assert tr.info["x_end"] == pytest.approx([1.0, 0.0], abs=1e-4)
    reason, note = tr.message.split("; ", 1)
    assert "(BDF, after the adaptive RK45 stalled)" in reason
    assert note.startswith("RK45 stalled at t=") and "by BDF" in note


def test_the_fallback_runs_at_the_tolerances_times_the_factor():
    """A stiff layer: x1' = -x1, x2' = -1e6 (x2 - sin x1) stalls RK45 at once; BDF at
    rtol = atol = 1e-6 x 1e-3 follows x1 = e^{-t} to 2e-7 relative (measured 2026-12-20; at
    the factor 1, i.e. 1e-6, it is 1.7e-5: BDF's error control is loose, hence the factor)
    and keeps x2 on the slow manifold sin(x1) (lag ~ x1 cos(x1) / 1e6 < 1e-6)."""
    def f(X):
        return np.column_stack([-X[:, 0], -1e6 * (X[:, 1] - np.sin(X[:, 0]))])

    t = np.linspace(0.0, 2.0, 21)
    (tr,) = integrate_field(f, [[1.0, 0.0]], t)
    assert tr.status == "horizon" and tr.info["fallback_windows"] == 20
    np.testing.assert_allclose(tr.x[:, 0], np.exp(-t), rtol=2e-6)
    np.testing.assert_allclose(tr.x[1:, 1], np.sin(tr.x[1:, 0]), atol=2e-6)


# -- the windows -------------------------------------------------------------------------------
def test_the_windows_split_the_output_samples_evenly():
    """windows=2 over the 5 samples t = 0..4: windows [0, 2] and [2, 4]; the stiff start
    stalls in the first, and the message names it."""
    (tr,) = integrate_field(_stiff, [[3.0, 2.0]], np.arange(5.0),
                            settings=IntegratorSettings(windows=2, fallback="none"))
    assert tr.status == "solver_failed"
    assert "more than 2000 field evaluations between t=0 and t=2 " in tr.message


def test_the_jacobian_hook_reaches_the_fallback():
    calls = []

    def jac(X):
        calls.append(len(X))
        return np.tile(-3000.0 * np.eye(2), (len(X), 1, 1))

    (tr,) = integrate_field(_stiff, [[3.0, 2.0]], np.arange(3.0), jac=jac)
    assert tr.info["fallback_windows"] == 2 and calls and set(calls) == {1}
    np.testing.assert_allclose(tr.x[-1], [1.0, 0.0], atol=1e-5)


@pytest.mark.parametrize("method", ["BDF", "Radau"])
def test_the_jacobian_hook_reaches_an_implicit_main_solver(method):
    """An implicit solver chosen as the method itself (no stall, no fallback) uses ``jac``:
    x' = -x, J = -I, solved to x0 e^{-t}."""
    calls = []

    def jac(X):
        calls.append(len(X))
        return np.tile(-np.eye(2), (len(X), 1, 1))

    t = np.linspace(0.0, 2.0, 5)
    out = integrate_field(lambda X: -X, [[1.0, 2.0], [-3.0, 0.5]], t, jac=jac,
                          settings=IntegratorSettings(method=method))
    assert calls and set(calls) <= {1, 2}
    for tr, x0 in zip(out, [[1.0, 2.0], [-3.0, 0.5]]):
        assert tr.status == "horizon" and tr.info == {}
        np.testing.assert_allclose(tr.x, np.exp(-t)[:, None] * x0, rtol=1e-4)


def test_a_field_s_floating_point_warnings_are_silenced():
    """x' = -x + 0 * exp(-1 / |x|): divides by zero on the x2 = 0 axis (a warning, but a
    finite velocity) at every sample, also those the rollout returns."""
    def f(X):
        return -X + 0.0 * np.exp(-1.0 / np.abs(X))

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (tr,) = integrate_field(f, [[1.0, 0.0]], np.linspace(0.0, 1.0, 11))
    assert tr.status == "horizon" and np.all(np.isfinite(tr.xdot))
    np.testing.assert_allclose(tr.x[-1], [np.exp(-1.0), 0.0], rtol=1e-5)


def test_a_jacobian_that_is_not_finite_is_zeroed_without_warnings():
    """A ``jac`` computing 0/0 (NaN, with numpy's invalid-value warning) for the stiff start
    given to the fallback: its rows are zeroed (docstring of ``_block_jacobian``), no warning
    escapes, and the rollout keeps only finite samples."""
    def jac(X):
        return np.zeros((len(X), 2, 2)) / np.zeros((len(X), 2, 2))

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (tr,) = integrate_field(_stiff, [[3.0, 2.0]], np.arange(3.0), jac=jac)
    assert tr.status in ("horizon", "solver_failed") and np.all(np.isfinite(tr.x))
    assert tr.info["fallback_windows"] >= 1
