"""Metrics: kernels against naive references, and every key on hand-made runs."""

from __future__ import annotations

import json
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from orcaform.config import RVO_EPSILON
from orcaform.metrics import compute_metrics, obstacle_clearance, pair_clearance
from orcaform.scenario import load_scenario
from orcaform.simulation import Simulation, SimulationResult

# --------------------------------------------------------------------------- naive references


def naive_pair_clearance(pos, radius):
    T, n = pos.shape[:2]
    mins = np.full(T, np.inf)
    counts = np.zeros(T, dtype=int)
    for t in range(T):
        for i in range(n):
            for j in range(i + 1, n):
                c = math.dist(pos[t, i], pos[t, j]) - radius[i] - radius[j]
                counts[t] += c < 0
                mins[t] = min(mins[t], c)
    return mins, counts


def _seg_dist(p, a, b):
    ab = b - a
    s = 0.0 if ab @ ab == 0 else float(np.clip((p - a) @ ab / (ab @ ab), 0, 1))
    return float(np.hypot(*(p - (a + s * ab))))


def _inside_by_angle(p, poly):
    # winding number by summing angles: an independent point-in-polygon test
    d = poly - p
    ang = np.arctan2(d[:, 1], d[:, 0])
    w = np.diff(np.concatenate([ang, ang[:1]]))
    w = (w + np.pi) % (2 * np.pi) - np.pi
    return abs(w.sum()) > np.pi


def naive_obstacle_clearance(pos, radius, polygons):
    T, n = pos.shape[:2]
    out = np.empty((T, n))
    for t in range(T):
        for i in range(n):
            best = np.inf
            for poly in polygons:
                k = len(poly)
                edges = [(0, 1)] if k == 2 else [(a, (a + 1) % k) for a in range(k)]
                d = min(_seg_dist(pos[t, i], poly[a], poly[b]) for a, b in edges)
                if k > 2:
                    area2 = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1)
                                   - np.roll(poly[:, 0], -1) * poly[:, 1])  # fmt: skip
                    solid_inside = area2 > 0
                    if _inside_by_angle(pos[t, i], poly) == solid_inside:
                        d = -d
                best = min(best, d)
            out[t, i] = best - radius[i]
    return out


coords = st.floats(-10, 10, allow_nan=False, width=64)


@settings(max_examples=40)
@given(arrays(np.float64, st.tuples(st.integers(1, 4), st.integers(2, 7), st.just(2)),
              elements=coords),
       st.floats(0.05, 2.0))  # fmt: skip
def test_pair_clearance_matches_naive(pos, r):
    radius = np.linspace(r, 2 * r, pos.shape[1])
    mins, pairs, counts = pair_clearance(pos, radius)
    ref_min, ref_counts = naive_pair_clearance(pos, radius)
    # sqrt(dx^2 + dy^2) against math.dist, distances <= 28 m, radii <= 4 m: a few roundings
    # of 30, <= 2e-14 (measured 1.8e-15)
    np.testing.assert_allclose(mins, ref_min, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(counts, ref_counts)
    for t in range(pos.shape[0]):
        i, j = pairs[t]
        c = math.dist(pos[t, i], pos[t, j]) - radius[i] - radius[j]
        assert abs(c - mins[t]) < 1e-13


SQUARE = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])  # counter-clockwise
U_SHAPE = np.array([[-8, -8], [-2, -8], [-2, -2], [-3, -2], [-3, -7], [-7, -7], [-7, -2],
                    [-8, -2]], dtype=float)  # fmt: skip
ROOM = np.array([[-9.0, -9.0], [-9.0, 9.0], [9.0, 9.0], [9.0, -9.0]])  # clockwise: keep inside
SEGMENT = np.array([[5.0, -6.0], [8.0, -3.0]])


@settings(max_examples=40)
@given(arrays(np.float64, st.tuples(st.integers(1, 3), st.integers(1, 5), st.just(2)),
              elements=st.floats(-11, 11, allow_nan=False, width=64)))  # fmt: skip
def test_obstacle_clearance_matches_naive(pos):
    polys = [SQUARE, U_SHAPE, ROOM, SEGMENT]
    radius = np.full(pos.shape[1], 0.25)
    got = obstacle_clearance(pos, radius, polys)
    ref = naive_obstacle_clearance(pos, radius, polys)
    # the same segment distance (coordinates <= 11 m): a few roundings of 20, <= 1e-14; the
    # two inside tests can only disagree on an edge, where the distance is 0 either way
    # (measured 8.9e-16)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


