"""Obstacles (RVO2's vertex table and obstacle tree) and the obstacle ORCA-line kernel."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from naive_obstacles import (
    brute_obstacle_neighbors,
    left_of,
    naive_obstacle_lines,
    naive_obstacle_neighbors,
)
from orcaform.config import RVO_EPSILON
from orcaform.errors import InputError
from orcaform.orca.obstacle_lines import obstacle_neighbors, obstacle_orca_lines
from orcaform.orca.obstacles import Obstacles

OBSTACLE_SCENARIOS = ["blocks", "random_mix"]


def f32(x) -> np.ndarray:
    """Round to float32 (the bits RVO2 used), widen back to float64."""
    return np.asarray(x, dtype=np.float64).astype(np.float32).astype(np.float64)


def p32(x) -> float:
    return float(np.float32(x))


def load_meta(ref_dir, name):
    with open(ref_dir / f"{name}.json") as fh:
        return json.load(fh)


def reference_obstacles(meta) -> Obstacles:
    return Obstacles([f32(p) for p in meta["obstacles"]])


def scratch(obst: Obstacles):
    m = obst.num_vertices
    return (
        np.empty(m, np.float64),
        np.empty(m, np.int64),
        np.empty(m + 1, np.int64),
        np.full((max(m, 1), 4), np.nan),
    )


def kernel_lines(obst, pos, vel, radius, th, max_speed):
    nd, ni, stk, lines = scratch(obst)
    k = obstacle_orca_lines(
        float(pos[0]), float(pos[1]), float(vel[0]), float(vel[1]),
        float(radius), float(th), float(max_speed), *obst.kernel_args(), nd, ni, stk, lines,
    )
    return lines[:k].copy()


def kernel_neighbors(obst, pos, range_sq):
    nd, ni, stk, _ = scratch(obst)
    k = obstacle_neighbors(
        float(pos[0]), float(pos[1]), float(range_sq), obst.point, obst.next,
        obst.tree_vertex, obst.tree_left, obst.tree_right, nd, ni, stk,
    )
    return [int(i) for i in ni[:k]], nd[:k].copy()


# ---------------------------------------------------------------------------- vertex table
@pytest.mark.parametrize("name", OBSTACLE_SCENARIOS)
def test_vertex_table_matches_rvo2(rvo2_reference_dir, name):
    meta = load_meta(rvo2_reference_dir, name)
    obst = reference_obstacles(meta)
    ref = meta["obstacle_vertices_after_processObstacles"]
    assert obst.num_vertices == len(ref)
    assert [r["id"] for r in ref] == list(range(len(ref)))
    np.testing.assert_array_equal(obst.next, [r["next"] for r in ref])
    np.testing.assert_array_equal(obst.prev, [r["prev"] for r in ref])
    np.testing.assert_array_equal(obst.is_convex, [r["is_convex"] for r in ref])
    np.testing.assert_array_equal(obst.is_split, [r["split_vertex"] for r in ref])
    np.testing.assert_array_equal(obst.point, f32([r["point"] for r in ref]))
    # the table's directions are float32 normalisations (a sum of squares, a sqrt, a division:
    # <= 3 roundings of u32 = 6e-8 on components <= 1), ours float64
    np.testing.assert_allclose(obst.direction, [r["direction"] for r in ref], atol=2e-7, rtol=0)


def test_random_mix_splits_the_u_bottom_edge(rvo2_reference_dir):
    obst = reference_obstacles(load_meta(rvo2_reference_dir, "random_mix"))
    split = np.flatnonzero(obst.is_split)
    np.testing.assert_array_equal(obst.point[split], [[7.0, -10.0], [11.0, -10.0]])
    # The bottom edge (4,-10)->(14,-10) is now the chain 6 -> 14 -> 15 -> 7.
    assert [int(obst.next[6]), int(obst.next[14]), int(obst.next[15])] == [14, 15, 7]
    assert [int(obst.prev[7]), int(obst.prev[15]), int(obst.prev[14])] == [15, 14, 6]
    np.testing.assert_array_equal(obst.direction[split], [[1.0, 0.0], [1.0, 0.0]])


@pytest.mark.parametrize("name", OBSTACLE_SCENARIOS)
def test_from_vertex_table_reproduces_table(rvo2_reference_dir, name):
    meta = load_meta(rvo2_reference_dir, name)
    ref = [
        {**r, "point": f32(r["point"]).tolist()}
        for r in meta["obstacle_vertices_after_processObstacles"]
    ]
    obst = Obstacles.from_vertex_table(ref)
    built = reference_obstacles(meta)
    assert obst.num_vertices == built.num_vertices  # no further splits needed
    for a in ("point", "next", "prev", "is_convex", "is_split"):
        np.testing.assert_array_equal(getattr(obst, a), getattr(built, a))
    # both normalise the same float32 points in float64: a few roundings of components <= 1
    np.testing.assert_allclose(obst.direction, built.direction, atol=1e-15, rtol=0)
    _check_tree(obst)


# ---------------------------------------------------------------------------- diag file
def _diag_rows(ref_dir, name):
    meta = load_meta(ref_dir, name)
    rows = pd.read_csv(ref_dir / f"{name}.csv.gz")
    diag = pd.read_csv(
        ref_dir / f"{name}.diag.csv.gz", keep_default_na=False, dtype={"obst_nbrs": str}
    )
    assert len(rows) == len(diag)
    assert (rows["step"].to_numpy() == diag["step"].to_numpy()).all()
    assert (rows["agent"].to_numpy() == diag["agent"].to_numpy()).all()
    return meta, rows, diag


@pytest.mark.parametrize("name", OBSTACLE_SCENARIOS)
def test_neighbors_and_line_counts_match_rvo2_diag(rvo2_reference_dir, name):
    meta, rows, diag = _diag_rows(rvo2_reference_dir, name)
    obst = reference_obstacles(meta)
    params = np.array(
        [[p32(a["radius"]), p32(a["time_horizon_obst"]), p32(a["max_speed"])]
         for a in meta["agents"]]
    )
    x = f32(rows[["px", "py", "vx", "vy"]].to_numpy())
    agent = rows["agent"].to_numpy()
    nd, ni, stk, lines = scratch(obst)
    args = obst.kernel_args()
    bad = []
    for r in range(len(rows)):
        rad, th, ms = params[agent[r]]
        k_lines = obstacle_orca_lines(
            x[r, 0], x[r, 1], x[r, 2], x[r, 3], rad, th, ms, *args, nd, ni, stk, lines
        )
        rng = th * ms + rad
        k_nbrs = obstacle_neighbors(
            x[r, 0], x[r, 1], rng * rng, obst.point, obst.next,
            obst.tree_vertex, obst.tree_left, obst.tree_right, nd, ni, stk,
        )
        txt = diag["obst_nbrs"].iat[r]
        ref_ids = [int(s) for s in txt.split(";")] if txt else []
        if (
            [int(i) for i in ni[:k_nbrs]] != ref_ids
            or k_nbrs != diag["n_obst_nbrs"].iat[r]
            or k_lines != diag["n_obst_lines"].iat[r]
        ):
            bad.append((int(rows["step"].iat[r]), int(agent[r]), ref_ids,
                        [int(i) for i in ni[:k_nbrs]], k_lines,
                        int(diag["n_obst_lines"].iat[r])))
    assert not bad, f"{len(bad)} rows differ, first: {bad[:5]}"
    # the scenario really exercises obstacles
    assert (diag["n_obst_lines"] > 0).sum() > 1000


# ---------------------------------------------------------------------------- random worlds
def _star_polygon(rng: np.random.Generator, centre, k, r_min, r_max):
    """A simple polygon, counter-clockwise, star-shaped around centre (often non-convex)."""
    ang = np.sort(rng.uniform(0.0, 2 * np.pi, k))
    # keep the angles distinct so the polygon is simple
    ang = ang + np.arange(k) * 1e-3
    rad = rng.uniform(r_min, r_max, k)
    return np.column_stack([centre[0] + rad * np.cos(ang), centre[1] + rad * np.sin(ang)])


def _convex_polygon(rng, centre, k, r):
    ang = np.sort(rng.uniform(0.0, 2 * np.pi, k)) + np.arange(k) * 1e-3
    return np.column_stack([centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang)])


def in_free_space(point, polygons) -> bool:
    """True when ``point`` is outside every solid polygon and inside every room.

    A polygon of 3 or more vertices is solid when counter-clockwise (positive signed area) and
    a room (agents live inside) when clockwise; 2-vertex segments enclose nothing.  Inside is
    decided by the even-odd ray rule, written here independently of the kernels."""
    x, y = float(point[0]), float(point[1])
    for poly in polygons:
        pts = np.asarray(poly, dtype=np.float64)
        if len(pts) < 3:
            continue
        xs, ys = pts[:, 0], pts[:, 1]
        area = 0.5 * float(np.sum(xs * np.roll(ys, -1) - np.roll(xs, -1) * ys))
        inside = False
        for k in range(len(pts)):
            x1, y1 = xs[k], ys[k]
            x2, y2 = xs[(k + 1) % len(pts)], ys[(k + 1) % len(pts)]
            if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
                inside = not inside
        if inside == (area > 0.0):  # inside a solid, or outside a room
            return False
    return True


def random_world(seed: int) -> Obstacles:
    rng = np.random.default_rng(seed)
    polys = []
    for _ in range(rng.integers(1, 5)):
        kind = rng.integers(0, 4)
        c = rng.uniform(-8, 8, 2)
        if kind == 0:
            polys.append(_convex_polygon(rng, c, int(rng.integers(3, 8)), rng.uniform(0.5, 3)))
        elif kind == 1:
            polys.append(_star_polygon(rng, c, int(rng.integers(4, 10)), 0.5, 3.5))
        elif kind == 2:
            polys.append(c + rng.uniform(-3, 3, (2, 2)))  # a segment
        else:
            # a clockwise "room" around everything
            polys.append(_star_polygon(rng, (0.0, 0.0), int(rng.integers(4, 9)), 11, 14)[::-1])
    return Obstacles(polys)


def _check_tree(obst: Obstacles):
    """Every edge is one node; children sit on their side of the node's line (RVO2's eps)."""
    m = obst.num_vertices
    assert sorted(obst.tree_vertex.tolist()) == list(range(m))
    kids = [c for c in np.concatenate([obst.tree_left, obst.tree_right]) if c >= 0]
    assert sorted(kids) == list(range(1, m))  # a tree rooted at 0
    for node in range(m):
        assert obst.tree_left[node] in (-1, node + 1) or obst.tree_left[node] > node
        assert obst.tree_right[node] == -1 or obst.tree_right[node] > node
    pt = [tuple(p) for p in obst.point]

    def subtree(node):
        out, todo = [], [node]
        while todo:
            n = todo.pop()
            if n >= 0:
                out.append(int(obst.tree_vertex[n]))
                todo += [int(obst.tree_left[n]), int(obst.tree_right[n])]
        return out

    for node in range(m):
        v1 = int(obst.tree_vertex[node])
        a, b = pt[v1], pt[int(obst.next[v1])]
        for side, sign in ((obst.tree_left[node], 1.0), (obst.tree_right[node], -1.0)):
            # An edge joins a side when both its ends are within RVO_EPSILON of it, else it is
            # cut on the line; later cut points are convex combinations of classified ends.
            # What is left is rounding of leftOf on coordinates <= 20 m (~4 u 900 = 4e-13).
            for v in subtree(int(side)):
                for w in (v, int(obst.next[v])):
                    assert sign * left_of(a, b, pt[w]) >= -RVO_EPSILON - 1e-11


@settings(max_examples=25)
@given(seed=st.integers(0, 2**31))
def test_tree_structure_and_splits_are_consistent(seed):
    obst = random_world(seed)
    _check_tree(obst)
    m = obst.num_vertices
    n_given = sum(len(p) for p in obst.polygons)
    assert m == n_given + int(obst.is_split.sum())
    assert not obst.is_split[:n_given].any() and obst.is_split[n_given:].all()
    np.testing.assert_array_equal(obst.prev[obst.next], np.arange(m))
    # walking a polygon through the split vertices visits its given vertices in order,
    # every split vertex lies on the edge it cut and keeps that edge's direction
    base = 0
    for poly in obst.polygons:
        k = len(poly)
        for i in range(k):
            j = obst.next[base + i]
            a, b = poly[i], poly[(i + 1) % k]
            seg = np.hypot(*(b - a))
            d_ab = (b - a) / seg
            while j >= n_given:
                p = obst.point[j]
                # A cut point c + t (d - c) between points of the edge is off the segment only
                # by the rounding of its coordinates (a few u 20 m ~ 1e-14 m), which leftOf
                # (= seg * distance from the line) and the position along the edge inherit.
                off = left_of(tuple(a), tuple(b), tuple(p))
                assert abs(off) <= 1e-12 * seg
                assert -1e-12 <= np.dot(p - a, b - a) / seg <= seg + 1e-12
                np.testing.assert_array_equal(obst.direction[j], obst.direction[base + i])
                j = obst.next[j]
            assert j == base + (i + 1) % k
            # unit vectors, normalised in different orders: a few u
            np.testing.assert_allclose(obst.direction[base + i], d_ab, rtol=0, atol=1e-15)
        base += k


@pytest.mark.parametrize("seed", [2, 13, 29])
def test_chunked_split_search_picks_the_same_edges(monkeypatch, seed):
    """The split search evaluates candidates in chunks; tiny chunks (many chunk boundaries)
    must give the same tree and splits as one chunk."""
    import orcaform.orca.obstacles as mod

    polys = random_world(seed).polygons + random_world(seed + 1000).polygons
    whole = Obstacles(polys)
    monkeypatch.setattr(mod, "_CHUNK", 3)
    chunked = Obstacles(polys)
    assert whole.is_split.any()
    for a in ("point", "direction", "next", "prev", "is_convex", "tree_vertex", "tree_left",
              "tree_right"):
        np.testing.assert_array_equal(getattr(chunked, a), getattr(whole, a))


@settings(max_examples=60)
@given(
    seed=st.integers(0, 2**31),
    n_agents=st.integers(1, 12),
    data=st.data(),
)
def test_kernel_matches_naive_on_random_worlds(seed, n_agents, data):
    obst = random_world(seed)
    rng = np.random.default_rng(seed + 1)
    for _ in range(n_agents):
        pos = rng.uniform(-15, 15, 2)
        vel = rng.uniform(-3, 3, 2) * data.draw(st.sampled_from([0.0, 0.1, 1.0]))
        radius = rng.uniform(0.1, 1.5)
        th = rng.uniform(0.5, 6)
        ms = rng.uniform(0.3, 4)
        range_sq = (th * ms + radius) ** 2
        ids, dists = kernel_neighbors(obst, pos, range_sq)
        assert ids == naive_obstacle_neighbors(pos, range_sq, obst)
        assert np.all(np.diff(dists) >= 0)
        # the tree finds exactly the brute-force set
        brute = brute_obstacle_neighbors(pos, range_sq, obst)
        assert sorted(ids) == sorted(v for _, v in brute)
        got = kernel_lines(obst, pos, vel, radius, th, ms)
        want = np.array(naive_obstacle_lines(pos, vel, radius, th, ms, obst)).reshape(-1, 4)
        assert got.shape == want.shape
        # The naive port uses RVO2's formulas in RVO2's order, like the kernel (measured:
        # bit-identical over 7200 agents); 1e-12 admits a regrouping (~10 u |q|, |q| <= 60).
        np.testing.assert_allclose(got, want, atol=1e-12, rtol=0)
        assert np.all(np.isfinite(got))
        # edge directions are normalised, legs are (rel leg -+ rel_perp r) / |rel|^2 with
        # leg^2 = |rel|^2 - r^2: a few u either way (measured 2.2e-16)
        np.testing.assert_allclose(np.hypot(got[:, 2], got[:, 3]), 1.0, rtol=0, atol=1e-14)


@settings(max_examples=40)
@given(seed=st.integers(0, 2**31))
def test_zero_velocity_is_allowed_when_not_colliding(seed):
    """Standing still never collides with a static obstacle, so it satisfies every obstacle
    line of an agent that stands in free space and does not touch an obstacle (up to
    rounding).

    Free space matters: an agent inside a solid polygon (counter-clockwise) or outside a
    clockwise room is *in* the obstacle even when it is far from every edge, and there RVO2's
    lines push it out, so ``v = 0`` may violate them (by 0.5 m/s for seed 1767259309: an agent
    at 13.3 m from the centre, outside a room of radius 11-14).  Those agents are skipped."""
    obst = random_world(seed)
    rng = np.random.default_rng(seed + 7)
    checked = 0
    for _ in range(20):
        pos = rng.uniform(-15, 15, 2)
        vel = rng.uniform(-3, 3, 2)
        radius = rng.uniform(0.1, 1.5)
        th = rng.uniform(0.5, 6)
        ms = rng.uniform(0.3, 4)
        gap = min(
            (math.sqrt(d) for d, _ in brute_obstacle_neighbors(pos, 1e12, obst)),
            default=math.inf,
        )
        if gap <= radius * 1.001 or not in_free_space(pos, obst.polygons):
            continue
        got = kernel_lines(obst, pos, vel, radius, th, ms)
        # violation of line (q, d) at v = 0 is det(d, q - 0) > 0.  In exact arithmetic it is
        # <= 0 (= 0 on a leg through the origin); the computed q and d carry a few u of |q|
        # and 1 each, so det is off by <= ~10 u |q| (measured 4.4e-16 with |q| up to 22).
        viol = got[:, 2] * got[:, 1] - got[:, 3] * got[:, 0]
        bound = 64 * 2.0**-53 * (1.0 + np.hypot(got[:, 0], got[:, 1]))
        assert np.all(viol <= bound), (pos, vel, radius, th, ms, got, viol)
        checked += 1
    assert checked > 0 or obst.num_vertices > 0


# ---------------------------------------------------------------------------- degenerate cases
SQUARE = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)]  # counter-clockwise, solid
U_SHAPE = [(4, -10), (14, -10), (14, -2), (11, -2), (11, -7), (7, -7), (7, -2), (4, -2)]


def _both(obst, pos, vel, radius=0.5, th=2.0, ms=1.5):
    got = kernel_lines(obst, pos, vel, radius, th, ms)
    want = np.array(naive_obstacle_lines(pos, vel, radius, th, ms, obst)).reshape(-1, 4)
    assert got.shape == want.shape
    # the same formulas in the same order; 1e-12 admits a regrouping (~10 u |q|, |q| <= 20)
    np.testing.assert_allclose(got, want, atol=1e-12, rtol=0)
    return got


def test_empty_obstacles_give_no_lines():
    obst = Obstacles.empty()
    assert obst.num_vertices == 0 and obst.polygons == []
    assert obst.point.shape == (0, 2) and obst.tree_vertex.shape == (0,)
    assert kernel_lines(obst, (0.0, 0.0), (1.0, 0.0), 0.5, 2.0, 1.0).shape == (0, 4)
    assert Obstacles([]).num_vertices == 0


@pytest.mark.parametrize(
    "pos", [(0.0, 0.0), (2.0, 2.0), (1.0, 0.0), (2.0, 1.3), (1.0, 1.0), (0.3, 1.9)]
)
@pytest.mark.parametrize("vel", [(0.0, 0.0), (1.0, 0.5), (-0.7, 0.0)])
def test_agent_at_vertex_on_edge_or_inside_convex(pos, vel):
    """On the boundary of, or inside, a convex solid polygon the agent is left of (or on)
    every edge, so RVO2 sees no edge at all: no obstacle lines."""
    obst = Obstacles([SQUARE])
    got = _both(obst, pos, vel)
    ids, _ = kernel_neighbors(obst, pos, 100.0)
    assert ids == [] and got.shape == (0, 4)


@pytest.mark.parametrize(
    "pos",
    [(-1e-12, 0.0), (0.0, -1e-12), (-1e-12, -1e-12), (1.0, -1e-12), (2.0 + 1e-12, 2.0),
     (2.0 + 1e-9, 1.0), (-0.5, 1.0), (1.0, 2.5)],
)
@pytest.mark.parametrize("vel", [(0.0, 0.0), (1.0, 0.5), (-0.7, 0.0), (0.0, 3.0)])
def test_agent_just_outside_vertex_or_edge(pos, vel):
    obst = Obstacles([SQUARE])
    got = _both(obst, pos, vel)
    ids, _ = kernel_neighbors(obst, pos, 100.0)
    assert len(ids) >= 1 and got.shape[0] >= 1
    assert np.all(np.isfinite(got))


@pytest.mark.parametrize(
    "pos", [(3.0, 0.0), (-2.5, 0.0), (0.0, -3.0), (0.0, 4.0), (2.0, -0.7), (-0.4, 2.0)]
)
@pytest.mark.parametrize("vel", [(0.0, 0.0), (-1.0, 0.3), (0.5, 1.0)])
def test_agent_on_the_line_through_an_edge(pos, vel):
    """leftOf = 0 for a tree node: the query goes left first and still visits the right."""
    obst = Obstacles([SQUARE, [(-3.0, -3.0), (5.0, -2.0)]])
    _both(obst, pos, vel, radius=0.4, th=2.0, ms=1.5)
    range_sq = (2.0 * 1.5 + 0.4) ** 2
    ids, _ = kernel_neighbors(obst, pos, range_sq)
    assert sorted(ids) == sorted(v for _, v in brute_obstacle_neighbors(pos, range_sq, obst))


@pytest.mark.parametrize(
    "pos", [(7.0, -10.0), (11.0, -10.0), (7.0, -10.5), (11.0, -10.0 - 1e-12), (9.0, -10.2),
            (7.0, -7.0), (11.0, -7.0 + 1e-9)]
)
@pytest.mark.parametrize("vel", [(0.0, 0.0), (0.0, 1.0), (1.0, 0.0)])
def test_agent_at_or_near_split_vertices(rvo2_reference_dir, pos, vel):
    obst = reference_obstacles(load_meta(rvo2_reference_dir, "random_mix"))
    got = _both(obst, pos, vel, radius=0.6, th=3.0, ms=2.0)
    assert np.all(np.isfinite(got))
    range_sq = (3.0 * 2.0 + 0.6) ** 2
    ids, _ = kernel_neighbors(obst, pos, range_sq)
    assert sorted(ids) == sorted(v for _, v in brute_obstacle_neighbors(pos, range_sq, obst))


def test_collision_with_segment_gives_line_through_origin():
    obst = Obstacles([SQUARE])
    got = _both(obst, (1.0, -0.2), (0.3, 0.4))  # 0.2 < radius below the bottom edge
    assert got.shape[0] >= 1
    np.testing.assert_array_equal(got[0], [0.0, 0.0, -1.0, 0.0])


def test_collision_with_vertex_gives_line_through_origin():
    obst = Obstacles([SQUARE])
    got = _both(obst, (-0.2, -0.2), (0.3, 0.4))
    assert got.shape[0] == 1
    q = got[0]
    assert q[0] == 0.0 and q[1] == 0.0
    # direction perpendicular to the vertex direction (1, 1)/sqrt 2, pointing left of it
    # (a normalisation of (0.2, 0.2): a rounding or two of components < 1)
    np.testing.assert_allclose(q[2:], [-math.sqrt(0.5), math.sqrt(0.5)], rtol=0, atol=1e-15)


def test_far_agent_sees_nothing():
    obst = Obstacles([SQUARE])
    assert kernel_lines(obst, (50.0, 50.0), (1.0, 1.0), 0.5, 2.0, 1.5).shape == (0, 4)


@pytest.mark.parametrize(
    "pos", [(9.0, -4.5), (9.0, -6.6), (7.2, -6.7), (10.8, -6.6), (9.0, -8.0), (6.5, -6.5)]
)
@pytest.mark.parametrize("vel", [(0.0, 0.0), (0.0, -1.0), (1.0, -1.0), (-1.0, -0.2)])
def test_inside_the_u_non_convex(pos, vel):
    obst = Obstacles([U_SHAPE])
    assert not obst.is_convex[[4, 5]].any() and obst.is_convex[[0, 1, 2, 3, 6, 7]].all()
    got = _both(obst, pos, vel, radius=0.5, th=3.0, ms=2.0)
    assert np.all(np.isfinite(got))


@pytest.mark.parametrize(
    "pos", [(0.0, 0.0), (0.5, 0.5), (-1.0, 0.0), (1.2, 0.1), (-1.2, 0.1), (3.0, 3.0)]
)
@pytest.mark.parametrize("vel", [(0.0, 0.0), (1.0, 1.0), (-1.0, 0.2)])
def test_segment_blocks_from_both_sides(pos, vel):
    seg = Obstacles([[(-1.0, 0.0), (1.0, 0.0)]])
    assert seg.num_vertices == 2 and seg.is_convex.all()
    np.testing.assert_array_equal(seg.direction, [[1.0, 0.0], [-1.0, 0.0]])
    _both(seg, pos, vel)
    # an agent above sees the edge 1 -> 0 (it is on that edge's right), below the edge 0 -> 1
    # past the far end of the seen edge, touching the end point: RVO2's "right vertex"
    # collision, which only a segment can produce
    for p in ((-1.2, 0.1), (1.2, -0.1)):
        got = _both(seg, p, (0.0, 0.0))
        assert got.shape == (1, 4) and got[0, 0] == got[0, 1] == 0.0
        rel = np.array([np.sign(p[0]), 0.0]) - p
        # the same unit vector, normalised perhaps in another order: a few u
        np.testing.assert_allclose(got[0, 2:], [-rel[1], rel[0]] / np.hypot(*rel), rtol=0,
                                   atol=1e-15)
    above, _ = kernel_neighbors(seg, (0.0, 0.5), 4.0)
    below, _ = kernel_neighbors(seg, (0.0, -0.5), 4.0)
    assert above == [1] and below == [0]


def test_room_agents_inside_see_the_walls():
    room = [(-5.0, -5.0), (-5.0, 5.0), (5.0, 5.0), (5.0, -5.0)]  # clockwise
    obst = Obstacles([room])
    ids, _ = kernel_neighbors(obst, (4.0, 0.0), 9.0)
    assert ids == [2]  # the right wall (5,5)->(5,-5) only
    got = _both(obst, (4.0, 0.0), (1.0, 0.0), radius=0.5, th=2.0, ms=1.5)
    assert got.shape[0] == 1
    # moving right at 1 is not allowed (the wall is 1 away, horizon 2, radius 0.5)
    q = got[0]
    assert q[2] * (q[1] - 0.0) - q[3] * (q[0] - 1.0) > 0
    ids_out, _ = kernel_neighbors(obst, (6.0, 0.0), 9.0)
    assert ids_out == []  # outside a room the walls are seen from behind


def test_shared_vertex_ties_keep_rvo2_order():
    """Two edges at exactly the same distance (their shared vertex is nearest): the order is
    the tree's visit order, as in RVO2, not the id order."""
    obst = Obstacles([SQUARE])
    ids, d = kernel_neighbors(obst, (-1.0, -1.0), 100.0)
    assert d[0] == d[1] == 2.0
    assert ids == naive_obstacle_neighbors((-1.0, -1.0), 100.0, obst)


