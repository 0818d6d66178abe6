"""A compiled (numba) Dormand-Prince RK45 window for fields given as compiled functions.

It does, for a field given as a cfunc of :func:`lfdbench.compiled.field_signatures`
(:class:`lfdbench.integrate.CompiledField`: a polynomial's own, :func:`polynomial_field`, or a
method's), what :func:`lfdbench.integrate._run_windows` does with scipy's ``RK45`` over the
windows of a rollout (:func:`march_windows`; :func:`march` is one window, ``_march``):
the same tableau (read from ``scipy.integrate.RK45``), RMS error norm, step-size
controller (``SAFETY``, ``MIN_FACTOR``, ``MAX_FACTOR`` of ``scipy.integrate._ivp.rk``),
initial step selection (``select_initial_step``), quartic dense output, restarts
with the last step size when rows leave the batch, the field-evaluation budget, and
the goal-ball, bound and non-finite rules of ``_State.take_step``. It is an
independent implementation of those algorithms from scipy's documented source; the
results agree with scipy's to rounding (summation order; numpy's BLAS kernels are not
reproducible by a plain loop), not bit for bit (``tests/test_integrator_compiled.py``,
``benchmarks/bench_integration.py``). A start that stalls the kernel (the stiff fallback's
case) makes it give up on that start, which the integrator hands to the fallback
(:mod:`lfdbench._bdf`); :func:`take_step` records the samples and ends of both.

Compiled code is cached on disk (``$NUMBA_CACHE_DIR``, by default
``$LFDBENCH_CACHE/numba``, set before numba is imported), so a process loads it
instead of compiling; :func:`warm_up` does that outside any timed region.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.integrate import RK45
from scipy.integrate._ivp import rk as _rk

from .compiled import cfunc, field_signatures, import_numba, njit
from .compiled import numba_cache_folder as cache_folder  # noqa: F401  (named in run records)

NUMBA_VERSION = import_numba().__version__

# The tableau and controller constants, as scipy's RK45 defines them.
_A = np.ascontiguousarray(RK45.A, dtype=float)
_B = np.ascontiguousarray(RK45.B, dtype=float)
_C = np.ascontiguousarray(RK45.C, dtype=float)
_E = np.ascontiguousarray(RK45.E, dtype=float)
_P = np.ascontiguousarray(RK45.P, dtype=float)
_N_STAGES = int(RK45.n_stages)
_ERROR_EXPONENT = -1 / (RK45.error_estimator_order + 1)
_SAFETY, _MIN_FACTOR, _MAX_FACTOR = float(_rk.SAFETY), float(_rk.MIN_FACTOR), float(_rk.MAX_FACTOR)

#: how a row ended inside the kernel (``codes`` array); 0: it did not
END_GOAL, END_DIVERGED, END_NONFINITE_STATE, END_NONFINITE_VELOCITY = 1, 2, 3, 4
#: why the kernel gave up on the rows still going
GAVE_UP_NONE, GAVE_UP_STALLED, GAVE_UP_TOO_SMALL = 0, 1, 2

_jit = njit()
_inner = njit(cache=False)  # compiled into the cached kernels that call it


@_inner
def _powers(y, at, n, in_scale, degree, powers):
    """``powers[j, p] = (y[at + j] / in_scale) ** p`` for p = 0..degree, by repeated products."""
    for j in range(n):
        xj = y[at + j] / in_scale
        powers[j, 0] = 1.0
        for p in range(1, degree + 1):
            powers[j, p] = powers[j, p - 1] * xj


@_inner
def _polynomial_point(y, at, n, E, C, degree, in_scale, out_scale, powers, out, out_at):
    """The polynomial field at the state ``y[at:at + n]`` into ``out[out_at:out_at + n]``
    (``powers`` (n, degree + 1): scratch, left holding the powers of ``y / in_scale``)."""
    n_terms = E.shape[0]
    _powers(y, at, n, in_scale, degree, powers)
    for a in range(n):
        out[out_at + a] = 0.0
    for t in range(n_terms):
        z = powers[0, E[t, 0]]
        for j in range(1, n):
            z = z * powers[j, E[t, j]]
        for a in range(n):
            out[out_at + a] += C[t, a] * z
    for a in range(n):
        out[out_at + a] = out_scale * out[out_at + a]


@_inner
def _field(y, k, n, field, floats, ints, V, bad):
    """Velocities of the ``k`` rows of the flat state ``y`` into ``V`` by the compiled
    ``field`` (a cfunc of :func:`lfdbench.compiled.field_signatures`); a row whose velocity
    is not finite gets zeros and ``bad[r] = True`` (as ``_march``'s ``rhs`` freezes it)."""
    N = k * n
    field(y[:N].reshape((k, n)), floats, ints, V[:N].reshape((k, n)))
    for r in range(k):
        finite = True
        for a in range(n):
            if not np.isfinite(V[r * n + a]):
                finite = False
        bad[r] = not finite
        if not finite:
            for a in range(n):
                V[r * n + a] = 0.0


@_jit
def _rms(v):
    s = 0.0
    for i in range(v.size):
        s += v[i] * v[i]
    return np.sqrt(s) / v.size ** 0.5


@_jit
def _pymin(a, b):
    """Python's ``min(a, b)`` (the first unless the second is smaller: NaN-aware as scipy's
    code is when it calls the builtin)."""
    return b if b < a else a


@_jit
def _pymax(a, b):
    """Python's ``max(a, b)``."""
    return b if b > a else a


@_jit
def _npmax(a, b):
    """``np.maximum(a, b)`` (NaN propagates)."""
    if np.isnan(a) or np.isnan(b):
        return np.nan
    return a if a >= b else b


@_jit
def _next_up_gap(t):
    return np.abs(np.nextafter(t, np.inf) - t)


@_jit
def samples_in_step(tt, t_old, t_new, b, k, n):
    """The first sample index inside the step ``(t_old, t_new]`` (at most up to ``tt[b]``) and
    room for the dense output there: ``(j0, S)``, ``S`` of shape (k, m, n) for its m samples."""
    j0 = np.searchsorted(tt, t_old, side="right")
    j1 = min(np.searchsorted(tt, t_new, side="right"), b + 1)
    return j0, np.empty((k, j1 - j0, n))


@_jit
def take_step(cur_rows, k, n, hit, t_old, t_new, y, y_new, S, j0, tt, goal, goal_radius, bound,
              xs, n_kept, active, t_end, x_end, codes, code_t):
    """``_State.take_step`` for one accepted step of the batch ``cur_rows[:k]`` (shared by the
    compiled solvers): records the samples, ends the rows that reach the goal ball, leave the
    bound or were ``hit`` (a non-finite velocity in the step), and returns how many ended.

    Parameters
    ----------
    cur_rows : int64 array, shape (>= k,)
        The ``_State`` row of each batch row.
    hit : bool array, shape (>= k,)
    y, y_new : array, shape (>= k * n,)
        The batch's states (row-major, ``n`` a row) at ``t_old`` and ``t_new``.
    S : array, shape (k, m, n)
        The step's dense output at the sample times ``tt[j0:j0 + m]`` (the last one ``y_new``
        itself if it falls on ``t_new``).
    goal_radius : float
        Negative: no goal ball.

    The ends go into the ``_State`` arrays and ``codes`` / ``code_t`` (see :func:`march`).
    """
    m = S.shape[1]
    has_goal = goal_radius >= 0.0
    n_ended = 0
    for r in range(k):
        i = cur_rows[r]
        if hit[r]:
            codes[i] = END_NONFINITE_VELOCITY
            code_t[i, 0], code_t[i, 1] = t_old, t_new
            active[i] = False
            t_end[i] = t_old
            for j in range(n):
                x_end[i, j] = y[r * n + j]
            n_ended += 1
            continue
        n_ok = m
        g = -1
        for q in range(m):
            jj = j0 + q
            finite = True
            sq = 0.0
            for j in range(n):
                if not np.isfinite(S[r, q, j]):
                    finite = False
                sq += S[r, q, j] * S[r, q, j]
            if not (finite and np.sqrt(sq) <= bound):
                n_ok = q
                break
            for j in range(n):
                xs[i, jj, j] = S[r, q, j]
            if has_goal:
                dg = 0.0
                for j in range(n):
                    dj = S[r, q, j] - goal[j]
                    dg += dj * dj
                if np.sqrt(dg) <= goal_radius:
                    g = q + 1
                    break
        if g > 0:
            n_kept[i] = j0 + g
            codes[i] = END_GOAL
            active[i] = False
            n_ended += 1
            continue
        n_kept[i] = j0 + n_ok
        end_finite = True
        sq = 0.0
        for j in range(n):
            v = y_new[r * n + j]
            if not np.isfinite(v):
                end_finite = False
            sq += v * v
        end_ok = end_finite and np.sqrt(sq) <= bound
        if n_ok < m or not end_ok:
            if n_ok:
                t_end[i] = tt[j0 + n_ok - 1]
                for j in range(n):
                    x_end[i, j] = xs[i, j0 + n_ok - 1, j]
            else:
                t_end[i] = t_old
                for j in range(n):
                    x_end[i, j] = y[r * n + j]
            if n_ok < m:
                bad_finite = True
                for j in range(n):
                    if not np.isfinite(S[r, n_ok, j]):
                        bad_finite = False
                code_t[i, 0] = tt[j0 + n_ok]
            else:
                bad_finite = end_finite
                code_t[i, 0] = t_new
            codes[i] = END_DIVERGED if bad_finite else END_NONFINITE_STATE
            active[i] = False
            n_ended += 1
    return n_ended


@_jit
def march(field, floats, ints, tt, b, rows, t0, Y0, budget, rtol, atol,
          goal, goal_radius, bound, xs, n_kept, active, t_end, x_end, codes, code_t,
          A, Bw, Cn, Ew, P, n_stages, error_exponent, safety, min_factor, max_factor):
    """One window of ``_march`` for the batch ``rows`` from ``(t0, Y0)`` to ``tt[b]``.

    Writes the samples and ends into the ``_State`` arrays (``xs``, ``n_kept``,
    ``active``, ``t_end``, ``x_end``) and, for every row that ended, its reason into
    ``codes`` (``END_*``) and ``code_t`` (the times its message names). Returns
    ``(gave_up, n_left, rows_left, t_at, Y_at)``: ``gave_up`` is ``GAVE_UP_*``; when
    not ``GAVE_UP_NONE``, the first ``n_left`` entries of ``rows_left`` are the rows
    still going and ``Y_at[:n_left]`` their last accepted states at ``t_at``.
    """
    n = Y0.shape[1]
    k = rows.size
    t_bound = tt[b]
    cur_rows = rows.copy()
    y = np.empty(k * n)
    for r in range(k):
        for j in range(n):
            y[r * n + j] = Y0[r, j]
    K = np.empty((n_stages + 1, k * n))
    V = np.empty(k * n)
    ys = np.empty(k * n)
    y_new = np.empty(k * n)
    bad = np.zeros(k, np.bool_)
    hit = np.zeros(k, np.bool_)
    Q = np.empty((k * n, 4))
    t_cur = t0
    h_carry = -1.0  # no step size to carry yet (scipy: select_initial_step)
    calls = 0
    while k > 0 and t_cur < t_bound:
        N = k * n
        # -- the solver's construction: f at the start, then the first step size
        calls += 1
        if calls > budget:
            return GAVE_UP_STALLED, k, cur_rows, t_cur, y[:N].reshape(k, n).copy()
        _field(y, k, n, field, floats, ints, V, bad)
        f = V[:N].copy()
        if h_carry > 0.0:
            h_abs = _pymin(h_carry, t_bound - t_cur)
        else:
            interval = abs(t_bound - t_cur)
            scale = atol + np.abs(y[:N]) * rtol
            d0 = _rms(y[:N] / scale)
            d1 = _rms(f / scale)
            if d0 < 1e-5 or d1 < 1e-5:
                h0 = 1e-6
            else:
                h0 = 0.01 * d0 / d1
            h0 = _pymin(h0, interval)
            y1 = y[:N] + h0 * f
            calls += 1
            if calls > budget:
                return GAVE_UP_STALLED, k, cur_rows, t_cur, y[:N].reshape(k, n).copy()
            _field(y1, k, n, field, floats, ints, V, bad)
            d2 = _rms((V[:N] - f) / scale) / h0
            if d1 <= 1e-15 and d2 <= 1e-15:
                h1 = _pymax(1e-6, h0 * 1e-3)
            else:
                h1 = (0.01 / _pymax(d1, d2)) ** (1 / 5)
            h_abs = _pymin(_pymin(100 * h0, h1), interval)
        restart = False
        while not restart:
            # -- one scipy RK45 step (OdeSolver.step -> RungeKutta._step_impl)
            t_old = t_cur
            min_step = 10 * _next_up_gap(t_old)
            if h_abs < min_step:
                h_abs = min_step
            accepted = False
            rejected = False
            h = 0.0
            t_new = t_old
            while not accepted:
                if h_abs < min_step:
                    return GAVE_UP_TOO_SMALL, k, cur_rows, t_old, y[:N].reshape(k, n).copy()
                h = h_abs
                t_new = t_old + h
                if t_new - t_bound > 0:
                    t_new = t_bound
                h = t_new - t_old
                h_abs = abs(h)
                for i in range(N):
                    K[0, i] = f[i]
                for r in range(k):
                    hit[r] = False
                for s in range(1, n_stages):
                    for i in range(N):
                        dy = 0.0
                        for q in range(s):
                            dy += K[q, i] * A[s, q]
                        ys[i] = y[i] + dy * h
                    calls += 1
                    if calls > budget:
                        return GAVE_UP_STALLED, k, cur_rows, t_old, y[:N].reshape(k, n).copy()
                    _field(ys, k, n, field, floats, ints, V, bad)
                    for i in range(N):
                        K[s, i] = V[i]
                    for r in range(k):
                        hit[r] = hit[r] or bad[r]
                for i in range(N):
                    acc = 0.0
                    for q in range(n_stages):
                        acc += K[q, i] * Bw[q]
                    y_new[i] = y[i] + h * acc
                calls += 1
                if calls > budget:
                    return GAVE_UP_STALLED, k, cur_rows, t_old, y[:N].reshape(k, n).copy()
                _field(y_new, k, n, field, floats, ints, V, bad)
                for i in range(N):
                    K[n_stages, i] = V[i]
                for r in range(k):
                    hit[r] = hit[r] or bad[r]
                s2 = 0.0
                for i in range(N):
                    err = 0.0
                    for q in range(n_stages + 1):
                        err += K[q, i] * Ew[q]
                    sc = atol + _npmax(abs(y[i]), abs(y_new[i])) * rtol
                    e = err * h / sc
                    s2 += e * e
                error_norm = np.sqrt(s2) / N ** 0.5
                if error_norm < 1:
                    if error_norm == 0:
                        factor = max_factor
                    else:
                        factor = _pymin(max_factor, safety * error_norm ** error_exponent)
                    if rejected:
                        factor = _pymin(1.0, factor)
                    h_abs *= factor
                    accepted = True
                else:
                    h_abs *= _pymax(min_factor, safety * error_norm ** error_exponent)
                    rejected = True
            # -- the accepted step: samples inside it from the dense output (take_step)
            j0, S = samples_in_step(tt, t_old, t_new, b, k, n)
            m = S.shape[1]
            if m > 0:
                for i in range(N):
                    for c in range(4):
                        acc = 0.0
                        for q in range(n_stages + 1):
                            acc += K[q, i] * P[q, c]
                        Q[i, c] = acc
                for r in range(k):
                    for q in range(m):
                        jj = j0 + q
                        if q == m - 1 and tt[jj] == t_new:
                            for j in range(n):
                                S[r, q, j] = y_new[r * n + j]
                        else:
                            x = (tt[jj] - t_old) / h
                            for j in range(n):
                                ii = r * n + j
                                p2 = x * x
                                p3 = p2 * x
                                S[r, q, j] = h * (Q[ii, 0] * x + Q[ii, 1] * p2 + Q[ii, 2] * p3
                                                  + Q[ii, 3] * (p3 * x)) + y[ii]
            n_ended = take_step(cur_rows, k, n, hit, t_old, t_new, y, y_new, S, j0, tt, goal,
                                goal_radius, bound, xs, n_kept, active, t_end, x_end, codes,
                                code_t)
            t_cur = t_new
            if t_cur >= t_bound:
                return GAVE_UP_NONE, 0, cur_rows, t_cur, y[:0].reshape(0, n).copy()
            # the step is taken: y, f move on (for the rows still going)
            if n_ended:
                kk = 0
                for r in range(k):
                    if active[cur_rows[r]]:
                        cur_rows[kk] = cur_rows[r]
                        for j in range(n):
                            y[kk * n + j] = y_new[r * n + j]
                        kk += 1
                k = kk
                cur_rows = cur_rows[:k].copy()
                if np.isfinite(h_abs) and h_abs > 0:
                    h_carry = h_abs
                else:
                    h_carry = -1.0
                restart = True
            else:
                for i in range(N):
                    y[i] = y_new[i]
                    f[i] = K[n_stages, i]
    return GAVE_UP_NONE, 0, cur_rows, t_cur, y[:0].reshape(0, n).copy()


@_jit
def march_windows(field, floats, ints, tt, edges, w0, stiff, budget, rtol, atol,
                  goal, goal_radius, bound, xs, n_kept, active, t_end, x_end, codes, code_t,
                  A, Bw, Cn, Ew, P, n_stages, error_exponent, safety, min_factor, max_factor):
    """:func:`march` over the windows ``w0, w0 + 1, ...`` of ``integrate_field`` (window ``w``
    from sample ``edges[w]`` to ``edges[w + 1]``), each for the rows active then and not
    ``stiff``, until one window's batch gives up (one call per rollout instead of one per
    window: a call costs tens of microseconds).

    Returns ``(w, gave_up, n_left, rows_left, t_at, Y_at)``: ``w`` is the window whose batch
    gave up (then the rest as :func:`march` returns it), or the number of windows.
    """
    n_win = edges.size - 1
    n_starts = active.size
    n = xs.shape[2]
    for w in range(w0, n_win):
        if not active.any():
            break
        a, b = edges[w], edges[w + 1]
        rows = np.flatnonzero(active & ~stiff).astype(np.int64)
        Y0 = np.empty((rows.size, n))
        for r in range(rows.size):
            for j in range(n):
                Y0[r, j] = xs[rows[r], a, j]
        gave_up, n_left, rows_left, t_at, Y_at = march(
            field, floats, ints, tt, b, rows, tt[a], Y0, budget, rtol, atol,
            goal, goal_radius, bound, xs, n_kept, active, t_end, x_end, codes, code_t,
            A, Bw, Cn, Ew, P, n_stages, error_exponent, safety, min_factor, max_factor)
        if gave_up != GAVE_UP_NONE:
            return w, gave_up, n_left, rows_left, t_at, Y_at
    return n_win, GAVE_UP_NONE, 0, np.zeros(0, np.int64), 0.0, np.zeros((0, n))


def pack_polynomial(E, C, in_scale, out_scale) -> tuple[np.ndarray, np.ndarray]:
    """A polynomial's numbers as the ``floats`` and ``ints`` of :func:`polynomial_field`:
    ``[in_scale, out_scale, C...]`` and ``[degree, n_terms, E...]`` (row-major)."""
    E = np.asarray(E, np.int64)
    floats = np.concatenate([[float(in_scale), float(out_scale)], np.asarray(C, float).ravel()])
    ints = np.concatenate([[int(E.sum(axis=1).max()), E.shape[0]], E.ravel()]).astype(np.int64)
    return floats, ints


_FIELD_SIGNATURE, _JACOBIAN_SIGNATURE = field_signatures()


@_inner
def _unpacked_polynomial(floats, ints, n):
    """:func:`pack_polynomial`'s numbers back: ``(degree, E (n_terms, n), C (n_terms, n))``."""
    n_terms = ints[1]
    return (ints[0], ints[2:2 + n_terms * n].reshape((n_terms, n)),
            floats[2:2 + n_terms * n].reshape((n_terms, n)))


@cfunc(_FIELD_SIGNATURE)
def _polynomial_cfield(X, floats, ints, out):
    k, n = X.shape
    degree, E, C = _unpacked_polynomial(floats, ints, n)
    powers = np.empty((n, degree + 1))
    for r in range(k):
        _polynomial_point(X[r], 0, n, E, C, degree, floats[0], floats[1], powers, out[r], 0)


@cfunc(_JACOBIAN_SIGNATURE)
def _polynomial_cjacobian(X, floats, ints, out):
    # d/du_j of prod_i u_i^E[t, i] is E[t, j] u_j^(E[t, j] - 1) prod_(i != j) u_i^E[t, i]
    k, n = X.shape
    degree, E, C = _unpacked_polynomial(floats, ints, n)
    in_scale, out_scale = floats[0], floats[1]
    powers = np.empty((n, degree + 1))
    for r in range(k):
        _powers(X[r], 0, n, in_scale, degree, powers)
        for a in range(n):
            for j in range(n):
                out[r, a, j] = 0.0
        for t in range(E.shape[0]):
            for j in range(n):
                e = E[t, j]
                if e == 0:
                    continue
                z = e * powers[j, e - 1]
                for i in range(n):
                    if i != j:
                        z = z * powers[i, E[t, i]]
                for a in range(n):
                    out[r, a, j] += C[t, a] * z
        for a in range(n):
            for j in range(n):
                out[r, a, j] *= out_scale / in_scale


@_jit
def evaluate_compiled(field, jacobian, floats, ints, X):
    """A compiled field and its Jacobian at the states ``X`` (k, n): ``(V, J)``, shapes
    (k, n) and (k, n, n) (:meth:`lfdbench.integrate.CompiledField.evaluate`)."""
    k, n = X.shape
    V = np.empty((k, n))
    J = np.empty((k, n, n))
    field(X, floats, ints, V)
    jacobian(X, floats, ints, J)
    return V, J


def polynomial_field():
    """The compiled polynomial field of :func:`pack_polynomial`'s numbers (a cfunc of
    :func:`lfdbench.compiled.field_signatures`)."""
    return _polynomial_cfield


def polynomial_jacobian():
    """Its Jacobian, likewise."""
    return _polynomial_cjacobian


_WARM: dict = {}


def warm_up() -> float:
    """Load (or compile, on a cold cache) the kernels by running them once on a tiny field;
    returns the seconds it took (0 once done in this process)."""
    if _WARM:
        return 0.0
    start = time.perf_counter()
    floats, ints = pack_polynomial(np.array([[0, 0], [1, 0], [0, 1]]),
                                   np.array([[0.0, 0.0], [-1.0, 0.0], [0.0, -1.0]]), 1.0, 1.0)
    tt = np.linspace(0.0, 1.0, 5)
    xs = np.full((1, 5, 2), np.nan)
    xs[0, 0] = 1.0
    run_windows(_polynomial_cfield, floats, ints, tt, np.array([0, 2, 4]), 0,
                np.zeros(1, np.bool_), 100, 1e-6,
                1e-6, np.zeros(2), 0.1, np.inf, xs, np.ones(1, np.int64), np.ones(1, np.bool_),
                np.zeros(1), np.zeros((1, 2)), np.zeros(1, np.int64), np.zeros((1, 2)))
    _WARM["seconds"] = time.perf_counter() - start
    return _WARM["seconds"]


def warm_up_seconds() -> float | None:
    """What the first :func:`warm_up` of this process took (``None``: not yet run)."""
    return _WARM.get("seconds")


def run_march(field, floats, ints, tt, b, rows, t0, Y0, budget, rtol, atol, goal,
              goal_radius, bound, xs, n_kept, active, t_end, x_end, codes, code_t):
    """:func:`march` with scipy's RK45 tableau and controller constants."""
    return march(field, floats, ints, tt, b, rows, t0, Y0, budget, rtol, atol, goal,
                 goal_radius, bound, xs, n_kept, active, t_end, x_end, codes, code_t, _A, _B, _C,
                 _E, _P, _N_STAGES, _ERROR_EXPONENT, _SAFETY, _MIN_FACTOR, _MAX_FACTOR)


def run_windows(field, floats, ints, tt, edges, w0, stiff, budget, rtol, atol, goal,
                goal_radius, bound, xs, n_kept, active, t_end, x_end, codes, code_t):
    """:func:`march_windows` with scipy's RK45 tableau and controller constants."""
    return march_windows(field, floats, ints, tt, edges, w0, stiff, budget, rtol,
                         atol, goal, goal_radius, bound, xs, n_kept, active, t_end, x_end, codes,
                         code_t, _A, _B, _C, _E, _P, _N_STAGES, _ERROR_EXPONENT, _SAFETY,
                         _MIN_FACTOR, _MAX_FACTOR)
