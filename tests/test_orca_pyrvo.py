"""compute_velocities against pyrvo (RVO2 in float32) stepped live.

pyrvo runs its own trajectory; at every step its state (positions, velocities, preferred
velocities: float32 values, exactly representable in float64) goes into compute_velocities,
and our new velocities are compared with the ones RVO2 computed in that ``do_step``, by the
reference README's float64-vs-float32 rule.
"""

from __future__ import annotations

import numpy as np
import pyrvo  # a test extra: a missing pyrvo must fail the suite, not skip it
from hypothesis import given, settings
from hypothesis import strategies as st

from naive import naive_lp2, naive_lp3, naive_orca_lines
from orcaform.orca import Obstacles, compute_velocities
from test_orca_properties import NAIVE_ATOL

OBSTACLE_SETS = {
    "none": [],
    "convex": [[(-2.0, -1.0), (2.0, -1.0), (2.0, 1.0), (-2.0, 1.0)]],
    "nonconvex": [[(3.0, -6.0), (9.0, -6.0), (9.0, 0.0), (7.5, 0.0), (7.5, -4.5), (4.5, -4.5),
                   (4.5, 0.0), (3.0, 0.0)]],
    "segments": [[(-6.0, 2.0), (-2.0, 6.0)], [(2.0, 4.0), (6.0, 4.0)]],
    "mixed": [[(-2.0, -1.0), (2.0, -1.0), (0.0, 2.0)],
              [(3.0, -6.0), (9.0, -6.0), (9.0, 0.0), (7.5, 0.0), (7.5, -4.5), (4.5, -4.5),
               (4.5, 0.0), (3.0, 0.0)],
              [(-8.0, -8.0), (-4.0, -8.0)]],
}


def _f32(x):
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def _run_pair(seed, n, dense, obstacle_key, steps=100):
    rng = np.random.default_rng(seed)
    box = 2.5 if dense else 9.0
    pos0 = _f32(rng.uniform(-box, box, (n, 2)))
    goals = _f32(rng.uniform(-9.0, 9.0, (n, 2)))
    params = {
        "radius": _f32(rng.uniform(0.2, 0.7, n)),
        "max_speed": _f32(rng.uniform(0.5, 2.0, n)),
        "neighbor_dist": _f32(rng.uniform(2.0, 10.0, n)),
        "max_neighbors": rng.integers(1, 12, n),
        "time_horizon": _f32(rng.uniform(0.5, 5.0, n)),
        "time_horizon_obst": _f32(rng.uniform(0.5, 5.0, n)),
    }
    dt = float(np.float32(0.2))
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(dt)
    for i in range(n):
        sim.add_agent(tuple(pos0[i]), float(params["neighbor_dist"][i]),
                      int(params["max_neighbors"][i]), float(params["time_horizon"][i]),
                      float(params["time_horizon_obst"][i]), float(params["radius"][i]),
                      float(params["max_speed"][i]), (0.0, 0.0))
    polygons = [_f32(p) for p in OBSTACLE_SETS[obstacle_key]]
    for poly in polygons:
        sim.add_obstacle([tuple(v) for v in poly])
    sim.process_obstacles()
    obstacles = Obstacles(polygons) if polygons else None

    errors = []
    suspects = []
    for _ in range(steps):
        pos = np.array([sim.get_agent_position(i).to_tuple() for i in range(n)])
        vel = np.array([sim.get_agent_velocity(i).to_tuple() for i in range(n)])
        d = goals - pos
        dist = np.hypot(d[:, 0], d[:, 1])
        speed = params["max_speed"]
        # (the 1e-12 only guards the division in the branch np.where discards, dist <= speed dt)
        pref = np.where((dist > speed * dt)[:, None],
                        d / np.maximum(dist, 1e-12)[:, None] * speed[:, None], d / dt)
        for i in range(n):
            sim.set_agent_pref_velocity(i, (float(pref[i, 0]), float(pref[i, 1])))
        pref = np.array([sim.get_agent_pref_velocity(i).to_tuple() for i in range(n)])
        sim.do_step()
        theirs = np.array([sim.get_agent_velocity(i).to_tuple() for i in range(n)])
        ours = compute_velocities(pos, vel, pref, time_step=dt, obstacles=obstacles, **params)
        assert np.all(np.isfinite(ours))
        err = np.hypot(*(ours - theirs).T)
        for i in np.flatnonzero(err > _SUSPECT):
            suspects.append((i, ours[i], theirs[i], pos, vel, pref))
        errors.append(err)
    _explain_far_rows(suspects, params, dt, obstacles)
    return np.concatenate(errors)


