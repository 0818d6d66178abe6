"""The DMP's unit responses by a compiled (numba) DOP853, and its rhs.

:meth:`DMP.rollout <lfdbench.methods.dmp.DMP.rollout>` superposes two start-independent unit
responses of the transformation system. scipy's ``solve_ivp(method="DOP853", t_eval=...)``
integrated them in Python: ~3,000 rhs calls per LASA rollout at ~20 us of numpy dispatch
each, plus scipy's own per-step work on arrays of 6 numbers. Here:

- :func:`rhs` is the transformation system (the numpy reference is ``DMP._numpy_rhs``): the
  phase ``s = exp(-alpha_s t / tau)``, the Gaussian basis ``psi_i = exp(-h_i (s - c_i)^2)``,
  the forcing term ``(W psi) s / sum(psi)`` and the linear spring-damper, in one loop;
- :func:`dop853` is an own implementation of the algorithm of scipy's ``DOP853`` solver as
  ``solve_ivp`` runs it with ``t_eval``: the tableau (read from ``scipy.integrate.DOP853``,
  :func:`tableau`), the initial step selection, the combined 5th/3rd-order error norm, the
  step-size controller (scipy's SAFETY, MIN_FACTOR, MAX_FACTOR), the last step clipped to the
  end and the 7th-order dense output at the output times of each step, with the rhs inlined.

Both sum in another order than numpy's BLAS and pairwise sums, so they agree with scipy and
numpy to rounding, not bit for bit. DOP853's error estimate cancels ~8 digits, so the step
sizes of two such integrations drift apart at ~1e-9 relative, and where a step decision at
the tolerance flips they differ by the integration's own error: 30 T responses of the LASA
fits within 1e-14 (Angle) to 6e-10 (Sshape) of scipy's on the same rhs, 1.3e-7 on Sine and
Khamesh, where scipy on this rhs and scipy on the numpy one differ by as much (1.8e-7 on
Khamesh). ``tests/test_dmp_kernels.py``; ``results/benchmarks/dmp_rollout.md`` for the
metrics.

Importing this module imports numba (through :func:`lfdbench.njit`: the harness's disk
cache and compile options) and loads the kernels, compiled for their one signature, from
that cache (or compiles them on an empty one). DMP names it in its ``preload``: plugin
discovery never imports it, a sweep worker does once before it forks its jobs.
"""

from __future__ import annotations

import time

import numpy as np

from scipy.integrate import DOP853
from scipy.integrate._ivp import rk as _rk
from scipy.integrate._ivp.common import select_initial_step

from lfdbench import import_numba, njit, numba_cache_folder

_start = time.perf_counter()
NUMBA_VERSION = import_numba().__version__

# the step-size controller's constants, as scipy's Runge-Kutta solvers define them
_SAFETY, _MIN_FACTOR, _MAX_FACTOR = float(_rk.SAFETY), float(_rk.MIN_FACTOR), float(_rk.MAX_FACTOR)
_ERROR_ORDER = int(DOP853.error_estimator_order)  # 7


# the per-call piece, compiled into the two kernels that call it (which are cached)
_inner = njit(cache=False)


@_inner
def _rhs_into(time_, state, alpha_z, beta_z, alpha_s, tau, centers, widths, weights, psi, out):
    """:func:`rhs` into ``out`` (2 m,), with ``psi`` (n_basis,) as scratch."""
    n_dims, n_basis = weights.shape
    m = 1 + n_dims
    phase = np.exp(-alpha_s * time_ / tau)
    total = 0.0
    for i in range(n_basis):
        d = phase - centers[i]
        psi[i] = np.exp(-widths[i] * (d * d))  # numpy's order: -h * (s - c)**2
        total += psi[i]
    scale = phase / total
    for k in range(m):
        acc = -alpha_z * (beta_z * state[k] + state[m + k])
        if k > 0:
            force = 0.0
            for i in range(n_basis):
                force += weights[k - 1, i] * psi[i]
            acc += force * scale
        out[k] = state[m + k] / tau
        out[m + k] = acc / tau


@njit("float64[::1](float64, float64[:], float64, float64, float64, float64, "
      "float64[::1], float64[::1], float64[:, ::1])")
