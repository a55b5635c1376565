"""Plain-Python float64 reference for the obstacle neighbour query and obstacle ORCA lines.

Written straight from RVO2's semantics (``KdTree::queryObstacleTreeRecursive``,
``Agent::insertObstacleNeighbor`` and the obstacle part of ``Agent::computeNewVelocity``),
with recursion, tuples and small vector helpers instead of a stack and scalars, so that it is
easy to check by eye.  Used by ``tests/test_orca_obstacles*.py`` and by ``tests/naive.py``.
"""

from __future__ import annotations

import math

RVO_EPSILON = 1e-5


# ------------------------------------------------------------------ vector helpers
def add(a, b):
    return (a[0] + b[0], a[1] + b[1])


def sub(a, b):
    return (a[0] - b[0], a[1] - b[1])


def neg(a):
    return (-a[0], -a[1])


def scale(k, a):
    return (k * a[0], k * a[1])


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1]


def abs_sq(a):
    return dot(a, a)


def det(a, b):
    return a[0] * b[1] - a[1] * b[0]


def left_of(a, b, c):
    """> 0 when c lies left of the directed line a -> b."""
    return det(sub(a, c), sub(b, a))


def normalize(a):
    inv = 1.0 / math.sqrt(abs_sq(a))
    return (a[0] * inv, a[1] * inv)


def div(a, k):
    inv = 1.0 / k
    return (a[0] * inv, a[1] * inv)


# ------------------------------------------------------------------ obstacle view
class _Table:
    def __init__(self, obstacles):
        self.point = [tuple(map(float, p)) for p in obstacles.point]
        self.direction = [tuple(map(float, d)) for d in obstacles.direction]
        self.next = [int(i) for i in obstacles.next]
        self.prev = [int(i) for i in obstacles.prev]
        self.is_convex = [bool(c) for c in obstacles.is_convex]
        self.tree_vertex = [int(i) for i in obstacles.tree_vertex]
        self.tree_left = [int(i) for i in obstacles.tree_left]
        self.tree_right = [int(i) for i in obstacles.tree_right]


def segment_dist_sq(pos, a, b):
    """Squared distance from pos to the segment a-b, as RVO2's insertObstacleNeighbor."""
    r = dot(sub(pos, a), sub(b, a)) / abs_sq(sub(b, a))
    if r < 0.0:
        return abs_sq(sub(pos, a))
    if r > 1.0:
        return abs_sq(sub(pos, b))
    return abs_sq(sub(pos, add(a, scale(r, sub(b, a)))))


def naive_obstacle_neighbors(pos, range_sq, obstacles):
    """Vertex ids of the obstacle neighbours, nearest first, ties in RVO2's tree order."""
    tab = _Table(obstacles)
    pos = (float(pos[0]), float(pos[1]))
    found = []  # (dist_sq, id) in visit order

    def query(node):
        if node < 0:
            return
        v1 = tab.tree_vertex[node]
        a = tab.point[v1]
        b = tab.point[tab.next[v1]]
        agent_left = left_of(a, b, pos)
        query(tab.tree_left[node] if agent_left >= 0.0 else tab.tree_right[node])
        if agent_left * agent_left / abs_sq(sub(b, a)) < range_sq:
            if agent_left < 0.0:
                d = segment_dist_sq(pos, a, b)
                if d < range_sq:
                    found.append((d, v1))
            query(tab.tree_right[node] if agent_left >= 0.0 else tab.tree_left[node])

    if tab.tree_vertex:
        query(0)
    found.sort(key=lambda e: e[0])  # stable: equal distances keep visit order
    return [v for _, v in found]


def brute_obstacle_neighbors(pos, range_sq, obstacles):
    """Same set without the tree: every edge within range, agent strictly on its right.

    Returns (dist_sq, id) pairs sorted by distance then id (tie order is not RVO2's)."""
    tab = _Table(obstacles)
    pos = (float(pos[0]), float(pos[1]))
    out = []
    for v1 in range(len(tab.point)):
        a = tab.point[v1]
        b = tab.point[tab.next[v1]]
        if left_of(a, b, pos) < 0.0:
            d = segment_dist_sq(pos, a, b)
            if d < range_sq:
                out.append((d, v1))
    return sorted(out)