# A few rows may differ by more than the float32 rule expects, for two reasons we have seen,
# both float32 RVO2's:
# * two agent lines almost (but not within RVO_EPSILON) antiparallel: linearProgram3 works with
#   points far away and linearProgram1's discriminant cancels catastrophically (RVO2's answer
#   then even leaves its own speed circle);
# * an agent sliding along an obstacle sits at distance = radius to rounding, so which branch of
#   the obstacle-line case split is taken depends on the last bit.
# Every row above _SUSPECT must agree with the plain-Python float64 reference (so the difference
# is not ours), and such rows must be rare.
_SUSPECT = 1e-3


def _explain_far_rows(suspects, params, dt, obstacles):
    for i, ours, _theirs, pos, vel, pref in suspects:
        speed = params["max_speed"][i]
        lines, n_obst = naive_orca_lines(i, pos, vel, params["radius"], params["max_speed"],
                                         params["neighbor_dist"], params["max_neighbors"],
                                         params["time_horizon"], params["time_horizon_obst"],
                                         dt, obstacles)
        fail, want = naive_lp2(lines, speed, tuple(pref[i]), False)
        if fail < len(lines):
            want = naive_lp3(lines, n_obst, fail, speed, want)
        # the kernel-vs-naive bound (a few ulp of the lines, amplified < 1e5 by LP3)
        np.testing.assert_allclose(ours, want, rtol=0.0, atol=NAIVE_ATOL)


def _check_float32_rule(err, small=False):
    """The README's float64-vs-float32 rule; ``small`` scenes (a few hundred to a few thousand
    mostly crowded rows) get a count allowance instead of percentages."""
    worst = float(err.max())
    # Small scenes: the README's 0.2 % of rows above 1e-3, but at least 3 (a single
    # ill-conditioned contact can take a few rows), and 95 % instead of 99 % at 1e-5 for a few
    # crowded steps; measured over 80 random scenes: <= 2 rows above 1e-3, >= 98.3 % at 1e-5.
    # Rows above 1e-3 must also match the float64 naive port (_explain_far_rows).
    if small:
        assert np.sum(err > 1e-3) <= max(3, 0.002 * err.size), worst
        assert np.mean(err <= 1e-5) >= 0.95, worst
    else:
        assert np.mean(err <= 1e-3) >= 0.998, worst
        assert np.mean(err <= 1e-5) >= 0.99, worst
        assert worst <= 5e-2


@settings(max_examples=30)
@given(st.integers(0, 2**31), st.integers(2, 30), st.booleans(),
       st.sampled_from(sorted(OBSTACLE_SETS)))
def test_matches_pyrvo_each_step(seed, n, dense, obstacle_key):
    # One small scene is a few thousand rows, mostly crowded ones; the README's 99 % at 1e-5
    # is a rule for whole scenarios and is checked on the aggregate below.
    _check_float32_rule(_run_pair(seed, n, dense, obstacle_key), small=True)


def test_matches_pyrvo_dense_crowd_with_overlaps():
    # 60 agents packed in a 5 x 5 box, so many start overlapping (the collision branch).
    _check_float32_rule(_run_pair(12345, 60, True, "mixed", steps=120))


def test_matches_pyrvo_aggregate_of_scenes():
    err = np.concatenate([
        _run_pair(seed, n, dense, key)
        for seed, n, dense, key in [(1, 25, True, "mixed"), (2, 30, False, "nonconvex"),
                                    (3, 12, True, "segments"), (4, 30, False, "convex"),
                                    (5, 20, True, "none"), (6, 30, False, "mixed")]
    ])
    _check_float32_rule(err)
