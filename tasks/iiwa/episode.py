"""One episode of the iiwa task: the control loop, the brake and the stop rules.

:func:`run_episode` connects its own headless pybullet client (disconnected on
every exit path), resets the arm to the start configuration and runs the pick
field, then the place field, at the task's control rate:

- each control step reads the measured joint state, moves the obstacle (if
  any) and measures the arm's clearance to it;
- the emergency brake ends the episode when a joint comes within
  ``brake_margin`` rad of a limit (pybullet's limits are soft);
- a phase stops when the joint-speed norm falls below ``stop_speed``, but not
  before ``stop_gate`` seconds into it (the demonstrations start at rest), and
  is cut after ``max_duration_factor`` times its demonstration's duration;
- otherwise the command is the field's velocity at the measured state (plus
  the obstacle modulation, :mod:`.modulation`), clipped to the joint speed
  limits; a non-finite command ends the episode;
- the physics then runs ``physics_rate / control_rate`` substeps.

A pick phase that stops with the tool point within ``grasp_tolerance`` of the
cube grasps it (a virtual gripper: a fixed constraint to the flange); after the
place phase the cube is released and left to settle for ``settle_time``.

The functions take the loaded :class:`~.task.IiwaPickPlace` whose settings they
use; the task's methods of the same names call them.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np

from lfdbench import LfdBenchError

from .demos import PHASES
from .scene import CUBE_POSITION, Scene, tool_points

if TYPE_CHECKING:
    from .task import IiwaPickPlace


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


def run_episode(task: "IiwaPickPlace", models: dict, start_q: np.ndarray, *,
                crossing_time: float = 0.0) -> tuple[dict, dict]:
    """Run one episode; return (per-episode values, recorded arrays).

    The pybullet client is connected here and disconnected on every exit path.
    """
    import pybullet as pb

    task._check_loaded()
    dt = 1.0 / int(task.control_rate)
    substeps = task.substeps
    physics_dt = 1.0 / int(task.physics_rate)
    lower, upper = task.chain_.lower, task.chain_.upper
    vmax = task.speed_limits_
    vmin = -vmax
    brake_margin, stop_gate = float(task.brake_margin), float(task.stop_gate)
    stop_speed = float(task.stop_speed)
    modulation = task.modulation_
    radius = float(task.obstacle_radius) + float(task.modulation_margin)
    t_wall = time.perf_counter()
    cid = pb.connect(pb.DIRECT)
    if cid < 0:
        raise LfdBenchError("pybullet could not connect a DIRECT client")
    try:
        scene = Scene.load(cid, obstacle_radius=float(task.obstacle_radius) if task.has_obstacle else None,
                            physics_dt=physics_dt)
        kw = {"physicsClientId": cid}
        physics_dt_set = pb.getPhysicsEngineParameters(**kw)["fixedTimeStep"]
        scene.reset_arm(start_q)
        joints = scene.joints
        forces = task.chain_.effort_limits.tolist()
        rec_t, rec_q, rec_qd, rec_cmd, rec_phase, rec_obs = [], [], [], [], [], []
        ticks = 0  # control steps so far; times are ticks * dt (no accumulated rounding)
        t = 0.0
        physics_steps = 0
        phase_info = []
        brake_joint = brake_time = None
        collided_with: dict[str, float] = {}
        min_clear = math.inf
        placed = None  # where the obstacle body stands (None: not placed yet)
        names = {scene.table: "table", scene.tray: "tray", scene.cube: "cube"}
        status = "running"
        for p_index, phase in enumerate(PHASES):
            model = models[phase]
            q_state = np.array([s[0] for s in pb.getJointStates(scene.arm, joints, **kw)])
            policy = _FieldPolicy(model, q_state, task.goals_[phase], task.max_durations_[phase], dt)
            phase_start = ticks
            t_phase = 0.0
            end = None
            while end is None:
                states = pb.getJointStates(scene.arm, joints, **kw)
                q = np.array([s[0] for s in states])
                qd = np.array([s[1] for s in states])
                obstacle_c = None
                if scene.obstacle is not None:
                    obstacle_c = task.obstacle_center_at(t, crossing_time)
                    where = tuple(obstacle_c.tolist())
                    if where != placed:  # a static obstacle, or a moving one at rest, stays put
                        pb.resetBasePositionAndOrientation(scene.obstacle, where, (0, 0, 0, 1), **kw)
                        placed = where
                    pb.performCollisionDetection(**kw)
                    # only a new minimum (or a first touch, below 0) changes what is recorded, so
                    # links farther than that need no distance computation
                    clear = scene.clearance(scene.obstacle, min(2.0, max(min_clear, 0.0)))
                    min_clear = min(min_clear, clear)
                    if clear < 0 and "obstacle" not in collided_with:
                        collided_with["obstacle"] = t
                # emergency brake: the arm's own soft limits are not enough
                room = np.minimum(q - lower, upper - q)
                if room.min() < brake_margin:
                    j = int(np.argmin(room - brake_margin))
                    brake_joint, brake_time = j + 1, t
                    end = "brake"
                elif t_phase >= stop_gate and math.sqrt(qd.dot(qd)) < stop_speed:  # = norm(qd)
                    end = "stopped"
                elif t_phase >= task.max_durations_[phase]:
                    end = "timeout"
                cmd = np.zeros(7)
                if end is None:
                    v = policy(q, t_phase)
                    if modulation is not None:
                        v = modulation(v, q, modulation.voxels_of_ball(obstacle_c, radius))
                    if not np.all(np.isfinite(v)):
                        end = "nonfinite"
                    else:
                        cmd = np.minimum(np.maximum(v, vmin), vmax)  # = clip, v being finite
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
            error = float(np.linalg.norm(q - task.goals_[phase]))
            info = {"phase": phase, "end": end, "duration": t_phase, "final_error": error,
                    "converged": end == "stopped" and error <= float(task.goal_tolerance)}
            if phase == "pick":
                tool = tool_points(q)[0]
                info["grasped"] = bool(end == "stopped" and np.linalg.norm(tool - np.array(CUBE_POSITION))
                                       <= float(task.grasp_tolerance))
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
            for _ in range(int(round(float(task.settle_time) * int(task.physics_rate)))):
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
    dev = deviation(task, rec)
    success = status == "success" and brake_joint is None
    at_goal = len(phase_info) == len(PHASES) and all(pi["converged"] for pi in phase_info)
    ep = {"status": status, "success": bool(success), "at_goal": bool(at_goal),
          "start_q": np.asarray(start_q).tolist(),
          "phases": phase_info, "brake_joint": brake_joint,
          "brake_joint_name": None if brake_joint is None else task.chain_.joint_names[brake_joint - 1],
          "brake_time": brake_time, "collided": bool(collided_with),
          "collisions": collided_with,
          "min_obstacle_clearance": None if scene.obstacle is None else float(min_clear),
          "completion_time": float(t) if success else None, "duration": float(t),
          "cube_in_tray": bool(cube_in_tray), "control_steps": ticks,
          "physics_steps": physics_steps, "physics_dt": physics_dt_set,
          "crossing_time": crossing_time if task.condition == "obstacle_moving" else None,
          "wall_time": time.perf_counter() - t_wall, **dev}
    return ep, rec


def deviation(task: "IiwaPickPlace", rec: dict) -> dict:
    """Nearest-sample distances of the executed path to the phase's demonstrations."""
    from scipy.spatial import cKDTree

    joint, tool = [], []
    for p_index, phase in enumerate(PHASES):
        sel = rec["phase"] == p_index
        if not np.any(sel):
            continue
        demo_q = np.concatenate(task.demo_q_[phase])
        joint.append(cKDTree(demo_q).query(rec["q"][sel])[0])
        tool.append(cKDTree(tool_points(demo_q)).query(rec["tool"][sel])[0])
    joint, tool = np.concatenate(joint), np.concatenate(tool)
    return {"mean_joint_deviation": float(joint.mean()), "max_joint_deviation": float(joint.max()),
            "mean_tool_deviation": float(tool.mean()), "max_tool_deviation": float(tool.max())}


