"""``finalize_trajectory``: the integrator's stopping rules for a path a method sampled itself
(a time-indexed method such as DMP). Each expected value is read off the rules in its
docstring and in ``integrate_field``'s (PROTOCOL.md, protocol 1.1): the path stops at the
first sample inside the goal ball (kept, ``t_goal`` counted from ``t[0]``); at the first sample
that is not finite or outside the bound it ends, keeping the samples before it (at least the
start); otherwise it runs the whole horizon with the given status and message."""

import numpy as np

from lfdbench.integrate import finalize_trajectory

T = [10, 11, 12, 13, 14, 15]  # integer times starting at 10: t_goal is t[k] - t[0]


def _line(*xs):
    """Samples (x, 0) as integer lists, and a velocity of -1 along x1 at each."""
    return [[x, 0] for x in xs], [[-1, 0] for _ in xs]


def test_a_whole_horizon_keeps_every_sample_as_floats_with_the_default_status():
    x, v = _line(5, 4, 3, 2, 1, 1)
    tr = finalize_trajectory(T, x, v)
    assert tr.status == "horizon" and tr.t_goal is None and tr.message == ""
    assert tr.t.dtype == tr.x.dtype == tr.xdot.dtype == np.float64
    assert tr.t.tolist() == [10.0, 11.0, 12.0, 13.0, 14.0, 15.0]
    assert tr.x.tolist() == [[5.0, 0.0], [4.0, 0.0], [3.0, 0.0], [2.0, 0.0], [1.0, 0.0], [1.0, 0.0]]
    assert tr.xdot.tolist() == [[-1.0, 0.0]] * 6
    # a goal ball never entered and a bound never left change nothing; status and message pass
    tr = finalize_trajectory(T, x, v, goal_radius=0.5, bound=5.0, status="solver_failed",
                             message="kept")
    assert (tr.status, tr.t_goal, tr.message, len(tr.t)) == ("solver_failed", None, "kept", 6)


def test_the_goal_ball_stops_the_path_at_its_first_sample_inside():
    """|x_k - 0| = 5, 4, 3, 2, 1, 1 against a radius of 2: first inside at k = 3 (<= counts),
    kept with the samples before it; t_goal = t[3] - t[0] = 3."""
    x, v = _line(5, 4, 3, 2, 1, 1)
    tr = finalize_trajectory(T, x, v, goal_radius=2.0, message="m")
    assert (tr.status, tr.t_goal, tr.message) == ("goal", 3.0, "m")
    assert tr.t.tolist() == [10.0, 11.0, 12.0, 13.0]
    assert tr.x[:, 0].tolist() == [5.0, 4.0, 3.0, 2.0] and tr.xdot.shape == (4, 2)


def test_the_goal_ball_is_centred_on_the_given_goal():
    """Goal (4, 0), radius 0.5: |x_k - g| = 1, 0, 1, ... so the path stops at k = 1, t_goal 1;
    about the origin it would not stop before k = 4 (|x_4| = 1 > 0.5, never)."""
    x, v = _line(5, 4, 3, 2, 1, 1)
    tr = finalize_trajectory(T, x, v, goal=[4, 0], goal_radius=0.5)
    assert (tr.status, tr.t_goal, len(tr.t)) == ("goal", 1.0, 2)
    assert finalize_trajectory(T, x, v, goal_radius=0.5).status == "horizon"


def test_leaving_the_bound_ends_the_path_before_the_first_sample_outside():
    """|x_k| = 1, 2, 3, 4, ... against a bound of 3: 3 <= 3 is inside, 4 is the first outside
    (k = 3), so the samples 0..2 are kept, with the bound and t[3] in the message."""
    x, v = _line(1, 2, 3, 4, 5, 6)
    tr = finalize_trajectory(T, x, v, bound=3.0)
    assert (tr.status, tr.t_goal) == ("diverged", None)
    assert tr.message == "|x| exceeded the bound 3 at t=13"
    assert tr.t.tolist() == [10.0, 11.0, 12.0] and tr.x[:, 0].tolist() == [1.0, 2.0, 3.0]
    assert tr.xdot.shape == (3, 2)
    # a start already outside keeps the start alone
    tr = finalize_trajectory(T, *_line(9, 2, 1, 1, 1, 1), bound=3.0)
    assert (tr.status, len(tr.t)) == ("diverged", 1)


def test_a_non_finite_velocity_ends_the_path_even_with_a_bound():
    """The velocity is NaN at k = 2 (positions finite, inside the bound): the samples 0..1 are
    kept, status nonfinite; a given message replaces the default one."""
    x, v = _line(3, 2, 1, 1, 1, 1)
    v[2] = [float("nan"), 0.0]
    for bound in (None, 10.0):
        tr = finalize_trajectory(T, x, v, bound=bound)
        assert (tr.status, tr.t_goal) == ("nonfinite", None)
        assert tr.message == "velocity or state not finite at t=12"
        assert tr.t.tolist() == [10.0, 11.0] and tr.x.shape == tr.xdot.shape == (2, 2)
    tr = finalize_trajectory(T, x, v, message="given")
    assert (tr.status, tr.message) == ("nonfinite", "given")
    # the same for a position that is not finite (k = 4), the velocities all finite
    x, v = _line(3, 2, 1, 1, 1, 1)
    x[4] = [float("inf"), 0.0]
    tr = finalize_trajectory(T, x, v)
    assert (tr.status, tr.message, len(tr.t)) == ("nonfinite", "velocity or state not finite at t=14", 4)
