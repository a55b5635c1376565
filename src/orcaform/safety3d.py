"""The no-overlap safety layer in 3-D: a last filter on the velocities ORCA-3D chose.

The sibling of :mod:`orcaform.safety` (the plane) for first-order agents in space, with the
same acceptance protocol (:mod:`orcaform.safety_protocol`).  After the avoidance step each
agent ``i`` at ``P_i`` (radius ``r_i``, speed limit ``s_i``) has a proposal ``v_i`` for the
coming step ``dt``; the simulation then moves ``P_i <- P_i + v dt``.  The rule and its proofs
are in ``docs/3d.md`` ("The no-overlap safety layer in 3-D"); in short:

* **conservative check** ``C_ij`` per neighbour ``j`` in reach: with ``d = P_j - P_i``,
  ``n = d / |d|``, ``R = r_i + r_j``, gap ``g = |d| - R (1 + 1e-9)``: ``(n . v_i) dt <=
  max(g, 0) / 2`` (each agent takes half the gap; an overlapping pair may not approach);
* **exact check** ``E_ij`` on both *proposals* where ``C_ij`` fails (symmetric, computed in
  canonical order, lower id first): the swept distance ``min_{t in [0, dt]} |d + t (v_j -
  v_i)|`` stays ``>= R (1 - 1e-12)``, or, for a pair already overlapping, ``d . (v_j - v_i)
  >= 0``.  If it holds, ``i`` *depends* on ``j`` (keeps its proposal only if ``j`` keeps
  its own); if it fails, ``i`` must be projected;
* **own checks**: ``|v_i| <= s_i`` (relative ``1e-9`` on the squares, as in 2-D) and every
  obstacle (sphere or axis-aligned box) in reach: the conservative half-space of the solid's
  nearest point (the agent takes the whole gap), else the exact swept-segment test;
* the agents that keep their proposals (bit for bit) are the largest set closed under the
  dependencies (:func:`orcaform.safety_protocol.accepted_set`); every other agent gets the
  closest point to its proposal in the speed ball and all its conservative half-spaces, which
  is RVO2-3D's ``linearProgram3`` (:func:`orcaform.orca3d.lp.linear_program3`, exact for the
  closest-point objective).  Every half-space contains ``v = 0``.

Three tiers, as in :mod:`orcaform.orca.api`:

* serial kernels: :func:`pair_conservative`, :func:`pair_exact`, :func:`sphere_constraint`,
  :func:`box_constraint`, :func:`box_exact`, :func:`segment_box_dist_sq`,
  :func:`project_agent`, and the chunk kernels (a chunk of agents in grid order);
* :func:`safety3_driver`, one ``@njit(parallel=True)`` driver with a ``serial`` switch;
* :func:`safe_velocities3` and :class:`SafetyFilter3D`, which validate and call it.

The neighbour grid is :mod:`orcaform.orca3d.neighbors`' and the linear program
:mod:`orcaform.orca3d.lp`'s; this module knows nothing of formations.  First order only:
a 3-D scenario with ``agents.max_accel`` and the layer on is refused (``docs/3d.md``).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange
from numpy.typing import ArrayLike

from .config import KERNEL_FLAGS, PARALLEL_FLAGS
from .errors import InputError
from .orca.api import _param_array, _scalar, _state_array
from .orca3d.lp import linear_program3
from .orca3d.neighbors import _bounding_box3, _find_cell, build_grid3
from .orca3d.obstacles import Obstacles3D

# Dimension-free constants shared with the planar layer (docs/safety.md explains each):
# the exact checks' relative tolerance (a swept distance >= R (1 - 1e-12) passes), the
# relative tolerance on |v|^2 <= s^2 of an accepted proposal, the gap margin that keeps
# touching agents a hair apart, the dependency slots per agent (more => projected, always
# safe), the tightening of the LP's half-spaces, the reach slack.
from .safety import (
    _EXACT_TOL,
    _GAP_MARGIN,
    _K_DEPS,
    _LIMIT_TOL,
    _MARGIN,
    _REACH_ABS,
    _REACH_REL,
)
from .safety_protocol import accepted_set

__all__ = ["SafetyFilter3D", "safe_velocities3", "safety3_driver"]

# Agents per parallel work item.
_CHUNK = 64
# Below this many agents the driver runs its chunks serially.
_PARALLEL_MIN_AGENTS = 512
# The grid's cells are looked up in a direct table (instead of its hash) when the bounding
# box has at most this many cells per agent (8 bytes each).
_DENSE_PER_AGENT = 8
# Initial neighbour buffer per chunk (grown when an agent has more agents in reach).
_K = 32
# The enumeration fallback of the projection is O(L^4) in the number L of half-spaces; above
# this many the fallback is the largest safe multiple of the proposal instead.
_ENUM_MAX = 40


# --------------------------------------------------------------------------- pairs
@njit(**KERNEL_FLAGS)
def pair_conservative(dx, dy, dz, rsum):
    """The pair's conservative half-space, in canonical order.

    ``d = P_hi - P_lo`` (the higher id's position minus the lower's), ``rsum = r_i + r_j``.

    Returns
    -------
    nx, ny, nz : float
        ``n = d / |d|`` (zero when the agents coincide: then there is no constraint).
    half : float
        ``max(|d| - rsum (1 + 1e-9), 0) / 2``: the lower-id agent requires ``(n . v) dt <=
        half``, the higher-id agent ``(-n . v) dt <= half``.
    """
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    if not norm > 0.0:
        return 0.0, 0.0, 0.0, 0.0
    gap = norm - rsum * (1.0 + _GAP_MARGIN)
    half = 0.5 * gap if gap > 0.0 else 0.0
    return dx / norm, dy / norm, dz / norm, half


@njit(**KERNEL_FLAGS)
def pair_exact(dx, dy, dz, wx, wy, wz, rsum, time_step):
    """The exact check ``E`` of two proposals (symmetric; call it in canonical order).

    ``d`` is the relative position and ``w`` the relative proposal (the same agent's minus the
    other's in both).  With ``|d| >= rsum``: True iff ``min_{t in [0, dt]} |d + t w| >=
    rsum (1 - 1e-12)`` (closest time ``t* = clamp(-d.w / |w|^2, 0, dt)``, squares compared).
    Already overlapping (``|d| < rsum``): True iff ``d . w >= 0`` (the distance does not
    decrease over the step).
    """
    d_sq = dx * dx + dy * dy + dz * dz
    dw = dx * wx + dy * wy + dz * wz
    if d_sq < rsum * rsum:
        return dw >= 0.0
    w_sq = wx * wx + wy * wy + wz * wz
    t = 0.0
    if dw < 0.0 and w_sq > 0.0:
        t = -dw / w_sq
        if t > time_step:
            t = time_step
    mx = dx + t * wx
    my = dy + t * wy
    mz = dz + t * wz
    lim = rsum * (1.0 - _EXACT_TOL)
    return mx * mx + my * my + mz * mz >= lim * lim


# --------------------------------------------------------------------------- obstacles
@njit(**KERNEL_FLAGS)
def sphere_constraint(px, py, pz, rad, cx, cy, cz, cr):
    """An agent's conservative half-space against the sphere ``(c, cr)``.

    Returns ``(has, nx, ny, nz, beta, dist)``: the agent requires ``(n . v) dt <= beta``
    with ``n = (c - P) / |c - P|`` (toward the nearest surface point ``q = c - cr n``; the
    sphere lies in ``{x : n . (x - q) >= 0}``) and ``beta = max(dist - rad (1 + 1e-9), 0)``,
    ``dist = |c - P| - cr`` the centre's signed distance (inside: ``beta = 0``, the agent may
    not move toward the centre).  ``has`` is False only for ``P = c`` (every direction leaves
    the centre).
    """
    dx = cx - px
    dy = cy - py
    dz = cz - pz
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    dist = norm - cr
    if not norm > 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, dist
    gap = dist - rad * (1.0 + _GAP_MARGIN)
    return True, dx / norm, dy / norm, dz / norm, gap if gap > 0.0 else 0.0, dist


@njit(**KERNEL_FLAGS)
def _clamp(x, lo, hi):
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@njit(**KERNEL_FLAGS)
def box_constraint(px, py, pz, rad, lo_x, lo_y, lo_z, hi_x, hi_y, hi_z):
    """An agent's conservative half-space against the box ``[lo, hi]``.

    Outside: ``q`` the box's point nearest to ``P`` (a projection onto a convex set, so the
    box lies in ``{x : n . (x - q) >= 0}``), ``n = (q - P) / |q - P|``, ``dist = |q - P|``,
    ``beta = max(dist - rad (1 + 1e-9), 0)``.  Centre inside or on the surface: the nearest
    face, ``n`` its inward normal, ``beta = 0`` (the agent may not move deeper along it),
    ``dist = -depth``.  Returns ``(True, nx, ny, nz, beta, dist)`` (always a constraint).
    """
    qx = _clamp(px, lo_x, hi_x)
    qy = _clamp(py, lo_y, hi_y)
    qz = _clamp(pz, lo_z, hi_z)
    ex = qx - px
    ey = qy - py
    ez = qz - pz
    norm = math.sqrt(ex * ex + ey * ey + ez * ez)
    if norm > 0.0:
        gap = norm - rad * (1.0 + _GAP_MARGIN)
        return True, ex / norm, ey / norm, ez / norm, gap if gap > 0.0 else 0.0, norm
    # Inside (or on the surface): the face of least depth, first axis and the lower face on
    # ties.  n points into the box along that axis.
    best = np.inf
    axis = 0
    sign = 1.0
    for a in range(3):
        p = px if a == 0 else (py if a == 1 else pz)
        lo = lo_x if a == 0 else (lo_y if a == 1 else lo_z)
        hi = hi_x if a == 0 else (hi_y if a == 1 else hi_z)
        d_lo = p - lo
        d_hi = hi - p
        if d_lo < best:
            best = d_lo
            axis = a
            sign = 1.0
        if d_hi < best:
            best = d_hi
            axis = a
            sign = -1.0
    nx = sign if axis == 0 else 0.0
    ny = sign if axis == 1 else 0.0
    nz = sign if axis == 2 else 0.0
    return True, nx, ny, nz, 0.0, -best


@njit(**KERNEL_FLAGS)
def _box_sq(px, py, pz, vx, vy, vz, t, lo_x, lo_y, lo_z, hi_x, hi_y, hi_z):
    """Squared distance of ``P + t v`` to the box (0 inside)."""
    x = px + t * vx
    y = py + t * vy
    z = pz + t * vz
    gx = max(lo_x - x, 0.0, x - hi_x)
    gy = max(lo_y - y, 0.0, y - hi_y)
    gz = max(lo_z - z, 0.0, z - hi_z)
    return gx * gx + gy * gy + gz * gz


@njit(**KERNEL_FLAGS)
def segment_box_dist_sq(px, py, pz, vx, vy, vz, time_step, lo_x, lo_y, lo_z, hi_x, hi_y, hi_z,
                        ts):
    """``min_{t in [0, dt]}`` of the squared distance of ``P + t v`` to the box ``[lo, hi]``.

    The squared distance is a sum of one convex piecewise quadratic per axis (``(lo - x)^2``
    below the slab, 0 in it, ``(x - hi)^2`` above), so it is convex and quadratic between the
    at most 6 times the segment crosses a slab face: each piece is minimised in closed form
    (its vertex, clamped to the piece) and the smallest value is returned.  ``ts`` is (>= 8,)
    scratch.
    """
    k = 1
    ts[0] = 0.0
    for a in range(3):
        p = px if a == 0 else (py if a == 1 else pz)
        v = vx if a == 0 else (vy if a == 1 else vz)
        lo = lo_x if a == 0 else (lo_y if a == 1 else lo_z)
        hi = hi_x if a == 0 else (hi_y if a == 1 else hi_z)
        if v != 0.0:
            for b in (lo, hi):
                t = (b - p) / v
                if 0.0 < t < time_step:
                    # insertion into the sorted breakpoints
                    j = k
                    while j > 1 and ts[j - 1] > t:
                        ts[j] = ts[j - 1]
                        j -= 1
                    ts[j] = t
                    k += 1
    ts[k] = time_step
    k += 1
    best = _box_sq(px, py, pz, vx, vy, vz, time_step, lo_x, lo_y, lo_z, hi_x, hi_y, hi_z)
    for j in range(k - 1):
        t0 = ts[j]
        t1 = ts[j + 1]
        f = _box_sq(px, py, pz, vx, vy, vz, t0, lo_x, lo_y, lo_z, hi_x, hi_y, hi_z)
        if f < best:
            best = f
        # The piece's quadratic A t^2 + 2 B t + C from the axes outside their slab at its
        # midpoint; vertex at t = -B / A.
        tm = 0.5 * (t0 + t1)
        a_sum = 0.0
        b_sum = 0.0
        for a in range(3):
            p = px if a == 0 else (py if a == 1 else pz)
            v = vx if a == 0 else (vy if a == 1 else vz)
            lo = lo_x if a == 0 else (lo_y if a == 1 else lo_z)
            hi = hi_x if a == 0 else (hi_y if a == 1 else hi_z)
            x = p + tm * v
            if x < lo:
                a_sum += v * v
                b_sum += (p - lo) * v
            elif x > hi:
                a_sum += v * v
                b_sum += (p - hi) * v
        if a_sum > 0.0:
            tv = -b_sum / a_sum
            if t0 < tv < t1:
                f = _box_sq(px, py, pz, vx, vy, vz, tv, lo_x, lo_y, lo_z, hi_x, hi_y, hi_z)
                if f < best:
                    best = f
    return best


@njit(**KERNEL_FLAGS)
def box_exact(px, py, pz, vx, vy, vz, rad, time_step, lo_x, lo_y, lo_z, hi_x, hi_y, hi_z,
              nx, ny, nz, dist, ts):
    """The exact obstacle check of a box for the velocity ``v``.

    Clear of the box (``dist >= rad``): True iff the swept segment ``[P, P + v dt]`` stays
    ``>= rad (1 - 1e-12)`` from the box (:func:`segment_box_dist_sq`).  Overlapping with the
    centre outside (``0 < dist < rad``): True iff the distance does not decrease, ``n . v <=
    0`` (the distance to a convex set is convex along the segment, so that is its derivative
    at ``t = 0``).  Centre inside or on the surface: the conservative check decides (False).
    """
    if dist >= rad:
        lim = rad * (1.0 - _EXACT_TOL)
        return segment_box_dist_sq(px, py, pz, vx, vy, vz, time_step, lo_x, lo_y, lo_z, hi_x,
                                   hi_y, hi_z, ts) >= lim * lim
    if dist > 0.0:
        return nx * vx + ny * vy + nz * vz <= 0.0
    return False


@njit(**KERNEL_FLAGS)
def _obstacle_ok(px, py, pz, qx, qy, qz, rad, reach_o, time_step, spheres, boxes, ts):
    """The own obstacle checks of an agent's proposal ``q``: conservative, else exact."""
    for k in range(spheres.shape[0]):
        cx = spheres[k, 0]
        cy = spheres[k, 1]
        cz = spheres[k, 2]
        cr = spheres[k, 3]
        has, nx, ny, nz, beta, dist = sphere_constraint(px, py, pz, rad, cx, cy, cz, cr)
        if not has or not dist < reach_o:
            continue
        if (nx * qx + ny * qy + nz * qz) * time_step <= beta:
            continue
        # exact: the sphere as a standing agent of radius cr (relative position c - P,
        # relative velocity -q)
        if not pair_exact(cx - px, cy - py, cz - pz, -qx, -qy, -qz, rad + cr, time_step):
            return False
    for k in range(boxes.shape[0]):
        _, nx, ny, nz, beta, dist = box_constraint(px, py, pz, rad, boxes[k, 0], boxes[k, 1],
                                                   boxes[k, 2], boxes[k, 3], boxes[k, 4],
                                                   boxes[k, 5])
        if not dist < reach_o:
            continue
        if (nx * qx + ny * qy + nz * qz) * time_step <= beta:
            continue
        if not box_exact(px, py, pz, qx, qy, qz, rad, time_step, boxes[k, 0], boxes[k, 1],
                         boxes[k, 2], boxes[k, 3], boxes[k, 4], boxes[k, 5], nx, ny, nz, dist,
                         ts):
            return False
    return True