def rhs(time_, state, alpha_z, beta_z, alpha_s, tau, centers, widths, weights):
    """Derivative of the unit-response state at ``time_``.

    Parameters
    ----------
    time_ : float
        Time since the start.
    state : ndarray, shape (2 m,), m = 1 + n_dims
        Positions ``[h, p_1..p_n]``, then the velocity states ``z = tau y'``.
    alpha_z, beta_z, alpha_s, tau : float
        The DMP's constants.
    centers, widths : ndarray, shape (n_basis,)
    weights : ndarray, shape (n_dims, n_basis)

    Returns
    -------
    ndarray, shape (2 m,)
    """
    out = np.empty(2 * (1 + weights.shape[0]))
    _rhs_into(time_, state, alpha_z, beta_z, alpha_s, tau, centers, widths, weights,
              np.empty(weights.shape[1]), out)
    return out


@_inner
def _stage(K, s, a, h, y, ytmp):
    """``ytmp = y + (K[:s].T @ a[:s]) h``: the state of stage ``s``."""
    for j in range(y.size):
        acc = 0.0
        for r in range(s):
            acc += K[r, j] * a[r]
        ytmp[j] = y[j] + acc * h


@njit("Tuple((float64[:, ::1], int64, int64))(float64[::1], float64[::1], float64, float64, "
      "float64, float64, float64, float64, float64, float64[::1], float64[::1], float64[:, ::1], "
      "float64[:, ::1], float64[::1], float64[::1], float64[::1], float64[::1], "
      "float64[:, ::1], float64[:, ::1], float64[::1])")
def dop853(t_eval, y0, h_abs, rtol, atol, alpha_z, beta_z, alpha_s, tau, centers, widths,
           weights, A, B, C, E3, E5, D, A_extra, C_extra):
    """The unit responses by DOP853 from ``t_eval[0]`` to ``t_eval[-1]``, output at ``t_eval``.

    What ``scipy.integrate.solve_ivp(rhs, (t_eval[0], t_eval[-1]), y0, method="DOP853",
    t_eval=t_eval, rtol=rtol, atol=atol)`` does, with scalar tolerances and no step limit,
    from the first step :func:`initial_step` selects: the 12-stage step with the combined
    5th/3rd-order error norm, the step-size controller (SAFETY, MIN_FACTOR, MAX_FACTOR, no
    growth right after a rejection), the step clipped at the end, and for each step holding
    output times in ``(t_old, t]`` the 7th-order dense output (3 extra stages) evaluated
    there. The tableau is read from ``scipy.integrate.DOP853`` by the caller (:func:`tableau`).

    Parameters
    ----------
    t_eval : ndarray, shape (n_out,)
        Strictly increasing output times.
    y0 : ndarray, shape (2 m,)
    h_abs : float
        The first step size to try (:func:`initial_step`).
    rtol, atol : float
    alpha_z, beta_z, alpha_s, tau, centers, widths, weights
        As for :func:`rhs`.
    A, B, C, E3, E5, D, A_extra, C_extra : ndarray
        ``scipy.integrate.DOP853``'s attributes of those names.

    Returns
    -------
    Y : ndarray, shape (2 m, n_out)
        The state at the output times (columns past a failure are not filled).
    n_filled : int
        Output times filled (``n_out`` unless the step size underflowed or is NaN).
    n_calls : int
        Right-hand-side evaluations (with the initial step's two).
    """
    n = y0.size
    n_out = t_eval.size
    n_stages = B.size
    n_ext = n_stages + 1 + C_extra.size
    Y = np.zeros((n, n_out))
    psi = np.empty(weights.shape[1])
    K = np.empty((n_ext, n))
    y = y0.copy()
    y_new = np.empty(n)
    ytmp = np.empty(n)
    f = np.empty(n)
    F = np.empty((3 + D.shape[0], n))
    t = t_eval[0]
    t_bound = t_eval[n_out - 1]
    exponent = -1.0 / (_ERROR_ORDER + 1)
    safety, min_factor, max_factor = _SAFETY, _MIN_FACTOR, _MAX_FACTOR

    _rhs_into(t, y, alpha_z, beta_z, alpha_s, tau, centers, widths, weights, psi, f)
    n_calls = 1 + 1  # and the one of the initial step's selection

    i_out = 0
    while t < t_bound:
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        if h_abs < min_step:
            h_abs = min_step
        accepted = False
        rejected = False
        while not accepted:
            if not h_abs >= min_step:  # too small, or NaN (scipy's loop would never end)
                return Y, i_out, n_calls
            t_new = t + h_abs
            if t_new - t_bound > 0.0:
                t_new = t_bound
            h = t_new - t
            h_abs = abs(h)
            for j in range(n):
                K[0, j] = f[j]
            for s in range(1, n_stages):
                _stage(K, s, A[s], h, y, ytmp)
                _rhs_into(t + C[s] * h, ytmp, alpha_z, beta_z, alpha_s, tau, centers, widths,
                          weights, psi, K[s])
            for j in range(n):
                acc = 0.0
                for r in range(n_stages):
                    acc += K[r, j] * B[r]
                y_new[j] = y[j] + h * acc
            _rhs_into(t + h, y_new, alpha_z, beta_z, alpha_s, tau, centers, widths, weights,
                      psi, K[n_stages])
            n_calls += n_stages
            e5 = 0.0
            e3 = 0.0
            for j in range(n):
                sc = atol + max(abs(y[j]), abs(y_new[j])) * rtol
                a5 = 0.0
                a3 = 0.0
                for r in range(n_stages + 1):
                    a5 += K[r, j] * E5[r]
                    a3 += K[r, j] * E3[r]
                a5 /= sc
                a3 /= sc
                e5 += a5 * a5
                e3 += a3 * a3
            e5 = np.sqrt(e5) ** 2  # as np.linalg.norm(...)**2
            e3 = np.sqrt(e3) ** 2
            if e5 == 0.0 and e3 == 0.0:
                error_norm = 0.0
            else:
                error_norm = abs(h) * e5 / np.sqrt((e5 + 0.01 * e3) * n)
            if error_norm < 1.0:
                if error_norm == 0.0:
                    factor = max_factor
                else:
                    factor = min(max_factor, safety * error_norm ** exponent)
                if rejected:
                    factor = min(1.0, factor)
                h_abs *= factor
                accepted = True
            else:
                shrink = safety * error_norm ** exponent
                h_abs *= shrink if shrink > min_factor else min_factor  # max(), NaN -> MIN
                rejected = True
        # output times in (t, t_new]: the dense output of this step
        i_end = i_out
        while i_end < n_out and t_eval[i_end] <= t_new:
            i_end += 1
        if i_end > i_out:
            for s in range(n_stages + 1, n_ext):
                _stage(K, s, A_extra[s - n_stages - 1], h, y, ytmp)
                _rhs_into(t + C_extra[s - n_stages - 1] * h, ytmp, alpha_z, beta_z, alpha_s,
                          tau, centers, widths, weights, psi, K[s])
            n_calls += n_ext - n_stages - 1
            for j in range(n):
                delta = y_new[j] - y[j]
                F[0, j] = delta
                F[1, j] = h * K[0, j] - delta
                F[2, j] = 2.0 * delta - h * (K[n_stages, j] + K[0, j])
                for r in range(D.shape[0]):
                    acc = 0.0
                    for q in range(n_ext):
                        acc += D[r, q] * K[q, j]
                    F[3 + r, j] = h * acc
            span = t_new - t
            n_f = F.shape[0]
            for i in range(i_out, i_end):
                x = (t_eval[i] - t) / span
                for j in range(n):
                    v = 0.0
                    for k in range(n_f):  # F reversed: times x, 1 - x alternately
                        v += F[n_f - 1 - k, j]
                        v *= x if k % 2 == 0 else 1.0 - x
                    Y[j, i] = v + y[j]
            i_out = i_end
        t = t_new
        for j in range(n):
            y[j] = y_new[j]
            f[j] = K[n_stages, j]
    return Y, i_out, n_calls