def test_obstacle_clearance_signs_by_hand():
    pos = np.array([[[2.0, 2.0], [2.0, 5.0], [-5.0, -7.5], [-5.0, -5.0], [20.0, 0.0]]])
    got = obstacle_clearance(pos, np.zeros(5), [SQUARE, U_SHAPE, ROOM])
    # inside the square (2 from every side) / 1 above it / inside the U's bottom bar /
    # in the U's notch (2 from its sides) / outside the room, 11 beyond its wall;
    # axis-aligned edges and binary coordinates: exact
    np.testing.assert_array_equal(got[0], [-2.0, 1.0, -0.5, 2.0, -11.0])
    assert np.all(obstacle_clearance(pos, np.zeros(5), []) == np.inf)


# --------------------------------------------------------------------------- hand-made runs


def _fake(positions, velocities=None, *, leader=None, offsets=None, dt=1.0, change_times=(),
          name="paper-1", radius=0.3, leader_velocity=None):  # fmt: skip
    pos = np.asarray(positions, dtype=np.float64)
    T, n = pos.shape[:2]
    sc = load_scenario(name, {"dt": dt, "duration": dt * (T - 1)})
    vel = np.zeros_like(pos) if velocities is None else np.asarray(velocities, dtype=float)
    return SimulationResult(
        scenario=sc, time=np.arange(T) * dt, step=np.arange(T), positions=pos, velocities=vel,
        pref_velocities=vel.copy(),
        leader_position=np.zeros((T, 2)) if leader is None else np.asarray(leader, float),
        leader_velocity=(np.zeros((T, 2)) if leader_velocity is None
                         else np.asarray(leader_velocity, float)),
        offsets=np.zeros((T, n, 2)) if offsets is None else np.asarray(offsets, float),
        radius=np.full(n, radius), collision_avoidance=True,
        change_times=np.asarray(change_times, dtype=float),
    )  # fmt: skip


def test_clearance_collisions_and_effort_by_hand():
    # two agents approach along x, overlap in rows 2 and 3, then separate
    xs = np.array([3.0, 1.0, 0.5, 0.55, 2.0])
    pos = np.zeros((5, 4, 2))
    pos[:, 0, 0] = -xs / 2
    pos[:, 1, 0] = xs / 2
    pos[:, 2] = [[50.0, 50.0]]
    pos[:, 3] = [[-50.0, 50.0]]
    vel = np.zeros_like(pos)
    vel[:, 0, 0] = [0.5, 1, 0.25, 0, -0.725]
    m = compute_metrics(_fake(pos, vel))
    assert m["min_clearance"] == 0.5 - 0.6
    assert m["min_clearance_pair"] == [1, 2] and m["min_clearance_time"] == 2.0
    assert m["collisions"] == 2 and m["collision_rows"] == 2
    assert m["first_collision_time"] == 2.0
    assert m["path_length"][0] == 0.5 * (2 + 0.5 + 0.05 + 1.45)
    assert m["peak_speed"] == 1.0
    assert m["peak_acceleration"] == 0.75
    json.dumps(m)  # JSON-able


def test_formation_error_settle_time_and_phases():
    T = 21
    slot = np.array([[-5.0, -5], [5, -5], [-5, 5], [5, 5]])
    pos = np.repeat(slot[None], T, axis=0).copy()
    # agent 3 approaches its slot: errors 1.0, 0.5, 0.25, ... then a change at t = 10 moves
    # every slot by (1, 0) and the agents follow after 3 rows
    pos[:8, 2, 0] += 0.5 ** np.arange(8)
    offsets = np.repeat(slot[None], T, axis=0).copy()
    offsets[10:, :, 0] += 1.0
    pos[13:, :, 0] += 1.0
    m = compute_metrics(_fake(pos, offsets=offsets, change_times=[10.0]), settle_tolerance=0.01)
    # 0.5**7 = 0.0078 <= 0.01 at row 7; exact from row 8
    assert m["settle_times"] == [7.0, 3.0]
    assert m["settle_time"] == 7.0
    assert m["formation_error_max"] == 0.0
    assert m["formation_error_max_before_change"] == 0.0
    p0, p1 = m["phases"]
    assert (p0["start"], p0["end"], p1["start"], p1["end"]) == (0.0, 9.0, 10.0, 20.0)
    assert p0["error_peak"] == 1.0 and p1["error_peak"] == 1.0
    # never settles: the last row is off
    pos[-1, 0, 1] += 0.5
    m = compute_metrics(_fake(pos, offsets=offsets, change_times=[10.0]))
    assert m["settle_times"][1] is None
    assert m["formation_error_max"] == 0.5
    assert m["formation_error_rms"] == 0.25


