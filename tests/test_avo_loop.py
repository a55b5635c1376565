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
def test_paper_runs_with_avo_are_safe_respect_max_accel_and_re_form(name):
    """The default second-order chain: AVO, then the safety layer (on by default)."""
    res = _run(name, **{"agents.max_accel": 3.0, "collision_avoidance.method": "avo",
                        "collision_avoidance.enabled": True})
    # AVO's disc is max_accel * dt and the safety layer keeps |v - V| <= max_accel dt up to a
    # relative 1e-12 (its acceptance tolerance); v + dv rounds by ~1e-15.
    assert _accel(res).max() <= 3.0 * (1 + 1e-12)
    m = res.metrics()
    # No overlap at any step (every step is recorded).
    assert m["collisions"] == 0 and m["min_clearance"] >= 0.0, m["min_clearance"]
    # The formation re-forms: error < 1 cm at the end of every phase (100 s each, ~40 time
    # constants of the slowest mode).
    assert all(p["error_max_end"] < 0.01 for p in m["phases"]), m["phases"]
    assert 0.0 < m["saturated_step_share"] < 0.2


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-1", "paper-2"])
def test_avo_alone_and_no_avoidance_overlap(name):
    """AVO without the safety layer (AVO2 exactly) and no avoidance at all both overlap with
    the same limit; the limit itself holds."""
    for over in ({"collision_avoidance.method": "avo", "collision_avoidance.safety": False},
                 {"collision_avoidance.enabled": False}):
        res = _run(name, **{"agents.max_accel": 3.0, **over})
        assert _accel(res).max() <= 3.0 * (1 + 1e-12)
        assert res.metrics()["collisions"] > 0


@pytest.mark.slow
def test_avo_circle_defaults_are_safe_and_bounded():
    res = Simulation(load_scenario("avo-circle")).run()
    assert _accel(res).max() <= 2.0 * (1 + 1e-12)
    m = res.metrics()
    assert m["collisions"] == 0 and m["min_clearance"] >= 0.0


@pytest.mark.slow
def test_avo_circle_without_safety_overlaps_like_avo2():
    """AVO2's Circle example with AVO exactly and no safety layer: the agents overlap deeply
    at the centre, as in AVO2's own run (README: down to 0.0069 of the sum of the radii),
    while every step's velocity change stays within max_accel * dt (the relaxation model)."""
    res = Simulation(load_scenario("avo-circle", {"collision_avoidance.safety": False})).run()
    assert _accel(res).max() <= 2.0 * (1 + 1e-12)
    mins, _, counts = pair_clearance(res.positions, res.radius)
    assert counts.sum() > 1000
    assert (mins.min() + 3.0) / 3.0 < 0.5  # centre distance below half the sum of radii
