"""The iiwa task's demonstrations: how they are made, stored and read.

Demonstrations stand in for the paper's teleoperator: inverse kinematics on
tool-point waypoints (relative to the cube and the tray), joined by quintic
segments (at rest at both ends, heuristic via velocities, zero acceleration at
the vias), sampled at 50 Hz and checked collision-free against the table, the
tray and (before the grasp) the cube. Variation 0 is the nominal
demonstration; variations 1.. jitter the intermediate waypoints and the pace
(seeded). The grasp and place configurations are shared by all variations, so
each field has one goal.

They are stored in ``data/iiwa_demos_v1.npz`` next to this module
(:func:`read_demo_file`); :func:`generate_demonstrations` reproduces that file
(``tests/test_iiwa.py`` checks it) and :func:`write_demo_file` rewrites it.
"""

from __future__ import annotations

import hashlib
import json
import math
from importlib import resources
from pathlib import Path

import numpy as np

from .kinematics import solve_ik
from .scene import (CUBE_POSITION, HOME, TOOL_DOWN, TOOL_LINK, TOOL_OFFSET, TRAY_POSITION, Scene,
                    iiwa_chain, tool_points)

#: tool-point waypoints relative to the cube / tray centre, m
PICK_WAYPOINTS = (("pre_grasp", "cube", (0.0, 0.0, 0.15)), ("grasp", "cube", (0.0, 0.0, 0.0)))
PLACE_WAYPOINTS = (("lift", "cube", (0.0, 0.0, 0.2)), ("above_tray", "tray", (0.0, 0.0, 0.25)),
                   ("place", "tray", (0.0, 0.0, 0.12)))

#: the packaged demonstrations, in this package's ``data/`` folder
DEMO_FILE = "iiwa_demos_v1.npz"
DEMO_GENERATOR = {"version": 1, "dt": 0.02, "nominal_speed": 0.25, "min_segment": 2.0,
                  "n_variations": 3, "seed": 20190101, "waypoint_jitter": 0.03,
                  "pace_jitter": 0.15, "min_clearance": 0.01}
#: the two fields of the task, in episode order
PHASES = ("pick", "place")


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
        scene = Scene.load(cid, obstacle_radius=None)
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
    """Arrays of a demonstration file (default: the packaged ``data/iiwa_demos_v1.npz``)."""
    if path is None:
        with resources.as_file(resources.files(__package__) / "data" / DEMO_FILE) as p:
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
