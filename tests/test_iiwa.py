"""The iiwa pick-and-place task: kinematics, IK map, modulation, simulation protocol.

Small IK maps (0.6 rad grid) keep the map tests to about a second; the
published map (0.2 rad) is built and timed by benchmarks/bench_iiwa.py.
"""

from __future__ import annotations

import json

import numpy as np
import pybullet
import pytest

from lfdbench import ConfigError
from lfdbench.tasks.iiwa import IiwaPickPlace
from lfdbench.tasks.iiwa.demos import (PHASES, demo_clearance, generate_demonstrations,
                                       read_demo_file)
from lfdbench.tasks.iiwa.ikmap import IKMap, JointGrid, ik_map_key, load_or_build_ik_map
from lfdbench.tasks.iiwa.kinematics import (SerialChain, link_volume_points, pybullet_fk_error,
                                            quaternion_to_matrix)
from lfdbench.tasks.iiwa.modulation import ObstacleModulation
from lfdbench.tasks.iiwa.plots import plot_episodes
from lfdbench.tasks.iiwa.scene import HOME, data_path, iiwa_chain
from lfdbench.tasks.iiwa.tracking import DemoTrackingField

SMALL_MAP = {"map_step": 0.6}


class ConstantField:
    """A stand-in model commanding the same joint velocity everywhere."""

    def __init__(self, velocity):
        self.velocity = np.asarray(velocity, float)

    def predict(self, X):
        return np.tile(self.velocity, (len(np.atleast_2d(X)), 1))


class FailingField:
    def predict(self, X):
        raise RuntimeError("model exploded")


@pytest.fixture(scope="module")
def home_task():
    return IiwaPickPlace(condition="home", n_episodes=1).load()


@pytest.fixture(scope="module")
def tracking_models(home_task):
    return {ph: DemoTrackingField().fit(d) for ph, d in home_task.fit_sets().items()}


@pytest.fixture(scope="module")
def home_result(home_task, tracking_models):
    return home_task.evaluate(tracking_models, seed=0)


# -- kinematics --------------------------------------------------------------
def test_forward_kinematics_matches_pybullet():
    chain = iiwa_chain()
    q = np.random.default_rng(7).uniform(chain.lower, chain.upper, size=(25, 7))
    pos_err, rot_err = pybullet_fk_error(chain, q, data_path("kuka_iiwa/model.urdf"))
    assert pos_err < 1e-6, pos_err
    assert rot_err < 1e-5, rot_err


def test_link_points_fill_the_collision_hulls():
    chain = iiwa_chain()
    from scipy.spatial import ConvexHull

    pts = link_volume_points(chain, 0.03, links=range(1, 8))
    assert len(pts[0]) == 0 and all(len(p) > 20 for p in pts[1:])
    for li in range(1, 8):
        verts = next(c.vertices for c in chain.collisions if c.link == chain.link_names[li])
        hull = ConvexHull(verts)
        inside = pts[li] @ hull.equations[:, :3].T + hull.equations[:, 3]
        assert inside.max() < 1e-9  # every point inside or on the hull
        # and they fill it: the points' own hull has most of the volume
        assert ConvexHull(pts[li]).volume > 0.9 * hull.volume


# -- IK map and modulation ---------------------------------------------------
def _small_map(tmp_path):
    chain = iiwa_chain()
    grid = JointGrid(0.6, (0, 1, 2, 3), HOME, tuple(chain.lower), tuple(chain.upper), 0.05)
    return grid, load_or_build_ik_map(chain, grid, voxel_size=0.05, point_spacing=0.025,
                                      links=range(1, 8), cache=tmp_path)


