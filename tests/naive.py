"""A slow, obviously-correct plain-Python float64 ORCA (RVO2 semantics) for the tests.

Brute-force neighbours (all pairs, sorted by squared distance then id), the agent ORCA lines,
and RVO2's three linear programs, written with tuples and small helpers straight from the
RVO2 description (README of the reference data, "What an implementation has to match").
Obstacle lines come from :mod:`naive_obstacles` (the obstacles helper's reference).
"""

from __future__ import annotations

import math

from naive_obstacles import naive_obstacle_lines

RVO_EPSILON = 1e-5


def sub(a, b):
    return (a[0] - b[0], a[1] - b[1])


def add(a, b):
    return (a[0] + b[0], a[1] + b[1])


def mul(k, a):
    return (k * a[0], k * a[1])


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1]


def det(a, b):
    return a[0] * b[1] - a[1] * b[0]


def norm(a):
    return math.sqrt(dot(a, a))


def normalize(a):
    return mul(1.0 / norm(a), a)


# ------------------------------------------------------------------ neighbours
def naive_neighbors(positions, i, neighbor_dist, max_neighbors):
    """Ids of agent i's neighbours: the ``max_neighbors`` nearest others with squared distance
    strictly below ``neighbor_dist**2``, nearest first, ties by id."""
    me = tuple(positions[i])
    cand = []
    for j, p in enumerate(positions):
        if j == i:
            continue
        d = sub(me, tuple(p))
        dsq = dot(d, d)
        if dsq < neighbor_dist * neighbor_dist:
            cand.append((dsq, j))
    cand.sort()
    return [j for _, j in cand[: int(max_neighbors)]]


# ------------------------------------------------------------------ agent lines
def naive_agent_line(p_a, v_a, r_a, p_b, v_b, r_b, time_horizon, time_step):
    """ORCA line (point, direction) of A induced by B, or None when A and B coincide and move
    identically (RVO2's line is NaN there and ignored by every comparison)."""
    rel_p = sub(p_b, p_a)
    rel_v = sub(v_a, v_b)
    dist_sq = dot(rel_p, rel_p)
    r = r_a + r_b
    if dist_sq > r * r:
        w = sub(rel_v, mul(1.0 / time_horizon, rel_p))
        w_dot_p = dot(w, rel_p)
        if w_dot_p < 0.0 and w_dot_p * w_dot_p > r * r * dot(w, w):
            # Closest boundary point is on the cut-off circle.
            unit_w = normalize(w)
            direction = (unit_w[1], -unit_w[0])
            u = mul(r / time_horizon - norm(w), unit_w)
        else:
            leg = math.sqrt(dist_sq - r * r)
            if det(rel_p, w) > 0.0:
                direction = mul(1.0 / dist_sq, (rel_p[0] * leg - rel_p[1] * r,
                                                rel_p[0] * r + rel_p[1] * leg))
            else:
                direction = mul(-1.0 / dist_sq, (rel_p[0] * leg + rel_p[1] * r,
                                                 -rel_p[0] * r + rel_p[1] * leg))
            u = sub(mul(dot(rel_v, direction), direction), rel_v)
    else:
        # Overlap: the cut-off circle of one time step.
        w = sub(rel_v, mul(1.0 / time_step, rel_p))
        if norm(w) == 0.0:
            return None
        unit_w = normalize(w)
        direction = (unit_w[1], -unit_w[0])
        u = mul(r / time_step - norm(w), unit_w)
    return (add(v_a, mul(0.5, u)), direction)


# ------------------------------------------------------------------ linear programs
def violated_by(line, v):
    """Signed violation of the half-plane: > 0 when v lies to the right of the line."""
    point, direction = line
    return det(direction, sub(point, v))


