"""Jam detection and resolution (orcaform.deadlock): kernels against the naive reference, one
test per mechanism, the fidelity switch bit for bit, and the cases of issue 13 end to end.

Every case here is deterministic: the only randomness is the seeded counter-based hash of the
escalation, so a run is one fixed trajectory; nothing depends on luck.
"""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from naive_deadlock import NaiveJam, naive_detour
from orcaform import Simulation, compute_metrics, load_scenario
from orcaform.deadlock import (
    EVENT_FIELDS,
    MECHANISMS,
    JamParams,
    JamResolver,
    _hash01,
    detour_velocities,
)
from orcaform.errors import InputError, ScenarioError
from orcaform.formation import optimal_assignment
from orcaform.simulation import _jam_resolver

EXAMPLES = Path(__file__).parents[1] / "examples"


def _dist(res):
    return np.hypot(*np.moveaxis(res.formation_error, -1, 0))  # (T, n)


# --------------------------------------------------------------------------- kernels


def _kernel_and_naive(n, dt, params, seed):
    r = JamResolver(n, dt, seed=seed, params=params)
    nv = NaiveJam(
        n, params.detect_distance, r.window_steps, params.progress, r.hold_steps,
        params.clear_distance, math.radians(params.side_angle), params.mechanism,
        params.escalate, params.side_turns, params.attempts, r.rest_steps, seed,
        params.hold_growth, r.max_hold_steps, params.turn_step, params.hold_per_metre / dt,
    )  # fmt: skip
    return r, nv


def _events(r):
    m = int(r.n_events[0])
    return [dict(zip(EVENT_FIELDS, row)) for row in r.events[:m].tolist()]


@settings(max_examples=60)
@given(
    seed=st.integers(0, 2**31),
    n=st.integers(1, 4),
    steps=st.integers(1, 120),
    window=st.sampled_from([0.5, 1.0, 2.0]),
    hold=st.sampled_from([0.5, 1.5]),
    mechanism=st.sampled_from(MECHANISMS),
    escalate=st.booleans(),
    attempts=st.integers(1, 4),
    resets=st.sets(st.integers(1, 119), max_size=3),
    growth=st.integers(1, 3),
    turn_step=st.sampled_from([0.0, 0.5, 1.0]),
    per_metre=st.sampled_from([0.0, 0.3, 1.0]),
)
def test_jam_update_matches_the_naive_reference(seed, n, steps, window, hold, mechanism, escalate,
                                                attempts, resets, growth, turn_step,
                                                per_metre):  # fmt: skip
    # error vectors: a random walk that often stalls, sometimes jumps back and sometimes
    # closes in, so every branch (progress, clear, repeat, give up, rest, reset) is visited
    rng = np.random.default_rng(seed)
    params = JamParams(window=window, hold=hold, mechanism=mechanism, escalate=escalate,
                       attempts=attempts, rest=3.0, progress=0.2, clear_distance=0.5,
                       hold_growth=growth, max_hold=4.0, turn_step=turn_step,
                       detect_distance=1.0, hold_per_metre=per_metre)  # fmt: skip
    r, nv = _kernel_and_naive(n, 0.25, params, seed)
    err = rng.uniform(-4, 4, size=(n, 2))
    for k in range(steps):
        move = rng.choice([0.0, 0.0, 0.05, 0.3, -0.3], size=(n, 1))
        err = err * (1.0 - move)
        reset = k in resets
        a_kernel = r.update(k, err, reset=reset).tolist()
        a_naive = nv.step(k, err, reset=reset)
        assert a_kernel == a_naive, k
        for i in range(n):
            if a_kernel[i]:
                assert r.angle[i] == nv.agents[i].angle
    naive_events = [{**e, "mechanism": MECHANISMS.index(e["mechanism"])} for e in nv.episodes]
    assert _events(r) == naive_events


