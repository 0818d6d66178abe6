"""Kinematics of serial arms from their URDF, in numpy.

Everything here is generic over serial URDF chains (revolute and fixed joints
along one path from the root link); the iiwa task is its one user.

- :class:`SerialChain` reads a URDF and evaluates forward kinematics for a batch
  of configurations at once in numpy (checked against pybullet to 1e-6 m in
  ``tests/test_iiwa.py``, :func:`pybullet_fk_error`). Link frames are the URDF
  link frames, not pybullet's centre-of-mass frames.
- :func:`link_volume_points` samples points inside and on each link's collision
  geometry, in link frames (what the IK map voxelises, :mod:`.ikmap`).
  pybullet collides a moving body's mesh through its convex hull, so the
  points fill the convex hull of the mesh vertices.
- :func:`solve_ik` solves inverse kinematics for one tool pose by bounded
  least squares (scipy), deterministically.
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np


# --------------------------------------------------------------------------
# small rotation helpers
# --------------------------------------------------------------------------
def rpy_to_matrix(rpy: Sequence[float]) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) to a rotation matrix, shape (3, 3)."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def axis_angle_matrices(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rotations about one unit axis by many angles (Rodrigues), shape (n, 3, 3)."""
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    angles = np.asarray(angles, float)
    s = np.sin(angles)[:, None, None]
    c = np.cos(angles)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def quaternion_to_matrix(quat: Sequence[float]) -> np.ndarray:
    """pybullet quaternion (x, y, z, w) to a rotation matrix, shape (3, 3)."""
    x, y, z, w = (float(a) for a in quat)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def rotation_error(r_current: np.ndarray, r_target: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, rad) taking ``r_current`` to ``r_target``, shape (3,)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(r_target @ r_current.T).as_rotvec()


# --------------------------------------------------------------------------
# meshes
# --------------------------------------------------------------------------
def pybullet_fk_error(chain, q: np.ndarray, urdf_path) -> tuple[float, float]:
    """Largest differences between ``chain.link_frames`` and pybullet's link frames.

    Parameters
    ----------
    chain : SerialChain
    q : ndarray, shape (n_configs, n_joints)
    urdf_path : path of the URDF pybullet loads (the one ``chain`` was read from)

    Returns
    -------
    (position error in m, rotation-matrix entry error), both maxima over every
    configuration and link.
    """
    import pybullet as pb

    frames = chain.link_frames(q)
    n_joints = q.shape[1]
    cid = pb.connect(pb.DIRECT)
    try:
        arm = pb.loadURDF(str(urdf_path), useFixedBase=True, physicsClientId=cid)
        pos = rot = 0.0
        for k, qk in enumerate(q):
            for j in range(n_joints):
                pb.resetJointState(arm, j, qk[j], physicsClientId=cid)
            for j in range(n_joints):
                s = pb.getLinkState(arm, j, computeForwardKinematics=True, physicsClientId=cid)
                pos = max(pos, float(np.abs(np.array(s[4]) - frames[k, j + 1, :3, 3]).max()))
                rot = max(rot, float(np.abs(quaternion_to_matrix(s[5])
                                            - frames[k, j + 1, :3, :3]).max()))
    finally:
        pb.disconnect(cid)
    return pos, rot


def read_stl_vertices(path) -> np.ndarray:
    """Vertices of an STL mesh (binary or ASCII), shape (n_triangles * 3, 3)."""
    data = Path(path).read_bytes()
    if len(data) >= 84:
        n_tri = int(np.frombuffer(data, "<u4", 1, 80)[0])
        if 84 + 50 * n_tri == len(data):
            rec = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            return np.frombuffer(data, rec, n_tri, 84)["v"].reshape(-1, 3).astype(float)
    verts = [line.split()[1:4] for line in data.decode("ascii", "replace").splitlines()
             if line.strip().startswith("vertex")]
    if not verts:
        raise ValueError(f"{path}: not a readable STL file")
    return np.array(verts, dtype=float)


# --------------------------------------------------------------------------
# the chain
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Collision:
    """One collision element of a link: a mesh (vertices in link frame) or a primitive."""

    link: str
    vertices: np.ndarray  # (n_vertices, 3) in the link frame (origin and scale applied)
    source: str  # mesh path or primitive description


