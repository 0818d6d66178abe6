"""The pybullet world of the iiwa task: robot, table, cube, tray and obstacle.

The world frame is the robot's base frame; the table top is z = 0. Bodies come
from ``pybullet_data``: ``kuka_iiwa/model.urdf`` (the arm, fixed base),
``table/table.urdf``, ``cube_small.urdf`` and ``tray/traybox.urdf`` (scaled by
:data:`TRAY_SCALE`). An obstacle is a kinematic sphere that takes part in no
contact: touching it is measured (closest points), never simulated.

:func:`iiwa_chain` reads the same URDF into a numpy kinematic chain
(:mod:`.kinematics`) for forward kinematics without a pybullet client.
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from .kinematics import SerialChain

#: start configuration of every episode (before start noise), rad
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


def data_path(name: str) -> Path:
    """Path of a file shipped by ``pybullet_data`` (URDFs and meshes)."""
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / name


@lru_cache(maxsize=1)
def iiwa_chain() -> SerialChain:
    """The arm's kinematic chain (numpy forward kinematics)."""
    return SerialChain.from_urdf(data_path("kuka_iiwa/model.urdf"))


def tool_points(q: np.ndarray) -> np.ndarray:
    """Tool-point positions for configurations, shape (n, 7) -> (n, 3)."""
    return iiwa_chain().point_on_link(np.atleast_2d(q), TOOL_LINK, TOOL_OFFSET)


class Scene:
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
        # headless: the visual meshes are never drawn, and parsing them is most of loading the
        # table (they take no part in contact or dynamics)
        flags = pb.URDF_IGNORE_VISUAL_SHAPES
        table = pb.loadURDF(str(data_path("table/table.urdf")), TABLE_POSITION, useFixedBase=True,
                            flags=flags, **kw)
        tray = pb.loadURDF(str(data_path("tray/traybox.urdf")), TRAY_POSITION, useFixedBase=True,
                           globalScaling=TRAY_SCALE, flags=flags, **kw)
        cube = pb.loadURDF(str(data_path("cube_small.urdf")), CUBE_POSITION, flags=flags, **kw)
        arm = pb.loadURDF(str(data_path("kuka_iiwa/model.urdf")), (0, 0, 0), useFixedBase=True,
                          flags=flags, **kw)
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