def naive_obstacle_lines(pos, vel, radius, time_horizon_obst, max_speed, obstacles):
    """RVO2's obstacle ORCA lines of one agent, as a list of (px, py, dx, dy)."""
    tab = _Table(obstacles)
    position = (float(pos[0]), float(pos[1]))
    velocity = (float(vel[0]), float(vel[1]))
    radius = float(radius)
    rng = float(time_horizon_obst) * float(max_speed) + radius
    nbrs = naive_obstacle_neighbors(position, rng * rng, obstacles)
    inv_th = 1.0 / float(time_horizon_obst)
    radius_sq = radius * radius
    lines: list[tuple[tuple[float, float], tuple[float, float]]] = []  # (point, direction)

    for o1 in nbrs:
        o2 = tab.next[o1]
        rel1 = sub(tab.point[o1], position)
        rel2 = sub(tab.point[o2], position)

        covered = any(
            det(sub(scale(inv_th, rel1), q), d) - inv_th * radius >= -RVO_EPSILON
            and det(sub(scale(inv_th, rel2), q), d) - inv_th * radius >= -RVO_EPSILON
            for q, d in lines
        )
        if covered:
            continue

        dist_sq1 = abs_sq(rel1)
        dist_sq2 = abs_sq(rel2)
        obst_vec = sub(tab.point[o2], tab.point[o1])
        s = dot(neg(rel1), obst_vec) / abs_sq(obst_vec)
        dist_sq_line = abs_sq(sub(neg(rel1), scale(s, obst_vec)))

        if s < 0.0 and dist_sq1 <= radius_sq:
            if tab.is_convex[o1]:
                lines.append(((0.0, 0.0), normalize((-rel1[1], rel1[0]))))
            continue
        if s > 1.0 and dist_sq2 <= radius_sq:
            if tab.is_convex[o2] and det(rel2, tab.direction[o2]) >= 0.0:
                lines.append(((0.0, 0.0), normalize((-rel2[1], rel2[0]))))
            continue
        if 0.0 <= s <= 1.0 and dist_sq_line <= radius_sq:
            lines.append(((0.0, 0.0), neg(tab.direction[o1])))
            continue

        def left_leg(rel, dist_sq):
            leg = math.sqrt(dist_sq - radius_sq)
            return div((rel[0] * leg - rel[1] * radius, rel[0] * radius + rel[1] * leg), dist_sq)

        def right_leg(rel, dist_sq):
            leg = math.sqrt(dist_sq - radius_sq)
            return div((rel[0] * leg + rel[1] * radius, -rel[0] * radius + rel[1] * leg), dist_sq)

        if s < 0.0 and dist_sq_line <= radius_sq:
            if not tab.is_convex[o1]:
                continue
            o2 = o1
            left_dir = left_leg(rel1, dist_sq1)
            right_dir = right_leg(rel1, dist_sq1)
        elif s > 1.0 and dist_sq_line <= radius_sq:
            if not tab.is_convex[o2]:
                continue
            o1 = o2
            left_dir = left_leg(rel2, dist_sq2)
            right_dir = right_leg(rel2, dist_sq2)
        else:
            left_dir = (
                left_leg(rel1, dist_sq1) if tab.is_convex[o1] else neg(tab.direction[o1])
            )
            right_dir = right_leg(rel2, dist_sq2) if tab.is_convex[o2] else tab.direction[o1]

        left_nb = tab.prev[o1]
        left_foreign = right_foreign = False
        if tab.is_convex[o1] and det(left_dir, neg(tab.direction[left_nb])) >= 0.0:
            left_dir = neg(tab.direction[left_nb])
            left_foreign = True
        if tab.is_convex[o2] and det(right_dir, tab.direction[o2]) <= 0.0:
            right_dir = tab.direction[o2]
            right_foreign = True

        left_cut = scale(inv_th, sub(tab.point[o1], position))
        right_cut = scale(inv_th, sub(tab.point[o2], position))
        cut_vec = sub(right_cut, left_cut)
        same = o1 == o2
        t = 0.5 if same else dot(sub(velocity, left_cut), cut_vec) / abs_sq(cut_vec)
        t_left = dot(sub(velocity, left_cut), left_dir)
        t_right = dot(sub(velocity, right_cut), right_dir)

        if (t < 0.0 and t_left < 0.0) or (same and t_left < 0.0 and t_right < 0.0):
            w = normalize(sub(velocity, left_cut))
            lines.append((add(left_cut, scale(radius * inv_th, w)), (w[1], -w[0])))
            continue
        if t > 1.0 and t_right < 0.0:
            w = normalize(sub(velocity, right_cut))
            lines.append((add(right_cut, scale(radius * inv_th, w)), (w[1], -w[0])))
            continue

        inf = math.inf
        d_cut = (
            inf if (t < 0.0 or t > 1.0 or same)
            else abs_sq(sub(velocity, add(left_cut, scale(t, cut_vec))))
        )
        d_left = (
            inf if t_left < 0.0 else abs_sq(sub(velocity, add(left_cut, scale(t_left, left_dir))))
        )
        d_right = (
            inf if t_right < 0.0
            else abs_sq(sub(velocity, add(right_cut, scale(t_right, right_dir))))
        )

        def offset_line(origin, d):
            return (add(origin, scale(radius * inv_th, (-d[1], d[0]))), d)

        if d_cut <= d_left and d_cut <= d_right:
            lines.append(offset_line(left_cut, neg(tab.direction[o1])))
        elif d_left <= d_right:
            if not left_foreign:
                lines.append(offset_line(left_cut, left_dir))
        elif not right_foreign:
            lines.append(offset_line(right_cut, neg(right_dir)))

    return [(q[0], q[1], d[0], d[1]) for q, d in lines]
