"""Integrator stop rules (lfdbench/integrate.py, issue #20): what ends a rollout, and when
the explicit solver's evaluation budget (``max_evals = 2000`` per window) hands a start to BDF.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from lfdbench import IntegratorSettings, integrate_field
from lfdbench.integrate import finalize_trajectory

REPO = Path(__file__).resolve().parents[1]
CENTRE = np.array([1.0, 0.0])


# -- a goal is never counted on or after a diverged sample -------------------------------------
def test_finalize_a_goal_after_a_diverged_sample_is_not_a_goal():
    t = np.arange(5.0)
    # |x|: 5, 20 (beyond the bound 10), then 0.5 (inside the 1.0 goal ball)
    x = np.array([[5.0, 0.0], [20.0, 0.0], [0.5, 0.0], [0.2, 0.0], [0.1, 0.0]])
    tr = finalize_trajectory(t, x, np.zeros_like(x), goal_radius=1.0, bound=10.0)
    assert tr.status == "diverged" and tr.t_goal is None
    assert len(tr.t) == 1 and tr.x[-1].tolist() == [5.0, 0.0]  # kept: the samples before


def test_finalize_a_goal_on_the_diverged_sample_is_not_a_goal():
    t = np.arange(3.0)
    goal = np.array([12.0, 0.0])  # the ball around (12, 0) holds the sample beyond the bound
    x = np.array([[5.0, 0.0], [11.5, 0.0], [12.0, 0.0]])
    tr = finalize_trajectory(t, x, np.zeros_like(x), goal=goal, goal_radius=1.0, bound=10.0)
    assert tr.status == "diverged" and tr.t_goal is None and len(tr.t) == 1


def test_finalize_nonfinite_then_goal_is_not_a_goal():
    t = np.arange(4.0)
    x = np.array([[5.0, 0.0], [np.nan, 0.0], [0.1, 0.0], [0.0, 0.0]])
    tr = finalize_trajectory(t, x, np.zeros_like(x), goal_radius=1.0)
    assert tr.status == "nonfinite" and tr.t_goal is None and len(tr.t) == 1


def test_integrator_start_beyond_the_bound_inside_the_ball_is_diverged():
    # |x0| = 2 > bound 1, and x0 lies inside the goal ball of radius 3 around the origin
    out = integrate_field(lambda X: -X, np.array([[2.0, 0.0], [0.5, 0.0]]),
                          np.linspace(0, 1, 11), goal_radius=3.0, bound=1.0)
    assert out[0].status == "diverged" and out[0].t_goal is None and len(out[0].t) == 1
    # the other start is inside both: a goal at once, t_goal = 0
    assert out[1].status == "goal" and out[1].t_goal == 0.0


def test_integrator_frozen_beyond_the_bound_inside_the_ball_is_diverged():
    """x' = (1, 0) from the origin leaves |x| <= 1 at t = 1 and is frozen just beyond; the goal
    ball around (1.4, 0) of radius 0.5 holds that frozen state but no sample before it."""
    def f(X):
        return np.tile([1.0, 0.0], (len(X), 1))

    t = np.array([0.0, 0.5, 1.5, 2.0])
    out = integrate_field(f, np.zeros((1, 2)), t, goal=np.array([1.4, 0.0]), goal_radius=0.5,
                          bound=1.0)[0]
    assert out.status == "diverged" and out.t_goal is None
    assert len(out.t) == 2  # t = 0 and 0.5: inside the bound, outside the ball


# -- the explicit solver's budget: 2000 evaluations per window ---------------------------------
def test_a_goal_ball_beyond_the_bound_is_never_reached():
    """x' = (1, 0) from the origin: x(t) = (t, 0) (exact for any Runge-Kutta step, so RK45
    takes long steps). It leaves the bound |x| <= 5 at t = 5 and would enter the ball of
    radius 1 around (10, 0) at t = 9, within the same accepted step (one window, so nothing
    cuts the step): it must stop diverged at the last sample inside the bound, never count
    the goal."""
    t = np.arange(21.0)
    (tr,) = integrate_field(lambda X: np.tile([1.0, 0.0], (len(X), 1)), np.zeros((1, 2)), t,
                            goal=np.array([10.0, 0.0]), goal_radius=1.0, bound=5.0,
                            settings=IntegratorSettings(windows=1))
    assert tr.status == "diverged" and tr.t_goal is None and not tr.reached_goal
    assert tr.t[-1] == 5.0 and np.allclose(tr.x[-1], [5.0, 0.0])
    assert np.all(np.linalg.norm(tr.x, axis=1) <= 5.0)


def _stiff(lam):
    """x' = -lam (x - c): stiff relaxation to c = (1, 0); RK45 is stability-limited, so its
    evaluations per window grow like lam * window length, while BDF needs a few dozen."""
    def f(X):
        return -lam * (np.asarray(X, float) - CENTRE)
    return f


def _evaluations_in_one_window(f):
    """Field evaluations of one 1 s window with an unlimited budget (default tolerances)."""
    calls = [0]

    def counted(X):
        calls[0] += 1
        return f(X)

    out = integrate_field(counted, np.array([[3.0, 2.0]]), np.array([0.0, 1.0]),
                          settings=IntegratorSettings(max_evals=10 ** 7, windows=1))
    assert out[0].status == "horizon" and not out[0].info
    return calls[0]


def test_default_budget_is_2000():
    assert IntegratorSettings().max_evals == 2000
    assert IntegratorSettings().fallback == "bdf"
    cfg = yaml.safe_load((REPO / "conf" / "config.yaml").read_text())
    assert cfg["integrator"]["max_evals"] == 2000


def test_a_window_needing_about_6000_evaluations_goes_to_bdf():
    """Fails if the budget were 10x larger (20000): no fallback would happen."""
    f = _stiff(3000.0)
    n = _evaluations_in_one_window(f)
    assert 2500 <= n <= 15000, f"premise: the window takes {n} evaluations"
    t = np.arange(4.0)  # three 1 s windows under the default settings (30 windows at most)
    tr = integrate_field(f, np.array([[3.0, 2.0]]), t)[0]
    assert tr.info.get("fallback_windows", 0) >= 1, tr.message
    # protocol 1.1: BDF takes over at RK45's last accepted state, inside the first window
    assert 0.0 <= tr.info["fallback_from_t"] < 1.0 and "by BDF" in tr.message
    # BDF solves it: the state relaxes onto c (exactly x - c = (x0 - c) e^{-lam t})
    assert tr.status == "horizon"
    np.testing.assert_allclose(tr.x[-1], CENTRE, atol=1e-5)


def test_a_window_needing_about_700_evaluations_stays_explicit():
    """Fails if the budget were 10x smaller (200): the start would be handed to BDF."""
    f = _stiff(300.0)
    n = _evaluations_in_one_window(f)
    assert 400 <= n <= 1500, f"premise: the window takes {n} evaluations"
    t = np.arange(4.0)
    tr = integrate_field(f, np.array([[3.0, 2.0]]), t)[0]
    assert tr.status == "horizon" and tr.info == {} and "BDF" not in tr.message
    np.testing.assert_allclose(tr.x[-1], CENTRE, atol=1e-5)


def test_the_budget_is_per_window_not_per_rollout():
    """30 windows of ~700 evaluations (21000 in all) never stall the default budget."""
    f = _stiff(300.0)
    tr = integrate_field(f, np.array([[3.0, 2.0]]), np.arange(31.0))[0]
    assert tr.status == "horizon" and tr.info == {}


def test_with_fallback_none_the_stalled_start_is_solver_failed_at_2000():
    tr = integrate_field(_stiff(3000.0), np.array([[3.0, 2.0]]), np.arange(4.0),
                         settings=IntegratorSettings(fallback="none"))[0]
    assert tr.status == "solver_failed" and "more than 2000 field evaluations" in tr.message