@settings(max_examples=60)
@given(
    ex=st.floats(-50, 50), ey=st.floats(-50, 50), angle=st.floats(-math.pi, math.pi),
    sx=st.floats(-2, 2), sy=st.floats(-2, 2), speed=st.floats(0.1, 10), rate=st.floats(0.01, 5),
)  # fmt: skip
def test_detour_velocity_matches_the_formula(ex, ey, angle, sx, sy, speed, rate):
    if math.hypot(ex, ey) < 1e-6:
        return
    vp = np.array([[7.0, 7.0], [1.0, 2.0]])
    err = np.array([[ex, ey], [3.0, 4.0]])
    detour_velocities(vp, err, np.array([True, False]), np.array([angle, 1.0]), sx, sy,
                      np.array([speed, speed]), rate, 0.1)  # fmt: skip
    want = naive_detour(err[0], angle, (sx, sy), speed, rate, 0.1)
    # the same rotation and scaling, the product taken in another order: a few ulps of the
    # largest term (|V_slot| + speed <= 12 m/s)
    np.testing.assert_allclose(vp[0], want, rtol=0, atol=1e-13)
    assert vp[1].tolist() == [1.0, 2.0]  # inactive rows are not touched
    # relative to the slot the speed is min(speed, rate d, d / dt) and the turn is `angle`
    rel = vp[0] - [sx, sy]
    d = math.hypot(ex, ey)
    # (subtracting V_slot cancels digits: absolute, a few ulps of the 12 m/s largest term)
    assert abs(math.hypot(*rel) - min(speed, rate * d, d / 0.1)) < 1e-13


def test_escalation_sequence_of_one_agent_that_never_gets_closer():
    # 10 m from its target, never moving: side 90, side 180, two seeded turns, then rest
    p = JamParams(window=1.0, hold=1.0, rest=4.0, side_angle=90.0, hold_per_metre=0.0)
    r = JamResolver(1, 0.5, seed=7, params=p)
    err = np.array([[10.0, 0.0]])
    for k in range(40):
        r.update(k, err)
    eps = r.episodes(0.5)
    assert [e["mechanism"] for e in eps[:4]] == ["side", "side", "perturb", "perturb"]
    assert eps[3]["gave_up"] is not None and all(e["cleared"] is None for e in eps)
    # the first two turn by exactly 1 and 2 side angles to the right
    r2 = JamResolver(1, 0.5, seed=7, params=p)
    angles = []
    for k in range(20):  # episodes start at steps 2, 6, 10, 14 (window 2 + hold 2 steps)
        if r2.update(k, err)[0] and r2.angle[0] not in angles:
            angles.append(float(r2.angle[0]))
    assert angles[:2] == [-math.pi / 2, -math.pi]
    assert -math.pi / 2 <= angles[2] <= math.pi / 2 and angles[2] != angles[3]
    # after resting it starts over with the consistent rule
    assert eps[4]["mechanism"] == "side"
    assert eps[4]["detected"] - eps[3]["gave_up"] == pytest.approx(p.rest)


def test_an_agent_getting_closer_or_near_its_target_is_never_jammed():
    r = JamResolver(2, 0.25, params=JamParams())
    for k in range(400):
        # agent 1 approaches at 0.2 m/s (0.6 m per 3 s window > 0.25 m), agent 2 sits 0.9 m off
        err = np.array([[100.0 - 0.05 * k, 0.0], [0.0, 0.9]])
        assert not r.update(k, err).any()
    assert r.n_events[0] == 0


def test_a_formation_change_resets_progress_and_closes_episodes():
    r = JamResolver(1, 1.0, params=JamParams(window=2.0, hold=1.0, hold_per_metre=0.0))
    for k in range(4):
        r.update(k, np.array([[8.0, 0.0]]))
    assert r.n_events[0] == 1 and r.episode[0] == 0
    r.update(4, np.array([[12.0, 0.0]]), reset=True)
    assert r.episode[0] == -1 and r.best[0] == 12.0 and r.since[0] == 4
    assert r.episodes(1.0)[0]["cleared"] is None


def test_the_perturbation_is_seeded_and_spread():
    # counter-based: the same (seed, agent, step) gives the same number, others differ
    a = [_hash01(3, i, k) for i, k in itertools.product(range(40), range(50))]
    assert a == [_hash01(3, i, k) for i, k in itertools.product(range(40), range(50))]
    assert a != [_hash01(4, i, k) for i, k in itertools.product(range(40), range(50))]
    x = np.array(a)
    assert 0.0 <= x.min() and x.max() < 1.0
    # 2000 draws: each decile holds 200 +- 4.5 sigma (sigma = 13.4) -- a broken mixer fails
    counts = np.histogram(x, bins=10, range=(0, 1))[0]
    assert np.all(np.abs(counts - 200) < 60)


