"""Polynomial vector fields learned from piecewise-polynomial demonstration paths.

The machinery of VF-P and CVF-P (El Khadir, Varley and Sindhwani, "Teleoperator
Imitation with Continuous-time Safety", RSS 2019, Sections III-IV):

- :class:`MonomialBasis`: the monomials of degree ``<= d`` in ``n`` variables,
  evaluated with their Jacobian on batches ``(N, n)``;
- :class:`PolynomialField`: ``f(x) = L g(x / L)`` with ``g_a = sum_k C[k, a] z_k``
  (``L`` a uniform scale; the Jacobian ``J_f(x) = J_g(x / L)`` does not depend on
  it, so neither does contraction with a constant metric);
- :class:`PiecewisePolynomialPath`: each demonstration approximated in time by
  a least-squares spline, stored piece by piece in Chebyshev form on
  ``u in [-1, 1]``;
- :class:`QuadraticLoss`: the loss ``sum_i int ||f(x_p(t)) - x_p'(t)||^2 dt``,
  integrated exactly by Gauss-Legendre quadrature (the integrand is a
  polynomial of degree ``2 d p`` on each piece), kept as a triangular factor;
- :func:`contraction_maps`: the constraint ``-sym(M J_f(x_p)) - tau M`` at the
  SOS nodes of every piece, linear in the coefficients;
- :func:`contraction_certificate`: everything the fit reports about contraction
  (SOS identity and Gram checks from :mod:`lfdbench.sos`, dense eigenvalue
  samples, the tube radius of the paper's Proposition 1 and an empirical one);
- :class:`PolynomialVectorField`: the estimator both plugins share. VF-P is
  this class with the constraint off (least squares on the same loss factor),
  CVF-P with it on (the SOS program of :mod:`lfdbench.sos`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property, lru_cache
from itertools import combinations_with_replacement
from typing import Any, ClassVar, Sequence

import numpy as np
from numpy.polynomial import chebyshev as cheb
from scipy.interpolate import make_lsq_spline

from . import sos
from .demos import Demonstration, validate_demos
from .errors import ConfigError, FitFailed, InvalidDemonstrationError
from .method import Method

#: most pieces per demonstration the adaptive path fit makes
MAX_PIECES = 64
#: singular values of the loss factor below this fraction of the largest are floored
#: there when the coefficients are whitened for the SOS program (conditioning only)
WHITENING_FLOOR = 1e-3
#: a CVF-P certificate is accepted if its certified rate is at least (1 - this) tau
RATE_TOLERANCE = 1e-3
#: dense points per piece for the eigenvalue samples along fitted paths
SAMPLES_PER_PIECE = 32
#: empirical tube: points per demonstration path, directions, radii (fractions of the extent)
TUBE_POINTS_PER_PATH = 100
TUBE_RADII = np.geomspace(1e-3, 1.0, 31)


# -- monomials ---------------------------------------------------------------------------------
@lru_cache(maxsize=None)
def monomial_exponents(n_dims: int, degree: int, include_constant: bool = True) -> np.ndarray:
    """Exponents of the monomials of degree ``<= degree`` in ``n_dims`` variables.

    Returns
    -------
    ndarray, shape (n_terms, n_dims)
        Graded order (degree 0, then 1, ...), lexicographic within a degree.
    """
    rows = []
    for deg in range(0 if include_constant else 1, degree + 1):
        for combo in combinations_with_replacement(range(n_dims), deg):
            e = np.zeros(n_dims, dtype=int)
            for i in combo:
                e[i] += 1
            rows.append(e)
    out = np.array(rows, dtype=int).reshape(-1, n_dims)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=None)
def _monomial_tables(n_dims: int, degree: int) -> dict:
    """Index tables over all monomials of degree <= ``degree`` (constant included).

    ``parent[k], var[k]``: ``z_k = z_parent * x_var`` (graded order makes the
    parent come first); ``lower[k, j]``: index of ``z_k / x_j`` (0 where
    ``E[k, j] = 0``, and then multiplied by the exponent 0).
    """
    E = monomial_exponents(n_dims, degree, True)
    index = {tuple(e): k for k, e in enumerate(E)}
    parent = np.zeros(len(E), dtype=int)
    var = np.zeros(len(E), dtype=int)
    lower = np.zeros(E.shape, dtype=int)
    for k, e in enumerate(E):
        for j in range(n_dims):
            if e[j] > 0:
                down = e.copy()
                down[j] -= 1
                lower[k, j] = index[tuple(down)]
        if k:
            var[k] = int(np.flatnonzero(e)[0])
            parent[k] = lower[k, var[k]]
    return {"exponents": E, "index": index, "parent": parent, "var": var, "lower": lower}


def _all_monomials(X: np.ndarray, degree: int) -> np.ndarray:
    """Every monomial of degree <= ``degree`` at ``X`` (N, n), shape (N, n_all), graded order."""
    E = _monomial_tables(X.shape[1], degree)["exponents"]
    # powers[j, k] = x_j ** k by repeated products, then one gather-and-multiply per variable
    powers = np.empty((X.shape[1], degree + 1, X.shape[0]))
    powers[:, 0] = 1.0
    for k in range(1, degree + 1):
        np.multiply(powers[:, k - 1], X.T, out=powers[:, k])
    Z = powers[0, E[:, 0]]
    for j in range(1, X.shape[1]):
        Z = Z * powers[j, E[:, j]]
    return Z.T


class MonomialBasis:
    """The monomials ``z_k(x) = prod_i x_i^{E[k, i]}``.

    Parameters
    ----------
    exponents : ndarray, shape (n_terms, n_dims)
        A subset of the graded monomials (e.g. without the constant).
    """

    def __init__(self, exponents: np.ndarray):
        self.exponents = np.asarray(exponents, dtype=int)

    @classmethod
    def of_degree(cls, n_dims: int, degree: int, include_constant: bool = True) -> "MonomialBasis":
        return cls(monomial_exponents(n_dims, degree, include_constant))

    @property
    def n_terms(self) -> int:
        return self.exponents.shape[0]

    @property
    def n_dims(self) -> int:
        return self.exponents.shape[1]

    @property
    def degree(self) -> int:
        return int(self.exponents.sum(axis=1).max(initial=0))

    def _columns(self) -> np.ndarray:
        """Positions of these monomials among all of degree <= ``degree``."""
        index = _monomial_tables(self.n_dims, self.degree)["index"]
        return np.array([index[tuple(e)] for e in self.exponents], dtype=int)

    def evaluate(self, X: np.ndarray) -> np.ndarray:
        """``z(x)`` at a batch of points: ``(N, n_dims)`` -> ``(N, n_terms)``."""
        X = np.asarray(X, float)
        return _all_monomials(X, self.degree)[:, self._columns()]

    def jacobian(self, X: np.ndarray) -> np.ndarray:
        """``dz_k / dx_j``: ``(N, n_dims)`` -> ``(N, n_terms, n_dims)``."""
        X = np.asarray(X, float)
        tables = _monomial_tables(self.n_dims, max(self.degree, 1))
        cols = self._columns()
        Z = _all_monomials(X, max(self.degree - 1, 0))
        return Z[:, tables["lower"][cols]] * self.exponents


# -- the field ---------------------------------------------------------------------------------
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
        return self.scale * (_all_monomials(X / self.scale, degree) @ coef)

    @cached_property
    def _evaluation_data(self) -> tuple[int, np.ndarray]:
        # Computed once per field: the integrator calls the field ~1e3-1e5 times a rollout.
        return self.degree, self._full_coef()

    def _full_coef(self) -> np.ndarray:
        """``C`` over all monomials of degree <= d, shape (n_all, n_dims)."""
        full = np.zeros((len(_monomial_tables(self.n_dims, self.degree)["parent"]), self.n_dims))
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
        tables = _monomial_tables(self.n_dims, max(degree, 1))
        n_low = len(_monomial_tables(self.n_dims, max(degree - 1, 0))["parent"])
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
        W = self._derivative_coef(self._full_coef(), d)  # (n_low, a, b)
        Z = _all_monomials(np.asarray(X, float) / self.scale, d - 1)
        return (Z @ W.reshape(len(W), n * n)).reshape(-1, n, n)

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
        E = _monomial_tables(self.n_dims, max(self.degree - 2, 0))["exponents"]
        r = np.asarray(radius, float) / self.scale
        monomial_max = np.prod(r[None, :] ** E, axis=1)  # (terms,)
        bound_e = np.einsum("t,tije->ije", monomial_max, np.abs(G))
        return float(np.sqrt((bound_e ** 2).sum(axis=2)).max() / self.scale)


# -- paths -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PiecewisePolynomialPath:
    """A path ``x_p(t)`` made of polynomial pieces in Chebyshev form.

    On piece ``k``, ``t in [breaks[k], breaks[k + 1]]`` maps to
    ``u = 2 (t - breaks[k]) / h_k - 1 in [-1, 1]`` and
    ``x_p = sum_j coef[k, j] T_j(u)``.

    Attributes
    ----------
    breaks : ndarray, shape (n_pieces + 1,)
    coef : ndarray, shape (n_pieces, degree + 1, n_dims)
    """

    breaks: np.ndarray
    coef: np.ndarray

    @property
    def n_pieces(self) -> int:
        return self.coef.shape[0]

    @property
    def degree(self) -> int:
        return self.coef.shape[1] - 1

    @property
    def n_dims(self) -> int:
        return self.coef.shape[2]

    @property
    def widths(self) -> np.ndarray:
        return np.diff(self.breaks)

    @classmethod
    def fit(cls, t: np.ndarray, x: np.ndarray, degree: int, breaks: np.ndarray | int
            ) -> "PiecewisePolynomialPath":
        """Least-squares spline of ``degree`` (continuity ``C^{degree - 1}``).

        Parameters
        ----------
        t : ndarray, shape (n_steps,)
        x : ndarray, shape (n_steps, n_dims)
        breaks : ndarray, shape (n_pieces + 1,), or int
            Piece boundaries from ``t[0]`` to ``t[-1]``, or a number of equal pieces.
        """
        t = np.asarray(t, float)
        if np.isscalar(breaks):
            breaks = np.linspace(t[0], t[-1], int(breaks) + 1)
        breaks = np.asarray(breaks, float)
        knots = np.r_[[t[0]] * (degree + 1), breaks[1:-1], [t[-1]] * (degree + 1)]
        spline = make_lsq_spline(t, np.asarray(x, float), knots, k=degree)
        nodes = np.cos(np.pi * (np.arange(degree + 1) + 0.5) / (degree + 1))
        h = np.diff(breaks)
        tt = breaks[:-1, None] + 0.5 * h[:, None] * (nodes[None, :] + 1.0)  # (P, p + 1)
        values = spline(tt.ravel()).reshape(len(h), degree + 1, -1)
        inv = np.linalg.inv(cheb.chebvander(nodes, degree))  # values -> coefficients
        return cls(breaks, np.einsum("jq,pqn->pjn", inv, values))

    def piece_of(self, t: np.ndarray) -> np.ndarray:
        """Index of the piece holding each time, shape (N,)."""
        k = np.searchsorted(self.breaks, np.asarray(t, float), side="right") - 1
        return np.clip(k, 0, self.n_pieces - 1)

    def local(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (d/dt) at local points ``u`` of every piece.

        Returns
        -------
        x, xdot : ndarray, shape (n_pieces, len(u), n_dims)
        """
        u = np.asarray(u, float)
        V = cheb.chebvander(u, self.degree)  # (len(u), p + 1)
        x = np.einsum("uj,pjn->pun", V, self.coef)
        if self.degree == 0:
            return x, np.zeros_like(x)
        dcoef = cheb.chebder(self.coef, axis=1)  # (P, p, n), d/du
        dV = cheb.chebvander(u, self.degree - 1)
        xdot = np.einsum("uj,pjn->pun", dV, dcoef) * (2.0 / self.widths)[:, None, None]
        return x, xdot

    def evaluate(self, t: np.ndarray, derivative: bool = False) -> np.ndarray:
        """``x_p(t)`` (or ``x_p'(t)``) at times ``(N,)`` -> ``(N, n_dims)``."""
        t = np.asarray(t, float)
        k = self.piece_of(t)
        u = 2.0 * (t - self.breaks[k]) / self.widths[k] - 1.0
        if not derivative:
            return np.einsum("nj,njd->nd", cheb.chebvander(u, self.degree), self.coef[k])
        if self.degree == 0:
            return np.zeros((len(t), self.n_dims))
        dcoef = cheb.chebder(self.coef, axis=1)[k]
        return np.einsum("nj,njd->nd", cheb.chebvander(u, self.degree - 1), dcoef) * \
            (2.0 / self.widths[k])[:, None]

    def scaled(self, factor: float) -> "PiecewisePolynomialPath":
        """The path ``factor * x_p(t)`` (time unchanged)."""
        return PiecewisePolynomialPath(self.breaks, self.coef * factor)

    def dense(self, per_piece: int = SAMPLES_PER_PIECE) -> np.ndarray:
        """Points along the path, ``per_piece`` per piece incl. ends, shape (N, n_dims)."""
        x, _ = self.local(np.linspace(-1.0, 1.0, per_piece))
        return x.reshape(-1, self.n_dims)


