"""Monomials in ``n`` variables: exponent and power tables, and their values and Jacobians.

The basis of every polynomial field here: the monomials of degree ``<= d`` in
graded order (degree 0, then 1, ...; lexicographic within a degree), evaluated
on batches ``(N, n)`` by repeated products of a power table (no ``**``).
"""

from __future__ import annotations

from functools import lru_cache
from itertools import combinations_with_replacement

import numpy as np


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
def monomial_tables(n_dims: int, degree: int) -> dict:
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


def all_monomials(X: np.ndarray, degree: int) -> np.ndarray:
    """Every monomial of degree <= ``degree`` at ``X`` (N, n), shape (N, n_all), graded order."""
    E = monomial_tables(X.shape[1], degree)["exponents"]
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
        index = monomial_tables(self.n_dims, self.degree)["index"]
        return np.array([index[tuple(e)] for e in self.exponents], dtype=int)

    def evaluate(self, X: np.ndarray) -> np.ndarray:
        """``z(x)`` at a batch of points: ``(N, n_dims)`` -> ``(N, n_terms)``."""
        X = np.asarray(X, float)
        return all_monomials(X, self.degree)[:, self._columns()]

    def jacobian(self, X: np.ndarray) -> np.ndarray:
        """``dz_k / dx_j``: ``(N, n_dims)`` -> ``(N, n_terms, n_dims)``."""
        X = np.asarray(X, float)
        tables = monomial_tables(self.n_dims, max(self.degree, 1))
        cols = self._columns()
        Z = all_monomials(X, max(self.degree - 1, 0))
        return Z[:, tables["lower"][cols]] * self.exponents
