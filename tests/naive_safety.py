"""A slow, obviously-correct float64 reference of the safety layer (docs/safety.md).

Written from the documented rule, not from the kernels: neighbours by brute force over all
agents and edges, the closest points of two segments by enumerating the four endpoint
projections (in 2-D two disjoint segments are closest at an endpoint of one of them), and
the closest admissible point by enumerating every candidate vertex of the admissible set
(the target itself, its projections on each line and on the disc, line-line and line-circle
intersections) and keeping the best one that satisfies every constraint.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

# An enumerated candidate counts as admissible when it violates no constraint by more than
# this (relative to the scale of the velocities): the vertices are computed in float64 and lie
# on their lines up to a few ulps; far below the documented 1e-13 tightening of the lines.
FEAS_TOL = 1e-14
# The documented tightening of the linear constraints (docs/safety.md): h -> h - 1e-13 (...).
TIGHTEN = 1e-13
# The documented margin: agents are kept (1 + 1e-9) (r_i + r_j) apart (docs/safety.md).
GAP_MARGIN = 1e-9


def brake(V, a, dt):
    """(b, e): braking velocity and brake-future end (relative), docs/safety.md."""
    V = np.asarray(V, dtype=float)
    sp = float(np.hypot(*V))
    if not math.isfinite(a) or sp <= a * dt:
        return np.zeros(2), np.zeros(2)
    b = V * (1.0 - a * dt / sp)
    return b, b * (dt + float(np.hypot(*b)) / (2.0 * a))


def _point_segment(p, a, d):
    dd = float(d @ d)
    t = 0.0 if dd == 0.0 else min(1.0, max(0.0, float((p - a) @ d) / dd))
    return a + t * d


def _segments_cross(a, d, b, e):
    def orient(p, q, r):
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    a2, b2 = a + d, b + e
    o1, o2, o3, o4 = orient(a, a2, b), orient(a, a2, b2), orient(b, b2, a), orient(b, b2, a2)
    return (o1 * o2 < 0) and (o3 * o4 < 0)


def closest(a, d, b, e):
    """Closest points of segments [a, a+d] and [b, b+e] (None when they cross)."""
    if _segments_cross(a, d, b, e):
        return None
    cands = [(a, _point_segment(a, b, e)), (a + d, _point_segment(a + d, b, e)),
             (_point_segment(b, a, d), b), (_point_segment(b + e, a, d), b + e)]
    return min(cands, key=lambda c: float(np.hypot(*(c[1] - c[0]))))


def constraints(i, P, V, radius, accel, dt, edges):
    """Agent i's rows (n, beta): it requires (n . v)(dt + |v|/(2 a)) <= beta."""
    rows = [pair_row(i, j, P, V, radius, accel, dt) for j in range(P.shape[0]) if j != i]
    rows += [edge_row(i, P, V, radius, accel, dt, a, b) for a, b in edges]
    return [r for r in rows if r is not None]


# The documented tolerance of the exact swept checks (docs/safety.md, "Exact acceptance").
EXACT_TOL = 1e-12
# The documented number of dependency slots per agent: an agent whose conservative check fails
# against more neighbours than this is projected.
K_DEPS = 8


def pair_row(i, j, P, V, radius, accel, dt):
    """Agent i's conservative row (n, beta) against j, or None (no direction)."""
    _, e_i = brake(V[i], accel[i], dt)
    _, e_j = brake(V[j], accel[j], dt)
    lo, hi = (i, j) if i < j else (j, i)
    e_lo = e_i if lo == i else e_j
    e_hi = e_j if lo == i else e_i
    d = P[hi] - P[lo]
    c = closest(np.zeros(2), e_lo, d, e_hi)
    vec = None if c is None else c[1] - c[0]
    if vec is None or np.hypot(*vec) == 0.0:
        vec = d
    if np.hypot(*vec) == 0.0:
        return None
    n = vec / np.hypot(*vec)
    h_lo = max(0.0, float(n @ e_lo))
    h_hi = min(float(n @ d), float(n @ (d + e_hi)))
    spare = max(h_hi - h_lo - (radius[i] + radius[j]) * (1 + GAP_MARGIN), 0.0)
    if lo == i:
        return n, h_lo + 0.5 * spare
    return -n, max(0.0, float(-n @ e_i)) + 0.5 * spare


