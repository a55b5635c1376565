"""Property tests of the AVO engine: against tests/naive_avo.py, and invariants."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from naive_avo import naive_avo_velocities
from orcaform.avo import AvoSolver, compute_velocities
from orcaform.errors import InputError

KEYS = ("radius", "max_speed", "max_accel", "accel_interval", "neighbor_dist",
        "max_neighbors", "time_horizon")


def _scene(seed: int, n: int, kind: str, hetero: bool):
    """A random crowd: ``kind`` picks the layout, ``hetero`` per-agent parameters."""
    rng = np.random.default_rng(seed)
    if kind == "spread":
        pos = rng.uniform(-8.0, 8.0, (n, 2))
    elif kind == "dense":
        # Overlapping agents (the collision branch).
        pos = rng.uniform(-1.5, 1.5, (n, 2))
    elif kind == "coincident":
        pos = np.repeat(rng.uniform(-4.0, 4.0, (max(n // 2, 1), 2)), 2, axis=0)[:n]
        pos = np.vstack([pos, rng.uniform(-4.0, 4.0, (n - len(pos), 2))])
    else:  # crossing: pairs heading at each other (non-convex boundaries, kinks)
        ang = rng.uniform(0.0, 2 * np.pi, n)
        pos = np.stack([np.cos(ang), np.sin(ang)], 1) * rng.uniform(2.0, 6.0, (n, 1))
    vel = rng.normal(0.0, 1.0, (n, 2))
    pref = rng.normal(0.0, 1.5, (n, 2))
    if kind == "crossing":
        vel = -pos * rng.uniform(0.1, 0.5, (n, 1))
    vel[rng.random(n) < 0.2] = 0.0      # at rest: NaN speed lines
    if kind == "coincident":
        vel[1::2] = vel[0::2][: n // 2]  # same place, same velocity: degenerate lines
    if hetero:
        params = {
            "radius": rng.uniform(0.2, 0.8, n),
            "max_speed": rng.uniform(0.0, 3.0, n),
            "max_accel": rng.uniform(0.3, 6.0, n),
            "accel_interval": rng.choice([0.1, 0.25, 0.6, 2.0], n),
            "neighbor_dist": rng.uniform(0.0, 10.0, n),
            "max_neighbors": rng.integers(0, 8, n),
            "time_horizon": rng.uniform(0.5, 6.0, n),
        }
    else:
        params = {
            "radius": np.full(n, 0.5), "max_speed": np.full(n, 2.0),
            "max_accel": np.full(n, 2.0), "accel_interval": np.full(n, 0.25),
            "neighbor_dist": np.full(n, 6.0), "max_neighbors": np.full(n, 6),
            "time_horizon": np.full(n, 3.0),
        }
    return pos, vel, pref, params


scenes = st.tuples(
    st.integers(0, 2**32 - 1), st.integers(1, 9),
    st.sampled_from(["spread", "dense", "coincident", "crossing"]), st.booleans(),
    st.sampled_from([0.05, 0.1, 0.25]),
)


@settings(max_examples=40)
@given(scenes)
def test_matches_naive_reference(scene):
    seed, n, kind, hetero, dt = scene
    pos, vel, pref, params = _scene(seed, n, kind, hetero)
    got = compute_velocities(pos, vel, pref, time_step=dt, **params)
    want = np.array(naive_avo_velocities(
        pos, vel, pref, time_step=dt, **{k: list(v) for k, v in params.items()}))
    assert np.all(np.isfinite(got))
    # Same semantics and the same operation order as the README summary: the naive model
    # agrees bit for bit on the reference data, so only a neighbour tie (broken by id in
    # both) could differ; 1e-9 is the per-row level, far below any branch flip.
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)


@settings(max_examples=40)
@given(scenes)
def test_velocity_change_within_disc(scene):
    seed, n, kind, hetero, dt = scene
    pos, vel, pref, params = _scene(seed, n, kind, hetero)
    got = compute_velocities(pos, vel, pref, time_step=dt, **params)
    dv = np.hypot(*(got - vel).T)
    disc = params["max_accel"] * params["accel_interval"]
    # LP2 keeps its result in the disc; (v + dv) - v rounds by a few ulps of |v|.
    assert np.all(dv <= disc * (1 + 1e-12) + 1e-14 * np.hypot(*vel.T))


@settings(max_examples=25)
@given(st.integers(0, 2**32 - 1), st.integers(2, 40))
def test_permutation_equivariance(seed, n):
    pos, vel, pref, params = _scene(seed, n, "spread", True)
    perm = np.random.default_rng(seed + 1).permutation(n)
    a = compute_velocities(pos, vel, pref, time_step=0.1, **params)
    b = compute_velocities(pos[perm], vel[perm], pref[perm], time_step=0.1,
                           **{k: v[perm] for k, v in params.items()})
    # Continuous random positions: no equal distances, so no tie depends on the ids.
    np.testing.assert_array_equal(a[perm], b)


def test_isolated_agent_takes_clipped_preference():
    """No neighbours: dv = pref - v clipped to the disc, limited along d by the slab."""
    v = compute_velocities([[0.0, 0.0], [50.0, 0.0]], [[1.0, 0.0], [0.0, 0.0]],
                           [[1.0, 3.0], [0.3, 0.4]], time_step=0.1, radius=0.5,
                           max_speed=2.0, max_accel=8.0, accel_interval=0.5,
                           neighbor_dist=5.0, max_neighbors=5, time_horizon=2.0)
    np.testing.assert_allclose(v, [[1.0, 3.0], [0.3, 0.4]], atol=1e-15)
    v = compute_velocities([[0.0, 0.0]], [[1.0, 0.0]], [[1.0, 3.0]], time_step=0.1,
                           radius=0.5, max_speed=2.0, max_accel=4.0, accel_interval=0.5,
                           neighbor_dist=5.0, max_neighbors=5, time_horizon=2.0)
    np.testing.assert_allclose(v, [[1.0, 2.0]], atol=1e-15)   # the disc: |dv| <= 2
    v = compute_velocities([[0.0, 0.0]], [[1.0, 0.0]], [[10.0, 0.0]], time_step=0.1,
                           radius=0.5, max_speed=2.0, max_accel=4.0, accel_interval=0.5,
                           neighbor_dist=5.0, max_neighbors=5, time_horizon=2.0)
    # The max-speed line stops the along-direction speed at 2 (the disc would allow 3).
    np.testing.assert_allclose(v, [[2.0, 0.0]], atol=1e-15)


def test_head_on_pair_side_steps_symmetrically():
    p = np.array([[-3.0, 0.0], [3.0, 0.0]])
    v = np.array([[1.0, 0.0], [-1.0, 0.0]])
    new = compute_velocities(p, v, v, time_step=0.1, radius=0.5, max_speed=1.5,
                             max_accel=2.0, accel_interval=0.1, neighbor_dist=10.0,
                             max_neighbors=5, time_horizon=5.0)
    np.testing.assert_allclose(new[0], -new[1], atol=1e-12)
    assert abs(new[0, 1]) > 1e-3


@pytest.mark.parametrize("threads", [1, 2])
def test_threads_and_solver_give_identical_answers(threads):
    pos, vel, pref, params = _scene(7, 1500, "spread", True)
    pos = pos * 6.0   # 1500 agents, a few neighbours each
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        a = compute_velocities(pos, vel, pref, time_step=0.1, **params)
    finally:
        numba.set_num_threads(before)
    b = AvoSolver(1500, time_step=0.1, **params)(pos, vel, pref)
    np.testing.assert_array_equal(a, b)
    small = compute_velocities(pos[:9], vel[:9], pref[:9], time_step=0.1,
                               **{k: v[:9] for k, v in params.items()})
    want = np.array(naive_avo_velocities(pos[:9], vel[:9], pref[:9], time_step=0.1,
                                         **{k: list(v[:9]) for k, v in params.items()}))
    np.testing.assert_allclose(small, want, rtol=0.0, atol=1e-9)


def test_empty_crowd():
    out = compute_velocities(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)),
                             time_step=0.1, radius=0.5, max_speed=1.0, max_accel=1.0,
                             accel_interval=0.1, neighbor_dist=5.0, max_neighbors=3,
                             time_horizon=2.0)
    assert out.shape == (0, 2)


@pytest.mark.parametrize(("key", "value", "match"), [
    ("max_accel", 0.0, "max_accel must be finite and > 0, got 0.0"),
    ("max_accel", [1.0, -1.0], r"max_accel must be finite and > 0, got -1.0 \(agent 1\)"),
    ("accel_interval", np.nan, "accel_interval must be finite and > 0"),
    ("accel_interval", [1.0, 1.0, 1.0], r"accel_interval must be a scalar or have shape \(2,\)"),
    ("radius", 0.0, "radius must be finite and > 0"),
    ("max_neighbors", 1.5, "max_neighbors must hold integers"),
    ("time_step", -1.0, "time_step must be finite and > 0"),
])
def test_bad_parameters_name_the_argument(key, value, match):
    args = dict(time_step=0.1, radius=0.5, max_speed=1.0, max_accel=1.0, accel_interval=0.1,
                neighbor_dist=5.0, max_neighbors=3, time_horizon=2.0)
    args[key] = value
    with pytest.raises(InputError, match=match):
        compute_velocities(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)), **args)


def test_bad_state_names_the_argument():
    args = dict(time_step=0.1, radius=0.5, max_speed=1.0, max_accel=1.0, accel_interval=0.1,
                neighbor_dist=5.0, max_neighbors=3, time_horizon=2.0)
    with pytest.raises(InputError, match=r"velocities must have shape \(2, 2\)"):
        compute_velocities(np.zeros((2, 2)), np.zeros((3, 2)), np.zeros((2, 2)), **args)
    with pytest.raises(InputError, match="pref_velocities must be finite, row 1"):
        compute_velocities(np.zeros((2, 2)), np.zeros((2, 2)), [[0, 0], [np.inf, 0]], **args)
