"""Simulator3D: the stateful wrapper steps exactly as compute_velocities + RVO2-3D's update."""

from __future__ import annotations

import doctest
import importlib

import numpy as np
import pytest

from orcaform.errors import InputError
from orcaform.orca3d import Obstacles3D, Simulator3D, compute_velocities


def test_step_is_compute_velocities_then_update():
    rng = np.random.default_rng(5)
    pos = rng.uniform(-4, 4, (12, 3))
    pref = rng.normal(0, 1, (12, 3))
    sim = Simulator3D(0.1, radius=0.4, max_speed=1.5, neighbor_dist=4.0, max_neighbors=6,
                      time_horizon=3.0, time_horizon_obst=2.0)
    for p in pos:
        sim.add_agent(p)
    sim.add_sphere((0.0, 0.0, 0.0), 1.0)
    sim.add_box((5.0, 5.0, 5.0), (6.0, 7.0, 8.0))
    sim.process_obstacles()
    obstacles = Obstacles3D(spheres=[[0, 0, 0, 1.0]], boxes=[[5, 5, 5, 6, 7, 8]])
    p = pos.copy()
    v = np.zeros_like(pos)
    for _ in range(5):
        sim.set_pref_velocities(pref)
        sim.step()
        new = compute_velocities(p, v, pref, time_step=0.1, radius=0.4, max_speed=1.5,
                                 neighbor_dist=4.0, max_neighbors=6, time_horizon=3.0,
                                 time_horizon_obst=2.0, obstacles=obstacles)
        v = new
        p = p + new * 0.1
    np.testing.assert_array_equal(sim.positions, p)
    np.testing.assert_array_equal(sim.velocities, v)
    assert sim.positions.shape == (12, 3)


def test_errors():
    sim = Simulator3D(0.1)
    with pytest.raises(InputError, match=r"position must be a finite triple \(x, y, z\)"):
        sim.add_agent((1.0, 2.0))
    with pytest.raises(InputError, match="spheres\\[0\\] radius must be > 0, got -1"):
        sim.add_sphere((0, 0, 0), -1.0)
    with pytest.raises(InputError, match="boxes\\[0\\] must have min < max"):
        sim.add_box((0, 0, 0), (1, 0, 1))
    with pytest.raises(TypeError, match="add_sphere or add_box"):
        sim.add_obstacle([(0, 0), (1, 0), (0, 1)])


@pytest.mark.parametrize("module", ["api", "obstacles", "simulator"])
def test_doctests(module):
    mod = importlib.import_module(f"orcaform.orca3d.{module}")
    result = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