def edge_row(i, P, V, radius, accel, dt, a, b):
    """Agent i's conservative row against the edge [a, b], or None."""
    _, e_i = brake(V[i], accel[i], dt)
    u = a - P[i]
    c = closest(np.zeros(2), e_i, u, b - a)
    vec = None if c is None else c[1] - c[0]
    if vec is None or np.hypot(*vec) == 0.0:
        vec = _point_segment(np.zeros(2), u, b - a)
    if np.hypot(*vec) == 0.0:
        return None
    n = vec / np.hypot(*vec)
    h_a = max(0.0, float(n @ e_i))
    h_b = min(float(n @ u), float(n @ (b - P[i])))
    return n, h_a + max(h_b - h_a - radius[i] * (1 + GAP_MARGIN), 0.0)


def exact_pair(i, j, P, Q, radius, dt):
    """E_ij as documented: on the two proposals, lower id first; the swept distance is the
    distance from the origin to the relative segment [d, d + w dt], and a pair that starts
    apart must end the step (1 + GAP_MARGIN) (r_i + r_j) apart."""
    lo, hi = (i, j) if i < j else (j, i)
    d = P[hi] - P[lo]
    w = Q[hi] - Q[lo]
    R = radius[lo] + radius[hi]
    if float(d @ d) < R * R:
        return float(d @ w) >= 0.0
    near = _point_segment(np.zeros(2), d, w * dt)
    end = d + w * dt
    return (float(near @ near) >= (R * (1 - EXACT_TOL)) ** 2
            and float(end @ end) >= (R * (1 + GAP_MARGIN)) ** 2)


def accepted(P, V, Q, dt, radius, speed, accel, edges):
    """The documented acceptance: ``ok`` and dependencies per agent, then the largest set
    A = {i : ok_i and D_i within A} by iterating from "everybody" until nothing changes."""
    n = P.shape[0]
    ok = np.ones(n, dtype=bool)
    deps: list[list[int]] = [[] for _ in range(n)]
    for i in range(n):
        q = Q[i]
        first = not math.isfinite(accel[i])
        k = dt if first else dt + float(np.hypot(*q)) / (2.0 * accel[i])
        good = float(q @ q) <= speed[i] ** 2 * (1 + 1e-9)
        if not first:
            good = good and float((q - V[i]) @ (q - V[i])) <= (accel[i] * dt) ** 2 * (1 + 1e-9)
        for j in range(n):
            if j == i:
                continue
            row = pair_row(i, j, P, V, radius, accel, dt)
            if row is None or float(row[0] @ q) * k <= row[1]:
                continue
            if first and not math.isfinite(accel[j]) and exact_pair(i, j, P, Q, radius, dt):
                deps[i].append(j)
            else:
                good = False
        for a, b in edges:
            row = edge_row(i, P, V, radius, accel, dt, a, b)
            if row is None or float(row[0] @ q) * k <= row[1]:
                continue
            good = False  # obstacles: the conservative rule only
        ok[i] = good and len(deps[i]) <= K_DEPS
    acc = ok.copy()
    while True:
        new = np.array([acc[i] and all(acc[j] for j in deps[i]) for i in range(n)], dtype=bool)
        if np.array_equal(new, acc):
            return acc
        acc = new


def closest_in(target, center, radius, halfplanes, scale):
    """Closest point to ``target`` in the disc (center, radius) and the half-planes
    ``u . x <= h``, by enumeration; None when nothing admissible is found."""
    target = np.asarray(target, dtype=float)
    cands = [target]
    off = target - center
    r_off = float(np.hypot(*off))
    cands.append(center + (off / r_off * radius if r_off > 0 else np.zeros(2)))
    for u, h in halfplanes:
        cands.append(target - (float(u @ target) - h) * u)
        # line-circle intersections
        t0 = h - float(u @ center)
        disc = radius * radius - t0 * t0
        if disc >= 0:
            base = center + t0 * u
            perp = np.array([-u[1], u[0]])
            cands += [base + math.sqrt(disc) * perp, base - math.sqrt(disc) * perp]
    for (u1, h1), (u2, h2) in itertools.combinations(halfplanes, 2):
        m = np.array([u1, u2])
        if abs(np.linalg.det(m)) > 1e-12:
            cands.append(np.linalg.solve(m, np.array([h1, h2])))
    tol = FEAS_TOL * scale
    best = None
    for x in cands:
        if np.hypot(*(x - center)) > radius + tol:
            continue
        if any(float(u @ x) > h + tol for u, h in halfplanes):
            continue
        if best is None or np.hypot(*(x - target)) < np.hypot(*(best - target)):
            best = x
    return best


