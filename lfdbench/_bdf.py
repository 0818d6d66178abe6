"""A compiled (numba) BDF window for fields given as compiled functions.

It does what :func:`lfdbench.integrate._march` does with scipy's implicit ``BDF`` and a
Jacobian (the stiff fallback's solve), for a field and Jacobian given as numba cfuncs of
:func:`lfdbench.compiled.field_signatures` (one compiled kernel for every field): the
solver's construction (the field at the start, ``select_initial_step`` of order 1, or the
step size carried over a restart; the Jacobian there), the NDF coefficients (read from
scipy's ``BDF``), the difference array ``D`` and its rescaling (``change_D``), the
simplified Newton iteration and its convergence-rate test, the Jacobian refresh and LU
refactorisation when Newton fails, step rejection, the RMS error norm, order selection,
clipping at the window's end, the step-size underflow failure and the dense output
(``BdfDenseOutput``) at the sample times; and, as ``_march``, the field-evaluation budget,
frozen rows (a row whose velocity is not finite in any call of a step ends at the step's
start) and restarts of the rows still going when others end. The batch of ``k`` starts is
one system of ``k * n`` unknowns (norms over all of it, as scipy's) whose Jacobian is block
diagonal: each ``(I - c J_r)`` block is factored on its own (partial pivoting), where scipy
calls LAPACK (``k == 1``) or SuperLU, so results agree with scipy's to rounding
(``tests/test_bdf_compiled.py``). The samples and ends are recorded by
:func:`lfdbench._rk45.take_step`, shared with the compiled RK45.

Compiled code is cached on disk (:func:`lfdbench.compiled.numba_cache_folder`);
:func:`warm_up` loads it outside any timed region.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.integrate import BDF
from scipy.integrate._ivp import bdf as _scipy_bdf
from scipy.integrate._ivp.common import EPS as _EPS

from ._rk45 import (GAVE_UP_NONE, GAVE_UP_STALLED, GAVE_UP_TOO_SMALL,  # noqa: F401 (re-exported)
                    _next_up_gap, _pymax, _pymin, samples_in_step, take_step)
from .compiled import cfunc, field_signatures, njit


def _scipy_constants():
    """scipy's BDF constants: ``gamma``, ``alpha``, ``error_const`` (computed in its
    ``__init__``, so read off a tiny instance), ``MAX_ORDER``, ``NEWTON_MAXITER``,
    ``MIN_FACTOR``, ``MAX_FACTOR`` and ``EPS``."""
    s = BDF(lambda t, y: -y, 0.0, np.ones(1), 1.0, jac=lambda t, y: -np.eye(1))
    return (np.ascontiguousarray(s.gamma, dtype=float), np.ascontiguousarray(s.alpha, dtype=float),
            np.ascontiguousarray(s.error_const, dtype=float), int(_scipy_bdf.MAX_ORDER),
            int(_scipy_bdf.NEWTON_MAXITER), float(_scipy_bdf.MIN_FACTOR),
            float(_scipy_bdf.MAX_FACTOR), float(_EPS))


_CONSTANTS = _scipy_constants()

_jit = njit()
_inline = njit(cache=False)


@_inline
def _call_field(field, floats, ints, Y, V, bad):
    """``_march``'s ``rhs``: the velocities at ``Y`` (k, n) into ``V``; a row with a non-finite
    velocity gets zeros and ``bad[r] = True``."""
    field(Y, floats, ints, V)
    k, n = V.shape
    for r in range(k):
        ok = True
        for j in range(n):
            if not np.isfinite(V[r, j]):
                ok = False
        bad[r] = not ok
        if not ok:
            for j in range(n):
                V[r, j] = 0.0


@_inline
def _call_jac(jac, floats, ints, Y, J):
    """``_block_jacobian``: the Jacobians at ``Y`` into ``J`` (k, n, n), a non-finite block
    zeroed."""
    jac(Y, floats, ints, J)
    k, n = Y.shape
    for r in range(k):
        ok = True
        for a in range(n):
            for c in range(n):
                if not np.isfinite(J[r, a, c]):
                    ok = False
        if not ok:
            J[r] = 0.0


@_inline
def _rms_over(X, scale):
    """scipy's ``norm(X / scale)``: the RMS of the elementwise quotient (any shape)."""
    x, s = X.ravel(), scale.ravel()
    acc = 0.0
    for i in range(x.size):
        q = x[i] / s[i]
        acc += q * q
    return np.sqrt(acc) / x.size ** 0.5


