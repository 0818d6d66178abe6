"""Oracle tests of protocol 1.1's stopping rule for the harness integrator.

A rollout that leaves the bound, meets a non-finite velocity, or on which the
integrator gives up keeps every sample it reached (at the protocol's sampling)
and ends at the last state it reached inside the bound; no window is dropped.
Expected values come from closed-form solutions where there is one, otherwise
from a tight reference solve (DOP853 at rtol = atol = 1e-10; Radau for stiff
fields).
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lfdbench import IntegratorSettings, integrate_field

TOL_MM = 0.1  # the protocol's agreement bound on kept samples


def reference(f, x0, t, bound, method="DOP853"):
    """Tight solve of x' = f(x) read at ``t``, stopped where |x| first exceeds ``bound``.

    Returns the samples up to the exit and the exit time (inf if it never leaves).
    """
    def rhs(_t, y):
        return f(y[None])[0]

    def leaves(_t, y):
        return np.linalg.norm(y) - bound
    leaves.terminal = True
    sol = solve_ivp(rhs, (t[0], t[-1]), x0, method=method, t_eval=t, events=leaves,
                    rtol=1e-10, atol=1e-10)
    assert sol.status >= 0, sol.message
    t_exit = sol.t_events[0][0] if len(sol.t_events[0]) else np.inf
    return sol.y.T, t_exit


def assert_stops_like(tr, t, t_exit, ref_x=None, exact=None):
    """Kept samples agree within TOL_MM; the stop is within one sample of ``t_exit``."""
    dt = t[1] - t[0]
    assert tr.failed and len(tr.t) >= 1
    np.testing.assert_array_equal(tr.t, t[:len(tr.t)])  # at the protocol's sampling
    assert t_exit - dt <= tr.t[-1] <= t_exit, (tr.t[-1], t_exit)
    assert tr.info["t_end"] <= t_exit + 1e-12 and tr.info["samples_kept"] == len(tr.t)
    if ref_x is not None:
        n = min(len(tr.x), len(ref_x))
        assert n >= len(tr.x) - 1
        assert np.max(np.linalg.norm(tr.x[:n] - ref_x[:n], axis=1)) < TOL_MM
    if exact is not None:
        assert np.max(np.linalg.norm(tr.x - exact(tr.t), axis=1)) < TOL_MM


def square(X):
    """x1' = x1^2 (x2' = 0): from x0 > 0, x1(t) = x0 / (1 - x0 t), blow-up at t = 1/x0."""
    return np.column_stack([X[:, 0] ** 2, np.zeros(len(X))])


def test_x_squared_stops_where_the_exact_solution_leaves_the_bound():
    x0, bound = 1.0, 1e3
    t = np.linspace(0, 2, 201)
    # exact: x(t) = x0 / (1 - x0 t) reaches |x| = B at t = (1 - x0 / B) / x0 = 0.999
    t_exit = (1 - x0 / bound) / x0
    (tr,) = integrate_field(square, np.array([[x0, 0.0]]), t, bound=bound)
    assert tr.status == "diverged" and "bound" in tr.message
    exact = lambda tt: np.column_stack([x0 / (1 - x0 * tt), np.zeros_like(tt)])  # noqa: E731
    ref_x, ref_exit = reference(square, np.array([x0, 0.0]), t, bound)
    assert ref_exit == pytest.approx(t_exit, abs=1e-8)
    assert_stops_like(tr, t, t_exit, ref_x=ref_x, exact=exact)
    assert len(tr.t) == 100  # t = 0 .. 0.99 (x = 100 mm); t = 1.0 is past the blow-up


def test_x_plus_x_cubed_blows_up_at_the_known_time():
    # radial field x' = x + |x|^2 x: r = |x| obeys r' = r + r^3, so
    # r(t)^2 = r0^2 e^{2t} / (1 + r0^2 - r0^2 e^{2t}) (separable), blow-up at
    # t* = 1/2 ln(1 + 1/r0^2); |x| = B at t_B = 1/2 ln(B^2 (1 + r0^2) / (r0^2 (1 + B^2)))
    def f(X):
        return X + np.sum(X ** 2, axis=1, keepdims=True) * X

    start = np.array([0.3, 0.4])  # r0 = 0.5: t* = 1/2 ln 5 = 0.8047
    r0, bound = 0.5, 500.0
    t_exit = 0.5 * np.log(bound ** 2 * (1 + r0 ** 2) / (r0 ** 2 * (1 + bound ** 2)))
    t = np.linspace(0, 1.5, 1501)

    def exact(tt):
        e = np.exp(2 * tt)
        r = np.sqrt(r0 ** 2 * e / (1 + r0 ** 2 - r0 ** 2 * e))
        return (r / r0)[:, None] * start

    (tr,) = integrate_field(f, start[None], t, bound=bound)
    assert tr.status == "diverged"
    ref_x, ref_exit = reference(f, start, t, bound)
    assert ref_exit == pytest.approx(t_exit, abs=1e-8)
    assert_stops_like(tr, t, t_exit, ref_x=ref_x, exact=exact)


def test_a_start_diverging_mid_window_keeps_the_samples_before_it():
    # 30 windows over 301 samples: window edges every 10 samples (0.1 s). x' = x^2 from
    # x0 = 1/1.555 blows up at t = 1.555, inside the window 1.5..1.6; the old integrator
    # dropped that whole window (and kept nothing past t = 1.5).
    t = np.linspace(0, 3, 301)
    bound = 1e3
    x0 = np.array([[1 / 1.555, 0.0], [-2.0, 0.0]])  # the second decays: x = x0 / (1 - x0 t)
    out = integrate_field(square, x0, t, bound=bound, settings=IntegratorSettings(windows=30))
    t_exit = (1 - x0[0, 0] / bound) / x0[0, 0]
    assert 1.5 < t_exit < 1.6
    exact = lambda tt, a: np.column_stack([a / (1 - a * tt), np.zeros_like(tt)])  # noqa: E731
    assert_stops_like(out[0], t, t_exit, exact=lambda tt: exact(tt, x0[0, 0]))
    assert len(out[0].t) > 151  # samples inside the failing window are kept
    # the other start in the batch is not disturbed
    assert out[1].status == "horizon" and len(out[1].t) == len(t)
    np.testing.assert_allclose(out[1].x, exact(t, x0[1, 0]), atol=1e-5)


def test_a_non_finite_velocity_ends_the_rollout_at_the_last_state_reached():
    # x' = -x is undefined (NaN) inside |x| < 0.5; from 2 it gets there at t = ln 4
    def f(X):
        V = -X.copy()
        V[np.linalg.norm(X, axis=1) < 0.5] = np.nan
        return V

    t = np.linspace(0, 3, 301)
    (tr,) = integrate_field(f, np.array([[2.0, 0.0]]), t)
    assert tr.status == "nonfinite"
    exact = lambda tt: np.column_stack([2 * np.exp(-tt), np.zeros_like(tt)])  # noqa: E731
    assert_stops_like(tr, t, np.log(4.0), exact=exact)


# -- stiff fields --------------------------------------------------------------------------------
K = 1e4  # rate of the fast mode


def stiff_linear(X):
    """x1' = -x1 (slow), x2' = -K (x2 - x1) (fast relaxation onto x1)."""
    return np.column_stack([-X[:, 0], -K * (X[:, 1] - X[:, 0])])


def test_a_stiff_linear_field_matches_the_exact_solution_through_the_fallback():
    # exact: x1 = a e^{-t}, x2 = c a e^{-t} + (b - c a) e^{-K t}, c = K / (K - 1)
    a, b = 100.0, -50.0
    t = np.linspace(0, 10, 1001)
    (tr,) = integrate_field(stiff_linear, np.array([[a, b]]), t, bound=1e5)
    assert tr.status == "horizon" and len(tr.t) == len(t)
    assert tr.info["fallback_windows"] >= 1  # RK45 stalls on the fast mode
    c = K / (K - 1)
    exact = np.column_stack([a * np.exp(-t), c * a * np.exp(-t) + (b - c * a) * np.exp(-K * t)])
    assert np.max(np.linalg.norm(tr.x - exact, axis=1)) < TOL_MM
    ref_x, _ = reference(stiff_linear, np.array([a, b]), t, np.inf, method="Radau")
    assert np.max(np.linalg.norm(tr.x - ref_x, axis=1)) < TOL_MM


def stiff_blowup(X):
    """x1' = x1 + x1^3 (blows up), x2' = -K (x2 - x1) (stiff, follows x1)."""
    return np.column_stack([X[:, 0] + X[:, 0] ** 3, -K * (X[:, 1] - X[:, 0])])


def test_a_stiff_diverging_field_stops_like_the_radau_reference():
    start, bound = np.array([0.5, 3.0]), 500.0
    t = np.linspace(0, 1.5, 1501)
    # 3 windows of 0.5 s: the explicit solver needs ~9,000 evaluations for one, so it stalls
    settings = IntegratorSettings(windows=3)
    (tr,) = integrate_field(stiff_blowup, start[None], t, bound=bound, settings=settings)
    assert tr.status == "diverged" and tr.info.get("fallback_windows", 0) >= 1
    ref_x, t_exit = reference(stiff_blowup, start, t, bound, method="Radau")
    # x1 alone blows up at 1/2 ln(1 + 1/x0^2) = 1/2 ln 5 (see above); |x| leaves the bound first
    assert 0.75 < t_exit < 0.5 * np.log(5.0)
    assert_stops_like(tr, t, t_exit, ref_x=ref_x)


def test_a_solver_that_gives_up_keeps_what_it_integrated_and_says_so():
    # without the fallback, RK45 stalls on the fast mode; what it integrated before is kept
    a, b = 100.0, -50.0
    t = np.linspace(0, 10, 1001)
    settings = IntegratorSettings(fallback="none", max_evals=2000)
    (tr,) = integrate_field(stiff_linear, np.array([[a, b]]), t, bound=1e5, settings=settings)
    assert tr.status == "solver_failed" and "more than 2000 field evaluations" in tr.message
    assert len(tr.t) > 1 and tr.t[-1] <= tr.info["t_end"] < tr.t[-1] + (t[1] - t[0])
    ref_x, _ = reference(stiff_linear, np.array([a, b]), t, np.inf, method="Radau")
    assert np.max(np.linalg.norm(tr.x - ref_x[:len(tr.x)], axis=1)) < TOL_MM
    np.testing.assert_allclose(tr.info["x_end"][0], a * np.exp(-tr.info["t_end"]), rtol=1e-5)
