"""The safety layer (orcaform.safety): naive reference, invariants, loop wiring."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import naive_safety as naive
from orcaform.errors import InputError
from orcaform.orca import Obstacles
from orcaform.safety import SafetyFilter, safe_velocities

# ----------------------------------------------------------------------------- scenes


@st.composite
def scenes(draw, second_order: bool, obstacles: bool = False):
    n = draw(st.integers(1, 9))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    box = draw(st.sampled_from([3.0, 6.0, 12.0]))
    P = rng.uniform(-box, box, (n, 2))
    radius = rng.uniform(0.2, 0.8, n)
    speed = rng.uniform(0.5, 3.0, n)
    dt = draw(st.sampled_from([0.05, 0.1, 0.25, 0.5]))
    V = rng.normal(size=(n, 2)) * speed[:, None] * 0.5
    Vs = np.hypot(*V.T)
    V *= np.minimum(1.0, speed / Vs)[:, None]
    Q = rng.normal(size=(n, 2)) * speed[:, None]
    accel = None
    if second_order:
        accel = rng.uniform(0.5, 8.0, n)
        # proposals anywhere: inside and outside the acceleration disc
        Q = V + rng.normal(size=(n, 2)) * (accel * dt)[:, None] * draw(
            st.sampled_from([0.5, 1.0, 3.0]))
    mode = draw(st.sampled_from(["free", "same", "convoy", "graze"]))
    if mode == "same":
        # duplicates of proposals / symmetric cases are the hard ones for the LP; close
        # agents moving alike fail the conservative check and pass the exact one
        Q[:] = Q[0]
    elif mode == "convoy":
        # a crowd moving together with small differences (followers trailing closely)
        Q[:] = Q[0] + rng.normal(size=(n, 2)) * 0.05 * speed[:, None] * draw(
            st.sampled_from([0.01, 0.1, 1.0]))
    elif mode == "graze" and n >= 2:
        # agents 0 and 1 pass each other at exactly (1 + eps)(r_0 + r_1) within the step:
        # ORCA's answers do this; the exact check must accept eps >= -1e-12 and refuse less
        R = radius[0] + radius[1]
        eps = draw(st.sampled_from([0.0, 1e-14, -3e-13, -1e-11, 1e-3, -1e-3]))
        ang = rng.uniform(0, 2 * np.pi)
        c = R * (1 + eps) * np.array([np.cos(ang), np.sin(ang)])
        u = np.array([-c[1], c[0]]) / np.hypot(*c) * draw(st.sampled_from([1.0, -1.0]))
        tau = dt * draw(st.sampled_from([0.0, 0.3, 1.0, 1.7]))
        wlen = rng.uniform(0.2, 2.0)
        P[1] = P[0] + c - u * wlen * tau
        Q[1] = Q[0] + u * wlen
        speed[:2] = np.maximum(speed[:2], np.hypot(*Q[:2].T) * 1.01)
    polys = []
    if obstacles:
        k = draw(st.integers(1, 2))
        for _ in range(k):
            c = rng.uniform(-box, box, 2)
            w, h = rng.uniform(0.3, 2.0, 2)
            polys.append(np.array([[c[0] - w, c[1] - h], [c[0] + w, c[1] - h],
                                   [c[0] + w, c[1] + h], [c[0] - w, c[1] + h]]))
        if draw(st.booleans()):
            polys.append(np.array([rng.uniform(-box, box, 2), rng.uniform(-box, box, 2)]))
    return P, V, Q, radius, speed, dt, accel, polys


def _run(P, V, Q, radius, speed, dt, accel, polys):
    obst = Obstacles(polys) if polys else None
    return safe_velocities(P, V, Q, time_step=dt, radius=radius, max_speed=speed,
                           max_accel=accel, obstacles=obst, return_changed=True)


def _min_dist_segment(d, u):
    """min over t in [0, 1] of |d + t u|."""
    uu = float(u @ u)
    t = 0.0 if uu == 0.0 else min(1.0, max(0.0, -float(d @ u) / uu))
    return float(np.hypot(*(d + t * u)))


def _edges(polys):
    out = []
    for p in polys:
        k = p.shape[0]
        pairs = [(0, 1)] if k == 2 else [(a, (a + 1) % k) for a in range(k)]
        out += [(p[a], p[b]) for a, b in pairs]
    return out


def _point_edge(p, a, b):
    e = b - a
    t = min(1.0, max(0.0, float((p - a) @ e) / float(e @ e)))
    return float(np.hypot(*(p - a - t * e)))


def _path_edge_min(p, step, a, b):
    """Exact distance between the swept segment [p, p + step] and the edge [a, b] (0 if they
    cross; else, in 2-D, the closest pair involves an endpoint of one of them)."""
    c = naive.closest(p, step, a, b - a)
    return 0.0 if c is None else float(np.hypot(*(c[1] - c[0])))


# Distances in these scenes are O(10 m): 1e-9 m covers rounding of float64 positions and of
# the LP (whose lines are tightened by 1e-13 relative, docs/safety.md) many times over.
TOL = 1e-9
# First order, where the bound is exact: the positions are O(10 m) (ulp ~2e-15 m) and each
# distance here and in the kernel's checks is a handful of float64 operations on them, so the
# rounding is ~1e-14 m; 1e-12 m leaves a factor of 100 (and is 1e3 below TOL).
ROUND = 1e-12


# ----------------------------------------------------------------------------- first order


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes(second_order=False, obstacles=True))
def test_first_order_matches_naive(scene):
    P, V, Q, radius, speed, dt, accel, polys = scene
    out, changed = _run(*scene)
    ref, ref_changed, keep = naive.safe_velocities(P, V, Q, dt, radius, speed, None, polys,
                                                   return_accepted=True)
    # The same accepted set (the naive one is the documented fixed point, iterated), and an
    # agent is altered exactly when it is not accepted (a rejected agent's proposal fails one
    # of its conservative constraints or a limit, so its projection moves it).
    np.testing.assert_array_equal(changed, ref_changed)
    np.testing.assert_array_equal(changed, ~keep)
    # Accepted rows are the proposal bit for bit; changed ones are the closest admissible
    # point (unique: a strictly convex objective on a convex set), which both find up to the
    # kernel's 1e-13 relative tightening of the lines, amplified where two lines meet at a
    # small angle (LP2 calls lines within 1e-5 rad parallel): 1e-7 m/s bounds that.
    np.testing.assert_array_equal(out[~changed], Q[~changed])
    np.testing.assert_allclose(out, ref, atol=1e-7)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes(second_order=False, obstacles=True))
def test_first_order_invariants(scene):
    P, V, Q, radius, speed, dt, accel, polys = scene
    out, changed = _run(*scene)
    n = P.shape[0]
    sp = np.hypot(*out.T)
    # |v| <= max_speed: LP answers lie in the disc up to rounding; proposals are inside.
    assert np.all(sp <= speed * (1 + 5e-10) + 1e-12)
    for i in range(n):
        for j in range(i + 1, n):
            d = P[j] - P[i]
            R = radius[i] + radius[j]
            d0 = float(np.hypot(*d))
            low = _min_dist_segment(d, (out[j] - out[i]) * dt)
            # no new overlap within the step beyond the exact check's documented 1e-12
            # relative; an existing one does not deepen
            assert low >= min(R * (1 - 1e-12), d0) - ROUND, (i, j, low, R, d0)
    for i in range(n):
        for a, b in _edges(polys):
            d0 = _point_edge(P[i], a, b)
            low = _path_edge_min(P[i], out[i] * dt, a, b)
            assert low >= min(radius[i] * (1 - 1e-12), d0) - ROUND


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 40))
def test_untouched_when_nothing_is_close(seed, n):
    rng = np.random.default_rng(seed)
    # agents on a coarse lattice, 10 m apart, radius <= 1, |v| <= 2, dt <= 1: nobody can
    # reach anybody within a step, so every proposal must come back bit for bit.
    side = int(math.ceil(math.sqrt(n)))
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    P = g * 10.0 + rng.uniform(-0.5, 0.5, (n, 2))
    Q = rng.normal(size=(n, 2))
    Q *= np.minimum(1.0, 2.0 / np.hypot(*Q.T))[:, None]
    V = rng.normal(size=(n, 2))
    out, changed = safe_velocities(P, V, Q, time_step=1.0, radius=rng.uniform(0.1, 1.0, n),
                                   max_speed=2.0, return_changed=True)
    assert not changed.any()
    assert out.tobytes() == Q.tobytes()


def test_head_on_pair_each_takes_half():
    p = np.array([[0.0, 0.0], [2.1, 0.0]])
    v = np.array([[1.0, 0.0], [-1.0, 0.0]])
    out = safe_velocities(p, v, v, time_step=1.0, radius=1.0, max_speed=1.0)
    # each closes half of the 0.1 m gap (minus the 1e-9 relative margin and LP tightening)
    np.testing.assert_allclose(out, [[0.05, 0.0], [-0.05, 0.0]], atol=1e-8)
    assert out[0, 0] <= 0.05 and out[1, 0] >= -0.05


def test_overlapping_pair_may_not_approach():
    p = np.array([[0.0, 0.0], [1.5, 0.0]])          # radii 1: overlap 0.5
    v = np.array([[1.0, 1.0], [-1.0, 0.0]])
    out = safe_velocities(p, v, v, time_step=0.5, radius=1.0, max_speed=2.0)
    assert out[0, 0] <= 1e-12 and out[1, 0] >= -1e-12
    assert out[0, 1] == pytest.approx(1.0)           # the tangential part is kept


def test_agent_stops_at_wall_edge_on():
    # an agent moving exactly along the line of a wall segment, toward its tip: RVO2's
    # one-sided edges would not see it; the safety layer does.
    wall = Obstacles([np.array([[2.0, 0.0], [6.0, 0.0]])])
    p = np.array([[0.0, 0.0]])
    v = np.array([[2.0, 0.0]])
    out = safe_velocities(p, v, v, time_step=1.0, radius=0.5, max_speed=2.0, obstacles=wall)
    assert out[0, 0] <= 1.5 + 1e-9


# ----------------------------------------------------------------------------- second order


def _brake_path(p, v, a, dt, steps=4000):
    """Positions (k, 2) of an agent that brakes from (p, v) (the discrete update)."""
    out = [p.copy()]
    for _ in range(steps):
        s = float(np.hypot(*v))
        if s <= a * dt:
            v = np.zeros(2)
            break
        v = v * (1 - a * dt / s)
        p = p + v * dt
        out.append(p.copy())
    return np.array(out)


def _polyline_min(path_i, path_j):
    """Smallest distance between two agents moving step by step along their paths
    (synchronous; each step a straight segment of relative motion)."""
    k = max(len(path_i), len(path_j))
    pi = np.vstack([path_i, np.repeat(path_i[-1:], k - len(path_i), 0)])
    pj = np.vstack([path_j, np.repeat(path_j[-1:], k - len(path_j), 0)])
    best = np.inf
    for s in range(k - 1):
        d = pj[s] - pi[s]
        u = (pj[s + 1] - pi[s + 1]) - d
        best = min(best, _min_dist_segment(d, u))
    return best


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes(second_order=True, obstacles=True))
def test_second_order_matches_naive(scene):
    P, V, Q, radius, speed, dt, accel, polys = scene
    out, changed = _run(*scene)
    ref, ref_changed = naive.safe_velocities(P, V, Q, dt, radius, speed, accel, polys)
    np.testing.assert_array_equal(changed, ref_changed)
    np.testing.assert_array_equal(out[~changed], Q[~changed])
    np.testing.assert_allclose(out, ref, atol=1e-7)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes(second_order=True, obstacles=False))
def test_second_order_invariants(scene):
    P, V, Q, radius, speed, dt, accel, polys = scene
    out, changed = _run(*scene)
    n = P.shape[0]
    lim = accel * dt
    dv = np.hypot(*(out - V).T)
    # |v - V| <= a dt and |v| <= max(max_speed, |V| - a dt): the LP's disc up to rounding
    # (|V| <= 10 m/s: 1e-12 absolute is ~100 ulps); an untouched proposal may exceed a limit
    # by the documented 1e-9 (squared) acceptance tolerance, i.e. 5e-10 relative.
    assert np.all(dv <= lim * (1 + 5e-10) + 1e-12)
    sp = np.hypot(*out.T)
    assert np.all(sp <= np.maximum(speed, np.hypot(*V.T) - lim) * (1 + 5e-10) + 1e-12)
    # Braking condition: after this step both agents of a pair can brake to a stop without
    # overlap (min over the whole discrete future), whenever they could before the step;
    # otherwise their braking futures come no closer than before.
    for i in range(n):
        for j in range(i + 1, n):
            R = radius[i] + radius[j]
            before = _polyline_min(_brake_path(P[i], V[i], accel[i], dt),
                                   _brake_path(P[j], V[j], accel[j], dt))
            b_i = naive.brake(V[i], accel[i], dt)[1]
            b_j = naive.brake(V[j], accel[j], dt)[1]
            c = naive.closest(P[i], b_i, P[j], b_j)
            delta0 = 0.0 if c is None else float(np.hypot(*(c[1] - c[0])))
            path_i = np.vstack([P[i], _brake_path(P[i] + out[i] * dt, out[i], accel[i], dt)])
            path_j = np.vstack([P[j], _brake_path(P[j] + out[j] * dt, out[j], accel[j], dt)])
            after = _polyline_min(path_i, path_j)
            assert after >= min(R, delta0) - TOL, (i, j, after, R, delta0, before)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_second_order_crowd_never_overlaps(seed):
    """A closed loop: 12 agents with bounded acceleration, proposals straight at each other,
    filtered every step; no overlap at any step, and |dV| <= a dt at every step."""
    rng = np.random.default_rng(seed)
    n = 12
    ang = 2 * np.pi * np.arange(n) / n + rng.uniform(-0.1, 0.1, n)
    P = 6.0 * np.column_stack([np.cos(ang), np.sin(ang)])
    V = np.zeros((n, 2))
    goal = -P
    accel = rng.uniform(1.0, 4.0, n)
    dt = 0.1
    flt = SafetyFilter(n, time_step=dt, radius=0.5, max_speed=2.0, max_accel=accel)
    for _ in range(150):
        g = goal - P
        Q = g / np.maximum(np.hypot(*g.T), 1e-9)[:, None] * 2.0
        out, _ = flt(P, V, Q)
        assert np.all(np.hypot(*(out - V).T) <= accel * dt * (1 + 5e-10) + 1e-12)
        for i in range(n):
            for j in range(i + 1, n):
                low = _min_dist_segment(P[j] - P[i], (out[j] - out[i]) * dt)
                assert low >= 1.0 - TOL
        V = out
        P = P + out * dt


# ----------------------------------------------------------------------------- API


def test_input_errors():
    p = np.zeros((2, 2))
    with pytest.raises(InputError, match="max_accel must be > 0"):
        safe_velocities(p, p, p, time_step=0.1, radius=1.0, max_speed=1.0, max_accel=0.0)
    with pytest.raises(InputError, match=r"proposals must have shape \(2, 2\)"):
        safe_velocities(p, p, np.zeros((3, 2)), time_step=0.1, radius=1.0, max_speed=1.0)
    with pytest.raises(InputError, match="obstacles must be"):
        safe_velocities(p, p, p, time_step=0.1, radius=1.0, max_speed=1.0, obstacles=[1])


def test_permuting_agents_permutes_output():
    rng = np.random.default_rng(3)
    n = 30
    P = rng.uniform(-5, 5, (n, 2))
    V = rng.normal(size=(n, 2))
    Q = rng.normal(size=(n, 2)) * 2
    perm = rng.permutation(n)
    for acc in (None, 2.0):
        a = safe_velocities(P, V, Q, time_step=0.25, radius=0.4, max_speed=2.5, max_accel=acc)
        b = safe_velocities(P[perm], V[perm], Q[perm], time_step=0.25, radius=0.4,
                            max_speed=2.5, max_accel=acc)
        np.testing.assert_array_equal(a[perm], b)


def test_parallel_equals_serial():
    import numba

    rng = np.random.default_rng(5)
    n = 3000
    P = rng.uniform(-60, 60, (n, 2))
    V = rng.normal(size=(n, 2))
    Q = rng.normal(size=(n, 2))
    a = safe_velocities(P, V, Q, time_step=0.25, radius=0.5, max_speed=1.5)
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        b = safe_velocities(P, V, Q, time_step=0.25, radius=0.5, max_speed=1.5)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(a, b)


def test_full_neighbour_list_is_searched_again():
    # 60 agents packed inside one another's reach: more than the first-pass list holds
    rng = np.random.default_rng(1)
    P = rng.uniform(-1.0, 1.0, (60, 2))
    V = np.zeros((60, 2))
    Q = rng.normal(size=(60, 2))
    out, changed = safe_velocities(P, V, Q, time_step=0.1, radius=0.05, max_speed=3.0,
                                   return_changed=True)
    ref, _ = naive.safe_velocities(P, V, Q, 0.1, 0.05, 3.0)
    np.testing.assert_allclose(out, ref, atol=1e-7)


# ----------------------------------------------------------------------------- exact acceptance


def _graze(eps, dt=0.5, tau=0.25):
    """Agents 0 and 1 (radii 0.5) that pass at exactly (1 + eps)(r_0 + r_1) at time tau of the
    step, agent 1 moving tangentially at 2 m/s past agent 0 (at rest)."""
    R = 1.0
    P = np.array([[0.0, 0.0], [R * (1 + eps), -2.0 * tau]])
    Q = np.array([[0.0, 0.0], [0.0, 2.0]])
    return P, Q, dt


@pytest.mark.parametrize("eps, kept", [(0.0, True), (1e-14, True), (-3e-13, True),
                                       (-5e-12, False), (-1e-6, False)])
def test_exact_check_accepts_grazes_only(eps, kept):
    P, Q, dt = _graze(eps)
    # The conservative check fails for agent 1: it closes n . v dt = 0.447 m along the line
    # of sight with a gap of about 0.1 m.
    d = P[0] - P[1]
    gap = np.hypot(*d) - 1.0
    assert float(d @ Q[1]) / np.hypot(*d) * dt > gap / 2
    out, changed = safe_velocities(P, np.zeros((2, 2)), Q, time_step=dt, radius=0.5,
                                   max_speed=3.0, return_changed=True)
    # (agent 0 at rest satisfies its check; the pair is rescued, or not, as a whole)
    assert changed.tolist() == [False, not kept]
    if kept:
        assert out.tobytes() == Q.tobytes()
    low = _min_dist_segment(P[1] - P[0], (out[1] - out[0]) * dt)
    assert low >= 1.0 * (1 - 1e-12) - ROUND


def test_exact_check_wants_the_step_to_end_apart():
    # The same graze with the closest approach at the end of the step: touching to 1e-16 at
    # the end is refused (a recorded overlap of a rounding's depth); 1e-6 apart is kept.
    for eps, kept in ((0.0, False), (1e-6, True)):
        P, Q, dt = _graze(eps, tau=0.5)
        out, changed = safe_velocities(P, np.zeros((2, 2)), Q, time_step=dt, radius=0.5,
                                       max_speed=3.0, return_changed=True)
        assert changed.tolist() == [False, not kept]
        end = np.hypot(*(P[1] + out[1] * dt - P[0] - out[0] * dt))
        assert end >= 1.0 - ROUND


def test_a_rejection_travels_along_dependencies():
    # 0 and 1 graze (1 depends on 0 and 0 on 1 only if 0's check fails: 0 is at rest, fine);
    # 2 runs straight into 3 (E fails for both) and 1 also grazes 2: 1 depends on 2, which is
    # rejected, so 1 is projected too; 0 keeps its proposal.
    P, Q, dt = _graze(0.0)
    P = np.vstack([P, [[1.0, 2.2], [1.0, 3.4]]])
    Q = np.vstack([Q, [[0.0, 2.0], [0.0, -2.0]]])
    out, changed = safe_velocities(P, np.zeros((4, 2)), Q, time_step=dt, radius=0.5,
                                   max_speed=3.0, return_changed=True)
    ref, ref_changed, keep = naive.safe_velocities(P, np.zeros((4, 2)), Q, dt, 0.5, 3.0,
                                                   return_accepted=True)
    assert keep.tolist() == [True, False, False, False]
    np.testing.assert_array_equal(changed, ~keep)
    np.testing.assert_allclose(out, ref, atol=1e-7)
    for i in range(4):
        for j in range(i + 1, 4):
            d0 = float(np.hypot(*(P[j] - P[i])))
            low = _min_dist_segment(P[j] - P[i], (out[j] - out[i]) * dt)
            assert low >= min(1.0 * (1 - 1e-12), d0) - ROUND


@pytest.mark.parametrize("radius", [0.5, 0.85])
def test_obstacles_keep_the_conservative_rule(radius):
    # Moving up past the tip (2, 0) of a wall: the nearest approach is 0.8 m, but the
    # conservative check (the half-plane toward the tip) refuses the step, and obstacles have
    # no exact check (docs/safety.md: measured, it jams Blocks); the answer stays clear.
    wall = Obstacles([np.array([[2.0, 0.0], [6.0, 0.0]])])
    p = np.array([[1.2, -0.8]])
    q = np.array([[0.0, 1.6]])
    out, changed = safe_velocities(p, q, q, time_step=1.0, radius=radius, max_speed=2.0,
                                   obstacles=wall, return_changed=True)
    assert changed[0]
    d0 = _point_edge(p[0], np.array([2.0, 0.0]), np.array([6.0, 0.0]))
    assert _path_edge_min(p[0], out[0], np.array([2.0, 0.0]), np.array([6.0, 0.0])) >= \
        min(radius, d0) - ROUND


def test_overlapping_pair_may_separate_but_not_approach_exactly():
    # Overlapping by 0.5 m; the exact rule lets the pair keep proposals whose distance does
    # not decrease (d . w >= 0) although each alone fails the conservative check.
    p = np.array([[0.0, 0.0], [1.5, 0.0]])
    q = np.array([[1.0, 0.0], [1.0, 0.0]])  # moving together: d . w = 0
    out, changed = safe_velocities(p, q, q, time_step=0.5, radius=1.0, max_speed=2.0,
                                   return_changed=True)
    assert not changed.any() and out.tobytes() == q.tobytes()
    q2 = np.array([[1.0, 0.0], [0.999, 0.0]])  # closing by 1 mm/s: refused
    out, changed = safe_velocities(p, q2, q2, time_step=0.5, radius=1.0, max_speed=2.0,
                                   return_changed=True)
    # agent 1 moves away along the line of sight (its conservative check holds); agent 0
    # is projected onto "no approach"
    assert changed.tolist() == [True, False] and out[1, 0] - out[0, 0] >= -1e-12


@pytest.mark.parametrize("spacing", [0.15, 6.0])
def test_cheap_path_equals_the_grid(spacing):
    # Up to 64 agents without obstacles the layer first checks all pairs for "nobody in
    # anybody's reach" and then returns the proposals at once; adding far-away agents (out of
    # everybody's reach) skips that path and must not change anybody's answer, bit for bit.
    # spacing 6 m: nobody is in reach (the cheap path applies); 0.15: crowded (it does not).
    rng = np.random.default_rng(11)
    n = 60
    g = np.stack(np.meshgrid(np.arange(10), np.arange(6)), -1).reshape(-1, 2)
    P = g * spacing * 4 + rng.uniform(-spacing, spacing, (n, 2))
    V = rng.normal(size=(n, 2))
    Q = rng.normal(size=(n, 2)) * 1.5
    Q[::3] = Q[0]
    Q *= np.minimum(1.0, 2.0 / np.hypot(*Q.T))[:, None]
    far = 1000.0 + 10.0 * np.arange(30)[:, None] * np.ones((1, 2))
    a, ch_a = safe_velocities(P, V, Q, time_step=0.25, radius=0.4, max_speed=2.0,
                              return_changed=True)
    b, ch_b = safe_velocities(np.vstack([P, far]), np.vstack([V, np.zeros((30, 2))]),
                              np.vstack([Q, np.zeros((30, 2))]), time_step=0.25, radius=0.4,
                              max_speed=2.0, return_changed=True)
    assert (ch_a.sum() == 0) == (spacing > 1.0)
    assert a.tobytes() == b[:n].tobytes() and np.array_equal(ch_a, ch_b[:n])
