"""Figures written beside a run.

:func:`save_png` writes any matplotlib figure atomically. :func:`plot_field`
draws any fitted 2-D field (what :meth:`lfdbench.Method.write_figures` does by
default): the demonstrations dotted, the field as a streamplot, the goal; a
plugin adds its own layers (CVF-P: its contraction region and tube, its fitted
paths) through ``layers`` and ``curves``. Matplotlib is used through its object
API with the Agg canvas, so no global backend or pyplot state is touched.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np


def save_png(fig, path, *, dpi: int = 110, tight: bool = True) -> Path:
    """Write a matplotlib figure as PNG atomically (like every lfdbench output) and close it."""
    import io

    import matplotlib.pyplot as plt

    from .records import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight" if tight else None)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def plot_field(model, demos: Sequence, path, *, layers: Callable | None = None,
               curves: Sequence[tuple[np.ndarray, str, str]] = (), title: str | None = None,
               grid_points: int = 200, margin: float = 0.15, dpi: int = 120) -> Path:
    """Write a PNG of a fitted 2-D field.

    Parameters
    ----------
    model : lfdbench.Method
        Fitted; ``predict`` maps ``(N, 2)`` to ``(N, 2)``.
    demos : sequence of Demonstration
        Drawn dotted.
    path : str or Path
        Output file (``.png``).
    layers : callable, optional
        ``layers(ax, GX, GY, grid) -> [(colour, legend text), ...]`` draws
        shaded regions under the streamplot; ``grid`` is ``(grid_points**2, 2)``
        and ``GX, GY`` its mesh.
    curves : sequence of (ndarray (n, 2), label, colour)
        Drawn solid over the demonstrations (the first of each label named in the legend).
    title : str, optional
        Default: the method's name.
    grid_points : int
        Grid resolution per axis for the streamplot and the shading.
    margin : float
        Plot window beyond the demonstrations' box, as a fraction of its size.

    Returns
    -------
    Path
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    demos = list(demos)
    if not demos or demos[0].n_dims != 2:
        raise ValueError("plot_field draws 2-D fields only")
    pts = np.vstack([d.x for d in demos])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = margin * np.maximum(hi - lo, 1e-9)
    lo, hi = lo - pad, hi + pad
    gx = np.linspace(lo[0], hi[0], grid_points)
    gy = np.linspace(lo[1], hi[1], grid_points)
    GX, GY = np.meshgrid(gx, gy)
    grid = np.column_stack([GX.ravel(), GY.ravel()])
    with np.errstate(all="ignore"):
        V = np.asarray(model.predict(grid), float)
    finite = np.all(np.isfinite(V), axis=1)
    V[~finite] = 0.0
    U, W = V[:, 0].reshape(GX.shape), V[:, 1].reshape(GX.shape)

    fig = Figure(figsize=(6.4, 5.2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    legend = list(layers(ax, GX, GY, grid) or []) if layers is not None else []
    speed = np.hypot(U, W)
    # density 1: matplotlib integrates and draws each streamline in Python, and 1.2 cost 0.8x
    # more per figure (0.9 -> 0.74 s CPU for SEDS, 1.32 -> 1.05 s for CVF-P's) for no more insight
    before = len(ax.patches)
    ax.streamplot(gx, gy, U, W, color=np.log1p(speed), cmap="Blues", density=1.0,
                  linewidth=0.8, arrowsize=0.8, zorder=2)
    for arrow in ax.patches[before:]:
        # each arrow spans half a streamline step; shrinking its ends by matplotlib's default
        # 2 points clips that tiny path against two circles at every draw (0.3 s a figure)
        arrow.shrinkA = arrow.shrinkB = 0.0
    for k, d in enumerate(demos):
        ax.plot(d.x[:, 0], d.x[:, 1], ":", color="k", lw=1.2, zorder=3,
                label="demonstrations" if k == 0 else None)
    named = set()
    for x, label, colour in curves:
        ax.plot(x[:, 0], x[:, 1], "-", color=colour, lw=1.4, zorder=4,
                label=label if label not in named else None)
        named.add(label)
    ax.plot([0], [0], "k*", ms=9, zorder=5)
    handles, labels = ax.get_legend_handles_labels()
    handles += [Patch(color=c) for c, _ in legend]
    labels += [text for _, text in legend]
    # below the axes: it covers no streamline, and loc="best" would search every artist of
    # the axes for a place at each of savefig's layout passes (0.25 s a figure)
    ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=2,
              fontsize=8, frameon=False)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_title(title or (getattr(model, "name", "") or type(model).__name__), fontsize=10)
    return save_png(fig, path, dpi=dpi)
