"""A slow, obviously-correct plain-Python float64 AVO (AVO2 semantics) for the tests.

Written from the AVO paper (van den Berg, Snape, Guy, Manocha, ICRA 2011: the velocity relaxes
towards the new one, ``v(t) = v_new + (v - v_new) exp(-t / delta)``, so the changes that
collide with B at time t form a disc of centre C(t) and radius rho(t)) and from the "What an
implementation has to match" summary of ``tests/data/avo2/README.md``, not from the kernels:
brute-force neighbours, the boundary as a Python list with the newest sample first (AVO2's
deque), tuples for vectors, and the linear programs of ``tests/naive.py`` (AVO2's are RVO2's).

Python raises where C++ returns inf or NaN (``1/0``, ``sqrt(-1)``), so the few operations that
can meet them go through :func:`_div` and :func:`_sqrt`, which return the IEEE result.  A line
that contains NaN never constrains anything in AVO2 (every comparison with NaN is false); here
it is left out of the linear program, and the speed lines (NaN at speed 0) are remembered by
identity, so that "LP2 failed on the max-speed line" keeps its meaning.
"""

from __future__ import annotations

import math

from naive import add, det, dot, mul, naive_lp2, naive_lp3, naive_neighbors, sub

EPS = 1e-5
STEPS = 100


def _div(a, b):
    """IEEE a / b."""
    if b == 0.0:
        if a == 0.0 or a != a:
            return math.nan
        return math.copysign(math.inf, a) * math.copysign(1.0, b)
    return a / b


def _sqrt(x):
    return math.sqrt(x) if x >= 0.0 else math.nan


def _scale(v, s):
    """v * s, as C++ ``Vector2 * float``."""
    return (v[0] * s, v[1] * s)


def _normalize(v):
    """v * (1 / |v|), as AVO2 (NaN for the zero vector)."""
    return _scale(v, _div(1.0, _sqrt(dot(v, v))))


def _has_nan(*vs):
    return any(c != c for v in vs for c in v)


def _left_of(a, b, c):
    """det(a - c, b - a): AVO2's leftOf."""
    return det(sub(a, c), sub(b, a))


def tangent_point(q, s):
    """Where a tangent from the origin touches the circle of radius |s| about q."""
    q_sq = dot(q, q)
    ell = _sqrt(q_sq - s * s)
    k = _div(ell, q_sq)
    return _scale((ell * q[0] - s * q[1], s * q[0] + ell * q[1]), k)


def center(p, v, delta, t):
    """C(t) = (delta E v - p) / K - v, E = exp(-t/delta) - 1, K = t + delta E."""
    de = delta * (math.exp(-t / delta) - 1.0)
    return sub(_scale(sub(mul(de, v), p), 1.0 / (t + de)), v)


def rho(r, delta, t):
    return r / (t + delta * (math.exp(-t / delta) - 1.0))


def boundary_sample(p, v, r_signed, delta, t):
    e = math.exp(-t / delta) - 1.0
    h = 1.0 / (t + delta * e)
    g = _scale(_scale(sub(mul(-e, p), mul(delta * e + (e + 1.0) * t, v)), h), h)
    w = mul(delta + t / e, g)
    c = _scale(sub(mul(delta * e, v), p), h)
    return sub(add(sub(c, w), tangent_point(w, r_signed * h)), v)


def circle_circle(big_r, r, c):
    S = big_r * big_r
    s = r * r
    X = c[0] * c[0]
    Y = c[1] * c[1]
    root = _sqrt(-X * (X * X + Y * Y + 2.0 * X * (Y - s - S) + (s - S) * (s - S)
                       - 2.0 * Y * (s + S)))
    xn = X * X + X * Y - X * s + X * S
    yn = X * c[1] + c[1] * Y - c[1] * s + c[1] * S
    yd = 2.0 * (X + Y)
    xd = yd * c[0]
    first = (_div(xn - c[1] * root, xd), _div(yn + root, yd))
    second = (_div(xn + c[1] * root, xd), _div(yn - root, yd))
    return first, second


