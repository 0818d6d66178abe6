"""The obstacle modulation's repulsion sum as a compiled (numba) kernel.

:meth:`ObstacleModulation.repulsion <lfdbench.tasks.iiwa.modulation.ObstacleModulation.repulsion>`
sums, per state row ``x`` and control step,

    h(x) = sum_j count_j (x - j) / ||x - j||^r

over the distinct IK-map configurations ``j`` of the obstacle voxels (5,900 for the static
obstacle, up to 39,000 for the moving one), in the map's sampled joints (4 in the
published map), a term with ``x == j`` contributing zero. The numpy reference
(``ObstacleModulation._numpy_repulsion``) makes about ten passes over those arrays per row;
:func:`repulsion` makes one, about ten times faster:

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

Importing this module imports numba (through :func:`lfdbench.njit`: the harness's disk
cache and compile options) and loads the kernel, compiled for its one signature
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


#: seconds this module's import took (numba's import and the kernel's load or compilation)
LOAD_SECONDS = time.perf_counter() - _start
CACHE_FOLDER = str(numba_cache_folder())
