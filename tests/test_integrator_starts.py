"""What ``integrate_field`` does with a start that ends before any step (``_State.check_start``,
``_new_state``, lfdbench/integrate.py, issue #20): a start that is not finite, is beyond the
bound or lies in the goal ball ends at ``t[0]`` with one sample, the other starts of the
batch unaffected. Expected values from ``integrate_field``'s docstring (``info`` times count
from ``t[0]``; the bound is ``|x| <= bound``, the ball "within" the radius).
"""

from __future__ import annotations

import numpy as np
import pytest

from lfdbench import integrate_field

T = np.linspace(10.0, 11.0, 11)  # output times start at 10


def _decay(X):
    return -X


def test_a_start_that_is_not_finite_ends_at_t0_as_nonfinite():
    bad, good = integrate_field(_decay, [[np.nan, 1.0], [1.0, 0.0]], T)
    assert bad.status == "nonfinite" and bad.message == "state not finite at t=10"
    assert len(bad.t) == 1 and bad.t[0] == 10.0
    assert bad.info["t_end"] == 0.0 and bad.info["samples_kept"] == 1
    assert np.isnan(bad.info["x_end"][0]) and bad.info["x_end"][1] == 1.0
    assert good.status == "horizon" and len(good.t) == 11
    np.testing.assert_allclose(good.x[-1], [np.exp(-1.0), 0.0], rtol=1e-5)


def test_a_start_beyond_the_bound_ends_at_t0_as_diverged():
    bad, good = integrate_field(_decay, [[6.0, 8.0], [3.0, 4.0]], T, bound=5.0)
    assert bad.status == "diverged" and bad.message == "|x| exceeded the bound 5 at t=10"
    assert len(bad.t) == 1 and bad.x.tolist() == [[6.0, 8.0]]
    assert bad.info == {"t_end": 0.0, "x_end": [6.0, 8.0], "samples_kept": 1}
    # |(3, 4)| = 5 exactly does not exceed the bound: it goes on (and decays)
    assert good.status == "horizon" and len(good.t) == 11


def test_a_start_in_a_goal_ball_away_from_the_origin_is_a_goal_at_once():
    g = np.array([3.0, 4.0])
    inside, outside = integrate_field(_decay, [[3.5, 4.0], [-3.5, -4.0]], T, goal=g,
                                      goal_radius=1.0)
    assert inside.status == "goal" and inside.t_goal == 0.0 and len(inside.t) == 1
    assert inside.info == {} and inside.x.tolist() == [[3.5, 4.0]]
    # (-3.5, -4) is 10.0 from g (it is near -g): not in the ball; it decays toward the origin
    assert outside.status == "horizon" and len(outside.t) == 11
    # exactly on the sphere (|(0.5, 0)| = 0.5, no rounding) is within the radius
    (on,) = integrate_field(_decay, [[3.5, 4.0]], T, goal=g, goal_radius=0.5)
    assert on.status == "goal" and on.t_goal == 0.0 and len(on.t) == 1


@pytest.mark.parametrize("engine_poly", [False, True], ids=["scipy", "compiled"])
def test_the_start_is_the_first_sample_and_the_first_end_state(engine_poly):
    """With a polynomial field the compiled path keeps the same first sample."""
    from lfdbench import Polynomial

    poly = Polynomial(np.array([[1, 0], [0, 1]]), -np.eye(2)) if engine_poly else None
    (tr,) = integrate_field(_decay, [[2.0, -1.0]], T, bound=1e3, polynomial=poly)
    assert tr.x[0].tolist() == [2.0, -1.0] and tr.status == "horizon"
