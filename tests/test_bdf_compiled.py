"""The compiled BDF (lfdbench._bdf.march) against integrate._march(..., "BDF", jac=...).

Every case runs the same window twice into fresh ``_State``s: once by scipy's BDF stepped by
``_march`` (numpy field and Jacobian), once by the compiled kernel (the same field and
Jacobian as cfuncs), and compares what they recorded: statuses, messages, samples kept,
samples (to ``RTOL`` relative; the LU and summation orders differ, so not bit for bit), ends,
the give-up point, and the number of field and Jacobian calls (counted by the cfuncs in
``ints`` and by wrappers around the numpy functions: equal counts mean the same steps,
Newton iterations, rejections and restarts).
"""

import numpy as np
import pytest

from lfdbench import _bdf, _rk45  # numba through lfdbench.compiled: its disk cache folder
from lfdbench.compiled import cfunc, field_signatures
from lfdbench.integrate import _KernelEnds, _march, _new_state

FIELD, JAC = field_signatures()
#: relative agreement of the samples on these well-posed problems (found: <= 3e-14, Van der
#: Pol 2e-10)
RTOL = 1e-9
#: the times of steps (where a row ended, where the solver gave up) come from the step-size
#: controller, whose error estimates are differences of the difference array: rounding moves
#: them more than the samples (found: up to 8e-9)
END_RTOL = 1e-7


# -- the fields: cfuncs (ints[0] counts the field's calls, ints[1] the Jacobian's) and numpy

@cfunc(FIELD)
def linear_c(X, floats, ints, out):
    """x' = A x, A = floats (n, n) row-major."""
    ints[0] += 1
    n = X.shape[1]
    for r in range(X.shape[0]):
        for a in range(n):
            acc = 0.0
            for c in range(n):
                acc += floats[a * n + c] * X[r, c]
            out[r, a] = acc


@cfunc(JAC)
def linear_jac_c(X, floats, ints, out):
    ints[1] += 1
    n = X.shape[1]
    for r in range(X.shape[0]):
        for a in range(n):
            for c in range(n):
                out[r, a, c] = floats[a * n + c]


@cfunc(FIELD)
def vdp_c(X, floats, ints, out):
    """Van der Pol, mu = floats[0]."""
    ints[0] += 1
    mu = floats[0]
    for r in range(X.shape[0]):
        x, v = X[r, 0], X[r, 1]
        out[r, 0] = v
        out[r, 1] = mu * (1 - x * x) * v - x


@cfunc(JAC)
def vdp_jac_c(X, floats, ints, out):
    ints[1] += 1
    mu = floats[0]
    for r in range(X.shape[0]):
        x, v = X[r, 0], X[r, 1]
        out[r, 0, 0] = 0.0
        out[r, 0, 1] = 1.0
        out[r, 1, 0] = -2 * mu * x * v - 1
        out[r, 1, 1] = mu * (1 - x * x)


@cfunc(FIELD)
def square_c(X, floats, ints, out):
    """x' = x ** 2 componentwise: blows up at t = 1 / x0."""
    ints[0] += 1
    for r in range(X.shape[0]):
        for j in range(X.shape[1]):
            out[r, j] = X[r, j] * X[r, j]


@cfunc(JAC)
def square_jac_c(X, floats, ints, out):
    ints[1] += 1
    for r in range(X.shape[0]):
        for a in range(X.shape[1]):
            for c in range(X.shape[1]):
                out[r, a, c] = 2 * X[r, a] if a == c else 0.0


@cfunc(FIELD)
def wall_c(X, floats, ints, out):
    """x' = (1, -x1), NaN for x0 > floats[0]."""
    ints[0] += 1
    for r in range(X.shape[0]):
        if X[r, 0] > floats[0]:
            out[r, 0] = np.nan
            out[r, 1] = np.nan
        else:
            out[r, 0] = 1.0
            out[r, 1] = -X[r, 1]


@cfunc(JAC)
def wall_jac_c(X, floats, ints, out):
    ints[1] += 1
    for r in range(X.shape[0]):
        nan = X[r, 0] > floats[0]
        out[r, 0, 0] = np.nan if nan else 0.0
        out[r, 0, 1] = 0.0
        out[r, 1, 0] = 0.0
        out[r, 1, 1] = -1.0