def test_resolver_parameters_are_checked():
    with pytest.raises(InputError, match="window"):
        JamResolver(2, 0.1, params=JamParams(window=0.0))
    with pytest.raises(InputError, match="mechanism"):
        JamResolver(2, 0.1, params=JamParams(mechanism="wiggle"))
    with pytest.raises(InputError, match="dt"):
        JamResolver(2, -1.0)


# --------------------------------------------------------------------------- the switch


@pytest.mark.parametrize("name", ["paper-1", "paper-2"])
def test_paper_scenarios_are_bit_identical_with_resolution_on(name):
    on = Simulation(load_scenario(name)).run()
    off = Simulation(load_scenario(name, {"collision_avoidance.deadlock": "off"})).run()
    a, b = on.arrays(), off.arrays()
    assert a.keys() == b.keys()
    for key in a:
        assert np.asarray(a[key]).tobytes() == np.asarray(b[key]).tobytes(), key
    assert on.deadlock_log["count"] == 0 and on.deadlock_log["active_steps"] == 0
    assert off.deadlock_log is None


def test_no_resolution_without_collision_avoidance():
    sc = load_scenario("paper-1", {"collision_avoidance.enabled": False})
    assert sc.deadlock == "resolve" and _jam_resolver(sc) is None


def test_scenario_keys_are_validated():
    with pytest.raises(ScenarioError, match=r"collision_avoidance.deadlock = 'on': expected "
                       r"'resolve' or 'off'") as exc:  # fmt: skip
        load_scenario("paper-1", {"collision_avoidance.deadlock": "on"})
    assert exc.value.key == "collision_avoidance.deadlock"
    with pytest.raises(ScenarioError, match="formation.assignment = 'best'"):
        load_scenario("paper-1", {"formation.assignment": "best"})
    assert load_scenario("paper-1").formation.assignment == "fixed"
    r = subprocess.run([sys.executable, "-m", "orcaform", "run", "paper-1", "--no-figures",
                        "--set", "collision_avoidance.deadlock=true"],
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "collision_avoidance.deadlock = True: expected 'resolve' or 'off'" in r.stderr


# --------------------------------------------------------------------------- mechanisms


def test_side_rule_ring24_keeps_its_symmetry_and_reaches_the_antipodes():
    sc = load_scenario(EXAMPLES / "ring24.toml")
    off = Simulation(sc.with_overrides({"collision_avoidance.deadlock": "off"})).run()
    assert _dist(off)[-1].min() > 20.0  # plain ORCA: frozen in a ring, as RVO2's circle32
    res = Simulation(sc).run()
    m = compute_metrics(res)
    assert _dist(res)[-1].max() < 1.0 and m["collisions"] == 0
    # The safety layer never acts here (ORCA's passes are exact-accepted, docs/safety.md):
    # the default run is the resolution on plain ORCA, bit for bit.
    plain = Simulation(sc.with_overrides({"collision_avoidance.safety": False})).run()
    assert m["safety_steps"] == 0
    assert np.array_equal(res.positions, plain.positions)
    log = m["deadlock_resolution"]
    assert log["by_mechanism"] == {"side": log["episodes"]} and log["cleared"] == 24
    # every agent is found jammed at the same step (symmetry) and turned the same way
    assert len({e["detected"] for e in log["log"]}) * 24 == log["episodes"]
    # the trajectory stays symmetric under the rotation by 2 pi / 24 that maps agent i to
    # i + 1.  The start positions are symmetric to rounding (1e-14); the roundabout through
    # the centre is an unstable symmetric motion that amplifies it, to 4e-6 m by t = 110 s
    # (measured); as the agents crowd back onto the outer ring it grows to 0.19 m for 3 s
    # (t = 112-115 s, measured) and at the goals it is 1e-14 again
    P = res.positions
    c, s = math.cos(2 * math.pi / 24), math.sin(2 * math.pi / 24)
    rot = np.stack([c * P[..., 0] - s * P[..., 1], s * P[..., 0] + c * P[..., 1]], -1)
    asym = np.abs(rot - np.roll(P, -1, axis=1)).max(axis=(1, 2))
    assert asym[res.time < 110.0].max() < 1e-4 and asym[-1] < 1e-12


def test_side_rule_triangle_swap_reforms():
    sc = load_scenario(EXAMPLES / "triangle_swap.toml")
    off = Simulation(sc.with_overrides({"collision_avoidance.deadlock": "off"})).run()
    assert compute_metrics(off)["deadlock_unresolved_agents"] == [1, 2, 3]
    res = Simulation(sc).run()
    m = compute_metrics(res)
    assert _dist(res)[-1].max() < 1e-9 and not m["deadlock"] and m["collisions"] == 0
    assert m["deadlock_resolution"]["episodes"] == m["deadlock_resolution"]["cleared"] == 3


def test_side_rule_paper1_short_horizon_swap_completes():
    sc = load_scenario("paper-1", {"agents.time_horizon": 0.5, "agents.time_horizon_obst": 0.5})
    # jammed for good without resolution (plain ORCA)
    off = Simulation(sc.with_overrides({"collision_avoidance.deadlock": "off",
                                        "collision_avoidance.safety": False})).run()
    assert _dist(off)[-1].min() > 5.0
    res = Simulation(sc).run()
    m = compute_metrics(res)
    assert _dist(res)[-1].max() < 0.01  # re-formed: formation error < 1 cm at t = 200 s
    assert not m["deadlock"] and m["collisions"] == 0
    log = m["deadlock_resolution"]
    assert log["episodes"] >= 1 and log["cleared"] == log["episodes"]
    assert all(100.0 < e["detected"] < 110.0 for e in log["log"])  # found early in the swap


def test_perturbation_mechanism_alone_resolves_the_triangle(monkeypatch):
    import orcaform.simulation as simulation

    sc = load_scenario(EXAMPLES / "triangle_swap.toml")
    monkeypatch.setattr(simulation, "_jam_resolver", lambda s: JamResolver(
        s.n_agents, s.dt, seed=s.seed, params=JamParams(mechanism="perturb")))  # fmt: skip
    a = Simulation(sc).run()
    assert _dist(a)[-1].max() < 1e-9
    assert set(compute_metrics(a)["deadlock_resolution"]["by_mechanism"]) == {"perturb"}
    b = Simulation(sc).run()
    assert a.positions.tobytes() == b.positions.tobytes()  # seeded: the same run again
    c = Simulation(sc.with_overrides({"seed": 1})).run()
    assert a.positions.tobytes() != c.positions.tobytes()  # another seed, other turns


def test_side_rule_frees_the_wedge_wall_stall():
    sc = load_scenario(EXAMPLES / "wedge_wall_stall.toml")
    assert sc.deadlock == "off"  # shipped to show the stall; the resolution frees it
    res = Simulation(sc.with_overrides({"collision_avoidance.deadlock": "resolve"})).run()
    m = compute_metrics(res)
    assert not m["deadlock"] and m["obstacle_collisions"] == 0 and m["collisions"] == 0
    assert m["deadlock_resolution"]["agents"] == [3, 5]


# --------------------------------------------------------------------------- assignment


@settings(max_examples=40)
@given(n=st.integers(1, 6), seed=st.integers(0, 2**31))
def test_optimal_assignment_is_the_cheapest_permutation(n, seed):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-10, 10, (n, 2))
    h = rng.uniform(-10, 10, (n, 2))
    got = optimal_assignment(p, h)
    assert sorted(map(tuple, got.tolist())) == sorted(map(tuple, h.tolist()))  # a permutation
    best = min(sum(float(np.sum((p[i] - h[j]) ** 2)) for i, j in enumerate(perm))
               for perm in itertools.permutations(range(n)))  # fmt: skip
    # the brute-force minimum, up to rounding of sums of n squares < 800 m^2 each
    assert float(np.sum((p - got) ** 2)) <= best + 1e-9