def test_ik_map_inverts_forward_kinematics_and_is_cached(tmp_path):
    chain = iiwa_chain()
    grid, (ik_map, key, built) = _small_map(tmp_path)
    assert built and ik_map.n_configs == grid.n_configs == 10 * 7 * 10 * 7
    pts = link_volume_points(chain, 0.025, links=range(1, 8))
    rng = np.random.default_rng(3)
    for cfg_id in rng.choice(grid.n_configs, 5, replace=False):
        frames = chain.link_frames(ik_map.configs[cfg_id].astype(float))[0]
        world = np.concatenate([p @ frames[i, :3, :3].T + frames[i, :3, 3] for i, p in enumerate(pts) if len(p)])
        for v in np.unique(ik_map.voxel_of(world)):
            assert cfg_id in ik_map.config_ids([v])
    again, key2, built2 = _small_map(tmp_path)[1]
    assert key2 == key and not built2
    assert np.array_equal(again.indices, ik_map.indices) and np.array_equal(again.indptr, ik_map.indptr)
    other = JointGrid(0.5, (0, 1, 2, 3), HOME, tuple(chain.lower), tuple(chain.upper), 0.05)
    assert ik_map_key(chain, other, voxel_size=0.05, point_spacing=0.025, links=range(1, 8)) != key


def test_modulation_is_the_papers_double_sum():
    # two voxels; configuration 0 occupies both, configuration 1 only the second
    ik_map = IKMap(configs=np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 5.0]], np.float32),
                   sampled=np.array([0, 1]), indptr=np.array([0, 1, 3]),
                   indices=np.array([0, 0, 1], np.int32), origin=np.zeros(3), voxel_size=1.0,
                   shape=(1, 1, 2))
    mod = ObstacleModulation(ik_map, alpha=0.5, r=3.0)
    x = np.array([0.3, 0.4, -2.0])
    j0, j1 = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    d0, d1 = x[:2] - j0, x[:2] - j1
    want = 2 * d0 / np.linalg.norm(d0) ** 3 + d1 / np.linalg.norm(d1) ** 3
    h = mod.repulsion(x, [0, 1])
    assert np.allclose(h[:2], want) and h[2] == 0.0  # the unsampled joint is left alone
    assert np.allclose(mod(np.ones(3), x, [0, 1]), np.ones(3) + 0.5 * h)
    assert np.allclose(mod.repulsion(x, [1])[:2], d0 / np.linalg.norm(d0) ** 3 + d1 / np.linalg.norm(d1) ** 3)
    assert np.all(mod.repulsion(x, []) == 0)


def test_modulation_pushes_away_from_an_obstacle_configuration(tmp_path):
    chain = iiwa_chain()
    grid, (ik_map, _, _) = _small_map(tmp_path)
    mod = ObstacleModulation(ik_map, alpha=1.0, r=10.0)
    j0_id = 2345
    j0 = ik_map.configs[j0_id].astype(float)
    # an obstacle point on link 5 of configuration j0
    point = link_volume_points(chain, 0.025, links=[5])[5][10]
    f = chain.link_frames(j0)[0, 5]
    voxel = mod.voxels_of_points((f[:3, :3] @ point + f[:3, 3])[None])
    assert j0_id in ik_map.config_ids(voxel)
    rng = np.random.default_rng(0)
    for _ in range(5):
        delta = np.zeros(7)
        delta[:4] = rng.normal(size=4)
        delta *= 0.05 / np.linalg.norm(delta)
        h = mod.repulsion(j0 + delta, voxel)
        assert np.all(h[4:] == 0)
        assert h @ delta / (np.linalg.norm(h) * np.linalg.norm(delta)) > 0.99
        # a small step along the modulation moves away from the colliding configuration
        assert np.linalg.norm(j0 + delta + 1e-3 * h / np.linalg.norm(h) - j0) > np.linalg.norm(delta)


def test_modulation_cache_follows_a_moving_obstacle(tmp_path):
    _, (ik_map, _, _) = _small_map(tmp_path)
    mod = ObstacleModulation(ik_map, alpha=1.0, r=6.0)
    x = np.array(HOME) + 0.1
    for k in range(15):
        center = np.array([0.6 + 0.2 * np.sin(k / 3), 0.1 * np.cos(k / 2), 0.4])
        voxels = mod.voxels_of_ball(center, 0.1)
        ids = ik_map.config_ids(voxels)
        distinct, counts = np.unique(ids, return_counts=True)
        diff = x[:4] - ik_map.configs[distinct][:, :4].astype(float)
        want = (counts / np.linalg.norm(diff, axis=1) ** 6) @ diff
        assert np.allclose(mod.repulsion(x, voxels)[:4], want, rtol=1e-10, atol=0)



