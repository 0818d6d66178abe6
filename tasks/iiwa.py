"""KUKA iiwa pick-and-place with obstacles (the seed paper's Sec. VI, Figure 6 a-h).

A simulated stand-in for the paper's second experiment, in pybullet (headless):
the ``kuka_iiwa/model.urdf`` arm of ``pybullet_data`` stands on
``table/table.urdf`` beside a ``cube_small.urdf`` and a ``tray/traybox.urdf``
(scaled by 0.5). Two fields are learned in joint space (7-D, rad and rad/s):
``pick`` (home -> pre-grasp -> grasp) and ``place`` (grasp -> lift -> above
the tray -> place). An episode runs the pick field from the start state until
the measured joint-speed norm falls below ``stop_speed`` (checked from
``stop_gate`` seconds into the phase, since the demonstrations start at rest),
then the place field in the same way. A phase also ends after
``max_duration_factor`` times its demonstration's duration (not converged).
The place phase starts wherever the pick phase stopped (even off its goal,
as on the robot); an emergency brake, a time-out or a non-finite command ends
the episode.

States given to the methods (``fit_sets``, ``predict``) are joint angles
relative to the phase's goal configuration, ``x = q - q_goal`` (rad; velocities
rad/s), so every field has its goal at the origin as on LASA; the task adds the
goal back.

Control: joint velocity control at ``control_rate`` Hz (50); the physics runs
at ``physics_rate`` Hz (250, 5 substeps per command; the rate must divide).
The command is ``model.predict(q)`` at the measured joint state (plus
``alpha * h(t, q)`` with obstacles, :mod:`lfdbench.modulation`), clipped to
the joint speed limits (the URDF's, which pybullet does not enforce). A joint
within ``brake_margin`` rad of a limit triggers the emergency brake: the
episode ends and the joint is recorded (pybullet's limits are soft).

The cube is grasped by a virtual gripper: when the pick phase ends with the
tool point within ``grasp_tolerance`` of the cube centre, the cube is fixed to
the flange; when the place phase ends it is released and allowed to settle,
and ``cube_in_tray`` is recorded (part of success).

Conditions (``condition``; ``n_episodes`` seeded runs each, Figure 6):
``home``; ``noise_0.05`` and ``noise_0.1`` (home plus U[-a, a] per joint);
``obstacle_static`` (a sphere in the demonstrated place path);
``obstacle_moving`` (the sphere crossing that path once, at constant speed, at a seeded
time during the place phase: it comes from outside the workspace and leaves again, as a
person's hand or a passing object would).
Obstacles are kinematic and do not push the arm; touching one counts as a
collision (pybullet closest points < 0).

Demonstrations stand in for the teleoperator: inverse kinematics on tool-point
waypoints, joined by quintic segments (at rest at both ends, heuristic via
velocities, zero acceleration at the vias), sampled at 50 Hz, checked
collision-free; stored in ``lfdbench/data/iiwa_demos_v1.npz`` and reproduced by
:func:`generate_demonstrations`. Variation 0 is the nominal demonstration;
variations 1.. jitter the intermediate waypoints and the pace (seeded).

Success of an episode is the task's: both phases stop by the speed criterion, the
pick phase ends with a grasp, the released cube lies in the tray, and there was
no emergency brake and no collision. Separately, ``AtGoal`` counts the episodes
whose phases both stopped within ``goal_tolerance`` rad (Euclidean joint error)
of their demonstrations' final configurations: with a slow contraction rate
(tau = 0.1) the speed rule stops a phase about ``stop_speed / rate`` from its
goal, so the two criteria differ.

Arrays (``EvalResult.arrays``; ``k`` is the episode index 0..n_episodes-1)
-------------------------------------------------------------------------
``ep{k}_t`` (n,)            control times from the episode start, s
``ep{k}_q`` (n, 7)          measured joint positions, rad
``ep{k}_qdot`` (n, 7)       measured joint velocities, rad/s
``ep{k}_command`` (n, 7)    commanded (clipped) joint velocities, rad/s
``ep{k}_tool`` (n, 3)       tool-point positions in the world (base) frame, m
``ep{k}_phase`` (n,)        0 = pick, 1 = place
``ep{k}_obstacle`` (n, 3)   obstacle centre, m (obstacle conditions only)
``start_q`` (n_episodes, 7) start configurations
``demo_pick_q``, ``demo_place_q`` (m, 7) and ``demo_pick_tool``,
``demo_place_tool`` (m, 3)  the demonstrations fitted, concatenated
``demo_pick_index``, ``demo_place_index`` (m,) which demonstration each row is
``obstacle_radius`` ()      obstacle radius, m (obstacle conditions only)
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from functools import lru_cache
from importlib import metadata, resources
from pathlib import Path
from typing import Any, ClassVar, Sequence

import numpy as np

from lfdbench.demos import Demonstration
from lfdbench.errors import ConfigError, LfdBenchError
from lfdbench.kinematics import (JointGrid, SerialChain, ik_map_key, load_or_build_ik_map,
                                 solve_ik)
from lfdbench.method import Method
from lfdbench.modulation import ObstacleModulation
from lfdbench.task import EvalResult, Task

# --------------------------------------------------------------------------
# the scene (world frame = robot base frame; the table top is z = 0)
# --------------------------------------------------------------------------
HOME = (0.0, 0.4, 0.0, -1.4, 0.0, 1.35, 0.0)
#: tool point on link 7: 5 cm beyond the flange face (a virtual gripper's grasp point)
TOOL_OFFSET = (0.0, 0.0, 0.095)
TOOL_LINK = 7
#: tool frame pointing down, as at HOME
TOOL_DOWN = ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0))
TABLE_POSITION = (0.5, 0.0, -0.625)
CUBE_POSITION = (0.55, -0.3, 0.025)
CUBE_HALF_SIZE = 0.025
TRAY_POSITION = (0.5, 0.3, 0.0)
TRAY_SCALE = 0.5
#: tool-point waypoints relative to the cube / tray centre, m
PICK_WAYPOINTS = (("pre_grasp", "cube", (0.0, 0.0, 0.15)), ("grasp", "cube", (0.0, 0.0, 0.0)))
PLACE_WAYPOINTS = (("lift", "cube", (0.0, 0.0, 0.2)), ("above_tray", "tray", (0.0, 0.0, 0.25)),
                   ("place", "tray", (0.0, 0.0, 0.12)))

DEMO_FILE = "iiwa_demos_v1.npz"
DEMO_GENERATOR = {"version": 1, "dt": 0.02, "nominal_speed": 0.25, "min_segment": 2.0,
                  "n_variations": 3, "seed": 20190101, "waypoint_jitter": 0.03,
                  "pace_jitter": 0.15, "min_clearance": 0.01}
CONDITIONS = ("home", "noise_0.05", "noise_0.1", "obstacle_static", "obstacle_moving")
PHASES = ("pick", "place")


def _data_path(name: str) -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / name


@lru_cache(maxsize=1)
def iiwa_chain() -> SerialChain:
    """The arm's kinematic chain (numpy forward kinematics)."""
    return SerialChain.from_urdf(_data_path("kuka_iiwa/model.urdf"))