def test_optimal_assignment_undoes_the_paper_swap():
    sc = load_scenario("paper-1", {"formation.assignment": "optimal"})
    res = Simulation(sc).run()
    # at the swap every follower already sits on one of the new slots: nobody crosses, the
    # slots are relabelled and the square holds (error ~1e-14 m before and after)
    assert _dist(res)[-1].max() < 1e-9
    k = np.searchsorted(res.time, 100.0)
    assert _dist(res)[k:].max() < 1e-9
    np.testing.assert_array_equal(res.offsets[-1], res.offsets[0])
    # the fixed (paper) assignment crosses the diagonals
    fixed = Simulation(load_scenario("paper-1")).run()
    assert _dist(fixed)[k:].max() > 14.0


# --------------------------------------------------------------------------- reporting


def test_metrics_and_summary_report_each_episode(tmp_path):
    from orcaform.cli import main

    out = tmp_path / "tri"
    assert main(["run", str(EXAMPLES / "triangle_swap.toml"), "--out", str(out),
                 "--no-figures", "--no-progress"]) == 0  # fmt: skip
    import json

    m = json.loads((out / "metrics.json").read_text())
    log = m["deadlock_resolution"]
    assert log["episodes"] == 3 and log["agents"] == [1, 2, 3]
    for e in log["log"]:
        assert e["mechanism"] == "side" and e["detected"] < e["cleared"]
        assert e["action_end"] == pytest.approx(e["detected"] + JamParams().hold)
    off = compute_metrics(Simulation(load_scenario(
        "paper-1", {"collision_avoidance.deadlock": "off", "duration": 1.0})).run())  # fmt: skip
    assert off["deadlock_resolution"] is None


