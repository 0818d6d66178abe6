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

    Exact: each later reference is abandoned once it cannot beat the best so far
    (dtaidistance's ``max_dist``); that saves the most when the references differ a
    lot, and little on a 30 T rollout that never reaches the goal.

    Parameters
    ----------
    a : ndarray, shape (n_a, n_dims)
    refs : sequence of ndarray, each (n_b, n_dims)
    """
    best = np.inf
    for b in refs:
        best = min(best, dtw_distance(a, b, max_dist=best))
    return float(best)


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
    return float(discrete_frechet_batch(np.asarray(a, float)[None], np.asarray(b, float)[None])[0])


def discrete_frechet_batch(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Discrete Fréchet distances of k pairs of paths at once.

    The coupling recursion
    ``c[i, j] = max(d[i, j], min(c[i-1, j], c[i-1, j-1], c[i, j-1]))`` is
    vectorised along anti-diagonals ``i + j = s`` (only the last two kept) and
    across the k pairs.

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
    n, m = A.shape[1], B.shape[1]
    prev2 = prev = None
    lo_prev2 = lo_prev = 0
    for s in range(n + m - 1):
        lo, hi = max(0, s - m + 1), min(n - 1, s)
        i = np.arange(lo, hi + 1)
        d = np.sqrt(((A[:, i] - B[:, s - i]) ** 2).sum(axis=2))  # (k, len(i))
        if s == 0:
            cur = d
        else:
            best = np.full(d.shape, np.inf)
            # c[i-1, j] and c[i, j-1] lie on diagonal s-1, at rows i-1 and i
            for rows in (i - 1, i):
                ok = (rows >= lo_prev) & (rows < lo_prev + prev.shape[1])
                best[:, ok] = np.minimum(best[:, ok], prev[:, rows[ok] - lo_prev])
            if s >= 2:  # c[i-1, j-1] lies on diagonal s-2, at row i-1
                rows = i - 1
                ok = (rows >= lo_prev2) & (rows < lo_prev2 + prev2.shape[1])
                best[:, ok] = np.minimum(best[:, ok], prev2[:, rows[ok] - lo_prev2])
            cur = np.maximum(d, best)
        prev2, lo_prev2 = prev, lo_prev
        prev, lo_prev = cur, lo
    return prev[:, -1].copy()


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
    steps (the protocol's 4x4 grid over demonstration 1).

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
