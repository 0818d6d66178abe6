"""KUKA iiwa pick-and-place with obstacles (the seed paper's Sec. VI, Figure 6 a-h).

The task in brief (conditions, success, metrics) is in ``README.md`` beside
this module; the pieces are :mod:`.scene` (pybullet world), :mod:`.demos`
(demonstrations and their file), :mod:`.episode` (control loop, brake, stop
rules), :mod:`.kinematics`, :mod:`.ikmap` and :mod:`.modulation` (the
obstacle term) and :mod:`.plots` (the figure).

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
``alpha * h(t, q)`` with obstacles, :mod:`.modulation`), clipped to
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
collision-free; stored in this package's ``data/iiwa_demos_v1.npz`` and reproduced by
:func:`.demos.generate_demonstrations`. Variation 0 is the nominal demonstration;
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

import math
from importlib import metadata
from pathlib import Path
from typing import Any, ClassVar, Sequence

import numpy as np

from lfdbench import (Check, ConfigError, Demonstration, EvalResult, Interval, LfdBenchError,
                      MetricSpec, Sequence as SequenceOf, Task, numba_version)

from . import episode
from .demos import DEMO_FILE, DEMO_GENERATOR, PHASES, demos_digest, read_demo_file
from .ikmap import JointGrid, ik_map_key, load_or_build_ik_map
from .modulation import ObstacleModulation
from .plots import plot_episodes
from .scene import CUBE_POSITION, HOME, TABLE_POSITION, TOOL_LINK, TOOL_OFFSET, TRAY_POSITION, \
    TRAY_SCALE, iiwa_chain, tool_points

CONDITIONS = ("home", "noise_0.05", "noise_0.1", "obstacle_static", "obstacle_moving")


def _is_condition(value) -> bool:
    if not isinstance(value, str):
        return False
    if value in CONDITIONS:
        return True
    if value.startswith("noise_"):
        try:
            a = float(value[len("noise_"):])
        except ValueError:
            return False
        return math.isfinite(a) and a >= 0
    return False


def _numbers(value) -> np.ndarray:
    """``value`` as a float array, for the shape checks below (raises on non-numbers)."""
    if isinstance(value, (str, bytes, dict)) or any(isinstance(v, bool) for v in np.ravel(value)):
        raise TypeError("not numbers")
    return np.asarray(value, dtype=float)


def _is_window(value) -> bool:
    w = _numbers(value)
    return w.shape == (2,) and bool(np.all(np.isfinite(w))) and 0 <= w[0] <= w[1]


def _is_direction(value) -> bool:
    d = _numbers(value)
    return d.shape == (3,) and bool(np.all(np.isfinite(d))) and float(np.linalg.norm(d)) > 0


def _is_joint_list(value) -> bool:
    if isinstance(value, (str, bytes, dict)):
        return False
    joints = list(value)
    return (bool(joints) and all(isinstance(j, (int, np.integer)) and not isinstance(j, bool)
                                 for j in joints)
            and set(joints) <= set(range(1, 8)) and len(set(joints)) == len(joints))


def _is_path(value) -> bool:
    return isinstance(value, (str, Path))


_POSITIVE = Interval(float, 0, None, closed="neither")
_NON_NEGATIVE = Interval(float, 0, None)
_POINT = SequenceOf(Interval(float), length=3)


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
        Direction of the moving obstacle's pass.
    obstacle_speed, obstacle_travel : float
        The moving sphere's speed (m/s) and the length of its straight pass (m), centred on
        ``moving_center``; it rests at the ends of the pass before and after.
    crossing_window : list of 2 float
        The episode time (s) at which it passes ``moving_center`` is drawn uniformly from
        this window per episode (seeded).
    alpha, r : float
        Modulation strength and decay exponent (:mod:`.modulation`).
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
    display_name: ClassVar[str] = "KUKA iiwa pick and place"
    metrics: ClassVar[tuple[MetricSpec, ...]] = (
        MetricSpec("Successes", "", "higher", headline=True,
                   description="episodes that grasped the cube and left it in the tray with no "
                               "brake and no collision, k/n"),
        MetricSpec("SuccessRate", "", "higher", description="Successes as a fraction"),
        MetricSpec("AtGoal", "", "higher", headline=True,
                   description="episodes whose two phases both stopped within goal_tolerance "
                               "(rad, Euclidean) of their goal configurations, k/n"),
        MetricSpec("EmergencyBrakes", "", "lower", headline=True,
                   description="episodes ended by the joint-limit brake"),
        MetricSpec("BrakeJoints", "", "none", headline=True,
                   description="which joints braked how often, e.g. J4x2"),
        MetricSpec("Collisions", "", "lower", headline=True,
                   description="episodes in which the arm touched the table, tray, cube "
                               "(before the grasp) or the obstacle"),
        MetricSpec("MinClearance", "m", "higher", headline=True,
                   description="smallest arm-obstacle distance over all episodes "
                               "(obstacle conditions only)"),
        MetricSpec("CompletionTime", "s", "lower",
                   description="episode duration, mean over successful episodes"),
        MetricSpec("MeanJointDeviation", "rad", "lower", headline=True,
                   description="distance of the executed joint path to the nearest sample of its "
                               "phase's demonstrations: mean per episode, mean over episodes"),
        MetricSpec("MaxJointDeviation", "rad", "lower",
                   description="largest such joint-space distance over all episodes"),
        MetricSpec("MeanToolDeviation", "m", "lower",
                   description="the same for the tool point in Cartesian space: mean"),
        MetricSpec("MaxToolDeviation", "m", "lower",
                   description="the same for the tool point: largest"),
    )
    table_note: ClassVar[str] = (
        "Simulated stand-in (pybullet) for the seed paper's pick-and-place experiment (Sec. VI, "
        "Figure 6): n seeded episodes of one condition; success, metrics and protocol are defined "
        "in tasks/iiwa/README.md.")
    #: the seed paper's pick-and-place experiment, simulated in pybullet
    citations: ClassVar[tuple[str, ...]] = ("""@inproceedings{elkhadir2019teleoperator,
  author    = {El Khadir, Bachir and Varley, Jake and Sindhwani, Vikas},
  title     = {Teleoperator Imitation with Continuous-time Safety},
  booktitle = {Robotics: Science and Systems (RSS)},
  year      = {2019}
}""",
                                            r"""@misc{coumans2021pybullet,
  author       = {Coumans, Erwin and Bai, Yunfei},
  title        = {{PyBullet}, a {Python} module for physics simulation for games, robotics and
                  machine learning},
  howpublished = {\url{http://pybullet.org}},
  year         = {2016--2021}
}""")
    data_licence: ClassVar[str] = (
        "Robot: kuka_iiwa/model.urdf from pybullet_data (in the pybullet wheel; checked in 3.2.7), "
        "BSD 2-clause by its header, Copyright (c) 2015 Robert Krug & Todor Stoyanov, AASS "
        "Research Center, Orebro University. Its meshes, the table, tray and cube carry no "
        "notice of their own; the wheel's LICENSE.txt is zlib. Demonstrations "
        "(tasks/iiwa/data/): generated by lfdbench, MIT.")
    # the obstacle modulation's compiled sum (numba and its kernel), loaded once per sweep
    # worker before it forks its jobs
    preload: ClassVar[tuple[str, ...]] = (f"{__package__}.kernels",)
    param_constraints: ClassVar[dict] = {
        "condition": Check(_is_condition, "one of " + ", ".join(repr(c) for c in CONDITIONS)
                           + " or noise_<half-width in rad>"),
        "n_episodes": Interval(int, 1, None),
        "n_demos": Interval(int, 1, DEMO_GENERATOR["n_variations"]),
        "control_rate": Interval(int, 1, None),
        "physics_rate": Interval(int, 1, None),
        "stop_speed": _POSITIVE,
        "stop_gate": _NON_NEGATIVE,
        "max_duration_factor": _POSITIVE,
        "goal_tolerance": _POSITIVE,
        "brake_margin": _POSITIVE,
        "joint_speed_limits": [None, _POSITIVE, SequenceOf(_POSITIVE, length=7)],
        "grasp_tolerance": _POSITIVE,
        "settle_time": _NON_NEGATIVE,
        "noise": [None, _NON_NEGATIVE],
        "obstacle_radius": _POSITIVE,
        "obstacle_center": _POINT,
        "moving_center": _POINT,
        "obstacle_direction": Check(_is_direction, "a list of 3 numbers, not all zero"),
        "obstacle_speed": _POSITIVE,
        "obstacle_travel": _NON_NEGATIVE,
        "crossing_window": Check(_is_window, "a list of two times 0 <= t0 <= t1 (s)"),
        "alpha": _POSITIVE,
        "r": _POSITIVE,
        "modulation_margin": _NON_NEGATIVE,
        "map_step": _POSITIVE,
        "map_joints": Check(_is_joint_list, "a non-empty list of distinct joint numbers 1..7"),
        "voxel_size": _POSITIVE,
        "point_spacing": _POSITIVE,
        "cache_dir": [None, Check(_is_path, "a folder path (string)")],
        "demo_file": [None, Check(_is_path, "a file path (string)")],
    }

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

    def validate_params(self) -> "IiwaPickPlace":
        """Each parameter against ``param_constraints``, then the two rates together."""
        super().validate_params()
        self.substeps  # physics_rate must be a multiple of control_rate (ConfigError otherwise)
        return self

    def load(self) -> "IiwaPickPlace":
        self.validate_params()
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
        return {"demo_file": self.demo_file or f"tasks/iiwa/data/{DEMO_FILE}",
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
                                   "obstacle_points": "map voxels with centre within radius + margin",
                                   "sum": self.modulation_.summed_by()}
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
        c, d, norm, speed, half = self._pass_geometry()
        s = min(max(speed * (t - crossing_time), -half), half)  # clip to the pass
        return c + s * d / norm

    def _pass_geometry(self) -> tuple:
        """The moving obstacle's pass as numbers, worked out once per parameter set (this runs
        every control step): centre (3,), direction (3,), its norm, speed, half the travel."""
        params = (tuple(self.moving_center), tuple(self.obstacle_direction),
                  self.obstacle_speed, self.obstacle_travel)
        cached = getattr(self, "_pass_cache", None)
        if cached is None or cached[0] != params:
            d = np.asarray(self.obstacle_direction, float)
            cached = (params, (np.asarray(self.moving_center, float), d, float(np.linalg.norm(d)),
                               float(self.obstacle_speed), 0.5 * float(self.obstacle_travel)))
            self._pass_cache = cached
        return cached[1]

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
        and the obstacle (:func:`.episode.demo_obstacle_clearance`)."""
        return episode.demo_obstacle_clearance(self, seed)

    def run_episode(self, models: dict, start_q: np.ndarray, *,
                    crossing_time: float = 0.0) -> tuple[dict, dict]:
        """Run one episode; return (per-episode values, recorded arrays) (:func:`.episode.run_episode`)."""
        return episode.run_episode(self, models, start_q, crossing_time=crossing_time)
