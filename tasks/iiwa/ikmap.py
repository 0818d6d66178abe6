"""The seed paper's set-valued map IK: Cartesian voxel -> joint configurations.

:class:`IKMap` maps each Cartesian voxel to every configuration of a published
joint grid (:class:`JointGrid`) in which some link of the arm occupies that
voxel. :func:`build_ik_map` inverts forward kinematics over the grid;
:func:`load_or_build_ik_map` builds the map once and caches it on disk under
a content key (:func:`ik_map_key`, folder :func:`cache_dir`); later runs
load it from there, memory-mapped.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from lfdbench import progress_bar

from .kinematics import SerialChain, link_volume_points

#: bump when the map's construction changes in a way that changes its content
IK_MAP_FORMAT = 2


@dataclass(frozen=True)
class JointGrid:
    """A regular grid over some joints, the others held at fixed values.

    Attributes
    ----------
    step : float
        Grid step in rad for the sampled joints.
    sampled : tuple of int
        0-based indices of the sampled joints.
    fixed : tuple of float, length n_joints
        Values of the joints that are not sampled (entries of sampled joints ignored).
    lower, upper : tuple of float
        Joint limits; each sampled joint takes the values
        ``lower + margin + k * step`` up to ``upper - margin``, centred in that range.
    margin : float
        Distance kept from the limits (rad).
    """

    step: float
    sampled: tuple
    fixed: tuple
    lower: tuple
    upper: tuple
    margin: float = 0.0

    def values(self, joint: int) -> np.ndarray:
        """Grid values of one joint, shape (n_values,)."""
        if joint not in self.sampled:
            return np.array([self.fixed[joint]], float)
        lo, hi = self.lower[joint] + self.margin, self.upper[joint] - self.margin
        n = int(np.floor((hi - lo) / self.step + 1e-9)) + 1
        start = lo + 0.5 * ((hi - lo) - (n - 1) * self.step)
        return start + self.step * np.arange(n)

    @property
    def shape(self) -> tuple:
        return tuple(len(self.values(j)) for j in range(len(self.fixed)))

    @property
    def n_configs(self) -> int:
        return int(np.prod(self.shape))

    def configs(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Configurations ``start:stop`` in C order, shape (n, n_joints)."""
        stop = self.n_configs if stop is None else min(stop, self.n_configs)
        return self.configs_at(np.arange(start, stop))

    def configs_at(self, index: np.ndarray) -> np.ndarray:
        """Configurations with the given flat (C order) indices, shape (n, n_joints)."""
        idx = np.unravel_index(np.asarray(index, np.int64), self.shape)
        return np.stack([self.values(j)[idx[j]] for j in range(len(self.fixed))], axis=1)

    def as_dict(self) -> dict:
        return {"step": self.step, "sampled_joints_1based": [j + 1 for j in self.sampled],
                "fixed": list(self.fixed), "margin": self.margin,
                "values_per_joint": list(self.shape), "n_configs": self.n_configs}