def admissible(cons, v, a, dt, tol=0.0):
    k = dt if not math.isfinite(a) else dt + float(np.hypot(*v)) / (2.0 * a)
    return all(float(n @ v) * k <= beta + tol for n, beta in cons)


def safe_velocities(P, V, Q, dt, radius, max_speed, max_accel=None, polygons=(),
                    return_accepted=False):
    """Reference final velocities (n, 2), and the (n,) bool "changed" (and the accepted set)."""
    P, V, Q = (np.asarray(x, dtype=float) for x in (P, V, Q))
    n = P.shape[0]
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (n,))
    speed = np.broadcast_to(np.asarray(max_speed, dtype=float), (n,))
    accel = np.full(n, np.inf) if max_accel is None else np.broadcast_to(
        np.asarray(max_accel, dtype=float), (n,))
    edges = []
    if len(polygons):
        # The edges of RVO2's obstacle table (processObstacles splits some edges in two): the
        # documented rule constrains each table edge.
        from orcaform.orca import Obstacles

        ob = Obstacles([np.asarray(p, dtype=float) for p in polygons])
        edges = [(ob.point[a], ob.point[ob.next[a]]) for a in range(ob.num_vertices)]
    out = Q.copy()
    changed = np.zeros(n, dtype=bool)
    keep = accepted(P, V, Q, dt, radius, speed, accel, edges)
    for i in range(n):
        if keep[i]:
            continue
        cons = constraints(i, P, V, radius, accel, dt, edges)
        a, s, q = accel[i], speed[i], Q[i]
        changed[i] = True
        if not math.isfinite(a):
            hp = [(u, h / dt - TIGHTEN * (h / dt + s)) for u, h in cons]
            x = closest_in(q, np.zeros(2), s, hp, s + 1.0)
            out[i] = np.zeros(2) if x is None or not admissible(cons, x, a, dt) else x
            continue
        b, _ = brake(V[i], a, dt)
        vlen, blen, lim = float(np.hypot(*V[i])), float(np.hypot(*b)), a * dt
        cap_max = min(s, vlen + lim)
        best = b
        if cap_max > blen:
            for j in range(4, 0, -1):
                cap = cap_max if j == 4 else blen + (cap_max - blen) * j / 4
                k = dt + cap / (2 * a)
                if cap < lim - vlen:
                    hp = [(u, h / k - TIGHTEN * (h / k + cap)) for u, h in cons]
                    x = closest_in(q, np.zeros(2), cap, hp, cap + lim + 1.0)
                else:
                    # in w = v - V: u . w <= h_w - TIGHTEN (|h_w| + scale)
                    scale = vlen + lim + cap
                    hp = []
                    if cap < vlen + lim:
                        u = V[i] / vlen
                        h_w = (cap * cap - vlen * vlen - lim * lim) / (2 * vlen)
                        hp.append((u, h_w - TIGHTEN * scale))
                    for u, h in cons:
                        h_w = h / k - float(u @ V[i])
                        hp.append((u, h_w - TIGHTEN * (abs(h_w) + scale)))
                    w = closest_in(q - V[i], np.zeros(2), lim, hp, scale + 1.0)
                    x = None if w is None else V[i] + w
                if x is None or not admissible(cons, x, a, dt):
                    continue
                if np.hypot(*(x - q)) < np.hypot(*(best - q)) or best is b:
                    best = x
        out[i] = best
    if return_accepted:
        return out, changed, keep
    return out, changed