def tool_points(q: np.ndarray) -> np.ndarray:
    """Tool-point positions for configurations, shape (n, 7) -> (n, 3)."""
    return iiwa_chain().point_on_link(np.atleast_2d(q), TOOL_LINK, TOOL_OFFSET)


# --------------------------------------------------------------------------
# demonstrations
# --------------------------------------------------------------------------
def quintic_through(waypoints: np.ndarray, *, nominal_speed: float, min_segment: float,
                    dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A smooth joint path through waypoints, at rest at both ends.

    Each segment is a quintic with given end velocities and zero end
    accelerations; its duration is the largest joint displacement over
    ``nominal_speed`` (at least ``min_segment``), rounded to ``dt``. Via
    velocities follow the usual heuristic: the mean of the neighbouring
    segments' slopes where they agree in sign, else zero (no overshoot there).

    Parameters
    ----------
    waypoints : ndarray, shape (n_waypoints, n_joints)

    Returns
    -------
    t : ndarray, shape (n_steps,)
    q, qdot : ndarray, shape (n_steps, n_joints)
    knot_times : ndarray, shape (n_waypoints,)
    """
    wp = np.asarray(waypoints, float)
    seg = np.maximum(min_segment, np.abs(np.diff(wp, axis=0)).max(axis=1) / nominal_speed)
    seg = np.round(seg / dt) * dt
    knots = np.r_[0.0, np.cumsum(seg)]
    slope = np.diff(wp, axis=0) / seg[:, None]
    via = np.zeros_like(wp)
    for i in range(1, len(wp) - 1):
        agree = np.sign(slope[i - 1]) == np.sign(slope[i])
        via[i] = np.where(agree, 0.5 * (slope[i - 1] + slope[i]), 0.0)
    t = np.arange(int(round(knots[-1] / dt)) + 1) * dt
    k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(seg) - 1)
    T, s = seg[k][:, None], (t - knots[k])[:, None]
    p0, p1, v0, v1 = wp[k], wp[k + 1], via[k], via[k + 1]
    h = p1 - p0
    c3 = (10 * h - (6 * v0 + 4 * v1) * T) / T ** 3
    c4 = (-15 * h + (8 * v0 + 7 * v1) * T) / T ** 4
    c5 = (6 * h - 3 * (v0 + v1) * T) / T ** 5
    q = p0 + v0 * s + c3 * s ** 3 + c4 * s ** 4 + c5 * s ** 5
    qdot = v0 + 3 * c3 * s ** 2 + 4 * c4 * s ** 3 + 5 * c5 * s ** 4
    return t, q, qdot, knots


def _tool_targets(waypoints, jitter: np.ndarray) -> list[np.ndarray]:
    anchors = {"cube": np.array(CUBE_POSITION), "tray": np.array(TRAY_POSITION)}
    return [anchors[a] + np.array(off) + jitter[i] for i, (_, a, off) in enumerate(waypoints)]


def generate_demonstrations(settings: dict | None = None) -> dict[str, np.ndarray]:
    """Build the pick and place demonstrations (deterministic).

    Parameters
    ----------
    settings : dict, optional
        Overrides of :data:`DEMO_GENERATOR`.

    Returns
    -------
    dict of arrays, the content of the demonstration file: for each phase
    ``p`` and variation ``k``: ``{p}_{k}_t`` (n,), ``{p}_{k}_q`` and
    ``{p}_{k}_qdot`` (n, 7), ``{p}_{k}_tool`` (n, 3), ``{p}_{k}_waypoints``
    (n_waypoints, 7), ``{p}_{k}_clearance`` () (smallest distance to table,
    tray and, before the grasp, cube; m); and ``meta`` (JSON string).
    """
    cfg = {**DEMO_GENERATOR, **(settings or {})}
    chain = iiwa_chain()
    rng = np.random.default_rng(cfg["seed"])
    down = np.array(TOOL_DOWN)
    home = np.array(HOME)
    ik = dict(tool_link=TOOL_LINK, tool_offset=TOOL_OFFSET, q_rest=home)
    out: dict[str, np.ndarray] = {}
    # the grasp and place configurations are shared by all variations: one goal per field
    q_grasp_nominal = None
    for k in range(cfg["n_variations"]):
        jit = cfg["waypoint_jitter"] if k else 0.0
        pick_jitter = rng.uniform(-jit, jit, (len(PICK_WAYPOINTS), 3)) if k else np.zeros((2, 3))
        place_jitter = rng.uniform(-jit, jit, (len(PLACE_WAYPOINTS), 3)) if k else np.zeros((3, 3))
        pick_jitter[-1] = 0.0
        place_jitter[-1] = 0.0
        pace = 1.0 + (rng.uniform(-cfg["pace_jitter"], cfg["pace_jitter"], 2) if k else np.zeros(2))
        pick_q = [home]
        for target in _tool_targets(PICK_WAYPOINTS, pick_jitter):
            pick_q.append(solve_ik(chain, target, down, pick_q[-1], **ik))
        if q_grasp_nominal is None:
            q_grasp_nominal = pick_q[-1]
        pick_q[-1] = q_grasp_nominal
        place_q = [q_grasp_nominal]
        for target in _tool_targets(PLACE_WAYPOINTS, place_jitter):
            place_q.append(solve_ik(chain, target, down, place_q[-1], **ik))
        if k == 0:
            q_place_nominal = place_q[-1]
        place_q[-1] = q_place_nominal
        for i, (phase, wps) in enumerate((("pick", pick_q), ("place", place_q))):
            t, q, qdot, _ = quintic_through(np.array(wps), nominal_speed=cfg["nominal_speed"] * pace[i],
                                            min_segment=cfg["min_segment"] / pace[i], dt=cfg["dt"])
            key = f"{phase}_{k}"
            out[f"{key}_t"], out[f"{key}_q"], out[f"{key}_qdot"] = t, q, qdot
            out[f"{key}_tool"] = tool_points(q)
            out[f"{key}_waypoints"] = np.array(wps)
            out[f"{key}_clearance"] = np.array(demo_clearance(q, with_cube=phase == "pick"))
    out["meta"] = np.array(json.dumps({"generator": cfg, "home": HOME, "tool_offset": TOOL_OFFSET,
                                       "cube": CUBE_POSITION, "tray": TRAY_POSITION}))
    return out


def demo_clearance(q: np.ndarray, *, with_cube: bool) -> float:
    """Smallest distance (m) from the arm (not its base) to the table, tray and cube along a path.

    Parameters
    ----------
    q : ndarray, shape (n_steps, 7)
    """
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    try:
        scene = _Scene.load(cid, obstacle_radius=None)
        bodies = [scene.table, scene.tray] + ([scene.cube] if with_cube else [])
        best = math.inf
        for qk in np.atleast_2d(q):
            scene.reset_arm(qk)
            pb.performCollisionDetection(physicsClientId=cid)
            for b in bodies:
                best = min(best, scene.clearance(b, 0.5))
        return best
    finally:
        pb.disconnect(cid)


def write_demo_file(path) -> Path:
    """Generate the demonstrations and write them (``np.savez``) to ``path``."""
    path = Path(path)
    np.savez_compressed(path, **generate_demonstrations())
    return path


def read_demo_file(path=None) -> dict[str, np.ndarray]:
    """Arrays of a demonstration file (default: the packaged ``iiwa_demos_v1.npz``)."""
    if path is None:
        with resources.as_file(resources.files("lfdbench.data") / DEMO_FILE) as p:
            with np.load(p, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def demos_digest(arrays: dict[str, np.ndarray]) -> str:
    """sha256 over the demonstration arrays (names, dtypes, shapes, bytes)."""
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(f"{key}|{a.dtype.str}|{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


# --------------------------------------------------------------------------
# simulation
# --------------------------------------------------------------------------
class _Scene:
    """Body ids of one pybullet client's scene."""

    def __init__(self, cid, arm, table, tray, cube, obstacle, joints):
        self.cid, self.arm, self.table, self.tray = cid, arm, table, tray
        self.cube, self.obstacle, self.joints = cube, obstacle, joints
        self.grasp = None  # constraint id while the cube is held

    @classmethod
    def load(cls, cid: int, *, obstacle_radius: float | None, physics_dt: float | None = None):
        import pybullet as pb

        kw = {"physicsClientId": cid}
        pb.resetSimulation(**kw)
        pb.setGravity(0, 0, -9.81, **kw)
        if physics_dt is not None:
            pb.setPhysicsEngineParameter(fixedTimeStep=physics_dt, numSubSteps=0, **kw)
        table = pb.loadURDF(str(_data_path("table/table.urdf")), TABLE_POSITION, useFixedBase=True, **kw)
        tray = pb.loadURDF(str(_data_path("tray/traybox.urdf")), TRAY_POSITION, useFixedBase=True,
                           globalScaling=TRAY_SCALE, **kw)
        cube = pb.loadURDF(str(_data_path("cube_small.urdf")), CUBE_POSITION, **kw)
        arm = pb.loadURDF(str(_data_path("kuka_iiwa/model.urdf")), (0, 0, 0), useFixedBase=True, **kw)
        joints = list(range(pb.getNumJoints(arm, **kw)))
        obstacle = None
        if obstacle_radius is not None:
            shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=obstacle_radius, **kw)
            visual = pb.createVisualShape(pb.GEOM_SPHERE, radius=obstacle_radius,
                                          rgbaColor=(0.9, 0.2, 0.2, 1), **kw)
            obstacle = pb.createMultiBody(0, shape, visual, basePosition=(0, 0, -5), **kw)
            # kinematic and non-physical: contact is measured, not simulated
            pb.setCollisionFilterGroupMask(obstacle, -1, 0, 0, **kw)
        return cls(cid, arm, table, tray, cube, obstacle, joints)

    def reset_arm(self, q):
        import pybullet as pb

        for j, qj in zip(self.joints, q):
            pb.resetJointState(self.arm, j, float(qj), 0.0, physicsClientId=self.cid)

    def clearance(self, body: int, max_distance: float) -> float:
        """Smallest signed distance from the arm's moving links to ``body`` (inf beyond range)."""
        import pybullet as pb

        pts = pb.getClosestPoints(self.arm, body, max_distance, physicsClientId=self.cid)
        d = [c[8] for c in pts if c[3] >= 0]
        return min(d) if d else math.inf

    def attach_cube(self):
        import pybullet as pb

        kw = {"physicsClientId": self.cid}
        flange = pb.getLinkState(self.arm, self.joints[-1], **kw)  # centre-of-mass frame
        cube_pos, cube_orn = pb.getBasePositionAndOrientation(self.cube, **kw)
        inv_pos, inv_orn = pb.invertTransform(flange[0], flange[1])
        rel_pos, rel_orn = pb.multiplyTransforms(inv_pos, inv_orn, cube_pos, cube_orn)
        self.grasp = pb.createConstraint(self.arm, self.joints[-1], self.cube, -1, pb.JOINT_FIXED,
                                         (0, 0, 0), rel_pos, (0, 0, 0), rel_orn, **kw)
        for link in [-1] + self.joints:
            pb.setCollisionFilterPair(self.arm, self.cube, link, -1, 0, **kw)

    def release_cube(self):
        import pybullet as pb

        if self.grasp is not None:
            pb.removeConstraint(self.grasp, physicsClientId=self.cid)
            self.grasp = None

    def cube_in_tray(self) -> bool:
        import pybullet as pb

        pos, _ = pb.getBasePositionAndOrientation(self.cube, physicsClientId=self.cid)
        half = 0.25 * TRAY_SCALE  # inner half-width of the scaled tray
        dx, dy = pos[0] - TRAY_POSITION[0], pos[1] - TRAY_POSITION[1]
        return bool(abs(dx) < half and abs(dy) < half and pos[2] < TRAY_POSITION[2] + 0.075 * 2 * TRAY_SCALE)


