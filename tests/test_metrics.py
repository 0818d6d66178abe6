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


# -- written against the survivors of the mutation run (tests/MUTATIONS.md) -----------------
@pytest.mark.parametrize("dims", [2, 3])
def test_swept_area_of_a_path_leaving_at_45_degrees_is_the_triangle(dims):
    """demo[k] = (k, 0), rollout[k] = (k, k), k = 0..10: the region between them is the
    right triangle with legs 10 and 10, area 10 * 10 / 2 = 50 (each quadrilateral is the
    trapezoid of parallel sides k and k + 1 and width 1, area k + 1/2; sum 100/2). In 3-D the
    same pair lifted to z = 7 must give the same area (the definition holds in any dimension)."""
    k = np.arange(11.0)
    demo = np.stack([k, np.zeros_like(k)], 1)
    roll = np.stack([k, k], 1)
    if dims == 3:
        demo = np.column_stack([demo, np.full_like(k, 7.0)])
        roll = np.column_stack([roll, np.full_like(k, 7.0)])
    assert swept_error_area(demo, roll) == pytest.approx(50.0, rel=1e-12)
    assert swept_error_area(roll, demo) == pytest.approx(50.0, rel=1e-12)


def test_swept_area_of_unsigned_integer_paths_is_that_of_the_same_float_paths():
    """Pixel coordinates as uint8, the demonstration moving towards smaller x: its steps must be
    taken as signed (-2), not wrapped around (254). Rectangle of length 4 and height 2: area 8."""
    demo = np.array([[5, 0], [3, 0], [1, 0]], dtype=np.uint8)
    roll = np.array([[5, 2], [3, 2], [1, 2]], dtype=np.uint8)
    assert swept_error_area(demo, roll) == pytest.approx(8.0, rel=1e-12)
    assert swept_error_area(roll, demo) == pytest.approx(8.0, rel=1e-12)


def test_grid_default_is_the_protocols_4_per_axis():
    """The docstring's default: 4 per axis, the protocol's 4x4 grid (16 starts in 2-D)."""
    x = np.array([[-43.7, -3.1], [0.0, 36.2]])
    g = grid_starts(x)
    assert g.shape == (16, 2)
    assert sorted(set(g[:, 0])) == pytest.approx([-44, -44 + 44 / 3, -44 + 88 / 3, 0])


# a = (0,0), (3,4), (6,8) against two samples at the origin: every sample of a is on the warping
# path, at cost |a_i| = 0, 5, 10, and the path (0,0)-(1,1)-(2,1) pays each once: DTW = 15
DTW_A = np.array([[0.0, 0.0], [3.0, 4.0], [6.0, 8.0]])
DTW_B = np.zeros((2, 2))


def test_dtw_of_integer_and_read_only_paths():
    """Integer paths (the C kernel takes doubles) and read-only ones (as the demonstrations
    are) give the same 15."""
    assert dtw_distance(DTW_A.astype(int), DTW_B.astype(int)) == 15.0
    a, b = DTW_A.copy(), DTW_B.copy()
    a.setflags(write=False)
    b.setflags(write=False)
    assert dtw_distance(a, b) == 15.0


def test_dtw_max_dist_gives_up_with_inf_beyond_it():
    """The docstring: past ``max_dist`` the distance is inf; at or below it, the distance."""
    assert dtw_distance(DTW_A, DTW_B, max_dist=14.0) == np.inf
    assert dtw_distance(DTW_A, DTW_B, max_dist=16.0) == 15.0
    assert dtw_distance(DTW_A, DTW_B, max_dist=np.inf) == 15.0


def test_min_dtw_computes_a_reference_within_the_bound_margin_of_the_best():
    """a = (0,0), (10,0). Reference j = a reversed: the path pays 10 at both ends, DTW 20, but
    every sample of each path coincides with one of the other, so its lower bound is 0 and it
    is computed first (best = 20). Reference k, the single point p = (5, y): DTW = 2|p| (both
    samples of a pair with p), set to 20 (1 - 1e-10); its bound (sum over the samples of a
    of the distance to p) is the same number, within rounding. k beats j by 2e-9, far above
    rounding, so it must be computed although its bound is within 1e-9 of the best."""
    from lfdbench.metrics import min_dtw_distance

    a = np.array([[0.0, 0.0], [10.0, 0.0]])
    ref_j = a[::-1].copy()
    half = 10.0 * (1 - 1e-10)
    ref_k = np.array([[5.0, np.sqrt(half ** 2 - 25.0)]])
    d_j, d_k = dtw_distance(a, ref_j), dtw_distance(a, ref_k)
    assert d_j == 20.0 and d_k == pytest.approx(20 * (1 - 1e-10), rel=1e-14) and d_k < d_j
    assert min_dtw_distance(a, [ref_j, ref_k]) == d_k
    assert min_dtw_distance(a, [ref_k, ref_j]) == d_k