# --------------------------------------------------------------------------- projection
@njit(**KERNEL_FLAGS)
def _admissible(cons, n_cons, x, y, z, speed, time_step):
    """The exact re-check: ``|v|^2 <= s^2 (1 + 1e-9)`` and ``(n . v) dt <= beta`` for all."""
    if x * x + y * y + z * z > speed * speed * (1.0 + _LIMIT_TOL):
        return False
    for c in range(n_cons):
        if (cons[c, 0] * x + cons[c, 1] * y + cons[c, 2] * z) * time_step > cons[c, 3]:
            return False
    return True


@njit(**KERNEL_FLAGS)
def _inside3(hs, n_hs, radius, x, y, z, tol):
    if x * x + y * y + z * z > (radius + tol) * (radius + tol):
        return False
    for k in range(n_hs):
        if hs[k, 0] * x + hs[k, 1] * y + hs[k, 2] * z > hs[k, 3] + tol:
            return False
    return True


@njit(**KERNEL_FLAGS)
def closest_enumerated3(hs, n_hs, radius, ox, oy, oz):
    """Closest point to ``o`` in the ball of ``radius`` and the half-spaces ``u . v <= h``
    (rows ``(u_x, u_y, u_z, h)``, unit ``u``), by enumerating the candidates: ``o`` clamped to
    the ball; per plane its projection and the nearest point of its circle on the sphere; per
    pair of planes the projection on their line and the line's two sphere points; per triple
    the vertex.  The optimum is among them (its active set is one of these faces).  O(L^4).

    The fallback when RVO2-3D's LP gives up (it treats planes within ``sqrt(1e-5)`` rad as
    parallel and may then call a non-empty set empty).  Returns ``(ok, x, y, z)``.
    """
    tol = 1e-14 * (radius + abs(ox) + abs(oy) + abs(oz) + 1.0)
    best = np.inf
    bx = 0.0
    by = 0.0
    bz = 0.0
    found = False
    cand = np.empty((3, 3))
    r_o = math.sqrt(ox * ox + oy * oy + oz * oz)
    for k in range(-1, n_hs):
        for j in range(k, n_hs):
            for m in range(j, n_hs):
                n_c = 0
                if k == -1:
                    if j != -1 or m != -1:
                        continue
                    s = 1.0 if r_o <= radius else radius / r_o
                    cand[0, 0] = ox * s
                    cand[0, 1] = oy * s
                    cand[0, 2] = oz * s
                    n_c = 1
                elif j == k and m == k:
                    # plane k: the projection of o, and the nearest point of its circle
                    ux, uy, uz, h = hs[k, 0], hs[k, 1], hs[k, 2], hs[k, 3]
                    t = ux * ox + uy * oy + uz * oz - h
                    px = ox - t * ux
                    py = oy - t * uy
                    pz = oz - t * uz
                    cand[0, 0] = px
                    cand[0, 1] = py
                    cand[0, 2] = pz
                    n_c = 1
                    rc_sq = radius * radius - h * h
                    wx = px - h * ux
                    wy = py - h * uy
                    wz = pz - h * uz
                    w = math.sqrt(wx * wx + wy * wy + wz * wz)
                    if rc_sq >= 0.0 and w > 0.0:
                        s = math.sqrt(rc_sq) / w
                        cand[1, 0] = h * ux + s * wx
                        cand[1, 1] = h * uy + s * wy
                        cand[1, 2] = h * uz + s * wz
                        n_c = 2
                elif m == j and j != k:
                    # line of planes k and j: projection of o, and its two sphere points
                    ux, uy, uz, h = hs[k, 0], hs[k, 1], hs[k, 2], hs[k, 3]
                    vx, vy, vz, g = hs[j, 0], hs[j, 1], hs[j, 2], hs[j, 3]
                    ex = uy * vz - uz * vy
                    ey = uz * vx - ux * vz
                    ez = ux * vy - uy * vx
                    e_sq = ex * ex + ey * ey + ez * ez
                    if not e_sq > 1e-24:
                        continue
                    c = ux * vx + uy * vy + uz * vz
                    a1 = (h - g * c) / e_sq
                    a2 = (g - h * c) / e_sq
                    x0 = a1 * ux + a2 * vx
                    y0 = a1 * uy + a2 * vy
                    z0 = a1 * uz + a2 * vz
                    inv = 1.0 / math.sqrt(e_sq)
                    ex *= inv
                    ey *= inv
                    ez *= inv
                    t = (ox - x0) * ex + (oy - y0) * ey + (oz - z0) * ez
                    cand[0, 0] = x0 + t * ex
                    cand[0, 1] = y0 + t * ey
                    cand[0, 2] = z0 + t * ez
                    n_c = 1
                    b = x0 * ex + y0 * ey + z0 * ez
                    disc = b * b - (x0 * x0 + y0 * y0 + z0 * z0) + radius * radius
                    if disc >= 0.0:
                        root = math.sqrt(disc)
                        for sgn in range(2):
                            t = -b - root if sgn == 0 else -b + root
                            cand[1 + sgn, 0] = x0 + t * ex
                            cand[1 + sgn, 1] = y0 + t * ey
                            cand[1 + sgn, 2] = z0 + t * ez
                        n_c = 3
                elif k < j < m:
                    # vertex of planes k, j, m (Cramer)
                    a0, a1_, a2 = hs[k, 0], hs[k, 1], hs[k, 2]
                    b0, b1, b2 = hs[j, 0], hs[j, 1], hs[j, 2]
                    c0, c1, c2 = hs[m, 0], hs[m, 1], hs[m, 2]
                    # rows u_k, u_j, u_m; det = u_k . (u_j x u_m)
                    x1 = b1 * c2 - b2 * c1
                    x2 = b2 * c0 - b0 * c2
                    x3 = b0 * c1 - b1 * c0
                    det = a0 * x1 + a1_ * x2 + a2 * x3
                    if not abs(det) > 1e-12:
                        continue
                    hk, hj, hm = hs[k, 3], hs[j, 3], hs[m, 3]
                    # v = (h_k (u_j x u_m) + h_j (u_m x u_k) + h_m (u_k x u_j)) / det
                    y1 = c1 * a2 - c2 * a1_
                    y2 = c2 * a0 - c0 * a2
                    y3 = c0 * a1_ - c1 * a0
                    z1 = a1_ * b2 - a2 * b1
                    z2 = a2 * b0 - a0 * b2
                    z3 = a0 * b1 - a1_ * b0
                    cand[0, 0] = (hk * x1 + hj * y1 + hm * z1) / det
                    cand[0, 1] = (hk * x2 + hj * y2 + hm * z2) / det
                    cand[0, 2] = (hk * x3 + hj * y3 + hm * z3) / det
                    n_c = 1
                else:
                    continue
                for c in range(n_c):
                    x = cand[c, 0]
                    y = cand[c, 1]
                    z = cand[c, 2]
                    if not _inside3(hs, n_hs, radius, x, y, z, tol):
                        continue
                    d = (x - ox) * (x - ox) + (y - oy) * (y - oy) + (z - oz) * (z - oz)
                    if d < best:
                        best = d
                        bx = x
                        by = y
                        bz = z
                        found = True
    return found, bx, by, bz


