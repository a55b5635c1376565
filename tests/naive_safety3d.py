"""A slow, obviously-correct float64 reference of the 3-D safety layer (docs/3d.md).

Written from the documented rule, not from the kernels (orcaform.safety3d): neighbours by
brute force over all pairs; the acceptance fixed point by iterating "keep if ok and every
dependency kept" from everybody kept until nothing changes; the swept distance to a box by a
golden-section search of the convex distance function; and the projection (closest point to
the proposal in the speed ball and the half-spaces) by enumerating active sets with numpy's
linear algebra: for every set of at most three planes, the closest point of their affine
intersection, and of that intersection with the speed sphere, keeping the best candidate
that satisfies every constraint.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

# The documented constants (docs/3d.md, docs/safety.md).
GAP_MARGIN = 1e-9  # touching agents are kept (1 + 1e-9) R apart
EXACT_TOL = 1e-12  # the exact checks accept a swept distance >= R (1 - 1e-12)
LIMIT_TOL = 1e-9  # |v|^2 <= s^2 (1 + 1e-9)
REACH_REL = 1e-9
REACH_ABS = 1e-9
K_DEP = 8  # dependency slots per agent (docs/safety.md); more => projected
# A candidate of the enumeration counts as admissible when it violates no constraint by more
# than this (relative to the velocity scale): candidates come out of small linear solves and
# lie on their planes to a few ulps.
FEAS_TOL = 1e-12


def swept_min_sq(d, w, dt):
    """min over t in [0, dt] of |d + t w|^2 (the quadratic's vertex, or an end)."""
    d = np.asarray(d, dtype=float)
    w = np.asarray(w, dtype=float)
    ww = float(w @ w)
    cands = [0.0, dt]
    if ww > 0.0:
        t = -float(d @ w) / ww
        if 0.0 < t < dt:
            cands.append(t)
    return min(float((d + t * w) @ (d + t * w)) for t in cands)


def box_dist(p, lo, hi):
    g = np.maximum(np.maximum(lo - p, 0.0), p - hi)
    return float(np.sqrt(g @ g))


def segment_box_min(p, v, dt, lo, hi, iters=100):
    """min over t in [0, dt] of dist(p + t v, box) by golden section (the function is
    convex), plus both ends."""
    f = lambda t: box_dist(p + t * v, lo, hi)  # noqa: E731
    a, b = 0.0, dt
    g = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        if fc <= fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return min(f(0.0), f(dt), fc, fd, f(0.5 * (a + b)))


def reaches(Q, radius, max_speed, dt):
    n = Q.shape[0]
    rmax = float(radius.max()) if n else 0.0
    qlen = np.sqrt(np.sum(Q * Q, axis=1))
    s = np.where(qlen ** 2 <= max_speed ** 2, max_speed, qlen)
    ell = s * (1.0 + LIMIT_TOL) * dt
    rho = (radius + rmax + 2.0 * ell) * (1.0 + REACH_REL) + REACH_ABS
    rho_o = (radius + ell) * (1.0 + REACH_REL) + REACH_ABS
    return rho, rho_o


def obstacle_constraints(p, r, rho_o, spheres, boxes):
    """[(n, beta, kind, data)] for the solids within reach (kind 's' or 'b')."""
    out = []
    for c in spheres:
        dvec = c[:3] - p
        D = float(np.sqrt(dvec @ dvec))
        dist = D - c[3]
        if D == 0.0 or not dist < rho_o:
            continue
        out.append((dvec / D, max(dist - r * (1 + GAP_MARGIN), 0.0), "s", (c, D)))
    for b in boxes:
        lo, hi = b[:3], b[3:]
        q = np.clip(p, lo, hi)
        e = q - p
        dist = float(np.sqrt(e @ e))
        if dist > 0.0:
            if not dist < rho_o:
                continue
            out.append((e / dist, max(dist - r * (1 + GAP_MARGIN), 0.0), "b", (lo, hi, dist)))
        else:
            # centre inside: the face of least depth, its inward normal, beta = 0
            depths = [(p[a] - lo[a], a, 1.0) for a in range(3)]
            depths += [(hi[a] - p[a], a, -1.0) for a in range(3)]
            depth, a, sgn = min(depths, key=lambda x: x[0])
            if not -depth < rho_o:
                continue
            nvec = np.zeros(3)
            nvec[a] = sgn
            out.append((nvec, 0.0, "b", (lo, hi, 0.0)))
    return out


def obstacle_exact(p, q, r, dt, kind, data, nvec):
    if kind == "s":
        c, D = data
        R = r + c[3]
        if D >= R:
            return swept_min_sq(c[:3] - p, -q, dt) >= (R * (1 - EXACT_TOL)) ** 2
        return float((p - c[:3]) @ q) >= 0.0
    lo, hi, dist = data
    if dist >= r:
        return segment_box_min(p, q, dt, lo, hi) >= r * (1 - EXACT_TOL)
    if dist > 0.0:
        return float(nvec @ q) <= 0.0
    return False


def pair_constraint(P, radius, i, j):
    """(n_i, beta) for agent i against j: n_i from i toward j, beta = max(g, 0) / 2."""
    d = P[j] - P[i]
    D = float(np.sqrt(d @ d))
    if D == 0.0:
        return None
    g = D - (radius[i] + radius[j]) * (1 + GAP_MARGIN)
    return d / D, max(g, 0.0) / 2.0


def exact_pair(P, Q, radius, i, j, dt):
    lo, hi = min(i, j), max(i, j)
    d = P[hi] - P[lo]
    w = Q[hi] - Q[lo]
    R = radius[i] + radius[j]
    if float(d @ d) < R * R:
        return float(d @ w) >= 0.0
    return swept_min_sq(d, w, dt) >= (R * (1 - EXACT_TOL)) ** 2


def neighbours(P, rho):
    n = P.shape[0]
    out = [[] for _ in range(n)]
    for i in range(n):
        for j in range(n):
            if i != j:
                d = P[j] - P[i]
                if float(d @ d) < max(rho[i], rho[j]) ** 2:
                    out[i].append(j)
    return out


def closest_point(q, speed, hs):
    """Closest point to q in {|v| <= speed} and {u . v <= h} (hs: list of (u, h))."""
    scale = speed + float(np.abs(q).sum()) + 1.0

    def admissible(v):
        if float(v @ v) > (speed * (1 + FEAS_TOL)) ** 2 + FEAS_TOL * scale:
            return False
        return all(float(u @ v) <= h + FEAS_TOL * scale for u, h in hs)

    best, best_d = None, np.inf

    def consider(v):
        nonlocal best, best_d
        if v is not None and np.all(np.isfinite(v)) and admissible(v):
            dd = float((v - q) @ (v - q))
            if dd < best_d:
                best, best_d = v, dd

    qn = float(np.sqrt(q @ q))
    consider(q if qn <= speed else q * (speed / qn))
    for k in (1, 2, 3):
        for sub in itertools.combinations(range(len(hs)), k):
            U = np.array([hs[c][0] for c in sub])
            h = np.array([hs[c][1] for c in sub])
            G = U @ U.T
            if np.linalg.det(G) < 1e-18:  # (nearly) dependent planes: no vertex, no line
                continue
            # closest point of the affine set to q, and its point nearest the origin
            v = q - U.T @ np.linalg.solve(G, U @ q - h)
            consider(v)
            c0 = U.T @ np.linalg.solve(G, h)
            rho_sq = speed * speed - float(c0 @ c0)
            if k == 3 or rho_sq < 0.0:
                continue
            dirn = v - c0  # q projected into the affine set, relative to its centre
            if k == 1:
                nd = float(np.sqrt(dirn @ dirn))
                if nd > 0.0:
                    consider(c0 + dirn * (math.sqrt(rho_sq) / nd))
            else:
                e = np.cross(U[0], U[1])
                e = e / np.linalg.norm(e)
                for sgn in (-1.0, 1.0):
                    consider(c0 + sgn * math.sqrt(rho_sq) * e)
    return best


def safe_velocities3(P, Q, dt, radius, max_speed, spheres=(), boxes=()):
    """(out, accepted) by the documented rule, everything in float64 by brute force."""
    P = np.asarray(P, dtype=float)
    Q = np.asarray(Q, dtype=float)
    n = P.shape[0]
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (n,))
    max_speed = np.broadcast_to(np.asarray(max_speed, dtype=float), (n,))
    spheres = np.asarray(spheres, dtype=float).reshape(-1, 4)
    boxes = np.asarray(boxes, dtype=float).reshape(-1, 6)
    rho, rho_o = reaches(Q, radius, max_speed, dt)
    nbrs = neighbours(P, rho)
    ok = np.zeros(n, dtype=bool)
    deps: list[list[int]] = [[] for _ in range(n)]
    for i in range(n):
        good = float(Q[i] @ Q[i]) <= max_speed[i] ** 2 * (1 + LIMIT_TOL)
        for j in nbrs[i] if good else []:
            pc = pair_constraint(P, radius, i, j)
            if pc is None or float(pc[0] @ Q[i]) * dt <= pc[1]:
                continue
            if not exact_pair(P, Q, radius, i, j, dt):
                good = False
                break
            deps[i].append(j)
        if good and len(deps[i]) > K_DEP:
            good = False
        if good:
            for nvec, beta, kind, data in obstacle_constraints(P[i], radius[i], rho_o[i],
                                                                spheres, boxes):
                if float(nvec @ Q[i]) * dt <= beta:
                    continue
                if not obstacle_exact(P[i], Q[i], radius[i], dt, kind, data, nvec):
                    good = False
                    break
        ok[i] = good
    acc = ok.copy()
    while True:
        new = np.array([acc[i] and all(acc[j] for j in deps[i]) for i in range(n)], dtype=bool)
        if np.array_equal(new, acc):
            break
        acc = new
    out = Q.copy()
    for i in np.flatnonzero(~acc):
        hs = []
        for j in nbrs[i]:
            pc = pair_constraint(P, radius, i, j)
            if pc is not None:
                hs.append((pc[0], pc[1] / dt))
        for nvec, beta, _, _ in obstacle_constraints(P[i], radius[i], rho_o[i], spheres,
                                                     boxes):
            hs.append((nvec, beta / dt))
        out[i] = closest_point(Q[i], max_speed[i], hs)
    return out, acc
