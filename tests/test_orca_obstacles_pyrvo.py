"""Obstacles against the real RVO2 (the ``pyrvo`` binding, float32) on random worlds.

The reference runs only hold counter-clockwise polygons; these worlds add segments, clockwise
rooms, non-convex polygons and overlapping polygons (many splits).  RVO2 computes in float32
and we in float64 on the same float32-representable inputs, so points and lines agree to
float32 rounding, and the order of two obstacle neighbours may differ only when their
distances tie to within float32 rounding.
"""

from __future__ import annotations

import numpy as np
import pyrvo  # a test extra: a missing pyrvo must fail the suite, not skip it
import pytest

from orcaform.orca.obstacles import Obstacles
from test_orca_obstacles import f32, kernel_lines, kernel_neighbors, random_world

N_WORLDS = 80
N_AGENTS = 25
U32 = 2.0**-24  # unit roundoff of float32


def _world(seed):
    polys = [f32(p) for p in random_world(seed).polygons]
    obst = Obstacles(polys)
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(0.25)
    for p in polys:
        sim.add_obstacle([(float(x), float(y)) for x, y in p])
    sim.process_obstacles()
    return obst, sim


def _float32_dist_sq_error(d, scale):
    """Bound on the rounding of RVO2's float32 squared distance ``d`` to a segment.

    The foot point ``a + t (b - a)`` is rounded by a few u32 of the coordinates (<= ``scale``),
    so the offset vector (length sqrt d) is off by <= 4 u32 scale and ``d`` by
    <= 8 u32 scale sqrt(d), plus its own few relative roundings."""
    return 8.0 * U32 * scale * np.sqrt(d) + 4.0 * U32 * d


def _same_up_to_near_ties(ids, dists, ref_ids, scale):
    """ids (with float64 squared distances) equal ref_ids except for swaps of neighbours
    whose distances float32 rounding cannot order."""
    if sorted(ids) != sorted(ref_ids):
        return False
    pos = {v: k for k, v in enumerate(ids)}
    for k, v in enumerate(ref_ids):
        j = pos[v]
        near = _float32_dist_sq_error(dists[j], scale) + _float32_dist_sq_error(dists[k], scale)
        if j != k and abs(dists[j] - dists[k]) > 2.0 * near:
            return False
    return True


@pytest.mark.parametrize("seed", range(0, 4 * N_WORLDS, 4))
def test_against_pyrvo(seed):
    obst, sim = _world(seed)
    m = sim.get_num_obstacle_vertices()
    assert m == obst.num_vertices
    pts = np.array([sim.get_obstacle_vertex(i).to_tuple() for i in range(m)]).reshape(m, 2)
    nxt = [sim.get_next_obstacle_vertex(i) for i in range(m)]
    prv = [sim.get_prev_obstacle_vertex(i) for i in range(m)]
    assert nxt == obst.next.tolist() and prv == obst.prev.tolist()
    # given vertices are the same float32 numbers; split points are float32 a + t (b - a):
    # a few u32 of coordinates <= 20 m, more for shallow cuts (t divides by a difference of
    # leftOf values); measured 3.1e-6 against this 1.8e-4
    given = ~obst.is_split
    np.testing.assert_array_equal(pts[given], obst.point[given])
    np.testing.assert_allclose(pts, obst.point, atol=1e-5 * (1 + np.abs(obst.point).max()))

    rng = np.random.default_rng(seed + 1)
    agents = []
    for a in range(N_AGENTS):
        pos = f32(rng.uniform(-15, 15, 2))
        vel = f32(rng.uniform(-3, 3, 2) * rng.choice([0.0, 0.1, 1.0]))
        rad, th, ms = (
            float(np.float32(v))
            for v in (rng.uniform(0.1, 1.5), rng.uniform(0.5, 6), rng.uniform(0.3, 4))
        )
        # maxNeighbors = 0: RVO2 then builds obstacle lines only
        sim.add_agent(tuple(map(float, pos)), 10.0, 0, 5.0, th, rad, ms, tuple(map(float, vel)))
        sim.set_agent_pref_velocity(a, (0.0, 0.0))
        agents.append((pos, vel, rad, th, ms))
    sim.do_step()

    scale = 15.0 + np.abs(obst.point).max(initial=0.0)
    for a, (pos, vel, rad, th, ms) in enumerate(agents):
        ids, dists = kernel_neighbors(obst, pos, (th * ms + rad) ** 2)
        ref_ids = [
            sim.get_agent_obstacle_neighbor(a, i)
            for i in range(sim.get_agent_num_obstacle_neighbors(a))
        ]
        assert _same_up_to_near_ties(ids, dists, ref_ids, scale), (a, ids, ref_ids)
        if ids != ref_ids:
            continue  # a float32 tie changed the order, and so possibly the lines
        got = kernel_lines(obst, pos, vel, rad, th, ms)
        n = sim.get_agent_num_orca_lines(a)
        want = np.array(
            [[*sim.get_agent_orca_line(a, i)[1], *sim.get_agent_orca_line(a, i)[0]]
             for i in range(n)]
        ).reshape(-1, 4)
        assert got.shape == want.shape, (a, got, want)
        # float32 line points (|q| <= 16 m/s here) and unit directions: a few u32 (6e-8) of
        # |q| each, 4e-6; measured 1.7e-6 over all 2000 agents
        np.testing.assert_allclose(got, want, atol=2e-5, rtol=0)