@njit(**KERNEL_FLAGS)
def project_agent(cons, n_cons, qx, qy, qz, speed, time_step, planes, hs):
    """The closest point to the proposal ``q`` in ``{|v| <= speed}`` and the agent's
    conservative half-spaces (rows ``(n_x, n_y, n_z, beta)``: ``(n . v) dt <= beta``).

    The half-spaces are tightened by a relative ``1e-13`` and handed to RVO2-3D's
    ``linearProgram3`` (closest point to ``q`` in planes and the speed ball).  Its answer is
    re-checked against the untightened constraints; when it fails (the LP's parallel-plane
    epsilon) the candidates are enumerated (:func:`closest_enumerated3`, up to ``_ENUM_MAX``
    half-spaces; beyond, the largest safe multiple of the ball-clamped proposal); when the
    tightened set is empty (zero width: squeezed between touching neighbours), ``v = 0``,
    which satisfies every constraint exactly.  ``planes`` (>= n_cons, 6) and ``hs``
    (>= n_cons, 4) are scratch.  Returns ``(x, y, z)``.
    """
    inv_dt = 1.0 / time_step
    n_p = 0
    for c in range(n_cons):
        nx = cons[c, 0]
        ny = cons[c, 1]
        nz = cons[c, 2]
        h = cons[c, 3] * inv_dt
        h = h - _MARGIN * (h + speed)
        # n . v <= h as an RVO2-3D plane: point n h, normal -n (allowed side).
        planes[n_p, 0] = nx * h
        planes[n_p, 1] = ny * h
        planes[n_p, 2] = nz * h
        planes[n_p, 3] = -nx
        planes[n_p, 4] = -ny
        planes[n_p, 5] = -nz
        hs[n_p, 0] = nx
        hs[n_p, 1] = ny
        hs[n_p, 2] = nz
        hs[n_p, 3] = h
        n_p += 1
    fail, x, y, z = linear_program3(planes, n_p, speed, qx, qy, qz, False)
    if fail >= n_p and _admissible(cons, n_cons, x, y, z, speed, time_step):
        return x, y, z
    if n_p <= _ENUM_MAX:
        ok, x, y, z = closest_enumerated3(hs, n_p, speed, qx, qy, qz)
        if ok and _admissible(cons, n_cons, x, y, z, speed, time_step):
            return x, y, z
        return 0.0, 0.0, 0.0
    # Many half-spaces: the largest lambda in [0, 1] with lambda q' admissible (q' the
    # proposal clamped to the ball), each half-space bounding lambda from above.
    q_len = math.sqrt(qx * qx + qy * qy + qz * qz)
    s = 1.0 if q_len <= speed else speed / q_len
    lam = s
    for c in range(n_p):
        a = hs[c, 0] * qx + hs[c, 1] * qy + hs[c, 2] * qz
        if a > 0.0:
            lam = min(lam, max(hs[c, 3], 0.0) / a)
    x = qx * lam
    y = qy * lam
    z = qz * lam
    if _admissible(cons, n_cons, x, y, z, speed, time_step):
        return x, y, z
    return 0.0, 0.0, 0.0