@_inline
def _change_D(D, order, factor, R, U, RU, tmp):
    """scipy's ``change_D``: rescale the differences ``D[:order + 1]`` (k, n each) to a step
    size ``factor`` times the old one (``compute_R(order, factor) @ compute_R(order, 1)``)."""
    _compute_R(order, factor, R)
    _compute_R(order, 1.0, U)
    m = order + 1
    for i in range(m):
        for j in range(m):
            acc = 0.0
            for q in range(m):
                acc += R[i, q] * U[q, j]
            RU[i, j] = acc
    k, n = D.shape[1], D.shape[2]
    for r in range(k):
        for j in range(n):
            for i in range(m):
                acc = 0.0
                for q in range(m):
                    acc += RU[q, i] * D[q, r, j]
                tmp[i] = acc
            for i in range(m):
                D[i, r, j] = tmp[i]


@_inline
def _compute_R(order, factor, M):
    """scipy's ``compute_R`` into ``M[:order + 1, :order + 1]``."""
    m = order + 1
    for j in range(m):
        M[0, j] = 1.0
    for i in range(1, m):
        M[i, 0] = 0.0
        for j in range(1, m):
            M[i, j] = ((i - 1) - factor * j) / i
    for i in range(1, m):
        for j in range(m):
            M[i, j] = M[i - 1, j] * M[i, j]


@_inline
def _lu_factor(A, piv):
    """LU factorisation in place of each block ``A[r]`` (n, n) with partial pivoting (LAPACK
    ``getrf``'s: the first largest pivot); ``piv[r, j]`` the row swapped with ``j``."""
    k, n = A.shape[0], A.shape[1]
    for r in range(k):
        for j in range(n):
            p = j
            big = abs(A[r, j, j])
            for i in range(j + 1, n):
                v = abs(A[r, i, j])
                if v > big:
                    big, p = v, i
            piv[r, j] = p
            if p != j:
                for c in range(n):
                    A[r, j, c], A[r, p, c] = A[r, p, c], A[r, j, c]
            d = A[r, j, j]
            if d != 0.0:
                for i in range(j + 1, n):
                    A[r, i, j] /= d
            for i in range(j + 1, n):
                lij = A[r, i, j]
                for c in range(j + 1, n):
                    A[r, i, c] -= lij * A[r, j, c]


@_inline
def _lu_solve(A, piv, x):
    """Solve the block systems in place: ``x[r]`` (n,) becomes ``A[r]^-1 x[r]``."""
    k, n = x.shape
    for r in range(k):
        for j in range(n):
            p = piv[r, j]
            if p != j:
                x[r, j], x[r, p] = x[r, p], x[r, j]
        for i in range(n):
            acc = x[r, i]
            for c in range(i):
                acc -= A[r, i, c] * x[r, c]
            x[r, i] = acc
        for i in range(n - 1, -1, -1):
            acc = x[r, i]
            for c in range(i + 1, n):
                acc -= A[r, i, c] * x[r, c]
            x[r, i] = acc / A[r, i, i]