@cfunc(FIELD)
def ring_c(X, floats, ints, out):
    """x' = x (|x|^2 - 1) + w J x: inside the unit circle to the origin, outside away."""
    ints[0] += 1
    w = floats[0]
    for r in range(X.shape[0]):
        x, y = X[r, 0], X[r, 1]
        s = x * x + y * y - 1
        out[r, 0] = x * s - w * y
        out[r, 1] = y * s + w * x


@cfunc(JAC)
def ring_jac_c(X, floats, ints, out):
    ints[1] += 1
    w = floats[0]
    for r in range(X.shape[0]):
        x, y = X[r, 0], X[r, 1]
        s = x * x + y * y - 1
        out[r, 0, 0] = s + 2 * x * x
        out[r, 0, 1] = 2 * x * y - w
        out[r, 1, 0] = 2 * x * y + w
        out[r, 1, 1] = s + 2 * y * y


def linear_np(A):
    return (lambda X: X @ A.T), (lambda X: np.broadcast_to(A, (len(X),) + A.shape).copy())


def vdp_np(mu):
    def f(X):
        x, v = X[:, 0], X[:, 1]
        return np.stack([v, mu * (1 - x * x) * v - x], axis=1)

    def jac(X):
        x, v = X[:, 0], X[:, 1]
        J = np.zeros((len(X), 2, 2))
        J[:, 0, 1] = 1.0
        J[:, 1, 0] = -2 * mu * x * v - 1
        J[:, 1, 1] = mu * (1 - x * x)
        return J
    return f, jac


def square_np():
    return (lambda X: X * X), (lambda X: np.stack([np.diag(2 * x) for x in X]))


def wall_np(x_wall):
    def f(X):
        V = np.stack([np.ones(len(X)), -X[:, 1]], axis=1)
        V[X[:, 0] > x_wall] = np.nan
        return V

    def jac(X):
        J = np.zeros((len(X), 2, 2))
        J[:, 1, 1] = -1.0
        J[X[:, 0] > x_wall, 0, 0] = np.nan
        return J
    return f, jac


def ring_np(w):
    def f(X):
        x, y = X[:, 0], X[:, 1]
        s = x * x + y * y - 1
        return np.stack([x * s - w * y, y * s + w * x], axis=1)

    def jac(X):
        x, y = X[:, 0], X[:, 1]
        s = x * x + y * y - 1
        return np.stack([np.stack([s + 2 * x * x, 2 * x * y - w], 1),
                         np.stack([2 * x * y + w, s + 2 * y * y], 1)], 1)
    return f, jac


def counted(fn):
    def wrapped(X):
        wrapped.calls += 1
        return fn(X)
    wrapped.calls = 0
    return wrapped


def compiled_status(st, codes, code_t):
    """What ``integrate`` makes of the kernel's codes (its ``_KernelEnds``)."""
    ends = _KernelEnds(len(codes))
    ends.codes[:], ends.times[:] = codes, code_t
    ends.apply(st)


def run_both(fc, jc, f_np, jac_np, floats, x0, t, b=None, budget=10000, rtol=1e-6, atol=1e-6,
             goal=None, goal_radius=None, bound=np.inf):
    """One window ``t[0]..t[b]`` by ``_march`` (BDF) and by ``_bdf.run``; returns both states,
    both results and the call counts."""
    x0 = np.asarray(x0, float)
    n = x0.shape[1]
    goal = np.zeros(n) if goal is None else np.asarray(goal, float)
    b = len(t) - 1 if b is None else b
    f_py, jac_py = counted(f_np), counted(jac_np)
    st_py = _new_state(t, x0, goal, goal_radius, bound)
    rows = np.flatnonzero(st_py.active)
    res_py = _march(f_py, st_py, rows, t[0], st_py.xs[rows, 0], b, "BDF", budget, rtol, atol,
                    jac_py)
    st_c = _new_state(t, x0, goal, goal_radius, bound)
    codes = np.zeros(len(x0), np.int64)
    code_t = np.zeros((len(x0), 2))
    ints = np.zeros(2, np.int64)
    res_c = _bdf.run(fc, jc, np.asarray(floats, float), ints, np.array(t, float), b,
                     rows.astype(np.int64), float(t[0]), st_c.xs[rows, 0].copy(), budget, rtol,
                     atol, goal, -1.0 if goal_radius is None else float(goal_radius),
                     float(bound), st_c.xs, st_c.n_kept, st_c.active, st_c.t_end, st_c.x_end,
                     codes, code_t)
    compiled_status(st_c, codes, code_t)
    return st_py, res_py, st_c, res_c, (f_py.calls, jac_py.calls), tuple(ints)


