"""The stepping loop under ``integrate_field`` (``_march``, lfdbench/integrate.py, issue #20):
the evaluation budget counted exactly, the tolerances handed to the solver, the solver's own
failure, and a non-finite velocity seen only by a rejected trial step. Expected values from
``IntegratorSettings``' docstring ("field evaluations one window may take"), from the exact
solutions (x' = -x: x0 e^{-t}; x' = (1, 0): x0 + (t, 0), exact for any Runge-Kutta step;
x' = x^2 from 1: 1 / (1 - t), blowing up at t = 1) and from scipy's documented solver
interface. Fast: each test integrates a few seconds of a 2-D field.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from lfdbench import IntegratorSettings, integrate_field


def _counted(f):
    calls = [0]

    def g(X):
        calls[0] += 1
        return f(X)
    return g, calls


def test_a_window_may_take_exactly_max_evals_evaluations():
    """One window of x' = -x: count the evaluations it takes (less the one that gives the
    returned velocities), n; a budget of n lets it through, n - 1 stalls it."""
    t = np.linspace(0.0, 2.0, 5)
    one = IntegratorSettings(windows=1, fallback="none", max_evals=10 ** 6)
    g, calls = _counted(lambda X: -X)
    (tr,) = integrate_field(g, [[1.0, 0.5]], t, settings=one)
    n = calls[0] - 1
    assert tr.status == "horizon" and 20 < n < 500, n
    (tr,) = integrate_field(lambda X: -X, [[1.0, 0.5]], t,
                            settings=IntegratorSettings(windows=1, fallback="none", max_evals=n))
    assert tr.status == "horizon" and tr.info == {}
    (tr,) = integrate_field(lambda X: -X, [[1.0, 0.5]], t,
                            settings=IntegratorSettings(windows=1, fallback="none", max_evals=n - 1))
    assert tr.status == "solver_failed"
    assert tr.message == (f"integration stalled: more than {n - 1} field evaluations between t=0 "
                          f"and t=2 (stiff or blowing-up field)")


def test_a_budget_spent_before_the_first_step_is_a_stall_with_its_message():
    """scipy's RK45 evaluates f twice before its first step (at the start, and for the
    initial step size): a budget of 1 stalls it there, at the start."""
    (tr,) = integrate_field(lambda X: -X, [[1.0, 0.0]], np.linspace(0.0, 1.0, 3),
                            settings=IntegratorSettings(max_evals=1, fallback="none", windows=1))
    assert tr.status == "solver_failed" and tr.info["t_end"] == 0.0
    assert tr.info["x_end"] == [1.0, 0.0] and len(tr.t) == 1
    assert tr.message == ("integration stalled: more than 1 field evaluations between t=0 and t=1 "
                          "(stiff or blowing-up field)")


def test_atol_reaches_the_solver():
    """x' = -x over 20 s: x(20) = 2e-9, so only an atol far below the state keeps the relative
    error small (rtol 1e-8, atol 1e-16: below 1e-6 everywhere); scipy's default atol (1e-6)
    would let it grow to O(1e-3) by the end."""
    t = np.linspace(0.0, 20.0, 21)
    (tr,) = integrate_field(lambda X: -X, [[1.0, 0.0]], t,
                            settings=IntegratorSettings(rtol=1e-8, atol=1e-16))
    assert tr.status == "horizon"
    np.testing.assert_allclose(tr.x[:, 0], np.exp(-t), rtol=1e-6)


def test_the_solver_s_own_failure_is_solver_failed_with_its_message():
    """x' = x^2 from (1, 0) blows up at t = 1 with no bound: RK45's step size falls below the
    spacing of floats just before, and the start ends there as solver_failed."""
    (tr,) = integrate_field(lambda X: X ** 2, [[1.0, 0.0]], np.array([0.0, 2.0]),
                            settings=IntegratorSettings(max_evals=10 ** 6, fallback="none",
                                                        windows=1))
    assert tr.status == "solver_failed"
    assert tr.message.startswith("solver failed: Required step size is less than spacing")
    assert tr.info["t_end"] == pytest.approx(1.0, abs=1e-3)
    assert tr.info["x_end"][0] > 1e6 and len(tr.t) == 1


def test_a_nan_seen_only_by_a_rejected_trial_step_does_not_end_the_rollout():
    """x' = (1, 0), NaN beyond x1 = 2.5, goal ball of radius 0.05 around (2.2, 0): the
    solution reaches the goal at t = 2.2 before the NaN region. RK45's growing steps try
    stages beyond 2.5 (rejected: the frozen stage spoils the error estimate) and then take
    shorter ones; only the accepted attempt's evaluations decide whether the step met a NaN."""
    def f(X):
        V = np.tile([1.0, 0.0], (len(X), 1))
        V[X[:, 0] > 2.5] = np.nan
        return V

    seen = []

    def g(X):
        seen.append(bool(np.any(X[:, 0] > 2.5)))
        return f(X)

    t = np.round(np.arange(0.0, 3.01, 0.1), 12)
    (tr,) = integrate_field(g, [[0.0, 0.0]], t, goal=np.array([2.2, 0.0]), goal_radius=0.05,
                            settings=IntegratorSettings(windows=1))
    assert any(seen), "premise: some trial stage lies beyond x1 = 2.5"
    assert tr.status == "goal" and tr.t_goal == pytest.approx(2.2, abs=1e-12)