def fit_demo_path(demo: Demonstration, degree: int, n_pieces: int | None, tol: float
                  ) -> tuple[PiecewisePolynomialPath, dict]:
    """Approximate one demonstration by a piecewise-polynomial path.

    With ``n_pieces=None`` the breaks adapt: starting from one piece, every
    piece whose largest position error exceeds ``tol`` (data units) is halved
    in time, until none does or another split would leave a piece with fewer
    than ``2 (degree + 1)`` samples or make more than :data:`MAX_PIECES`.

    Returns
    -------
    path : PiecewisePolynomialPath
    info : dict
        ``n_pieces``, ``max_error``, ``rms_error`` (positions), ``velocity_rms_error``
        (against the recorded velocities), ``tolerance_met``.
    """
    t, x = demo.t, demo.x
    if demo.n_steps < (n_pieces or 1) * (degree + 1):
        raise InvalidDemonstrationError(
            f"demonstration {demo.name!r} has {demo.n_steps} samples; a path of "
            f"{n_pieces or 1} piece(s) of degree {degree} needs at least "
            f"{(n_pieces or 1) * (degree + 1)}")
    breaks = np.linspace(t[0], t[-1], (n_pieces or 1) + 1)
    min_samples = 2 * (degree + 1)
    while True:
        path = PiecewisePolynomialPath.fit(t, x, degree, breaks)
        err = np.linalg.norm(path.evaluate(t) - x, axis=1)
        if n_pieces is not None:
            break
        piece = path.piece_of(t)
        piece_err = np.zeros(path.n_pieces)
        np.maximum.at(piece_err, piece, err)
        split = np.flatnonzero(piece_err > tol)
        split = split[np.bincount(piece, minlength=path.n_pieces)[split] >= 2 * min_samples]
        if split.size == 0 or path.n_pieces + split.size > MAX_PIECES:
            break
        breaks = np.sort(np.r_[breaks, 0.5 * (breaks[split] + breaks[split + 1])])
    v_err = np.linalg.norm(path.evaluate(t, derivative=True) - demo.xdot, axis=1)
    return path, {"name": demo.name, "n_pieces": int(path.n_pieces), "max_error": float(err.max()),
                  "rms_error": float(np.sqrt(np.mean(err ** 2))),
                  "velocity_rms_error": float(np.sqrt(np.mean(v_err ** 2))),
                  "tolerance_met": bool(err.max() <= tol)}


