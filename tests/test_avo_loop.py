"""End to end: second-order runs with max_accel (issue #9's "what it must show")."""

from __future__ import annotations

import numpy as np
import pytest

from orcaform.metrics import pair_clearance
from orcaform.scenario import load_scenario
from orcaform.simulation import Simulation


def _accel(res) -> np.ndarray:
    """|V_{k+1} - V_k| / dt of every agent and step (every step is recorded)."""
    assert np.all(np.diff(res.step) == 1)
    return np.hypot(*np.moveaxis(np.diff(res.velocities, axis=0), -1, 0)) / res.dt


def _run(name, **over):
    return Simulation(load_scenario(name, over)).run()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-1-avo"])
def test_paper_runs_with_avo_respect_max_accel_and_re_form(name):
    # AVO alone (the safety layer, on by default since, changes these runs: docs/safety.md)
    res = _run(name, **{"agents.max_accel": 3.0, "collision_avoidance.method": "avo",
                        "collision_avoidance.enabled": True,
                        "collision_avoidance.safety": False})
    # AVO's disc is max_accel * accel_interval = max_accel * dt; v + dv rounds by ~1e-15.
    assert _accel(res).max() <= 3.0 * (1 + 1e-12)
    m = res.metrics()
    # The formation re-forms: error < 1 cm at the end of every phase (100 s each, ~40 time
    # constants of the slowest mode).
    assert all(p["error_max_end"] < 0.01 for p in m["phases"]), m["phases"]
    assert 0.0 < m["saturated_step_share"] < 0.2


@pytest.mark.parametrize("name", ["paper-1", "paper-2"])
def test_without_avoidance_the_limited_runs_overlap(name):
    res = _run(name, **{"agents.max_accel": 3.0, "collision_avoidance.enabled": False})
    assert _accel(res).max() <= 3.0 * (1 + 1e-12)  # clipped u, V <- V + u dt
    assert res.metrics()["collisions"] > 0


@pytest.mark.slow
def test_avo_circle_with_avo_alone_overlaps_like_avo2():
    """AVO2's Circle example with AVO exactly and nothing else: the agents overlap deeply at
    the centre, as in AVO2's own run (README: down to 0.0069 of the sum of the radii), while
    every step's velocity change stays within max_accel * dt (the relaxation model)."""
    sc = load_scenario("avo-circle", {"collision_avoidance.safety": False})
    res = Simulation(sc).run()
    assert _accel(res).max() <= 2.0 * (1 + 1e-12)
    mins, _, counts = pair_clearance(res.positions, res.radius)
    assert counts.sum() > 1000
    assert (mins.min() + 3.0) / 3.0 < 0.5  # centre distance below half the sum of radii