def _reference_repulsion(ik_map, x, voxels, r, sizes: bool = False):
    """The paper's double sum term by term: every voxel, every configuration it lists;
    with ``sizes`` also the sum of the terms' magnitudes (what rounding errors scale with)."""
    dims = list(ik_map.sampled)
    h = np.zeros(len(x))
    size = 0.0
    for v in sorted(set(int(v) for v in voxels if v >= 0)):
        for j in ik_map.indices[ik_map.indptr[v]:ik_map.indptr[v + 1]]:
            d = np.asarray(x, float)[dims] - ik_map.configs[j][dims].astype(float)
            n = np.sqrt(sum(float(di) * float(di) for di in d))
            if n > 0:
                h[dims] += d / n ** r
                size += n ** (1 - r)
    return (h, size) if sizes else h


def _close(got, x, ik_map, voxels, r) -> bool:
    """``got`` equals the term-by-term sum to rounding: within 1e-12 of the terms' summed
    magnitudes (a sum in another order, or of counts times distinct terms, rounds otherwise
    and the components can cancel)."""
    want, size = _reference_repulsion(ik_map, x, voxels, r, sizes=True)
    return bool(np.all(np.abs(got - want) <= 1e-12 * size))


@pytest.mark.parametrize("compiled", [True, False])
def test_vectorised_repulsion_matches_the_term_by_term_sum(compiled):
    # a random map: 300 configurations of 5 joints (joints 0, 2, 3 sampled) over 40 voxels
    rng = np.random.default_rng(7)
    n_configs, n_voxels = 300, 40
    lists = [np.sort(rng.choice(n_configs, rng.integers(0, 25), replace=False)) for _ in range(n_voxels)]
    indptr = np.r_[0, np.cumsum([len(ids) for ids in lists])]
    ik_map = IKMap(configs=rng.uniform(-2, 2, (n_configs, 5)).astype(np.float32),
                   sampled=np.array([0, 2, 3]), indptr=indptr,
                   indices=np.concatenate(lists).astype(np.int32), origin=np.zeros(3),
                   voxel_size=1.0, shape=(2, 4, 5))
    for r in (10.0, 3.0, 2.5):
        mod = ObstacleModulation(ik_map, alpha=1.0, r=r, compiled=compiled)
        for _ in range(30):  # the obstacle moves: voxel sets change, repeat and come back
            voxels = rng.choice(n_voxels, rng.integers(0, 12), replace=False)
            X = rng.uniform(-2, 2, (3, 5))
            got = mod.repulsion(X, voxels)
            assert all(_close(g, x, ik_map, voxels, r) for g, x in zip(got, X))
            assert np.array_equal(mod.repulsion(X[1], voxels), got[1])
        # x on an obstacle configuration: that 0/0 term contributes nothing
        voxels = np.flatnonzero(np.diff(indptr) > 0)[:3]
        x = np.zeros(5)
        x[[0, 2, 3]] = ik_map.configs[ik_map.indices[indptr[voxels[0]]]][[0, 2, 3]]
        got = mod.repulsion(x, voxels)
        assert np.all(np.isfinite(got))
        assert _close(got, x, ik_map, voxels, r)


def test_voxels_in_ball_are_the_voxels_whose_centre_is_within_the_radius(tmp_path):
    # against every voxel centre of the map, distances as np.linalg.norm takes them: the same
    # voxels to the last rounding, in the same (flat index) order, also where a voxel's centre
    # lies exactly on the sphere
    _, (ik_map, _, _) = _small_map(tmp_path)
    every = np.arange(int(np.prod(ik_map.shape)))
    centres = ik_map.voxel_centers(every)
    rng = np.random.default_rng(5)
    size = ik_map.voxel_size
    extent = np.array(ik_map.shape) * size
    for trial in range(450):
        if trial % 3 == 0:
            c = ik_map.origin + rng.uniform(-0.2, 1.2, 3) * extent
            radius = rng.uniform(0.0, 0.4)
        elif trial % 3 == 1:
            c = ik_map.origin + (rng.integers(0, ik_map.shape) + rng.choice([0.0, 0.5, 1.0], 3)) * size
            radius = size * rng.integers(0, 5) * rng.choice([0.5, 1.0])
        else:  # another voxel's centre exactly on the sphere: it is inside (<=)
            v, w = rng.choice(len(every), 2)
            c = centres[v] + rng.choice([0.0, 0.3 * size])
            radius = float(np.linalg.norm(centres[w:w + 1] - c, axis=1)[0])
        want = every[np.linalg.norm(centres - c, axis=1) <= radius]
        got = ik_map.voxels_in_ball(c, radius)
        assert got.dtype == np.int64 and np.array_equal(got, want), (c, radius)