# -- loss --------------------------------------------------------------------------------------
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


# -- contraction -------------------------------------------------------------------------------
def path_degree_bound(field_degree: int, path_degree: int) -> int:
    """Degree in t of ``J_f(x_p(t))``: ``(d - 1) p`` (0 for ``d <= 1``)."""
    return max(field_degree - 1, 0) * path_degree


def contraction_maps(basis: MonomialBasis, paths: Sequence[PiecewisePolynomialPath],
                     metric: np.ndarray, tau: float, nodes: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``vech(-sym(M J_f(x_p(u_j))) - tau M)`` as a linear map of ``C.ravel()``.

    Returns
    -------
    maps : ndarray, shape (n_pieces_total, len(nodes) * n (n + 1) / 2, n_terms * n)
    offset : ndarray, shape (n_pieces_total, len(nodes) * n (n + 1) / 2)
    """
    n = basis.n_dims
    a, b = sos.vech_pairs(n)
    x = np.concatenate([path.local(nodes)[0] for path in paths])  # (P, n_nodes, n)
    n_pieces = x.shape[0]
    dz = basis.jacobian(x.reshape(-1, n)).reshape(n_pieces, len(nodes), basis.n_terms, n)
    # coefficient of C[k, c] in (M J)_ab is M[a, c] dz[k, b]
    MJ = np.einsum("ac,pukb->puabkc", metric, dz)
    lin = -0.5 * (MJ + MJ.transpose(0, 1, 3, 2, 4, 5))[:, :, a, b]  # (P, nodes, vech, k, c)
    maps = lin.reshape(n_pieces, len(nodes) * len(a), basis.n_terms * n)
    offset = np.tile(-tau * metric[a, b], (n_pieces, len(nodes)))
    return maps, offset


def contraction_matrices(jac: np.ndarray, metric: np.ndarray, tau: float) -> np.ndarray:
    """``sym(M J) + tau M`` (constant M, so ``M' = 0``), shape (N, n, n)."""
    n = jac.shape[-1]
    identity = metric.shape == (n, n) and np.array_equal(metric, np.eye(n))
    MJ = jac if identity else np.einsum("ac,ncb->nab", metric, jac)
    return 0.5 * (MJ + MJ.transpose(0, 2, 1)) + tau * metric


def contraction_rates(jac: np.ndarray, metric: np.ndarray) -> np.ndarray:
    """Largest ``r`` with ``-sym(M J) >= r M`` at each point, shape (N,)."""
    Linv = np.linalg.inv(np.linalg.cholesky(metric))
    S = contraction_matrices(jac, metric, 0.0)
    return -largest_eigenvalues(Linv @ S @ Linv.T)


def largest_eigenvalues(S: np.ndarray) -> np.ndarray:
    """``lambda_max`` of symmetric matrices ``(N, n, n)``; closed form for ``n = 2``."""
    if S.shape[-1] == 2:
        mean = 0.5 * (S[:, 0, 0] + S[:, 1, 1])
        return mean + np.hypot(0.5 * (S[:, 0, 0] - S[:, 1, 1]), S[:, 0, 1])
    return np.linalg.eigvalsh(S)[:, -1]


def any_positive_eigenvalue(S: np.ndarray) -> bool:
    """Whether some matrix of ``S`` ``(N, n, n)`` has an eigenvalue > 0.

    Gershgorin discs (``lambda_max <= max_i S_ii + sum_j |S_ij|``) clear most
    matrices; a Cholesky factorisation of ``-S`` clears the rest at once when
    all are negative definite; only otherwise are eigenvalues computed.
    """
    if S.shape[-1] == 2:
        return bool(largest_eigenvalues(S).max(initial=-np.inf) > 0.0)
    diag = np.diagonal(S, axis1=1, axis2=2)
    disc = (diag + np.abs(S).sum(axis=2) - np.abs(diag)).max(axis=1)
    unsure = S[disc > 0.0]
    if unsure.size == 0:
        return False
    try:
        np.linalg.cholesky(-unsure)
        return False
    except np.linalg.LinAlgError:
        return bool(largest_eigenvalues(unsure).max() > 0.0)


def max_eigenvalue(field: PolynomialField, X: np.ndarray, metric: np.ndarray, tau: float
                   ) -> np.ndarray:
    """``lambda_max(sym(M J_f(x)) + tau M)`` at points ``(N, n)``, shape (N,)."""
    return largest_eigenvalues(contraction_matrices(field.jacobian(X), metric, tau))


def empirical_tube_radius(field: PolynomialField, centres: np.ndarray, metric: np.ndarray,
                          rate: float, extent: float, seed: int = 0) -> dict:
    """Largest sampled radius around ``centres`` with no violation of ``rate``-contraction.

    Points ``centre + r v`` for unit directions ``v`` (16 angles in 2-D; else
    the ``2n`` axis directions and ``2n`` random ones) are checked for
    ``lambda_max(sym(M J) + rate M) <= 0`` at radii ``TUBE_RADII * extent``,
    smallest first; the answer is the last radius before the first violation.
    """
    n = centres.shape[1]
    if n == 2:
        ang = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
        dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    else:
        rnd = np.random.default_rng(seed).standard_normal((2 * n, n))
        dirs = np.vstack([np.eye(n), -np.eye(n), rnd / np.linalg.norm(rnd, axis=1, keepdims=True)])
    radius, violated_at = 0.0, None
    for r in TUBE_RADII * extent:
        X = (centres[:, None, :] + r * dirs[None, :, :]).reshape(-1, n)
        if any_positive_eigenvalue(contraction_matrices(field.jacobian(X), metric, rate)):
            violated_at = float(r)
            break
        radius = float(r)
    return {"radius": radius, "first_violation_radius": violated_at,
            "capped": violated_at is None, "rate": float(rate), "n_centres": int(len(centres)),
            "n_directions": int(len(dirs)), "n_radii": int(len(TUBE_RADII))}


def proposition1_radius(field: PolynomialField, points: np.ndarray, metric: np.ndarray,
                        rate: float, extent: float, seed: int = 0) -> dict:
    """The tube of the paper's Proposition 1, ``epsilon = rate c / (2 n K)``.

    ``c = lambda_min(M)``; ``K`` bounds ``|grad sym(M J)_ij|`` on the box
    ``Omega`` = bounding box of ``points`` grown by a margin ``r``. The tube is
    only certified inside Omega, so the radius is ``max_r min(epsilon(r), r)``
    over the margins ``TUBE_RADII * extent``. ``K`` is the rigorous coefficient
    bound of :meth:`PolynomialField.sym_jacobian_gradient_bound` (on the
    origin-centred box containing Omega); ``epsilon_sampled_K`` uses ``K``
    estimated from 2000 random points of Omega instead (not a bound).
    """
    n = points.shape[1]
    c = float(np.linalg.eigvalsh(metric)[0])
    lo, hi = points.min(axis=0), points.max(axis=0)
    best = {"epsilon": 0.0, "margin": None, "K": None}
    gradient_coef = field.sym_jacobian_gradient_coef(metric)
    for r in TUBE_RADII * extent:
        radius = np.maximum(np.abs(lo - r), np.abs(hi + r))
        K = field.sym_jacobian_gradient_bound(radius, metric, gradient_coef)
        eps = rate * c / (2.0 * n * K) if K > 0 else np.inf
        if min(eps, r) > best["epsilon"]:
            best = {"epsilon": float(min(eps, r)), "margin": float(r), "K": float(K)}
    sampled = None
    if best["margin"] is not None:
        r = best["margin"]
        X = np.random.default_rng(seed).uniform(lo - r, hi + r, size=(2000, n))
        K_sampled = _sampled_K(field, X, metric)
        sampled = rate * c / (2.0 * n * K_sampled) if K_sampled > 0 else None
    # a constant Jacobian (K = 0) contracts everywhere: the radius is only capped by the margins
    return {"epsilon": best["epsilon"], "K_bound": best["K"], "box_margin": best["margin"],
            "capped": best["K"] == 0.0, "c": c, "rate": float(rate),
            "epsilon_sampled_K": sampled}


def _sampled_K(field: PolynomialField, X: np.ndarray, metric: np.ndarray, h: float = 1e-6) -> float:
    """``max_ij max_x ||grad sym(M J)_ij||`` by central differences at ``X``."""
    n = X.shape[1]
    step = h * field.scale
    grads = np.stack([(contraction_matrices(field.jacobian(X + step * e), metric, 0.0) -
                       contraction_matrices(field.jacobian(X - step * e), metric, 0.0)) / (2 * step)
                      for e in np.eye(n)], axis=-1)  # (N, n, n, n)
    return float(np.sqrt((grads ** 2).sum(axis=-1)).max())


def contraction_certificate(field: PolynomialField, paths: Sequence[PiecewisePolynomialPath],
                            demos: Sequence[Demonstration], metric: np.ndarray, tau: float, *,
                            required: bool, sos_check: dict | None = None,
                            sos_tau: float | None = None) -> dict:
    """Everything about contraction of ``field`` along ``paths`` (original units).

    Parameters
    ----------
    field : PolynomialField
    paths : sequence of PiecewisePolynomialPath
        The fitted paths, in data units.
    demos : sequence of Demonstration
        The raw samples.
    metric : ndarray, shape (n, n)
    tau : float
        Rate the eigenvalue samples refer to (0 for VF-P: plain contraction).
    required : bool
        Whether the method promises contraction (CVF-P); if not, ``verified``
        is None and ``applicable`` False.
    sos_check : dict, optional
        Result of :func:`lfdbench.sos.check_interval_certificate`.
    sos_tau : float, optional
        The rate the SOS check's matrices subtract (the rate solved for, which
        a ``tau_margin`` puts above ``tau``); default ``tau``.
    """
    path_pts = np.vstack([p.dense() for p in paths])
    raw_pts = np.vstack([d.x for d in demos])
    extent = float(np.abs(raw_pts).max()) or 1.0
    J_path, J_raw = field.jacobian(path_pts), field.jacobian(raw_pts)
    rate_path = contraction_rates(J_path, metric)
    rate_raw = contraction_rates(J_raw, metric)

    def max_eig(J, rate):
        return float(largest_eigenvalues(contraction_matrices(J, metric, rate)).max())

    out: dict[str, Any] = {
        "applicable": bool(required), "tau": float(tau),
        "metric_min_eig": float(np.linalg.eigvalsh(metric)[0]),
        "max_eig_path": max_eig(J_path, tau), "max_eig_samples": max_eig(J_raw, tau),
        "max_eig_samples_half_tau": max_eig(J_raw, tau / 2),
        "min_rate_path": float(rate_path.min()), "min_rate_samples": float(rate_raw.min()),
        "contracting_along_paths": bool(rate_path.min() > 0),
        "contracting_along_samples": bool(rate_raw.min() > 0),
        "n_path_points": int(len(path_pts)), "n_sample_points": int(len(raw_pts)),
    }
    rate = tau
    if sos_check is not None:
        lower = min(sos_check["lambda_min_lower_bound"])
        certified = (tau if sos_tau is None else sos_tau) + min(lower, 0.0) / out["metric_min_eig"]
        out["sos"] = sos_check
        out["certified_rate"] = float(certified)
        rate = certified
    centres = np.vstack([p.dense(max(2, TUBE_POINTS_PER_PATH // p.n_pieces)) for p in paths])
    if rate > 0:
        out["tube_proposition1"] = proposition1_radius(field, path_pts, metric, rate, extent)
        out["tube_empirical"] = empirical_tube_radius(field, centres, metric, rate / 2, extent)
    else:
        out["tube_proposition1"] = None
        out["tube_empirical"] = empirical_tube_radius(field, centres, metric, 0.0, extent)
    if required:
        out["verified"] = bool(sos_check is not None and
                               out["certified_rate"] >= (1.0 - RATE_TOLERANCE) * tau and
                               out["max_eig_path"] <= RATE_TOLERANCE * tau)
    else:
        out["verified"] = None
    return out


# -- the estimator -----------------------------------------------------------------------------
class PolynomialVectorField(Method):
    """A polynomial field fitted to piecewise-polynomial paths; CVF-P if ``contracting``.

    Subclasses list their parameters in ``__init__``; those this base reads
    and a subclass may lack (``tau``, ``metric``, ``solver``, ...) have the
    VF-P meaning of "no constraint".
    """

    contracting: ClassVar[bool] = False
    reference = ("A. El Khadir, J. Varley, V. Sindhwani, 'Teleoperator Imitation with "
                 "Continuous-time Safety', RSS 2019")

    # -- parameters -------------------------------------------------------
    def _tau(self) -> float:
        return float(getattr(self, "tau", 0.0)) if self.contracting else 0.0

    def _metric(self, n: int) -> np.ndarray:
        M = getattr(self, "metric", None)
        if M is None:
            return np.eye(n)
        try:
            M = np.array(M, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"metric must be null or an {n}x{n} nested list, got {M!r}") from None
        if M.shape != (n, n) or not np.allclose(M, M.T) or not np.all(np.isfinite(M)):
            raise ConfigError(f"metric must be a symmetric {n}x{n} matrix, got shape {M.shape}")
        if np.linalg.eigvalsh(M)[0] <= 0:
            raise ConfigError("metric must be positive definite")
        return M

    def _check_params(self):
        d = self.degree
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 0:
            raise ConfigError(f"degree must be a nonnegative integer, got {d!r}")
        p = self.path_degree
        if isinstance(p, bool) or not isinstance(p, (int, np.integer)) or p < 1:
            raise ConfigError(f"path_degree must be a positive integer, got {p!r}")
        k = self.path_pieces
        if k is not None and (isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1):
            raise ConfigError(f"path_pieces must be null (automatic) or a positive integer, "
                              f"got {k!r}")
        if not (isinstance(self.path_tol, (int, float)) and self.path_tol > 0):
            raise ConfigError(f"path_tol must be a positive number, got {self.path_tol!r}")
        r = self.ridge
        if isinstance(r, bool) or not isinstance(r, (int, float)) or \
                not (np.isfinite(r) and r >= 0):
            raise ConfigError(f"ridge must be a nonnegative number, got {r!r}")
        if d == 0 and self.goal_equilibrium:
            raise ConfigError("degree 0 with goal_equilibrium leaves no coefficients (f = 0)")
        if self.contracting:
            tau = self.tau
            if isinstance(tau, bool) or not isinstance(tau, (int, float)) or \
                    not (np.isfinite(tau) and tau > 0):
                raise ConfigError(f"tau must be a positive number (a rate in 1/s), got {tau!r}")
            if self.solver_options is not None and not isinstance(self.solver_options, dict):
                raise ConfigError(f"solver_options must be a mapping, got {self.solver_options!r}")
            margin = self.tau_margin
            if isinstance(margin, bool) or not isinstance(margin, (int, float)) or \
                    not (np.isfinite(margin) and 0 <= margin < 1):
                raise ConfigError(f"tau_margin must be a number in [0, 1), got {margin!r}")
            sos.resolve_solver(self.solver, self.formulation)

    # -- fitting ----------------------------------------------------------
    def fit(self, demos: Sequence[Demonstration]) -> "PolynomialVectorField":
        """Fit the field; raise :class:`lfdbench.errors.FitFailed` if the solve fails.

        Parameters
        ----------
        demos : sequence of Demonstration
            ``t`` (n_steps,), ``x``, ``xdot`` (n_steps, n_dims), in data units.
        """
        t_start = time.perf_counter()
        demos = validate_demos(demos)
        self._check_params()
        n = demos[0].n_dims
        metric, tau = self._metric(n), self._tau()
        # uniform scale to unit extent: conditioning only, undone in predict (J is invariant)
        scale = float(max(np.abs(d.x).max() for d in demos)) or 1.0
        tol = self.path_tol * scale
        fitted = [fit_demo_path(d, self.path_degree, self.path_pieces, tol) for d in demos]
        paths = [p for p, _ in fitted]
        scaled = [p.scaled(1.0 / scale) for p in paths]
        basis = MonomialBasis.of_degree(n, self.degree, include_constant=not self.goal_equilibrium)
        data_loss = QuadraticLoss.from_paths(basis, scaled)
        loss = data_loss.with_ridge(self.ridge)
        t_setup = time.perf_counter()
        info: dict[str, Any] = {
            "scale": scale, "n_terms": basis.n_terms, "n_coefficients": basis.n_terms * n,
            "paths": [i for _, i in fitted],
            "path_max_error": max(i["max_error"] for _, i in fitted),
            "n_pieces": int(sum(p.n_pieces for p in paths)), "loss_quadrature_nodes": loss.n_nodes}
        self.fit_info_ = info
        grams = None
        if self.contracting:
            coef, grams, solve_info = self._solve_sos(basis, scaled, loss, metric,
                                                      (1.0 + self.tau_margin) * tau)
        else:
            t0 = time.perf_counter()
            coef, solve_info = loss.least_squares()
            solve_info.update(status="optimal", solve_s=time.perf_counter() - t0)
        info["solve"] = solve_info
        t_solved = time.perf_counter()
        field = PolynomialField(basis.exponents, coef, scale)
        sq = data_loss.value(coef) * scale ** 2  # mm^2/s on LASA; without the ridge term
        info.update(loss=sq, rms_velocity_error_path=float(np.sqrt(sq / loss.duration)),
                    coef_max_abs=float(np.abs(coef).max()))
        self.field_ = field
        self.paths_ = paths
        self.metric_ = metric
        self.grams_ = grams
        info["certificate"] = self.certify(demos)
        t_end = time.perf_counter()
        info["times"] = {"setup_s": t_setup - t_start, "solve_s": t_solved - t_setup,
                         "certificate_s": t_end - t_solved, "total_s": t_end - t_start}
        if self.contracting and not info["certificate"]["verified"]:
            cert = info["certificate"]
            if solve_info["status"] != "optimal":
                raise FitFailed("solver_inaccurate",
                                f"{solve_info['solver']} stopped with status "
                                f"{solve_info['status']!r} ({solve_info.get('solver_status')}) "
                                f"after {solve_info.get('iterations')} iterations, and its "
                                f"solution certifies rate {cert.get('certified_rate')} < tau = "
                                f"{tau} (max sampled eigenvalue {cert['max_eig_path']:.3g})", info)
            raise FitFailed("certificate_failed",
                            f"the solver said {solve_info['status']!r} but the independent check "
                            f"certifies rate {cert.get('certified_rate')} < tau = {tau} "
                            f"(max sampled eigenvalue {cert['max_eig_path']:.3g})", info)
        return self

    def _solve_sos(self, basis, paths, loss, metric, tau):
        """The SOS program: loss factor + one Dette-Studden constraint per path piece."""
        n = basis.n_dims
        name, formulation = sos.resolve_solver(self.solver, self.formulation)
        form = sos.interval_sos_form(path_degree_bound(self.degree, self.path_degree), n)
        t0 = time.perf_counter()
        maps, offset = contraction_maps(basis, paths, metric, tau, form.nodes)
        T = loss.whitening()
        maps = maps @ np.kron(T, np.eye(n))
        P, q, const = loss.transformed(T).conic_objective()
        program = sos.build_program(P, q, maps, offset, form,
                                    triangle=sos.SVEC_TRIANGLE.get(name, "upper"),
                                    loss_constant=const)
        build_s = time.perf_counter() - t0
        result = sos.solve_program(program, name, self.solver_options, formulation)
        info = {**result.info, "build_s": build_s, "sos_degree": form.degree,
                "sos_form": form.kind, "gram_block_sizes": list(form.block_sizes),
                **program.size_info()}
        # An inaccurate solution (an iteration limit) is kept for the independent check: fit
        # accepts it only if the certificate verifies, and fails it as solver_inaccurate if not.
        if result.status not in ("optimal", "optimal_inaccurate") or result.x is None:
            kind = {"infeasible": "infeasible", "infeasible_inaccurate": "infeasible",
                    "optimal_inaccurate": "solver_inaccurate", "unbounded": "unbounded",
                    "unbounded_inaccurate": "unbounded", "user_limit": "solver_limit"
                    }.get(result.status, "solver_error")
            self.fit_info_["solve"] = info
            raise FitFailed(kind, f"{name} returned status {result.status!r} "
                            f"({info.get('solver_status')}) after {info.get('iterations')} "
                            "iterations", self.fit_info_)
        coef = T @ result.x[:program.n_coef].reshape(basis.n_terms, n)
        blocks = sos.unpack_grams(program, result.x)
        per = len(form.block_sizes)
        grams = [blocks[i:i + per] for i in range(0, len(blocks), per)]
        return coef, grams, info

    def certify(self, demos: Sequence[Demonstration], field: PolynomialField | None = None,
                grams: list | None = None) -> dict:
        """Check the fitted model's contraction independently of the solver.

        Parameters
        ----------
        demos : sequence of Demonstration
            The training demonstrations (their raw samples are checked too).
        field, grams : optional
            Substitutes for ``field_`` and ``grams_`` (e.g. a perturbed solution,
            to see the check reject it).

        Returns
        -------
        dict
            See :func:`contraction_certificate`; ``verified`` is True only for a
            contracting model whose SOS certificate holds.
        """
        self._check_fitted()
        field = self.field_ if field is None else field
        grams = self.grams_ if grams is None else grams
        metric, tau = self.metric_, self._tau()
        sos_check, solved = None, tau
        if self.contracting and grams is not None:
            # the Gram matrices certify the rate the program asked for
            solved = (1.0 + self.tau_margin) * tau
            degree = path_degree_bound(field.degree, max(p.degree for p in self.paths_))
            form = sos.interval_sos_form(degree, field.n_dims)
            sos_check = sos.check_interval_certificate(
                form, grams,
                lambda u: self._constraint_values(field, self.paths_, metric, solved, u))
        return contraction_certificate(field, self.paths_, validate_demos(demos), metric, tau,
                                       required=self.contracting, sos_check=sos_check,
                                       sos_tau=solved)

    @staticmethod
    def _constraint_values(field, paths, metric, tau, u):
        """``-sym(M J_f(x_p(u))) - tau M`` on every piece, from the field: (P, len(u), n, n)."""
        x = np.concatenate([p.local(u)[0] for p in paths])
        n = x.shape[-1]
        J = field.jacobian(x.reshape(-1, n))
        return -contraction_matrices(J, metric, tau).reshape(x.shape[0], len(u), n, n)

    def _formulation_used(self) -> str:
        try:
            return sos.resolve_solver(self.solver, self.formulation)[1]
        except ConfigError as exc:  # reported by fit; choices() only describes
            return f"invalid: {exc}"

    # -- using the model --------------------------------------------------
    def predict(self, X: np.ndarray) -> np.ndarray:
        """Velocities ``(N, n_dims)`` at states ``(N, n_dims)``."""
        self._check_fitted()
        X = np.atleast_2d(np.asarray(X, float))
        return self.field_(X)

    def choices(self) -> dict[str, Any]:
        info = getattr(self, "fit_info_", {}) or {}
        out = {
            "data_scaling": "uniform: x / L with L = max |x_i| over the training samples "
                            "(time not rescaled; undone in predict)",
            "scale_L": info.get("scale"),
            "field_basis": "monomials of degree <= degree, graded order" +
                           (", no constant term (f(0) = 0)" if self.goal_equilibrium else ""),
            "goal_equilibrium": bool(self.goal_equilibrium),
            "path_model": f"least-squares spline of degree {self.path_degree} (scipy "
                          "make_lsq_spline, continuity C^(degree-1)); each piece in Chebyshev "
                          "form on u in [-1, 1], t = t_k + h_k (u + 1) / 2 (time not rescaled)",
            "path_pieces": self.path_pieces if self.path_pieces is not None else
            "adaptive: halve in time every piece whose max position error exceeds "
            f"path_tol * L = {self.path_tol} L (at most {MAX_PIECES} pieces)",
            "path_pieces_used": [p["n_pieces"] for p in info.get("paths", [])] or None,
            "loss": "sum_i int ||f(x_p(t)) - x_p'(t)||^2 dt by Gauss-Legendre, "
                    "degree * path_degree + 1 nodes per piece (exact)",
            "ridge": "none (the paper's loss)" if not self.ridge else
            f"+ {self.ridge} * total duration * ||C||_F^2 (C in scaled units)",
        }
        if self.contracting:
            out.update({
                "constraint": "-sym(M J_f(x_p(t))) - tau M SOS on every path piece "
                              "(Dette-Studden form on u in [-1, 1])",
                "gram_basis": "kron(Chebyshev T_0..T_m in u, I_n)",
                "identity_imposed": "at deg + 1 Chebyshev points per piece",
                "rate_solved_for": f"(1 + {self.tau_margin}) tau; the certificate checks tau",
                "metric": "identity" if self.metric is None else self.metric,
                "solver": str(self.solver).upper(),
                "formulation": self._formulation_used(),
                "solver_options": {**sos.DEFAULT_OPTIONS.get(str(self.solver).upper(), {}),
                                   **(self.solver_options or {})},
                "objective_scaling": "loss / total duration (mean squared velocity error)",
                "coefficient_whitening": f"C = T Y, T from the SVD of the loss factor, "
                                         f"singular values floored at {WHITENING_FLOOR} s_max",
                "certificate_acceptance": f"certified rate >= (1 - {RATE_TOLERANCE}) tau; a "
                                          "solution the solver calls inaccurate (iteration "
                                          "limit) is kept only if it passes this check",
            })
        else:
            out["solver"] = "numpy.linalg.lstsq on the loss factor (minimum norm)"
        out["tube_sampling"] = (f"{TUBE_POINTS_PER_PATH} points per path, 16 directions "
                                f"(2-D) or 4n, radii geomspace(1e-3, 1, 31) * extent")
        return out