@dataclass
class SerialChain:
    """A serial arm read from a URDF.

    Attributes
    ----------
    link_names : list of str, length n_joints + 1
        ``link_names[0]`` is the root (fixed base); ``link_names[i]`` is the
        child of movable joint ``i`` (1-based), after any fixed joints.
    joint_names : list of str, length n_joints
    lower, upper, velocity_limits, effort_limits : ndarray, shape (n_joints,)
    collisions : list of Collision
    """

    link_names: list
    joint_names: list
    lower: np.ndarray
    upper: np.ndarray
    velocity_limits: np.ndarray
    effort_limits: np.ndarray
    collisions: list
    urdf_path: str
    # fixed transform before each movable joint, shape (n_joints, 4, 4), and its axis
    _origins: np.ndarray = field(repr=False, default=None)
    _axes: np.ndarray = field(repr=False, default=None)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @classmethod
    def from_urdf(cls, path) -> "SerialChain":
        """Read a serial chain (revolute, continuous and fixed joints) from a URDF file."""
        path = Path(path)
        root = ET.parse(path).getroot()
        joints = {j.get("name"): j for j in root.findall("joint")}
        child_of = {j.find("parent").get("link"): j for j in joints.values()}
        parents = {j.find("child").get("link") for j in joints.values()}
        roots = [lk.get("name") for lk in root.findall("link") if lk.get("name") not in parents]
        if len(roots) != 1:
            raise ValueError(f"{path}: expected one root link, found {roots}")
        link = roots[0]
        link_names, joint_names, origins, axes = [link], [], [], []
        lower, upper, vel, eff = [], [], [], []
        # every link on the chain -> (index of the movable link carrying it, its frame there)
        carrier = {link: (0, np.eye(4))}
        pending = np.eye(4)  # fixed joints since the last movable one
        while link in child_of:
            j = child_of[link]
            t = _origin_matrix(j)
            child = j.find("child").get("link")
            kind = j.get("type")
            if kind == "fixed":
                pending = pending @ t
                carrier[child] = (len(link_names) - 1, pending.copy())
                link = child
                continue
            if kind not in ("revolute", "continuous"):
                raise ValueError(f"{path}: joint {j.get('name')!r} of type {kind!r} is not supported")
            origins.append(pending @ t)
            pending = np.eye(4)
            ax = j.find("axis")
            axes.append([float(v) for v in (ax.get("xyz") if ax is not None else "1 0 0").split()])
            lim = j.find("limit")
            lo = float(lim.get("lower", -np.pi)) if lim is not None else -np.pi
            hi = float(lim.get("upper", np.pi)) if lim is not None else np.pi
            if kind == "continuous":
                lo, hi = -np.inf, np.inf
            lower.append(lo)
            upper.append(hi)
            vel.append(float(lim.get("velocity", np.inf)) if lim is not None else np.inf)
            eff.append(float(lim.get("effort", np.inf)) if lim is not None else np.inf)
            joint_names.append(j.get("name"))
            link_names.append(child)
            carrier[child] = (len(link_names) - 1, np.eye(4))
            link = child
        collisions = []
        for lk in root.findall("link"):
            if lk.get("name") not in carrier:
                continue
            index, to_carrier = carrier[lk.get("name")]
            for col in lk.findall("collision"):
                verts, source = _collision_vertices(col, path.parent)
                if verts is not None:
                    verts = verts @ to_carrier[:3, :3].T + to_carrier[:3, 3]
                    collisions.append(Collision(link_names[index], verts, source))
        return cls(link_names, joint_names, np.array(lower), np.array(upper), np.array(vel),
                   np.array(eff), collisions, str(path), np.array(origins), np.array(axes))

    # -- forward kinematics ---------------------------------------------------
    def link_frames(self, q: np.ndarray) -> np.ndarray:
        """Frames of all links in the root frame.

        Parameters
        ----------
        q : ndarray, shape (n_configs, n_joints) or (n_joints,)

        Returns
        -------
        ndarray, shape (n_configs, n_joints + 1, 4, 4)
            Homogeneous transforms; index 0 is the root (identity).
        """
        q = np.atleast_2d(np.asarray(q, float))
        n = q.shape[0]
        frames = np.empty((n, self.n_joints + 1, 4, 4))
        frames[:, 0] = np.eye(4)
        current = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
        joint_tf = np.zeros((n, 4, 4))
        joint_tf[:, 3, 3] = 1.0
        for i in range(self.n_joints):
            joint_tf[:, :3, :3] = axis_angle_matrices(self._axes[i], q[:, i])
            current = current @ self._origins[i] @ joint_tf
            frames[:, i + 1] = current
        return frames

    def point_on_link(self, q: np.ndarray, link: int, offset: Sequence[float]) -> np.ndarray:
        """World position of a point fixed to ``link`` (index into link_names), shape (n_configs, 3)."""
        f = self.link_frames(q)[:, link]
        return f[:, :3, :3] @ np.asarray(offset, float) + f[:, :3, 3]

    def content_hash(self) -> str:
        """sha256 of the URDF and every mesh it names (for cache keys)."""
        h = hashlib.sha256(Path(self.urdf_path).read_bytes())
        for col in self.collisions:
            if Path(col.source).is_file():
                h.update(Path(col.source).read_bytes())
            else:
                h.update(col.source.encode())
        return h.hexdigest()


