"""How one accepted solver step is recorded (``_State.take_step``, lfdbench/integrate.py,
issue #20), seen through ``integrate_field``: the bound and the goal ball are closed
(``|x| <= bound`` is inside, a distance equal to ``goal_radius`` is in the ball: the
docstrings' "exceeds" and "within"), and a start whose state overflows in a step ends alone,
the other starts of the batch keeping that step. Fast: each test integrates a few seconds of
a 2-D field.
"""

from __future__ import annotations

import numpy as np

from lfdbench import integrate_field


def test_a_state_held_exactly_on_the_bound_stays_inside():
    """x' = 0 from (3, 4), bound 5: |x| = 5 exactly at every sample (no rounding: the state
    never changes), which does not exceed the bound."""
    t = np.linspace(0.0, 1.0, 11)
    (tr,) = integrate_field(lambda X: np.zeros_like(X), [[3.0, 4.0]], t, bound=5.0)
    assert tr.status == "horizon" and len(tr.t) == 11
    assert tr.x.tolist() == [[3.0, 4.0]] * 11


def test_a_sample_exactly_at_the_goal_radius_is_in_the_ball():
    """x' = -x from (1, 0): take the distances d_k of the samples to the origin from a run
    without a ball (they decrease); with the radius set to d_5 exactly, the rollout stops at
    sample 5 (the first within the radius), not at sample 6."""
    t = np.linspace(0.0, 1.0, 11)
    (free,) = integrate_field(lambda X: -X, [[1.0, 0.0]], t)
    d = np.linalg.norm(free.x, axis=1)
    assert np.all(np.diff(d) < 0)
    (tr,) = integrate_field(lambda X: -X, [[1.0, 0.0]], t, goal_radius=float(d[5]))
    assert tr.status == "goal" and len(tr.t) == 6 and tr.t_goal == t[5]
    np.testing.assert_array_equal(tr.x, free.x[:6])


def test_a_start_whose_state_overflows_ends_alone():
    """Two starts in one batch: (0, 1) moves at x' = (1e308, 0) and overflows to inf within
    the first 0.1 s (the step's samples are not finite); (1, -1) decays as x' = -x and keeps
    every sample of that step and the rest: (1, -1) e^{-t}."""
    def f(X):
        return np.where(X[:, 1:] > 0, np.array([1e308, 0.0]), -X)

    t = np.linspace(0.0, 10.0, 101)
    with np.errstate(all="ignore"):  # scipy's own step overflows on the first start
        bad, good = integrate_field(f, [[0.0, 1.0], [1.0, -1.0]], t)
    assert bad.status == "nonfinite" and bad.message.startswith("state not finite by t=")
    # it ends at the last state it reached, finite, on its exact path (1e308 t, 1)
    assert len(bad.t) == 1 and 0.0 < bad.info["t_end"] < 0.1
    np.testing.assert_allclose(bad.info["x_end"], [1e308 * bad.info["t_end"], 1.0], rtol=1e-9)
    assert good.status == "horizon" and len(good.t) == 101
    np.testing.assert_allclose(good.x, np.array([1.0, -1.0]) * np.exp(-t)[:, None],
                               rtol=1e-5, atol=1e-6)


def test_a_step_that_leaves_the_bound_then_overflows_is_diverged():
    """x' = (1e308, 0) from the origin, bound 1e306: within one step the state passes the
    bound at finite values before it overflows; the first sample that is out is finite, so
    the start left the bound (diverged), kept the start only."""
    t = np.linspace(0.0, 10.0, 101)
    with np.errstate(all="ignore"):
        (tr,) = integrate_field(lambda X: np.tile([1e308, 0.0], (len(X), 1)), [[0.0, 0.0]], t,
                                bound=1e306)
    assert tr.status == "diverged" and tr.message.startswith("|x| exceeded the bound 1e+306 by t=")
    assert len(tr.t) == 1
