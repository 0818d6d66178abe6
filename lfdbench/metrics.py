"""Trajectory metrics shared by every task and method.

Each function takes sampled paths as arrays of shape ``(n_steps, n_dims)`` and
returns a float in the paths' units. Definitions follow the seed paper's
Table 1 (each task's protocol document says how it applies them) and, for the
extra metrics, their sources (cited per function).
"""

from __future__ import annotations

import numpy as np
from dtaidistance import dtw_ndim


def mean_pointwise_error(a: np.ndarray, b: np.ndarray) -> float:
    """(1/N) sum_t ||a(t) - b(t)||_2 for paths sampled at the same times.

    Parameters
    ----------
    a, b : ndarray, shape (n_steps, n_dims)
    """
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    if a.shape != b.shape:
        raise ValueError(f"paths must have the same shape, got {a.shape} and {b.shape}")
    return float(np.mean(np.linalg.norm(a - b, axis=1)))


def dtw_distance(a: np.ndarray, b: np.ndarray, max_dist: float | None = None) -> float:
    """Dynamic-time-warping distance with Euclidean local cost, plain accumulated sum.

    dtaidistance's default (``inner_dist='squared euclidean'``) accumulates
    squared distances and returns the square root of the sum; the protocol's
    GridDTWD is the unnormalised sum of Euclidean distances along the optimal
    warping path, which is ``inner_dist='euclidean'`` (checked against a
    direct implementation in the tests).

    Parameters
    ----------
    a : ndarray, shape (n_a, n_dims)
    b : ndarray, shape (n_b, n_dims)
    max_dist : float, optional
        Give up (and return inf) once the distance is known to exceed this.
    """
    # dtaidistance's C kernel needs writeable buffers (demonstrations are read-only)
    a = np.array(a, dtype=np.double, order="C", copy=True)
    b = np.array(b, dtype=np.double, order="C", copy=True)
    extra = {} if max_dist is None or not np.isfinite(max_dist) else {"max_dist": float(max_dist)}
    return float(dtw_ndim.distance(a, b, inner_dist="euclidean", use_c=True, **extra))


def min_dtw_distance(a: np.ndarray, refs) -> float:
    """Smallest :func:`dtw_distance` from ``a`` to any of ``refs``.

    Exact: every distance that can be the smallest is dtaidistance's. The references are
    taken in the order of a lower bound on their DTW distance (:func:`dtw_lower_bound`); a
    reference whose bound already exceeds the best distance so far is not computed. One
    whose bound does not is first tested by :func:`lfdbench._dtw.exceeds`, which stops as
    soon as the cost so far plus a lower bound on the rest of the path passes the best
    (a 30 T grid rollout that never reaches the goal has tens of thousands of samples, and
    several demonstrations are within a fraction of a percent of the nearest); only one that
    passes the test is computed, and abandoned once it cannot beat the best
    (dtaidistance's ``max_dist``). A reference whose distance is NaN (a non-finite sample)
    is ignored: inf if no distance is finite.

    Parameters
    ----------
    a : ndarray, shape (n_a, n_dims)
    refs : sequence of ndarray, each (n_b, n_dims)
    """
    refs = list(refs)  # the callees convert a and the references to float arrays
    if len(refs) > 1:
        per_sample, bounds = _nearest_bounds(a, refs)
    else:
        per_sample, bounds = [None] * len(refs), np.zeros(len(refs))
    best = np.inf
    for k in np.argsort(bounds, kind="stable"):
        # the bounds and dtaidistance's sum round differently: keep a margin far above both
        # rounding errors (relative ~n * 1e-16) so no reference that could win is skipped
        limit = best * (1.0 + _BOUND_MARGIN)
        if bounds[k] > limit:
            break  # this and every later reference's distance exceed the best
        if np.isfinite(best) and per_sample[k] is not None and _exceeds(a, refs[k],
                                                                         per_sample[k], limit):
            continue
        best = min(best, dtw_distance(a, refs[k], max_dist=best))
    return float(best)