def test_summary_line(capsys):
    from orcaform.cli import format_summary

    m = compute_metrics(Simulation(load_scenario(EXAMPLES / "triangle_swap.toml")).run())
    text = format_summary(m)
    assert "jam resolution" in text and "3 jam episodes of 3 agents" in text
    m0 = compute_metrics(Simulation(load_scenario("paper-1", {"duration": 1.0})).run())
    assert "on, no jam detected" in format_summary(m0)


# --------------------------------------------------------------------------- RVO2's examples


@pytest.mark.slow
def test_circle_every_agent_reaches_its_goal_by_1000_s():
    # The resolution on plain ORCA.  With the safety layer on as well (the default) the centre
    # stays jammed: 133 of 250 agents arrive (docs/safety.md) -- open.
    res = Simulation(load_scenario("circle", {"duration": 1000.0,
                                              "collision_avoidance.safety": False})).run()
    assert _dist(res)[-1].max() < 1.0  # every agent within 1 m of its antipode


@pytest.mark.slow
@pytest.mark.parametrize("seed", [4, 9])
def test_blocks_every_agent_within_20_m_of_its_goal_by_1200_s(seed):
    # Blocks.cc's own criterion (its 25 agents per group share one goal, so they crowd it),
    # with the CLI's defaults (safety layer and jam resolution on).  The shipped seed (1) is
    # tested in test_safety_sim.py; 4 and 9 gridlocked worst with constant holds (30 s: 23 and
    # 32 of 100 within 20 m at 1200 s; 45 s: seed 9 73 of 100); with the distance-scaled hold
    # seeds 1-24 all arrive (measured, docs/deadlock.md Round 3).
    sc = load_scenario("blocks", {"duration": 1200.0, "seed": seed})
    assert sc.safety and sc.deadlock == "resolve"
    res = Simulation(sc).run()
    m = compute_metrics(res)
    assert _dist(res)[-1].max() < 20.0
    # never overlapping: the layer's exact check keeps pairs >= R (1 + 1e-9) apart at each
    # step's end, so rounding leaves no row below -1e-9 m (docs/safety.md)
    assert m["min_clearance"] >= -1e-9 and m["collisions"] == 0
    assert m["min_obstacle_clearance"] >= -1e-9 and m["obstacle_collisions"] == 0


# --------------------------------------------------------------------------- compiled loop


@pytest.mark.parametrize("case", ["ring24", "triangle_swap", "paper-1@0.5"])
def test_compiled_loop_resolves_jams_bit_for_bit_as_the_python_loop(case):
    from orcaform.simulation import compiled_loop_support

    # (the safety layer is not compiled yet: off here)
    off = {"collision_avoidance.safety": False}
    if case == "paper-1@0.5":
        sc = load_scenario("paper-1", {"agents.time_horizon": 0.5,
                                       "agents.time_horizon_obst": 0.5, **off})  # fmt: skip
    else:
        sc = load_scenario(EXAMPLES / f"{case}.toml", off)
    assert compiled_loop_support(sc) is None
    a, b = Simulation(sc).run(compiled=True), Simulation(sc).run(compiled=False)
    for key, x in a.arrays().items():
        assert np.asarray(x).tobytes() == np.asarray(b.arrays()[key]).tobytes(), key
    assert a.deadlock_log == b.deadlock_log and a.deadlock_log["count"] > 0


def test_optimal_assignment_runs_the_python_loop():
    from orcaform.simulation import compiled_loop_support

    sc = load_scenario("paper-1", {"formation.assignment": "optimal"})
    assert "assignment" in compiled_loop_support(sc)