def test_ball_lookups_are_reused_only_for_the_same_ball(tmp_path):
    _, (ik_map, _, _) = _small_map(tmp_path)
    mod = ObstacleModulation(ik_map, alpha=1.0, r=10.0)
    x = np.array(HOME) + 0.1
    a = mod.voxels_of_ball([0.6, 0.1, 0.4], 0.1)
    assert mod.voxels_of_ball(np.array([0.6, 0.1, 0.4]), 0.1) is a and not a.flags.writeable
    b = mod.voxels_of_ball([0.3, -0.2, 0.5], 0.1)
    assert b is not a and np.array_equal(b, ik_map.voxels_in_ball([0.3, -0.2, 0.5], 0.1))
    assert not np.array_equal(mod.voxels_of_ball([0.6, 0.1, 0.4], 0.15), a)
    fresh = ObstacleModulation(ik_map, alpha=1.0, r=10.0)
    for voxels in (a, b, a, a, b, np.array(b), [], b):  # old answers, copies and lists alike
        assert np.array_equal(mod.repulsion(x, voxels), fresh.repulsion(x, np.array(voxels, np.int64)))


def test_closest_arm_distance_below_a_running_minimum_is_exact():
    # the episode asks pybullet only for distances below the smallest one so far
    import pybullet as pb

    from lfdbench.tasks.iiwa.scene import Scene

    rng = np.random.default_rng(5)
    chain = iiwa_chain()
    cid = pb.connect(pb.DIRECT)
    try:
        scene = Scene.load(cid, obstacle_radius=0.05)
        full, running = [], np.inf
        for _ in range(40):
            scene.reset_arm(np.array(HOME) + rng.uniform(-0.3, 0.3, 7) * (chain.upper > chain.lower))
            pb.resetBasePositionAndOrientation(scene.obstacle, rng.uniform([0.2, -0.5, 0.05], [0.9, 0.5, 0.9]),
                                               (0, 0, 0, 1), physicsClientId=cid)
            pb.performCollisionDetection(physicsClientId=cid)
            full.append(scene.clearance(scene.obstacle, 2.0))
            running = min(running, scene.clearance(scene.obstacle, min(2.0, max(running, 0.0))))
            assert running == min(full)
    finally:
        pb.disconnect(cid)
    assert min(full) < np.median(full)  # the minimum moved during the run


# -- demonstrations -----------------------------------------------------------
def test_stored_demonstrations_are_reproduced_and_collision_free():
    stored = read_demo_file()
    fresh = generate_demonstrations()
    assert set(fresh) == set(stored)
    for key in stored:
        if key == "meta":
            assert json.loads(str(fresh[key])) == json.loads(str(stored[key]))
        else:
            assert fresh[key].shape == stored[key].shape, key
            assert np.allclose(fresh[key], stored[key], atol=1e-6, rtol=0), key
    for phase in PHASES:
        k = 0
        while f"{phase}_{k}_q" in stored:
            t, q, qd = stored[f"{phase}_{k}_t"], stored[f"{phase}_{k}_q"], stored[f"{phase}_{k}_qdot"]
            assert np.allclose(np.diff(t), 0.02)
            assert np.all(qd[0] == 0) and np.abs(qd[-1]).max() < 1e-12  # at rest at both ends
            # the velocity is the derivative of the position
            assert np.abs(np.gradient(q, t, axis=0) - qd)[1:-1].max() < 0.01
            assert float(stored[f"{phase}_{k}_clearance"]) > 0.01
            k += 1
        assert k == 3
    # the collision check itself, re-run on the nominal demonstrations
    assert demo_clearance(stored["pick_0_q"], with_cube=True) > 0.01
    assert demo_clearance(stored["place_0_q"], with_cube=False) > 0.01


