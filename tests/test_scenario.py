"""Scenario files: built-ins, overrides, and one test per kind of user mistake."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from orcaform.errors import GraphError, ScenarioError
from orcaform.graph import paper_fig2
from orcaform.scenario import list_scenarios, load_scenario, scenario_from_dict

BUILTINS = ["avo-circle", "blocks", "circle", "paper-1", "paper-1-avo", "paper-2", "sphere",
            "uav-cube"]


def test_builtins_listed_and_load():
    assert list_scenarios() == BUILTINS
    for name in BUILTINS:
        sc = load_scenario(name)
        assert sc.name == name
        assert sc.source == f"builtin:{name}"
        assert sc.agents.positions.dtype == np.float64
        assert sc.agents.radius.shape == (sc.n_agents,)


def test_paper1_matches_the_decisions():
    sc = load_scenario("paper-1")
    assert (sc.dt, sc.duration, sc.n_steps) == (0.05, 200.0, 4000)
    assert (sc.k1, sc.k2) == (1.5, 3.5)
    a = sc.agents
    np.testing.assert_array_equal(a.positions, [[-10, -10], [10, -10], [-10, 10], [10, 10]])
    np.testing.assert_array_equal(a.velocities, 0.0)
    for key, value in dict(radius=0.3, max_speed=10, neighbor_dist=5, max_neighbors=5,
                           time_horizon=5, time_horizon_obst=5).items():  # fmt: skip
        np.testing.assert_array_equal(getattr(a, key), value)
    # the graph is the formation module's reading of Fig. 2
    assert (sc.topology().lb_matrix() != paper_fig2().lb_matrix()).nnz == 0
    h0 = sc.formation.offsets
    (t1, h1), = sc.formation.changes
    assert t1 == 100.0 and sc.change_steps() == [2000]
    np.testing.assert_array_equal(h0, [[-5, -5], [5, -5], [-5, 5], [5, 5]])
    np.testing.assert_array_equal(h1, h0[[3, 2, 1, 0]])  # 1<->4, 2<->3
    pos, vel, _ = sc.leader_trajectory().state(np.array([0.0, 10.0]))
    # start + velocity t with t = 0, 10: exact up to the rounding of 0.2 * 10
    np.testing.assert_allclose(pos, [[0, 0], [2, 0]], rtol=1e-15, atol=0)
    np.testing.assert_array_equal(vel, [[0.2, 0], [0.2, 0]])


def test_paper2_sine_leader_and_diagonal_targets():
    sc = load_scenario("paper-2")
    t = np.linspace(0, 200, 41)
    pos, _, _ = sc.leader_trajectory().state(t)
    # x: the normal is (-0, 1), so the sine adds 5 |n_x| <= 3e-16 even if n came from an angle;
    # y may group 2 pi t / 40 differently: a rounding of the argument (<= u 10 pi) moves 5 sin
    # by <= 2e-14
    np.testing.assert_allclose(pos[:, 0], 0.2 * t, rtol=0, atol=1e-15)
    np.testing.assert_allclose(pos[:, 1], 5 * np.sin(2 * np.pi * t / 40), rtol=0, atol=1e-13)
    # each follower's slot is diagonally across from its start (relative to the leader at 0)
    np.testing.assert_array_equal(sc.formation.offsets, -0.5 * sc.agents.positions)
    assert sc.formation.changes == ()


def test_circle_and_blocks_follow_rvo2(rvo2_reference_dir: Path):
    for name, ref in (("circle", "circle250"), ("blocks", "blocks")):
        sc = load_scenario(name)
        meta = json.loads((rvo2_reference_dir / f"{ref}.json").read_text())
        agents = meta["agents"]
        assert sc.n_agents == len(agents)
        assert sc.dt == meta["time_step"]
        np.testing.assert_array_equal(sc.agents.positions, [a["position"] for a in agents])
        np.testing.assert_array_equal(sc.agents.goals, [a["goal"] for a in agents])
        for key in ("radius", "max_speed", "neighbor_dist", "max_neighbors", "time_horizon",
                    "time_horizon_obst"):  # fmt: skip
            np.testing.assert_array_equal(getattr(sc.agents, key), [a[key] for a in agents])
        np.testing.assert_array_equal(sc.agents.pref_speed, 1.0)
        assert len(sc.obstacles) == len(meta["obstacles"])
        for mine, theirs in zip(sc.obstacles, meta["obstacles"]):
            np.testing.assert_array_equal(mine, theirs)
        assert not sc.is_formation
    assert load_scenario("blocks").agents.pref_noise == 1e-4
    assert load_scenario("circle").agents.pref_noise == 0.0


def test_overrides_dotted_keys_and_per_agent_lists():
    sc = load_scenario("paper-1", {"dt": 0.02, "agents.time_horizon": [1, 2, 3, 4],
                                   "collision_avoidance.enabled": False})  # fmt: skip
    assert sc.dt == 0.02 and sc.n_steps == 10000
    np.testing.assert_array_equal(sc.agents.time_horizon, [1, 2, 3, 4])
    assert sc.collision_avoidance is False
    assert sc.change_steps() == [5000]
    again = sc.with_overrides({"duration": 10.0})
    assert again.n_steps == 500 and again.dt == 0.02


def test_n_steps_tolerates_rounding():
    sc = load_scenario("paper-1", {"dt": 0.1, "duration": 0.3})
    assert sc.n_steps == 3  # 0.3 / 0.1 = 2.9999999999999996
    assert load_scenario("paper-1", {"dt": 0.04, "duration": 0.1}).n_steps == 3  # ceil


def test_file_loading_and_name_default(tmp_path: Path):
    src = (Path(__file__).parents[1] / "src/orcaform/scenarios/paper-1.toml").read_text()
    f = tmp_path / "my-run.toml"
    f.write_text(src.replace('name = "paper-1"\n', ""))
    sc = load_scenario(f)
    assert sc.name == "my-run" and sc.source == str(f)


# --------------------------------------------------------------------------- mistakes


def _err(overrides=None, name="paper-1", exc=ScenarioError) -> str:
    with pytest.raises(exc) as info:
        load_scenario(name, overrides)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def test_unknown_scenario_name_lists_builtins():
    msg = _err(name="paper-3")
    assert "paper-3" in msg and "paper-1" in msg and "circle" in msg


def test_malformed_toml(tmp_path: Path):
    f = tmp_path / "bad.toml"
    f.write_text("dt = 0.05\n[agents\nradius = 1\n")
    with pytest.raises(ScenarioError, match="malformed TOML"):
        load_scenario(f)


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"agents.radiuss": 0.3}, "unknown key 'agents.radiuss'"),
        ({"colour": "red"}, "unknown key 'colour'"),
        ({"leader.amplitude": 3.0}, "unknown key 'leader.amplitude' for trajectory 'line'"),
        ({"formation.changes": [{"time": 50.0, "offsets": [[0, 0]] * 4, "when": 1}]},
         "unknown key 'formation.changes[0].when'"),
    ],
)
def test_unknown_keys_are_named(overrides, needle):
    assert needle in _err(overrides)


@pytest.mark.parametrize(
    ("overrides", "key", "expected"),
    [
        ({"dt": "0.05"}, "dt", "a finite number > 0"),
        ({"dt": -0.05}, "dt", "> 0"),
        ({"duration": 0}, "duration", "> 0"),
        ({"seed": 1.5}, "seed", "an integer"),
        ({"seed": True}, "seed", "an integer"),
        ({"agents.radius": -1}, "agents.radius", "> 0"),
        ({"agents.radius": [0.3, 0.3]}, "agents.radius", "one per agent"),
        ({"agents.max_neighbors": 2.5}, "agents.max_neighbors", "an integer >= 1"),
        ({"agents.positions": [[0, 0], [1]]}, "agents.positions[1]", "a point [x, y]"),
        ({"agents.max_speed": math.inf}, "agents.max_speed", "finite"),
        ({"control.k1": 0}, "control.k1", "> 0"),
        ({"graph.directed": "yes"}, "graph.directed", "true or false"),
        ({"graph.edges": [[1, 5]]}, "graph.edges[0]", "between 1 and 4"),
        ({"graph.edges": [[1, 1]]}, "graph.edges[0]", "no self-loops"),
        ({"leader.trajectory": "spiral"}, "leader.trajectory", "'sine'"),
        ({"leader.velocity": [1, 2, 3]}, "leader.velocity", "a point"),
        ({"formation.offsets": [[0, 0]] * 3}, "formation.offsets", "4 points"),
        ({"formation.changes": [{"time": -1.0, "offsets": [[0, 0]] * 4}]},
         "formation.changes[0].time", "> 0"),
        ({"formation.changes": [{"time": 50.0, "offsets": [[0, 0]] * 5}]},
         "formation.changes[0].offsets", "4 points"),
        ({"collision_avoidance.enabled": 1}, "collision_avoidance.enabled", "true or false"),
        ({"metrics.settle_tolerance": -1}, "metrics.settle_tolerance", "> 0"),
        ({"record_every": 0}, "record_every", ">= 1"),
    ],
)
def test_bad_values_name_key_value_and_expectation(overrides, key, expected):
    msg = _err(overrides)
    assert msg.startswith("builtin:paper-1: ")
    assert f"{key} = " in msg and expected in msg
    if key in overrides:  # the value as given (nested keys show the inner value)
        assert repr(overrides[key])[:20] in msg


def test_error_key_attribute():
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper-1", {"agents.radius": 0})
    assert info.value.key == "agents.radius"


def test_missing_tables_and_mixing_kinds():
    assert "missing table [leader]" in _err_dict(drop="leader")
    assert "agents.goals" in _err({"agents.goals": [[0, 0]] * 4})


def _err_dict(drop: str) -> str:
    raw = dict(load_scenario("paper-1").raw)
    del raw[drop]
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(raw, source="x.toml")
    return str(info.value)


def test_graph_without_spanning_tree_names_unreachable_followers():
    with pytest.raises(GraphError) as info:
        load_scenario("paper-1", {"graph.edges": [[1, 2], [3, 4]]})
    assert info.value.unreachable == [3, 4]
    assert "followers 3, 4 cannot be reached" in str(info.value)
    # directed: [j, i] means j sends to i; 3 -> 1 does not let the leader reach 3
    with pytest.raises(GraphError) as info:
        load_scenario("paper-1", {"graph.directed": True,
                                  "graph.edges": [[1, 2], [3, 1], [2, 4]]})  # fmt: skip
    assert info.value.unreachable == [3]
    load_scenario("paper-1", {"graph.directed": True, "graph.edges": [[1, 2], [1, 3], [2, 4]]})


def test_leader_values_checked_by_the_leader_module():
    msg = _err({"leader.trajectory": "sine", "leader.amplitude": 1.0, "leader.period": 10.0,
                "leader.velocity": [0.0, 0.0]})  # fmt: skip
    assert msg.startswith("builtin:paper-1: leader")


@pytest.mark.parametrize(
    "vertices, needle",
    [
        ([[1.0, -1.0], [2.0, -1.0], [2.0, -1.0], [1.0, -2.0]], "repeats a vertex"),
        ([[1.0, 1.0], [2.0, 1.0], [1.0, 1.0]], "repeats a vertex"),  # last -> first
        ([[1.0, 1.0]], "obstacles[1].vertices"),
    ],
)
def test_bad_obstacle_polygons_are_rejected_at_load_naming_the_key(vertices, needle):
    poly = [[-10.0, 10.0], [-8.0, 10.0], [-8.0, 12.0]]
    with pytest.raises(ScenarioError) as info:
        load_scenario("blocks", {"obstacles": [{"vertices": poly}, {"vertices": vertices}]})
    assert info.value.key == "obstacles[1].vertices"
    assert needle in str(info.value) and "\n" not in str(info.value)