def test_min_dtw_skips_a_reference_whose_bound_exceeds_the_best_and_tests_the_others(monkeypatch):
    """The documented pruning, counted: a = (0,0) and single-point references, whose DTW is
    their distance to the origin and equal to their bound. Of (1.5, 0) and (1, 0) only (1, 0)
    is computed (bound 1.5 > best 1). Then a = (0,0), (10,0) against itself shifted by
    (0, 0.5) (DTW 0.5 + 0.5 = 1) and against that shifted copy reversed (DTW 2 sqrt(100.25));
    both bounds are 1 (each sample of the references is 0.5 from a), so the second is not
    ruled out by its bound: the compiled test is asked whether it exceeds the best, 1 (plus
    the margin), says yes, and dtaidistance is not called for it."""
    from lfdbench import metrics

    calls, tests = [], []
    real, real_test = metrics.dtw_distance, metrics._exceeds

    def spy(a, b, max_dist=None):
        out = real(a, b, max_dist=max_dist)
        calls.append((b.tolist(), max_dist, out))
        return out

    def spy_test(a, ref, per_sample, limit):
        out = real_test(a, ref, per_sample, limit)
        tests.append((ref.tolist(), limit, out))
        return out

    monkeypatch.setattr(metrics, "dtw_distance", spy)
    monkeypatch.setattr(metrics, "_exceeds", spy_test)
    origin = np.zeros((1, 2))
    assert metrics.min_dtw_distance(origin, [np.array([[1.5, 0.0]]), np.array([[1.0, 0.0]])]) == 1.0
    assert calls == [([[1.0, 0.0]], np.inf, 1.0)] and tests == []
    calls.clear()
    a = np.array([[0.0, 0.0], [10.0, 0.0]])
    near, far = a + [0.0, 0.5], (a + [0.0, 0.5])[::-1].copy()
    assert metrics.dtw_lower_bound(a, [near, far]).tolist() == [1.0, 1.0]
    assert metrics.min_dtw_distance(a, [near, far]) == 1.0
    assert calls == [(near.tolist(), np.inf, 1.0)]
    assert tests == [(far.tolist(), 1.0 + metrics._BOUND_MARGIN, True)]


def test_min_dtw_on_a_long_parked_path_calls_dtaidistance_once(monkeypatch):
    """A path that creeps for 3,000 samples near a point (a 30 T grid rollout parked at a
    spurious equilibrium) against 7 references whose bounds are close: only the nearest
    reference is computed by dtaidistance; the compiled test rules out the others."""
    from lfdbench import metrics

    rng = np.random.default_rng(21)
    head = np.linspace([40.0, 30.0], [5.0, 5.0], 200)
    park = np.linspace([5.0, 5.0], [4.0, 4.2], 3000)
    a = np.vstack([head, park])
    refs = [np.linspace([40.0, 30.0], [0.0, 0.0], 300) + rng.normal(0, 0.5, (300, 2))
            for _ in range(7)]
    calls = []
    real = metrics.dtw_distance
    monkeypatch.setattr(metrics, "dtw_distance",
                        lambda x, y, max_dist=None: calls.append(max_dist) or real(x, y, max_dist))
    got = metrics.min_dtw_distance(a, refs)
    assert got == min(real(a, b) for b in refs)
    assert calls == [np.inf]


