"""The GMR fields of SEDS and CLF-DM and their Jacobians as compiled (numba) kernels.

An ODE solver calls :meth:`CLFDM.predict <lfdbench.methods.gmr.CLFDM.predict>` (or SEDS's)
on one to a few points at a time, thousands to a hundred thousand times per LASA shape; in
numpy each call pays 0.02-0.1 ms of dispatch for arrays of a few numbers. These kernels
compute, point by point, the same formulas as the numpy references (:class:`~.mixture.StackedGMR`
for SEDS's plain GMR field, :func:`gmr_predict` / :func:`gmr_jacobian`;
``CLFDM._numpy_predict`` / ``_numpy_jacobian``, built on it and ``_WSAQF``, for CLF-DM's
corrected one, :func:`predict` / :func:`jacobian`). Both pairs call the same per-point GMR
pieces, so its formula is written once:

- the GMR base field ``f(x) = sum_k h_k(x) (A_k x + b_k)``, responsibilities from
  log-densities shifted by their maximum over the components (a NaN among them gives NaN,
  as numpy's ``max`` does), and its Jacobian;
- the WSAQF gradient (and Hessian) in ``z = x / scale``, with ``max(0, .)`` passing NaN on as
  ``np.maximum`` does;
- the minimal correction ``-lam grad V``, ``lam = excess / |grad V|^2`` where
  ``excess > 0 and |grad V|^2 > 0`` (else 0: at the goal, g = 0), for both ``rho_form``
  values, and the Jacobian of the corrected field.

The results agree with numpy's to rounding (a loop sums in another order than BLAS), not
bit for bit (``tests/test_clfdm_kernels.py``, ``tests/test_seds_kernels.py``). Non-finite
states propagate as in numpy.

Importing this module imports numba (through :func:`lfdbench.njit`, so the kernels share
the harness's disk cache and compile options) and loads the kernels, compiled for their one
signature (C-ordered float64 arrays), from that cache, or compiles them on an empty one.
SEDS and CLF-DM name it in their ``preload``: plugin discovery never imports it, a sweep
worker does once before it forks its jobs.
"""

from __future__ import annotations

import time

import numpy as np

from lfdbench import (CompiledField, cfunc, field_signatures, import_numba, njit,
                      numba_cache_folder)

_start = time.perf_counter()
NUMBA_VERSION = import_numba().__version__

# the per-point pieces are compiled into the two kernels that call them (which are cached)
_inner = njit(cache=False)


# -- per-point pieces (compiled into the two kernels) ------------------------------------
@_inner
def _gmr_point(x, white_w, white_b, log_const, gain_w, offset, resp, white, local, F):
    """GMR velocity at ``x`` into ``F`` (n,); leaves the responsibilities ``resp`` (K,),
    the whitened offsets ``white`` (K, n) = P_k^T (x - mu_k) and the local linear
    velocities ``local`` (K, n) for the Jacobian."""
    K, n = white.shape
    for k in range(K):
        s = 0.0
        for i in range(n):
            c = k * n + i
            w = 0.0
            v = 0.0
            for j in range(n):
                w += x[j] * white_w[j, c]
                v += x[j] * gain_w[j, c]
            w -= white_b[c]
            white[k, i] = w
            local[k, i] = v + offset[c]
            s += w * w
        resp[k] = log_const[k] - 0.5 * s
    top = resp[0]
    for k in range(1, K):
        if resp[k] > top or np.isnan(resp[k]):  # numpy's max: a NaN wins
            top = resp[k]
    total = 0.0
    for k in range(K):
        resp[k] = np.exp(resp[k] - top)
        total += resp[k]
    for k in range(K):
        resp[k] /= total
    for i in range(n):
        acc = 0.0
        for k in range(K):
            acc += resp[k] * local[k, i]
        F[i] = acc