#: seconds this module's import took (numba's import and the kernel's load or compilation)
LOAD_SECONDS = time.perf_counter() - _start
CACHE_FOLDER = str(numba_cache_folder())


def tableau() -> tuple:
    """:func:`dop853`'s coefficient arguments, read from ``scipy.integrate.DOP853`` (C-ordered
    float64 copies)."""
    return tuple(np.ascontiguousarray(getattr(DOP853, name), dtype=np.float64)
                 for name in ("A", "B", "C", "E3", "E5", "D", "A_EXTRA", "C_EXTRA"))


def initial_step(rhs, t0: float, y0: np.ndarray, t_bound: float, rtol: float,
                 atol: float) -> float:
    """The first step size scipy's DOP853 tries: scipy's own ``select_initial_step`` (Hairer,
    Norsett and Wanner, Sec. II.4) on ``rhs``, as ``solve_ivp`` calls it, so the compiled
    integration starts from the same step to the bit.

    Parameters
    ----------
    rhs : callable
        ``rhs(t, y)``, called twice.
    t0, t_bound : float
        Start and end (``t_bound > t0``).
    y0 : ndarray, shape (n,)
    rtol, atol : float

    Returns
    -------
    float
    """
    f0 = np.asarray(rhs(t0, y0))
    return float(select_initial_step(rhs, t0, y0, t_bound, np.inf, f0, 1.0, _ERROR_ORDER, rtol,
                                     atol))