def naive_lp1(lines, k, radius, opt, direction_opt):
    point, d = lines[k]
    b = dot(point, d)
    disc = b * b + radius * radius - dot(point, point)
    if disc < 0.0:
        return None
    t_left = -b - math.sqrt(disc)
    t_right = -b + math.sqrt(disc)
    for i in range(k):
        q, e = lines[i]
        denom = det(d, e)
        numer = det(e, sub(point, q))
        if abs(denom) <= RVO_EPSILON:
            if numer < 0.0:
                return None
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return None
    if direction_opt:
        t = t_right if dot(opt, d) > 0.0 else t_left
    else:
        t = min(max(dot(d, sub(opt, point)), t_left), t_right)
    return add(point, mul(t, d))


def naive_lp2(lines, radius, opt, direction_opt):
    """Returns (index of the failing line or len(lines), result)."""
    if direction_opt:
        result = mul(radius, opt)
    elif dot(opt, opt) > radius * radius:
        result = mul(radius, normalize(opt))
    else:
        result = opt
    for i in range(len(lines)):
        if violated_by(lines[i], result) > 0.0:
            new = naive_lp1(lines, i, radius, opt, direction_opt)
            if new is None:
                return i, result
            result = new
    return len(lines), result


def naive_lp3(lines, n_obst, begin, radius, result):
    distance = 0.0
    for i in range(begin, len(lines)):
        if violated_by(lines[i], result) > distance:
            p_i, d_i = lines[i]
            projected = list(lines[:n_obst])
            for j in range(n_obst, i):
                p_j, d_j = lines[j]
                determinant = det(d_i, d_j)
                if abs(determinant) <= RVO_EPSILON:
                    if dot(d_i, d_j) > 0.0:
                        continue
                    point = mul(0.5, add(p_i, p_j))
                else:
                    point = add(p_i, mul(det(d_j, sub(p_i, p_j)) / determinant, d_i))
                projected.append((point, normalize(sub(d_j, d_i))))
            fail, new = naive_lp2(projected, radius, (-d_i[1], d_i[0]), True)
            if fail == len(projected):
                result = new
            distance = violated_by(lines[i], result)
    return result


# ------------------------------------------------------------------ one agent, all agents
def naive_orca_lines(i, positions, velocities, radius, max_speed, neighbor_dist, max_neighbors,
                     time_horizon, time_horizon_obst, time_step, obstacles=None):
    """(lines, n_obstacle_lines) of agent i; lines are (point, direction) tuples."""
    pos = [tuple(map(float, p)) for p in positions]
    vel = [tuple(map(float, v)) for v in velocities]
    lines = []
    if obstacles is not None and obstacles.num_vertices > 0:
        for px, py, dx, dy in naive_obstacle_lines(
            pos[i], vel[i], radius[i], time_horizon_obst[i], max_speed[i], obstacles
        ):
            lines.append(((px, py), (dx, dy)))
    n_obst = len(lines)
    for j in naive_neighbors(pos, i, neighbor_dist[i], max_neighbors[i]):
        line = naive_agent_line(pos[i], vel[i], radius[i], pos[j], vel[j], radius[j],
                                time_horizon[i], time_step)
        if line is not None:
            lines.append(line)
    return lines, n_obst


def naive_compute_velocities(positions, velocities, pref_velocities, *, time_step, radius,
                             max_speed, neighbor_dist, max_neighbors, time_horizon,
                             time_horizon_obst, obstacles=None):
    """Same contract as :func:`orcaform.orca.compute_velocities`; every per-agent parameter
    must already be a length-n sequence.  Returns a list of (vx, vy)."""
    out = []
    for i in range(len(positions)):
        lines, n_obst = naive_orca_lines(i, positions, velocities, radius, max_speed,
                                         neighbor_dist, max_neighbors, time_horizon,
                                         time_horizon_obst, time_step, obstacles)
        pref = (float(pref_velocities[i][0]), float(pref_velocities[i][1]))
        fail, result = naive_lp2(lines, max_speed[i], pref, False)
        if fail < len(lines):
            result = naive_lp3(lines, n_obst, fail, max_speed[i], result)
        out.append(result)
    return out
