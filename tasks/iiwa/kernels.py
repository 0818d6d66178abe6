"""The obstacle modulation's two per-step costs as compiled (numba) kernels.

:meth:`ObstacleModulation.repulsion <lfdbench.tasks.iiwa.modulation.ObstacleModulation.repulsion>`
sums, per state row ``x`` and control step,

    h(x) = sum_j count_j (x - j) / ||x - j||^r

over the distinct IK-map configurations ``j`` of the obstacle voxels (5,900 for the static
obstacle, up to 39,000 for the moving one), in the map's sampled joints (4 in the
published map), a term with ``x == j`` contributing zero. The numpy reference
(``ObstacleModulation._numpy_repulsion``) makes about ten passes over those arrays per row;
:func:`repulsion` makes one, about five times faster per call:

- ``||x - j||^r`` as ``(||x - j||^2)^(r / 2)``: by repeated squaring where ``r / 2`` is a
  whole number below 128 (``r = 10``: ``v * (v^2)^2``), else by ``pow``. Either differs from
  numpy's ``sqrt`` then ``power`` by a few ulp;
- the configurations in blocks of :data:`LANES`, configuration ``j`` adding to partial sum
  ``j mod LANES``: no step differs between the lanes, so the compiler runs them as vectors
  (numba compiles without fast-math, so it could not vectorise one running sum); the
  partial sums are added at the end.

The sum is thus taken in another order than numpy's matrix-vector product: the two agree
to rounding, not bit for bit (``tests/test_iiwa_kernels.py``). A NaN state gives NaN as in
numpy (the zero term adds ``0 * (x - j)``, not nothing); a term whose power underflows to 0
gives inf, as numpy's division does.

:func:`move_obstacle` is the bookkeeping behind those configurations when the obstacle's
voxels change (a moving obstacle: every few control steps): the per-configuration voxel
counts updated for the voxels that came and went, the occupied configurations merged
sorted, their joints gathered. Integers and copies only: equal to the numpy reference
(``ObstacleModulation._numpy_move``) exactly.

Importing this module imports numba (through :func:`lfdbench.njit`: the harness's disk
cache and compile options) and loads the kernels, compiled for their one signature each
(C-ordered float64 arrays), from that cache or compiles it on an empty one. The iiwa task
names it in its ``preload``: plugin discovery never imports it, a sweep worker does once
before it forks its jobs.
"""

from __future__ import annotations

import time

import numpy as np

from lfdbench import import_numba, njit, numba_cache_folder

_start = time.perf_counter()
NUMBA_VERSION = import_numba().__version__

#: configurations per block, each in its own lane of partial sums
LANES = 256
#: the sampled joints the kernel takes (fewer are padded with zero rows: exact)
N_SAMPLED = 4
#: bits of a whole ``r / 2`` taken by repeated squaring (up to 127; beyond, ``pow``)
_BITS = 7


@njit("float64[:, ::1](float64[:, ::1], float64[:, ::1], float64[::1], float64)")
def repulsion(X, columns, counts, r):
    """``h`` at the states ``X`` for the configurations ``columns`` and their voxel counts.

    Parameters
    ----------
    X : ndarray, shape (n_points, 4)
        The states' sampled joints.
    columns : ndarray, shape (4, n_configs)
        The configurations' sampled joints, joint by joint.
    counts : ndarray, shape (n_configs,)
        How many obstacle voxels each configuration occupies.
    r : float
        Decay exponent.

    Returns
    -------
    ndarray, shape (n_points, 4)
    """
    n = columns.shape[1]
    if X.shape[1] != N_SAMPLED or columns.shape[0] != N_SAMPLED or counts.shape[0] != n:
        raise ValueError("repulsion: X (n_points, 4), columns (4, n_configs), counts (n_configs,)")
    half = 0.5 * r
    whole = half == np.floor(half) and 0.0 <= half < 2.0 ** _BITS
    bits = np.zeros(_BITS, np.bool_)
    if whole:
        e = int(half)
        for b in range(_BITS):
            bits[b] = (e >> b) & 1 == 1
    acc = np.empty((N_SAMPLED, LANES))
    out = np.zeros((X.shape[0], N_SAMPLED))
    for i in range(X.shape[0]):
        x0, x1, x2, x3 = X[i, 0], X[i, 1], X[i, 2], X[i, 3]
        acc[:] = 0.0
        a0, a1, a2, a3 = acc[0], acc[1], acc[2], acc[3]
        for base in range(0, n, LANES):
            m = min(LANES, n - base)
            c0, c1 = columns[0, base:base + m], columns[1, base:base + m]
            c2, c3 = columns[2, base:base + m], columns[3, base:base + m]
            cn = counts[base:base + m]
            # one loop per kind of power, with no branch inside (it would stop the lanes
            # running as one vector); x == j (0/0) adds 0 * (x - j), so NaN stays NaN as in numpy
            if whole:
                for lane in range(m):
                    d0, d1, d2, d3 = x0 - c0[lane], x1 - c1[lane], x2 - c2[lane], x3 - c3[lane]
                    v = d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3  # ||x - j||^2
                    p, sq = 1.0, v
                    for b in range(_BITS):  # times 1.0 where a bit is 0: exact
                        p *= sq if bits[b] else 1.0
                        sq *= sq
                    s = cn[lane] / p
                    s = s if v > 0.0 else 0.0  # a select; a load inside the branch is not
                    a0[lane] += d0 * s
                    a1[lane] += d1 * s
                    a2[lane] += d2 * s
                    a3[lane] += d3 * s
            else:
                for lane in range(m):
                    d0, d1, d2, d3 = x0 - c0[lane], x1 - c1[lane], x2 - c2[lane], x3 - c3[lane]
                    v = d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3
                    s = cn[lane] / v ** half
                    s = s if v > 0.0 else 0.0
                    a0[lane] += d0 * s
                    a1[lane] += d1 * s
                    a2[lane] += d2 * s
                    a3[lane] += d3 * s
        for k in range(N_SAMPLED):
            total = 0.0
            for lane in range(LANES):
                total += acc[k, lane]
            out[i, k] = total
    return out