@_inner
def _gmr_jacobian_point(white_w, gain_w, resp, white, local, grad_log, mean, JF):
    """Jacobian of the GMR field into ``JF`` (n, n), from :func:`_gmr_point`'s leftovers:
    ``sum_k h_k A_k + sum_k h_k (A_k x + b_k) (grad log p_k - sum_l h_l grad log p_l)^T``,
    ``grad log p_k = -P_k P_k^T (x - mu_k)``."""
    K, n = white.shape
    for i in range(n):
        mean[i] = 0.0
    for k in range(K):
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += white_w[i, k * n + j] * white[k, j]  # P_k[i, j] = white_w[i, k n + j]
            grad_log[k, i] = -acc
            mean[i] += resp[k] * grad_log[k, i]
    for i in range(n):
        for j in range(n):
            lin = 0.0
            mix = 0.0
            for k in range(K):
                lin += resp[k] * gain_w[j, k * n + i]  # A_k[i, j] = gain_w[j, k n + i]
                mix += resp[k] * local[k, i] * (grad_log[k, j] - mean[j])
            JF[i, j] = lin + mix


@_inner
def _wsaqf_point(x, mats, Pmu, priors, scale, z, PZ, asym, g):
    """grad V at ``x`` into ``g`` (n,); leaves ``z = x / scale``, ``PZ`` (L+1, n) =
    ``P_l z`` and ``asym`` (L,) = ``max(0, z^T P_l (z - mu_l))`` for the Hessian."""
    n_terms, n = PZ.shape
    for i in range(n):
        z[i] = x[i] / scale
    for l in range(n_terms):
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += mats[l, i, j] * z[j]
            PZ[l, i] = acc
    for i in range(n):
        g[i] = 2.0 * priors[0] * PZ[0, i]
    for l in range(1, n_terms):
        a = 0.0
        for i in range(n):
            a += z[i] * (PZ[l, i] - Pmu[l - 1, i])
        if a < 0.0:  # np.maximum(a, 0): a NaN stays NaN
            a = 0.0
        asym[l - 1] = a
        c = 2.0 * priors[l] * a
        for i in range(n):
            g[i] += c * (2.0 * PZ[l, i] - Pmu[l - 1, i])
    for i in range(n):
        g[i] /= scale


@_inner
def _wsaqf_hessian_point(mats, Pmu, priors, scale, PZ, asym, H):
    """Hessian of V into ``H`` (n, n) from :func:`_wsaqf_point`'s leftovers (where a
    ``max(0, .)`` term switches, that of the side the state is on)."""
    n_terms, n = PZ.shape
    for i in range(n):
        for j in range(n):
            H[i, j] = 2.0 * priors[0] * mats[0, i, j]
    for l in range(1, n_terms):
        a = asym[l - 1]
        on = 2.0 * priors[l] if a > 0.0 else 0.0
        c = 4.0 * priors[l] * a
        for i in range(n):
            di = 2.0 * PZ[l, i] - Pmu[l - 1, i]
            for j in range(n):
                dj = 2.0 * PZ[l, j] - Pmu[l - 1, j]
                H[i, j] += on * di * dj + c * mats[l, i, j]
    s2 = scale * scale
    for i in range(n):
        for j in range(n):
            H[i, j] /= s2


@_inner
def _excess(x, g, F, rho_code, rho0, kappa0, energy_scale):
    """``(|g|^2, |x|^2, g^T F + rho(x))`` for the correction's switch."""
    g2 = 0.0
    r2 = 0.0
    gf = 0.0
    for i in range(x.shape[0]):
        g2 += g[i] * g[i]
        r2 += x[i] * x[i]
        gf += g[i] * F[i]
    if rho_code:
        rho = rho0 * (1.0 - np.exp(-kappa0 * r2)) * np.sqrt(g2)
    else:  # V = energy_scale * energy: the paper's bound on dV/dt, divided by the scale
        rho = rho0 * (1.0 - np.exp(-kappa0 * np.sqrt(r2))) / energy_scale
    return g2, r2, gf + rho


# -- the kernels ----------------------------------------------------------------------------
# the states, then StackedGMR's white_w, white_b, log_const, gain_w, offset
_GMR_ARGS = ("float64[:, ::1], float64[:, ::1], float64[::1], float64[::1], float64[:, ::1], "
             "float64[::1]")
# then the WSAQF's mats, Pmu, priors, scale, and CLF-DM's rho parameters
_ARGS = (f"{_GMR_ARGS}, float64[:, :, ::1], float64[:, ::1], float64[::1], float64, boolean, "
         "float64, float64, float64")