@_jit
def march(field, jac, floats, ints, tt, b, rows, t0, Y0, budget, rtol, atol, goal, goal_radius,
          bound, xs, n_kept, active, t_end, x_end, codes, code_t, gamma, alpha, error_const,
          max_order, newton_maxiter, min_factor, max_factor, eps):
    """One window of ``_march(..., "BDF", jac=jac)`` for the batch ``rows`` from ``(t0, Y0)``
    to ``tt[b]``: the contract of :func:`lfdbench._rk45.march`.

    Parameters
    ----------
    field, jac : cfunc
        Of :func:`lfdbench.compiled.field_signatures`: the velocities (k, n) and Jacobians
        (k, n, n) at states (k, n), given ``floats`` and ``ints``.
    tt : array, shape (n_samples,)
        The sample times; the window ends at ``tt[b]``.
    rows : int64 array, shape (k,)
        The ``_State`` rows of the batch, starting at ``Y0`` (k, n) at ``t0``.
    budget : int
        Field evaluations (all calls since the window's start) before it gives up stalled.
    goal_radius : float
        Negative: no goal ball.
    xs, n_kept, active, t_end, x_end : arrays
        The ``_State``'s, written in place; ``codes`` (n_starts,) and ``code_t``
        (n_starts, 2) get the ``END_*`` code of every row that ended and its times.
    gamma, alpha, error_const, max_order, newton_maxiter, min_factor, max_factor, eps
        scipy's BDF constants (:func:`run`).

    Returns
    -------
    (gave_up, n_left, rows_left, t_at, Y_at)
        ``gave_up`` is ``GAVE_UP_*``; when not ``GAVE_UP_NONE``, the first ``n_left`` entries
        of ``rows_left`` are the rows still going and ``Y_at`` (n_left, n) their last
        accepted states at ``t_at``.
    """
    n = Y0.shape[1]
    k = rows.size
    t_bound = tt[b]
    cur_rows = rows.copy()
    Y = np.empty((k, n))
    Y[:, :] = Y0
    newton_tol = _pymax(10 * eps / rtol, _pymin(0.03, rtol ** 0.5))
    R = np.empty((max_order + 1, max_order + 1))
    U = np.empty((max_order + 1, max_order + 1))
    RU = np.empty((max_order + 1, max_order + 1))
    tmp = np.empty(max_order + 1)
    t_cur = t0
    h_carry = -1.0  # no step size to carry yet (scipy: select_initial_step)
    calls = 0
    while k > 0 and t_cur < t_bound:
        # -- a new solver for the batch: BDF.__init__
        f = np.empty((k, n))
        V = np.empty((k, n))
        bad = np.zeros(k, np.bool_)
        hit = np.zeros(k, np.bool_)
        calls += 1
        if calls > budget:
            return GAVE_UP_STALLED, k, cur_rows, t_cur, Y.copy()
        _call_field(field, floats, ints, Y, f, bad)
        if h_carry > 0.0:
            h_abs = _pymin(h_carry, t_bound - t_cur)
        else:
            # select_initial_step(..., order=1)
            interval = abs(t_bound - t_cur)
            sc = atol + np.abs(Y) * rtol
            d0 = _rms_over(Y, sc)
            d1 = _rms_over(f, sc)
            if d0 < 1e-5 or d1 < 1e-5:
                h0 = 1e-6
            else:
                h0 = 0.01 * d0 / d1
            h0 = _pymin(h0, interval)
            y1 = Y + h0 * f
            calls += 1
            if calls > budget:
                return GAVE_UP_STALLED, k, cur_rows, t_cur, Y.copy()
            _call_field(field, floats, ints, y1, V, bad)
            d2 = _rms_over(V - f, sc) / h0
            if d1 <= 1e-15 and d2 <= 1e-15:
                h1 = _pymax(1e-6, h0 * 1e-3)
            else:
                h1 = (0.01 / _pymax(d1, d2)) ** (1 / 2)
            h_abs = _pymin(_pymin(100 * h0, h1), interval)
        J = np.empty((k, n, n))
        _call_jac(jac, floats, ints, Y, J)
        LU = np.empty((k, n, n))
        piv = np.zeros((k, n), np.int64)
        have_lu = False
        D = np.zeros((max_order + 3, k, n))
        D[0] = Y
        D[1] = f * h_abs
        order = 1
        n_equal_steps = 0
        y_predict = np.empty((k, n))
        scale = np.empty((k, n))
        psi = np.empty((k, n))
        y_new = np.empty((k, n))
        d = np.empty((k, n))
        dy = np.empty((k, n))
        err = np.empty((k, n))
        restart = False
        while not restart:
            # -- one step: BDF._step_impl
            t_old = t_cur
            min_step = 10 * _next_up_gap(t_old)
            if h_abs < min_step:
                _change_D(D, order, min_step / h_abs, R, U, RU, tmp)
                n_equal_steps = 0
                h_abs = min_step
            current_jac = False
            hit[:] = False
            accepted = False
            n_iter = 0
            t_new = t_old
            error_norm = 0.0
            while not accepted:
                if h_abs < min_step:
                    return GAVE_UP_TOO_SMALL, k, cur_rows, t_old, Y.copy()
                h = h_abs
                t_new = t_old + h
                if t_new - t_bound > 0:
                    t_new = t_bound
                    _change_D(D, order, np.abs(t_new - t_old) / h_abs, R, U, RU, tmp)
                    n_equal_steps = 0
                    have_lu = False
                h = t_new - t_old
                h_abs = np.abs(h)
                for r in range(k):
                    for j in range(n):
                        acc = D[0, r, j]
                        for q in range(1, order + 1):
                            acc += D[q, r, j]
                        y_predict[r, j] = acc
                        scale[r, j] = atol + rtol * np.abs(acc)
                        acc = 0.0
                        for q in range(1, order + 1):
                            acc += D[q, r, j] * gamma[q]
                        psi[r, j] = acc / alpha[order]
                converged = False
                c = h / alpha[order]
                while not converged:
                    if not have_lu:
                        for r in range(k):
                            for a in range(n):
                                for q in range(n):
                                    LU[r, a, q] = (1.0 if a == q else 0.0) - c * J[r, a, q]
                        _lu_factor(LU, piv)
                        have_lu = True
                    # solve_bdf_system
                    y_new[:, :] = y_predict
                    d[:, :] = 0.0
                    dy_norm_old = 0.0
                    has_rate = False  # dy_norm_old is None
                    converged = False
                    it = 0
                    for it in range(newton_maxiter):
                        calls += 1
                        if calls > budget:
                            return GAVE_UP_STALLED, k, cur_rows, t_old, Y.copy()
                        _call_field(field, floats, ints, y_new, V, bad)
                        all_finite = True
                        for r in range(k):
                            hit[r] = hit[r] or bad[r]
                            for j in range(n):
                                if not np.isfinite(V[r, j]):
                                    all_finite = False
                        if not all_finite:
                            break
                        for r in range(k):
                            for j in range(n):
                                dy[r, j] = c * V[r, j] - psi[r, j] - d[r, j]
                        _lu_solve(LU, piv, dy)
                        dy_norm = _rms_over(dy, scale)
                        rate = dy_norm / dy_norm_old if has_rate else 0.0
                        if has_rate and (rate >= 1 or rate ** float(newton_maxiter - it)
                                         / (1 - rate) * dy_norm > newton_tol):
                            break
                        for r in range(k):
                            for j in range(n):
                                y_new[r, j] += dy[r, j]
                                d[r, j] += dy[r, j]
                        if dy_norm == 0 or (has_rate and rate / (1 - rate) * dy_norm < newton_tol):
                            converged = True
                            break
                        dy_norm_old = dy_norm
                        has_rate = True
                    n_iter = it + 1
                    if not converged:
                        if current_jac:
                            break
                        _call_jac(jac, floats, ints, y_predict, J)
                        have_lu = False
                        current_jac = True
                if not converged:
                    h_abs *= 0.5
                    _change_D(D, order, 0.5, R, U, RU, tmp)
                    n_equal_steps = 0
                    have_lu = False
                    continue
                safety = 0.9 * (2 * newton_maxiter + 1) / (2 * newton_maxiter + n_iter)
                for r in range(k):
                    for j in range(n):
                        scale[r, j] = atol + rtol * np.abs(y_new[r, j])
                        err[r, j] = error_const[order] * d[r, j]
                error_norm = _rms_over(err, scale)
                if error_norm > 1:
                    factor = _pymax(min_factor, safety * error_norm ** (-1 / (order + 1)))
                    h_abs *= factor
                    _change_D(D, order, factor, R, U, RU, tmp)
                    n_equal_steps = 0
                else:
                    accepted = True
            n_equal_steps += 1
            # the differences of the new interpolating polynomial
            for r in range(k):
                for j in range(n):
                    D[order + 2, r, j] = d[r, j] - D[order + 1, r, j]
                    D[order + 1, r, j] = d[r, j]
            for i in range(order, -1, -1):
                for r in range(k):
                    for j in range(n):
                        D[i, r, j] += D[i + 1, r, j]
            if n_equal_steps >= order + 1:
                # order selection (scale is the accepted attempt's)
                if order > 1:
                    for r in range(k):
                        for j in range(n):
                            err[r, j] = error_const[order - 1] * D[order, r, j]
                    error_m_norm = _rms_over(err, scale)
                else:
                    error_m_norm = np.inf
                if order < max_order:
                    for r in range(k):
                        for j in range(n):
                            err[r, j] = error_const[order + 1] * D[order + 2, r, j]
                    error_p_norm = _rms_over(err, scale)
                else:
                    error_p_norm = np.inf
                f_m = error_m_norm ** (-1 / order)
                f_0 = error_norm ** (-1 / (order + 1))
                f_p = error_p_norm ** (-1 / (order + 2))
                # np.argmax and np.max: the first largest, a NaN counting as largest
                best, delta_order = f_m, -1
                if not np.isnan(best):
                    if np.isnan(f_0) or f_0 > best:
                        best, delta_order = f_0, 0
                    if not np.isnan(best) and (np.isnan(f_p) or f_p > best):
                        best, delta_order = f_p, 1
                order += delta_order
                factor = _pymin(max_factor, safety * best)
                h_abs *= factor
                _change_D(D, order, factor, R, U, RU, tmp)
                n_equal_steps = 0
                have_lu = False
            # -- the accepted step: samples inside it from BdfDenseOutput
            j0, S = samples_in_step(tt, t_old, t_new, b, k, n)
            m = S.shape[1]
            if m > 0:
                hd = h_abs  # the dense output is built after the step-size update
                p = np.empty(order)
                for q in range(m):
                    jj = j0 + q
                    if q == m - 1 and tt[jj] == t_new:
                        S[:, q, :] = y_new
                        continue
                    acc = 1.0
                    for i in range(order):
                        acc *= (tt[jj] - (t_new - hd * i)) / (hd * (1 + i))
                        p[i] = acc
                    for r in range(k):
                        for j in range(n):
                            s = 0.0
                            for i in range(order):
                                s += D[i + 1, r, j] * p[i]
                            S[r, q, j] = s + D[0, r, j]
            n_ended = take_step(cur_rows, k, n, hit, t_old, t_new, Y.ravel(), y_new.ravel(), S,
                                j0, tt, goal, goal_radius, bound, xs, n_kept, active, t_end,
                                x_end, codes, code_t)
            t_cur = t_new
            if t_cur >= t_bound:
                return GAVE_UP_NONE, 0, cur_rows, t_cur, np.empty((0, n))
            if n_ended:
                # the rows still going restart as a new solver, with the last step size
                Y = np.empty((k - n_ended, n))
                kk = 0
                for r in range(k):
                    if active[cur_rows[r]]:
                        cur_rows[kk] = cur_rows[r]
                        Y[kk] = y_new[r]
                        kk += 1
                k = kk
                cur_rows = cur_rows[:k].copy()
                h_carry = h_abs if (np.isfinite(h_abs) and h_abs > 0) else -1.0
                restart = True
            else:
                Y[:, :] = y_new
    return GAVE_UP_NONE, 0, cur_rows, t_cur, np.empty((0, n))