def test_deadlock_detection_reports_who_and_when():
    T = 31
    slot = np.array([[-5.0, -5], [5, -5], [-5, 5], [5, 5]])
    pos = np.repeat(slot[None], T, axis=0).copy()
    vel = np.zeros((T, 4, 2))
    # agent 2 sits 3 m from its slot, still, from t = 4 to t = 12 (8 s > 5 s), then moves
    pos[:13, 1, 0] += 3.0
    vel[:4, 1, 0] = 1.0
    vel[13:, 1, 0] = 0.0
    # agent 4 is stuck from t = 20 to the end (10 s)
    pos[20:, 3, 1] += 2.0
    # agent 1 is far for 4 s only: not a deadlock
    pos[5:9, 0, 0] -= 2.0
    offs = np.repeat(slot[None], T, axis=0)
    m = compute_metrics(_fake(pos, vel, offsets=offs), deadlock_time=5.0)
    assert m["deadlock"] is True
    assert m["deadlock_agents"] == [2, 4]
    assert m["deadlock_first_time"] == 4.0
    assert m["deadlock_episodes"] == [
        {"agent": 2, "start": 4.0, "end": 12.0},
        {"agent": 4, "start": 20.0, "end": 30.0},
    ]
    assert m["deadlock_unresolved_agents"] == [4]
    assert compute_metrics(_fake(pos, vel, offsets=offs), deadlock_time=12.0)["deadlock"] is False
    # moving is not being stuck
    vel[:, 3, 0] = 0.2
    m = compute_metrics(_fake(pos, vel, offsets=offs), deadlock_time=5.0)
    assert m["deadlock_agents"] == [2]


def test_deadlock_is_measured_relative_to_a_moving_slot():
    # The leader moves at 0.2 m/s along x, so every slot does too.  Agent 2 is jammed 3 m behind
    # its slot and drifts with the leader: its own speed (0.2 m/s) is far above the 0.05 m/s
    # threshold, yet it does not gain on its slot -- a deadlock.  Agent 3 is 3 m off too but
    # closes in at 0.5 m/s relative to the slot (not stuck while it moves).
    T = 21
    slot = np.array([[-5.0, -5], [5, -5], [-5, 5], [5, 5]])
    v_l = np.array([0.2, 0.0])
    t = np.arange(T, dtype=float)
    leader = t[:, None] * v_l
    offs = np.repeat(slot[None], T, axis=0)
    pos = leader[:, None, :] + offs
    vel = np.repeat(np.repeat(v_l[None, None], T, axis=0), 4, axis=1).copy()
    pos[:, 1, 0] -= 3.0  # agent 2: 3 m behind, same velocity as the slot for 20 s
    pos[:, 2, 0] -= 3.0
    vel[:, 2, 0] += 0.5  # agent 3: relative speed 0.5 m/s (pos kept simple: error stays 3 m)
    # agent 4 stops dead 3 m behind its slot (pressed against a wall): still in the world frame
    pos[:, 3] = pos[0, 3] - [3.0, 0.0]
    vel[:, 3] = 0.0
    lv = np.repeat(v_l[None], T, axis=0)
    m = compute_metrics(_fake(pos, vel, leader=leader, offsets=offs, leader_velocity=lv),
                        deadlock_time=5.0)  # fmt: skip
    assert m["deadlock"] is True
    assert m["deadlock_agents"] == [2, 4]
    assert m["deadlock_episodes"] == [
        {"agent": 2, "start": 0.0, "end": 20.0},
        {"agent": 4, "start": 0.0, "end": 20.0},
    ]
    assert m["deadlock_unresolved_agents"] == [2, 4]
    # the same run with a (wrongly) still leader: agent 2 moves relative to it, so not stuck
    m0 = compute_metrics(_fake(pos, vel, leader=leader, offsets=offs), deadlock_time=5.0)
    assert m0["deadlock_agents"] == [4]