@njit(f"float64[:, ::1]({_GMR_ARGS})")
def gmr_predict(X, white_w, white_b, log_const, gain_w, offset):
    """The GMR field ``sum_k h_k(x) (A_k x + b_k)`` at states ``X`` (N, n), shape (N, n)
    (:meth:`.mixture.StackedGMR.__call__`; SEDS's field).

    ``white_w, white_b, log_const, gain_w, offset``: :class:`~.mixture.StackedGMR`'s stacked
    arrays (:func:`gmr_arrays`).
    """
    N, n = X.shape
    K = log_const.shape[0]
    out = np.empty((N, n))
    resp = np.empty(K)
    white = np.empty((K, n))
    local = np.empty((K, n))
    for p in range(N):
        _gmr_point(X[p], white_w, white_b, log_const, gain_w, offset, resp, white, local, out[p])
    return out


@njit(f"float64[:, :, ::1]({_GMR_ARGS})")
def gmr_jacobian(X, white_w, white_b, log_const, gain_w, offset):
    """Jacobians of :func:`gmr_predict` at states ``X`` (N, n), shape (N, n, n)
    (:meth:`.mixture.StackedGMR.jacobian`); same arguments."""
    N, n = X.shape
    K = log_const.shape[0]
    out = np.empty((N, n, n))
    resp = np.empty(K)
    white = np.empty((K, n))
    local = np.empty((K, n))
    grad_log = np.empty((K, n))
    mean = np.empty(n)
    F = np.empty(n)
    for p in range(N):
        _gmr_point(X[p], white_w, white_b, log_const, gain_w, offset, resp, white, local, F)
        _gmr_jacobian_point(white_w, gain_w, resp, white, local, grad_log, mean, out[p])
    return out


@njit(f"float64[:, ::1]({_ARGS})")
def predict(X, white_w, white_b, log_const, gain_w, offset, mats, Pmu, priors, scale, rho_code,
            rho0, kappa0, energy_scale):
    """The stabilised field at states ``X`` (N, n), shape (N, n).

    ``white_w, white_b, log_const, gain_w, offset``: :class:`~.mixture.StackedGMR`'s stacked
    arrays; ``mats`` (L+1, n, n), ``Pmu`` (L, n), ``priors`` (L+1,), ``scale``: the WSAQF's;
    ``rho_code``: ``rho_form == "code"``; ``rho0, kappa0, energy_scale``: CLF-DM's.
    """
    N, n = X.shape
    K = log_const.shape[0]
    n_terms = mats.shape[0]
    out = np.empty((N, n))
    resp = np.empty(K)
    white = np.empty((K, n))
    local = np.empty((K, n))
    F = np.empty(n)
    z = np.empty(n)
    PZ = np.empty((n_terms, n))
    asym = np.empty(n_terms - 1)
    g = np.empty(n)
    for p in range(N):
        x = X[p]
        _gmr_point(x, white_w, white_b, log_const, gain_w, offset, resp, white, local, F)
        _wsaqf_point(x, mats, Pmu, priors, scale, z, PZ, asym, g)
        g2, _, excess = _excess(x, g, F, rho_code, rho0, kappa0, energy_scale)
        lam = excess / g2 if (excess > 0.0 and g2 > 0.0) else 0.0
        for i in range(n):
            out[p, i] = F[i] - lam * g[i]
    return out


