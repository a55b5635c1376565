"""The paper's claims, measured on the full paper-1 and paper-2 runs (docs/paper.md).

(i) the square forms, (ii) the followers track the leader, (iii) the agents avoid the
potential collisions (no overlap ever, including the crowded diagonal swap), (iv) the formation
re-forms afterwards -- and without collision avoidance the same runs do collide.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from orcaform.metrics import compute_metrics
from orcaform.scenario import load_scenario
from orcaform.simulation import Simulation


@functools.cache
def _run(name: str, avoidance: bool):
    res = Simulation(name, collision_avoidance=avoidance).run()
    return res, compute_metrics(res)


def test_paper1_with_orca_forms_swaps_and_never_overlaps():
    res, m = _run("paper-1", True)
    # claim (iii) on this deterministic run: no overlap at all (closest 2.5e-3 m)
    assert m["min_clearance"] >= 0.0 and m["collisions"] == 0
    # the closest approach is the crowded diagonal swap after t = 100 s
    assert 100.0 < m["min_clearance_time"] < 120.0
    # the paper's formation claim, 1e-3 m; a line leader leaves no O(dt) residual, so both
    # errors decay to rounding (measured 3e-14 and 7e-14 m)
    assert m["formation_error_max_before_change"] < 1e-3
    assert m["formation_error_max"] < 1e-3
    s_start, s_swap = m["settle_times"]
    assert s_start is not None and s_swap is not None
    assert 5.0 < s_start < 60.0 and 5.0 < s_swap < 60.0
    assert not m["deadlock"]
    # ORCA really acted during the swap: new velocities differ from the preferred ones
    k = int(np.searchsorted(res.time, 100.0))
    dv = np.abs(res.velocities[k + 1 : k + 400] - res.pref_velocities[k : k + 399]).max()
    assert dv > 0.1


def test_paper1_without_avoidance_collides():
    _, m = _run("paper-1", False)
    assert m["min_clearance"] < 0.0 and m["collisions"] > 0
    assert m["first_collision_time"] > 100.0  # at the swap
    # the formation itself still works: pure formation control converges (the 1e-3 m claim;
    # measured 7e-14 m)
    assert m["formation_error_max_before_change"] < 1e-3 and m["formation_error_max"] < 1e-3


def _sine_residual_bound(sc) -> float:
    """Steady tracking error of the update ``V += u dt, P += V dt`` behind an accelerating
    leader: ``e_P ~ (k2 / k1) |a_L| dt / 2`` (docs/paper.md), with |a_L| = A (2 pi / T)^2."""
    p = sc.leader.params
    acc = p["amplitude"] * (2 * np.pi / p["period"]) ** 2
    return sc.k2 / sc.k1 * acc * sc.dt / 2


def test_paper2_with_orca_crosses_at_the_start_without_overlap():
    res, m = _run("paper-2", True)
    # claim (iii) on this deterministic run (closest 9.4e-6 m)
    assert m["min_clearance"] >= 0.0 and m["collisions"] == 0
    assert m["min_clearance_time"] < 30.0  # the diagonal crossing while forming
    assert m["settle_time"] is not None and m["settle_time"] < 60.0
    bound = _sine_residual_bound(res.scenario)
    late = np.hypot(*np.moveaxis(res.formation_error[res.time > 100.0], -1, 0))
    # tracking: only the O(dt) residual remains; `bound` is its leading term, the O(dt^2) rest
    # is ~(k2 / k1) dt smaller (measured late.max() = 0.98 bound)
    assert late.max() < 1.1 * bound
    assert m["formation_error_max"] < 1.1 * bound
    # the claim, at the shipped step: below 1e-3 m at the end and throughout t > 100 s
    assert m["formation_error_max"] < 1e-3 and late.max() < 1e-3
    assert not m["deadlock"]


def test_paper2_without_avoidance_collides():
    _, m = _run("paper-2", False)
    assert m["min_clearance"] < 0.0 and m["collisions"] > 0
    assert m["first_collision_time"] < 30.0


@pytest.mark.parametrize("name", ["paper-1", "paper-2"])
def test_paper_runs_are_reproducible(name):
    a, _ = _run(name, True)
    b = Simulation(load_scenario(name)).run()
    np.testing.assert_array_equal(a.positions, b.positions)


def test_paper1_short_horizon_jams_the_swap_and_the_deadlock_is_reported():
    # With a 0.5 s horizon the diagonal swap jams: the four followers stay 5.6-10.3 m from their
    # slots from t ~ 103 s to the end while drifting along with the moving leader (~0.2 m/s),
    # so only a "nearly still relative to the slot" criterion catches it (docs/paper.md).
    # (plain ORCA: the jam resolution and the safety layer off; with either on the swap
    # completes, see tests/test_deadlock_resolution.py and docs/safety.md)
    res = Simulation(load_scenario("paper-1", {"agents.time_horizon": 0.5,
                                               "collision_avoidance.deadlock": "off",
                                               "collision_avoidance.safety": False})).run()
    m = compute_metrics(res)
    err = np.hypot(*np.moveaxis(res.formation_error, -1, 0))
    assert err[-1].min() > 5.0  # independent of the metric: the square never re-forms
    assert m["deadlock"] is True
    assert m["deadlock_agents"] == [1, 2, 3, 4]
    assert 100.0 < m["deadlock_first_time"] < 110.0
    assert m["deadlock_unresolved_agents"] == [1, 2, 3, 4]
    # the jammed agents do move in the world frame: the old own-speed test would miss them
    k = res.time > 110.0
    assert np.hypot(res.velocities[k, :, 0], res.velocities[k, :, 1]).min() > 0.05