def demo_obstacle_clearance(task: "IiwaPickPlace", seed: int = 0) -> list[float]:
    """Per episode, the smallest distance (m) between the nominal place demonstration's arm
    and the obstacle, shape (n_episodes,).

    Negative: replaying the demonstration would hit the obstacle. For the
    moving obstacle each episode has its own crossing time; the
    demonstration is replayed from when the place phase would start.
    """
    import pybullet as pb

    q = task.demo_q_["place"][0]
    t = task.demos_["place"][0].t + task.demos_["pick"][0].duration
    moving = task.condition == "obstacle_moving"
    # a static sphere makes every episode the same: compute it once
    crossings = task.crossing_times(seed) if moving else [0.0]
    cid = pb.connect(pb.DIRECT)
    try:
        scene = Scene.load(cid, obstacle_radius=float(task.obstacle_radius))
        out = []
        for crossing in crossings:
            best = math.inf
            for qk, tk in zip(q, t):
                scene.reset_arm(qk)
                pb.resetBasePositionAndOrientation(
                    scene.obstacle, task.obstacle_center_at(tk, float(crossing)), (0, 0, 0, 1),
                    physicsClientId=cid)
                # as in the episode: distances below the smallest so far are all that can count
                best = min(best, scene.clearance(scene.obstacle, min(2.0, max(best, 0.0))))
            out.append(float(best))
    finally:
        pb.disconnect(cid)
    return out if moving else out * int(task.n_episodes)
