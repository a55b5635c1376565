"""A slow, obviously-correct float64 3-D ORCA step (RVO2-3D semantics), for tests only.

Written from tests/data/rvo2-3d/README.md ("What an implementation has to match"), not from
the numba kernels: plain Python floats, small vector helpers, a brute-force neighbour search
sorted by (squared distance, id), and the four linear programs as the README states them.
The README's operation-order notes are followed (dot products x + y then + z, a vector
divided by a length as a multiplication by the reciprocal), so this agrees with the double
build (and with orcaform.orca3d) to the last bit on the reference data.
"""

from __future__ import annotations

import math

EPS = 1e-5


def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def length(a):
    return math.sqrt(dot(a, a))


def normalize(a):
    return scale(1.0 / length(a), a)


def violates(plane, x):
    point, normal = plane
    return dot(normal, sub(point, x)) > 0.0


def neighbours(i, pos, neighbor_dist, max_neighbors):
    """Ids of agent i's neighbours, nearest first (ties by id)."""
    if max_neighbors[i] <= 0:
        return []
    cands = []
    for j in range(len(pos)):
        if j != i:
            d = sub(pos[i], pos[j])
            d_sq = dot(d, d)
            if d_sq < neighbor_dist[i] * neighbor_dist[i]:
                cands.append((d_sq, j))
    cands.sort()
    return [j for _, j in cands[:max_neighbors[i]]]


def orca_plane(pa, va, ra, pb, vb, rb, tau, dt, share=0.5):
    p = sub(pb, pa)
    v = sub(va, vb)
    r = ra + rb
    d_sq = dot(p, p)
    inv_tau = 1.0 / tau
    if d_sq > r * r:
        w = sub(v, scale(inv_tau, p))
        w_sq = dot(w, w)
        wp = dot(w, p)
        if wp < 0.0 and wp * wp > r * r * w_sq:
            w_len = math.sqrt(w_sq)
            n = scale(1.0 / w_len, w)
            u = scale(r * inv_tau - w_len, n)
        else:
            a = d_sq
            b = dot(p, v)
            pxv = cross(p, v)
            c = dot(v, v) - dot(pxv, pxv) / (d_sq - r * r)
            disc = b * b - a * c
            # math.sqrt raises on a negative argument; RVO2-3D gets NaN (an inert plane).
            t = (b + (math.sqrt(disc) if disc >= 0.0 else math.nan)) / a
            ww = sub(v, scale(t, p))
            ww_len = length(ww)
            n = scale(1.0 / ww_len, ww) if ww_len > 0.0 else (math.nan,) * 3
            u = scale(r * t - ww_len, n)
    else:
        inv_dt = 1.0 / dt
        w = sub(v, scale(inv_dt, p))
        w_len = length(w)
        n = scale(1.0 / w_len, w) if w_len > 0.0 else (math.nan,) * 3
        u = scale(r * inv_dt - w_len, n)
    return (add(va, scale(share, u)), n)


def lp1(planes, k, q, e, radius, target, direction):
    qe = dot(q, e)
    disc = qe * qe + radius * radius - dot(q, q)
    if disc < 0.0:
        return None
    root = math.sqrt(disc)
    lo, hi = -qe - root, -qe + root
    for point, normal in planes[:k]:
        num = dot(sub(point, q), normal)
        den = dot(e, normal)
        if den * den <= EPS:
            if num > 0.0:
                return None
            continue
        t = num / den
        # NaN-safe, as the README asks: a NaN t changes nothing.
        if den >= 0.0:
            lo = t if lo < t else lo
        else:
            hi = t if t < hi else hi
        if lo > hi:
            return None
    if direction:
        t = hi if dot(target, e) > 0.0 else lo
    else:
        t = dot(e, sub(target, q))
        t = lo if t < lo else (hi if t > hi else t)
    return add(q, scale(t, e))


def lp2(planes, k, radius, target, direction):
    point_k, n_k = planes[k]
    dist = dot(point_k, n_k)
    if dist * dist > radius * radius:
        return None
    disc_sq = radius * radius - dist * dist
    centre = scale(dist, n_k)
    if direction:
        q = sub(target, scale(dot(target, n_k), n_k))
        q_sq = dot(q, q)
        x = centre if q_sq <= EPS else add(centre, scale(math.sqrt(disc_sq / q_sq), q))
    else:
        x = add(target, scale(dot(sub(point_k, target), n_k), n_k))
        if dot(x, x) > radius * radius:
            off = sub(x, centre)
            x = add(centre, scale(math.sqrt(disc_sq / dot(off, off)), off))
    for i in range(k):
        if violates(planes[i], x):
            point_i, n_i = planes[i]
            c = cross(n_i, n_k)
            if dot(c, c) <= EPS:
                return None
            e = normalize(c)
            m = cross(e, n_k)
            q = add(point_k, scale(dot(sub(point_i, point_k), n_i) / dot(m, n_i), m))
            x = lp1(planes, i, q, e, radius, target, direction)
            if x is None:
                return None
    return x


def lp3(planes, radius, target, direction):
    """(fail index, result)."""
    if direction:
        x = scale(radius, target)
    elif dot(target, target) > radius * radius:
        x = scale(radius, normalize(target))
    else:
        x = target
    for i in range(len(planes)):
        if violates(planes[i], x):
            y = lp2(planes, i, radius, target, direction)
            if y is None:
                return i, x
            x = y
    return len(planes), x


def lp4(planes, begin, radius, x, n_hard=0):
    depth = 0.0
    for i in range(max(begin, n_hard), len(planes)):
        point_i, n_i = planes[i]
        if dot(n_i, sub(point_i, x)) > depth:
            proj = list(planes[:n_hard])
            for point_j, n_j in planes[n_hard:i]:
                c = cross(n_j, n_i)
                if dot(c, c) <= EPS:
                    if dot(n_i, n_j) > 0.0:
                        continue
                    pt = scale(0.5, add(point_i, point_j))
                else:
                    m = cross(c, n_i)
                    pt = add(point_i, scale(dot(sub(point_j, point_i), n_j) / dot(m, n_j), m))
                proj.append((pt, normalize(sub(n_j, n_i))))
            fail, y = lp3(proj, radius, n_i, True)
            if fail >= len(proj):
                x = y
            depth = dot(n_i, sub(point_i, x))
    return x


def step(pos, vel, pref, *, time_step, radius, max_speed, neighbor_dist, max_neighbors,
         time_horizon, extra_planes=None):
    """New velocities (list of 3-tuples).  ``extra_planes(i) -> list of hard planes`` put in
    front of agent i's ORCA planes (the obstacle planes of a test)."""
    n = len(pos)
    out = []
    for i in range(n):
        hard = list(extra_planes(i)) if extra_planes is not None else []
        planes = list(hard)
        for j in neighbours(i, pos, neighbor_dist, max_neighbors):
            planes.append(orca_plane(pos[i], vel[i], radius[i], pos[j], vel[j], radius[j],
                                     time_horizon[i], time_step))
        fail, x = lp3(planes, max_speed[i], pref[i], False)
        if fail < len(planes):
            if fail >= len(hard):
                x = lp4(planes, fail, max_speed[i], x, n_hard=len(hard))
            else:
                x = lp4(hard, fail, max_speed[i], x)
        out.append(x)
    return out
