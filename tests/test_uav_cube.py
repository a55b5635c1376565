"""3-D runs with collision avoidance (orcaform.orca3d): the uav-cube scenario, RVO2-3D's
symmetric cube swap, and a 2-D scenario padded to 3-D."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from orcaform.cli import main
from orcaform.formation import pad
from orcaform.metrics import pair_clearance
from orcaform.scenario import load_scenario, scenario_from_dict
from orcaform.simulation import Simulation
from orcaform.solids import Sphere

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@functools.cache
def _uav_cube(avoidance: bool = True):
    return Simulation(load_scenario("uav-cube"), collision_avoidance=avoidance).run()


def test_uav_cube_is_what_the_issue_asks_for():
    sc = load_scenario("uav-cube")
    assert sc.dim == 3 and sc.n_agents == 8 and (sc.k1, sc.k2) == (1.5, 3.5)
    a = sc.agents
    for key, value in dict(radius=0.3, max_speed=10, neighbor_dist=5, max_neighbors=5,
                           time_horizon=5, time_horizon_obst=5).items():  # fmt: skip
        np.testing.assert_array_equal(getattr(a, key), value)  # Table 1, as paper-1
    h = sc.formation.offsets
    edges = np.linalg.norm(h[:, None] - h[None], axis=-1)
    assert np.isclose(np.sort(edges[0])[1], 10.0)  # a cube of side 10
    ((t, h1),) = sc.formation.changes
    assert t == 100.0
    np.testing.assert_array_equal(h1, -h)  # everybody to the diagonally opposite vertex
    topo = sc.topology()
    # a spanning tree rooted at the leader: 9 nodes, 8 links, everybody reachable
    assert len(sc.graph.edges) + len(sc.graph.leader) == sc.n_agents
    assert topo.has_spanning_tree()
    assert sc.leader.trajectory == "helix" and sc.leader.params["climb"] > 0
    (sphere,) = sc.solids
    assert isinstance(sphere, Sphere)


def test_uav_cube_avoids_everything_and_re_forms():
    res = _uav_cube()
    m = res.metrics()
    assert res.positions.shape == (4001, 8, 3)
    assert res.safety  # the default no-overlap layer (orcaform.safety3d) is on in 3-D
    assert m["collisions"] == 0 and m["min_clearance"] >= 0.0  # no overlap at any step
    assert m["obstacle_collisions"] == 0 and m["min_obstacle_clearance"] >= 0.0
    assert not m["deadlock"]
    assert len(m["phases"]) == 2
    for ph in m["phases"]:  # the cube re-forms before the swap and at the end
        assert ph["error_max_end"] < 0.01
    # the sphere is on the path: follower 8 has to go round it (it would go through it)
    assert m["min_obstacle_clearance"] < 0.01
    # the default jam resolution acts only while follower 8 goes round the sphere (its
    # neighbours wait for it, far from their slots, for the detector's 3 s window) and each
    # such episode clears at once
    log = res.deadlock_log
    for e in log["episodes"]:
        assert 50.0 < e["detected"] < 60.0 and e["cleared"] is not None
    # plain ORCA-3D (resolution off) meets every requirement as well
    plain = Simulation(load_scenario("uav-cube", {"collision_avoidance.deadlock": "off"})).run()
    mp = plain.metrics()
    assert mp["collisions"] == 0 and mp["obstacle_collisions"] == 0 and not mp["deadlock"]
    assert all(ph["error_max_end"] < 0.01 for ph in mp["phases"])


def test_uav_cube_without_avoidance_overlaps():
    m = _uav_cube(False).metrics()
    assert m["collisions"] > 0 and m["min_clearance"] < -0.3  # the eight meet at the centre
    assert 100.0 < m["first_collision_time"] < 110.0
    assert m["obstacle_collisions"] > 0  # and follower 8 flies through the sphere
    for ph in m["phases"]:  # the formation law alone re-forms the cube (to the same 0.2 mm)
        assert ph["error_max_end"] < 0.01


def test_rvo2_3d_symmetric_cube_swap_freezes_in_plain_orca3d():
    """RVO2-3D's paper_params_3d (tests/data/rvo2-3d/README): plain ORCA-3D (jam resolution
    off) stops the eight agents in a tiny cube around the centre for good (the double build:
    edge 0.6000000238 at step 3657).  By 120 s they sit on the corners of that cube, stopped,
    and never pass."""
    sc = load_scenario(EXAMPLES / "cube_swap_3d.toml", {"collision_avoidance.deadlock": "off"})
    res = Simulation(sc).run()
    m = res.metrics()
    assert m["collisions"] == 0
    assert m["deadlock"] and m["deadlock_unresolved_agents"] == list(range(1, 9))
    end = res.positions[-1]
    # a cube of edge 0.6 = the combined radius, neighbours just touching (1e-6: ORCA's
    # collision-free steps approach contact from outside at a shrinking rate)
    np.testing.assert_allclose(np.abs(end), 0.3, atol=1e-6)
    assert np.all(np.linalg.norm(res.velocities[-1], axis=1) < 1e-3)
    # exactly symmetric throughout: every agent has the same |x| = |y| = |z| (to rounding)
    np.testing.assert_allclose(np.abs(end), np.abs(end[0, 0]), rtol=1e-9)


def test_default_jam_resolution_frees_the_cube_swap_in_3d():
    """The same defaults as in 2-D (``deadlock = "resolve"``): the jammed agents turn their
    detour to the right about the vertical axis, then escalate to the seeded turn; all eight
    reach the opposite corners without any overlap."""
    res = Simulation(load_scenario(EXAMPLES / "cube_swap_3d.toml")).run()
    m = res.metrics()
    assert m["collisions"] == 0 and m["min_clearance"] >= 0.0
    assert m["deadlock_unresolved_agents"] == []
    assert m["formation_error_max"] < 0.01  # every agent at its goal
    log = res.deadlock_log
    assert log is not None and log["count"] > 0 and {e["agent"] for e in log["episodes"]} == set(
        range(1, 9))  # every one of the eight was jammed and steered


def _padded(sc2):
    raw = dict(sc2.raw)
    raw["agents"] = {**raw["agents"], "positions": pad(sc2.agents.positions).tolist(),
                     "velocities": pad(sc2.agents.velocities).tolist()}  # fmt: skip
    lead = {k: (list(v) + [0.0] if k in ("start", "velocity") else v)
            for k, v in raw["leader"].items()}  # fmt: skip
    raw["leader"] = lead
    raw["formation"] = {"offsets": pad(sc2.formation.offsets).tolist(),
                        "changes": [{"time": t, "offsets": pad(h).tolist()}
                                    for t, h in sc2.formation.changes]}  # fmt: skip
    return scenario_from_dict(raw, source="padded")


@pytest.mark.parametrize("name", ["paper-1", "paper-2"])
def test_padded_2d_scenario_with_avoidance(name):
    """ORCA-3D on agents in one plane keeps them in it exactly and solves the same problems,
    but RVO2-3D's linear programs are not RVO2's: the paths agree until the first step where
    ORCA binds differently, then differ by up to a few metres during the crossing (docs/3d.md
    has the numbers), and both runs re-form to the same error."""
    sc2 = load_scenario(name)
    r2, r3 = Simulation(sc2).run(), Simulation(_padded(sc2)).run()
    np.testing.assert_array_equal(r3.positions[..., 2], 0.0)
    m2, m3 = r2.metrics(), r3.metrics()
    assert m3["collisions"] == m2["collisions"] == 0
    assert not m3["deadlock"]
    for p2, p3 in zip(m2["phases"], m3["phases"]):
        assert p3["error_max_end"] < 0.01 and p2["error_max_end"] < 0.01
        assert abs(p3["settle_time"] - p2["settle_time"]) < 1.0
    d = np.linalg.norm(r3.positions[..., :2] - r2.positions, axis=-1).max(axis=1)
    if name == "paper-1":
        # the contraction before the swap: ORCA never changes a velocity in either engine
        assert d[r2.time < 100.0].max() == 0.0
    assert d.max() < 5.0


def test_sphere_example_starts_like_rvo2_3d(rvo2_3d_reference_dir):
    import json

    sc = load_scenario("sphere")
    meta = json.loads((rvo2_3d_reference_dir / "sphere.json").read_text())
    assert sc.n_agents == meta["num_agents"] == 812 and sc.dt == meta["time_step"]
    start = np.array([a["position"] for a in meta["agents"]])
    np.testing.assert_array_equal(sc.agents.positions, start)
    np.testing.assert_array_equal(sc.agents.goals, -start)
    # the three pairs that overlap at step 0 in the example
    _, _, overlaps = pair_clearance(sc.agents.positions[None], sc.agents.radius)
    assert overlaps[0] == 3


def test_cli_3d_run_with_avoidance(tmp_path):
    out = tmp_path / "u"
    assert main(["run", "uav-cube", "--duration", "3", "--out", str(out), "--no-progress",
                 "--no-figures"]) == 0
    with np.load(out / "trajectory.npz") as z:
        assert z["positions"].shape == (61, 8, 3) and bool(z["collision_avoidance"])