def test_fit_sets_are_goal_relative_joint_space(home_task):
    sets = home_task.fit_sets()
    assert set(sets) == {"pick", "place"}
    for ph, demos in sets.items():
        assert all(d.n_dims == 7 for d in demos)
        assert np.abs(demos[0].x[-1]).max() < 1e-12  # goal at the origin
        assert np.allclose(demos[0].x + home_task.goals_[ph], home_task.demo_q_[ph][0])
    assert np.allclose(home_task.demo_q_["pick"][0][0], HOME)
    assert np.allclose(home_task.demo_q_["pick"][0][-1], home_task.demo_q_["place"][0][0])


# -- simulation protocol ------------------------------------------------------
def test_physics_rate_must_divide_the_control_rate():
    assert IiwaPickPlace(physics_rate=250).substeps == 5
    assert IiwaPickPlace(physics_rate=200).substeps == 4
    with pytest.raises(ConfigError, match="not a multiple"):
        IiwaPickPlace(physics_rate=240).load()
    with pytest.raises(ConfigError, match=r"condition must be one of 'home', .* got 'sideways'"):
        IiwaPickPlace(condition="sideways").load()


def test_every_parameter_has_a_declared_constraint():
    assert set(IiwaPickPlace.param_constraints) == set(IiwaPickPlace.default_params())
    IiwaPickPlace().validate_params()
    with pytest.raises(ConfigError, match=r"map_joints must be a non-empty list of distinct joint "
                                          r"numbers 1..7, got \[1, 1\]"):
        IiwaPickPlace(map_joints=[1, 1]).validate_params()
    assert IiwaPickPlace.headline_metrics()[:3] == ("Successes", "AtGoal", "EmergencyBrakes")


def test_stand_in_field_succeeds_from_home(home_task, home_result):
    m = home_result.metrics
    assert list(m) == list(IiwaPickPlace.metric_names())
    assert m["Successes"] == "1/1" and m["EmergencyBrakes"] == 0 and m["Collisions"] == 0
    assert m["AtGoal"] == "1/1" and home_result.details["episodes"][0]["at_goal"]
    ep = home_result.details["episodes"][0]
    assert ep["status"] == "success" and ep["phases"][0]["grasped"] and ep["cube_in_tray"]
    assert all(p["end"] == "stopped" and p["final_error"] <= 0.02 for p in ep["phases"])
    assert m["MaxJointDeviation"] < 0.1 and m["MeanToolDeviation"] < 0.02
    json.dumps(home_result.details)
    json.dumps(home_task.protocol())
    json.dumps(home_task.fingerprint())
    assert home_task.fingerprint() == IiwaPickPlace(n_episodes=1).load().fingerprint()


def test_episodes_are_deterministic(home_task, tracking_models, home_result):
    _, rec = home_task.run_episode(tracking_models, np.array(HOME))
    assert np.array_equal(rec["q"], home_result.arrays["ep0_q"])


def test_control_runs_at_50_hz_on_a_250_hz_physics_step(home_result):
    ep = home_result.details["episodes"][0]
    assert ep["physics_dt"] == pytest.approx(1 / 250)
    assert ep["physics_steps"] == 5 * ep["control_steps"]
    t = home_result.arrays["ep0_t"]
    assert np.allclose(np.diff(t)[np.diff(t) > 0], 0.02)
    assert ep["duration"] == pytest.approx(ep["control_steps"] * 0.02)
    # the recorded joint velocity is the commanded one, one control step later
    cmd, qd = home_result.arrays["ep0_command"], home_result.arrays["ep0_qdot"]
    moving = np.linalg.norm(cmd[:-1], axis=1) > 0.05
    assert np.abs(qd[1:][moving] - cmd[:-1][moving]).max() < 5e-3


