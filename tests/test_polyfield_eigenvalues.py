"""The pruned eigenvalue checks of the certificate give exactly the plain answers."""

from __future__ import annotations

import numpy as np
import pytest
from _polyfield_imports import (any_positive_eigenvalue, largest_eigenvalues, max_largest_eigenvalue,
                               shown_below)


def _batch(n, N, seed, shift):
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((N, n, n))
    return 0.5 * (B + B.transpose(0, 2, 1)) - shift * np.eye(n)


@pytest.mark.parametrize("n", [3, 7])
@pytest.mark.parametrize("seed", range(4))
def test_max_largest_eigenvalue_is_bit_for_bit_the_plain_maximum(n, seed):
    S = _batch(n, 2000, seed, shift=4.0)
    assert max_largest_eigenvalue(S) == largest_eigenvalues(S).max()


@pytest.mark.parametrize("n", [3, 7])
def test_any_positive_eigenvalue_finds_one_barely_positive_matrix_among_many(n):
    S = _batch(n, 3000, 1, shift=8.0)  # all negative definite
    assert largest_eigenvalues(S).max() < 0 and not any_positive_eigenvalue(S)
    for eps in (1e-13, -1e-13):  # one matrix moved to lambda_max = eps: found / not found
        T = S.copy()
        k = 1234
        T[k] -= (largest_eigenvalues(T[k:k + 1])[0] - eps) * np.eye(n)
        assert any_positive_eigenvalue(T) is bool(largest_eigenvalues(T).max() > 0)


@pytest.mark.parametrize("n", [3, 4, 7])
@pytest.mark.parametrize("c", [0.0, -0.5, 2.0])
def test_shown_below_only_when_every_eigenvalue_is_below_and_for_every_clear_case(n, c):
    """The elimination's "yes" means lambda_max < c (c I - S positive definite); it says yes
    to every matrix whose lambda_max is below c by more than its 1e-9 margin, no to every
    matrix at or above c, and leaves the batch untouched."""
    S = _batch(n, 3000, n, shift=0.0)
    S += (c - np.median(largest_eigenvalues(S))) * np.eye(n)  # about half of them below c
    top = largest_eigenvalues(S)
    before = S.copy()
    ok = shown_below(S, c)
    assert ok.shape == (len(S),) and ok.dtype == bool
    assert np.array_equal(S, before)
    assert not ok[top >= c].any()
    assert ok[top < c - 1e-6].all()
    assert 0.3 < ok.mean() < 0.7
    assert shown_below(S[:0], c).shape == (0,)
