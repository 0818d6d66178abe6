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