def _exceeds(a, ref, per_sample, limit) -> bool:
    """:func:`lfdbench._dtw.exceeds` with ``rest[i]`` the sum of ``per_sample`` after ``i``."""
    from . import _dtw  # numba: loaded on first use, not with lfdbench

    rest = np.zeros(len(per_sample))
    rest[:-1] = np.cumsum(per_sample[::-1])[::-1][1:]
    return bool(_dtw.exceeds(np.ascontiguousarray(a, dtype=float),
                             np.ascontiguousarray(ref, dtype=float), rest, float(limit)))


#: relative slack of the DTW lower bound against rounding (see :func:`min_dtw_distance`)
_BOUND_MARGIN = 1e-9
#: samples of ``a`` summarised by one nearest-neighbour query in :func:`dtw_lower_bound`
_BOUND_BLOCK = 16


def dtw_lower_bound(a: np.ndarray, refs) -> np.ndarray:
    """A lower bound on :func:`dtw_distance` from ``a`` to each of ``refs``.

    Every sample of either path lies on the warping path at least once, at a cost
    no lower than its distance to the nearest sample of the other path, so
    ``DTW(a, b) >= sum_i min_j |a_i - b_j|`` and ``>= sum_j min_i |a_i - b_j|``; the
    bound is the larger of the two. The first sum is itself bounded from below
    through blocks of consecutive samples of ``a`` (a rollout's samples are close
    together): by the triangle inequality ``min_j |a_i - b_j| >= min_j |c - b_j| -
    |a_i - c|`` for the block's first sample ``c``, so one nearest-neighbour query
    serves the whole block.

    Parameters
    ----------
    a : ndarray, shape (n_a, n_dims)
    refs : sequence of ndarray, each (n_b, n_dims)

    Returns
    -------
    ndarray, shape (len(refs),)
        0 (no bound claimed) where ``a`` or the reference is empty or has a
        non-finite sample.
    """
    return _nearest_bounds(a, refs)[1]


def _nearest_bounds(a, refs) -> tuple[list, np.ndarray]:
    """:func:`dtw_lower_bound`'s bounds, and per reference the lower bounds on each sample of
    ``a``'s distance to it that the first sum adds up (shape ``(n_a,)``; None where no bound
    is claimed)."""
    from scipy.spatial import cKDTree

    a = np.asarray(a, float)
    n_a = len(a)
    if n_a == 0 or not np.all(np.isfinite(a)):  # (cKDTree refuses a non-finite a)
        return [None] * len(refs), np.zeros(len(refs))
    heads = np.arange(0, n_a, _BOUND_BLOCK)
    block_of = np.arange(n_a) // _BOUND_BLOCK
    # |a_i - c| for the first sample c of each sample's block
    to_head = np.linalg.norm(a - a[heads][block_of], axis=1)
    tree_a = cKDTree(a)
    per_sample, out = [], np.empty(len(refs))
    for k, b in enumerate(refs):  # cKDTree converts b
        if len(b) == 0 or not np.all(np.isfinite(b)):
            per_sample.append(None)
            out[k] = 0.0
            continue
        head_nn = cKDTree(b).query(a[heads])[0]
        per_sample.append(np.maximum(head_nn[block_of] - to_head, 0.0))
        from_b = tree_a.query(b)[0].sum()
        out[k] = max(per_sample[-1].sum(), from_b)
    return per_sample, out


def normalised_dtw(rollout: np.ndarray, demo: np.ndarray) -> float:
    """DTW distance divided by the number of demonstration samples (mean cost per sample)."""
    return dtw_distance(rollout, demo) / len(demo)


def discrete_frechet(a: np.ndarray, b: np.ndarray) -> float:
    """Discrete Fréchet distance (Eiter and Mannila 1994) between two paths.

    Parameters
    ----------
    a : ndarray, shape (n_a, n_dims)
    b : ndarray, shape (n_b, n_dims)
    """
    return float(discrete_frechet_batch(np.asarray(a)[None], np.asarray(b)[None])[0])  # casts there


