"""The iiwa task's figure: tool-point paths of a run's episodes (the paper's Figure 6)."""

from __future__ import annotations

import numpy as np

from lfdbench import save_png

from .demos import PHASES
from .scene import CUBE_POSITION, TRAY_POSITION, TRAY_SCALE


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
    return save_png(fig, path, dpi=120, tight=False)