# ---------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("polygons", "match"),
    [
        ([[(0, 0)]], r"polygons\[0\] must have at least 2 vertices"),
        ([SQUARE, [(0, 0, 1), (1, 1, 1)]], r"polygons\[1\] must have shape \(k, 2\)"),
        ([[0.0, 1.0, 2.0]], r"polygons\[0\] must have shape \(k, 2\)"),
        ([[(0, 0), (1, "a")]], r"polygons\[0\] must be an array-like"),
        ([[(0, 0), (1, 2), (3, 4)], [(0, 0), (1, 2), (3, 4)] + [(0, 1, 2)]],
         r"polygons\[1\]"),
        ([[(0, 0), (1, np.nan), (2, 0)]], r"polygons\[0\] must hold finite.*vertex 1"),
        ([[(0, 0), (np.inf, 1), (2, 0)]], r"polygons\[0\] must hold finite.*vertex 1"),
        ([[(0, 0), (0, 0)]], r"polygons\[0\] repeats a vertex: vertices 0 and 1"),
        ([SQUARE, [(0, 0), (1, 0), (1, 0), (0, 1)]],
         r"polygons\[1\] repeats a vertex: vertices 1 and 2"),
        ([[(0, 0), (1, 0), (1, 1), (0, 0)]],
         r"polygons\[0\] repeats a vertex: vertices 3 and 0"),
        ("square", "polygons must be a sequence"),
        (None, "polygons must be a sequence"),
        (5, "polygons must be a sequence"),
        (np.array(SQUARE), "wrap a single polygon in a list"),
    ],
)
def test_invalid_polygons_raise(polygons, match):
    with pytest.raises(InputError, match=match):
        Obstacles(polygons)