@njit(f"float64[:, :, ::1]({_ARGS})")
def jacobian(X, white_w, white_b, log_const, gain_w, offset, mats, Pmu, priors, scale, rho_code,
             rho0, kappa0, energy_scale):
    """Jacobians of :func:`predict` at states ``X`` (N, n), shape (N, n, n); same arguments.

    Where the correction is off, the GMR's; where it is on, ``J_f - g (grad lam)^T - lam H``.
    """
    N, n = X.shape
    K = log_const.shape[0]
    n_terms = mats.shape[0]
    out = np.empty((N, n, n))
    resp = np.empty(K)
    white = np.empty((K, n))
    local = np.empty((K, n))
    grad_log = np.empty((K, n))
    mean = np.empty(n)
    F = np.empty(n)
    z = np.empty(n)
    PZ = np.empty((n_terms, n))
    asym = np.empty(n_terms - 1)
    g = np.empty(n)
    H = np.empty((n, n))
    Hg = np.empty(n)
    grad = np.empty(n)
    for p in range(N):
        x = X[p]
        J = out[p]
        _gmr_point(x, white_w, white_b, log_const, gain_w, offset, resp, white, local, F)
        _gmr_jacobian_point(white_w, gain_w, resp, white, local, grad_log, mean, J)
        _wsaqf_point(x, mats, Pmu, priors, scale, z, PZ, asym, g)
        g2, r2, excess = _excess(x, g, F, rho_code, rho0, kappa0, energy_scale)
        if not (excess > 0.0 and g2 > 0.0):
            continue
        _wsaqf_hessian_point(mats, Pmu, priors, scale, PZ, asym, H)
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += H[i, j] * g[j]
            Hg[i] = acc
        if rho_code:
            decay = np.exp(-kappa0 * r2)
            root = np.sqrt(g2)
            along_x = 2.0 * kappa0 * (decay * root)
            along_hg = (1.0 - decay) / root
            for i in range(n):
                grad[i] = rho0 * (along_x * x[i] + along_hg * Hg[i])
        else:
            r = np.sqrt(r2)
            safe_r = r if r > 0.0 else 1.0
            c = rho0 * kappa0 * (np.exp(-kappa0 * r) / safe_r)
            for i in range(n):
                grad[i] = c * x[i] / energy_scale
        for i in range(n):  # grad excess = J_f^T g + H F + grad rho
            acc = 0.0
            hf = 0.0
            for j in range(n):
                acc += J[j, i] * g[j]
                hf += H[i, j] * F[j]
            grad[i] += acc + hf
        lam = excess / g2
        c2 = 2.0 * excess / (g2 * g2)
        for j in range(n):  # grad lam
            grad[j] = grad[j] / g2 - c2 * Hg[j]
        for i in range(n):
            for j in range(n):
                J[i, j] -= g[i] * grad[j] + lam * H[i, j]
    return out


# -- the fields as compiled functions for the integrator's compiled BDF -----------------
# (lfdbench.integrate.CompiledField): the arrays above packed into one float and one int
# vector, unpacked here by their shapes; the states' dimension comes from X
_FIELD_SIGNATURE, _JACOBIAN_SIGNATURE = field_signatures()


@_inner
def _unpack_gmr(floats, ints, n):
    K = ints[0]
    Kn = K * n
    white_w = floats[0:n * Kn].reshape((n, Kn))
    o = n * Kn
    white_b = floats[o:o + Kn]
    log_const = floats[o + Kn:o + Kn + K]
    o += Kn + K
    gain_w = floats[o:o + n * Kn].reshape((n, Kn))
    o += n * Kn
    offset = floats[o:o + Kn]
    return white_w, white_b, log_const, gain_w, offset, o + Kn


@_inner
def _unpack_field(floats, ints, n):
    white_w, white_b, log_const, gain_w, offset, o = _unpack_gmr(floats, ints, n)
    L1 = ints[1]
    mats = floats[o:o + L1 * n * n].reshape((L1, n, n))
    o += L1 * n * n
    Pmu = floats[o:o + (L1 - 1) * n].reshape((L1 - 1, n))
    o += (L1 - 1) * n
    priors = floats[o:o + L1]
    o += L1
    return (white_w, white_b, log_const, gain_w, offset, mats, Pmu, priors, floats[o],
            ints[2] != 0, floats[o + 1], floats[o + 2], floats[o + 3])


@cfunc(_FIELD_SIGNATURE)
def _gmr_cfield(X, floats, ints, out):
    white_w, white_b, log_const, gain_w, offset, _ = _unpack_gmr(floats, ints, X.shape[1])
    out[:, :] = gmr_predict(X, white_w, white_b, log_const, gain_w, offset)


