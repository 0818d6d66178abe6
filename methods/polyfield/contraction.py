"""The contraction condition ``-sym(M J_f(x)) - tau M >= 0`` and its eigenvalues.

:func:`contraction_maps` writes the condition at the SOS nodes of every path
piece as a linear map of the field's coefficients (the CVF-P constraint); the
other functions evaluate it for a given field (certificate, figures).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from . import sos
from .basis import MonomialBasis
from .field import PolynomialField
from .paths import PiecewisePolynomialPath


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
    x = np.concatenate([path.local(nodes)[0] for path in paths])  # (P, n_nodes, n)
    return contraction_maps_at(basis, x, metric, tau)


def contraction_maps_at(basis: MonomialBasis, x: np.ndarray, metric: np.ndarray, tau: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """``vech(-sym(M J_f(x)) - tau M)`` at points ``x`` (P, N, n) as a map of ``C.ravel()``.

    Returns
    -------
    maps : ndarray, shape (P, N * n (n + 1) / 2, n_terms * n)
    offset : ndarray, shape (P, N * n (n + 1) / 2)
    """
    n = basis.n_dims
    a, b = sos.vech_pairs(n)
    n_pieces, n_points = x.shape[:2]
    dz = basis.jacobian(x.reshape(-1, n)).reshape(n_pieces, n_points, basis.n_terms, n)
    # coefficient of C[k, c] in (M J)_ab is M[a, c] dz[k, b]
    MJ = np.einsum("ac,pukb->puabkc", metric, dz)
    lin = -0.5 * (MJ + MJ.transpose(0, 1, 3, 2, 4, 5))[:, :, a, b]  # (P, N, vech, k, c)
    maps = lin.reshape(n_pieces, n_points * len(a), basis.n_terms * n)
    offset = np.tile(-tau * metric[a, b], (n_pieces, n_points))
    return maps, offset


def contraction_matrices(jac: np.ndarray, metric: np.ndarray, tau: float) -> np.ndarray:
    """``sym(M J) + tau M`` (constant M, so ``M' = 0``), shape (N, n, n)."""
    n = jac.shape[-1]
    identity = metric.shape == (n, n) and np.array_equal(metric, np.eye(n))
    MJ = jac if identity else np.einsum("ac,ncb->nab", metric, jac)
    return 0.5 * (MJ + MJ.transpose(0, 2, 1)) + tau * metric


def whitened_contraction_matrices(jac: np.ndarray, metric: np.ndarray) -> np.ndarray:
    """``L^-1 sym(M J) L^-T`` with ``M = L L^T``: its ``-lambda_max`` is the rate, (N, n, n)."""
    Linv = np.linalg.inv(np.linalg.cholesky(metric))
    S = contraction_matrices(jac, metric, 0.0)
    return Linv @ S @ Linv.T


def contraction_rates(jac: np.ndarray, metric: np.ndarray) -> np.ndarray:
    """Largest ``r`` with ``-sym(M J) >= r M`` at each point, shape (N,)."""
    return -largest_eigenvalues(whitened_contraction_matrices(jac, metric))


def largest_eigenvalues(S: np.ndarray) -> np.ndarray:
    """``lambda_max`` of symmetric matrices ``(N, n, n)``; closed form for ``n = 2``."""
    if S.shape[-1] == 2:
        mean = 0.5 * (S[:, 0, 0] + S[:, 1, 1])
        return mean + np.hypot(0.5 * (S[:, 0, 0] - S[:, 1, 1]), S[:, 0, 1])
    return np.linalg.eigvalsh(S)[:, -1]


def _below(S: np.ndarray, c: float) -> np.ndarray:
    """Which matrices of ``S`` ``(N, n, n)`` have ``lambda_max < c`` for certain, shape (N,).

    ``c I - S`` positive definite, by a batched elimination whose pivots must
    all exceed a margin (1e-9 of the largest entry) far above its rounding; a
    False only means "not shown", never "no".
    """
    n = S.shape[-1]
    # entry-major, (n, n, N): each update runs over one long contiguous row of the batch
    # instead of N short strided blocks (about 2x faster for 7x7; the same operations, so
    # the same bits)
    A = np.ascontiguousarray((c * np.eye(n) - S).transpose(1, 2, 0))
    margin = 1e-9 * (float(np.abs(A).max(initial=0.0)) + abs(c))
    ok = np.ones(len(S), dtype=bool)
    for k in range(n):
        pivot = A[k, k]
        ok &= pivot > margin
        pivot = np.where(ok, pivot, 1.0)
        A[k + 1:, k + 1:] -= (A[k + 1:, k] / pivot)[:, None, :] * A[k, k + 1:][None, :, :]
    return ok


def max_largest_eigenvalue(S: np.ndarray) -> float:
    """``max_i lambda_max(S_i)`` over symmetric matrices ``(N, n, n)``, N >= 1.

    Bit for bit the maximum of :func:`largest_eigenvalues` over the batch, but
    eigenvalues are computed only for the few most promising matrices (largest
    Gershgorin bound) and for those that are not shown to lie below the best of
    them (:func:`_below`): a batched ``eigvalsh`` of small matrices costs
    ~20 us each.
    """
    if S.shape[-1] == 2 or len(S) <= 64:
        return float(largest_eigenvalues(S).max())
    diag = np.diagonal(S, axis1=1, axis2=2)
    upper = (diag + np.abs(S).sum(axis=2) - np.abs(diag)).max(axis=1)
    order = np.argsort(-upper)
    best = float(largest_eigenvalues(S[order[:16]]).max())
    rest = np.sort(order[16:])
    rest = rest[~_below(S[rest], best)]
    if rest.size:
        best = max(best, float(largest_eigenvalues(S[rest]).max()))
    return best


def any_positive_eigenvalue(S: np.ndarray) -> bool:
    """Whether some matrix of ``S`` ``(N, n, n)`` has an eigenvalue > 0.

    A positive diagonal entry answers yes at once; Gershgorin discs
    (``lambda_max <= max_i S_ii + sum_j |S_ij|``) and then a batched
    elimination of ``-S`` (:func:`_below`) clear the certainly negative definite
    matrices; eigenvalues are computed only for the rest, the most doubtful first.
    The answer is exactly that of ``largest_eigenvalues(S).max() > 0``.
    """
    if S.shape[-1] == 2:
        return bool(largest_eigenvalues(S).max(initial=-np.inf) > 0.0)
    diag = np.diagonal(S, axis1=1, axis2=2)
    if diag.size and diag.max() > 0.0:
        return True  # lambda_max >= every diagonal entry
    disc = (diag + np.abs(S).sum(axis=2) - np.abs(diag)).max(axis=1)
    unsure = np.flatnonzero(disc > 0.0)
    unsure = unsure[~_below(S[unsure], 0.0)]
    if unsure.size == 0:
        return False
    unsure = unsure[np.argsort(-disc[unsure], kind="stable")]
    for chunk in np.array_split(unsure, max(1, len(unsure) // 64)):
        if largest_eigenvalues(S[chunk]).max() > 0.0:
            return True
    return False


def max_eigenvalue(field: PolynomialField, X: np.ndarray, metric: np.ndarray, tau: float
                   ) -> np.ndarray:
    """``lambda_max(sym(M J_f(x)) + tau M)`` at points ``(N, n)``, shape (N,)."""
    return largest_eigenvalues(contraction_matrices(field.jacobian(X), metric, tau))


#: end points of adjacent pieces closer than this (scaled units) are one vertex
VERTEX_MERGE_TOL = 1e-12


def path_vertices(paths: Sequence[PiecewisePolynomialPath], constant: bool = False
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The distinct end points of the path pieces, and which two each piece runs between.

    Parameters
    ----------
    paths : sequence of PiecewisePolynomialPath
    constant : bool
        The constrained matrix does not depend on the point (a field of degree
        <= 1): one vertex stands for all pieces.

    Returns
    -------
    vertices : ndarray, shape (n_vertices, n_dims)
    ends : ndarray of int, shape (n_pieces_total, 2)
        Each piece's start (``u = -1``) and end (``u = 1``) vertex.
    """
    if constant:
        x = paths[0].local(np.array([-1.0]))[0][0]
        return x, np.zeros((sum(p.n_pieces for p in paths), 2), dtype=int)
    vertices, ends = [], []
    for path in paths:
        x = path.local(np.array([-1.0, 1.0]))[0]  # (pieces, 2, n)
        vertices.append(x[0, 0])
        for k in range(path.n_pieces):
            start = len(vertices) - 1
            if k and np.abs(x[k, 0] - x[k - 1, 1]).max() > VERTEX_MERGE_TOL:
                vertices.append(x[k, 0])  # a gap in the path: its own vertex
                start += 1
            vertices.append(x[k, 1])
            ends.append((start, len(vertices) - 1))
    return np.array(vertices), np.array(ends, dtype=int)
