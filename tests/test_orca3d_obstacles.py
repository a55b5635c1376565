"""Static 3-D obstacles (spheres, axis-aligned boxes): nothing enters an obstacle.

The obstacle planes are supporting planes of convex velocity obstacles (spheres) or of
half-spaces that contain the obstacle (boxes), see orcaform.orca3d.obstacles; both keep the
velocity 0 allowed outside an obstacle, so the obstacle LP is always feasible and every
agent that starts outside stays outside over the whole step, for any scene.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orcaform.errors import InputError
from orcaform.orca3d import Obstacles3D, Simulator3D, compute_velocities

# Allowed penetration (m): the planes are exact up to rounding of a few dozen operations on
# positions and speeds of size <= 100 (relative 2**-53 each, some 1e-13 m); 1e-9 m leaves
# four orders of magnitude and is still far below any real entry (agents move ~0.1 m/step).
TOL = 1e-9


def _box_distance(points, boxes):
    """Signed distance of points (..., 3) to boxes (m, 6): (..., m)."""
    p = points[..., None, :]
    lo, hi = boxes[:, :3], boxes[:, 3:]
    outside = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=-1)
    inside = np.minimum(np.min(p - lo, axis=-1), np.min(hi - p, axis=-1))
    return np.where(inside > 0.0, -inside, outside)


def _min_clearance(x, v, dt, radius, obstacles):
    """Smallest (distance to the surface - radius) over the segments x + t v, t in [0, dt],
    for every agent (rows of x, v) and obstacle: (n,).  Spheres in closed form; boxes by
    ternary search (the distance to a convex set is convex along a line)."""
    x = np.atleast_2d(x)
    v = np.atleast_2d(v)
    best = np.full(x.shape[0], np.inf)
    s = obstacles.spheres
    if len(s):
        rel = x[:, None, :] - s[None, :, :3]
        vv = np.sum(v * v, axis=1)[:, None]
        t = -np.sum(rel * v[:, None, :], axis=2) / np.where(vv > 0.0, vv, 1.0)
        t = np.clip(np.where(vv > 0.0, t, 0.0), 0.0, dt)
        d = np.linalg.norm(rel + t[..., None] * v[:, None, :], axis=2) - s[None, :, 3]
        best = np.minimum(best, d.min(axis=1))
    b = obstacles.boxes
    if len(b):
        lo = np.zeros((x.shape[0], len(b)))
        hi = np.full_like(lo, dt)
        at = lambda t: _box_distance(x[:, None, :] + t[..., None] * v[:, None, :], b)  # noqa: E731
        diag = np.arange(len(b))
        for _ in range(60):
            m1 = lo + (hi - lo) / 3
            m2 = hi - (hi - lo) / 3
            left = at(m1)[:, diag, diag] < at(m2)[:, diag, diag]
            hi = np.where(left, m2, hi)
            lo = np.where(left, lo, m1)
        for t in (np.zeros_like(lo), np.full_like(lo, dt), 0.5 * (lo + hi)):
            best = np.minimum(best, at(t)[:, diag, diag].min(axis=1))
    return best - radius


def _world(seed, n_agents, n_spheres, n_boxes):
    rng = np.random.default_rng(seed)
    spheres = np.column_stack([rng.uniform(-6, 6, (n_spheres, 3)),
                               rng.uniform(0.3, 3.0, n_spheres)])
    lo = rng.uniform(-6, 6, (n_boxes, 3))
    boxes = np.column_stack([lo, lo + rng.uniform(0.2, 4.0, (n_boxes, 3))])
    obstacles = Obstacles3D(spheres=spheres, boxes=boxes)
    radius = rng.uniform(0.1, 0.6, n_agents)
    # Agents anywhere outside every obstacle, some of them grazing one.
    pos = np.empty((n_agents, 3))
    k = 0
    while k < n_agents:
        p = rng.uniform(-9, 9, 3)
        if rng.random() < 0.4 and len(obstacles):
            # Just outside a surface: push a random point to a small clearance.
            clearance = rng.choice([1e-6, 1e-3, 0.05, 0.5])
            if n_spheres and (not n_boxes or rng.random() < 0.5):
                c = spheres[rng.integers(n_spheres)]
                d = rng.normal(size=3)
                p = c[:3] + (c[3] + radius[k] + clearance) * d / np.linalg.norm(d)
        if obstacles.signed_distance(p[None])[0] > radius[k] * (1 + 1e-9):
            pos[k] = p
            k += 1
    vel = rng.normal(0, 2.0, (n_agents, 3))
    pref = rng.normal(0, 2.0, (n_agents, 3))
    # Some agents aim straight at a sphere's centre (the degenerate cone case).
    for i in range(0, n_agents, 4):
        if n_spheres:
            c = spheres[i % n_spheres, :3]
            pref[i] = 3.0 * (c - pos[i]) / np.linalg.norm(c - pos[i])
            vel[i] = pref[i] if i % 8 == 0 else vel[i]
    params = dict(radius=radius, max_speed=rng.uniform(0.5, 4.0, n_agents), neighbor_dist=5.0,
                  max_neighbors=rng.integers(0, 8, n_agents),
                  time_horizon=rng.uniform(0.5, 5.0, n_agents),
                  time_horizon_obst=rng.choice([0.05, 0.5, 2.0, 10.0], n_agents))
    return pos, vel, pref, params, obstacles


@settings(max_examples=120)
@given(seed=st.integers(0, 2**32 - 1), n_agents=st.integers(1, 30),
       n_spheres=st.integers(0, 6), n_boxes=st.integers(0, 6),
       dt=st.sampled_from([0.01, 0.1, 0.25, 1.0]))
def test_nothing_enters_an_obstacle(seed, n_agents, n_spheres, n_boxes, dt):
    pos, vel, pref, params, obstacles = _world(seed, n_agents, n_spheres, n_boxes)
    new = compute_velocities(pos, vel, pref, time_step=dt, obstacles=obstacles, **params)
    assert np.all(np.isfinite(new))
    speed = np.linalg.norm(new, axis=1)
    # (Rounding on the speed sphere's chords, see test_orca3d_properties.test_speed_limit.)
    assert np.all(speed <= params["max_speed"] * (1 + 1e-12))
    clearance = _min_clearance(pos, new, dt, params["radius"], obstacles)
    assert np.all(clearance >= -TOL), (np.argmin(clearance), clearance.min())


@settings(max_examples=8)
@given(seed=st.integers(0, 2**32 - 1))
def test_swarm_rollout_never_enters(seed):
    """A swarm flying through a field of spheres and boxes for 150 steps (agents avoiding
    each other as well): nobody is ever inside an obstacle."""
    rng = np.random.default_rng(seed)
    sim = Simulator3D(0.1, radius=0.3, max_speed=2.0, neighbor_dist=4.0, max_neighbors=8,
                      time_horizon=2.0, time_horizon_obst=1.0)
    sim.add_sphere((0.0, 0.0, 0.0), 2.0)
    sim.add_sphere(rng.uniform(-3, 3, 3) + (0, 0, 4), 1.0)
    sim.add_box((-1.0, 3.0, -1.0), (1.0, 4.0, 6.0))
    sim.process_obstacles()
    obstacles = sim.obstacles
    starts = rng.uniform(-4, 4, (20, 3)) + (0.0, 0.0, -12.0)
    for p in starts:
        sim.add_agent(p)
    goals = starts * (1, 1, -1)
    for _ in range(150):
        to_goal = goals - sim.positions
        dist = np.linalg.norm(to_goal, axis=1, keepdims=True)
        sim.set_pref_velocities(to_goal * np.minimum(2.0 / np.maximum(dist, 1e-9), 1.0 / 0.1))
        before = sim.positions.copy()
        sim.step()
        assert np.all(_min_clearance(before, sim.velocities, 0.1, 0.3, obstacles) >= -TOL)
    # And they got past the obstacles (the swarm is not simply frozen).
    assert np.mean(sim.positions[:, 2] > 0.0) > 0.5


def test_head_on_into_sphere_stops_short():
    """Flying exactly at a sphere's centre (velocity along the axis: RVO2-3D's cone formula
    would give a NaN plane): deflected or stopped, never in."""
    obstacles = Obstacles3D(spheres=[[0.0, 0.0, 0.0, 1.0]])
    sim = Simulator3D(0.1, radius=0.5, max_speed=2.0, neighbor_dist=5.0, time_horizon=2.0,
                      time_horizon_obst=2.0)
    sim.add_agent((0.0, 0.0, -6.0), velocity=(0.0, 0.0, 2.0))
    sim.add_sphere((0.0, 0.0, 0.0), 1.0)
    sim.process_obstacles()
    for _ in range(100):
        sim.set_pref_velocities([[0.0, 0.0, 2.0]])
        sim.step()
        assert obstacles.signed_distance(sim.positions)[0] >= 0.5 - TOL
    assert np.all(np.isfinite(sim.positions))


def test_overlapping_agent_is_pushed_out_in_one_step():
    obstacles = Obstacles3D(spheres=[[0.0, 0.0, 0.0, 1.0]], boxes=[[3, -1, -1, 5, 1, 1]])
    pos = np.array([[0.0, 0.0, -1.2], [2.8, 0.0, 0.0], [4.2, 0.1, 0.0]])
    new = compute_velocities(pos, np.zeros((3, 3)), np.zeros((3, 3)), time_step=0.5,
                             radius=0.5, max_speed=10.0, neighbor_dist=0.0, max_neighbors=0,
                             time_horizon=2.0, obstacles=obstacles)
    after = pos + 0.5 * new
    assert np.all(obstacles.signed_distance(after) >= 0.5 - TOL)


def test_agents_only_unchanged_by_far_or_no_obstacles():
    """Obstacles out of reach (farther than tau * max_speed + r) change nothing, bit for bit;
    neither does an empty container."""
    rng = np.random.default_rng(1)
    pos = rng.uniform(-3, 3, (30, 3))
    vel = rng.normal(0, 1, (30, 3))
    pref = rng.normal(0, 1, (30, 3))
    kw = dict(time_step=0.1, radius=0.3, max_speed=1.0, neighbor_dist=4.0, max_neighbors=6,
              time_horizon=2.0, time_horizon_obst=2.0)
    base = compute_velocities(pos, vel, pref, **kw)
    far = Obstacles3D(spheres=[[100.0, 0, 0, 5.0]], boxes=[[0, 0, 50, 1, 1, 51]])
    np.testing.assert_array_equal(compute_velocities(pos, vel, pref, obstacles=far, **kw), base)
    np.testing.assert_array_equal(
        compute_velocities(pos, vel, pref, obstacles=Obstacles3D.empty(), **kw), base)


def test_signed_distance():
    obs = Obstacles3D(spheres=[[0, 0, 0, 1.0]], boxes=[[2, -1, -1, 4, 1, 1]])
    d = obs.signed_distance([[0, 0, 0], [0, 0, 3], [3, 0, 0], [5, 0, 0], [1.5, 0, 0]])
    np.testing.assert_allclose(d, [-1.0, 2.0, -1.0, 1.0, 0.5])
    assert np.all(Obstacles3D().signed_distance(np.zeros((2, 3))) == np.inf)


@pytest.mark.parametrize("kwargs, message", [
    (dict(spheres=[[0, 0, 0]]), r"spheres must have shape \(m, 4\), got shape \(1, 3\)"),
    (dict(spheres=[[0, 0, 0, 0]]), r"spheres\[0\] radius must be > 0, got 0"),
    (dict(spheres=[[0, 0, np.inf, 1]]), r"spheres\[0\] must be finite"),
    (dict(boxes=[[0, 0, 0, 1, 1, 1], [0, 0, 0, 1, -1, 1]]),
     r"boxes\[1\] must have min < max on every axis, got min \[0, 0, 0\] and max \[1, -1, 1\]"),
    (dict(boxes="box"), r"boxes must be a real array of shape \(m, 6\)"),
])
def test_container_errors(kwargs, message):
    with pytest.raises(InputError, match=message):
        Obstacles3D(**kwargs)


def test_single_rows_and_repr():
    obs = Obstacles3D(spheres=[1, 2, 3, 4], boxes=[0, 0, 0, 1, 1, 1])
    assert len(obs) == 2 and repr(obs) == "Obstacles3D(1 spheres, 1 boxes)"