# --------------------------------------------------------------------------- the crowd
@njit(**KERNEL_FLAGS)
def _setup(positions, proposals, radius, max_speed, time_step):
    """Reaches (pairs, obstacles) by id, and the grid (cells as large as the largest reach,
    so that every pair in reach lies in the 3 x 3 x 3 cells around each agent)."""
    n = positions.shape[0]
    r_max = 0.0
    for i in range(n):
        r_max = max(r_max, radius[i])
    reach = np.empty(n)
    reach_o = np.empty(n)
    h = 0.0
    for i in range(n):
        q_sq = (proposals[i, 0] * proposals[i, 0] + proposals[i, 1] * proposals[i, 1]
                + proposals[i, 2] * proposals[i, 2])
        s = max_speed[i] if q_sq <= max_speed[i] * max_speed[i] else math.sqrt(q_sq)
        ell = s * (1.0 + _LIMIT_TOL) * time_step
        reach[i] = (radius[i] + r_max + 2.0 * ell) * (1.0 + _REACH_REL) + _REACH_ABS
        reach_o[i] = (radius[i] + ell) * (1.0 + _REACH_REL) + _REACH_ABS
        h = max(h, reach[i])
    lo, hi = _bounding_box3(positions)
    extent = max(hi[0] - lo[0], max(hi[1] - lo[1], hi[2] - lo[2]))
    # (cell coordinates below 2**21, the grid's key width)
    h = max(h, extent / (2.0**21 - 2.0))
    return reach, reach_o, h


