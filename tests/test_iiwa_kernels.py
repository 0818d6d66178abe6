"""The iiwa obstacle modulation's compiled repulsion sum (tasks/iiwa/kernels.py) against numpy.

``ObstacleModulation.repulsion`` sums ``h`` by the kernel (``compiled=True``, the default)
or by the numpy reference (``compiled=False``). They sum in different orders, so they agree
to rounding: within 1e-12 of the sum of the terms' magnitudes (the scale of the rounding
error of either order), on random maps with configurations in several obstacle voxels
(counts > 1), states on a configuration (the 0/0 term), 4 sampled joints and fewer
(padded), whole and fractional ``r / 2`` (repeated squaring or ``pow``), and more
configurations than one block of lanes plus a partial one.
"""

from __future__ import annotations

import numpy as np
import pytest

from lfdbench.tasks.iiwa import IiwaPickPlace, kernels
from lfdbench.tasks.iiwa.ikmap import IKMap
from lfdbench.tasks.iiwa.modulation import ObstacleModulation


def _random_map(rng, n_configs: int, n_joints: int, sampled, n_voxels: int = 30,
                per_voxel: int = 400) -> IKMap:
    """Configurations uniform in [-2, 2] over ``n_voxels`` voxels that overlap (a
    configuration is in several voxels: counts > 1)."""
    lists = [np.sort(rng.choice(n_configs, rng.integers(1, per_voxel), replace=False))
             for _ in range(n_voxels)]
    indptr = np.r_[0, np.cumsum([len(ids) for ids in lists])]
    return IKMap(configs=rng.uniform(-2, 2, (n_configs, n_joints)).astype(np.float32),
                 sampled=np.array(sampled), indptr=indptr,
                 indices=np.concatenate(lists).astype(np.int32), origin=np.zeros(3),
                 voxel_size=1.0, shape=(2, 3, n_voxels // 6))


def _term_scale(mod: ObstacleModulation, X: np.ndarray, voxels) -> np.ndarray:
    """Per state, the sum of the terms' magnitudes ``count ||x - j||^(1 - r)`` (x != j),
    shape (n_points, 1): the size the rounding errors of a sum in any order scale with."""
    configs, counts = mod.obstacle_configurations(voxels)
    d = np.linalg.norm(X[:, None, mod._dims] - configs[None], axis=2)
    with np.errstate(divide="ignore"):
        terms = np.where(d > 0, counts * d ** (1.0 - mod.r), 0.0)
    return terms.sum(axis=1, keepdims=True)


@pytest.mark.parametrize("sampled", [(0, 1, 2, 3), (0, 2, 3), (1, 4)])
@pytest.mark.parametrize("r", [10.0, 6.0, 3.0, 2.5])
def test_compiled_repulsion_equals_numpy_to_rounding(sampled, r):
    rng = np.random.default_rng(len(sampled) * 100 + int(10 * r))
    ik_map = _random_map(rng, 2000, 7, sampled)
    fast = ObstacleModulation(ik_map, alpha=1.0, r=r)
    ref = ObstacleModulation(ik_map, alpha=1.0, r=r, compiled=False)
    assert fast.summed_by().startswith("compiled") and ref.summed_by() == "numpy"
    blocks, shared = set(), set()
    for _ in range(12):  # the obstacle moves: voxel sets change, repeat and come back
        voxels = rng.choice(30, rng.integers(1, 12), replace=False)
        configs, counts = ref.obstacle_configurations(voxels)
        blocks.add(len(counts) > kernels.LANES and len(counts) % kernels.LANES != 0)
        X = rng.uniform(-2, 2, (4, 7))
        X[1, list(sampled)] = configs[len(configs) // 2]  # on a configuration: the 0/0 term
        want, got = ref.repulsion(X, voxels), fast.repulsion(X, voxels)
        assert np.all(np.isfinite(got))
        assert np.all(got[:, [j for j in range(7) if j not in sampled]] == 0.0)
        assert np.all(np.abs(got - want) <= 1e-12 * _term_scale(ref, X, voxels))
        assert np.array_equal(fast.repulsion(X[2], voxels), got[2])  # one state as a vector
        shared.add(counts.max() > 1)
    assert True in blocks  # full blocks of lanes and a partial one were summed
    assert True in shared  # configurations in several obstacle voxels


def test_kernel_zero_term_and_nan_state_as_numpy():
    rng = np.random.default_rng(3)
    columns = rng.uniform(-1, 1, (4, 600))
    counts = rng.integers(1, 4, 600).astype(float)
    X = np.vstack([columns[:, 17], rng.uniform(-1, 1, 4), [np.nan, 0.0, 0.0, 0.0]])
    got = kernels.repulsion(X, columns, counts, 10.0)
    d = X[:, :, None] - columns[None]
    dist = np.sqrt((d * d).sum(axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(dist > 0, counts / dist ** 10.0, 0.0)  # NaN > 0 is False: scale 0
    want = np.einsum("ikn,in->ik", d, scale)  # 0 * NaN: NaN where the state is NaN
    sizes = (np.abs(d) * scale[:, None, :]).sum(axis=2)
    assert np.array_equal(np.isnan(got), np.isnan(want)) and np.isnan(got[2, 0])
    ok = ~np.isnan(want)
    # row 0 sits on configuration 17: that term adds nothing
    assert np.all(np.abs(got - want)[ok] <= 1e-12 * sizes[ok])
    with pytest.raises(ValueError):
        kernels.repulsion(np.zeros((1, 3)), columns[:3].copy(), counts, 10.0)


def test_the_task_preloads_the_kernels():
    assert "lfdbench.tasks.iiwa.kernels" in IiwaPickPlace.preload
    assert kernels.NUMBA_VERSION and kernels.LOAD_SECONDS >= 0


def test_compiled_bookkeeping_equals_numpy_exactly():
    # the obstacle wanders over overlapping voxels: sets grow, shrink, jump, empty and repeat
    rng = np.random.default_rng(11)
    ik_map = _random_map(rng, 3000, 7, (0, 1, 2, 3), per_voxel=600)
    fast = ObstacleModulation(ik_map, alpha=1.0, r=10.0)
    ref = ObstacleModulation(ik_map, alpha=1.0, r=10.0, compiled=False)
    voxels = np.empty(0, np.int64)
    for step in range(200):
        move = rng.integers(4)
        if move == 0:  # a jump
            voxels = rng.choice(30, rng.integers(0, 15), replace=False)
        elif move == 1:  # one in, one out
            voxels = np.union1d(np.setdiff1d(voxels, rng.choice(30, 1)), rng.choice(30, 1))
        elif move == 2 and step % 7 == 0:
            voxels = np.empty(0, np.int64)
        got, want = fast.obstacle_configurations(voxels), ref.obstacle_configurations(voxels)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
        assert np.array_equal(fast._distinct, ref._distinct)
        assert np.array_equal(fast._counts, ref._counts)
        assert got[1].dtype == np.float64 and got[0].shape == (len(got[1]), 4)
    # from scratch: every configuration of the voxels, counted once per voxel
    ids = np.concatenate([ik_map.indices[ik_map.indptr[v]:ik_map.indptr[v + 1]]
                          for v in np.unique(voxels)] + [np.empty(0, np.int32)])
    distinct, counts = np.unique(ids, return_counts=True)
    assert np.array_equal(fast._distinct, distinct) and np.array_equal(got[1], counts)