@njit(cache=False)
def _missing_from(a, b):
    """The elements of sorted distinct ``a`` not in sorted distinct ``b``, sorted."""
    out = np.empty(len(a), np.int64)
    n, j = 0, 0
    for v in a:
        while j < len(b) and b[j] < v:
            j += 1
        if j == len(b) or b[j] != v:
            out[n] = v
            n += 1
    return out[:n]


def _readonly(dtype):
    """A C-ordered read-only 1-D array type (the map's arrays are memory-mapped read-only)."""
    return _types.Array(dtype, 1, "C", readonly=True)


_types = import_numba().types


@njit(_types.Tuple((_types.int64[::1], _types.float64[:, ::1], _types.float64[::1]))(
    _types.int32[::1], _readonly(_types.int64), _readonly(_types.int32), _types.int64[::1],
    _types.int64[::1], _types.int64[::1], _types.float64[:, ::1]))
def move_obstacle(counts, indptr, indices, before, after, distinct, all_columns):
    """The obstacle's voxels change from ``before`` to ``after``: update how many of them
    each configuration occupies, and gather the configurations occupied now.

    Parameters
    ----------
    counts : ndarray of int32, shape (n_configs,)
        Per map configuration, how many of the ``before`` voxels hold it; updated in place.
    indptr, indices : ndarray
        The map's voxel -> configurations lists (each lists a configuration once).
    before, after : ndarray of int64
        Sorted distinct voxel indices.
    distinct : ndarray of int64, shape (n_before,)
        The configurations with ``counts > 0`` before, sorted.
    all_columns : ndarray, shape (n_sampled, n_configs)
        Every configuration's sampled joints, joint by joint.

    Returns
    -------
    distinct : ndarray of int64, shape (n_after,)
        The configurations occupied now, sorted.
    columns : ndarray, shape (n_sampled, n_after)
        Their sampled joints.
    weights : ndarray, shape (n_after,)
        Their counts, as float64.
    """
    entered, left = _missing_from(after, before), _missing_from(before, after)
    n_in = 0
    for v in entered:
        n_in += indptr[v + 1] - indptr[v]
    fresh = np.empty(n_in, np.int64)  # configurations from no obstacle voxel to one
    n_fresh = 0
    for v in entered:  # all increments before any decrement, as the numpy bookkeeping does
        for q in range(indptr[v], indptr[v + 1]):
            c = indices[q]
            if counts[c] == 0:
                fresh[n_fresh] = c
                n_fresh += 1
            counts[c] += 1
    gone = False
    for v in left:  # a fresh configuration is in no left voxel (it had count 0): it stays
        for q in range(indptr[v], indptr[v + 1]):
            c = indices[q]
            counts[c] -= 1
            gone |= counts[c] == 0
    kept = distinct[counts[distinct] > 0] if gone else distinct
    fresh = np.sort(fresh[:n_fresh])
    # merge the two sorted, disjoint lists
    n = len(kept) + n_fresh
    out = np.empty(n, np.int64)
    i, j = 0, 0
    for t in range(n):
        if j == n_fresh or (i < len(kept) and kept[i] < fresh[j]):
            out[t] = kept[i]
            i += 1
        else:
            out[t] = fresh[j]
            j += 1
    n_sampled = all_columns.shape[0]
    columns = np.empty((n_sampled, n))
    weights = np.empty(n)
    for k in range(n_sampled):
        row = all_columns[k]
        for t in range(n):
            columns[k, t] = row[out[t]]
    for t in range(n):
        weights[t] = counts[out[t]]
    return out, columns, weights


#: seconds this module's import took (numba's import and the kernel's load or compilation)
LOAD_SECONDS = time.perf_counter() - _start
CACHE_FOLDER = str(numba_cache_folder())