def discrete_frechet_batch(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Discrete Fréchet distances of k pairs of paths at once.

    The coupling recursion
    ``c[i, j] = max(d[i, j], min(c[i-1, j], c[i-1, j-1], c[i, j-1]))`` is
    vectorised along anti-diagonals ``i + j = s`` (only the last two kept) and
    across the k pairs. Each diagonal is stored at full length ``n_a`` (indexed by
    ``i``, one slot in front for ``i = -1``) with ``inf`` outside the matrix, so a
    diagonal costs a few whole-array operations and no index bookkeeping; only
    ``min`` and ``max`` act on the distances, so the result is exact.

    Parameters
    ----------
    A : ndarray, shape (k, n_a, n_dims)
    B : ndarray, shape (k, n_b, n_dims)

    Returns
    -------
    ndarray, shape (k,)
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    k, n, m = A.shape[0], A.shape[1], B.shape[1]
    B_rev = np.ascontiguousarray(B[:, ::-1])  # columns s-lo down to s-hi as one slice
    # slot p of a diagonal holds row i = p - 1; slot 0 (row -1) and rows off the matrix are inf.
    # Three buffers in turn (diagonals s, s-1, s-2); lo and hi never decrease with s, so a
    # reused buffer only needs its slots below the new lo reset.
    bufs = [np.full((k, n + 1), np.inf) for _ in range(3)]
    best = np.empty((k, n))
    for s in range(n + m - 1):
        lo, hi = max(0, s - m + 1), min(n - 1, s)
        cur, prev, prev2 = bufs[s % 3], bufs[(s - 1) % 3], bufs[(s - 2) % 3]
        b = B_rev[:, m - 1 - s + lo:m - s + hi]  # B[:, s - i] for i = lo..hi
        d = np.sqrt(((A[:, lo:hi + 1] - b) ** 2).sum(axis=2))  # (k, hi - lo + 1)
        cur[:, :lo + 1] = np.inf
        if s == 0:
            cur[:, 1] = d[:, 0]
        else:
            # c[i-1, j] and c[i, j-1] lie on diagonal s-1 (rows i-1, i); c[i-1, j-1] on s-2
            w = best[:, :hi + 1 - lo]
            np.minimum(prev[:, lo:hi + 1], prev[:, lo + 1:hi + 2], out=w)
            np.minimum(w, prev2[:, lo:hi + 1], out=w)
            np.maximum(d, w, out=cur[:, lo + 1:hi + 2])
    return bufs[(n + m - 2) % 3][:, n].copy()


def swept_error_area(demo: np.ndarray, rollout: np.ndarray) -> float:
    """Swept error area (Lemme et al. 2015), for paths sampled at the same times.

    The area between the two paths, summed over consecutive sample pairs: for
    each k, the quadrilateral ``demo[k], demo[k+1], rollout[k+1], rollout[k]``,
    whose area is taken as that of its two triangles
    (``demo[k], demo[k+1], rollout[k+1]`` and ``demo[k], rollout[k+1], rollout[k]``)
    so the definition holds in any dimension.

    Parameters
    ----------
    demo, rollout : ndarray, shape (n_steps, n_dims)
    """
    p = np.asarray(demo, float)
    q = np.asarray(rollout, float)
    if p.shape != q.shape:
        raise ValueError(f"paths must have the same shape, got {p.shape} and {q.shape}")
    return float(np.sum(_triangle_area(p[:-1], p[1:], q[1:]) + _triangle_area(p[:-1], q[1:], q[:-1])))


def _triangle_area(a, b, c):
    u = b - a
    v = c - a
    uu = np.einsum("ij,ij->i", u, u)
    vv = np.einsum("ij,ij->i", v, v)
    uv = np.einsum("ij,ij->i", u, v)
    return 0.5 * np.sqrt(np.maximum(uu * vv - uv * uv, 0.0))


def grid_starts(x: np.ndarray, n_per_axis: int = 4) -> np.ndarray:
    """Starts on a regular grid over a path's bounding box.

    Per axis from ``floor(min)`` to ``ceil(max)`` in ``n_per_axis - 1`` equal
    steps (the protocol's 4x4 grid over demonstration 1), in C order: the last
    axis varies fastest.

    Parameters
    ----------
    x : ndarray, shape (n_steps, n_dims)

    Returns
    -------
    ndarray, shape (n_per_axis ** n_dims, n_dims)
    """
    x = np.asarray(x, float)
    axes = [np.linspace(np.floor(x[:, k].min()), np.ceil(x[:, k].max()), n_per_axis)
            for k in range(x.shape[1])]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)
