import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra import numpy as hnp

from lfdbench.metrics import (discrete_frechet, dtw_distance, grid_starts,
                              mean_pointwise_error, normalised_dtw, swept_error_area)


def dtw_distance_reference(a: np.ndarray, b: np.ndarray) -> float:
    """Direct O(n_a n_b) dynamic program for :func:`dtw_distance` (the test oracle)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    acc = np.full((len(a) + 1, len(b) + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            acc[i, j] = cost[i - 1, j - 1] + min(acc[i - 1, j], acc[i, j - 1], acc[i - 1, j - 1])
    return float(acc[-1, -1])


paths = hnp.arrays(np.float64, st.tuples(st.integers(1, 12), st.just(2)),
                   elements=st.floats(-100, 100, width=64))


@settings(max_examples=80, deadline=None)
@given(paths, paths)
def test_dtw_is_the_plain_euclidean_accumulated_sum(a, b):
    assert dtw_distance(a, b) == pytest.approx(dtw_distance_reference(a, b), rel=1e-9, abs=1e-9)


def test_dtw_is_not_the_squared_default():
    a = np.array([[0.0, 0.0], [3.0, 4.0]])
    b = np.array([[0.0, 0.0], [0.0, 0.0]])
    # Euclidean sum: 0 + 5 (the squared default would give sqrt(25) = 5 too, so add a sample)
    a3 = np.vstack([a, [[6.0, 8.0]]])
    assert dtw_distance(a3, b) == pytest.approx(0 + 5 + 10)


def _frechet_brute(a, b):
    from functools import lru_cache

    d = np.linalg.norm(a[:, None] - b[None], axis=2)

    @lru_cache(None)
    def c(i, j):
        if i == 0 and j == 0:
            return d[0, 0]
        options = []
        if i:
            options.append(c(i - 1, j))
        if j:
            options.append(c(i, j - 1))
        if i and j:
            options.append(c(i - 1, j - 1))
        return max(d[i, j], min(options))

    return c(len(a) - 1, len(b) - 1)


@settings(max_examples=60, deadline=None)
@given(paths, paths)
def test_frechet_matches_recursion(a, b):
    assert discrete_frechet(a, b) == pytest.approx(_frechet_brute(a, b), rel=1e-12, abs=1e-12)


def test_swept_area_of_parallel_segments():
    s = np.linspace(0, 10, 11)
    demo = np.stack([s, np.zeros_like(s)], 1)
    roll = np.stack([s, np.full_like(s, 2.0)], 1)
    assert swept_error_area(demo, roll) == pytest.approx(20.0)
    assert swept_error_area(demo, demo) == 0.0


def test_pointwise_error_and_normalised_dtw():
    a = np.zeros((4, 2))
    b = np.ones((4, 2))
    assert mean_pointwise_error(a, b) == pytest.approx(np.sqrt(2))
    assert normalised_dtw(a, b) == pytest.approx(np.sqrt(2))
    with pytest.raises(ValueError):
        mean_pointwise_error(a, b[:3])


def test_grid_spans_floor_to_ceil_in_three_steps():
    x = np.array([[-43.7, -3.1], [0.0, 36.2]])
    g = grid_starts(x, 4)
    assert g.shape == (16, 2)
    assert sorted(set(g[:, 0])) == pytest.approx([-44, -44 + 44 / 3, -44 + 88 / 3, 0])
    assert sorted(set(g[:, 1])) == pytest.approx([-4, -4 + 41 / 3, -4 + 82 / 3, 37])


def test_min_dtw_with_early_abandoning_equals_the_plain_minimum():
    from lfdbench.metrics import min_dtw_distance

    rng = np.random.default_rng(3)
    for _ in range(40):
        a = np.cumsum(rng.standard_normal((rng.integers(5, 300), 2)), axis=0)
        refs = [np.cumsum(rng.standard_normal((rng.integers(5, 200), 2)), axis=0)
                + rng.normal(0, 5, 2) for _ in range(rng.integers(1, 8))]
        plain = min(dtw_distance(a, b) for b in refs)
        assert min_dtw_distance(a, refs) == pytest.approx(plain, rel=1e-12)


def test_frechet_batch_equals_the_recursion_exactly_on_batches_with_ties():
    """Batches of unequal-length pairs, 1-3 dims, rounded coordinates (many equal distances):
    only min and max act on the distances, so every entry is the oracle's exactly."""
    from lfdbench.metrics import discrete_frechet_batch

    rng = np.random.default_rng(11)
    for trial in range(80):
        k, n, m, d = (int(rng.integers(1, 4)), int(rng.integers(1, 25)),
                      int(rng.integers(1, 25)), int(rng.integers(1, 4)))
        A, B = rng.normal(size=(k, n, d)), rng.normal(size=(k, m, d))
        if trial % 2:
            A, B = np.round(A, 1), np.round(B, 1)
        got = discrete_frechet_batch(A, B)
        assert got.shape == (k,)
        for r in range(k):
            expected = _frechet_brute(A[r], B[r])
            assert got[r] == expected, (trial, r, got[r], expected)


def test_dtw_lower_bound_never_exceeds_the_distance():
    from lfdbench.metrics import dtw_lower_bound

    rng = np.random.default_rng(5)
    for _ in range(40):
        a = np.cumsum(rng.standard_normal((int(rng.integers(1, 400)), 2)), axis=0)
        refs = [np.cumsum(rng.standard_normal((int(rng.integers(1, 150)), 2)), axis=0)
                + rng.normal(0, 10, 2) for _ in range(4)]
        bounds = dtw_lower_bound(a, refs)
        for b, bound in zip(refs, bounds):
            assert 0 <= bound <= dtw_distance(a, b) * (1 + 1e-12)


def test_min_dtw_with_a_long_parked_path_equals_the_plain_minimum():
    """A path that parks at a point far from most references (as a 30 T grid rollout does):
    the bound skips references, and the minimum is still the plain one, bit for bit."""
    from lfdbench.metrics import min_dtw_distance

    rng = np.random.default_rng(8)
    for _ in range(10):
        head = np.cumsum(rng.standard_normal((50, 2)), axis=0)
        park = head[-1] + 1e-3 * rng.standard_normal((3000, 2))
        a = np.vstack([head, park])
        refs = [np.cumsum(rng.standard_normal((int(rng.integers(20, 120)), 2)), axis=0)
                + rng.normal(0, 20, 2) for _ in range(7)]
        plain = min(dtw_distance(a, b) for b in refs)
        assert min_dtw_distance(a, refs) == plain