@cfunc(_JACOBIAN_SIGNATURE)
def _gmr_cjacobian(X, floats, ints, out):
    white_w, white_b, log_const, gain_w, offset, _ = _unpack_gmr(floats, ints, X.shape[1])
    out[:, :, :] = gmr_jacobian(X, white_w, white_b, log_const, gain_w, offset)


@cfunc(_FIELD_SIGNATURE)
def _clfdm_cfield(X, floats, ints, out):
    (white_w, white_b, log_const, gain_w, offset, mats, Pmu, priors, scale, rho_code, rho0,
     kappa0, energy_scale) = _unpack_field(floats, ints, X.shape[1])
    out[:, :] = predict(X, white_w, white_b, log_const, gain_w, offset, mats, Pmu, priors, scale,
                        rho_code, rho0, kappa0, energy_scale)


@cfunc(_JACOBIAN_SIGNATURE)
def _clfdm_cjacobian(X, floats, ints, out):
    (white_w, white_b, log_const, gain_w, offset, mats, Pmu, priors, scale, rho_code, rho0,
     kappa0, energy_scale) = _unpack_field(floats, ints, X.shape[1])
    out[:, :, :] = jacobian(X, white_w, white_b, log_const, gain_w, offset, mats, Pmu, priors,
                            scale, rho_code, rho0, kappa0, energy_scale)


def gmr_compiled_field(arrays: tuple) -> CompiledField:
    """:func:`gmr_predict` and :func:`gmr_jacobian` as a :class:`lfdbench.integrate.CompiledField`,
    from :func:`gmr_arrays`' arrays."""
    white_w, white_b, log_const, gain_w, offset = arrays
    floats = np.concatenate([white_w.ravel(), white_b, log_const, gain_w.ravel(), offset])
    return CompiledField(_gmr_cfield, _gmr_cjacobian, floats, np.array([len(log_const)]))


def clfdm_compiled_field(args: tuple) -> CompiledField:
    """:func:`predict` and :func:`jacobian` as a :class:`lfdbench.integrate.CompiledField`, from
    their arguments after the states (:func:`field_arrays`, then the rho parameters)."""
    (white_w, white_b, log_const, gain_w, offset, mats, Pmu, priors, scale, rho_code, rho0,
     kappa0, energy_scale) = args
    floats = np.concatenate([white_w.ravel(), white_b, log_const, gain_w.ravel(), offset,
                             mats.ravel(), Pmu.ravel(), priors,
                             [scale, rho0, kappa0, energy_scale]])
    return CompiledField(_clfdm_cfield, _clfdm_cjacobian, floats,
                         np.array([len(log_const), len(mats), int(rho_code)]))


#: seconds this module's import took (numba's import and the kernels' load or compilation)
LOAD_SECONDS = time.perf_counter() - _start
CACHE_FOLDER = str(numba_cache_folder())


def _c(a) -> np.ndarray:
    """A C-ordered float64 copy (writeable, contiguous: the one layout the kernels take)."""
    return np.array(a, dtype=np.float64, order="C")


def gmr_arrays(gmr) -> tuple:
    """:func:`gmr_predict`'s and :func:`gmr_jacobian`'s array arguments from a
    :class:`~.mixture.StackedGMR`: ``white_w, white_b, log_const, gain_w, offset``."""
    return _c(gmr.white_w), _c(gmr.white_b), _c(gmr.log_const), _c(gmr.gain_w), _c(gmr.offset)


def field_arrays(gmr, energy) -> tuple:
    """:func:`predict`'s and :func:`jacobian`'s array arguments from a
    :class:`~.mixture.StackedGMR` and a ``_WSAQF``: :func:`gmr_arrays`, then the WSAQF's."""
    return (*gmr_arrays(gmr), _c(energy.mats),
            _c(energy.Pmu).reshape(len(energy.mats) - 1, energy.n_dims), _c(energy.priors),
            float(energy.scale))


def as_states(X: np.ndarray) -> np.ndarray:
    """``X`` (float64, (N, n)) in the kernels' layout: C-ordered and writeable (a copy only
    when it is not)."""
    if X.dtype != np.float64 or not X.flags.c_contiguous or not X.flags.writeable:
        X = np.array(X, dtype=np.float64, order="C")
    return X
