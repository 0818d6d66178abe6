"""lfdbench.figures: the shortcut for loc="best" legends writes the PNG a plain tight save writes."""

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from lfdbench.figures import save_png


def _figure(legend_loc="best", arrows=True, aspect="equal"):
    fig = Figure(figsize=(6.4, 5.2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    g = np.linspace(-3, 3, 40)
    GX, GY = np.meshgrid(g, g)
    if arrows:  # streamplot arrows get their size at draw time: the case the shortcut must see
        ax.streamplot(g, g, -GY - 0.3 * GX, GX - 0.3 * GY, density=0.8)
    # data crowding the upper half, so "best" has to choose and the frame matters
    for k in range(5):
        ax.plot(g, 2 + 0.2 * k + 0.3 * np.sin(g + k), label=f"curve {k}" if k < 2 else None)
    ax.set_xlim(-3, 3)
    ax.set_ylim(-3, 3)
    ax.set_aspect(aspect)
    ax.set_title("field", fontsize=10)
    return fig, ax.legend(loc=legend_loc, fontsize=8)


@pytest.mark.parametrize("arrows,aspect", [(True, "equal"), (False, "equal"), (True, "auto")])
def test_best_legend_shortcut_writes_the_same_png(tmp_path, arrows, aspect):
    fig, _ = _figure(arrows=arrows, aspect=aspect)
    plain = save_png(fig, tmp_path / "plain.png", dpi=120).read_bytes()
    fig, legend = _figure(arrows=arrows, aspect=aspect)
    fast = save_png(fig, tmp_path / "fast.png", dpi=120, best_legends=[legend]).read_bytes()
    assert fast == plain


def test_a_legend_wider_than_its_axes_falls_back_to_the_plain_tight_save(tmp_path):
    fig, _ = _figure()
    ax = fig.axes[0]
    ax.legend([ax.lines[0]], ["a legend entry far wider than the small axes it sits in " * 3],
              loc="best")
    plain = save_png(fig, tmp_path / "plain.png", dpi=60).read_bytes()
    fig, _ = _figure()
    ax = fig.axes[0]
    legend = ax.legend([ax.lines[0]], ["a legend entry far wider than the small axes it sits in " * 3],
                       loc="best")
    fast = save_png(fig, tmp_path / "fast.png", dpi=60, best_legends=[legend]).read_bytes()
    assert fast == plain