def test_several_stiff_starts_share_the_fallback_without_solver_warnings():
    """Two stiff starts (x' = -3000 (x - (1, 0))) stall RK45 and go on by BDF, batched in the
    later windows: scipy is given only arguments its solvers use (no 'arguments have no
    effect' warning), and both relax onto (1, 0)."""
    def f(X):
        return -3000.0 * (np.asarray(X, float) - np.array([1.0, 0.0]))

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = integrate_field(f, [[3.0, 2.0], [-1.0, 4.0]], np.arange(4.0))
    for tr in out:
        assert tr.status == "horizon" and tr.info["fallback_windows"] == 3
        np.testing.assert_allclose(tr.x[-1], [1.0, 0.0], atol=1e-5)


def test_huge_but_finite_states_leave_no_floating_point_warning():
    """x' = (1e160, 0) from (1e150, 0) with a goal ball: the states reach 1e162, whose squared
    norm overflows (the goal test's distance becomes inf, correctly: outside the ball); the
    rollout runs its horizon, exactly x0 + (1e160 t, 0), with no warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (tr,) = integrate_field(lambda X: np.tile([1e160, 0.0], (len(X), 1)), [[1e150, 0.0]],
                                np.linspace(0.0, 100.0, 11), goal_radius=1.0)
    assert tr.status == "horizon"
    np.testing.assert_allclose(tr.x[:, 0], 1e150 + 1e160 * tr.t, rtol=1e-12)


def test_a_row_retried_alone_still_gets_the_jacobian():
    """An implicit method (BDF) with ``jac`` and a budget of 20 evaluations a window: the
    batch of two starts gives up, each start is retried alone from there (and gives up
    too, solver_failed); the retries also use ``jac`` (calls on one state)."""
    calls = []

    def jac(X):
        calls.append(len(X))
        return np.tile(-np.eye(2), (len(X), 1, 1))

    out = integrate_field(lambda X: -X, [[1.0, 2.0], [-3.0, 0.5]], np.linspace(0.0, 2.0, 3),
                          jac=jac, settings=IntegratorSettings(method="BDF", max_evals=20,
                                                               fallback="none", windows=1))
    assert [tr.status for tr in out] == ["solver_failed"] * 2
    assert "more than 20 field evaluations" in out[0].message
    assert set(calls) == {1, 2}


def test_the_batch_jacobian_is_block_diagonal_and_zero_only_on_a_non_finite_row():
    """``_block_jacobian``'s docstring: one dense block for a single start, a block-diagonal
    matrix for several (the starts do not interact), zeros for a row whose Jacobian is not
    finite, and only for that row."""
    from lfdbench.integrate import _block_jacobian

    blocks = np.array([[[1.0, 2.0], [3.0, 4.0]],
                       [[5.0, np.nan], [7.0, 8.0]],
                       [[-1.0, 0.5], [0.25, -2.0]]])

    def jac(X):  # per-state Jacobians, shape (k, 2, 2); the state is ignored
        assert X.shape == (len(X), 2)
        return blocks[:len(X)]

    single = _block_jacobian(jac, 1, 2)(0.0, np.zeros(2))
    assert isinstance(single, np.ndarray) and np.array_equal(single, blocks[0])
    batch = _block_jacobian(jac, 3, 2)(0.0, np.zeros(6))
    dense = batch.toarray()
    expected = np.zeros((6, 6))
    expected[0:2, 0:2] = blocks[0]
    expected[4:6, 4:6] = blocks[2]  # the middle row (a NaN) gets zeros, the others stay
    assert dense.shape == (6, 6) and np.array_equal(dense, expected)



def test_an_implicit_solver_is_told_the_starts_do_not_interact(monkeypatch):
    """Without an analytic Jacobian, an implicit solver estimates it by finite differences;
    the starts of a batch do not interact (``_block_jacobian``'s docstring), so it is given
    the block-diagonal sparsity (one n_dims x n_dims block a start): its estimate then costs
    n_dims field calls for any number of starts, not n_dims per start."""
    import lfdbench.integrate as integrate_module

    seen = []
    real = integrate_module._SOLVERS["BDF"]

    def recording(*args, **kwargs):
        seen.append(kwargs.get("jac_sparsity"))
        return real(*args, **kwargs)

    monkeypatch.setitem(integrate_module._SOLVERS, "BDF", recording)
    out = integrate_field(lambda X: -X, [[1.0, -2.0], [0.5, 0.5], [-1.0, 3.0]],
                          np.linspace(0.0, 1.0, 11), settings=IntegratorSettings(method="BDF"))
    assert [tr.status for tr in out] == ["horizon"] * 3
    assert seen and seen[0] is not None
    expected = np.kron(np.eye(3), np.ones((2, 2)))
    assert np.array_equal(seen[0].toarray(), expected)
