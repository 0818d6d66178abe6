"""Additive obstacle modulation of a learned joint-space field (seed paper, Sec. VI).

The seed paper steers a learned field ``f`` around obstacles seen in Cartesian
space by adding a repulsive field built from a precomputed set-valued map IK
(Cartesian voxel -> every joint configuration in which some part of the arm
occupies it; :class:`.ikmap.IKMap`):

    f~(t, x) = f(x) + alpha * h(t, x),
    h(t, x)  = sum over obstacle points c at time t of
               sum over j in IK(c) of (x - j) / ||x - j||^r.

Choices made here (the paper leaves them open):

- The obstacle points ``c`` are the map voxels the obstacle occupies; each
  voxel counts once however many sensed points fall in it. A configuration
  in several of those voxels counts once per voxel, as the double sum says.
- The map varies only some joints (``IKMap.sampled``); the others were held
  fixed while building it, so the map says nothing about them. ``x - j`` and
  its norm use the sampled joints only, and ``h`` is zero in the others.
- A term with ``x == j`` (0/0) contributes zero.

``alpha`` only has a meaning together with ``r``, the map's joint grid (its
density scales the sum) and the voxel size: :meth:`ObstacleModulation.settings`
publishes them together.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from lfdbench import numba_version

from .ikmap import IKMap

_KERNEL_JOINTS = 4  # the sampled joints :func:`.kernels.repulsion` takes (fewer: padded)
_KERNELS: list = []  # the kernels module, imported on first use (it imports numba)


def compiled_kernels():
    """:mod:`.kernels`, imported once (the task's ``preload`` has a sweep worker import it
    before it forks its jobs)."""
    if not _KERNELS:
        from . import kernels

        _KERNELS.append(kernels)
    return _KERNELS[0]


class ObstacleModulation:
    """The repulsive term ``alpha * h(t, x)`` for one IK map.

    Parameters
    ----------
    ik_map : IKMap
    alpha : float
        Strength of the modulation (> 0).
    r : float
        Decay exponent: each term has magnitude ``||x - j||^(1 - r)``.
    compiled : bool
        Keep the obstacle's configurations and sum ``h`` by the compiled kernels
        (:mod:`.kernels`; the sum where the map samples at most 4 joints), else by numpy
        (the reference; the benchmark and the tests switch it).
    """

    def __init__(self, ik_map: IKMap, alpha: float, r: float, compiled: bool = True):
        self.ik_map = ik_map
        self.alpha = float(alpha)
        self.r = float(r)
        self.compiled = bool(compiled)
        self._dims = np.asarray(ik_map.sampled, np.int64)
        # how many of the current obstacle voxels each configuration occupies, kept
        # incrementally: a moving obstacle changes only a few voxels per control step
        self._counts: np.ndarray | None = None
        self._voxels = np.empty(0, np.int64)
        self._cache: tuple[np.ndarray, np.ndarray] | None = None
        # the same configurations joint by joint, shape (n_sampled, n_distinct): the per-step
        # arithmetic then runs over long contiguous rows instead of rows of n_sampled numbers
        self._columns = np.empty((len(self._dims), 0))
        self._work: tuple | None = None  # scratch arrays of the per-step arithmetic
        self._all_columns: np.ndarray | None = None  # every configuration, joint by joint
        # the last obstacle query and its answer: a static obstacle, or a moving one at rest at
        # either end of its pass, asks the same question every control step
        self._ball: tuple | None = None
        self._input: np.ndarray | None = None

    # -- obstacle geometry -> voxels -----------------------------------------
    def voxels_of_points(self, points: np.ndarray) -> np.ndarray:
        """Distinct map voxels holding the given Cartesian points, shape (n_points, 3) -> (m,)."""
        v = self.ik_map.voxel_of(np.asarray(points, float))
        return np.unique(v[v >= 0])

    def voxels_of_ball(self, center: Sequence[float], radius: float) -> np.ndarray:
        """Map voxels whose centre lies within ``radius`` of ``center`` (a sphere obstacle).

        The answer to the previous query is returned again (the same array) when ``center``
        and ``radius`` are unchanged; treat it as read-only.
        """
        key = (tuple(float(c) for c in np.ravel(center)), float(radius))
        if self._ball is None or self._ball[0] != key:
            voxels = self.ik_map.voxels_in_ball(center, radius)
            voxels.flags.writeable = False
            self._ball = (key, voxels)
        return self._ball[1]

    def _answered(self, voxels) -> bool:
        """Whether ``voxels`` is this object's own read-only answer to the last ball query."""
        return self._ball is not None and voxels is self._ball[1]

    def obstacle_configurations(self, voxels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distinct configurations of ``IK(voxels)`` and how many of the voxels each occupies.

        Returns
        -------
        configs : ndarray, shape (n_distinct, n_sampled_joints)
            Sampled-joint coordinates only.
        counts : ndarray, shape (n_distinct,)
        """
        if self._input is not None and voxels is self._input:
            return self._cache  # our own read-only answer, already resolved
        given = voxels
        voxels = np.sort(np.asarray(voxels, np.int64).ravel())
        voxels = voxels[voxels >= 0]
        if len(voxels) > 1:
            voxels = voxels[np.r_[True, voxels[1:] != voxels[:-1]]]
        if self._cache is not None and np.array_equal(voxels, self._voxels):
            self._input = given if self._answered(given) else None
            return self._cache
        m = self.ik_map
        if self._counts is None:
            self._counts = np.zeros(m.n_configs, np.int32)
            self._distinct = np.empty(0, np.int64)
        if self._all_columns is None:  # once per map: a gather of columns beats one of rows
            self._all_columns = np.ascontiguousarray(m.configs[:, self._dims].T, np.float64)
        if self.compiled:
            distinct, self._columns, weights = compiled_kernels().move_obstacle(
                self._counts, np.asarray(m.indptr, np.int64), np.asarray(m.indices, np.int32),
                self._voxels, voxels, self._distinct, self._all_columns)
        else:
            distinct = self._numpy_move(voxels)
            self._columns = self._all_columns.take(distinct, axis=1)
            weights = self._counts[distinct].astype(np.float64)
        self._voxels, self._distinct = voxels, distinct
        self._cache = (self._columns.T, weights)
        n = len(distinct)
        self._work = (np.empty((len(self._dims), n)), np.empty(n), np.empty(n), np.empty(n, bool))
        self._input = given if self._answered(given) else None
        return self._cache

    def _numpy_move(self, voxels: np.ndarray) -> np.ndarray:
        """The numpy reference of :func:`.kernels.move_obstacle`: update the counts from the
        voxels before (``self._voxels``) to ``voxels`` (sorted, distinct); return the
        configurations occupied now, sorted."""
        m, counts = self.ik_map, self._counts
        entered, left = [], []
        # a voxel lists each configuration once, so fancy-index increments are exact
        for v in np.setdiff1d(voxels, self._voxels, assume_unique=True):
            ids = m.indices[m.indptr[v]:m.indptr[v + 1]]
            entered.append(ids[counts[ids] == 0])
            counts[ids] += 1
        for v in np.setdiff1d(self._voxels, voxels, assume_unique=True):
            ids = m.indices[m.indptr[v]:m.indptr[v + 1]]
            counts[ids] -= 1
            left.append(ids[counts[ids] == 0])
        distinct = self._distinct
        if left:
            distinct = distinct[counts[distinct] > 0]
        if entered:  # disjoint from distinct and from each other (they had count 0)
            distinct = np.sort(np.concatenate([distinct] + [e.astype(np.int64) for e in entered]))
        return distinct

    # -- the field -------------------------------------------------------------
    def repulsion(self, X: np.ndarray, voxels: np.ndarray) -> np.ndarray:
        """``h(t, X)`` for the obstacle voxels at time t.

        Summed by the compiled kernel (:func:`.kernels.repulsion`) while :attr:`compiled`
        and the map samples at most 4 joints, else by the numpy reference
        (:meth:`_numpy_repulsion`); the two agree to rounding.

        Parameters
        ----------
        X : ndarray, shape (n_points, n_dims) or (n_dims,)
        voxels : ndarray of int
            Flat voxel indices occupied by obstacles (see :meth:`voxels_of_ball`).

        Returns
        -------
        ndarray, same shape as X
        """
        X = np.asarray(X, float)
        single = X.ndim == 1
        X2 = np.atleast_2d(X)
        out = np.zeros_like(X2)
        _, counts = self.obstacle_configurations(voxels)
        if len(counts):
            if self.compiled and len(self._dims) <= _KERNEL_JOINTS:
                out[:, self._dims] = self._compiled_repulsion(X2, counts)
            else:
                self._numpy_repulsion(X2, counts, out)
        return out[0] if single else out

    def _compiled_repulsion(self, X2: np.ndarray, counts: np.ndarray) -> np.ndarray:
        """The sum by the kernel, shape (n_points, n_sampled); fewer than 4 sampled joints
        are padded with zeros (which add exactly 0 to every distance)."""
        kernels = compiled_kernels()
        n_sampled = len(self._dims)
        columns = self._columns  # (n_sampled, n_distinct), C-ordered
        states = np.zeros((len(X2), _KERNEL_JOINTS))
        states[:, :n_sampled] = X2[:, self._dims]
        if n_sampled < _KERNEL_JOINTS:
            columns = np.vstack([columns, np.zeros((_KERNEL_JOINTS - n_sampled, columns.shape[1]))])
        return kernels.repulsion(states, columns, counts, self.r)[:, :n_sampled]

    def _numpy_repulsion(self, X2: np.ndarray, counts: np.ndarray, out: np.ndarray) -> None:
        """The reference sum in numpy, row by row, into the sampled joints of ``out``
        (n_points, n_dims); ``counts`` from :meth:`obstacle_configurations` (non-empty)."""
        columns = self._columns  # (n_sampled, n_distinct)
        diff, dist2, square, hit = self._work  # written in place: no allocation per step
        for i, x in enumerate(X2):
            np.subtract(x[self._dims, None], columns, out=diff)
            np.multiply(diff[0], diff[0], out=dist2)
            for row in diff[1:]:
                dist2 += np.multiply(row, row, out=square)
            dist = np.sqrt(dist2, out=dist2)
            np.greater(dist, 0, out=hit)
            with np.errstate(divide="ignore", invalid="ignore"):
                scale = np.divide(counts, np.power(dist, self.r, out=dist), out=dist)
            if not hit.all():  # a term with x == j is 0/0: it contributes nothing
                scale[~hit] = 0.0
            out[i, self._dims] = diff @ scale

    def __call__(self, velocity: np.ndarray, X: np.ndarray, voxels: np.ndarray) -> np.ndarray:
        """The modulated velocity ``f(x) + alpha h(t, x)`` given ``velocity = f(x)``."""
        return np.asarray(velocity, float) + self.alpha * self.repulsion(X, voxels)

    def modulated(self, field: Callable[[np.ndarray], np.ndarray],
                  voxels_at: Callable[[float], np.ndarray]) -> Callable[[float, np.ndarray], np.ndarray]:
        """``f~(t, X)`` for a field ``f(X)`` (e.g. ``model.predict``) and obstacle voxels over time."""
        def f_tilde(t: float, X: np.ndarray) -> np.ndarray:
            X = np.atleast_2d(np.asarray(X, float))
            return self(field(X), X, voxels_at(t))
        return f_tilde

    def summed_by(self) -> str:
        """What keeps the obstacle's configurations and sums ``h``: the compiled kernels
        (with numba's version) or numpy."""
        if not self.compiled:
            return "numpy"
        where = f"tasks/iiwa/kernels.py (numba {numba_version()})"
        if len(self._dims) > _KERNEL_JOINTS:
            return f"configurations: {where}; sum: numpy"
        return f"compiled: {where}; the sum equal to numpy's to rounding"

    def settings(self) -> dict:
        """alpha, r and the map they refer to (JSON-serialisable)."""
        info = self.ik_map.info
        return {"alpha": self.alpha, "r": self.r, "voxel_size": self.ik_map.voxel_size,
                "sampled_joints_1based": [int(j) + 1 for j in self._dims],
                "grid": info.get("grid"), "map_key": info.get("key"),
                "links": info.get("links")}