@njit(**KERNEL_FLAGS)
def _scan(s, brute, sp, reach_s, scell, cell_start, table, dense, ncell, slots, k_max):
    """Sorted slots ``t != s`` with ``|P_t - P_s|^2 < max(reach_s, reach_t)^2`` (the
    symmetric pair criterion), from the 27 cells around ``s`` (or all slots: ``brute``).
    A cell's index comes from ``dense`` (all cells of the bounding box, -1 = empty) when it
    is not empty, else from the grid's hash ``table``.  Writes up to ``k_max`` into
    ``slots``; returns how many there are."""
    n = sp.shape[0]
    qx = sp[s, 0]
    qy = sp[s, 1]
    qz = sp[s, 2]
    rs = reach_s[s]
    count = 0
    if brute:
        for t in range(n):
            if t == s:
                continue
            dx = qx - sp[t, 0]
            dy = qy - sp[t, 1]
            dz = qz - sp[t, 2]
            rr = max(rs, reach_s[t])
            if dx * dx + dy * dy + dz * dz < rr * rr:
                if count < k_max:
                    slots[count] = t
                count += 1
        return count
    cx = scell[s, 0]
    cy = scell[s, 1]
    cz = scell[s, 2]
    for gz in range(max(cz - 1, 0), min(cz + 2, ncell[2])):
        for gy in range(max(cy - 1, 0), min(cy + 2, ncell[1])):
            for gx in range(max(cx - 1, 0), min(cx + 2, ncell[0])):
                if dense.shape[0] > 0:
                    b = dense[(gz * ncell[1] + gy) * ncell[0] + gx]
                else:
                    b = _find_cell(gx, gy, gz, table)
                if b < 0:
                    continue
                for t in range(cell_start[b], cell_start[b + 1]):
                    if t == s:
                        continue
                    dx = qx - sp[t, 0]
                    dy = qy - sp[t, 1]
                    dz = qz - sp[t, 2]
                    rr = max(rs, reach_s[t])
                    if dx * dx + dy * dy + dz * dz < rr * rr:
                        if count < k_max:
                            slots[count] = t
                        count += 1
    return count


