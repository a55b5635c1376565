"""Obstacle neighbours and obstacle ORCA lines of one agent (numba kernel, serial).

This is the obstacle half of RVO2's per-agent work: ``KdTree::computeObstacleNeighbors``
(edges within ``time_horizon_obst * max_speed + radius`` seen from their right-hand side,
nearest first) followed by the obstacle part of ``Agent::computeNewVelocity``.  The arrays
come from :class:`orcaform.orca.obstacles.Obstacles` (``Obstacles.kernel_args()``).  The
agent's own radius and velocity are used, with no halving: obstacles do not move.

A line ``(point_x, point_y, dir_x, dir_y)`` allows the velocities to the left of its
direction; the obstacle lines are written first in ``lines`` so the agent lines can follow.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from orcaform.config import KERNEL_FLAGS, RVO_EPSILON

__all__ = ["obstacle_edges_near", "obstacle_neighbors", "obstacle_orca_lines"]

_EPS = RVO_EPSILON


@njit(**KERNEL_FLAGS)
def obstacle_neighbors(px, py, range_sq, point, next_, tree_vertex, tree_left, tree_right,
                       nbr_dist, nbr_id, stack):
    """Obstacle edges near one agent, nearest first, in RVO2's order.

    (:func:`obstacle_edges_near` is the same search without RVO2's one-sidedness.)

    Parameters
    ----------
    px, py : float
        Agent position.
    range_sq : float
        Squared search range; an edge counts when its squared distance to the agent is
        strictly below it and the agent is strictly to the right of the edge.
    point : ndarray (m, 2) float64
    next_ : ndarray (m,) int64
    tree_vertex, tree_left, tree_right : ndarray (m,) int64
        The obstacle k-d tree (root node 0, -1 = no child).
    nbr_dist : ndarray (m,) float64
        Scratch/output: squared distances of the found edges, ascending.
    nbr_id : ndarray (m,) int64
        Scratch/output: vertex ids of the found edges (edge ``id -> next_[id]``).
    stack : ndarray (m + 1,) int64
        Scratch.

    Returns
    -------
    int
        Number of edges found, ``k``; ``nbr_id[:k]`` and ``nbr_dist[:k]`` are valid.

    Notes
    -----
    The traversal is RVO2's ``queryObstacleTreeRecursive`` with an explicit stack: the side
    of the node's line holding the agent first, then the node's own edge, then (if the line is
    within range) the other side.  Insertion is stable, so equal distances keep visit order.
    """
    return _obstacle_query(px, py, range_sq, point, next_, tree_vertex, tree_left, tree_right,
                           nbr_dist, nbr_id, stack, False)


@njit(**KERNEL_FLAGS)
def obstacle_edges_near(px, py, range_sq, point, next_, tree_vertex, tree_left, tree_right,
                        nbr_dist, nbr_id, stack):
    """Every obstacle edge within ``sqrt(range_sq)`` of a point, from either side.

    :func:`obstacle_neighbors` without RVO2's rule that an edge is seen only from its
    right-hand side: the safety layer (:mod:`orcaform.safety`) keeps agents off every edge,
    including an edge met exactly along its own line.  Same arguments, same order (tree
    traversal, then stable by distance) and the same outputs.
    """
    return _obstacle_query(px, py, range_sq, point, next_, tree_vertex, tree_left, tree_right,
                           nbr_dist, nbr_id, stack, True)


@njit(**KERNEL_FLAGS)
def _obstacle_query(px, py, range_sq, point, next_, tree_vertex, tree_left, tree_right,
                    nbr_dist, nbr_id, stack, any_side):
    """The traversal behind :func:`obstacle_neighbors` (``any_side`` False) and
    :func:`obstacle_edges_near` (True)."""
    m = tree_vertex.shape[0]
    if m == 0:
        return 0
    count = 0
    # Entry n >= 0: enter node n.  Entry -(n + 1): node n's near side is done; test its edge
    # and descend into its far side.  The stack holds at most one "done" entry per ancestor
    # plus one "enter" entry, so depth + 1 <= m + 1 slots suffice.
    top = 0
    stack[0] = 0
    top = 1
    while top > 0:
        top -= 1
        entry = stack[top]
        if entry >= 0:
            node = entry
            done = False
        else:
            node = -entry - 1
            done = True
        v1 = tree_vertex[node]
        v2 = next_[v1]
        ax = point[v1, 0]
        ay = point[v1, 1]
        bx = point[v2, 0]
        by = point[v2, 1]
        agent_left_of_line = (ax - px) * (by - ay) - (ay - py) * (bx - ax)
        if not done:
            stack[top] = -node - 1
            top += 1
            child = tree_left[node] if agent_left_of_line >= 0.0 else tree_right[node]
            if child >= 0:
                stack[top] = child
                top += 1
            continue
        ex = bx - ax
        ey = by - ay
        dist_sq_line = agent_left_of_line * agent_left_of_line / (ex * ex + ey * ey)
        if dist_sq_line < range_sq:
            if any_side or agent_left_of_line < 0.0:
                # Agent on the right side of the edge: it can see it (RVO2).
                r = ((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey)
                if r < 0.0:
                    dx = px - ax
                    dy = py - ay
                elif r > 1.0:
                    dx = px - bx
                    dy = py - by
                else:
                    dx = px - (ax + r * ex)
                    dy = py - (ay + r * ey)
                dist_sq = dx * dx + dy * dy
                if dist_sq < range_sq:
                    i = count
                    while i != 0 and dist_sq < nbr_dist[i - 1]:
                        nbr_dist[i] = nbr_dist[i - 1]
                        nbr_id[i] = nbr_id[i - 1]
                        i -= 1
                    nbr_dist[i] = dist_sq
                    nbr_id[i] = v1
                    count += 1
            child = tree_right[node] if agent_left_of_line >= 0.0 else tree_left[node]
            if child >= 0:
                stack[top] = child
                top += 1
    return count


@njit(**KERNEL_FLAGS)
def _push_line(lines, k, qx, qy, dx, dy):
    lines[k, 0] = qx
    lines[k, 1] = qy
    lines[k, 2] = dx
    lines[k, 3] = dy
    return k + 1


@njit(**KERNEL_FLAGS)
def obstacle_orca_lines(px, py, vx, vy, radius, time_horizon_obst, max_speed,
                        point, direction, next_, prev, is_convex,
                        tree_vertex, tree_left, tree_right,
                        nbr_dist, nbr_id, stack, lines):
    """ORCA half-planes of one agent against the static obstacles, exactly as RVO2.

    Parameters
    ----------
    px, py, vx, vy : float
        Agent position (length) and current velocity (length / time).
    radius, time_horizon_obst, max_speed : float
        Agent radius (length), obstacle time horizon (time, > 0), maximum speed.
    point, direction : ndarray (m, 2) float64
    next_, prev : ndarray (m,) int64
    is_convex : ndarray (m,) bool
    tree_vertex, tree_left, tree_right : ndarray (m,) int64
        ``Obstacles.kernel_args()``.
    nbr_dist : ndarray (m,) float64
    nbr_id : ndarray (m,) int64
    stack : ndarray (m + 1,) int64
        Scratch buffers, preallocated by the caller.  On return ``nbr_id[:k]`` holds the
        obstacle neighbours found (nearest first), ``k`` being their number.
    lines : ndarray (>= m, 4) float64
        Output: ``lines[j] = (point_x, point_y, dir_x, dir_y)`` for ``j <`` the returned count.
        Velocities left of the direction are allowed.

    Returns
    -------
    int
        The number of obstacle lines written (at most the number of neighbours, <= m).
    """
    m = tree_vertex.shape[0]
    if m == 0:
        return 0
    rng = time_horizon_obst * max_speed + radius
    n_nbrs = obstacle_neighbors(px, py, rng * rng, point, next_, tree_vertex, tree_left,
                                tree_right, nbr_dist, nbr_id, stack)
    inv_th = 1.0 / time_horizon_obst
    radius_sq = radius * radius
    n_lines = 0
    for nb in range(n_nbrs):
        o1 = nbr_id[nb]
        o2 = next_[o1]
        rel1x = point[o1, 0] - px
        rel1y = point[o1, 1] - py
        rel2x = point[o2, 0] - px
        rel2y = point[o2, 1] - py

        # Skip an edge whose velocity obstacle the earlier obstacle lines already exclude:
        # both cut-off centres lie at least a radius beyond one of those lines.
        covered = False
        for j in range(n_lines):
            lqx = lines[j, 0]
            lqy = lines[j, 1]
            ldx = lines[j, 2]
            ldy = lines[j, 3]
            d1 = (inv_th * rel1x - lqx) * ldy - (inv_th * rel1y - lqy) * ldx
            d2 = (inv_th * rel2x - lqx) * ldy - (inv_th * rel2y - lqy) * ldx
            if d1 - inv_th * radius >= -_EPS and d2 - inv_th * radius >= -_EPS:
                covered = True
                break
        if covered:
            continue

        dist_sq1 = rel1x * rel1x + rel1y * rel1y
        dist_sq2 = rel2x * rel2x + rel2y * rel2y
        ovx = point[o2, 0] - point[o1, 0]
        ovy = point[o2, 1] - point[o1, 1]
        s = (-rel1x * ovx + -rel1y * ovy) / (ovx * ovx + ovy * ovy)
        wx = -rel1x - s * ovx
        wy = -rel1y - s * ovy
        dist_sq_line = wx * wx + wy * wy

        if s < 0.0 and dist_sq1 <= radius_sq:
            # Collision with the left vertex; a non-convex one is handled by its edges.
            if is_convex[o1]:
                inv = 1.0 / math.sqrt(rel1y * rel1y + rel1x * rel1x)
                n_lines = _push_line(lines, n_lines, 0.0, 0.0, -rel1y * inv, rel1x * inv)
            continue
        if s > 1.0 and dist_sq2 <= radius_sq:
            # Collision with the right vertex; left to the next edge unless it faces us.
            if is_convex[o2] and rel2x * direction[o2, 1] - rel2y * direction[o2, 0] >= 0.0:
                inv = 1.0 / math.sqrt(rel2y * rel2y + rel2x * rel2x)
                n_lines = _push_line(lines, n_lines, 0.0, 0.0, -rel2y * inv, rel2x * inv)
            continue
        if s >= 0.0 and s <= 1.0 and dist_sq_line <= radius_sq:
            # Collision with the segment itself.
            n_lines = _push_line(lines, n_lines, 0.0, 0.0, -direction[o1, 0], -direction[o1, 1])
            continue

        # No collision: the legs.  Seen obliquely, both legs come from one vertex; at a
        # non-convex vertex the leg continues the cut-off line.
        if s < 0.0 and dist_sq_line <= radius_sq:
            # Oblique view, the left vertex defines the velocity obstacle.
            if not is_convex[o1]:
                continue
            o2 = o1
            leg1 = math.sqrt(dist_sq1 - radius_sq)
            inv = 1.0 / dist_sq1
            llx = (rel1x * leg1 - rel1y * radius) * inv
            lly = (rel1x * radius + rel1y * leg1) * inv
            rlx = (rel1x * leg1 + rel1y * radius) * inv
            rly = (-rel1x * radius + rel1y * leg1) * inv
        elif s > 1.0 and dist_sq_line <= radius_sq:
            # Oblique view, the right vertex defines the velocity obstacle.
            if not is_convex[o2]:
                continue
            o1 = o2
            leg2 = math.sqrt(dist_sq2 - radius_sq)
            inv = 1.0 / dist_sq2
            llx = (rel2x * leg2 - rel2y * radius) * inv
            lly = (rel2x * radius + rel2y * leg2) * inv
            rlx = (rel2x * leg2 + rel2y * radius) * inv
            rly = (-rel2x * radius + rel2y * leg2) * inv
        else:
            # The usual case.
            if is_convex[o1]:
                leg1 = math.sqrt(dist_sq1 - radius_sq)
                inv = 1.0 / dist_sq1
                llx = (rel1x * leg1 - rel1y * radius) * inv
                lly = (rel1x * radius + rel1y * leg1) * inv
            else:
                llx = -direction[o1, 0]
                lly = -direction[o1, 1]
            if is_convex[o2]:
                leg2 = math.sqrt(dist_sq2 - radius_sq)
                inv = 1.0 / dist_sq2
                rlx = (rel2x * leg2 + rel2y * radius) * inv
                rly = (-rel2x * radius + rel2y * leg2) * inv
            else:
                rlx = direction[o1, 0]
                rly = direction[o1, 1]

        # At a convex vertex a leg pointing into the neighbouring edge is replaced by that
        # edge's cut-off line; if the velocity projects onto such a "foreign" leg, the
        # neighbouring edge supplies the constraint and this one adds none.
        left_nb = prev[o1]
        left_foreign = False
        right_foreign = False
        if is_convex[o1] and llx * -direction[left_nb, 1] - lly * -direction[left_nb, 0] >= 0.0:
            llx = -direction[left_nb, 0]
            lly = -direction[left_nb, 1]
            left_foreign = True
        if is_convex[o2] and rlx * direction[o2, 1] - rly * direction[o2, 0] <= 0.0:
            rlx = direction[o2, 0]
            rly = direction[o2, 1]
            right_foreign = True

        # Cut-off centres.
        lcx = inv_th * (point[o1, 0] - px)
        lcy = inv_th * (point[o1, 1] - py)
        rcx = inv_th * (point[o2, 0] - px)
        rcy = inv_th * (point[o2, 1] - py)
        cvx = rcx - lcx
        cvy = rcy - lcy
        same = o1 == o2

        if same:
            t = 0.5
        else:
            t = ((vx - lcx) * cvx + (vy - lcy) * cvy) / (cvx * cvx + cvy * cvy)
        t_left = (vx - lcx) * llx + (vy - lcy) * lly
        t_right = (vx - rcx) * rlx + (vy - rcy) * rly

        if (t < 0.0 and t_left < 0.0) or (same and t_left < 0.0 and t_right < 0.0):
            # Project on the left cut-off circle.
            wx = vx - lcx
            wy = vy - lcy
            inv = 1.0 / math.sqrt(wx * wx + wy * wy)
            ux = wx * inv
            uy = wy * inv
            n_lines = _push_line(lines, n_lines, lcx + radius * inv_th * ux,
                                 lcy + radius * inv_th * uy, uy, -ux)
            continue
        if t > 1.0 and t_right < 0.0:
            # Project on the right cut-off circle.
            wx = vx - rcx
            wy = vy - rcy
            inv = 1.0 / math.sqrt(wx * wx + wy * wy)
            ux = wx * inv
            uy = wy * inv
            n_lines = _push_line(lines, n_lines, rcx + radius * inv_th * ux,
                                 rcy + radius * inv_th * uy, uy, -ux)
            continue

        # Project on the left leg, the right leg or the cut-off line, whichever is closest.
        if t < 0.0 or t > 1.0 or same:
            dist_sq_cutoff = np.inf
        else:
            wx = vx - (lcx + t * cvx)
            wy = vy - (lcy + t * cvy)
            dist_sq_cutoff = wx * wx + wy * wy
        if t_left < 0.0:
            dist_sq_left = np.inf
        else:
            wx = vx - (lcx + t_left * llx)
            wy = vy - (lcy + t_left * lly)
            dist_sq_left = wx * wx + wy * wy
        if t_right < 0.0:
            dist_sq_right = np.inf
        else:
            wx = vx - (rcx + t_right * rlx)
            wy = vy - (rcy + t_right * rly)
            dist_sq_right = wx * wx + wy * wy

        if dist_sq_cutoff <= dist_sq_left and dist_sq_cutoff <= dist_sq_right:
            # Cut-off line.
            dx = -direction[o1, 0]
            dy = -direction[o1, 1]
            n_lines = _push_line(lines, n_lines, lcx + radius * inv_th * -dy,
                                 lcy + radius * inv_th * dx, dx, dy)
            continue
        if dist_sq_left <= dist_sq_right:
            # Left leg.
            if left_foreign:
                continue
            n_lines = _push_line(lines, n_lines, lcx + radius * inv_th * -lly,
                                 lcy + radius * inv_th * llx, llx, lly)
            continue
        # Right leg.
        if right_foreign:
            continue
        dx = -rlx
        dy = -rly
        n_lines = _push_line(lines, n_lines, rcx + radius * inv_th * -dy,
                             rcy + radius * inv_th * dx, dx, dy)
    return n_lines
