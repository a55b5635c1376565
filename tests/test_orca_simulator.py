"""Simulator: the RVO2-style wrapper is compute_velocities plus RVO2's update, nothing else."""

from __future__ import annotations

import numpy as np
import pytest

from orcaform.errors import InputError
from orcaform.orca import Obstacles, Simulator, compute_velocities

SQUARE = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]


def test_step_is_compute_velocities_then_update():
    rng = np.random.default_rng(5)
    sim = Simulator(0.2, radius=0.4, max_speed=1.2, neighbor_dist=6.0, max_neighbors=6,
                    time_horizon=3.0, time_horizon_obst=2.0)
    n = 25
    pos = rng.uniform(-6.0, 6.0, (n, 2))
    pos[np.hypot(*pos.T) < 2.0] += 3.0
    radius = rng.uniform(0.2, 0.5, n)
    for i in range(n):
        assert sim.add_agent(pos[i], radius=radius[i]) == i
    sim.add_obstacle(SQUARE)
    sim.process_obstacles()
    obstacles = Obstacles([SQUARE])
    vel = np.zeros((n, 2))
    goals = -pos
    for _ in range(30):
        pref = goals - pos
        pref /= np.maximum(np.hypot(*pref.T), 1.0)[:, None]
        sim.set_pref_velocities(pref)
        sim.step()
        vel = compute_velocities(pos, vel, pref, time_step=0.2, radius=radius, max_speed=1.2,
                                 neighbor_dist=6.0, max_neighbors=6, time_horizon=3.0,
                                 time_horizon_obst=2.0, obstacles=obstacles)
        pos = pos + vel * 0.2
        assert np.array_equal(sim.velocities, vel)
        assert np.array_equal(sim.positions, pos)
    # 30 additions of 0.2 (RVO2 accumulates too): <= 30 roundings of <= 6, 2e-14
    assert sim.global_time == pytest.approx(6.0, rel=1e-14)
    assert sim.num_agents == n
    assert np.array_equal(sim.agent_params()["radius"], radius)


def test_obstacles_take_effect_only_after_processing():
    sim = Simulator(0.25, radius=0.3, max_speed=1.0)
    sim.add_agent((-3.0, 0.0), pref_velocity=(1.0, 0.0))
    sim.add_obstacle(SQUARE)
    free = sim.compute_new_velocities()
    np.testing.assert_array_equal(free, [[1.0, 0.0]])
    sim.process_obstacles()
    assert sim.obstacles is not None and sim.obstacles.num_vertices == 4
    blocked = sim.compute_new_velocities()
    assert blocked[0, 0] < 1.0


def test_set_pref_velocity_one_agent_and_views_are_read_only():
    sim = Simulator(0.1)
    for x in range(3):
        sim.add_agent((100.0 * x, 0.0))
    sim.set_pref_velocity(1, (0.5, 0.25))
    assert np.array_equal(sim.pref_velocities, [[0, 0], [0.5, 0.25], [0, 0]])
    with pytest.raises(ValueError):
        sim.positions[0, 0] = 1.0
    sim.step()
    # free agents keep their preferred velocity exactly; p + v dt rounds once or twice
    np.testing.assert_allclose(sim.positions[1], [100.05, 0.025], rtol=1e-15)
    # Many agents: the state arrays grow.
    for x in range(40):
        sim.add_agent((0.0, 5.0 + 3.0 * x))
    assert sim.positions.shape == (43, 2)


@pytest.mark.parametrize("call", [
    lambda: Simulator(0.0),
    lambda: Simulator(0.1, radiuss=1.0),
    lambda: Simulator(0.1).add_agent((0.0, 0.0), radius=-1.0),
    lambda: Simulator(0.1).add_agent((0.0, np.nan)),
    lambda: Simulator(0.1).add_agent((0.0, 0.0), max_neighbors=1.5),
    lambda: Simulator(0.1).set_pref_velocity(0, (1.0, 0.0)),
    lambda: Simulator(0.1).set_pref_velocities(np.zeros((2, 2))),
    lambda: Simulator(0.1).add_obstacle([(0.0, 0.0)]),
])
def test_bad_input_raises_input_error(call):
    with pytest.raises(InputError):
        call()


def test_set_position_and_velocity_change_the_next_step():
    sim = Simulator(0.25, radius=0.5, max_speed=2.0, neighbor_dist=10.0, max_neighbors=5,
                    time_horizon=4.0, time_horizon_obst=4.0)
    sim.add_agent((0.0, 0.0))
    sim.add_agent((50.0, 0.0))
    sim.set_position(1, (3.0, 0.0))  # now a neighbour, head-on
    sim.set_velocity(0, (1.0, 0.0))
    sim.set_velocity(1, (-1.0, 0.0))
    sim.set_pref_velocities([(1.0, 0.0), (-1.0, 0.0)])
    np.testing.assert_array_equal(sim.positions[1], [3.0, 0.0])
    np.testing.assert_array_equal(sim.velocities, [[1.0, 0.0], [-1.0, 0.0]])
    expected = compute_velocities(
        [[0.0, 0.0], [3.0, 0.0]], [[1.0, 0.0], [-1.0, 0.0]], [[1.0, 0.0], [-1.0, 0.0]],
        time_step=0.25, radius=0.5, max_speed=2.0, neighbor_dist=10.0, max_neighbors=5,
        time_horizon=4.0, time_horizon_obst=4.0)
    assert not np.array_equal(expected, [[1.0, 0.0], [-1.0, 0.0]])  # ORCA does intervene
    np.testing.assert_array_equal(sim.compute_new_velocities(), expected)
    with pytest.raises(InputError, match="agent id"):
        sim.set_position(2, (0.0, 0.0))
    with pytest.raises(InputError):
        sim.set_velocity(0, (np.nan, 0.0))
