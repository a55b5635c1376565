"""The hybrid simulation loop and its result object."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from orcaform.errors import InputError
from orcaform.formation import ConsensusController
from orcaform.orca import compute_velocities
from orcaform.scenario import list_scenarios, load_scenario
from orcaform.simulation import Simulation, SimulationResult, clamp_speed, goal_velocities

# Every built-in runs here; the long ones are shortened (the full paper runs are in
# test_paper.py, the full circle/blocks runs are too long for the suite).
SHORT = {"circle": 120.0, "blocks": 60.0}  # long enough for the crowds to meet
SHORT["avo-circle"] = 60.0  # the start only; the full run is in test_avo_loop.py
SHORT["sphere"] = 10.0  # 812 agents in 3-D: the start (and its three overlapping pairs)


@pytest.mark.parametrize("name", list_scenarios())
def test_every_builtin_runs(name):
    over = {"duration": SHORT[name]} if name in SHORT else None
    sc = load_scenario(name, over)
    res = Simulation(sc).run()
    T, n, d = sc.n_steps // sc.record_every + 1, sc.n_agents, sc.dim
    if sc.n_steps % sc.record_every:
        T += 1  # the last step is always recorded
    assert res.positions.shape == res.velocities.shape == res.pref_velocities.shape == (T, n, d)
    assert res.offsets.shape == (T, n, d) and res.leader_position.shape == (T, d)
    assert res.time.shape == (T,) and res.time[0] == 0.0
    np.testing.assert_array_equal(res.positions[0], sc.agents.positions)
    assert np.all(np.isfinite(res.positions))
    speed = np.linalg.norm(res.velocities, axis=-1)
    # ORCA exceeds max_speed only by the LP's rounding, 16 u (|p| + R)^2 / R (see
    # test_orca_properties.speed_rounding_bound): 1e-9 R covers line points |p| up to ~700 R
    # (measured here: no speed above max_speed at all)
    assert np.all(speed <= sc.agents.max_speed * (1 + 1e-9))
    m = res.metrics()
    assert m["n_agents"] == n and m["n_steps"] == sc.n_steps


def test_hybrid_step_by_hand():
    """Rows k -> k+1 follow the documented step exactly (controller, clamp, ORCA, update)."""
    sc = load_scenario("paper-1", {"duration": 2.0})
    res = Simulation(sc).run()
    ctl = ConsensusController(sc.topology(), sc.k1, sc.k2)
    a = sc.agents
    for k in (0, 7, 39):
        p, v = res.positions[k], res.velocities[k]
        u = ctl.acceleration(p, v, sc.formation.offsets, res.leader_position[k],
                             res.leader_velocity[k], [0.0, 0.0])  # fmt: skip
        vp = clamp_speed(v + u * sc.dt, a.max_speed)
        np.testing.assert_array_equal(res.pref_velocities[k], vp)
        vn = compute_velocities(p, v, vp, time_step=sc.dt, radius=a.radius,
                                max_speed=a.max_speed, neighbor_dist=a.neighbor_dist,
                                max_neighbors=a.max_neighbors, time_horizon=a.time_horizon,
                                time_horizon_obst=a.time_horizon_obst)  # fmt: skip
        np.testing.assert_array_equal(res.velocities[k + 1], vn)
        np.testing.assert_array_equal(res.positions[k + 1], p + vn * sc.dt)


def test_avoidance_off_means_v_new_is_v_pref():
    res = Simulation("paper-1", collision_avoidance=False).run()
    assert not res.collision_avoidance
    np.testing.assert_array_equal(res.velocities[1:], res.pref_velocities[:-1])


def test_offsets_switch_at_the_change_step():
    res = Simulation(load_scenario("paper-1", {"duration": 101.0}),
                     collision_avoidance=False).run()  # fmt: skip
    sc = res.scenario
    k = sc.change_steps()[0]
    np.testing.assert_array_equal(res.offsets[k - 1], sc.formation.offsets)
    np.testing.assert_array_equal(res.offsets[k], sc.formation.changes[0][1])
    np.testing.assert_array_equal(res.change_times, [100.0])
    assert res.time[k] == pytest.approx(100.0, rel=1e-15)  # k * dt: one rounding


def test_change_after_the_end_is_dropped():
    res = Simulation(load_scenario("paper-1", {"duration": 5.0})).run()
    assert res.change_times.size == 0


def test_record_every_keeps_first_and_last():
    over = {"duration": 10.0, "dt": 0.05}  # 200 steps
    full = Simulation(load_scenario("paper-2", over)).run()
    sub = Simulation(load_scenario("paper-2", {**over, "record_every": 7})).run()
    np.testing.assert_array_equal(sub.step, list(range(0, 200, 7)) + [200])
    np.testing.assert_array_equal(sub.positions, full.positions[sub.step])
    np.testing.assert_array_equal(sub.offsets, full.offsets[sub.step])


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_same_scenario_and_seed_give_bit_identical_npz(tmp_path: Path):
    sc = load_scenario("blocks", {"duration": 10.0})  # uses the random perturbation
    a = Simulation(sc).run().save(tmp_path / "a.npz")
    b = Simulation(sc).run().save(tmp_path / "b.npz")
    assert _sha(a) == _sha(b)
    c = Simulation(sc.with_overrides({"seed": 2})).run().save(tmp_path / "c.npz")
    assert _sha(c) != _sha(a)  # the seed matters where randomness is used
    d1 = Simulation("paper-1").run().save(tmp_path / "d1.npz")
    d2 = Simulation("paper-1").run().save(tmp_path / "d2.npz")
    assert _sha(d1) == _sha(d2)


def test_saved_npz_has_the_documented_arrays(tmp_path: Path):
    res = Simulation(load_scenario("paper-1", {"duration": 1.0})).run()
    with np.load(res.save(tmp_path / "t.npz")) as z:
        assert z["time"].shape == (21,)
        assert z["positions"].shape == z["offsets"].shape == (21, 4, 2)
        assert z["leader_position"].shape == (21, 2)
        np.testing.assert_array_equal(z["velocities"], res.velocities)
        assert float(z["dt"]) == 0.05


def test_to_pandas_is_tidy():
    res = Simulation(load_scenario("paper-1", {"duration": 1.0})).run()
    df = res.to_pandas()
    assert len(df) == 21 * 4
    assert list(df.columns[:3]) == ["time", "step", "agent"]
    row = df[(df.step == 20) & (df.agent == 3)].iloc[0]
    assert row.x == res.positions[20, 2, 0] and row.ey == res.formation_error[20, 2, 1]


def test_goal_scenario_preferred_velocity_rule():
    sc = load_scenario("circle", {"duration": 1.0})
    res = Simulation(sc).run()
    g = sc.agents.goals - sc.agents.positions
    expect = g / np.hypot(g[:, 0], g[:, 1])[:, None]  # unit preferred speed (Circle.cc)
    # unit vectors normalised in perhaps another order: a rounding or two of components <= 1
    np.testing.assert_allclose(res.pref_velocities[0], expect, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(res.leader_position, 0.0)


@given(
    st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=1, max_size=8),
    st.floats(0.1, 4.0),
)
def test_clamp_speed_properties(vels, vmax):
    v = np.array(vels, dtype=np.float64)
    out = clamp_speed(v, np.full(len(v), vmax))
    speed = np.hypot(out[:, 0], out[:, 1])
    # v * fl(vmax / |v|): hypot, division, product and the hypot above round once each, 4 u
    assert np.all(speed <= vmax * (1 + 1e-15))
    slow = np.hypot(v[:, 0], v[:, 1]) <= vmax
    np.testing.assert_array_equal(out[slow], v[slow])
    fast = ~slow
    # direction kept: both sides are v vmax up to ~4 u relative, |v vmax| <= 5 * 4
    np.testing.assert_allclose(out[fast] * np.hypot(*v[fast].T)[:, None],
                               v[fast] * speed[fast][:, None], rtol=0, atol=1e-13)  # fmt: skip


def test_goal_velocities_arrive_in_one_step_when_close():
    p = np.array([[0.0, 0.0], [0.0, 0.0]])
    goals = np.array([[10.0, 0.0], [0.1, 0.0]])
    v = goal_velocities(p, goals, np.array([2.0, 2.0]), 0.25)
    np.testing.assert_allclose(v, [[2.0, 0.0], [0.4, 0.0]], rtol=1e-15)  # 0.1 / 0.25: a rounding


def test_result_plot_rejects_unknown_kind():
    res = Simulation(load_scenario("paper-1", {"duration": 0.5})).run()
    assert isinstance(res, SimulationResult)
    with pytest.raises(ValueError, match="kind"):
        res.plot("histogram")


EXAMPLES = Path(__file__).parents[1] / "examples"


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_example_scenarios_run(path):
    sc = load_scenario(path)
    m = Simulation(sc).run().metrics()
    assert m["collisions"] == 0 and m["obstacle_collisions"] == 0
    if path.stem.endswith("_stall"):
        # shipped to show ORCA's face-on stall: it must be detected and reported, not hidden
        assert m["deadlock"] and m["deadlock_agents"] == [3, 5]
        assert 30.0 < m["deadlock_first_time"] < 45.0
        assert m["deadlock_unresolved_agents"] == []  # freed when the leader turns
    else:
        # jams may happen (ring24, triangle_swap ship one), but none is left at the end
        assert m["deadlock_unresolved_agents"] == []


def test_example_scripts_run(tmp_path: Path, capsys):
    import runpy

    mod = runpy.run_path(str(EXAMPLES / "quickstart.py"))
    summary = mod["main"](tmp_path)
    assert summary["orca"]["collisions"] == 0 and summary["no-avoidance"]["collisions"] > 0
    assert (tmp_path / "orca-trajectories.png").stat().st_size > 10_000
    assert "min clearance" in capsys.readouterr().out


def test_a_run_too_large_for_memory_is_refused_up_front():
    import subprocess
    import sys

    sc = load_scenario("paper-1", {"duration": 1e9})
    with pytest.raises(InputError, match="duration = 1e\\+09 s .* GiB"):
        Simulation(sc).run()
    # recording every k-th row shrinks the estimate accordingly
    from orcaform.simulation import run_memory_estimate

    assert run_memory_estimate(4, 4000, 1) > run_memory_estimate(4, 4000, 10) > 0
    # and the CLI says so in one line, exit code 2
    r = subprocess.run([sys.executable, "-m", "orcaform", "run", "paper-1", "--duration", "1e12",
                        "--no-figures"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "duration" in r.stderr