def test_success_is_the_task_not_the_joint_error():
    """An arm that never moves misses the grasp: not a success, and not at its goals either."""
    task = IiwaPickPlace(n_episodes=1).load()
    still = {"pick": ConstantField(np.zeros(7)), "place": ConstantField(np.zeros(7))}
    result = task.evaluate(still)
    ep = result.details["episodes"][0]
    assert [p["end"] for p in ep["phases"]] == ["stopped", "stopped"]
    assert ep["status"] == "missed_grasp" and not ep["success"] and not ep["at_goal"]
    assert result.metrics["Successes"] == "0/1" and result.metrics["AtGoal"] == "0/1"
    assert "grasped, placed in the tray" in result.notes["Successes"]


def test_commands_are_clipped_to_the_speed_limits():
    task = IiwaPickPlace(n_episodes=1, joint_speed_limits=[0.5] * 7).load()
    ep, rec = task.run_episode({"pick": ConstantField([5.0] * 7), "place": ConstantField([0.0] * 7)},
                               np.array(HOME))
    assert np.abs(rec["command"]).max() == pytest.approx(0.5)
    assert np.abs(rec["qdot"]).max() <= 0.5 + 1e-3
    assert IiwaPickPlace().load().speed_limits_.tolist() == iiwa_chain().velocity_limits.tolist()


def test_emergency_brake_names_the_joint():
    task = IiwaPickPlace(n_episodes=2).load()
    down = np.zeros(7)
    down[3] = -1.0  # joint 4 towards its lower limit (-2.094 rad) from -1.4 rad
    result = task.evaluate({"pick": ConstantField(down), "place": ConstantField(np.zeros(7))})
    assert result.metrics["EmergencyBrakes"] == 2 and result.metrics["BrakeJoints"] == "J4x2"
    assert result.metrics["Successes"] == "0/2"
    ep = result.details["episodes"][0]
    assert ep["status"] == "pick_brake" and ep["brake_joint"] == 4
    assert ep["brake_joint_name"] == "lbr_iiwa_joint_4"
    q4 = result.arrays["ep0_q"][-1, 3]
    lower = iiwa_chain().lower[3]
    assert lower < q4 < lower + 0.05 and ep["brake_time"] == pytest.approx((-1.4 - lower - 0.05) / 1.0, abs=0.05)


def test_client_is_disconnected_even_when_the_model_fails(monkeypatch):
    task = IiwaPickPlace(n_episodes=1).load()
    opened = []
    real_connect = pybullet.connect

    def connect(*args, **kwargs):
        cid = real_connect(*args, **kwargs)
        opened.append(cid)
        return cid

    monkeypatch.setattr(pybullet, "connect", connect)
    with pytest.raises(RuntimeError, match="model exploded"):
        task.evaluate({"pick": FailingField(), "place": FailingField()})
    assert opened
    assert all(not pybullet.getConnectionInfo(physicsClientId=c)["isConnected"] for c in opened)


def test_noise_conditions_are_seeded():
    task = IiwaPickPlace(condition="noise_0.05")
    a, b = task.start_states(seed=1), task.start_states(seed=1)
    assert np.array_equal(a, b) and a.shape == (8, 7)
    assert np.abs(a - np.array(HOME)).max() <= 0.05 and len({tuple(r) for r in a}) == 8
    assert not np.array_equal(a, task.start_states(seed=2))
    assert np.all(IiwaPickPlace(condition="home").start_states() == np.array(HOME))


