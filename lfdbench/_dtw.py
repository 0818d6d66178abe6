"""A compiled test of ``DTW(a, b) > limit`` that gives up on a path as soon as it can.

:func:`lfdbench.metrics.min_dtw_distance` uses it to rule out references that cannot be the
nearest. The distance itself always comes from dtaidistance (:func:`lfdbench.metrics.dtw_distance`):
this kernel only decides, so GridDTWD's values do not depend on it.

Why it pays: a grid rollout that creeps towards a spurious equilibrium for 30 T has ~30,000
samples, and several demonstrations are within a fraction of a percent of the nearest.
dtaidistance's ``max_dist`` gives up only when a whole row of the cumulative cost exceeds the
limit, which for such a rollout happens near its end. Here each row's minimum is added to a
lower bound on what the rows after it must still cost (``rest``: every later sample of ``a``
lies on the warping path at least once, at no less than its distance to the nearest sample of
``b``), so the test stops once that sum passes the limit: at a small fraction of the rows for
a reference that loses.
"""

from __future__ import annotations

import math

import numpy as np

from .compiled import njit


@njit()
def exceeds(a, b, rest, limit):
    """Whether the DTW distance (sum of Euclidean costs) of ``a`` and ``b`` exceeds ``limit``.

    The cumulative-cost recursion of DTW, row by row (a row: one sample of ``a``), where a
    cell whose cost so far plus ``rest`` of its row exceeds ``limit`` is dropped: no path
    through it can end within the limit. Each row is computed only over the columns that a
    kept cell of the row before can reach, so the work shrinks to a band around the paths
    that can still win; the answer is True once a whole row is dropped.

    Parameters
    ----------
    a : ndarray, shape (n_a, n_dims)
    b : ndarray, shape (n_b, n_dims)
    rest : ndarray, shape (n_a,)
        ``rest[i]``: a lower bound on the cost of the warping path's cells in rows ``i+1``
        onwards (0 for the last row).
    limit : float

    Returns
    -------
    bool
        True only if the distance is above ``limit`` (up to rounding of the sums, far below
        any margin a caller adds to ``limit``); False if it may be at or below it.
    """
    n, m = a.shape[0], b.shape[0]
    n_dims = a.shape[1]
    inf = math.inf
    prev = np.empty(m)
    cur = np.empty(m)
    kept_lo, kept_hi = 0, 0  # columns of the row before that hold kept cells (row -1: none)
    for i in range(n):
        lo, hi = -1, -1
        left = inf  # the cell to the left in this row
        j = kept_lo if i > 0 else 0
        while j < m:
            if i == 0:
                before = 0.0 if j == 0 else left
            else:
                up = prev[j] if j <= kept_hi else inf
                diag = prev[j - 1] if kept_lo < j <= kept_hi + 1 else inf
                before = min(up, diag, left)
            if before == inf and (i == 0 or j > kept_hi):
                break  # no kept cell reaches this column or any further one
            s = 0.0
            for d in range(n_dims):
                diff = a[i, d] - b[j, d]
                s += diff * diff
            value = math.sqrt(s) + before
            if value + rest[i] > limit:
                value = inf
            elif lo < 0:
                lo = j
            if value < inf:
                hi = j
            cur[j] = value
            left = value
            j += 1
        if lo < 0:
            return True
        prev, cur = cur, prev
        kept_lo, kept_hi = lo, hi
    return kept_hi != m - 1


def warm_up() -> None:
    """Load (or compile, on a cold cache) the kernel by running it once on tiny paths, with
    the reference writeable and read-only (a task's demonstrations are read-only: numba
    compiles one variant for each)."""
    one = np.zeros((1, 2))
    frozen = one.copy()
    frozen.flags.writeable = False
    for ref in (one, frozen):
        exceeds(one, ref, np.zeros(1), 1.0)
