"""orcaform.orca3d against the slow naive reference (tests/naive3d.py) and its invariants."""

from __future__ import annotations

import json

import numba
import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from naive3d import neighbours as naive_neighbours
from naive3d import step as naive_step
from orcaform.errors import InputError
from orcaform.orca3d import VelocitySolver3D, compute_velocities
from orcaform.orca3d.neighbors import build_grid3, choose_cell_size3, query_neighbors3


def _scene(seed, n, *, spread, overlap=False, kmax=None, hetero=False):
    """A random crowd; ``overlap`` packs it so that some agents touch."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-spread, spread, (n, 3))
    if overlap:
        pos[: n // 2] = pos[0] + rng.normal(0.0, 0.3, (n // 2, 3))
    vel = rng.normal(0.0, 1.0, (n, 3))
    pref = rng.normal(0.0, 1.5, (n, 3))
    if hetero:
        params = dict(
            radius=rng.uniform(0.2, 0.8, n), max_speed=rng.uniform(0.5, 3.0, n),
            neighbor_dist=rng.uniform(0.0, 8.0, n), max_neighbors=rng.integers(0, 12, n),
            time_horizon=rng.uniform(0.5, 10.0, n),
        )
    else:
        params = dict(radius=0.5, max_speed=2.0, neighbor_dist=6.0,
                      max_neighbors=10 if kmax is None else kmax, time_horizon=5.0)
    return pos, vel, pref, params


def _naive(pos, vel, pref, time_step, params):
    n = len(pos)
    full = {k: np.broadcast_to(np.asarray(v), (n,)).tolist() for k, v in params.items()}
    out = naive_step([tuple(p) for p in pos], [tuple(v) for v in vel],
                     [tuple(p) for p in pref], time_step=time_step, **full)
    return np.array(out)


# ------------------------------------------------------------------ the naive reference
def test_naive_reproduces_double_build(rvo2_3d_reference_dir):
    """The naive port itself against RVO2-3D's double build, on the scenario with every
    special case of the LPs (dense: parallel planes, LP4, collisions): it must be exact too,
    or it could not referee the kernels."""
    meta = json.loads((rvo2_3d_reference_dir / "dense.json").read_text())
    rows = pd.read_csv(rvo2_3d_reference_dir / "dense.csv.gz").to_numpy()
    f64 = pd.read_csv(rvo2_3d_reference_dir / "dense.f64.csv.gz").to_numpy()[:, 2:5]
    f32 = lambda x: np.asarray(x, dtype=np.float32).astype(np.float64)  # noqa: E731
    agents = meta["agents"]
    params = dict(
        radius=f32([a["radius"] for a in agents]),
        max_speed=f32([a["max_speed"] for a in agents]),
        neighbor_dist=f32([a["neighbor_dist"] for a in agents]),
        max_neighbors=np.array([a["max_neighbors"] for a in agents]),
        time_horizon=f32([a["time_horizon"] for a in agents]),
    )
    n = meta["num_agents"]
    data = f32(rows[:, 2:])
    dt = float(np.float32(meta["time_step"]))
    # 40 of the 200 steps (every 5th): the collinear overlapping group and LP4 rows included.
    for start in range(0, len(rows), 5 * n):
        b = data[start:start + n]
        got = _naive(b[:, 0:3], b[:, 3:6], b[:, 6:9], dt, params)
        np.testing.assert_array_equal(got, f64[start:start + n])


@settings(max_examples=40)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 24),
       kind=st.sampled_from(["sparse", "dense", "overlap", "hetero", "k1"]))
def test_kernels_match_naive(seed, n, kind):
    spread = {"sparse": 12.0, "dense": 3.0, "overlap": 3.0, "hetero": 4.0, "k1": 3.0}[kind]
    pos, vel, pref, params = _scene(seed, n, spread=spread, overlap=kind == "overlap",
                                    hetero=kind == "hetero", kmax=1 if kind == "k1" else None)
    got = compute_velocities(pos, vel, pref, time_step=0.1, **params)
    want = _naive(pos, vel, pref, 0.1, params)
    # The same operations in the same order on the same float64 inputs: bit-exact.  (No
    # distance ties: continuous random positions.)
    np.testing.assert_array_equal(got, want)


@given(seed=st.integers(0, 2**32 - 1), axis=st.integers(0, 2))
def test_head_on_pairs_match_naive_and_stay_finite(seed, axis):
    """Exactly head-on pairs along a coordinate axis (the README's NaN planes): the kernels
    keep the NaN inert exactly as the naive port, and return finite velocities."""
    rng = np.random.default_rng(seed)
    n = 6
    pos = np.zeros((n, 3))
    pos[:, axis] = np.linspace(-6.0, 6.0, n) + rng.uniform(-0.2, 0.2)
    vel = np.zeros((n, 3))
    vel[:, axis] = -np.sign(pos[:, axis]) * rng.uniform(0.5, 2.0)
    params = dict(radius=0.3, max_speed=2.0, neighbor_dist=5.0, max_neighbors=5,
                  time_horizon=5.0)
    got = compute_velocities(pos, vel, vel, time_step=0.05, **params)
    assert np.all(np.isfinite(got))
    np.testing.assert_array_equal(got, _naive(pos, vel, vel, 0.05, params))


# ------------------------------------------------------------------ invariants
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 60),
       kind=st.sampled_from(["dense", "overlap", "hetero"]))
def test_speed_limit(seed, n, kind):
    pos, vel, pref, params = _scene(seed, n, spread=3.0, overlap=kind == "overlap",
                                    hetero=kind == "hetero")
    got = compute_velocities(pos, vel, pref, time_step=0.1, **params)
    speed = np.broadcast_to(np.asarray(params["max_speed"], dtype=float), (n,))
    # Every result lies on the speed sphere's chords and discs (or is the clipped target),
    # computed with a handful of roundings each of relative size 2**-53: 1e-12 relative
    # leaves three orders of magnitude of room and still catches any missed clip.
    assert np.all(np.linalg.norm(got, axis=1) <= speed * (1.0 + 1e-12) + 1e-300)


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 80))
def test_permutation_equivariance(seed, n):
    """Permuting the agents permutes the answer, bit for bit.  Ties in distance are broken by
    id, which a permutation changes; continuous random positions have no ties."""
    pos, vel, pref, params = _scene(seed, n, spread=4.0, hetero=True)
    perm = np.random.default_rng(seed + 1).permutation(n)
    got = compute_velocities(pos, vel, pref, time_step=0.1, **params)
    pparams = {k: np.asarray(v)[perm] for k, v in params.items()}
    got_p = compute_velocities(pos[perm], vel[perm], pref[perm], time_step=0.1, **pparams)
    np.testing.assert_array_equal(got_p, got[perm])


@pytest.mark.slow
def test_one_and_two_threads_identical():
    pos, vel, pref, params = _scene(7, 3000, spread=25.0, hetero=True)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = compute_velocities(pos, vel, pref, time_step=0.1, **params)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = compute_velocities(pos, vel, pref, time_step=0.1, **params)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(one, two)


def _grid_neighbours(pos, nd, km, h):
    n = len(pos)
    order, sp, scell, cell_start, table, lo, ncell = build_grid3(pos, h)
    snd = nd[order]
    skm = km[order]
    k_cap = max(1, int(min(km.max(), n - 1)))
    slots = np.empty((n, k_cap), dtype=np.int64)
    dsq = np.empty((n, k_cap))
    counts = np.empty(n, dtype=np.int64)
    query_neighbors3(0, n, snd, skm, k_cap, order, sp, scell, cell_start, table, lo, ncell, h,
                     slots, dsq, counts)
    result = [None] * n
    for s in range(n):
        result[order[s]] = order[slots[s, :counts[s]]].tolist()
    return result


@settings(max_examples=30)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 300),
       layout=st.sampled_from(["uniform", "clusters", "plane", "grid"]),
       cell=st.sampled_from([None, 0.07, 0.6, 3.0, 50.0]))
def test_grid_equals_brute_force(seed, n, layout, cell):
    """The grid finds exactly the brute-force neighbours (sorted by (squared distance, id)),
    for any cell size, including lattice crowds full of exact ties."""
    rng = np.random.default_rng(seed)
    if layout == "uniform":
        pos = rng.uniform(-5, 5, (n, 3))
    elif layout == "clusters":
        pos = rng.normal(0, 0.5, (n, 3)) + rng.choice([-1e4, 0.0, 3e3], (n, 1))
    elif layout == "plane":
        pos = np.column_stack([rng.uniform(-20, 20, (n, 2)), np.zeros(n)])
    else:
        pos = rng.integers(-3, 4, (n, 3)).astype(float)
    nd = rng.uniform(0.0, 4.0, n)
    km = rng.integers(0, 15, n)
    h = choose_cell_size3(pos, nd, km) if cell is None else cell
    got = _grid_neighbours(pos, nd, km, h)
    for i in range(n):
        assert got[i] == naive_neighbours(i, pos.tolist(), nd.tolist(), km.tolist()), i


# ------------------------------------------------------------------ API
def test_solver_matches_function():
    pos, vel, pref, params = _scene(3, 40, spread=3.0, hetero=True)
    solver = VelocitySolver3D(40, time_step=0.1, **params)
    np.testing.assert_array_equal(solver(pos, vel, pref),
                                  compute_velocities(pos, vel, pref, time_step=0.1, **params))


def test_empty_crowd():
    z = np.zeros((0, 3))
    out = compute_velocities(z, z, z, time_step=0.1, radius=0.5, max_speed=1.0,
                             neighbor_dist=5.0, max_neighbors=3, time_horizon=2.0)
    assert out.shape == (0, 3)


@pytest.mark.parametrize("change, message", [
    (dict(positions=np.zeros((3, 2))), r"positions must have shape \(n, 3\), got shape \(3, 2\)"),
    (dict(velocities=np.zeros((2, 3))), r"velocities must have shape \(3, 3\)"),
    (dict(pref_velocities=[[0, 0, np.nan]] * 3), "pref_velocities must be finite, row 0"),
    (dict(radius=0.0), "radius must be finite and > 0, got 0.0"),
    (dict(radius=[0.5, 0.5]), r"radius must be a scalar or have shape \(3,\)"),
    (dict(max_neighbors=2.5), "max_neighbors must hold integers"),
    (dict(time_horizon_obst=-1.0), "time_horizon_obst must be finite and > 0"),
    (dict(time_step=0.0), "time_step must be finite and > 0"),
    (dict(obstacles="sphere"), "obstacles must be an orcaform.orca3d.Obstacles3D or None"),
])
def test_input_errors(change, message):
    args = dict(positions=np.eye(3), velocities=np.zeros((3, 3)), pref_velocities=np.zeros((3, 3)),
                time_step=0.1, radius=0.5, max_speed=1.0, neighbor_dist=5.0, max_neighbors=3,
                time_horizon=2.0)
    args.update(change)
    with pytest.raises(InputError, match=message):
        compute_velocities(args.pop("positions"), args.pop("velocities"),
                           args.pop("pref_velocities"), **args)
