"""Property tests of the ORCA engine: against tests/naive.py, and invariants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from naive import (
    naive_compute_velocities,
    naive_lp2,
    naive_neighbors,
    naive_orca_lines,
    violated_by,
)
from orcaform.orca import Obstacles, compute_velocities
from orcaform.orca.neighbors import (
    build_grid,
    choose_cell_size,
    processing_order,
    query_agent_neighbors,
    query_neighbors_range,
)

POLYGON_SETS = {
    "none": [],
    "square": [[(-2.0, -2.0), (2.0, -2.0), (2.0, 2.0), (-2.0, 2.0)]],
    # A non-convex U, a segment, and a clockwise room around everything.
    "mixed": [
        [(4.0, -6.0), (9.0, -6.0), (9.0, -1.0), (8.0, -1.0), (8.0, -5.0), (5.0, -5.0),
         (5.0, -1.0), (4.0, -1.0)],
        [(-6.0, 3.0), (-3.0, 6.0)],
        [(-15.0, -15.0), (-15.0, 15.0), (15.0, 15.0), (15.0, -15.0)],
    ],
}


def _scene(seed: int, n: int, kind: str, hetero: bool):
    """A random crowd; ``kind`` picks the layout, ``hetero`` per-agent parameters."""
    rng = np.random.default_rng(seed)
    if kind == "spread":
        pos = rng.uniform(-12.0, 12.0, (n, 2))
    elif kind == "dense":
        # Overlapping agents: spacing below the diameter.
        pos = rng.uniform(-2.0, 2.0, (n, 2))
    elif kind == "coincident":
        pos = np.repeat(rng.uniform(-5.0, 5.0, (max(n // 3, 1), 2)), 3, axis=0)[:n]
        pos = np.vstack([pos, rng.uniform(-5.0, 5.0, (n - len(pos), 2))])
    else:  # lattice: many exactly equal distances
        side = int(np.ceil(np.sqrt(n)))
        g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
        pos = g * 1.5 - 5.0
    vel = rng.normal(0.0, 0.8, (n, 2))
    pref = rng.normal(0.0, 1.0, (n, 2))
    if kind == "coincident":
        vel[: n // 2] = 0.0
        pref[::2] = 0.0
    if hetero:
        params = {
            "radius": rng.uniform(0.2, 0.8, n),
            "max_speed": rng.uniform(0.0, 2.0, n),
            "neighbor_dist": rng.uniform(0.0, 10.0, n),
            "max_neighbors": rng.integers(0, 12, n),
            "time_horizon": rng.uniform(0.5, 8.0, n),
            "time_horizon_obst": rng.uniform(0.5, 8.0, n),
        }
    else:
        params = {
            "radius": np.full(n, 0.5),
            "max_speed": np.full(n, 1.5),
            "neighbor_dist": np.full(n, 6.0),
            "max_neighbors": np.full(n, 8),
            "time_horizon": np.full(n, 3.0),
            "time_horizon_obst": np.full(n, 2.0),
        }
    return pos, vel, pref, params


scenes = st.tuples(
    st.integers(0, 2**31),
    st.integers(1, 40),
    st.sampled_from(["spread", "dense", "coincident", "lattice"]),
    st.booleans(),
    st.sampled_from(sorted(POLYGON_SETS)),
)


@settings(max_examples=150)
@given(scenes)
def test_matches_naive(scene):
    seed, n, kind, hetero, poly_key = scene
    pos, vel, pref, params = _scene(seed, n, kind, hetero)
    obstacles = Obstacles(POLYGON_SETS[poly_key]) if POLYGON_SETS[poly_key] else None
    got = compute_velocities(pos, vel, pref, time_step=0.25, obstacles=obstacles, **params)
    want = np.array(naive_compute_velocities(pos, vel, pref, time_step=0.25,
                                             obstacles=obstacles, **params))
    assert np.all(np.isfinite(got))
    # NAIVE_ATOL: the same operations up to regrouping, so lines differ by a few ulp
    np.testing.assert_allclose(got, want, rtol=0.0, atol=NAIVE_ATOL)


# Kernel against tests/naive.py.  Both follow RVO2's formulas in RVO2's order, up to a
# regrouping here and there (measured: 92 % of 400 random scenes bit-identical, the rest
# <= 6.7e-16).  A few ulp of an agent line (|p| <= ~10 m/s) can be amplified by linear
# program 3's projection of nearly parallel lines, 1 / |det| < 1e5 (RVO2's epsilon):
# ~4 u 10 1e5 ~ 4e-10 at worst.
NAIVE_ATOL = 1e-9

_U = 2.0**-53  # unit roundoff of float64


def speed_rounding_bound(lines, radius: float) -> float:
    """How far above ``radius`` rounding can put the speed of an LP result (m/s).

    A result on the speed circle comes from linear program 1 on some line with point ``p``
    (RVO2's own formula): ``t = -dot +- sqrt(disc)`` with ``disc = dot^2 + R^2 - |p|^2`` and
    ``v = p + t d``.  In exact arithmetic ``|v|^2 = R^2 + (disc_computed - disc)``, so the excess
    of ``|v|^2`` over ``R^2`` is the rounding of ``disc`` (a few units of ``u (dot^2 + R^2 +
    |p|^2) <= 2u (|p|^2 + R^2)`` each) plus the rounding of ``t`` and of ``p + t d`` (of order
    ``u |t| |v|``, ``|t| <= |p| + R``): at most ``16 u (|p| + R)^2`` (a factor ~2 of
    slack over the sum of those terms).  Hence ``|v| - R <= 16 u (|p| + R)^2 / R``.

    The line may be one of linear program 3's *projected* lines, whose point is the
    intersection of two constraint lines: ``p_i + s d_i`` with ``|s| = |num / det|`` and
    ``|det| > 1e-5`` (RVO2's epsilon), so ``|p|`` can reach ``1e5`` times the scene's scale.
    That is why RVO2's double build itself returns speeds up to 1.5e-8 above ``max_speed`` on
    LP3 rows (e.g. ``_scene(29, 29, "dense", False)`` with the "mixed" polygons), and why the
    bound takes the largest such point over all pairs of lines, not only the given lines.
    """
    if radius <= 0.0:
        return 0.0
    big = max((float(np.hypot(pt[0], pt[1])) for pt, _ in lines), default=0.0)
    for a, (p, d) in enumerate(lines):
        for q, e in lines[:a]:
            det = d[0] * e[1] - d[1] * e[0]
            if abs(det) > 1e-5:
                s = (e[0] * (p[1] - q[1]) - e[1] * (p[0] - q[0])) / det
                big = max(big, float(np.hypot(p[0] + s * d[0], p[1] + s * d[1])))
            else:  # the parallel case of LP3 projects through the midpoint
                big = max(big, float(np.hypot(0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1]))))
    return 16.0 * _U * (big + radius) ** 2 / radius


@settings(max_examples=80)
@given(scenes)
def test_feasible_result_satisfies_every_half_plane(scene):
    seed, n, kind, hetero, poly_key = scene
    pos, vel, pref, params = _scene(seed, n, kind, hetero)
    obstacles = Obstacles(POLYGON_SETS[poly_key]) if POLYGON_SETS[poly_key] else None
    got = compute_velocities(pos, vel, pref, time_step=0.25, obstacles=obstacles, **params)
    speed = np.hypot(got[:, 0], got[:, 1])
    for i in range(n):
        lines, _ = naive_orca_lines(i, pos, vel, params["radius"], params["max_speed"],
                                    params["neighbor_dist"], params["max_neighbors"],
                                    params["time_horizon"], params["time_horizon_obst"], 0.25,
                                    obstacles)
        bound = speed_rounding_bound(lines, params["max_speed"][i])
        assert speed[i] <= params["max_speed"][i] + bound, (i, speed[i], bound)
        fail, _ = naive_lp2(lines, params["max_speed"][i], tuple(pref[i]), False)
        if fail == len(lines):
            # LP1 puts v on one line at t = num / den clipped to the circle (|t| <= |p| + R);
            # the violation of any line is then a few roundings of the line points' size
            # (measured <= 2.5e-16 scale).  (LP1 skips lines within 1e-5 rad of parallel,
            # which could leave |t| 1e-5 if they also nearly coincide: not met at random.)
            v = tuple(got[i])
            worst = max((violated_by(line, v) for line in lines), default=0.0)
            scale = max([params["max_speed"][i], 1.0] + [abs(c) for pt, _ in lines for c in pt])
            assert worst <= 64 * _U * scale, (i, worst, scale)


@settings(max_examples=50)
@given(scenes, st.integers(0, 2**31))
def test_permuting_agents_permutes_the_result(scene, perm_seed):
    seed, n, kind, hetero, poly_key = scene
    if kind in ("lattice", "coincident"):
        kind = "spread"  # exact distance ties are broken by id, which a permutation changes
    pos, vel, pref, params = _scene(seed, n, kind, hetero)
    obstacles = Obstacles(POLYGON_SETS[poly_key]) if POLYGON_SETS[poly_key] else None
    perm = np.random.default_rng(perm_seed).permutation(n)
    base = compute_velocities(pos, vel, pref, time_step=0.25, obstacles=obstacles, **params)
    shuffled = compute_velocities(pos[perm], vel[perm], pref[perm], time_step=0.25,
                                  obstacles=obstacles,
                                  **{k: v[perm] for k, v in params.items()})
    # each agent sees the same neighbours in the same (distance) order and does the same
    # operations: bit-identical
    np.testing.assert_array_equal(shuffled, base[perm])


def test_coincident_agents_and_zero_preferences_are_finite():
    # Everybody on one point, at rest, with zero preferred velocity: every pair overlaps
    # with w = 0 (no direction).  RVO2 ignores those NaN lines; we must give finite zeros.
    n = 50
    pos = np.zeros((n, 2))
    zero = np.zeros((n, 2))
    kw = dict(time_step=0.1, radius=0.5, max_speed=1.0, neighbor_dist=5.0, max_neighbors=10,
              time_horizon=2.0, time_horizon_obst=2.0)
    out = compute_velocities(pos, zero, zero, **kw)
    assert np.array_equal(out, zero)
    # Coincident but moving differently: a defined, finite, separating answer.
    vel = np.zeros((n, 2))
    vel[::2, 0] = 0.5
    pref = np.random.default_rng(1).normal(size=(n, 2))
    out = compute_velocities(pos, vel, pref, **kw)
    assert np.all(np.isfinite(out))
    want = np.array(naive_compute_velocities(
        pos, vel, pref, time_step=0.1, radius=[0.5] * n, max_speed=[1.0] * n,
        neighbor_dist=[5.0] * n, max_neighbors=[10] * n, time_horizon=[2.0] * n,
        time_horizon_obst=[2.0] * n))
    np.testing.assert_allclose(out, want, rtol=0.0, atol=NAIVE_ATOL)


def test_single_agent_and_no_neighbours_returns_clipped_preference():
    pref = np.array([[3.0, 4.0]])
    out = compute_velocities(np.zeros((1, 2)), np.zeros((1, 2)), pref, time_step=0.25,
                             radius=0.5, max_speed=2.0, neighbor_dist=10.0, max_neighbors=10,
                             time_horizon=5.0, time_horizon_obst=5.0)
    # (3, 4) / 5 * 2: a rounding or two of components <= 2
    np.testing.assert_allclose(out, [[1.2, 1.6]], rtol=0, atol=1e-15)
    empty = compute_velocities(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)),
                               time_step=0.25, radius=0.5, max_speed=2.0, neighbor_dist=10.0,
                               max_neighbors=10, time_horizon=5.0, time_horizon_obst=5.0)
    assert empty.shape == (0, 2)


def test_head_on_pair_is_symmetric_and_avoids():
    p = np.array([[-2.0, 0.0], [2.0, 0.0]])
    pref = np.array([[1.0, 0.0], [-1.0, 0.0]])
    out = compute_velocities(p, pref, pref, time_step=0.25, radius=0.5, max_speed=1.0,
                             neighbor_dist=10.0, max_neighbors=10, time_horizon=5.0,
                             time_horizon_obst=5.0)
    # negating every input negates every intermediate exactly (rounding is sign-symmetric)
    np.testing.assert_array_equal(out[0], -out[1])
    # Relative velocity leaves the collision cone: |y| component grew.
    assert abs(out[0, 1]) > 0.05


# ------------------------------------------------------------------ neighbour search alone
def _all_neighbors(pos, nd, kmax, h):
    grid = build_grid(pos, h)
    order = grid[0]
    slot_of = np.empty(len(pos), dtype=np.int64)
    slot_of[order] = np.arange(len(pos))
    result = []
    for i in range(len(pos)):
        ids, dsq = query_agent_neighbors(slot_of[i], nd[i] * nd[i],
                                         int(min(kmax[i], len(pos) - 1)), grid)
        assert np.all(np.diff(dsq) >= 0.0)
        result.append([int(j) for j in ids])
    # The chunked kernel the driver uses gives the same lists for every slot at once.
    k_cap = max(int(kmax.max(initial=0)), 1)
    slots = np.empty((len(pos), k_cap), dtype=np.int64)
    dsq = np.empty((len(pos), k_cap))
    counts = np.empty(len(pos), dtype=np.int64)
    visit = processing_order(grid[1], grid[2], grid[6], grid[7])
    assert np.array_equal(np.sort(visit), np.arange(len(pos)))
    query_neighbors_range(0, len(pos), visit, nd, kmax, k_cap, *grid, slots, dsq, counts)
    for v, s in enumerate(visit):
        assert [int(order[t]) for t in slots[v, :counts[v]]] == result[order[s]]
    return result


@settings(max_examples=80)
@given(st.integers(0, 2**31), st.integers(2, 120),
       st.sampled_from(["uniform", "clusters", "line", "lattice"]),
       st.sampled_from([0.05, 0.3, 1.0, 4.0, 50.0, "auto"]))
def test_grid_neighbors_match_brute_force(seed, n, layout, h):
    rng = np.random.default_rng(seed)
    if layout == "uniform":
        pos = rng.uniform(-10.0, 10.0, (n, 2))
    elif layout == "clusters":
        # Far-apart clusters: the bounding-box grid is too big, buckets are hashed.
        centres = rng.uniform(-1e4, 1e4, (3, 2))
        pos = centres[rng.integers(0, 3, n)] + rng.normal(0.0, 1.0, (n, 2))
    elif layout == "line":
        pos = np.column_stack([np.linspace(-50.0, 50.0, n), np.zeros(n)])
    else:
        side = int(np.ceil(np.sqrt(n)))
        pos = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
        pos = pos.astype(np.float64)
    nd = rng.uniform(0.0, 8.0, n)
    kmax = rng.integers(0, 15, n)
    if h == "auto":
        h = choose_cell_size(pos, nd, kmax)
        # 0.0 means "no agent searches" (every max_neighbors or neighbor_dist is 0): then no
        # grid is built and every list is empty, which the brute force must agree with.
        searching = np.any((kmax > 0) & (nd > 0.0))
        assert (h > 0.0) == bool(searching)
        if not searching:
            assert all(naive_neighbors(pos, i, nd[i], kmax[i]) == [] for i in range(n))
            return
    got = _all_neighbors(pos, nd, kmax, float(h))
    for i in range(n):
        assert got[i] == naive_neighbors(pos, i, nd[i], kmax[i]), i


def test_huge_neighbor_distance_in_a_sparse_world_is_fast_and_exact():
    # Two tight clusters 1e6 apart (a hashed grid with about 1e12 cells in its box), lists
    # that never fill and a neighbour distance that spans everything: the query must not walk
    # the empty cells (it would take hours) and must still find every agent.
    rng = np.random.default_rng(2)
    pos = np.vstack([rng.normal(0.0, 0.5, (30, 2)), rng.normal(1e6, 0.5, (30, 2))])
    nd = np.full(60, 3.0)
    nd[57:] = 5e6  # three agents of the second cluster look at everything
    kmax = np.full(60, 100)
    h = choose_cell_size(pos, nd, kmax)
    grid = build_grid(pos, h)
    assert grid[7][2] == 1  # hashed
    got = _all_neighbors(pos, nd, kmax, h)
    for i in range(60):
        assert got[i] == naive_neighbors(pos, i, nd[i], kmax[i])
    assert len(got[59]) == 59


def test_choose_cell_size_shrinks_in_dense_crowds():
    rng = np.random.default_rng(0)
    pos = rng.uniform(0.0, 100.0, (20000, 2))  # about 2 agents per unit area
    h = choose_cell_size(pos, np.full(20000, 15.0), np.full(20000, 10, dtype=np.int64))
    # it aims at pi h^2 (2 / m^2) ~ max_neighbors + 1, h = sqrt(11 / (2 pi)) = 1.3 m (measured
    # 1.30), far below the median neighbour distance 15 m; a performance choice, so wide bounds
    assert 0.9 < h < 8.0
    sparse = rng.uniform(0.0, 1e4, (200, 2))
    # Sparse (lists will not fill): larger cells, fewer of them to visit.
    assert choose_cell_size(sparse, np.full(200, 15.0), np.full(200, 10, dtype=np.int64)) == 30.0
    assert choose_cell_size(pos, np.zeros(20000), np.full(20000, 10, dtype=np.int64)) == 0.0


def _jittered_lattice(n, seed=0):
    # The dense crossing crowd of benchmarks/bench_orca.py: spacing 2, jitter +-0.5.
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    pos = (g - g.mean(axis=0)) * 2.0
    return pos + rng.uniform(-0.5, 0.5, pos.shape)


@pytest.mark.parametrize("n", [100_000, 1_000_000])
def test_cell_occupancy_estimate_is_unbiased_on_a_lattice(n):
    # The estimate from about 32 768 sampled agents must match the exact mean occupancy.
    # Regression: sampling every n // 32768-th id on the 1M lattice (rows of 1000 ids) gave
    # 8.8 instead of 7.2 agents per cell, the cell shrank to a sixth and a call was 8x slower.
    from orcaform.orca.neighbors import _bucket_count, _occupancy

    pos = _jittered_lattice(n)
    x0, y0 = pos.min(axis=0)
    size = _bucket_count(2 * n + 2)
    exact = _occupancy(pos, 1, x0, y0, 1 / 5.0, np.empty(size, np.int64), np.empty(size, np.int64))
    stride = n // 32768
    est = _occupancy(pos, stride, x0, y0, 1 / 5.0, np.empty(size, np.int64),
                     np.empty(size, np.int64))
    # Sampling error of a mean over ~16 000 sampled cells: a few per cent at most.
    assert abs(est - exact) < 0.05 * exact


def test_cell_size_depends_on_density_not_on_crowd_size():
    # Same density, 10x the agents: the same cell (the 1M crowd used to get a 6x smaller one,
    # and a hashed grid, see test_cell_occupancy_estimate_is_unbiased_on_a_lattice).
    hs = []
    for n in (100_000, 1_000_000):
        pos = _jittered_lattice(n)
        hs.append(choose_cell_size(pos, np.full(n, 5.0), np.full(n, 10, dtype=np.int64)))
        assert build_grid(pos, hs[-1])[7][2] == 0  # dense grid
    assert 0.8 < hs[1] / hs[0] < 1.25


@pytest.mark.parametrize("n_threads", [1, 2])
def test_thread_count_does_not_change_the_answer(n_threads):
    import numba

    pos, vel, pref, params = _scene(7, 3000, "dense", True)
    pos *= 15.0
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(min(n_threads, numba.config.NUMBA_NUM_THREADS))
        a = compute_velocities(pos, vel, pref, time_step=0.25, **params)
    finally:
        numba.set_num_threads(before)
    b = compute_velocities(pos, vel, pref, time_step=0.25, **params)
    assert np.array_equal(a, b)