def _origin_matrix(element) -> np.ndarray:
    """The 4x4 transform of an element's URDF <origin> (identity if absent)."""
    t = np.eye(4)
    o = element.find("origin")
    if o is not None:
        t[:3, :3] = rpy_to_matrix([float(v) for v in o.get("rpy", "0 0 0").split()])
        t[:3, 3] = [float(v) for v in o.get("xyz", "0 0 0").split()]
    return t


def _collision_vertices(col, base_dir: Path):
    """Vertices of one URDF <collision> in its link frame, and a description."""
    t = _origin_matrix(col)
    geom = col.find("geometry")
    mesh, box = geom.find("mesh"), geom.find("box")
    if mesh is not None:
        source = str((base_dir / mesh.get("filename")).resolve())
        if not source.lower().endswith(".stl"):
            raise ValueError(f"collision mesh {source}: only STL meshes are supported")
        verts = read_stl_vertices(source) * np.array([float(s) for s in mesh.get("scale", "1 1 1").split()])
    elif box is not None:
        size = np.array([float(s) for s in box.get("size").split()])
        corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
        verts = corners * size / 2
        source = f"box {size.tolist()}"
    else:  # spheres and cylinders do not occur on the arms we use
        return None, None
    return verts @ t[:3, :3].T + t[:3, 3], source


# --------------------------------------------------------------------------
# link volumes
# --------------------------------------------------------------------------
def link_volume_points(chain: SerialChain, spacing: float, *, links: Sequence[int] | None = None,
                       seed: int = 0, min_surface: int = 100) -> list[np.ndarray]:
    """Points filling each link's collision geometry, in link frames.

    pybullet collides moving meshes through their convex hulls, so each
    collision element is filled as its convex hull: a cubic lattice of the
    given spacing inside the hull, points spread on the hull's faces at about
    one per ``spacing**2`` (at least ``min_surface``; seeded, so the result is
    reproducible), and the hull's extreme vertices along the 26 lattice
    directions.

    Parameters
    ----------
    chain : SerialChain
    spacing : float
        Lattice spacing in metres.
    links : sequence of int, optional
        Indices into ``chain.link_names`` (default: all).

    Returns
    -------
    list of ndarray, one per link of ``chain.link_names``, each shape (n_points_i, 3)
        (empty arrays for links not asked for or without collision geometry).
    """
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(seed)
    wanted = set(range(len(chain.link_names)) if links is None else links)
    out = [np.empty((0, 3)) for _ in chain.link_names]
    for col in chain.collisions:
        li = chain.link_names.index(col.link)
        if li not in wanted:
            continue
        hull = ConvexHull(np.unique(col.vertices.round(9), axis=0))
        lo, hi = hull.points[hull.vertices].min(0), hull.points[hull.vertices].max(0)
        axes = [np.arange(lo[k] + spacing / 2, hi[k], spacing) for k in range(3)]
        grid = np.array(np.meshgrid(*axes, indexing="ij")).reshape(3, -1).T
        inside = np.all(grid @ hull.equations[:, :3].T + hull.equations[:, 3] <= 1e-9, axis=1)
        tri = hull.points[hull.simplices]  # (n_faces, 3, 3)
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        n_surface = max(int(np.ceil(area.sum() / spacing ** 2)), min_surface)
        face = rng.choice(len(tri), size=n_surface, p=area / area.sum())
        u, v = rng.random(n_surface), rng.random(n_surface)
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        t = tri[face]
        surface = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
        # the hull's extreme points along the 26 lattice directions pin down its extent
        dirs = np.array([d for d in np.ndindex(3, 3, 3) if d != (1, 1, 1)], float) - 1
        verts = hull.points[hull.vertices]
        extremes = np.unique(verts[np.argmax(verts @ dirs.T, axis=0)], axis=0)
        out[li] = np.vstack([out[li], grid[inside], surface, extremes])
    return out