def _seg_dist_sq(a, b):
    """Squared distance from the origin to segment [a, b] (AVO2's distSqPointLineSegment)."""
    ab = sub(b, a)
    f = _div(dot(mul(-1.0, a), ab), dot(ab, ab))
    if f < 0.0:
        return dot(a, a)
    if f > 1.0:
        return dot(b, b)
    q = add(a, mul(f, ab))
    return dot(q, q)


def naive_avo_line(p_a, v_a, r_a, acc_a, delta, tau, p_b, v_b, r_b, acc_b, dt):
    """Agent A's AVO line for neighbour B as ((point), (direction)); None for no line."""
    p = sub(p_a, p_b)
    v = sub(v_a, v_b)
    r = r_a + r_b
    a = acc_a + acc_b
    lam = -1.0 if det(p, v) > 0.0 else 1.0
    bnd = []  # newest sample first
    if dot(p, p) <= r * r:
        c_dt, c_tau = center(p, v, delta, dt), center(p, v, delta, tau)
        r_dt, r_tau = rho(r, delta, dt), rho(r, delta, tau)
        m = sub(c_dt, c_tau)
        m_sq = dot(m, m)
        dr = lam * (r_dt - r_tau)
        if m_sq > dr * dr:
            ell = math.sqrt(m_sq - dr * dr)
            u = _scale((ell * m[0] - dr * m[1], dr * m[0] + ell * m[1]), 1.0 / m_sq)
            nrm = (-lam * u[1], lam * u[0])
            bnd = [add(c_tau, mul(r_tau, nrm)), add(c_dt, mul(r_dt, nrm))]
            cc, rc = c_tau, r_tau
        else:
            cc, rc = c_dt, r_dt
    else:
        q = r * r * dot(v, v) - det(p, v) ** 2
        convex = q >= 0.0 and math.sqrt(q) - dot(p, v) >= 0.0
        last = dt
        for i in range(STEPS + 1):
            t = dt + (i * (tau - dt)) / STEPS
            b = boundary_sample(p, v, lam * r, delta, t)
            if b[0] != b[0]:
                convex = True
                break
            bnd.insert(0, b)
            if convex and i >= 2 and lam * _left_of(bnd[0], bnd[1], bnd[2]) > EPS:
                del bnd[:2]
                break
            last = t
        cc, rc = center(p, v, delta, last), rho(r, delta, last)
        if not convex:
            d_sq = delta * delta * a * a
            hits = []
            for k in range(len(bnd) - 1):
                P = bnd[k]
                V = sub(bnd[k + 1], bnd[k])
                vv = dot(V, V)
                disc = d_sq * vv - det(P, V) ** 2
                if not disc > 0.0:
                    continue
                s1, s2 = dot(bnd[k], bnd[k]), dot(bnd[k + 1], bnd[k + 1])
                crosses = (s1 < d_sq < s2) or (s1 >= d_sq >= s2)
                if not crosses and s1 >= d_sq and s2 > d_sq:
                    foot = sub(P, mul(dot(P, V) / vv, V))
                    crosses = dot(foot, foot) < d_sq
                if crosses:
                    for t in (-(dot(P, V) + math.sqrt(disc)) / vv,
                              -(dot(P, V) - math.sqrt(disc)) / vv):
                        if 0.0 <= t < 1.0:
                            hits.append(add(P, mul(t, V)))
            reach = delta * a + rc
            in_disc = dot(cc, cc) < reach * reach and (
                dot(bnd[0], bnd[0]) < d_sq or lam * _left_of((0.0, 0.0), cc, bnd[0]) > 0.0)
            if not in_disc:
                if hits:
                    return mul(0.5, hits[0]), mul(lam, _normalize(sub(hits[-1], hits[0])))
                return None
            if not hits and dot(bnd[0], bnd[0]) <= d_sq:
                hits = [bnd[-1]]
            elif hits and dot(sub(bnd[0], hits[-1]), sub(bnd[0], hits[-1])) < EPS:
                hits = []
            if hits:
                last_hit = hits[-1]
                q = add(tangent_point(sub(cc, last_hit), -lam * rc), last_hit)
                if dot(q, q) > d_sq:
                    first, second = circle_circle(delta * a, rc, cc)
                    q = first if -lam * _left_of(last_hit, cc, first) > 0.0 else second
                    return mul(0.5, q), mul(lam, _normalize(sub(last_hit, q)))
                bnd = [q, last_hit]
            else:
                bnd = []
    if len(bnd) <= 1 or lam * _left_of(cc, bnd[0], (0.0, 0.0)) >= 0.0:
        w = _sqrt(dot(cc, cc))
        u = _scale(cc, _div(1.0, -w))
        return mul(0.5 * (rc - w), u), (u[1], -u[0])
    dists = [_seg_dist_sq(bnd[k], bnd[k + 1]) for k in range(len(bnd) - 1)]
    best, seg = math.inf, 0
    for k, d in enumerate(dists):
        if d < best:
            best, seg = d, k
    return mul(0.5, bnd[seg]), mul(lam, _normalize(sub(bnd[seg + 1], bnd[seg])))


