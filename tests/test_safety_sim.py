"""The safety layer in the hybrid loop: scenario key, CLI flag, metrics, end-to-end runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from orcaform.cli import main
from orcaform.errors import ScenarioError
from orcaform.metrics import obstacle_clearance, pair_clearance
from orcaform.orca import compute_velocities
from orcaform.scenario import load_scenario
from orcaform.simulation import Simulation, clamp_speed, goal_velocities


def test_key_validated_with_one_clear_error():
    with pytest.raises(ScenarioError, match=r"collision_avoidance\.safety.*true or false"):
        load_scenario("paper-1", {"collision_avoidance.safety": "yes"})
    assert load_scenario("paper-1").safety is True
    assert load_scenario("paper-1", {"collision_avoidance.safety": False}).safety is False


def test_safety_off_is_plain_orca_bit_for_bit():
    """safety = false reproduces the loop without the layer (RVO2 behaviour): the same
    arrays as stepping orcaform.orca.compute_velocities by hand."""
    sc = load_scenario("circle", {"duration": 40.0, "collision_avoidance.safety": False})
    res = Simulation(sc).run()
    a = sc.agents
    p, v = a.positions.copy(), a.velocities.copy()
    for k in range(sc.n_steps):
        np.testing.assert_array_equal(res.positions[k], p)
        vp = clamp_speed(goal_velocities(p, a.goals, a.pref_speed, sc.dt), a.max_speed)
        v = compute_velocities(p, v, vp, time_step=sc.dt, radius=a.radius,
                               max_speed=a.max_speed, neighbor_dist=a.neighbor_dist,
                               max_neighbors=a.max_neighbors, time_horizon=a.time_horizon,
                               time_horizon_obst=a.time_horizon_obst)
        p = p + v * sc.dt
    np.testing.assert_array_equal(res.positions[-1], p)
    assert not res.safety and res.safety_acted.sum() == 0


def test_no_avoidance_means_no_safety_layer():
    sc = load_scenario("paper-1", {"duration": 5.0, "collision_avoidance.enabled": False})
    res = Simulation(sc).run()
    assert not res.safety
    np.testing.assert_array_equal(res.velocities[1:], res.pref_velocities[:-1])


@pytest.mark.parametrize("name", ["paper-1", "paper-2"])
def test_paper_runs_are_bit_identical_with_the_layer_on(name):
    """Issue #13: the paper scenarios as shipped are bit-identical with the layer on.  ORCA's
    diagonal swap grazes (the discs touch within a step to ~1e-16 m), which the conservative
    check alone refuses; the exact swept check on both proposals accepts it (docs/safety.md,
    "Exact acceptance"), so the layer never acts."""
    on = Simulation(load_scenario(name)).run()
    off = Simulation(load_scenario(name, {"collision_avoidance.safety": False})).run()
    plain = Simulation(load_scenario(name, {"collision_avoidance.safety": False,
                                            "collision_avoidance.deadlock": "off"})).run()
    assert on.safety and not off.safety
    assert on.safety_acted.sum() == 0
    a, b, c = on.arrays(), off.arrays(), plain.arrays()
    assert a.keys() == b.keys() == c.keys()
    for key in a:
        if key != "safety":  # the flag itself (True / False / False)
            assert np.asarray(a[key]).tobytes() == np.asarray(b[key]).tobytes(), key
            assert np.asarray(b[key]).tobytes() == np.asarray(c[key]).tobytes(), key
    assert pair_clearance(on.positions, on.radius)[0].min() >= 0.0
    m = on.metrics()
    assert m["safety"] and m["safety_steps"] == 0 and m["collisions"] == 0


def test_metrics_and_npz_carry_the_layer(tmp_path: Path, capsys):
    out = tmp_path / "b"
    assert main(["run", "blocks", "--duration", "60", "--out", str(out), "--no-figures",
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "safety layer" in text
    z = np.load(out / "trajectory.npz")
    m = json.loads((out / "metrics.json").read_text())
    assert bool(z["safety"]) and z["safety_acted"].shape == (m["n_steps"],)
    assert m["safety_steps"] == int(np.count_nonzero(z["safety_acted"]))
    assert m["safety_agent_steps"] == int(z["safety_acted"].sum()) > 0
    assert m["safety_dv_max"] == pytest.approx(float(z["safety_dv_max"].max()))
    assert 0 < m["safety_dv_mean"] <= m["safety_dv_max"]
    assert main(["run", "blocks", "--duration", "60", "--out", str(out), "--no-figures",
                 "--no-progress", "--no-safety", "--json"]) == 0
    m_off = json.loads(capsys.readouterr().out.split("\nwrote")[0])
    assert m_off["safety"] is False and m_off["safety_steps"] == 0


def _clearances(res):
    pc = pair_clearance(res.positions, res.radius)[0]
    sc = res.scenario
    oc = (obstacle_clearance(res.positions, res.radius, list(sc.obstacles)).min(axis=1)
          if sc.obstacles else np.full(len(pc), np.inf))
    return pc, oc


@pytest.mark.slow
@pytest.mark.parametrize("name, duration", [("circle", 1000.0), ("blocks", 1200.0)])
def test_crowds_never_overlap_by_default(name, duration):
    """Issue #13: every row of the default run has min clearance >= -1e-9 m and no agent in an
    obstacle (measured: +3e-9 m / +4e-9 m, the 1e-9 relative margin); every agent gets
    through (Circle: within 1 m of its goal at 1000 s; Blocks: within 20 m, Blocks.cc's own
    criterion, its 25 agents per group share one goal); with the layer off the same runs
    overlap as RVO2 does."""
    res = Simulation(load_scenario(name, {"duration": duration})).run()
    pc, oc = _clearances(res)
    assert pc.min() >= -1e-9 and oc.min() >= -1e-9
    goals = res.scenario.agents.goals
    assert np.hypot(*(res.positions[-1] - goals).T).max() < (1.0 if name == "circle" else 20.0)
    off = Simulation(load_scenario(name, {"duration": duration,
                                          "collision_avoidance.safety": False})).run()
    pc_off, _ = _clearances(off)
    # RVO2's own overlaps: 0.56 m deep in Circle, 0.10 m in Blocks (issue #13's table)
    assert pc_off.min() < (-0.5 if name == "circle" else -0.05)


def test_paper1_horizons_sweep_no_deadlock_no_overlap():
    """Issue #13: the paper-1-horizons sweep with the defaults has deadlock rate 0 and no
    overlap at every horizon (here 10 of its 200 starts per horizon, in-process; the full
    800 runs are measured in docs/safety.md)."""
    from orcaform.sweep import default_runner, load_sweep, plan_sweep

    spec = load_sweep("paper-1-horizons")
    cases = [c for c in plan_sweep(spec) if c.seed < 10]
    assert len(cases) == 40
    for case in cases:
        m = default_runner(case.base, dict(case.overrides))
        assert not m["deadlock"] and m["collisions"] == 0, case.run_id
        assert m["min_clearance"] >= 0.0