def run(field, jac, floats, ints, tt, b, rows, t0, Y0, budget, rtol, atol, goal, goal_radius,
        bound, xs, n_kept, active, t_end, x_end, codes, code_t):
    """:func:`march` with scipy's BDF constants."""
    return march(field, jac, floats, ints, tt, b, rows, t0, Y0, budget, rtol, atol, goal,
                 goal_radius, bound, xs, n_kept, active, t_end, x_end, codes, code_t, *_CONSTANTS)


_FIELD_SIG, _JAC_SIG = field_signatures()


@cfunc(_FIELD_SIG)
def _linear_field(X, floats, ints, out):
    """The warm-up field ``x' = -x``."""
    for r in range(X.shape[0]):
        for j in range(X.shape[1]):
            out[r, j] = -X[r, j]


@cfunc(_JAC_SIG)
def _linear_jac(X, floats, ints, out):
    for r in range(X.shape[0]):
        for a in range(X.shape[1]):
            for c in range(X.shape[1]):
                out[r, a, c] = -1.0 if a == c else 0.0


_WARM: dict = {}


def warm_up() -> float:
    """Load (or compile, on a cold cache) :func:`march` by running it once on a tiny linear
    field; returns the seconds it took (0 once done in this process)."""
    if _WARM:
        return 0.0
    start = time.perf_counter()
    tt = np.linspace(0.0, 1.0, 5)
    xs = np.full((1, 5, 2), np.nan)
    xs[0, 0] = 1.0
    run(_linear_field, _linear_jac, np.zeros(0), np.zeros(0, np.int64), tt, 4,
        np.zeros(1, np.int64), 0.0, xs[:, 0].copy(), 100, 1e-6, 1e-6, np.zeros(2), 0.1, np.inf,
        xs, np.ones(1, np.int64), np.ones(1, np.bool_), np.zeros(1), np.zeros((1, 2)),
        np.zeros(1, np.int64), np.zeros((1, 2)))
    _WARM["seconds"] = time.perf_counter() - start
    return _WARM["seconds"]


def warm_up_seconds() -> float | None:
    """What the first :func:`warm_up` of this process took (``None``: not yet run)."""
    return _WARM.get("seconds")