def _block_bound(a, b, block):
    """The docstring's bound written out sample by sample (the test oracle): the larger of
    sum_i max(min_j |c_i - b_j| - |a_i - c_i|, 0), c_i the first sample of i's block, and
    sum_j min_i |a_i - b_j|."""
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    heads = (np.arange(len(a)) // block) * block
    from_a = sum(max(d[h].min() - np.linalg.norm(a[i] - a[h]), 0.0) for i, h in enumerate(heads))
    return max(from_a, d.min(axis=0).sum())


@pytest.mark.parametrize("dtype", [np.float64, np.uint8])
def test_dtw_lower_bound_values(dtype):
    """Closed forms of the docstring's bound (also for unsigned pixel coordinates).
    - a single point (0,0) against (1,0), (2,0), (3,0): sum_j |b_j| = 6, which is the DTW
      itself (every pair (0, j) is on the path);
    - a = (1,1), (2,1), (3,1) (one block, head (1,1)) against the point (1,5): the nearest
      distance of the head is 4, minus |a_i - head| = 0, 1, 2: 4 + 3 + 2 = 9 (> sum_j = 4);
    - a path against itself: 0, its DTW."""
    from lfdbench.metrics import dtw_lower_bound

    pt = np.zeros((1, 2), dtype)
    line = np.array([[1, 0], [2, 0], [3, 0]], dtype)
    assert dtw_lower_bound(pt, [line]).tolist() == [6.0]
    assert dtw_distance(pt, line) == 6.0
    a = np.array([[1, 1], [2, 1], [3, 1]], dtype)
    assert dtw_lower_bound(a, [np.array([[1, 5]], dtype)]) == pytest.approx([9.0], rel=1e-12)
    # the same walked backwards against (3,5): head (3,1), the steps back are -1 and -2
    assert dtw_lower_bound(a[::-1], [np.array([[3, 5]], dtype)]) == pytest.approx([9.0], rel=1e-12)
    walk = np.round(np.cumsum(np.random.default_rng(2).uniform(0, 3, (40, 2)), axis=0))
    walk = walk.astype(dtype)
    assert dtw_lower_bound(walk, [walk]).tolist() == [0.0]


def test_dtw_lower_bound_over_blocks_is_the_formula():
    """A path longer than a block (a_i = (i, 0), i < 40, blocks of _BOUND_BLOCK samples)
    against the point (0, 10) and a short random path: equal to the formula computed sample by
    sample (each sample measured from the first sample of its own block)."""
    from lfdbench.metrics import _BOUND_BLOCK, dtw_lower_bound

    assert 40 > 2 * _BOUND_BLOCK
    a = np.stack([np.arange(40.0), np.zeros(40)], 1)
    refs = [np.array([[0.0, 10.0]]),
            np.cumsum(np.random.default_rng(4).standard_normal((15, 2)), axis=0) + [20.0, 3.0]]
    got = dtw_lower_bound(a, refs)
    assert got == pytest.approx([_block_bound(a, b, _BOUND_BLOCK) for b in refs], rel=1e-12)
    assert got[0] > 10.0 * 40 / 4  # the sample-wise sum dominates the point's own distance


def test_dtw_lower_bound_claims_nothing_for_an_empty_or_non_finite_reference():
    """No bound (0) for an empty reference or one with a non-finite sample, and the references
    after it still get theirs: (3,4) against a = (0,0), (1,1) (one block, head (0,0)) is
    (5 - 0) + (5 - |(1,1)|) = 10 - sqrt(2), below its DTW sum_i |a_i - (3,4)| = 5 + sqrt(13)."""
    from lfdbench.metrics import dtw_lower_bound

    a = np.array([[0.0, 0.0], [1.0, 1.0]])
    refs = [np.zeros((0, 2)), np.array([[np.nan, 0.0]]), np.array([[np.inf, 0.0]]),
            np.array([[3.0, 4.0]])]
    assert dtw_lower_bound(a, refs) == pytest.approx([0, 0, 0, 10 - np.sqrt(2)], rel=1e-12)
    empty = dtw_lower_bound(np.zeros((0, 2)), refs)
    assert empty.shape == (4,) and not empty.any()


def test_a_path_with_a_non_finite_sample_gets_no_bound_and_min_dtw_still_answers():
    """A non-finite sample of ``a`` claims no bound against any reference (0, as the docstring
    says) instead of failing in the nearest-neighbour tree. ``min_dtw_distance`` ignores a
    reference whose distance is NaN: inf when none is finite; against a NaN reference and
    (3,4), the path (0,0), (1,1) gets its DTW to (3,4), sum_i |a_i - (3,4)| = 5 + sqrt(13)."""
    from lfdbench.metrics import dtw_lower_bound, min_dtw_distance

    bad = np.array([[0.0, 0.0], [np.nan, 1.0]])
    refs = [np.array([[3.0, 4.0]]), np.array([[1.0, 0.0]])]
    assert dtw_lower_bound(bad, refs).tolist() == [0.0, 0.0]
    assert min_dtw_distance(bad, refs) == np.inf
    good = np.array([[0.0, 0.0], [1.0, 1.0]])
    assert min_dtw_distance(good, [np.array([[np.nan, 0.0]]), np.array([[3.0, 4.0]])]) == \
        pytest.approx(5 + np.sqrt(13), rel=1e-12)


def test_pointwise_error_is_the_mean_distance_of_paired_samples():
    """a = (1,1), (0,0); b = (4,5), (0,2): distances |(-3,-4)| = 5 and 2, mean 3.5."""
    a = np.array([[1.0, 1.0], [0.0, 0.0]])
    b = np.array([[4.0, 5.0], [0.0, 2.0]])
    assert mean_pointwise_error(a, b) == 3.5
    assert mean_pointwise_error(b, a) == 3.5


def test_grid_starts_come_in_c_order():
    """Start r of the grid is (axis-0 value r // n, axis-1 value r % n): the last axis varies
    fastest (the order in which the grid rollouts are stored and numbered)."""
    x = np.array([[0.0, 0.0], [3.0, 30.0]])
    g = grid_starts(x, 4)
    expected = [[i, 10.0 * j] for i in range(4) for j in range(4)]
    assert g.tolist() == expected


@pytest.mark.parametrize("metric", [mean_pointwise_error, swept_error_area])
def test_paths_of_different_shapes_are_one_clear_error(metric):
    """Both time-paired metrics name the problem and both shapes."""
    with pytest.raises(ValueError, match=r"same shape, got \(4, 2\) and \(3, 2\)"):
        metric(np.zeros((4, 2)), np.ones((3, 2)))


def _exact_nearest(a, b):
    """min_j |a_i - b_j| for every sample of a: the tightest valid per-sample bound."""
    return np.linalg.norm(a[:, None] - b[None], axis=2).min(axis=1)


def _rest(per_sample):
    """rest[i] = sum of per_sample after i (what the compiled test takes)."""
    return np.concatenate([np.cumsum(per_sample[::-1])[::-1][1:], [0.0]])


@pytest.mark.parametrize("n_dims", [1, 2, 3])
def test_compiled_dtw_test_decides_against_the_oracle(n_dims):
    """``_dtw.exceeds`` is True just above the distance's reach and False at or just below
    it: with the exact nearest-sample bounds, with no bound (rest = 0), on random walks of
    1-60 samples in 1-3 dimensions, including single samples."""
    from lfdbench import _dtw

    rng = np.random.default_rng(30 + n_dims)
    for trial in range(60):
        a = np.cumsum(rng.standard_normal((int(rng.integers(1, 60)), n_dims)), axis=0)
        b = np.cumsum(rng.standard_normal((int(rng.integers(1, 60)), n_dims)), axis=0)
        true = dtw_distance_reference(a, b)
        for rest in (_rest(_exact_nearest(a, b)), np.zeros(len(a))):
            assert _dtw.exceeds(a, b, rest, true * (1 - 1e-9) - 1e-12), trial
            assert not _dtw.exceeds(a, b, rest, true * (1 + 1e-9) + 1e-12), trial


def test_compiled_dtw_test_on_hand_made_paths():
    """a = (0), (10) against b = (0), (10): DTW 0; against b reversed: the path pays 10 at
    both ends, 20. Against the single sample (4): 4 + 6 = 10, with or without the valid
    bound rest = (6, 0) (sample (10) is 6 from (4))."""
    from lfdbench import _dtw

    a = np.array([[0.0], [10.0]])
    assert not _dtw.exceeds(a, a.copy(), np.zeros(2), 0.0)
    assert _dtw.exceeds(a, a[::-1].copy(), np.zeros(2), 19.999)
    assert not _dtw.exceeds(a, a[::-1].copy(), np.zeros(2), 20.0)
    assert _dtw.exceeds(a, np.array([[4.0]]), np.array([6.0, 0.0]), 9.999)
    assert not _dtw.exceeds(a, np.array([[4.0]]), np.array([6.0, 0.0]), 10.0)
    assert not _dtw.exceeds(a, np.array([[4.0]]), np.zeros(2), 10.0)
    assert _dtw.exceeds(a, np.array([[4.0]]), np.zeros(2), 9.999)


def test_min_dtw_per_sample_bounds_sum_to_the_first_bound():
    """The per-sample bounds the compiled test is given are those whose sum is the first of
    the two sums of :func:`dtw_lower_bound`, and none exceeds the sample's true distance to
    the reference."""
    from lfdbench.metrics import _nearest_bounds, dtw_lower_bound

    rng = np.random.default_rng(12)
    a = np.cumsum(rng.standard_normal((257, 2)), axis=0)
    refs = [np.cumsum(rng.standard_normal((90, 2)), axis=0) for _ in range(3)]
    per_sample, bounds = _nearest_bounds(a, refs)
    assert bounds.tolist() == dtw_lower_bound(a, refs).tolist()
    for b, rows, bound in zip(refs, per_sample, bounds):
        assert rows.shape == (257,) and rows.sum() <= bound
        assert np.all(rows <= _exact_nearest(a, b) + 1e-12)