def test_obstacle_condition_end_to_end(tmp_path, tracking_models):
    task = IiwaPickPlace(condition="obstacle_static", n_episodes=1, cache_dir=str(tmp_path),
                         **SMALL_MAP).load()
    assert task.map_info_["grid"]["n_configs"] == 4900
    result = task.evaluate(tracking_models)
    assert isinstance(result.metrics["MinClearance"], float)
    assert result.arrays["ep0_obstacle"].shape == (len(result.arrays["ep0_t"]), 3)
    assert result.details["demo_obstacle_clearance"] < 0  # the sphere is in the demonstrated path
    proto = task.protocol()
    json.dumps(proto)
    assert proto["modulation"]["alpha"] == task.alpha and proto["modulation"]["r"] == task.r
    assert proto["modulation"]["grid"]["step"] == 0.6
    json.dumps(result.details)
    moving = IiwaPickPlace(condition="obstacle_moving", cache_dir=str(tmp_path), **SMALL_MAP)
    # one straight pass at 0.2 m/s through moving_center at the crossing time, resting at its ends
    at = [moving.obstacle_center_at(t, 9.0) for t in (0.0, 8.0, 9.0, 10.0, 30.0)]
    centre = np.array(moving.moving_center)
    assert np.allclose(at[2], centre) and np.allclose(at[3] - at[2], [0.2, 0.0, 0.0])
    assert np.allclose(at[0], centre - [0.4, 0, 0]) and np.allclose(at[4], centre + [0.4, 0, 0])
    for t in np.random.default_rng(2).uniform(-5, 25, 50):  # the pass as its formula says
        s = np.clip(0.2 * (t - 9.0), -0.4, 0.4)
        assert np.array_equal(moving.obstacle_center_at(t, 9.0), centre + s * np.array([1.0, 0, 0]) / 1.0)
    times = moving.crossing_times(seed=0)
    assert np.all((7.0 <= times) & (times <= 11.0)) and len(set(times)) == 8


def test_figure_is_written(tmp_path, home_result):
    path = plot_episodes(home_result.arrays, tmp_path / "paths.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_generated_config_lists_every_parameter_and_passes_its_constraints():
    from lfdbench.configs import config_node

    node = config_node("task", IiwaPickPlace)
    assert node.pop("name") == "iiwa"
    assert set(node) == set(IiwaPickPlace.default_params())
    IiwaPickPlace(**node).validate_params()  # the config's lists pass as the defaults' tuples do


def test_fixed_joints_fold_into_the_chain(tmp_path):
    box = '<collision><origin xyz="0 0 0.05"/><geometry><box size="0.02 0.02 0.1"/></geometry></collision>'
    inertial = '<inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>'
    urdf = f"""<robot name="toy">
      <link name="base">{inertial}</link>
      <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
        <origin xyz="0 0 0.1" rpy="0 0.3 0"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
      <link name="a">{inertial}{box}</link>
      <joint name="bracket" type="fixed"><parent link="a"/><child link="b"/><origin xyz="0.1 0 0.2" rpy="0.5 0 0"/></joint>
      <link name="b">{inertial}{box}</link>
      <joint name="j2" type="revolute"><parent link="b"/><child link="c"/>
        <origin xyz="0 0.05 0.1"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
      <link name="c">{inertial}{box}</link>
    </robot>"""
    path = tmp_path / "toy.urdf"
    path.write_text(urdf)
    chain = SerialChain.from_urdf(path)
    assert chain.joint_names == ["j1", "j2"] and chain.link_names == ["base", "a", "c"]
    assert [c.link for c in chain.collisions] == ["a", "a", "c"]  # b's box rides on a
    q = np.array([0.7, -0.4])
    frames = chain.link_frames(q)[0]
    cid = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=cid)
        pybullet.resetJointState(body, 0, q[0], physicsClientId=cid)
        pybullet.resetJointState(body, 2, q[1], physicsClientId=cid)
        for pb_link, ours in ((0, 1), (2, 2)):
            state = pybullet.getLinkState(body, pb_link, computeForwardKinematics=True, physicsClientId=cid)
            assert np.abs(np.array(state[4]) - frames[ours, :3, 3]).max() < 1e-6
        # b's box centre, carried by link a
        state_b = pybullet.getLinkState(body, 1, computeForwardKinematics=True, physicsClientId=cid)
        centre_b = quaternion_to_matrix(state_b[5]) @ np.array([0, 0, 0.05]) + np.array(state_b[4])
        ours_b = frames[1, :3, :3] @ chain.collisions[1].vertices.mean(axis=0) + frames[1, :3, 3]
        assert np.abs(centre_b - ours_b).max() < 1e-6
    finally:
        pybullet.disconnect(cid)