class _FieldPolicy:
    """Velocity command of a state-feedback field, or of a time-indexed plan."""

    def __init__(self, model, q0: np.ndarray, goal: np.ndarray, horizon: float, dt: float):
        self.model = model
        self.goal = np.asarray(goal, float)
        self.plan = None
        if getattr(model, "time_indexed", False):
            # a time-indexed method (DMP) plans once from the phase's start state
            t = np.arange(int(np.ceil(horizon / dt)) + 1) * dt
            traj = model.rollout((q0 - self.goal)[None], t)[0]
            self.plan = (traj.t, traj.xdot)

    def __call__(self, q: np.ndarray, t_phase: float) -> np.ndarray:
        if self.plan is None:
            return np.asarray(self.model.predict((q - self.goal)[None]), float).reshape(-1)
        t, v = self.plan
        if t_phase > t[-1]:
            return np.zeros(v.shape[1])
        return np.array([np.interp(t_phase, t, v[:, j]) for j in range(v.shape[1])])


class IiwaPickPlace(Task):
    """Pick and place on a simulated KUKA iiwa, with the seed paper's obstacle modulation.

    Parameters
    ----------
    condition : str
        ``home``, ``noise_<a>`` (e.g. ``noise_0.05``), ``obstacle_static`` or ``obstacle_moving``.
    n_episodes : int
        Seeded runs of the condition.
    n_demos : int
        Demonstrations per field (1 = the nominal one, as in the paper; up to 3).
    control_rate, physics_rate : int
        Hz; ``physics_rate`` must be a multiple of ``control_rate``.
    stop_speed : float
        A phase ends when the joint-speed norm falls below this (rad/s) ...
    stop_gate : float
        ... but not before this many seconds into the phase.
    max_duration_factor : float
        A phase is cut (not converged) after this times its demonstration's duration.
    goal_tolerance : float
        Joint error (rad, Euclidean) within which a stopped phase counts as at its
        goal (metric ``AtGoal``; not part of success).
    brake_margin : float
        Emergency brake when a joint comes this close (rad) to a limit.
    joint_speed_limits : list of float, optional
        rad/s per joint; default the URDF's.
    grasp_tolerance : float
        The cube is grasped if the tool point ends the pick phase this close (m) to it.
    settle_time : float
        Seconds simulated after the release for the cube to land.
    noise : float, optional
        Override of the start-noise half-width (default from ``condition``).
    obstacle_radius : float
        Sphere radius, m.
    obstacle_center : list of 3 float
        Position of the static obstacle, m.
    moving_center : list of 3 float
        Middle of the moving obstacle's pass, m.
    obstacle_direction : list of 3 float
        Direction of the moving obstacle's oscillation.
    obstacle_speed, obstacle_travel : float
        The moving sphere's speed (m/s) and the length of its straight pass (m), centred on
        ``moving_center``; it rests at the ends of the pass before and after.
    crossing_window : list of 2 float
        The episode time (s) at which it passes ``moving_center`` is drawn uniformly from
        this window per episode (seeded).
    alpha, r : float
        Modulation strength and decay exponent (:mod:`lfdbench.modulation`).
    modulation_margin : float
        Obstacle voxels are those with centres within radius + margin (m) of the centre.
    map_step : float
        Joint grid step of the IK map (rad).
    map_joints : list of int
        1-based joints the map samples; the others are held at HOME.
    voxel_size, point_spacing : float
        Map voxel edge and link-volume sampling spacing, m.
    cache_dir : str, optional
        Where the map is cached (default $LFDBENCH_CACHE or ~/.cache/lfdbench).
    demo_file : str, optional
        Demonstration file (default the packaged one).
    """

    name: ClassVar[str] = "iiwa"
    version: ClassVar[int] = 2  # 2: task-level success (AtGoal beside it), one-pass moving obstacle
    metric_names: ClassVar[tuple[str, ...]] = (
        "Successes", "SuccessRate", "AtGoal", "EmergencyBrakes", "BrakeJoints", "Collisions",
        "MinClearance", "CompletionTime", "MeanJointDeviation", "MaxJointDeviation",
        "MeanToolDeviation", "MaxToolDeviation")
    headline_metrics: ClassVar[tuple[str, ...]] = (
        "Successes", "AtGoal", "EmergencyBrakes", "BrakeJoints", "Collisions", "MinClearance",
        "MeanJointDeviation")
    lower_is_better: ClassVar[frozenset[str]] = frozenset({
        "EmergencyBrakes", "Collisions", "CompletionTime", "MeanJointDeviation",
        "MaxJointDeviation", "MeanToolDeviation", "MaxToolDeviation"})

    def __init__(self, condition: str = "home", n_episodes: int = 8, n_demos: int = 1,
                 control_rate: int = 50, physics_rate: int = 250, stop_speed: float = 0.01,
                 stop_gate: float = 0.5, max_duration_factor: float = 3.0,
                 goal_tolerance: float = 0.02, brake_margin: float = 0.05,
                 joint_speed_limits: Sequence[float] | None = None, grasp_tolerance: float = 0.03,
                 settle_time: float = 1.0, noise: float | None = None,
                 obstacle_radius: float = 0.05,
                 obstacle_center: Sequence[float] = (0.65, 0.2, 0.40),
                 moving_center: Sequence[float] = (0.65, 0.2, 0.40),
                 obstacle_direction: Sequence[float] = (1.0, 0.0, 0.0),
                 obstacle_speed: float = 0.2, obstacle_travel: float = 0.8,
                 crossing_window: Sequence[float] = (7.0, 11.0),
                 alpha: float = 2e-8, r: float = 10.0, modulation_margin: float = 0.05,
                 map_step: float = 0.2, map_joints: Sequence[int] = (1, 2, 3, 4),
                 voxel_size: float = 0.05, point_spacing: float = 0.025,
                 cache_dir: str | None = None, demo_file: str | None = None):
        self.condition = condition
        self.n_episodes = n_episodes
        self.n_demos = n_demos
        self.control_rate = control_rate
        self.physics_rate = physics_rate
        self.stop_speed = stop_speed
        self.stop_gate = stop_gate
        self.max_duration_factor = max_duration_factor
        self.goal_tolerance = goal_tolerance
        self.brake_margin = brake_margin
        self.joint_speed_limits = joint_speed_limits
        self.grasp_tolerance = grasp_tolerance
        self.settle_time = settle_time
        self.noise = noise
        self.obstacle_radius = obstacle_radius
        self.obstacle_center = obstacle_center
        self.moving_center = moving_center
        self.obstacle_direction = obstacle_direction
        self.obstacle_speed = obstacle_speed
        self.obstacle_travel = obstacle_travel
        self.crossing_window = crossing_window
        self.alpha = alpha
        self.r = r
        self.modulation_margin = modulation_margin
        self.map_step = map_step
        self.map_joints = map_joints
        self.voxel_size = voxel_size
        self.point_spacing = point_spacing
        self.cache_dir = cache_dir
        self.demo_file = demo_file

    # -- identity ---------------------------------------------------------------
    @property
    def variant(self) -> str:
        return str(self.condition)

    @property
    def n_dims(self) -> int:
        return 7

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        if int(self.physics_rate) % int(self.control_rate):
            raise ConfigError(f"physics_rate {self.physics_rate} Hz is not a multiple of "
                              f"control_rate {self.control_rate} Hz (e.g. 250 or 200 for 50 Hz)")
        return int(self.physics_rate) // int(self.control_rate)

    @property
    def start_noise(self) -> float:
        if self.noise is not None:
            return float(self.noise)
        if str(self.condition).startswith("noise_"):
            return float(str(self.condition)[len("noise_"):])
        return 0.0

    @property
    def has_obstacle(self) -> bool:
        return str(self.condition).startswith("obstacle_")

    def _check_params(self):
        cond = str(self.condition)
        if cond not in CONDITIONS:
            ok = False
            if cond.startswith("noise_"):
                try:
                    ok = float(cond[len("noise_"):]) >= 0
                except ValueError:
                    ok = False
            if not ok:
                raise ConfigError(f"iiwa: unknown condition {cond!r}; use one of {', '.join(CONDITIONS)} "
                                  "(or noise_<half-width in rad>)")
        for key in ("control_rate", "physics_rate", "n_episodes", "n_demos"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ConfigError(f"task.{key} must be a positive integer, got {v!r}")
        for key in ("stop_speed", "max_duration_factor", "goal_tolerance", "brake_margin",
                    "grasp_tolerance", "obstacle_radius", "obstacle_speed", "alpha", "r",
                    "map_step", "voxel_size", "point_spacing"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise ConfigError(f"task.{key} must be a positive number, got {v!r}")
        for key in ("stop_gate", "settle_time", "obstacle_travel", "modulation_margin"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
                raise ConfigError(f"task.{key} must be a number >= 0, got {v!r}")
        window = np.asarray(self.crossing_window, dtype=float)
        if window.shape != (2,) or not np.all(np.isfinite(window)) or not 0 <= window[0] <= window[1]:
            raise ConfigError(f"task.crossing_window must be two times 0 <= t0 <= t1 (s), "
                              f"got {self.crossing_window!r}")
        for key in ("obstacle_center", "moving_center", "obstacle_direction"):
            v = np.asarray(getattr(self, key), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ConfigError(f"task.{key} must be 3 numbers, got {getattr(self, key)!r}")
        if not np.linalg.norm(np.asarray(self.obstacle_direction, float)) > 0:
            raise ConfigError("task.obstacle_direction must not be zero")
        joints = list(self.map_joints)
        if not joints or not set(joints) <= set(range(1, 8)) or len(set(joints)) != len(joints):
            raise ConfigError(f"task.map_joints must be distinct joint numbers 1..7, got {joints!r}")
        if self.joint_speed_limits is not None:
            v = np.asarray(self.joint_speed_limits, dtype=float)
            if v.shape not in ((), (7,)) or not np.all(v > 0):
                raise ConfigError("task.joint_speed_limits must be null, a positive number or 7 of them")
        self.substeps  # validates the rates
        if not 1 <= int(self.n_demos) <= DEMO_GENERATOR["n_variations"]:
            raise ConfigError(f"iiwa: n_demos must be 1..{DEMO_GENERATOR['n_variations']}, "
                              f"got {self.n_demos}")

    # -- data ---------------------------------------------------------------------
    def load(self) -> "IiwaPickPlace":
        self._check_params()
        chain = iiwa_chain()
        self.chain_ = chain
        self.demo_arrays_ = read_demo_file(self.demo_file)
        self.demo_q_ = {ph: [self.demo_arrays_[f"{ph}_{k}_q"] for k in range(int(self.n_demos))]
                        for ph in PHASES}
        self.goals_ = {ph: np.mean([q[-1] for q in self.demo_q_[ph]], axis=0) for ph in PHASES}
        # fields see joint angles relative to their phase's goal, so the goal is the origin
        self.demos_ = {ph: [Demonstration(self.demo_arrays_[f"{ph}_{k}_t"],
                                          self.demo_q_[ph][k] - self.goals_[ph],
                                          self.demo_arrays_[f"{ph}_{k}_qdot"], name=f"{ph}{k}",
                                          meta={"goal": self.goals_[ph].tolist()})
                           for k in range(int(self.n_demos))] for ph in PHASES}
        self.max_durations_ = {ph: float(self.max_duration_factor) * max(d.duration for d in self.demos_[ph])
                               for ph in PHASES}
        limits = chain.velocity_limits if self.joint_speed_limits is None else self.joint_speed_limits
        self.speed_limits_ = np.broadcast_to(np.asarray(limits, float), (7,)).copy()
        self.grid_ = JointGrid(float(self.map_step), tuple(int(j) - 1 for j in self.map_joints),
                               tuple(HOME), tuple(chain.lower), tuple(chain.upper),
                               float(self.brake_margin))
        self.map_key_ = ik_map_key(chain, self.grid_, voxel_size=float(self.voxel_size),
                                   point_spacing=float(self.point_spacing), links=self._map_links())
        self.modulation_ = None
        self.map_info_ = None
        if self.has_obstacle:
            ik_map, _, built = load_or_build_ik_map(
                chain, self.grid_, voxel_size=float(self.voxel_size),
                point_spacing=float(self.point_spacing), links=self._map_links(),
                cache=self.cache_dir)
            self.modulation_ = ObstacleModulation(ik_map, self.alpha, self.r)
            self.map_info_ = {**ik_map.info, "built_now": built}
        return self

    def _map_links(self) -> list[int]:
        # the fixed base (link 0) is left out: no motion can move it away from an obstacle
        return list(range(1, 8))

    def _check_loaded(self):
        if not hasattr(self, "demos_"):
            raise LfdBenchError("iiwa task: call load() first")

    def fit_sets(self) -> dict[str, list[Demonstration]]:
        self._check_loaded()
        return {ph: list(self.demos_[ph]) for ph in PHASES}

    def fingerprint(self) -> dict[str, Any]:
        self._check_loaded()
        return {"demo_file": self.demo_file or f"lfdbench/data/{DEMO_FILE}",
                "demo_sha256": demos_digest(self.demo_arrays_), "n_demos": int(self.n_demos),
                "ik_map_key": self.map_key_, "robot_sha256": self.chain_.content_hash()}

    def protocol(self) -> dict[str, Any]:
        self._check_loaded()
        try:
            pybullet_version = metadata.version("pybullet")
        except metadata.PackageNotFoundError:
            pybullet_version = None
        proto = {
            "simulator": {"library": "pybullet", "version": pybullet_version, "mode": "DIRECT",
                          "control_rate_hz": int(self.control_rate),
                          "physics_rate_hz": int(self.physics_rate), "substeps": self.substeps,
                          "gravity": -9.81, "control": "VELOCITY_CONTROL",
                          "motor_force": self.chain_.effort_limits.tolist()},
            "condition": str(self.condition), "n_episodes": int(self.n_episodes),
            "episode_seeds": {"start_noise": "numpy default_rng([seed, episode])",
                              "crossing_time": "numpy default_rng([seed, episode, 1])"},
            "start": {"home": list(HOME), "noise_half_width": self.start_noise,
                      "noise": "uniform per joint" if self.start_noise else None},
            "phases": {"order": list(PHASES), "stop_speed": self.stop_speed,
                       "stop_gate_s": self.stop_gate, "max_duration_factor": self.max_duration_factor,
                       "max_durations_s": self.max_durations_,
                       "goal_tolerance_rad": self.goal_tolerance,
                       "goals": {ph: g.tolist() for ph, g in self.goals_.items()}},
            "speed_limits": self.speed_limits_.tolist(),
            "speed_limits_source": "URDF" if self.joint_speed_limits is None else "config",
            "brake_margin_rad": self.brake_margin,
            "joint_limits": [self.chain_.lower.tolist(), self.chain_.upper.tolist()],
            "grasp_tolerance_m": self.grasp_tolerance, "settle_time_s": self.settle_time,
            "tool": {"link": TOOL_LINK, "offset": list(TOOL_OFFSET)},
            "scene": {"table": TABLE_POSITION, "cube": CUBE_POSITION, "tray": TRAY_POSITION,
                      "tray_scale": TRAY_SCALE},
            "demonstrations": {"generator": DEMO_GENERATOR, "n_demos": int(self.n_demos),
                               "durations_s": {ph: [d.duration for d in self.demos_[ph]] for ph in PHASES}},
            "deviation": "nearest-sample distance to the phase's demonstrations (joint: rad, tool: m)",
            "collision": "arm links (not the base on the table) vs table, tray, cube (until grasped), "
                         "obstacle: pybullet distance < 0",
            "ik_map": {"grid": self.grid_.as_dict(), "voxel_size": self.voxel_size,
                       "point_spacing": self.point_spacing, "links": self._map_links(),
                       "key": self.map_key_},
        }
        if self.has_obstacle:
            proto["obstacle"] = {"kind": str(self.condition), "radius": self.obstacle_radius,
                                 "center": list(map(float, self.obstacle_center
                                                    if self.condition == "obstacle_static"
                                                    else self.moving_center)),
                                 "direction": list(map(float, self.obstacle_direction)),
                                 "speed": self.obstacle_speed, "travel": self.obstacle_travel,
                                 "crossing_window": list(map(float, self.crossing_window)),
                                 "motion": "center + unit(direction) * clip(speed (t - t_cross), "
                                           "-travel/2, travel/2), t_cross ~ U[crossing_window] per "
                                           "episode" if self.condition == "obstacle_moving"
                                           else "static"}
            proto["modulation"] = {**self.modulation_.settings(), "margin": self.modulation_margin,
                                   "obstacle_points": "map voxels with centre within radius + margin"}
        return proto

    # -- evaluation -------------------------------------------------------------
    def start_states(self, seed: int = 0) -> np.ndarray:
        """The episodes' start configurations, shape (n_episodes, 7)."""
        out = []
        for k in range(int(self.n_episodes)):
            rng = np.random.default_rng([int(seed), k])
            a = self.start_noise
            out.append(np.array(HOME) + (rng.uniform(-a, a, 7) if a > 0 else 0.0))
        return np.array(out)

    def crossing_times(self, seed: int = 0) -> np.ndarray:
        """Per-episode time (s) at which the moving obstacle passes its centre, shape (n_episodes,)."""
        lo, hi = map(float, self.crossing_window)
        return np.array([np.random.default_rng([int(seed), k, 1]).uniform(lo, hi)
                         for k in range(int(self.n_episodes))])

    def obstacle_center_at(self, t: float, crossing_time: float) -> np.ndarray:
        """Obstacle centre at episode time ``t`` (s), shape (3,)."""
        if self.condition != "obstacle_moving":
            return np.asarray(self.obstacle_center, float)
        c = np.asarray(self.moving_center, float)
        d = np.asarray(self.obstacle_direction, float)
        half = 0.5 * float(self.obstacle_travel)
        s = np.clip(float(self.obstacle_speed) * (t - crossing_time), -half, half)
        return c + s * d / np.linalg.norm(d)

    def evaluate(self, models: dict, *, integrator=None, seed: int = 0) -> EvalResult:
        """Run the condition's episodes with fitted ``{"pick": model, "place": model}``."""
        self._check_loaded()
        missing = [ph for ph in PHASES if ph not in models]
        if missing:
            raise LfdBenchError(f"iiwa task needs models for {list(PHASES)}, missing {missing}")
        starts = self.start_states(seed)
        crossings = self.crossing_times(seed)
        arrays: dict[str, np.ndarray] = {"start_q": starts}
        episodes = []
        for k in range(int(self.n_episodes)):
            ep, rec = self.run_episode(models, starts[k], crossing_time=float(crossings[k]))
            ep["episode"] = k
            episodes.append(ep)
            for key, val in rec.items():
                arrays[f"ep{k}_{key}"] = val
        for ph in PHASES:
            arrays[f"demo_{ph}_q"] = np.concatenate(self.demo_q_[ph])
            arrays[f"demo_{ph}_tool"] = tool_points(arrays[f"demo_{ph}_q"])
            arrays[f"demo_{ph}_index"] = np.concatenate(
                [np.full(d.n_steps, i) for i, d in enumerate(self.demos_[ph])])
        if self.has_obstacle:
            arrays["obstacle_radius"] = np.array(float(self.obstacle_radius))
        metrics, notes = self._aggregate(episodes)
        notes["integrator"] = ("not used: the physics simulator integrates the commanded "
                               "joint velocities")
        details = {"episodes": episodes, "condition": str(self.condition)}
        if self.has_obstacle:
            per_episode = self.demo_obstacle_clearance(seed)
            details["demo_obstacle_clearance"] = min(per_episode)
            details["demo_obstacle_clearance_per_episode"] = per_episode
            hits = sum(c < 0 for c in per_episode)
            notes["MinClearance"] = (f"smallest over the episodes; replaying the demonstration would "
                                     f"hit the obstacle in {hits} of {len(per_episode)} episodes "
                                     f"(closest {min(per_episode):.3f} m)")
            details["ik_map"] = self.map_info_
        return EvalResult(metrics=metrics, arrays=arrays, details=details, notes=notes)

    def _aggregate(self, episodes: list[dict]) -> tuple[dict, dict]:
        n = len(episodes)
        ok = [e for e in episodes if e["success"]]
        brakes = [e for e in episodes if e["brake_joint"] is not None]
        by_joint: dict[int, int] = {}
        for e in brakes:
            by_joint[e["brake_joint"]] = by_joint.get(e["brake_joint"], 0) + 1
        notes = {"Successes": "grasped, placed in the tray, no brake, no collision",
                 "AtGoal": f"both phases stopped within {self.goal_tolerance} rad of their goals"}
        metrics = {
            "Successes": f"{len(ok)}/{n}",
            "SuccessRate": len(ok) / n,
            "AtGoal": f"{sum(e['at_goal'] for e in episodes)}/{n}",
            "EmergencyBrakes": len(brakes),
            "BrakeJoints": ", ".join(f"J{j}x{c}" for j, c in sorted(by_joint.items())) or "none",
            "Collisions": sum(bool(e["collided"]) for e in episodes),
        }
        if self.has_obstacle:
            metrics["MinClearance"] = float(min(e["min_obstacle_clearance"] for e in episodes))
        else:
            metrics["MinClearance"] = None
            notes["MinClearance"] = "no obstacle in this condition"
        if ok:
            metrics["CompletionTime"] = float(np.mean([e["completion_time"] for e in ok]))
            notes["CompletionTime"] = "mean over successful episodes (s)"
        else:
            metrics["CompletionTime"] = None
            notes["CompletionTime"] = "no successful episode"
        metrics["MeanJointDeviation"] = float(np.mean([e["mean_joint_deviation"] for e in episodes]))
        metrics["MaxJointDeviation"] = float(max(e["max_joint_deviation"] for e in episodes))
        metrics["MeanToolDeviation"] = float(np.mean([e["mean_tool_deviation"] for e in episodes]))
        metrics["MaxToolDeviation"] = float(max(e["max_tool_deviation"] for e in episodes))
        notes["MeanJointDeviation"] = ("per episode: mean over executed samples of the distance to the "
                                       "nearest demonstration sample of the same phase; mean over episodes")
        notes["MaxJointDeviation"] = "largest such distance over all episodes (rad)"
        return metrics, notes

    def write_figures(self, models: dict, result: EvalResult, folder) -> list:
        """``tool_paths.png``: the episodes' tool-point paths with the demonstrations (Figure 6)."""
        path = Path(folder) / "tool_paths.png"
        names = sorted({getattr(m, "name", "") or type(m).__name__ for m in models.values()})
        plot_episodes(result.arrays, path, title=f"{'/'.join(names)} on {self.task_id}: "
                                                 f"{result.metrics.get('Successes')} successes")
        return [path]

    def demo_obstacle_clearance(self, seed: int = 0) -> list[float]:
        """Per episode, the smallest distance (m) between the nominal place demonstration's arm
        and the obstacle, shape (n_episodes,).

        Negative: replaying the demonstration would hit the obstacle. For the
        moving obstacle each episode has its own crossing time; the
        demonstration is replayed from when the place phase would start.
        """
        import pybullet as pb

        q = self.demo_q_["place"][0]
        t = self.demos_["place"][0].t + self.demos_["pick"][0].duration
        moving = self.condition == "obstacle_moving"
        # a static sphere makes every episode the same: compute it once
        crossings = self.crossing_times(seed) if moving else [0.0]
        cid = pb.connect(pb.DIRECT)
        try:
            scene = _Scene.load(cid, obstacle_radius=float(self.obstacle_radius))
            out = []
            for crossing in crossings:
                best = math.inf
                for qk, tk in zip(q, t):
                    scene.reset_arm(qk)
                    pb.resetBasePositionAndOrientation(
                        scene.obstacle, self.obstacle_center_at(tk, float(crossing)), (0, 0, 0, 1),
                        physicsClientId=cid)
                    best = min(best, scene.clearance(scene.obstacle, 2.0))
                out.append(float(best))
        finally:
            pb.disconnect(cid)
        return out if moving else out * int(self.n_episodes)

    def run_episode(self, models: dict, start_q: np.ndarray, *,
                    crossing_time: float = 0.0) -> tuple[dict, dict]:
        """Run one episode; return (per-episode values, recorded arrays).

        The pybullet client is connected here and disconnected on every exit path.
        """
        import pybullet as pb

        self._check_loaded()
        dt = 1.0 / int(self.control_rate)
        substeps = self.substeps
        physics_dt = 1.0 / int(self.physics_rate)
        lower, upper = self.chain_.lower, self.chain_.upper
        vmax = self.speed_limits_
        modulation = self.modulation_
        radius = float(self.obstacle_radius) + float(self.modulation_margin)
        t_wall = time.perf_counter()
        cid = pb.connect(pb.DIRECT)
        if cid < 0:
            raise LfdBenchError("pybullet could not connect a DIRECT client")
        try:
            scene = _Scene.load(cid, obstacle_radius=float(self.obstacle_radius) if self.has_obstacle else None,
                                physics_dt=physics_dt)
            kw = {"physicsClientId": cid}
            physics_dt_set = pb.getPhysicsEngineParameters(**kw)["fixedTimeStep"]
            scene.reset_arm(start_q)
            joints = scene.joints
            forces = self.chain_.effort_limits.tolist()
            rec_t, rec_q, rec_qd, rec_cmd, rec_phase, rec_obs = [], [], [], [], [], []
            ticks = 0  # control steps so far; times are ticks * dt (no accumulated rounding)
            t = 0.0
            physics_steps = 0
            phase_info = []
            brake_joint = brake_time = None
            collided_with: dict[str, float] = {}
            min_clear = math.inf
            names = {scene.table: "table", scene.tray: "tray", scene.cube: "cube"}
            status = "running"
            for p_index, phase in enumerate(PHASES):
                model = models[phase]
                q_state = np.array([s[0] for s in pb.getJointStates(scene.arm, joints, **kw)])
                policy = _FieldPolicy(model, q_state, self.goals_[phase], self.max_durations_[phase], dt)
                phase_start = ticks
                t_phase = 0.0
                end = None
                while end is None:
                    states = pb.getJointStates(scene.arm, joints, **kw)
                    q = np.array([s[0] for s in states])
                    qd = np.array([s[1] for s in states])
                    obstacle_c = None
                    if scene.obstacle is not None:
                        obstacle_c = self.obstacle_center_at(t, crossing_time)
                        pb.resetBasePositionAndOrientation(scene.obstacle, obstacle_c, (0, 0, 0, 1), **kw)
                        pb.performCollisionDetection(**kw)
                        clear = scene.clearance(scene.obstacle, 2.0)
                        min_clear = min(min_clear, clear)
                        if clear < 0 and "obstacle" not in collided_with:
                            collided_with["obstacle"] = t
                    # emergency brake: the arm's own soft limits are not enough
                    room = np.minimum(q - lower, upper - q)
                    if np.any(room < float(self.brake_margin)):
                        j = int(np.argmin(room - float(self.brake_margin)))
                        brake_joint, brake_time = j + 1, t
                        end = "brake"
                    elif t_phase >= float(self.stop_gate) and np.linalg.norm(qd) < float(self.stop_speed):
                        end = "stopped"
                    elif t_phase >= self.max_durations_[phase]:
                        end = "timeout"
                    cmd = np.zeros(7)
                    if end is None:
                        v = policy(q, t_phase)
                        if modulation is not None:
                            v = modulation(v, q, modulation.voxels_of_ball(obstacle_c, radius))
                        if not np.all(np.isfinite(v)):
                            end = "nonfinite"
                        else:
                            cmd = np.clip(v, -vmax, vmax)
                    rec_t.append(t)
                    rec_q.append(q)
                    rec_qd.append(qd)
                    rec_cmd.append(cmd)
                    rec_phase.append(p_index)
                    if obstacle_c is not None:
                        rec_obs.append(obstacle_c)
                    if end is not None:
                        break
                    pb.setJointMotorControlArray(scene.arm, joints, pb.VELOCITY_CONTROL,
                                                 targetVelocities=cmd.tolist(), forces=forces, **kw)
                    for _ in range(substeps):
                        pb.stepSimulation(**kw)
                    physics_steps += substeps
                    ticks += 1
                    t = ticks * dt
                    t_phase = (ticks - phase_start) * dt
                    for c in pb.getContactPoints(bodyA=scene.arm, **kw):
                        body, link_a, dist = c[2], c[3], c[8]
                        if body == scene.table and link_a == -1:
                            continue  # the base stands on the table
                        if dist < 0 and names.get(body, "other") not in collided_with:
                            collided_with[names.get(body, "other")] = t
                error = float(np.linalg.norm(q - self.goals_[phase]))
                info = {"phase": phase, "end": end, "duration": t_phase, "final_error": error,
                        "converged": end == "stopped" and error <= float(self.goal_tolerance)}
                if phase == "pick":
                    tool = tool_points(q)[0]
                    info["grasped"] = bool(end == "stopped" and np.linalg.norm(tool - np.array(CUBE_POSITION))
                                           <= float(self.grasp_tolerance))
                    if info["grasped"]:
                        scene.attach_cube()
                phase_info.append(info)
                if end in ("brake", "nonfinite", "timeout"):
                    status = f"{phase}_{end}"
                    break
            cube_in_tray = False
            if status == "running":
                pb.setJointMotorControlArray(scene.arm, joints, pb.VELOCITY_CONTROL,
                                             targetVelocities=[0.0] * 7, forces=forces, **kw)
                scene.release_cube()
                for _ in range(int(round(float(self.settle_time) * int(self.physics_rate)))):
                    pb.stepSimulation(**kw)
                cube_in_tray = scene.cube_in_tray()
                if collided_with:
                    status = "collision"
                elif not phase_info[0]["grasped"]:
                    status = "missed_grasp"
                elif not cube_in_tray:
                    status = "not_in_tray"
                else:
                    status = "success"
        finally:
            pb.disconnect(cid)
        rec = {"t": np.array(rec_t), "q": np.array(rec_q), "qdot": np.array(rec_qd),
               "command": np.array(rec_cmd), "phase": np.array(rec_phase, np.int8)}
        rec["tool"] = tool_points(rec["q"])
        if rec_obs:
            rec["obstacle"] = np.array(rec_obs)
        dev = self._deviation(rec)
        success = status == "success" and brake_joint is None
        at_goal = len(phase_info) == len(PHASES) and all(pi["converged"] for pi in phase_info)
        ep = {"status": status, "success": bool(success), "at_goal": bool(at_goal),
              "start_q": np.asarray(start_q).tolist(),
              "phases": phase_info, "brake_joint": brake_joint,
              "brake_joint_name": None if brake_joint is None else self.chain_.joint_names[brake_joint - 1],
              "brake_time": brake_time, "collided": bool(collided_with),
              "collisions": collided_with,
              "min_obstacle_clearance": None if scene.obstacle is None else float(min_clear),
              "completion_time": float(t) if success else None, "duration": float(t),
              "cube_in_tray": bool(cube_in_tray), "control_steps": ticks,
              "physics_steps": physics_steps, "physics_dt": physics_dt_set,
              "crossing_time": crossing_time if self.condition == "obstacle_moving" else None,
              "wall_time": time.perf_counter() - t_wall, **dev}
        return ep, rec

    def _deviation(self, rec: dict) -> dict:
        """Nearest-sample distances of the executed path to the phase's demonstrations."""
        from scipy.spatial import cKDTree

        joint, tool = [], []
        for p_index, phase in enumerate(PHASES):
            sel = rec["phase"] == p_index
            if not np.any(sel):
                continue
            demo_q = np.concatenate(self.demo_q_[phase])
            joint.append(cKDTree(demo_q).query(rec["q"][sel])[0])
            tool.append(cKDTree(tool_points(demo_q)).query(rec["tool"][sel])[0])
        joint, tool = np.concatenate(joint), np.concatenate(tool)
        return {"mean_joint_deviation": float(joint.mean()), "max_joint_deviation": float(joint.max()),
                "mean_tool_deviation": float(tool.mean()), "max_tool_deviation": float(tool.max())}


# --------------------------------------------------------------------------
# a reference field for checks
# --------------------------------------------------------------------------
class DemoTrackingField(Method):
    """A non-learned reference field: pull towards the demonstration a little ahead.

    ``f(x) = gain * (x_demo[i(x) + lookahead] - x)`` where ``i(x)`` is the
    nearest demonstration sample (the index is clamped at the last sample, so
    the field converges to the goal). It is contracting towards the
    demonstration near it; the iiwa tests and benchmark use it to check the
    task is solvable. It is not a method of the benchmark.

    Parameters
    ----------
    gain : float
        1/s.
    lookahead : float
        s.
    """

    name = "demo_tracking"
    version = "1"
    reference = "reference field for the iiwa task checks"

    def __init__(self, gain: float = 2.0, lookahead: float = 0.5):
        self.gain = gain
        self.lookahead = lookahead

    def fit(self, demos):
        states, targets = [], []
        for d in demos:
            shift = max(1, int(round(self.lookahead / d.dt)))
            idx = np.minimum(np.arange(d.n_steps) + shift, d.n_steps - 1)
            states.append(d.x)
            targets.append(d.x[idx])
        self.states_ = np.concatenate(states)
        self.targets_ = np.concatenate(targets)
        return self

    def predict(self, X):
        self._check_fitted()
        X = np.atleast_2d(np.asarray(X, float))
        d2 = ((X[:, None, :] - self.states_[None]) ** 2).sum(-1)
        nearest = np.argmin(d2, axis=1)
        return float(self.gain) * (self.targets_[nearest] - X)


# --------------------------------------------------------------------------
# figure
# --------------------------------------------------------------------------
def plot_episodes(arrays: dict, path, *, title: str | None = None):
    """Tool-point paths of all episodes in 3-D with the demonstrations overlaid (Figure 6).

    Parameters
    ----------
    arrays : dict
        ``EvalResult.arrays`` of :meth:`IiwaPickPlace.evaluate` (or a loaded rollouts.npz).
    path : str or Path
        PNG to write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(6.4, 5.6))
    ax = fig.add_subplot(projection="3d")
    k = 0
    while f"ep{k}_tool" in arrays:
        tool = np.asarray(arrays[f"ep{k}_tool"])
        phase = np.asarray(arrays[f"ep{k}_phase"])
        for p_index, color in ((0, "tab:blue"), (1, "tab:green")):
            sel = phase == p_index
            if sel.any():
                ax.plot(*tool[sel].T, color=color, lw=1.0, alpha=0.8,
                        label=f"{PHASES[p_index]} runs" if k == 0 else None)
        ax.scatter(*tool[0], color="k", s=8)
        if f"ep{k}_obstacle" in arrays:
            obs = np.asarray(arrays[f"ep{k}_obstacle"])
            ax.plot(*obs.T, color="tab:red", lw=0.6, alpha=0.5,
                    label="obstacle centre" if k == 0 else None)
        k += 1
    for phase, style in (("pick", "--"), ("place", ":")):
        key = f"demo_{phase}_tool"
        if key in arrays:
            tool, idx = np.asarray(arrays[key]), np.asarray(arrays.get(f"demo_{phase}_index", np.zeros(len(arrays[key]))))
            for i in np.unique(idx):
                ax.plot(*tool[idx == i].T, "k" + style, lw=1.6,
                        label=f"{phase} demonstration" if i == 0 else None)
    if "obstacle_radius" in arrays and "ep0_obstacle" in arrays:
        obs = np.asarray(arrays["ep0_obstacle"])
        c, rad = obs.mean(axis=0), float(arrays["obstacle_radius"])
        u, v = np.mgrid[0:2 * np.pi:16j, 0:np.pi:9j]
        ax.plot_wireframe(c[0] + rad * np.cos(u) * np.sin(v), c[1] + rad * np.sin(u) * np.sin(v),
                          c[2] + rad * np.cos(v), color="tab:red", lw=0.4)
    # the cube and the tray's rim (scaled traybox: 0.3 m square)
    ax.scatter(*CUBE_POSITION, marker="s", color="tab:orange", s=30, label="cube")
    half = 0.3 * TRAY_SCALE
    rim = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]) * half + np.array(TRAY_POSITION[:2])
    ax.plot(rim[:, 0], rim[:, 1], np.full(5, TRAY_POSITION[2]), color="tab:brown", lw=1.0, label="tray")
    # equal scale on all axes, so the arm's paths are not distorted
    lines = [np.asarray(arrays[k]) for k in arrays if k.endswith("_tool") or k.endswith("_obstacle")]
    pts = np.concatenate(lines + [rim_3d for rim_3d in [np.c_[rim, np.zeros(5)]]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    ax.set_box_aspect(np.maximum(hi - lo, 0.05))
    ax.view_init(elev=22, azim=-35)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title or f"{k} runs, tool point")
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    from lfdbench.figures import save_png

    return save_png(fig, path, dpi=120, tight=False)
