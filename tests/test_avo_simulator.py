"""The AVO2-style stateful wrapper is compute_velocities plus AVO2's update."""

from __future__ import annotations

import numpy as np
import pytest

from orcaform.avo import Simulator, compute_velocities
from orcaform.errors import InputError


def test_step_is_compute_velocities_then_avo2_update():
    sim = Simulator(0.25, radius=0.5, max_speed=1.0, neighbor_dist=5.0)
    for x in (-3.0, 3.0, 0.1):
        sim.add_agent((x, 0.2 * x), max_accel=1.5 if x > 0 else 2.0)
    sim.set_pref_velocities([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    for _ in range(30):
        p, v, pref = sim.positions.copy(), sim.velocities.copy(), sim.pref_velocities.copy()
        prm = sim.agent_params()
        want = compute_velocities(p, v, pref, time_step=0.25, **prm)
        sim.step()
        np.testing.assert_array_equal(sim.velocities, want)
        np.testing.assert_array_equal(sim.positions, p + want * 0.25)
    assert sim.global_time == pytest.approx(7.5)
    assert set(sim.agent_params()) == {"radius", "max_speed", "max_accel", "accel_interval",
                                       "neighbor_dist", "max_neighbors", "time_horizon"}
    assert sim.agent_params()["accel_interval"][0] == 2.0  # Circle.cc's default


def test_mistakes_are_input_errors():
    sim = Simulator(0.1)
    with pytest.raises(InputError, match="add_agent: max_accel must be finite and > 0"):
        sim.add_agent((0.0, 0.0), max_accel=0.0)
    with pytest.raises(InputError, match="unknown key"):
        sim.add_agent((0.0, 0.0), time_horizon_obst=1.0)
    with pytest.raises(InputError, match="AVO has no obstacles"):
        sim.add_obstacle([(0, 0), (1, 0), (1, 1)])
