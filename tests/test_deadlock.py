"""ORCA's known failure, detected and reported: RVO2's own circle32 reference freezes in a ring.

The set-up is exactly symmetric, so every agent's ORCA problem is a rotated copy of every
other's and no agent ever gets round its neighbours.  With the jam resolution off (the fidelity
switch) our float64 rollout follows RVO2's float32 trajectory (the reference README: within
2.2e-3 over all 1000 steps), so it must freeze too -- and the metrics must say so, naming the
agents and when.  With the default resolution the same ring gets through
(tests/test_deadlock_resolution.py has the mechanisms).
"""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

from orcaform import Simulation, compute_metrics
from orcaform.scenario import scenario_from_dict


@pytest.fixture(scope="module")
def circle32(rvo2_reference_dir):
    return _circle32(rvo2_reference_dir, "off")


def _circle32(rvo2_reference_dir, deadlock, duration=None):
    meta = json.loads((rvo2_reference_dir / "circle32.json").read_text())
    ag = meta["agents"]
    f32 = lambda x: np.float32(x).item()  # noqa: E731  (the reference's exact float32 values)
    raw = {
        "name": "circle32",
        "collision_avoidance": {"deadlock": deadlock},
        "dt": f32(meta["time_step"]),
        "duration": duration or f32(meta["time_step"]) * meta["steps"],
        "agents": {
            "positions": [[f32(c) for c in a["position"]] for a in ag],
            "goals": [[f32(c) for c in a["goal"]] for a in ag],
            "pref_speed": 1.0,  # Circle.cc: unit preferred speed, max speed 2
            **{k: f32(ag[0][k]) for k in ("radius", "max_speed", "neighbor_dist",
                                          "time_horizon", "time_horizon_obst")},
            "max_neighbors": int(ag[0]["max_neighbors"]),
        },
    }
    sc = scenario_from_dict(raw)
    res = Simulation(sc).run()
    with gzip.open(rvo2_reference_dir / "circle32.csv.gz", "rt") as fh:
        ref = np.loadtxt(fh, delimiter=",", skiprows=1)
    return meta, res, ref


def test_circle32_rollout_follows_rvo2_and_freezes(circle32):
    meta, res, ref = circle32
    n = meta["num_agents"]
    last = int(ref[:, 0].max())
    ref_pos = ref[ref[:, 0] == last][:, 2:4]
    # our row `last` is the state before the (last+1)-th step, as the reference's.  RVO2's
    # double build stays within 2.2e-3 of this float32 trajectory over all 1000 steps (README);
    # ours within 1.6e-3 (1.1e-4 at the last step).
    assert np.abs(res.positions[last] - ref_pos).max() < 3e-3
    speeds = np.hypot(*res.velocities[-1].T)
    assert speeds.max() < 1e-2  # frozen: 1 % of the preferred speed (measured 5e-4 m/s)
    goals = np.array([a["goal"] for a in meta["agents"]])
    assert np.hypot(*(res.positions[-1] - goals).T).min() > 100.0  # far from every goal
    assert res.positions.shape[1] == n


def test_circle32_deadlock_is_reported_with_agents_and_time(circle32):
    meta, res, _ = circle32
    m = compute_metrics(res)
    assert m["deadlock"] is True
    assert m["deadlock_agents"] == list(range(1, meta["num_agents"] + 1))  # 1-based, all of them
    assert m["deadlock_unresolved_agents"] == m["deadlock_agents"]  # still stuck at the end
    # the agents meet at about step 600 (t = 150 s) and freeze afterwards
    assert 150.0 < m["deadlock_first_time"] < meta["steps"] * meta["time_step"]
    assert m["collisions"] == 0 and m["min_clearance"] >= 0.0  # a jam, not a pile-up


def test_circle32_gets_through_with_the_default_resolution(rvo2_reference_dir):
    # the freeze happens ~190 m from the goals: 600 s leave time to walk there at 1 m/s
    meta, res, _ = _circle32(rvo2_reference_dir, "resolve", duration=600.0)
    goals = np.array([a["goal"] for a in meta["agents"]])
    m = compute_metrics(res)
    # same run as the reference until the freeze; then jammed agents turn right (the float32
    # start is not quite symmetric: some are freed by their neighbours' turns, some escalate)
    assert m["deadlock_resolution"]["episodes"] >= meta["num_agents"] // 2
    assert m["deadlock_unresolved_agents"] == []
    assert np.hypot(*(res.positions[-1] - goals).T).max() < 1.0
