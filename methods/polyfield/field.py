"""The polynomial field ``f(x) = L g(x / L)``, its Jacobian and the bounds the tube needs.

``g_a = sum_k C[k, a] z_k`` over the monomials :mod:`.basis` lists, ``L`` a
uniform scale; the Jacobian ``J_f(x) = J_g(x / L)`` does not depend on it, so
neither does contraction with a constant metric.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .basis import MonomialBasis, all_monomials, monomial_tables


@dataclass(frozen=True)
class PolynomialField:
    """``f(x) = scale * C^T z(x / scale)``.

    Attributes
    ----------
    exponents : ndarray, shape (n_terms, n_dims)
    coef : ndarray, shape (n_terms, n_dims)
        ``C``, in scaled units (``x / scale``, time unchanged).
    scale : float
        The uniform spatial scale ``L``.
    """

    exponents: np.ndarray
    coef: np.ndarray
    scale: float = 1.0

    @property
    def basis(self) -> MonomialBasis:
        return MonomialBasis(self.exponents)

    @property
    def n_dims(self) -> int:
        return self.exponents.shape[1]

    @property
    def degree(self) -> int:
        return self.basis.degree

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """Velocities ``(N, n_dims)`` at states ``(N, n_dims)``."""
        X = np.asarray(X, float)
        degree, coef = self._evaluation_data
        return self.scale * (all_monomials(X / self.scale, degree) @ coef)

    @cached_property
    def _evaluation_data(self) -> tuple[int, np.ndarray]:
        # Computed once per field: the integrator calls the field ~1e3-1e5 times a rollout.
        return self.degree, self._full_coef()

    def _full_coef(self) -> np.ndarray:
        """``C`` over all monomials of degree <= d, shape (n_all, n_dims)."""
        full = np.zeros((len(monomial_tables(self.n_dims, self.degree)["parent"]), self.n_dims))
        full[self.basis._columns()] = self.coef
        return full

    def _derivative_coef(self, coef_full: np.ndarray, degree: int) -> np.ndarray:
        """Coefficients of ``d p_c / dx_j`` over monomials of degree <= degree - 1.

        Parameters
        ----------
        coef_full : ndarray, shape (n_all(degree), ...)

        Returns
        -------
        ndarray, shape (n_all(degree - 1), ..., n_dims)
        """
        tables = monomial_tables(self.n_dims, max(degree, 1))
        n_low = len(monomial_tables(self.n_dims, max(degree - 1, 0))["parent"])
        E, lower = tables["exponents"], tables["lower"]
        out = np.zeros((n_low,) + coef_full.shape[1:] + (self.n_dims,))
        for j in range(self.n_dims):
            has = np.flatnonzero(E[: len(coef_full), j] > 0)
            np.add.at(out[..., j], lower[has, j],
                      coef_full[has] * E[has, j].reshape((-1,) + (1,) * (coef_full.ndim - 1)))
        return out

    def jacobian(self, X: np.ndarray) -> np.ndarray:
        """``J_f(x)[a, b] = d f_a / d x_b``, shape (N, n_dims, n_dims)."""
        n, d = self.n_dims, self.degree
        if d == 0:
            return np.zeros((len(X), n, n))
        W = self._jacobian_coef
        Z = all_monomials(np.asarray(X, float) / self.scale, d - 1)
        return (Z @ W).reshape(-1, n, n)

    @cached_property
    def _jacobian_coef(self) -> np.ndarray:
        # once per field: the integrator's stiff fallback asks for Jacobians during a rollout
        W = self._derivative_coef(self._full_coef(), self.degree)  # (n_low, a, b)
        return W.reshape(len(W), self.n_dims * self.n_dims)

    def with_coef(self, coef: np.ndarray) -> "PolynomialField":
        return PolynomialField(self.exponents, np.asarray(coef, float), self.scale)

    def sym_jacobian_gradient_coef(self, metric: np.ndarray) -> np.ndarray:
        """Coefficients of ``d/dx_e sym(M J_g)_ij`` (scaled units), shape (n_all(d-2), n, n, n)."""
        d = self.degree
        if d < 2:
            return np.zeros((1, self.n_dims, self.n_dims, self.n_dims))
        J = self._derivative_coef(self._full_coef(), d)  # (terms, c, j) of d f_c / dx_j
        H = self._derivative_coef(J, d - 1)  # (terms, c, j, e)
        MH = np.einsum("ic,tcje->tije", metric, H)
        return 0.5 * (MH + MH.transpose(0, 2, 1, 3))

    def sym_jacobian_gradient_bound(self, radius: np.ndarray, metric: np.ndarray,
                                    gradient_coef: np.ndarray | None = None) -> float:
        """An upper bound on ``K = max_ij sup ||grad_x sym(M J_f(x))_ij||_2`` on a box.

        The box is ``|x_i| <= radius_i`` (original units). Each partial derivative
        is a polynomial bounded by the sum of ``|coefficient| * radius^exponent``;
        conservative but rigorous.
        """
        G = self.sym_jacobian_gradient_coef(metric) if gradient_coef is None else gradient_coef
        E = monomial_tables(self.n_dims, max(self.degree - 2, 0))["exponents"]
        r = np.asarray(radius, float) / self.scale
        monomial_max = np.prod(r[None, :] ** E, axis=1)  # (terms,)
        bound_e = np.einsum("t,tije->ije", monomial_max, np.abs(G))
        return float(np.sqrt((bound_e ** 2).sum(axis=2)).max() / self.scale)
