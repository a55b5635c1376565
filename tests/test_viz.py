"""Figures are written, non-trivial, and show what they claim to show."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from orcaform import viz
from orcaform.errors import InputError
from orcaform.io import atomic_savefig
from orcaform.scenario import load_scenario
from orcaform.simulation import Simulation


@functools.cache
def _paper1():
    return Simulation(load_scenario("paper-1", {"duration": 130.0})).run()


def _nontrivial_png(path: Path) -> np.ndarray:
    img = imread(path)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 400
    gray = img[..., :3].mean(axis=2)
    # a real drawing: many distinct shades, a fair share of non-white pixels, some colour
    assert len(np.unique((gray * 255).astype(int))) > 50
    assert 0.02 < (gray < 0.95).mean() < 0.9  # neither blank nor a solid fill
    assert np.abs(img[..., 0] - img[..., 2]).max() > 0.3
    return img


def test_trajectories_figure(tmp_path: Path):
    res = _paper1()
    fig = viz.plot_trajectories(res)
    ax = fig.axes[0]
    labels = ax.get_legend_handles_labels()[1]
    for want in ("agent 1", "agent 4", "leader 0", "start", "end", "formation snapshots"):
        assert want in labels
    # every path is drawn in full and the leader's path ends where the leader ends
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_array_equal(lines["agent 2"].get_xydata(), res.positions[:, 1])
    np.testing.assert_array_equal(lines["leader 0"].get_xydata()[-1], res.leader_position[-1])
    rows = viz.snapshot_rows(res)
    assert rows[0] == 0 and rows[-1] == res.time.size - 1
    k = int(np.searchsorted(res.time, 100.0))
    assert k - 1 in rows  # just before the swap
    assert any(k < r < k + 600 for r in rows)  # the crowded moment of the swap
    _nontrivial_png(atomic_savefig(fig, tmp_path / "t.png", dpi=80))
    # the zoom panel shows the closest approach with discs of the agents' true radius
    zoom = fig.axes[2]
    assert "closest approach" in zoom.get_title()
    radii = sorted({round(c.get_radius(), 12) for c in zoom.patches})
    assert radii == [0.3]


def test_errors_figure(tmp_path: Path):
    res = _paper1()
    fig = viz.plot_errors(res)
    ax_x, ax_y, ax_norm, ax_c = fig.axes
    ex = {ln.get_label(): ln for ln in ax_x.get_lines()}
    np.testing.assert_array_equal(ex["agent 3"].get_ydata(), res.formation_error[:, 2, 0])
    ey = {ln.get_label(): ln for ln in ax_y.get_lines()}
    np.testing.assert_array_equal(ey["agent 1"].get_ydata(), res.formation_error[:, 0, 1])
    # the formation change is marked on every panel
    size = next(ln for ln in ax_norm.get_lines() if ln.get_label() == "max over agents")
    # the start error is (5, 5) m exactly (binary start, slot and leader): one hypot
    np.testing.assert_allclose(size.get_ydata()[0], np.hypot(5, 5), rtol=1e-15)
    for ax in (ax_x, ax_y, ax_norm, ax_c):
        assert any(np.all(np.asarray(ln.get_xdata()) == 100.0) for ln in ax.get_lines())
    clearance = next(ln for ln in ax_c.get_lines() if ln.get_label() == "min pairwise clearance")
    assert np.asarray(clearance.get_ydata()).min() >= 0.0
    _nontrivial_png(atomic_savefig(fig, tmp_path / "e.png", dpi=80))


def test_goal_scenario_figures_with_obstacles(tmp_path: Path):
    res = Simulation(load_scenario("blocks", {"duration": 20.0})).run()
    fig = viz.plot_trajectories(res)
    assert "obstacle" in fig.axes[0].get_legend_handles_labels()[1]
    assert len(fig.axes[0].patches) == 4  # the four blocks
    _nontrivial_png(atomic_savefig(fig, tmp_path / "b.png", dpi=80))
    _nontrivial_png(atomic_savefig(viz.plot_errors(res), tmp_path / "be.png", dpi=80))


def test_result_plot_delegates():
    res = Simulation(load_scenario("paper-2", {"duration": 5.0})).run()
    assert len(res.plot().axes) == 3  # paths, legend, closest-approach zoom
    assert len(res.plot(zoom=False).axes) == 1
    assert len(res.plot("errors").axes) == 4


def test_animation_gif(tmp_path: Path):
    res = Simulation(load_scenario("paper-2", {"duration": 5.0})).run()
    path = viz.animate(res, tmp_path / "a.gif", max_frames=5, dpi=40)
    data = path.read_bytes()
    assert data[:6] == b"GIF89a" and len(data) > 2000
    from PIL import Image

    with Image.open(path) as im:
        assert im.n_frames == 5
    with pytest.raises(InputError, match=".gif or .mp4"):
        viz.animate(res, tmp_path / "a.avi")