def naive_avo_lines(i, positions, velocities, radius, max_speed, max_accel, accel_interval,
                    neighbor_dist, max_neighbors, time_horizon, time_step):
    """(lines, speed_lines_present) of agent i: the lines that constrain anything, in AVO2's
    order (the two speed lines first unless the agent is at rest)."""
    pos = [tuple(map(float, p)) for p in positions]
    vel = [tuple(map(float, v)) for v in velocities]
    lines = []
    sigma = math.sqrt(dot(vel[i], vel[i]))
    has_speed = sigma > 0.0
    if has_speed:
        d = _scale(vel[i], 1.0 / sigma)
        gap = max_speed[i] - sigma
        lines.append((mul(gap, d), (-d[1], d[0])))
        lines.append((mul(gap, (-d[0], -d[1])), (d[1], -d[0])))
    for j in naive_neighbors(pos, i, neighbor_dist[i], max_neighbors[i]):
        line = naive_avo_line(pos[i], vel[i], radius[i], max_accel[i], accel_interval[i],
                              time_horizon[i], pos[j], vel[j], radius[j], max_accel[j],
                              time_step)
        if line is not None and not _has_nan(*line):
            lines.append(line)
    return lines, has_speed


def naive_avo_velocities(positions, velocities, pref_velocities, *, time_step, radius,
                         max_speed, max_accel, accel_interval, neighbor_dist, max_neighbors,
                         time_horizon):
    """Same contract as :func:`orcaform.avo.compute_velocities`; every per-agent parameter
    must already be a length-n sequence.  Returns a list of (vx, vy)."""
    radius, max_speed, max_accel, accel_interval, neighbor_dist, time_horizon = (
        [float(x) for x in a] for a in (radius, max_speed, max_accel, accel_interval,
                                        neighbor_dist, time_horizon))
    max_neighbors = [int(k) for k in max_neighbors]
    time_step = float(time_step)
    out = []
    for i in range(len(positions)):
        lines, has_speed = naive_avo_lines(i, positions, velocities, radius, max_speed,
                                           max_accel, accel_interval, neighbor_dist,
                                           max_neighbors, time_horizon, time_step)
        v = (float(velocities[i][0]), float(velocities[i][1]))
        pref = (float(pref_velocities[i][0]), float(pref_velocities[i][1]))
        disc = max_accel[i] * accel_interval[i]
        fail, dv = naive_lp2(lines, disc, sub(pref, v), False)
        if has_speed and fail == 0:
            dv = naive_lp3(lines, 2, 2, disc, dv)
        out.append(add(dv, v))
    return out