def test_metrics_tolerances_from_the_scenario_table():
    sc = load_scenario("paper-1", {"duration": 30.0, "metrics.settle_tolerance": 1.0})
    res = Simulation(sc, collision_avoidance=False).run()
    loose = compute_metrics(res)
    tight = compute_metrics(res, settle_tolerance=1e-3)
    assert loose["settle_tolerance"] == 1.0
    assert loose["settle_time"] < tight["settle_time"]


def test_obstacle_metrics_on_blocks():
    res = Simulation(load_scenario("blocks", {"duration": 30.0})).run()
    m = compute_metrics(res)
    # Obstacle lines stay hard (also in linear program 3), and a velocity outside the
    # obstacle's cone for time_horizon_obst >= dt keeps out for the step; RVO2 skips an edge
    # already covered to within RVO_EPSILON (m/s), which can cost RVO_EPSILON * dt (2.5e-6 m)
    # in a step.  Measured: +0.067 m.
    assert m["min_obstacle_clearance"] is not None
    assert m["min_obstacle_clearance"] > -RVO_EPSILON * res.dt
    assert m["obstacle_collisions"] == 0
    assert 1 <= m["min_obstacle_clearance_agent"] <= 100


# --------------------------------------------------------------------------- compiled passes
def _numpy_motion(res, dl_dist, dl_speed):
    """The numpy expressions that the compiled per-row passes replaced (the reference)."""
    err = np.hypot(*np.moveaxis(res.formation_error, -1, 0))
    steps = np.hypot(*np.moveaxis(np.diff(res.positions, axis=0), -1, 0))
    speed = np.hypot(*np.moveaxis(res.velocities, -1, 0))
    rel = np.hypot(*np.moveaxis(res.velocities - res.leader_velocity[:, None, :], -1, 0))
    still = (rel < dl_speed) | (speed < dl_speed) if res.scenario.is_formation else (
        speed < dl_speed)
    dv = np.hypot(*np.moveaxis(np.diff(res.velocities, axis=0), -1, 0)) / np.diff(res.time)[
        :, None]
    return err, steps, (err > dl_dist) & still, speed.max(), dv.max()


def _same(a, b):
    # bit for bit, NaN included
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 6), st.integers(1, 5), st.booleans(), st.randoms(use_true_random=False))
def test_compiled_motion_passes_match_numpy_bit_for_bit(T, n, nan, rnd):
    # (T >= 2: a fake run of one row has duration 0, which no scenario accepts)
    from orcaform.metrics import _motion

    rng = np.random.default_rng(rnd.getrandbits(32))
    pos = rng.normal(0, 3, (T, n, 2))
    vel = rng.normal(0, 0.1, (T, n, 2))
    if nan:
        vel[rng.integers(T), rng.integers(n), rng.integers(2)] = np.nan
    res = _fake(pos, vel, leader=rng.normal(0, 1, (T, 2)), offsets=rng.normal(0, 3, (T, n, 2)),
                leader_velocity=rng.normal(0, 0.1, (T, 2)))
    for dl_dist, dl_speed in ((0.5, 0.05), (2.0, 0.2)):
        err, steps, stuck, peak_v, peak_a = _motion(res, dl_dist, dl_speed)
        e0, s0, k0, v0, a0 = _numpy_motion(res, dl_dist, dl_speed)
        assert _same(err, e0) and _same(steps, s0) and _same(stuck, k0)
        assert _same(peak_v, v0) and _same(peak_a, a0)


def test_compiled_metrics_equal_the_numpy_metrics_on_every_planar_scenario(monkeypatch):
    from orcaform import metrics
    from orcaform.scenario import list_scenarios

    checked = 0
    for name in list_scenarios():
        sc = load_scenario(name)
        if sc.dim != 2:
            continue
        res = Simulation(load_scenario(name, {"duration": min(sc.duration, 40.0)})).run()
        fast = compute_metrics(res)
        with monkeypatch.context() as m:
            m.setattr(metrics, "_motion", lambda *a: None)  # the numpy passes
            slow = compute_metrics(res)
        # every value, floats bit for bit (json round-trips float64 exactly)
        assert json.dumps(fast, sort_keys=True) == json.dumps(slow, sort_keys=True), name
        checked += 1
    assert checked >= 5