@njit(**KERNEL_FLAGS)
def _neighbours(s, brute, sp, reach_s, scell, cell_start, table, dense, ncell, nbr):
    """:func:`_scan` into ``nbr``, grown (a new array) when it is too small."""
    k_n = _scan(s, brute, sp, reach_s, scell, cell_start, table, dense, ncell, nbr, nbr.shape[0])
    if k_n > nbr.shape[0]:
        nbr = np.empty(k_n, dtype=np.int64)
        _scan(s, brute, sp, reach_s, scell, cell_start, table, dense, ncell, nbr, k_n)
    return k_n, nbr


@njit(**KERNEL_FLAGS)
def _check_chunk(c, time_step, order, sp, sq, srad, sspeed, reach_s, reach_o_s, scell,
                 cell_start, table, dense, ncell, brute, spheres, boxes, ok, deps, n_deps):
    """Pass 1 for the sorted slots ``s = c * _CHUNK ... ``: ``ok[s]``, ``deps[s]``,
    ``n_deps[s]`` (by sorted slot; the dependencies are slots too) from the conservative,
    exact and own checks of agent ``order[s]``'s proposal."""
    n = order.shape[0]
    v0 = c * _CHUNK
    v1 = min(n, v0 + _CHUNK)
    nbr = np.empty(_K, dtype=np.int64)
    ts = np.empty(8)
    for s in range(v0, v1):
        i = order[s]
        px = sp[s, 0]
        py = sp[s, 1]
        pz = sp[s, 2]
        qx = sq[s, 0]
        qy = sq[s, 1]
        qz = sq[s, 2]
        rad = srad[s]
        speed = sspeed[s]
        good = qx * qx + qy * qy + qz * qz <= speed * speed * (1.0 + _LIMIT_TOL)
        nd = 0
        if good:
            k_n, nbr = _neighbours(s, brute, sp, reach_s, scell, cell_start, table, dense,
                                   ncell, nbr)
            for k in range(k_n):
                t = nbr[k]
                j = order[t]
                # canonical order: d and w from the lower id to the higher
                if i < j:
                    a, b = s, t
                else:
                    a, b = t, s
                dx = sp[b, 0] - sp[a, 0]
                dy = sp[b, 1] - sp[a, 1]
                dz = sp[b, 2] - sp[a, 2]
                rsum = srad[a] + srad[b]
                nx, ny, nz, half = pair_conservative(dx, dy, dz, rsum)
                dot = nx * qx + ny * qy + nz * qz
                if i > j:
                    dot = -dot
                if dot * time_step <= half:
                    continue
                if not pair_exact(dx, dy, dz, sq[b, 0] - sq[a, 0], sq[b, 1] - sq[a, 1],
                                  sq[b, 2] - sq[a, 2], rsum, time_step):
                    good = False
                    break
                if nd == deps.shape[1]:
                    good = False
                    break
                deps[s, nd] = t
                nd += 1
        if good and (spheres.shape[0] > 0 or boxes.shape[0] > 0):
            good = _obstacle_ok(px, py, pz, qx, qy, qz, rad, reach_o_s[s], time_step, spheres,
                                boxes, ts)
        ok[s] = good
        n_deps[s] = nd if good else 0


@njit(**KERNEL_FLAGS)
def _sort_by_position3(slots, k, sp):
    """Insertion-sort ``slots[:k]`` by position (x, then y, then z, then slot), as the 2-D
    layer does: the projection's constraint order, and so its rounding and whether RVO2-3D's
    LP trips on nearly parallel planes, then depends on where the neighbours are, not on their
    ids (the grid keeps the agents of one cell in id order)."""
    for a in range(1, k):
        t = slots[a]
        x = sp[t, 0]
        y = sp[t, 1]
        z = sp[t, 2]
        b = a - 1
        while b >= 0:
            u = slots[b]
            ux = sp[u, 0]
            uy = sp[u, 1]
            uz = sp[u, 2]
            if ux < x or (ux == x and (uy < y or (uy == y and (uz < z or (uz == z and u < t))))):
                break
            slots[b + 1] = u
            b -= 1
        slots[b + 1] = t


@njit(**KERNEL_FLAGS)
def _project_chunk(c, time_step, rejected, n_rej, order, sp, sq, srad, sspeed, reach_s,
                   reach_o_s, scell, cell_start, table, dense, ncell, brute, spheres, boxes, out):
    """Pass 3 for the rejected slots ``rejected[c * _CHUNK ...]``: every conservative
    half-space, then :func:`project_agent`, into ``out[i]``."""
    v0 = c * _CHUNK
    v1 = min(n_rej, v0 + _CHUNK)
    m = spheres.shape[0] + boxes.shape[0]
    nbr = np.empty(_K, dtype=np.int64)
    cons = np.empty((_K + m, 4))
    planes = np.empty((_K + m, 6))
    hs = np.empty((_K + m, 4))
    for v in range(v0, v1):
        s = rejected[v]
        i = order[s]
        px = sp[s, 0]
        py = sp[s, 1]
        pz = sp[s, 2]
        rad = srad[s]
        k_n, nbr = _neighbours(s, brute, sp, reach_s, scell, cell_start, table, dense, ncell, nbr)
        _sort_by_position3(nbr, k_n, sp)
        if k_n + m > cons.shape[0]:
            cons = np.empty((k_n + m, 4))
            planes = np.empty((k_n + m, 6))
            hs = np.empty((k_n + m, 4))
        n_c = 0
        for k in range(k_n):
            t = nbr[k]
            j = order[t]
            if i < j:
                a, b = s, t
            else:
                a, b = t, s
            nx, ny, nz, half = pair_conservative(sp[b, 0] - sp[a, 0], sp[b, 1] - sp[a, 1],
                                                 sp[b, 2] - sp[a, 2], srad[a] + srad[b])
            if nx == 0.0 and ny == 0.0 and nz == 0.0:
                continue  # coincident agents: no direction, no constraint
            if i > j:
                nx, ny, nz = -nx, -ny, -nz
            cons[n_c, 0] = nx
            cons[n_c, 1] = ny
            cons[n_c, 2] = nz
            cons[n_c, 3] = half
            n_c += 1
        r_o = reach_o_s[s]
        for k in range(spheres.shape[0]):
            has, nx, ny, nz, beta, dist = sphere_constraint(px, py, pz, rad, spheres[k, 0],
                                                            spheres[k, 1], spheres[k, 2],
                                                            spheres[k, 3])
            if has and dist < r_o:
                cons[n_c, 0] = nx
                cons[n_c, 1] = ny
                cons[n_c, 2] = nz
                cons[n_c, 3] = beta
                n_c += 1
        for k in range(boxes.shape[0]):
            _, nx, ny, nz, beta, dist = box_constraint(px, py, pz, rad, boxes[k, 0],
                                                       boxes[k, 1], boxes[k, 2], boxes[k, 3],
                                                       boxes[k, 4], boxes[k, 5])
            if dist < r_o:
                cons[n_c, 0] = nx
                cons[n_c, 1] = ny
                cons[n_c, 2] = nz
                cons[n_c, 3] = beta
                n_c += 1
        x, y, z = project_agent(cons, n_c, sq[s, 0], sq[s, 1], sq[s, 2], sspeed[s], time_step,
                                planes, hs)
        out[i, 0] = x
        out[i, 1] = y
        out[i, 2] = z