def test_new_velocities_with_obstacles_only_match_pyrvo():
    """The whole step with obstacle lines only (max_neighbors = 0) against RVO2 itself.

    Agents touching an obstacle get lines through the origin; there the LP can be so
    ill-conditioned that float32 and float64 differ a lot (e.g. RVO2 finds ~0 where the
    float64 arithmetic on the same lines finds LP3 infeasible and keeps the LP2 point), so
    those rows are only counted.  Every other row must agree to float32 rounding."""
    from orcaform.orca.api import compute_velocities

    free_err, n_touch = [], 0
    for seed in range(1, 4 * 40, 4):
        obst, sim = _world(seed)
        rng = np.random.default_rng(seed + 2)
        n = N_AGENTS
        pos = f32(rng.uniform(-15, 15, (n, 2)))
        vel = f32(rng.uniform(-3, 3, (n, 2)))
        pref = f32(rng.uniform(-3, 3, (n, 2)))
        rad = f32(rng.uniform(0.1, 1.5, n))
        th = f32(rng.uniform(0.5, 6, n))
        ms = f32(rng.uniform(0.3, 4, n))
        for a in range(n):
            sim.add_agent(tuple(map(float, pos[a])), 10.0, 0, 5.0, float(th[a]), float(rad[a]),
                          float(ms[a]), tuple(map(float, vel[a])))
            sim.set_agent_pref_velocity(a, tuple(map(float, pref[a])))
        sim.do_step()
        want = np.array([sim.get_agent_velocity(a).to_tuple() for a in range(n)])
        got = compute_velocities(
            pos, vel, pref, time_step=0.25, radius=rad, max_speed=ms, neighbor_dist=10.0,
            max_neighbors=0, time_horizon=5.0, time_horizon_obst=th, obstacles=obst,
        )
        err = np.hypot(*(got - want).T)
        for a in range(n):
            lines = kernel_lines(obst, pos[a], vel[a], rad[a], th[a], ms[a])
            touching = np.any((lines[:, 0] == 0.0) & (lines[:, 1] == 0.0))
            if touching:
                n_touch += 1
            else:
                free_err.append(err[a])
    free_err = np.array(free_err)
    assert len(free_err) > 900
    # the LP vertex moves with its lines (float32 rounding, <= 4e-6) over the sine of their
    # angle; measured 1.4e-6 over 945 rows
    assert free_err.max() <= 2e-5, np.sort(free_err)[-5:]
    assert n_touch > 0
