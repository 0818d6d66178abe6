"""lfdbench.figures: save_png writes atomically; plot_field's legend and arrows."""

from unittest import mock

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch

import lfdbench.figures as figures
from lfdbench import Demonstration
from lfdbench.figures import plot_field, save_png


class _Spiral:
    """A fitted 2-D field for the plot: a stable spiral into the origin."""

    name = "spiral"

    def predict(self, X):
        X = np.atleast_2d(X)
        return np.column_stack([-X[:, 1] - 0.3 * X[:, 0], X[:, 0] - 0.3 * X[:, 1]])


def _demos():
    t = np.linspace(0.0, 6.0, 300)
    x = np.column_stack([np.exp(-0.3 * t) * np.cos(t), np.exp(-0.3 * t) * np.sin(t)]) * 40.0
    return [Demonstration(t, x, np.gradient(x, t, axis=0), name="spiral")]


@pytest.fixture
def drawn(tmp_path):
    """plot_field's figure, kept open (save_png spied), and the PNG it wrote."""
    kept = []
    real = figures.save_png

    def spy(fig, path, **kwargs):
        kept.append(fig)
        return real(fig, path, **kwargs)

    with mock.patch.object(figures, "save_png", spy):
        path = plot_field(_Spiral(), _demos(), tmp_path / "field.png", grid_points=60)
    return kept[0], path


def test_plot_field_writes_a_png(drawn):
    _, path = drawn
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in path.parent.iterdir()] == ["field.png"]  # no temporary left


def test_the_legend_sits_below_the_axes(drawn):
    fig, _ = drawn
    (ax,) = fig.axes
    renderer = fig.canvas.get_renderer()
    legend = ax.get_legend()
    assert [t.get_text() for t in legend.get_texts()] == ["demonstrations"]
    assert legend.get_window_extent(renderer).y1 <= ax.get_window_extent(renderer).y0


def test_streamline_arrows_are_unshrunk_and_follow_the_field(drawn):
    fig, _ = drawn
    (ax,) = fig.axes
    arrows = [p for p in ax.patches if isinstance(p, FancyArrowPatch)]
    assert len(arrows) > 10
    model = _Spiral()
    for arrow in arrows:
        assert arrow.shrinkA == arrow.shrinkB == 0.0
        tail, head = (np.asarray(p, float) for p in arrow._posA_posB)
        assert np.dot(head - tail, model.predict(tail)[0]) > 0  # points downstream


def test_save_png_replaces_the_file_whole(tmp_path):
    fig = Figure(figsize=(2, 2))
    FigureCanvasAgg(fig)
    fig.add_subplot(1, 1, 1).plot([0, 1], [1, 0])
    target = tmp_path / "a.png"
    target.write_bytes(b"old")
    assert save_png(fig, target, dpi=50) == target
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]