def test_input_error_is_value_error():
    with pytest.raises(ValueError):
        Obstacles([[(0, 0)]])


def test_from_vertex_table_validation():
    good = Obstacles([SQUARE]).vertex_table()
    Obstacles.from_vertex_table(good)
    bad = [dict(r) for r in good]
    bad[1]["next"] = 3
    with pytest.raises(InputError, match=r"records\[1\]\['next'\] = 3"):
        Obstacles.from_vertex_table(bad)
    bad = [dict(r) for r in good]
    bad[2]["id"] = 7
    with pytest.raises(InputError, match=r"records\[2\]\['id'\] must be 2"):
        Obstacles.from_vertex_table(bad)
    bad = [dict(r) for r in good]
    del bad[0]["point"]
    with pytest.raises(InputError, match=r"records\[0\] must have keys"):
        Obstacles.from_vertex_table(bad)
    bad = [dict(r) for r in good]
    bad[0]["prev"] = 9
    with pytest.raises(InputError, match=r"records\[0\] next=1, prev=9"):
        Obstacles.from_vertex_table(bad)


def test_arrays_are_read_only_and_typed():
    obst = Obstacles([SQUARE, U_SHAPE, [(20, 20), (21, 21)]])
    assert obst.point.dtype == np.float64 and obst.direction.dtype == np.float64
    for a in (obst.next, obst.prev, obst.tree_vertex, obst.tree_left, obst.tree_right):
        assert a.dtype == np.int64
    assert obst.is_convex.dtype == np.bool_
    with pytest.raises(ValueError):
        obst.point[0, 0] = 1.0
    assert len(obst) == obst.num_vertices == 14 + int(obst.is_split.sum())
    np.testing.assert_array_equal(obst.polygons[0], np.array(SQUARE))


# ---------------------------------------------------------------------------- documentation
def test_docstring_examples_run():
    import doctest

    import orcaform.orca.obstacles as mod

    result = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


def test_docs_example_runs():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "obstacles.md").read_text()
    code = text.split("```python\n", 1)[1].split("```", 1)[0]
    ns: dict = {}
    exec(compile(code, "docs/obstacles.md", "exec"), ns)
    assert ns["walls"].num_vertices == 16 and int(ns["walls"].is_split.sum()) == 6
    # (1 - 0.3) / 2 and (0.5 - 0.3) / 2 through the obstacle lines: a few roundings of
    # intermediates <= 20 m / 2 s
    np.testing.assert_allclose(ns["v"], [[0.0, -0.35], [0.1, 0.0]], rtol=0, atol=1e-14)
