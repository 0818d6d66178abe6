"""Contraction on a tube around the paths: a sum-of-squares condition in ``(u, delta)``.

The curve condition of CVF-P certifies ``-sym(M J_f(x)) >= tau M`` only at
``x = x_p(t)``. The tube condition asks it at every ``x = x_p(u) + delta`` with
``u in [-1, 1]`` (one path piece) and ``|delta| <= r``. Writing
``delta = rho e`` (``rho = r`` in the field's scaled units, ``|e| <= 1``), the
matrix polynomial ``P(u, e) = -sym(M J_f(x_p(u) + rho e)) - tau M`` of total
degree ``D = (d - 1) p`` is certified by the matrix Putinar form::

    P(u, e) = Phi_0^T Q_0 Phi_0 + (1 - u^2) Phi_1^T Q_1 Phi_1 + (1 - |e|^2) Phi_2^T Q_2 Phi_2

with ``Q_b`` positive semidefinite, ``Phi_b = b_b(u, e) kron I_n`` and
``b_b`` the tensor Chebyshev products ``T_a0(u) T_a1(e_1) ... T_an(e_n)`` of
total degree ``<= m_b`` (``m_0 = ceil(D / 2)``, ``m_1 = m_2 = m_0 - 1``). It
is the matrix form of ``y^T P y`` being SOS modulo the two S-procedure
multipliers with SOS multipliers quadratic in ``y``. Each side is a polynomial
of total degree ``<= 2 m_0``; the identity is imposed on its coefficients in
the tensor Chebyshev basis of that degree, obtained by an exact projection
from the tensor Chebyshev grid of ``2 m_0 + 1`` points per variable (where
that basis is discretely orthogonal).

The form is sufficient (a certificate proves the condition); unlike the
univariate Dette-Studden form it is not known to be necessary at this degree,
so the program is globally optimal over the fields that have a certificate of
this degree. At ``r = 0`` ``P`` does not depend on ``e``, and setting ``e = 0``
in a certificate gives a univariate one, so the program then has the same
feasible fields as the curve program.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from numpy.polynomial import chebyshev as cheb

from lfdbench import ConfigError

from . import sos
from .basis import monomial_exponents
from .certificate import identity_check_summary

#: largest tensor grid the projection is built on (``(2 m_0 + 1)^(n + 1)`` points)
MAX_GRID_POINTS = 20000
#: entries of the projected maps below this (times the largest) are rounding noise
PROJECTION_ZERO = 1e-13
#: random points per piece where the checker samples the identity and the eigenvalues
CHECK_POINTS_PER_PIECE = 256


def tensor_chebyshev(Z: np.ndarray, exponents: np.ndarray) -> np.ndarray:
    """``prod_i T_{a_i}(z_i)`` for each row ``a`` of ``exponents``: (N, nv) -> (N, n_terms)."""
    Z = np.atleast_2d(np.asarray(Z, float))
    top = int(exponents.max(initial=0))
    V = np.stack([cheb.chebvander(Z[:, i], top) for i in range(Z.shape[1])])  # (nv, N, top+1)
    out = np.ones((Z.shape[0], len(exponents)))
    for i in range(Z.shape[1]):
        out *= V[i][:, exponents[:, i]]
    return out


@dataclass(frozen=True)
class TubeSOSForm:
    """How ``P(u, e)`` (``n x n``, total degree ``<= degree``) is certified on the tube.

    Attributes
    ----------
    degree : int
        Total degree bound ``D`` of ``P`` in ``(u, e)``.
    n : int
        Matrix size, and the dimension of ``e``.
    gram_degrees : tuple of int
        ``m_b`` of each block (``(m_0,)`` for ``D = 0``, else ``(m_0, m_0 - 1, m_0 - 1)``).
    identity_exponents : ndarray, shape (n_identity, n + 1)
        The tensor Chebyshev terms the identity is matched on (total degree ``<= 2 m_0``).
    grid : ndarray, shape (n_grid, n + 1)
        Tensor Chebyshev points ``(u, e)`` the projection reads values at.
    projection : ndarray, shape (n_identity, n_grid)
        Values on the grid -> coefficients (exact on polynomials of the identity's space).
    """

    degree: int
    n: int
    gram_degrees: tuple[int, ...]
    identity_exponents: np.ndarray = field(repr=False, compare=False)
    grid: np.ndarray = field(repr=False, compare=False)
    projection: np.ndarray = field(repr=False, compare=False)

    @property
    def n_vars(self) -> int:
        return self.n + 1

    def gram_exponents(self, block: int) -> np.ndarray:
        return monomial_exponents(self.n_vars, self.gram_degrees[block], True)

    @property
    def block_sizes(self) -> tuple[int, ...]:
        """Side of each Gram matrix, ``n_terms(m_b) n``."""
        return tuple(len(self.gram_exponents(b)) * self.n for b in range(len(self.gram_degrees)))

    def multipliers(self, Z: np.ndarray) -> np.ndarray:
        """S-procedure multipliers ``1, 1 - u^2, 1 - |e|^2`` at points ``(N, n + 1)``."""
        Z = np.atleast_2d(Z)
        w = [np.ones(len(Z)), 1.0 - Z[:, 0] ** 2, 1.0 - (Z[:, 1:] ** 2).sum(axis=1)]
        return np.stack(w[:len(self.gram_degrees)])

    def sos_values(self, grams: list[list[np.ndarray]], Z: np.ndarray) -> np.ndarray:
        """The SOS side at ``Z`` ``(N, n + 1)`` for every piece: (n_pieces, N, n, n)."""
        out = np.zeros((len(grams), len(Z), self.n, self.n))
        for b, w in enumerate(self.multipliers(Z)):
            phi = tensor_chebyshev(Z, self.gram_exponents(b))  # (N, N_b)
            Q = np.stack([piece[b] for piece in grams])
            Q = 0.5 * (Q + Q.transpose(0, 2, 1))
            Qr = Q.reshape(len(grams), phi.shape[1], self.n, phi.shape[1], self.n)
            out += w[None, :, None, None] * np.einsum("zp,xpaqb,zq->xzab", phi, Qr, phi,
                                                      optimize=True)
        return out

    def project(self, values: np.ndarray) -> np.ndarray:
        """Grid values ``(..., n_grid, k)`` -> identity coefficients ``(..., n_identity, k)``."""
        out = np.einsum("ig,...gk->...ik", self.projection, values)
        out[np.abs(out) < PROJECTION_ZERO * max(np.abs(out).max(initial=0.0), 1.0)] = 0.0
        return out

    def gram_maps(self, triangle: str = "upper") -> tuple[np.ndarray, ...]:
        """Maps from ``svec(Q_b)`` to the identity's coefficients of block b's term.

        Returns
        -------
        tuple of ndarray, each of shape (n_identity * n (n + 1) / 2, k_b (k_b + 1) / 2)
            Rows ordered by identity term, then by :func:`.sos.vech_pairs`.
        """
        return _tube_gram_maps(self, triangle)


@lru_cache(maxsize=None)
def tube_sos_form(degree: int, n: int) -> TubeSOSForm:
    """The tube form for total degree bound ``degree`` and ``n``-D states."""
    if degree < 0:
        raise ValueError(f"degree must be >= 0, got {degree}")
    m0 = (degree + 1) // 2
    grams = (m0,) if m0 == 0 else (m0, m0 - 1, m0 - 1)
    K = 2 * m0 + 1
    if K ** (n + 1) > MAX_GRID_POINTS:
        raise ConfigError(f"method.tube_radius: the tube program for {n}-D states and SOS "
                          f"degree {degree} needs a {K}^{n + 1} point grid (more than "
                          f"{MAX_GRID_POINTS}); use it on low-dimensional tasks (LASA)")
    nodes = np.cos(np.pi * (np.arange(K) + 0.5) / K)
    grid = np.stack(np.meshgrid(*([nodes] * (n + 1)), indexing="ij"), axis=-1).reshape(-1, n + 1)
    exps = monomial_exponents(n + 1, 2 * m0, True)
    projection = np.linalg.pinv(tensor_chebyshev(grid, exps))
    for a in (grid, projection):
        a.setflags(write=False)
    return TubeSOSForm(degree, n, grams, exps, grid, projection)


@lru_cache(maxsize=None)
def _tube_gram_maps(form: TubeSOSForm, triangle: str) -> tuple[np.ndarray, ...]:
    n = form.n
    a_idx, b_idx = sos.vech_pairs(n)
    eye = np.eye(n)
    maps = []
    for b, w in enumerate(form.multipliers(form.grid)):
        phi = tensor_chebyshev(form.grid, form.gram_exponents(b))  # (n_grid, N_b)
        k = phi.shape[1] * n
        rows, cols = sos.svec_pairs(k, triangle)
        # term[z, a, b] for Q = E_(p,c),(q,e): w phi_p phi_q [a == c][b == e], on vech and svec
        full = np.einsum("z,zp,zq,ac,be->zabpcqe", w, phi, phi, eye, eye, optimize=True)
        full = full.reshape(len(w), n, n, k, k)[:, a_idx, b_idx]  # (n_grid, n_vech, k, k)
        sym = full[..., rows, cols] + full[..., cols, rows]
        coef = np.where(rows == cols, 0.5 * sym, sym / np.sqrt(2.0))  # (n_grid, n_vech, svec)
        coef = form.project(coef.reshape(len(w), -1)).reshape(-1, len(rows))
        coef.setflags(write=False)
        maps.append(coef)
    return tuple(maps)


def tube_points(paths, form: TubeSOSForm, radius: float, Z: np.ndarray) -> np.ndarray:
    """``x_p(u) + radius e`` at ``Z = (u, e)`` ``(N, n + 1)`` on every piece: (P, N, n)."""
    x = np.concatenate([p.local(Z[:, 0])[0] for p in paths])  # (P, N, n)
    return x + radius * Z[None, :, 1:]


def random_tube_points(n: int, count: int, seed: int = 0) -> np.ndarray:
    """``(u, e)`` with u uniform in [-1, 1] and e uniform in the unit ball, plus its corners.

    Returns
    -------
    ndarray, shape (count + 4 n, n + 1)
        The random points, then ``u = +-1`` with ``e = +-`` each axis (the boundary).
    """
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((count, n))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    e = d * rng.uniform(size=(count, 1)) ** (1.0 / n)
    u = rng.uniform(-1.0, 1.0, size=(count, 1))
    axes = np.vstack([np.eye(n), -np.eye(n)])
    corners = np.vstack([np.c_[np.full(2 * n, s), axes] for s in (-1.0, 1.0)])
    return np.vstack([np.c_[u, e], corners])


def check_tube_certificate(form: TubeSOSForm, grams: list[list[np.ndarray]], pmat_at, *,
                           n_check: int = CHECK_POINTS_PER_PIECE, seed: int = 0) -> dict:
    """Check ``P_i(u, e) = SOS side`` and ``Q_ib >= 0`` on the tube, without the solver.

    Parameters
    ----------
    form : TubeSOSForm
    grams : list (n_pieces) of lists of ndarray (k_b, k_b)
    pmat_at : callable
        ``pmat_at(Z)`` returns ``P_i`` at points ``Z = (u, e)`` ``(N, n + 1)`` for every
        piece, shape (n_pieces, N, n, n), computed from the model (not from the solver).
    n_check : int
        Random points of the tube per check (the same for every piece), besides
        the tensor grid and the boundary corners.

    Returns
    -------
    dict
        As :func:`.certificate.check_interval_certificate`: ``identity_residual_max``,
        ``identity_residual_rel``, ``gram_min_eig``, ``lambda_min_lower_bound`` (per
        piece, ``sum_b min(0, lambda_min Q_b) N_b - residual``: on the tube every
        multiplier is in [0, 1] and ``|T_k| <= 1``, so ``|Phi_b y|^2 <= N_b |y|^2``),
        ``lambda_min_sampled`` (per piece, of ``P`` itself), ``n_check_points``.
    """
    inside = np.sum(form.grid[:, 1:] ** 2, axis=1) <= 1.0
    Z = np.vstack([random_tube_points(form.n, n_check, seed), form.grid[inside]])
    P = np.asarray(pmat_at(Z))
    n_pieces = P.shape[0]
    if len(grams) != n_pieces:
        raise ValueError(f"{len(grams)} Gram sets for {n_pieces} pieces")
    gram_min = np.array([[np.linalg.eigvalsh(0.5 * (Q + Q.T))[0] for Q in piece]
                         for piece in grams])
    weight = np.array([len(form.gram_exponents(b)) for b in range(len(form.gram_degrees))])
    return identity_check_summary(P, form.sos_values(grams, Z), gram_min, weight)


def sampled_tube_eigenvalues(field, paths, metric: np.ndarray, rate: float, radius: float, *,
                             n_points: int = 4 * CHECK_POINTS_PER_PIECE, seed: int = 1) -> dict:
    """``lambda_max(sym(M J_f(x)) + rate M)`` at random points of the tube (no Gram matrices).

    Parameters
    ----------
    field : PolynomialField
    paths : sequence of PiecewisePolynomialPath
        In the field's (data) units, as ``radius``.
    metric : ndarray, shape (n, n)
    rate : float
    radius : float
        Tube radius, data units.

    Returns
    -------
    dict
        ``max_eig`` (largest over the points; <= 0 where ``rate``-contraction holds),
        ``n_points``, ``radius``, ``rate``.
    """
    from .contraction import max_eigenvalue

    n = metric.shape[0]
    Z = random_tube_points(n, n_points, seed)
    X = np.concatenate([p.local(Z[:, 0])[0] for p in paths]) + radius * Z[None, :, 1:]
    eig = max_eigenvalue(field, X.reshape(-1, n), metric, rate)
    return {"max_eig": float(eig.max()), "n_points": int(eig.size), "radius": float(radius),
            "rate": float(rate)}
