"""Gaussian mixture regression, the one evaluator SEDS and CLF-DM share.

Gaussian mixture regression (GMR; Ghahramani and Jordan 1994, Calinon 2007)
predicts ``x'`` from ``x`` with a mixture fitted on the joint ``[x; x']``:
each component contributes its conditional mean, a linear system
``A_k x + b_k`` with ``A_k = Sigma_x'x,k Sigma_x,k^-1`` and
``b_k = mu_x',k - A_k mu_x,k``, weighted by the posterior responsibility
``h_k(x) ∝ pi_k N(x; mu_x,k, Sigma_x,k)``::

    x' = sum_k h_k(x) (A_k x + b_k).

:class:`StackedGMR` evaluates it. CLF-DM builds it from a joint GMM fitted by
EM; SEDS, whose parameters are the ``A_k`` themselves (``b_k = 0``: the
attractor at the origin), through :meth:`StackedGMR.from_linear`.

Responsibilities are computed from log-densities shifted by their row
maximum, so points far from every component get finite, well-defined
weights instead of 0/0.

Field evaluations inside an ODE solver call the evaluator thousands of times
on a handful of points, so the per-call overhead matters: the factorisations
are done once per model, and the components are stacked so that one matrix
product serves them all (~15 us a call). The row-wise logsumexp here (used by
SEDS's objective) avoids the ~0.1 ms dispatch cost of
``scipy.special.logsumexp`` on tiny arrays. Inside an ODE solver SEDS and CLF-DM evaluate
the same formulas by compiled kernels instead (:mod:`.kernels`, reached by
:func:`compiled_kernels`); :class:`StackedGMR` stays their reference (and fits' evaluator).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np


def precision_cholesky(covariances: np.ndarray) -> np.ndarray:
    """Upper-triangular factors ``P_k`` with ``Sigma_k^-1 = P_k P_k^T``.

    Parameters
    ----------
    covariances : ndarray, shape (n_components, n_dims, n_dims)
        Symmetric positive definite.

    Returns
    -------
    ndarray, shape (n_components, n_dims, n_dims)

    Raises
    ------
    numpy.linalg.LinAlgError
        If a covariance is not positive definite.
    """
    covariances = np.asarray(covariances, float)
    chol = np.linalg.cholesky(covariances)  # lower, Sigma = L L^T
    eye = np.broadcast_to(np.eye(covariances.shape[-1]), covariances.shape)
    inv_lower = np.linalg.solve(chol, eye)  # L^-1, lower
    return inv_lower.transpose(0, 2, 1)  # Sigma^-1 = L^-T L^-1 = P P^T with P = L^-T


def logsumexp_rows(values: np.ndarray) -> np.ndarray:
    """``log sum_k exp(values[i, k])`` per row, shifted by the row maximum.

    Parameters
    ----------
    values : ndarray, shape (n_points, n_components)
        May contain ``-inf`` (but not a row of only ``-inf``).

    Returns
    -------
    ndarray, shape (n_points,)
    """
    shift = np.max(values, axis=1, keepdims=True)
    return shift[:, 0] + np.log(np.sum(np.exp(values - shift), axis=1))


class StackedGMR:
    """Gaussian mixture regression E[x' | x] from a joint GMM on ``[x; x']``.

    Per component k: ``x' = A_k x + b_k`` (the conditional mean), weighted by
    the responsibilities ``h_k(x)`` of the x-marginal, computed from
    log-densities shifted by their maximum (stable far from the data). The
    components are precomputed and stacked so that one matrix product serves
    them all.

    Parameters
    ----------
    weights : ndarray, shape (n_components,)
    means : ndarray, shape (n_components, 2 n_dims)
    covariances : ndarray, shape (n_components, 2 n_dims, 2 n_dims)
    n_dims : int
    """

    def __init__(self, weights, means, covariances, n_dims: int):
        n = n_dims
        cxx = covariances[:, :n, :n]
        gain = np.linalg.solve(cxx, covariances[:, :n, n:]).transpose(0, 2, 1)  # A_k, (K, n, n)
        offset = means[:, n:] - np.einsum("kij,kj->ki", gain, means[:, :n])
        self._stack(weights, means[:, :n], precision_cholesky(cxx), gain, offset)

    @classmethod
    def from_linear(cls, weights, means_x, gains, offsets=None, *, covariances_x
                    ) -> "StackedGMR":
        """The mixture of linear systems ``x' = sum_k h_k(x) (A_k x + b_k)`` given its ``A_k``.

        Parameters
        ----------
        weights : ndarray, shape (n_components,)
        means_x : ndarray, shape (n_components, n_dims)
        gains : ndarray, shape (n_components, n_dims, n_dims)
            The matrices ``A_k``.
        offsets : ndarray, shape (n_components, n_dims), optional
            The vectors ``b_k``; default zero, so that ``x' = 0`` exactly at the origin.
        covariances_x : ndarray, shape (n_components, n_dims, n_dims)
            The x-marginal covariances ``Sigma_x,k``.
        """
        self = cls.__new__(cls)
        self._stack(np.asarray(weights, float), np.asarray(means_x, float),
                    precision_cholesky(covariances_x), np.asarray(gains, float),
                    None if offsets is None else np.asarray(offsets, float))
        return self

    def _stack(self, weights, means_x, prec, gain, offset):
        """Stack the components; ``prec`` from :func:`precision_cholesky` of ``Sigma_x,k``."""
        k, n = prec.shape[:2]
        self.n_dims, self.n_components = n, k
        # log(weight) + log of the Gaussian's normalising constant
        self.log_const = (np.log(weights) + np.log(np.diagonal(prec, axis1=1, axis2=2)).sum(1)
                          - 0.5 * n * np.log(2 * np.pi))
        self.white_w = prec.transpose(1, 0, 2).reshape(n, k * n)  # x @ P_k for all k at once
        self.white_b = np.einsum("ki,kij->kj", means_x, prec).ravel()
        self.gain_w = gain.transpose(2, 0, 1).reshape(n, k * n)  # x @ A_k^T for all k at once
        self.offset = np.zeros(k * n) if offset is None else offset.ravel()

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """Velocities ``(n_points, n_dims)`` at states ``X`` ``(n_points, n_dims)``."""
        N, n, k = len(X), self.n_dims, self.n_components
        white = (X @ self.white_w - self.white_b).reshape(N, k, n)
        log_p = self.log_const - 0.5 * np.einsum("nki,nki->nk", white, white)
        resp = np.exp(log_p - log_p.max(axis=1, keepdims=True))
        resp /= resp.sum(axis=1, keepdims=True)
        local = (X @ self.gain_w + self.offset).reshape(N, k, n)
        return np.einsum("nk,nki->ni", resp, local)

    def jacobian(self, X: np.ndarray) -> np.ndarray:
        """Jacobians ``d x' / d x``, shape ``(n_points, n_dims, n_dims)``, at states ``X``.

        ``sum_k h_k A_k + sum_k (A_k x + b_k) (grad h_k)^T`` with
        ``grad h_k = h_k (grad log p_k - sum_l h_l grad log p_l)`` and
        ``grad log p_k = -P_k P_k^T (x - mu_k)`` (``P_k`` the precision's Cholesky factor).
        """
        N, n, k = len(X), self.n_dims, self.n_components
        white = (X @ self.white_w - self.white_b).reshape(N, k, n)  # P_k^T (x - mu_k)
        log_p = self.log_const - 0.5 * np.einsum("nki,nki->nk", white, white)
        resp = np.exp(log_p - log_p.max(axis=1, keepdims=True))
        resp /= resp.sum(axis=1, keepdims=True)
        local = (X @ self.gain_w + self.offset).reshape(N, k, n)
        prec = self.white_w.reshape(n, k, n).transpose(1, 0, 2)  # (k, n, n): P_k
        gains = self.gain_w.reshape(n, k, n).transpose(1, 2, 0)  # (k, n, n): A_k
        grad_log = -np.einsum("kij,nkj->nki", prec, white)  # (N, k, n)
        grad_log -= np.einsum("nk,nki->ni", resp, grad_log)[:, None, :]
        return (np.einsum("nk,kij->nij", resp, gains)
                + np.einsum("nk,nki,nkj->nij", resp, local, grad_log))


_KERNELS: list = []  # the compiled-field module, imported on first use (it imports numba)


def compiled_kernels():
    """:mod:`.kernels`, imported once (SEDS's and CLF-DM's ``preload`` has a sweep worker
    import it before it forks its jobs)."""
    if not _KERNELS:
        from . import kernels

        _KERNELS.append(kernels)
    return _KERNELS[0]


class CompiledKernels:
    """What SEDS and CLF-DM share around their compiled kernels (a mixin): the fitted arrays
    in the kernels' layout, cached on the model while the fitted objects they come from stay
    the same (a refit rebuilds them) and never pickled, and the check of the states a kernel
    is called on."""

    #: whether one state of shape (n_dims,) is taken as one row (else only (n_points, n_dims))
    one_state_as_row: ClassVar[bool] = False

    def _kernel_arrays(self, sources: tuple, build) -> tuple:
        """``build()``, computed again only when one of ``sources`` (the fitted objects it
        reads) is no longer the object it was built from."""
        cached = self.__dict__.get("_kernel_args")
        if cached is None or len(cached[0]) != len(sources) or any(
                a is not b for a, b in zip(cached[0], sources)):
            cached = self._kernel_args = (sources, build())
        return cached[1]

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("_kernel_args", None)  # derived from the fitted objects, rebuilt on first use
        return state

    def _states(self, X: np.ndarray) -> np.ndarray:
        """``X`` as float states of the fitted dimension, shape (n_points, n_dims)."""
        self._check_fitted()
        X = np.asarray(X, float)
        if self.one_state_as_row:
            X = np.atleast_2d(X)
        if X.ndim != 2 or X.shape[1] != self.gmr_.n_dims:
            raise ValueError(f"X must have shape (n_points, {self.gmr_.n_dims}), got {X.shape}")
        return X