# --------------------------------------------------------------------------
# inverse kinematics for single poses (demonstration waypoints)
# --------------------------------------------------------------------------
def solve_ik(chain: SerialChain, position: Sequence[float], rotation: np.ndarray | None,
             q_init: Sequence[float], *, tool_link: int = -1, tool_offset=(0, 0, 0),
             q_rest: Sequence[float] | None = None, rest_weight: float = 1e-3,
             orientation_weight: float = 0.3, limit_margin: float = 0.1,
             tol: float = 1e-6) -> np.ndarray:
    """Joint configuration placing a tool point at ``position`` with ``rotation``.

    Bounded least squares (scipy's trust-region reflective) on the position
    error (m), the orientation error (rad, weighted) and a small pull towards
    ``q_rest`` that picks one solution of the redundant arm. Deterministic.

    Parameters
    ----------
    position : array-like, shape (3,)
    rotation : ndarray, shape (3, 3), optional
        Target orientation of the tool link; None to leave it free.
    q_init : array-like, shape (n_joints,)
    tool_link : int
        Index into ``chain.link_names`` (default the last link).
    limit_margin : float
        Solutions stay this far (rad) inside the joint limits.

    Returns
    -------
    ndarray, shape (n_joints,)

    Raises
    ------
    RuntimeError
        If the pose is not reached within 1 mm / 0.01 rad.
    """
    from scipy.optimize import least_squares

    tool_link = tool_link % len(chain.link_names)
    position = np.asarray(position, float)
    q_rest = np.asarray(q_init if q_rest is None else q_rest, float)
    offset = np.asarray(tool_offset, float)

    def residual(q, weight):
        f = chain.link_frames(q)[0, tool_link]
        res = [f[:3, :3] @ offset + f[:3, 3] - position]
        if rotation is not None:
            res.append(orientation_weight * rotation_error(f[:3, :3], rotation))
        res.append(np.sqrt(weight) * (q - q_rest))
        return np.concatenate(res)

    lo, hi = chain.lower + limit_margin, chain.upper - limit_margin
    q = np.clip(np.asarray(q_init, float), lo + 1e-9, hi - 1e-9)
    # first pick the solution near q_rest, then polish the pose with a vanishing pull
    for weight in (rest_weight, rest_weight * 1e-6):
        q = least_squares(residual, q, args=(weight,), bounds=(lo, hi), xtol=tol * 1e-3,
                          ftol=tol * 1e-3, gtol=tol * 1e-3, max_nfev=2000).x
    f = chain.link_frames(q)[0, tool_link]
    pos_err = np.linalg.norm(f[:3, :3] @ offset + f[:3, 3] - position)
    rot_err = 0.0 if rotation is None else np.linalg.norm(rotation_error(f[:3, :3], rotation))
    if pos_err > 1e-3 or rot_err > 1e-2:
        raise RuntimeError(f"IK did not reach the pose: position error {pos_err:.3g} m, "
                           f"orientation error {rot_err:.3g} rad")
    return q