@njit(**PARALLEL_FLAGS)
def safety3_driver(positions, proposals, radius, max_speed, time_step, spheres, boxes, serial,
                   brute, out, changed):
    """The 3-D safety layer for all agents (callable from numba code).

    Parameters
    ----------
    positions, proposals : (n, 3) float64, C-contiguous
        ``P`` and the avoidance method's proposals ``v``.
    radius, max_speed : (n,) float64
        Validated (radius > 0, max_speed >= 0).
    time_step : float
        ``dt`` (s), > 0.
    spheres, boxes : (m, 4), (k, 6) float64
        From :class:`orcaform.orca3d.Obstacles3D` (``kernel_args()``).
    serial : bool
        Run the chunks in a plain loop (small crowds, one thread) instead of ``prange``.
    brute : bool
        Find the pairs in reach by a scan of all pairs instead of the 3-D grid (the same
        pairs; slower at every size measured, kept as the grid's cross-check in the tests
        and the benchmark).
    out : (n, 3) float64
        Output: final velocities (``out[i] == proposals[i]`` bit for bit when kept).
    changed : (n,) bool
        Output: True where the proposal was rejected and projected.

    Returns
    -------
    int
        The number of agents rejected only through a dependency (the protocol's cascade).
    """
    n = positions.shape[0]
    if n == 0:
        return 0
    reach, reach_o, h = _setup(positions, proposals, radius, max_speed, time_step)
    if brute:
        order = np.arange(n)
        sp = positions
        scell = np.zeros((1, 3), dtype=np.int64)
        cell_start = np.zeros(1, dtype=np.int64)
        table = np.zeros(2, dtype=np.int64)
        dense = np.zeros(0, dtype=np.int64)
        ncell = np.ones(3, dtype=np.int64)
    else:
        order, sp, scell, cell_start, table, _, ncell = build_grid3(positions, h)
        # A direct cell table when the bounding box has few cells: one array read per cell
        # visited instead of a hash probe (27 per agent: most of the scan's time).
        n_box = ncell[0] * ncell[1] * ncell[2]
        if n_box <= _DENSE_PER_AGENT * n:
            dense = np.full(n_box, -1, dtype=np.int64)
            for c in range(cell_start.shape[0] - 1):
                t = cell_start[c]
                dense[(scell[t, 2] * ncell[1] + scell[t, 1]) * ncell[0] + scell[t, 0]] = c
        else:
            dense = np.zeros(0, dtype=np.int64)
    sq = np.empty((n, 3))
    srad = np.empty(n)
    sspeed = np.empty(n)
    reach_s = np.empty(n)
    reach_o_s = np.empty(n)
    for s in range(n):
        i = order[s]
        sq[s, 0] = proposals[i, 0]
        sq[s, 1] = proposals[i, 1]
        sq[s, 2] = proposals[i, 2]
        srad[s] = radius[i]
        sspeed[s] = max_speed[i]
        reach_s[s] = reach[i]
        reach_o_s[s] = reach_o[i]
    ok = np.empty(n, dtype=np.bool_)
    deps = np.empty((n, _K_DEPS), dtype=np.int64)
    n_deps = np.empty(n, dtype=np.int64)
    n_chunks = (n + _CHUNK - 1) // _CHUNK
    if serial:
        for c in range(n_chunks):
            _check_chunk(c, time_step, order, sp, sq, srad, sspeed, reach_s, reach_o_s, scell,
                         cell_start, table, dense, ncell, brute, spheres, boxes, ok, deps, n_deps)
    else:
        for c in prange(n_chunks):
            _check_chunk(c, time_step, order, sp, sq, srad, sspeed, reach_s, reach_o_s, scell,
                         cell_start, table, dense, ncell, brute, spheres, boxes, ok, deps, n_deps)
    # The cheap path: every agent passed its checks without needing a neighbour.
    quiet = True
    for i in range(n):
        if not ok[i] or n_deps[i] != 0:
            quiet = False
            break
    if quiet:
        for i in range(n):
            out[i, 0] = proposals[i, 0]
            out[i, 1] = proposals[i, 1]
            out[i, 2] = proposals[i, 2]
            changed[i] = False
        return 0
    # The protocol on sorted slots (a relabelling: the same set of agents).
    n_edges = 0
    for s in range(n):
        n_edges += n_deps[s]
    work = np.empty(2 * n + 1 + n_edges, dtype=np.int64)  # safety_protocol's work size
    accepted = np.empty(n, dtype=np.bool_)
    extra = accepted_set(ok, deps, n_deps, accepted, work)
    rejected = np.empty(n, dtype=np.int64)
    n_rej = 0
    for s in range(n):
        i = order[s]
        changed[i] = not accepted[s]
        if accepted[s]:
            out[i, 0] = proposals[i, 0]
            out[i, 1] = proposals[i, 1]
            out[i, 2] = proposals[i, 2]
        else:
            rejected[n_rej] = s
            n_rej += 1
    n_rc = (n_rej + _CHUNK - 1) // _CHUNK
    if serial:
        for c in range(n_rc):
            _project_chunk(c, time_step, rejected, n_rej, order, sp, sq, srad, sspeed, reach_s,
                           reach_o_s, scell, cell_start, table, dense, ncell, brute, spheres, boxes,
                           out)
    else:
        for c in prange(n_rc):
            _project_chunk(c, time_step, rejected, n_rej, order, sp, sq, srad, sspeed, reach_s,
                           reach_o_s, scell, cell_start, table, dense, ncell, brute, spheres, boxes,
                           out)
    return extra