def rel_diff(a, b, scale):
    """max |a - b| / (|b| + scale) over the entries (0 for none)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / (np.abs(b) + (scale or 1e-300)), initial=0.0))


def assert_same(st_py, res_py, st_c, res_c, calls_py, calls_c, rtol=RTOL, scale=1.0,
                end_rtol=END_RTOL, y_at_rtol=END_RTOL):
    """Same ends and statuses, samples to ``rtol`` (relative to ``|x| + scale``), the step
    times a row ended at (``t_end``, and ``x_end`` there) to ``end_rtol``, the same give-up
    (the give-up state to ``y_at_rtol``) and the same numbers of field and Jacobian calls."""
    assert list(st_c.status) == list(st_py.status)
    assert st_c.messages == st_py.messages
    np.testing.assert_array_equal(st_c.active, st_py.active)
    np.testing.assert_array_equal(st_c.n_kept, st_py.n_kept)
    for i in range(len(st_py.active)):
        keep = st_py.n_kept[i]
        assert rel_diff(st_c.xs[i, :keep], st_py.xs[i, :keep], scale) <= rtol
        assert np.isnan(st_c.xs[i, keep:]).all()
    assert rel_diff(st_c.t_end, st_py.t_end, 0.0) <= end_rtol
    assert rel_diff(st_c.x_end, st_py.x_end, scale) <= end_rtol
    gave_up, n_left, rows_left, t_at, Y_at = res_c
    if res_py is None:
        assert gave_up == _rk45.GAVE_UP_NONE
    else:
        rows, t_py, Y_py, msg = res_py
        want = (_rk45.GAVE_UP_TOO_SMALL if msg.startswith("solver failed: Required step size")
                else _rk45.GAVE_UP_STALLED)
        assert msg.startswith(("integration stalled", "solver failed: Required step size"))
        assert gave_up == want
        np.testing.assert_array_equal(rows_left[:n_left], rows)
        assert rel_diff(t_at, t_py, 0.0) <= end_rtol
        assert rel_diff(Y_at, Y_py, scale) <= y_at_rtol
    assert calls_c == calls_py


def test_stiff_linear_batch():
    A = np.array([[-1000.0, 1.0], [0.0, -1.0]])
    f, jac = linear_np(A)
    t = np.linspace(0, 5, 41)
    out = run_both(linear_c, linear_jac_c, f, jac, A.ravel(),
                   [[1.0, 1.0], [-2.0, 0.5], [0.3, -3.0]], t, rtol=1e-9, atol=1e-9)
    assert out[1] is None and out[0].active.all()
    assert_same(*out, scale=3.0)


def test_stiff_linear_single_start_and_window_end():
    A = np.array([[-500.0, 20.0, 0.0], [0.0, -2.0, 1.0], [0.0, -1.0, -0.1]])
    f, jac = linear_np(A)
    t = np.linspace(0, 4, 33)
    # a window ending before the last sample (b): clipping at t[b]
    out = run_both(linear_c, linear_jac_c, f, jac, A.ravel(), [[1.0, -1.0, 2.0]], t, b=20,
                   rtol=1e-8, atol=1e-8)
    assert out[1] is None and out[0].n_kept[0] == 21
    assert_same(*out, scale=2.0)


def test_van_der_pol_stiff():
    mu = 1000.0
    f, jac = vdp_np(mu)
    t = np.linspace(0, 3000, 31)
    out = run_both(vdp_c, vdp_jac_c, f, jac, [mu], [[2.0, 0.0]], t, rtol=1e-6, atol=1e-6)
    assert out[1] is None and out[4][0] > 1000  # a real stiff solve (many Newton calls)
    assert_same(*out, scale=2.0)


def test_van_der_pol_batch_stalls_at_the_same_call():
    mu = 1000.0
    f, jac = vdp_np(mu)
    t = np.linspace(0, 3000, 31)
    out = run_both(vdp_c, vdp_jac_c, f, jac, [mu], [[2.0, 0.0], [-1.5, 0.5], [0.5, 1.0]], t,
                   budget=700, rtol=1e-6, atol=1e-6)
    assert out[1] is not None and out[1][3].startswith("integration stalled")
    assert out[4][0] == 700  # the call past the budget is never made
    assert_same(*out, scale=2.0)


def test_blow_up_leaves_the_bound():
    f, jac = square_np()
    t = np.linspace(0, 2, 21)
    out = run_both(square_c, square_jac_c, f, jac, [], [[1.0, 0.2], [0.3, -0.3], [-1.0, 0.1]],
                   t, bound=100.0, rtol=1e-9, atol=1e-9)
    st = out[0]
    assert list(st.status) == ["diverged", "horizon", "horizon"]  # x0 = 1 blows up at t = 1
    assert_same(*out, scale=100.0)


def test_blow_up_without_bound_gives_up():
    f, jac = square_np()
    t = np.linspace(0, 2, 21)
    out = run_both(square_c, square_jac_c, f, jac, [], [[1.0, 0.2]], t, budget=3000,
                   rtol=1e-9, atol=1e-9)
    assert out[1] is not None and out[1][1] < 1.0
    # the same give-up call; the state there, ~1 / (1 - t) = 2e5, moves by that factor times
    # the give-up time's rounding (found: 3e-10 in t, 5e-5 in y)
    assert_same(*out, y_at_rtol=1e-3)


def test_blow_up_step_size_underflow():
    f, jac = square_np()
    t = np.linspace(0, 2, 21)
    out = run_both(square_c, square_jac_c, f, jac, [], [[1.0, 0.2]], t, budget=200000,
                   rtol=1e-3, atol=1e-3)
    assert out[1][3] == "solver failed: Required step size is less than spacing between numbers."
    assert out[3][0] == _bdf.GAVE_UP_TOO_SMALL
    # the same failing step after the same calls; the state there (~1e14, 1e-14 before the
    # blow-up) is rounding amplified (found: 1 %); at tighter tolerances the paths part
    # before the end (found: 1782 calls against scipy's 1896 at 1e-6)
    assert_same(*out, scale=1.0, y_at_rtol=0.1)


def test_nonfinite_velocity_region_freezes_rows():
    f, jac = wall_np(2.0)
    t = np.linspace(0, 5, 26)
    out = run_both(wall_c, wall_jac_c, f, jac, [2.0],
                   [[0.0, 1.0], [1.0, -1.0], [-10.0, 0.5], [1.95, 0.0]], t, rtol=1e-9, atol=1e-9)
    st = out[0]
    assert list(st.status) == ["nonfinite", "nonfinite", "horizon", "nonfinite"]
    assert all(m.startswith("velocity not finite") for m in st.messages[:2])
    assert_same(*out, scale=10.0)


def test_batch_goal_and_bound_restarts():
    w = 3.0
    f, jac = ring_np(w)
    t = np.linspace(0, 6, 61)
    # the second start begins in the goal ball: not in the batch (rows are not 0..k-1)
    x0 = [[0.5, 0.0], [0.05, 0.0], [0.0, 0.9], [1.05, 0.0], [0.0, -1.2], [0.95, 0.2],
          [-0.3, -0.3], [0.7, 0.72], [-0.99, 0.05]]
    out = run_both(ring_c, ring_jac_c, f, jac, [w], x0, t, goal_radius=0.1, bound=5.0,
                   rtol=1e-9, atol=1e-9)
    st = out[0]
    assert {"goal", "diverged"} <= set(st.status)
    # rows end at different times: the batch restarts several times mid-window
    ends = sorted(set(st.n_kept[st.status != "horizon"]))
    assert len(ends) >= 3
    assert_same(*out, rtol=1e-7, scale=1.0)


def test_march_loads_from_the_disk_cache_in_another_process():
    """One compiled march serves every field (the cfuncs are arguments): a second process
    loads it from the disk cache instead of compiling it."""
    import os
    import subprocess
    import sys

    assert _bdf.warm_up() >= 0.0  # compiled (or loaded) and saved by this process
    env = {**os.environ, "NUMBA_DEBUG_CACHE": "1"}
    out = subprocess.run([sys.executable, "-c", "from lfdbench import _bdf; _bdf.warm_up()"],
                         env=env, capture_output=True, text=True, check=True).stdout
    march = [line for line in out.splitlines() if "_bdf.march-" in line]
    assert any(line.startswith("[cache] data loaded") for line in march), out
    assert not any("saved" in line for line in march), out