@dataclass
class IKMap:
    """Set-valued map from Cartesian voxels to joint configurations.

    ``configs[indices[indptr[v]:indptr[v + 1]]]`` are all grid configurations
    in which some mapped link occupies voxel ``v`` (flat index into ``shape``;
    voxel (i, j, k) spans ``origin + voxel_size * [i, i+1) x ...``).

    Attributes
    ----------
    configs : ndarray, shape (n_configs, n_joints), float32
    sampled : ndarray of int
        Joints the grid varies; the others were held fixed, so the map says
        nothing about them (the modulation ignores those coordinates).
    indptr : ndarray, shape (n_voxels + 1,), int64
    indices : ndarray, shape (n_entries,), int32
    origin : ndarray, shape (3,)
    voxel_size : float
    shape : tuple of 3 int
    info : dict
        How it was built (grid, links, timings, memory), JSON-serialisable.
    """

    configs: np.ndarray
    sampled: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    origin: np.ndarray
    voxel_size: float
    shape: tuple
    info: dict = field(default_factory=dict)

    def voxel_of(self, points: np.ndarray) -> np.ndarray:
        """Flat voxel index of each point, -1 outside the map, shape (n_points,)."""
        ijk = np.floor((np.atleast_2d(points) - self.origin) / self.voxel_size).astype(np.int64)
        ok = np.all((ijk >= 0) & (ijk < np.array(self.shape)), axis=1)
        flat = np.full(len(ijk), -1, np.int64)
        flat[ok] = np.ravel_multi_index(ijk[ok].T, self.shape)
        return flat

    def voxel_centers(self, flat: np.ndarray) -> np.ndarray:
        """Centres of voxels given by flat index, shape (n, 3)."""
        ijk = np.array(np.unravel_index(np.asarray(flat, np.int64), self.shape)).T
        return self.origin + (ijk + 0.5) * self.voxel_size

    def voxels_in_ball(self, center: Sequence[float], radius: float) -> np.ndarray:
        """Flat indices of voxels whose centre lies within ``radius`` of ``center``."""
        center = np.asarray(center, float)
        lo = np.floor((center - radius - self.origin) / self.voxel_size).astype(int)
        hi = np.floor((center + radius - self.origin) / self.voxel_size).astype(int)
        lo, hi = np.maximum(lo, 0), np.minimum(hi, np.array(self.shape) - 1)
        if np.any(hi < lo):
            return np.empty(0, np.int64)
        # the box's distances axis by axis, added as norm(centres - center, axis=1) adds the
        # squares ((x^2 + y^2) + z^2): the same voxels as from a grid of index triples, in the
        # same order, with fewer numpy calls (a moving obstacle asks every few control steps)
        axes = [np.arange(a, b + 1) for a, b in zip(lo, hi)]
        sq = [(o + (ax + 0.5) * self.voxel_size - c) ** 2
              for ax, o, c in zip(axes, self.origin, center)]
        dist = np.sqrt((sq[0][:, None, None] + sq[1][None, :, None]) + sq[2][None, None, :])
        i, j, k = np.nonzero(dist <= radius)  # C order, as the grid's rows were
        return np.ravel_multi_index((i + lo[0], j + lo[1], k + lo[2]), self.shape)

    def config_ids(self, voxels: np.ndarray) -> np.ndarray:
        """Configuration indices of the given voxels, concatenated (repeats kept)."""
        voxels = np.asarray(voxels, np.int64)
        voxels = voxels[voxels >= 0]
        if voxels.size == 0:
            return np.empty(0, np.int64)
        starts, stops = self.indptr[voxels], self.indptr[voxels + 1]
        lengths = stops - starts
        total = int(lengths.sum())
        if total == 0:
            return np.empty(0, np.int64)
        # one vectorised gather of all the slices
        offsets = np.repeat(starts - np.cumsum(lengths) + lengths, lengths)
        return self.indices[np.arange(total) + offsets].astype(np.int64)

    @property
    def n_configs(self) -> int:
        return len(self.configs)

    @property
    def nbytes(self) -> int:
        return int(self.configs.nbytes + self.indptr.nbytes + self.indices.nbytes)

    # -- storage --------------------------------------------------------------
    def save(self, folder) -> Path:
        """Write to ``folder`` (created atomically via a temporary sibling)."""
        folder = Path(folder)
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=folder.parent))
        try:
            for key in ("configs", "sampled", "indptr", "indices", "origin"):
                np.save(tmp / f"{key}.npy", getattr(self, key))
            meta = {"voxel_size": self.voxel_size, "shape": list(self.shape), "info": self.info,
                    "format": IK_MAP_FORMAT}
            (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
            if folder.exists():
                shutil.rmtree(folder)
            os.replace(tmp, folder)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return folder

    @classmethod
    def load(cls, folder, *, mmap: bool = True) -> "IKMap":
        folder = Path(folder)
        meta = json.loads((folder / "meta.json").read_text())
        mode = "r" if mmap else None
        # plain ndarray views of the memory maps: np.memmap indexing is slow
        arrays = {key: np.load(folder / f"{key}.npy", mmap_mode=mode).view(np.ndarray)
                  for key in ("configs", "sampled", "indptr", "indices", "origin")}
        return cls(arrays["configs"], np.asarray(arrays["sampled"]), arrays["indptr"],
                   arrays["indices"], np.asarray(arrays["origin"]), float(meta["voxel_size"]),
                   tuple(meta["shape"]), meta.get("info", {}))


def build_ik_map(chain: SerialChain, grid: JointGrid, link_points: Sequence[np.ndarray], *,
                 voxel_size: float, chunk: int = 2000, workers: int | None = None,
                 note: str | None = None) -> IKMap:
    """Invert forward kinematics over a joint grid into voxel -> configurations.

    For every grid configuration, the link points are moved by forward
    kinematics, binned into voxels and deduplicated; the (voxel, configuration)
    pairs are then placed by counting sort into a compressed sparse row
    layout (configurations ascending within each voxel).

    Link ``i`` moves with joints 1..i only. The grid is in C order, so the
    configurations sharing the first ``m`` joint values form contiguous blocks;
    the voxels of links 1..m are computed once per block (``m`` is the longest
    prefix leaving blocks of at least 8 configurations) and reused.

    Parameters
    ----------
    link_points : sequence of ndarray
        Per link of ``chain.link_names``, points in the link frame, shape (n_i, 3)
        (see :func:`link_volume_points`); empty arrays leave a link out.
    voxel_size : float
        Edge of the cubic voxels (m).
    chunk : int
        Configurations processed at once (memory ~ chunk * n_points * 24 bytes per worker).
    workers : int, optional
        Threads (numpy releases the GIL in the heavy steps); default: all cores.
    """
    from concurrent.futures import ThreadPoolExecutor

    t_start = time.perf_counter()
    chunk = min(int(chunk), 65535)  # rows within a chunk are stored as uint16
    used = [i for i, p in enumerate(link_points) if len(p)]
    pts = {i: np.asarray(link_points[i], np.float32) for i in used}
    n_points = sum(len(p) for p in pts.values())
    reach = sum(np.linalg.norm(chain._origins[i][:3, 3]) for i in range(chain.n_joints))
    reach += max(np.linalg.norm(p, axis=1).max() for p in pts.values())
    n_side = int(np.ceil(2 * reach / voxel_size))
    shape = (n_side, n_side, n_side)
    origin = -0.5 * n_side * voxel_size * np.ones(3)
    n_configs = grid.n_configs
    if n_configs >= 2 ** 31:
        raise ValueError(f"{n_configs} configurations do not fit int32 indices")
    sizes = grid.shape
    split = 0
    while split < len(sizes) and int(np.prod(sizes[split + 1:])) >= 8:
        split += 1
    block = int(np.prod(sizes[split:]))
    early = [i for i in used if i <= split]  # links moved by joints 1..split only
    late = [i for i in used if i > split]

    def voxels(frames, links):
        """Flat voxel index of every point of ``links``, shape (n_configs, n_points)."""
        n = len(frames)
        m_total = sum(len(pts[i]) for i in links)
        # voxel coordinates directly: (R p + t - origin) / voxel_size, in float32
        cells = np.empty((n, m_total, 3), np.float32)
        k = 0
        for i in links:
            rot = (frames[:, i, :3, :3] / voxel_size).astype(np.float32)
            shift = ((frames[:, i, :3, 3] - origin) / voxel_size).astype(np.float32)
            m = len(pts[i])
            np.matmul(pts[i], rot.transpose(0, 2, 1), out=cells[:, k:k + m])
            cells[:, k:k + m] += shift[:, None, :]
            k += m
        np.clip(cells, 0, n_side - 1, out=cells)  # the box covers the reach; a guard
        ijk = cells.astype(np.int32)  # truncation = floor for non-negative values
        del cells
        return (ijk[..., 0] * n_side + ijk[..., 1]) * n_side + ijk[..., 2]

    def dedupe_rows(flat):
        flat.sort(axis=1)
        first = np.ones(flat.shape, bool)
        first[:, 1:] = flat[:, 1:] != flat[:, :-1]
        return first

    # voxels of the early links, once per block, padded with repeats of each row's first voxel
    if early:
        firsts = np.arange(0, n_configs, block)
        flat = voxels(chain.link_frames(grid.configs_at(firsts)), early)
        first = dedupe_rows(flat)
        width = int(first.sum(axis=1).max())
        early_vox = np.repeat(flat[:, :1], width, axis=1)
        rows, cols = np.nonzero(first)
        early_vox[rows, (np.cumsum(first, axis=1) - 1)[rows, cols]] = flat[rows, cols]
        del flat, first
    else:
        early_vox = None

    def occupied(start):
        """Sorted unique voxels of configurations start:start+chunk, as (voxels, rows)."""
        stop = min(start + chunk, n_configs)
        parts = []
        if late:
            parts.append(voxels(chain.link_frames(grid.configs(start, stop)), late))
        if early_vox is not None:
            parts.append(early_vox[np.arange(start, stop) // block])
        flat = np.concatenate(parts, axis=1) if len(parts) > 1 else parts[0]
        first = dedupe_rows(flat)
        rows, cols = np.nonzero(first)
        vox = flat[rows, cols]
        order = np.argsort(vox, kind="stable")  # by voxel, rows ascending within a voxel
        return vox[order], rows[order].astype(np.uint16)

    starts = list(range(0, n_configs, chunk))
    with ThreadPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
        parts = list(progress_bar(pool.map(occupied, starts), total=len(starts),
                                  description="building the IK map", note=note))
    counts = np.zeros(n_side ** 3, np.int64)
    for vox, _ in parts:
        counts += np.bincount(vox, minlength=n_side ** 3)
    indptr = np.zeros(n_side ** 3 + 1, np.int64)
    np.cumsum(counts, out=indptr[1:])
    indices = np.empty(int(indptr[-1]), np.int32)
    fill = indptr[:-1].copy()
    for start, (vox, rows) in zip(starts, parts):
        # rank of each entry among the chunk's entries of the same voxel
        run_start = np.r_[0, np.flatnonzero(np.diff(vox)) + 1]
        run_len = np.diff(np.r_[run_start, len(vox)])
        rank = np.arange(len(vox)) - np.repeat(run_start, run_len)
        indices[fill[vox] + rank] = rows.astype(np.int32) + start
        fill[vox[run_start]] += run_len
    del parts
    configs = grid.configs().astype(np.float32)
    info = {"grid": grid.as_dict(), "voxel_size": voxel_size, "n_link_points": n_points,
            "links": [chain.link_names[i] for i in used], "n_entries": int(len(indices)),
            "mean_voxels_per_config": float(len(indices) / n_configs),
            "n_occupied_voxels": int(np.count_nonzero(counts)),
            "bytes": int(configs.nbytes + indptr.nbytes + indices.nbytes),
            "build_seconds": time.perf_counter() - t_start}
    return IKMap(configs, np.array(grid.sampled, np.int64), indptr, indices, origin,
                 float(voxel_size), shape, info)


def cache_dir(override=None) -> Path:
    """Folder for built artefacts: ``override``, else $LFDBENCH_CACHE, else ~/.cache/lfdbench."""
    if override:
        return Path(override).expanduser()
    env = os.environ.get("LFDBENCH_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "lfdbench"


def ik_map_key(chain: SerialChain, grid: JointGrid, *, voxel_size: float, point_spacing: float,
               links: Sequence[int], seed: int = 0) -> str:
    """Content key of a map: hashes the robot files and every construction setting."""
    spec = {"format": IK_MAP_FORMAT, "robot": chain.content_hash(), "grid": grid.as_dict(),
            "lower": list(grid.lower), "upper": list(grid.upper), "voxel_size": voxel_size,
            "point_spacing": point_spacing, "links": list(links), "seed": seed}
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:20]


def load_or_build_ik_map(chain: SerialChain, grid: JointGrid, *, voxel_size: float,
                         point_spacing: float, links: Sequence[int], cache=None,
                         rebuild: bool = False, seed: int = 0) -> tuple[IKMap, str, bool]:
    """Load the map from the cache, or build and cache it.

    Returns
    -------
    (IKMap, key, built) : built is True if it was (re)built now.
    """
    key = ik_map_key(chain, grid, voxel_size=voxel_size, point_spacing=point_spacing,
                     links=links, seed=seed)
    folder = cache_dir(cache) / "ikmap" / key
    if not rebuild and (folder / "meta.json").is_file():
        try:
            return IKMap.load(folder), key, False
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache entry is rebuilt below
    points = link_volume_points(chain, point_spacing, links=links, seed=seed)
    cores = os.cpu_count() or 1
    # measured: 65 s and 523 MB for the iiwa_fig6 map (396,900 configurations: 0.2 rad on
    # joints 1-4) on 2 cores; both scale about with the number of configurations
    scale = grid.n_configs / 396_900
    seconds = max(1.0, 65.0 * scale * 2 / cores)
    size = f"{523 * scale:.0f} MB" if scale > 0.01 else "a few MB"
    note = (f"building the IK map for obstacle modulation ({grid.n_configs:,} joint "
            f"configurations), once: about {seconds:.0f} s on {cores} cores and {size} in the "
            f"cache {folder} (LFDBENCH_CACHE moves it); later runs load it")
    ik_map = build_ik_map(chain, grid, points, voxel_size=voxel_size, note=note)
    ik_map.info.update({"key": key, "point_spacing": point_spacing})
    try:
        ik_map.save(folder)
    except OSError:
        pass  # an unwritable cache only costs a rebuild next time
    return ik_map, key, True