# --------------------------------------------------------------------------- Python tier
_EMPTY = Obstacles3D.empty()


def _obstacles(obstacles: object) -> Obstacles3D:
    if obstacles is None:
        return _EMPTY
    if not isinstance(obstacles, Obstacles3D):
        raise InputError(f"obstacles must be an orcaform.orca3d.Obstacles3D or None, got "
                         f"{type(obstacles).__name__}")
    return obstacles


def _run(pos: np.ndarray, prop: np.ndarray, rad: np.ndarray, speed: np.ndarray, dt: float,
         obstacles: Obstacles3D) -> tuple[np.ndarray, np.ndarray]:
    n = pos.shape[0]
    out = np.empty_like(prop)
    changed = np.zeros(n, dtype=np.bool_)
    spheres, boxes = obstacles.kernel_args()
    serial = n < _PARALLEL_MIN_AGENTS or numba.get_num_threads() == 1
    # (The driver's brute-force pair search is slower than the grid at every crowd size
    # measured, 4 to 2048 agents: benchmarks/bench_safety3d.py --small, docs/3d.md.)
    brute = False
    if serial:
        safety3_driver(pos, prop, rad, speed, dt, spheres, boxes, True, brute, out, changed)
        return out, changed
    # Hand out chunks dynamically (the answer does not depend on the schedule).
    with numba.parallel_chunksize(1):
        safety3_driver(pos, prop, rad, speed, dt, spheres, boxes, False, brute, out, changed)
    return out, changed


def safe_velocities3(
    positions: ArrayLike,
    proposals: ArrayLike,
    *,
    time_step: float,
    radius: ArrayLike,
    max_speed: ArrayLike,
    obstacles: Obstacles3D | None = None,
    return_changed: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Final velocities after the 3-D safety layer (module docstring, ``docs/3d.md``).

    Parameters
    ----------
    positions : array-like (n, 3)
        Agent positions ``P`` (m).
    proposals : array-like (n, 3)
        Velocities proposed by the avoidance method for the coming step (m/s).
    time_step : float
        ``dt`` (s), > 0; the agents then move ``P <- P + v dt``.
    radius : float or array-like (n,)
        Radii (m), > 0.
    max_speed : float or array-like (n,)
        Speed limits (m/s), >= 0.
    obstacles : Obstacles3D, optional
        Static spheres and boxes; None for none.
    return_changed : bool
        Also return the (n,) bool array of agents whose proposal was rejected (projected).

    Returns
    -------
    ndarray (n, 3) float64
        Final velocities; the rows kept equal the proposals bit for bit.

    Examples
    --------
    Two agents 2.1 m apart (radii 1) flying into each other at 1 m/s with ``dt = 1`` would
    overlap; each is slowed to use half of the 0.1 m gap:

    >>> import numpy as np
    >>> p = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 2.1]])
    >>> v = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    >>> out = safe_velocities3(p, v, time_step=1.0, radius=1.0, max_speed=1.0)
    >>> np.round(out, 12).tolist()
    [[0.0, 0.0, 0.05], [0.0, 0.0, -0.05]]
    """
    pos = _state_array(positions, "positions", None, 3)
    n = pos.shape[0]
    prop = _state_array(proposals, "proposals", n, 3)
    dt = _scalar(time_step, "time_step")
    rad = _param_array(radius, "radius", n, positive=True)
    speed = _param_array(max_speed, "max_speed", n, positive=True, allow_zero=True)
    out, changed = _run(pos, prop, rad, speed, dt, _obstacles(obstacles))
    return (out, changed) if return_changed else out


class SafetyFilter3D:
    """:func:`safe_velocities3` with the parameters validated once, for repeated calls.

    Parameters
    ----------
    n : int
        Number of agents.
    time_step, radius, max_speed, obstacles
        As for :func:`safe_velocities3`.

    Calling it with ``(positions, velocities, proposals)`` returns ``(final, changed)``, as
    :class:`orcaform.safety.SafetyFilter` does; the first-order rule does not depend on the
    current velocities (they are validated and otherwise unused).
    """

    def __init__(self, n: int, *, time_step: float, radius: ArrayLike, max_speed: ArrayLike,
                 obstacles: Obstacles3D | None = None):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise InputError(f"n must be a non-negative integer, got {n!r}")
        self.n = int(n)
        self._dt = _scalar(time_step, "time_step")
        self._rad = _param_array(radius, "radius", self.n, positive=True).copy()
        self._speed = _param_array(max_speed, "max_speed", self.n, positive=True,
                                   allow_zero=True).copy()
        self._obstacles = _obstacles(obstacles)

    def __call__(self, positions: ArrayLike, velocities: ArrayLike,
                 proposals: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(final (n, 3), changed (n,) bool)`` for this state."""
        pos = _state_array(positions, "positions", self.n, 3)
        _state_array(velocities, "velocities", self.n, 3)
        prop = _state_array(proposals, "proposals", self.n, 3)
        return _run(pos, prop, self._rad, self._speed, self._dt, self._obstacles)
