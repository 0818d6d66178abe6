"""The least-squares loss ``sum_i int ||f(x_p(t)) - x_p'(t)||^2 dt``, kept as a triangular factor.

Integrated exactly by Gauss-Legendre quadrature (the integrand is a polynomial
of degree ``2 d p`` on each piece); VF-P minimises it by least squares, CVF-P
hands it to the SOS program as a conic objective in whitened coefficients.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .basis import MonomialBasis
from .paths import PiecewisePolynomialPath

#: singular values of the loss factor below this fraction of the largest are floored
#: there when the coefficients are whitened for the SOS program (conditioning only)
WHITENING_FLOOR = 1e-3


@dataclass(frozen=True)
class QuadraticLoss:
    """``L(C) = ||R11 C - R12||_F^2 + residual = sum_i int ||C^T z(x_p) - x_p'||^2 dt``.

    Attributes
    ----------
    R11 : ndarray, shape (n_terms, n_terms)
    R12 : ndarray, shape (n_terms, n_dims)
    residual : float
        The part no field can remove.
    duration : float
        Total time of all paths (to report a mean squared error).
    n_nodes : int
        Gauss-Legendre nodes per piece (exact up to degree ``2 n_nodes - 1``).
    """

    R11: np.ndarray
    R12: np.ndarray
    residual: float
    duration: float
    n_nodes: int

    @classmethod
    def from_paths(cls, basis: MonomialBasis, paths: Sequence[PiecewisePolynomialPath],
                   n_nodes: int | None = None) -> "QuadraticLoss":
        """Exact quadrature: ``z(x_p(t))`` has degree ``d p`` in t, the integrand ``2 d p``."""
        p = max(path.degree for path in paths)
        n_nodes = n_nodes or basis.degree * p + 1
        u, w = np.polynomial.legendre.leggauss(n_nodes)
        blocks = []
        for path in paths:
            x, xdot = path.local(u)
            sqrt_w = np.sqrt(0.5 * path.widths[:, None] * w[None, :]).reshape(-1, 1)
            Z = basis.evaluate(x.reshape(-1, path.n_dims))
            blocks.append(sqrt_w * np.hstack([Z, xdot.reshape(-1, path.n_dims)]))
        s = basis.n_terms
        R = np.linalg.qr(np.vstack(blocks), mode="r")
        R = np.vstack([R, np.zeros((max(0, R.shape[1] - R.shape[0]), R.shape[1]))])
        duration = float(sum(path.breaks[-1] - path.breaks[0] for path in paths))
        return cls(R[:s, :s], R[:s, s:], float(np.sum(R[s:, s:] ** 2)), duration, n_nodes)

    def value(self, coef: np.ndarray) -> float:
        return float(np.sum((self.R11 @ coef - self.R12) ** 2) + self.residual)

    def with_ridge(self, ridge: float) -> "QuadraticLoss":
        """The loss plus ``ridge * duration * ||C||_F^2`` (a tie-break where data leave C free)."""
        if not ridge:
            return self
        s = self.R11.shape[0]
        stacked = np.block([[self.R11, self.R12],
                            [np.sqrt(ridge * self.duration) * np.eye(s), np.zeros_like(self.R12)]])
        R = np.linalg.qr(stacked, mode="r")
        return QuadraticLoss(R[:s, :s], R[:s, s:], self.residual + float(np.sum(R[s:, s:] ** 2)),
                             self.duration, self.n_nodes)

    def least_squares(self) -> tuple[np.ndarray, dict]:
        """The minimum-norm minimiser (numpy ``lstsq``, default cut-off) and its rank."""
        coef, _, rank, sv = np.linalg.lstsq(self.R11, self.R12, rcond=None)
        return coef, {"solver": "numpy.linalg.lstsq", "rank": int(rank),
                      "n_terms": int(self.R11.shape[0]),
                      "condition": float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")}

    def whitening(self, floor: float | None = None) -> np.ndarray:
        """``T`` such that ``C = T Y`` has a loss Hessian with eigenvalues ``<= 1``.

        ``T = V diag(1 / max(s, floor s_max))`` from the SVD ``R11 = U S V'``: an
        invertible change of variables that only improves conditioning.
        """
        floor = WHITENING_FLOOR if floor is None else floor
        _, sv, Vt = np.linalg.svd(self.R11)
        top = sv[0] if sv.size and sv[0] > 0 else 1.0
        return Vt.T / np.maximum(sv, floor * top)

    def transformed(self, T: np.ndarray) -> "QuadraticLoss":
        """The same loss in coefficients ``Y`` with ``C = T Y``."""
        return QuadraticLoss(self.R11 @ T, self.R12, self.residual, self.duration, self.n_nodes)

    def conic_objective(self) -> tuple[np.ndarray, np.ndarray, float]:
        """``(P, q, const)`` with ``L / duration = 1/2 x'Px + q'x + const``, ``x = C.ravel()``."""
        n = self.R12.shape[1]
        G = self.R11.T @ self.R11 / self.duration
        P = 2.0 * np.kron(G, np.eye(n))
        q = -2.0 * (self.R11.T @ self.R12).ravel() / self.duration
        const = (float(np.sum(self.R12 ** 2)) + self.residual) / self.duration
        return P, q, const
