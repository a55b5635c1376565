"""The no-overlap safety layer: a last filter on the velocities an avoidance method chose.

After the avoidance step (ORCA, AVO, ...) each agent ``i`` has a proposed velocity ``v_i``.
This filter keeps every proposal that is safe together with its neighbours' (bit for bit) and
returns, for every other agent, the velocity closest to its proposal that satisfies one
half-plane per nearby agent and per nearby obstacle edge.  The rule and its proofs are in
``docs/safety.md``; in short, with step ``dt``:

* **brake future** ``B_i``: the segment an agent sweeps if it brakes from now on at its
  maximum deceleration ``a_i`` along its current velocity ``V_i`` (``[P_i, P_i + b_i (dt +
  |b_i| / (2 a_i))]`` with the braking velocity ``b_i = V_i (1 - a_i dt / |V_i|)^+``).  For
  first-order agents (``a_i = inf``) it is the point ``P_i``;
* per pair, a direction ``n`` (from the closest points of ``B_i`` and ``B_j``, computed the
  same way by both agents) and the strip between the two brake futures along ``n`` of width
  ``w``; each agent may use half of the spare width ``(w - r_i - r_j)^+``;
* agent ``i`` requires its whole future (this step, then braking),
  ``F_i(v) = [P_i, P_i + v (dt + |v| / (2 a_i))]``, to stay on its side:
  ``(n . v) (dt + |v| / (2 a_i)) <= beta_i``, ``beta_i = max_{x in B_i} n . (x - P_i) +
  (w - r_i - r_j)^+ / 2``.  For ``a_i = inf`` this is ``n . v <= (|d| - r_i - r_j)^+ / (2
  dt)``;
* obstacles: the same with the edge segment in place of ``B_j``, and the agent takes the
  whole spare width;
* **exact acceptance** (first-order agents): where agent ``i``'s proposal fails its half-plane
  against ``j``, the exact swept check ``E_ij`` on *both* proposals (canonical order: lower id
  first) may still vouch for the pair: ``min_{t in [0, dt]} |d + t w| >= (r_i + r_j)(1 -
  1e-12)``, or ``d . w >= 0`` for a pair that already overlaps; ``i`` then depends on ``j``
  keeping its proposal.  Obstacle edges keep the conservative rule.  The agents that keep
  their proposals are the largest set closed under the dependencies
  (:func:`orcaform.safety_protocol.accepted_set`); all others are projected;
* second order: ``|v - V_i| <= a_i dt`` and ``|v| <= max_speed``.  The set is not convex,
  so it is searched over a few speed caps ``sigma`` (each a 2-D linear program: RVO2's LP2
  in ``w = v - V_i`` on the acceleration disc, the cap as one half-plane); the braking
  velocity ``b_i`` satisfies every constraint by construction and is the fallback.

Three tiers, as in :mod:`orcaform.orca.api`:

* serial kernels: :func:`pair_constraint`, :func:`edge_constraint`, :func:`exact_pair`,
  :func:`solve_agent` (one agent), :func:`range_scan` (neighbours in the grid),
  :func:`_check_chunk` and :func:`_project_chunk` (a chunk of agents in grid order, writing
  into preallocated output);
* :func:`safety_driver`, callable from other numba code (inlined there): the cheap path for a
  few agents nobody near, else ``_driver``, one ``@njit(parallel=True)`` driver with a
  ``serial`` switch (no serial twin) in three phases: checks (parallel over chunks), the
  accepted set (serial), projection of the rejected agents (parallel);
* :func:`safe_velocities` and :class:`SafetyFilter`, which validate and call the driver.

The neighbour grid and the linear program are :mod:`orcaform.orca`'s (``neighbors``,
``lp``); this module knows nothing of formations.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import numba
import numpy as np
from numba import njit, prange
from numpy.typing import ArrayLike

from .config import INLINE_FLAGS, KERNEL_FLAGS, PARALLEL_FLAGS
from .errors import InputError
from .orca.api import _broadcast, _param_array, _scalar, _state_array
from .orca.lp import linear_program2
from .orca.neighbors import _bounding_box, _find_cell, build_grid_into, grid_work_size
from .orca.obstacle_lines import obstacle_edges_near
from .orca.obstacles import Obstacles
from .safety_protocol import accepted_set

__all__ = ["SafetyFilter", "safe_velocities", "safety_driver", "safety_work_size"]

# Agents per parallel work item (scratch allocated once per chunk).
_CHUNK = 64
# Below this many agents the driver runs its chunks serially.
_PARALLEL_MIN_AGENTS = 512
# Initial neighbour buffer per chunk (grown when an agent has more agents in reach).
_K = 24
# Speed caps tried by the second-order search (besides braking).
_N_CAPS = 4
# Relative tolerance (on the squared limits) of an accepted proposal: a proposal within
# rounding of max_speed or of the acceleration disc is not altered (ORCA's LP3 answers exceed
# max_speed by up to ~2e-12 relative).  Safe: the reach uses the proposal's own speed.
# Documented in docs/safety.md.
_LIMIT_TOL = 1e-9
# Relative margin by which the linear-program lines are tightened, so that the LP's answer
# (exact up to a few ulps) passes the exact check of the constraints it came from.
_MARGIN = 1e-13
# Reach slack (relative and absolute, m): neighbour searches reach a little farther than
# the proofs need, so that rounding at the border cannot drop a relevant neighbour.
_REACH_REL = 1e-9
_REACH_ABS = 1e-9

# Agents are kept this much (relative to r_i + r_j, or r_i for an edge) farther apart than
# touching, so that the rounding of the position update (~1e-14 m) never shows as an overlap.
_GAP_MARGIN = 1e-9
# The exact swept check accepts a pair whose swept distance stays >= (r_i + r_j)(1 - 1e-12):
# ORCA's own answers graze (touch to ~1e-16 within a step); the depth this allows cannot
# accumulate (docs/safety.md, "Exact acceptance").
_EXACT_TOL = 1e-12
# ... and where the pair starts apart the step must *end* at least (r_i + r_j)(1 + 1e-9)
# apart, the conservative rule's own margin, so that no recorded row shows an overlap (the
# rounding of the position update is ~1e-14 m; without it Circle records pairs 1e-14 m deep
# and Blocks 3e-12 m, which the collision metrics count).
_END_MARGIN = _GAP_MARGIN
# Dependency slots per agent (neighbours whose conservative check fails and whose exact check
# holds); an agent with more is projected, which is always safe.
_K_DEPS = 8
# Up to this many agents without obstacles the layer first tries the cheap path: all pairs
# checked for "nobody in anybody's reach" (O(n^2)), before building the grid (measured:
# docs/safety.md, "Cost").
_ALL_CLEAR_MAX = 64

# Rows of the float workspace (_FROWS, n); 0, 1 are the grid's sorted positions.
# Rows 2-12 are by sorted slot.
(_VX, _VY, _QX, _QY, _RAD, _SPEED, _ACC, _EX, _EY, _RHO, _RHO_OBST) = range(2, 13)
_FROWS = 13


# --------------------------------------------------------------------------- geometry
@njit(**KERNEL_FLAGS)
def brake_future(vx, vy, accel, time_step):
    """Braking velocity and the end of the brake future, relative to the position.

    Returns ``(bx, by, ex, ey)``: ``b = V (1 - a dt / |V|)^+`` (the next velocity when braking
    at ``a`` along ``V``), and ``e = b (dt + |b| / (2 a))``, so that every position of an
    agent that brakes from now on lies on the segment ``[P, P + e]``.  ``accel = inf`` (first
    order) gives ``b = e = 0``.
    """
    speed = math.sqrt(vx * vx + vy * vy)
    dv = accel * time_step
    if not speed > dv:
        return 0.0, 0.0, 0.0, 0.0
    f = 1.0 - dv / speed
    bx = vx * f
    by = vy * f
    k = time_step + (speed - dv) / (2.0 * accel)
    return bx, by, bx * k, by * k


@njit(**KERNEL_FLAGS)
def _clamp01(x):
    if x < 0.0:
        return 0.0
    if x > 1.0:
        return 1.0
    return x


@njit(**KERNEL_FLAGS)
def closest_points(p1x, p1y, d1x, d1y, p2x, p2y, d2x, d2y):
    """Closest points of the segments ``[p1, p1 + d1]`` and ``[p2, p2 + d2]``.

    Returns ``(s, t)``: the points are ``p1 + s d1`` and ``p2 + t d2``, ``s, t`` in [0, 1]
    (Ericson, *Real-Time Collision Detection*, 5.1.9; degenerate segments are points).
    """
    rx = p1x - p2x
    ry = p1y - p2y
    a = d1x * d1x + d1y * d1y
    e = d2x * d2x + d2y * d2y
    f = d2x * rx + d2y * ry
    if a == 0.0 and e == 0.0:
        return 0.0, 0.0
    if a == 0.0:
        return 0.0, _clamp01(f / e)
    c = d1x * rx + d1y * ry
    if e == 0.0:
        return _clamp01(-c / a), 0.0
    b = d1x * d2x + d1y * d2y
    denom = a * e - b * b
    s = _clamp01((b * f - c * e) / denom) if denom > 0.0 else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        return _clamp01(-c / a), 0.0
    if t > 1.0:
        return _clamp01((b - c) / a), 1.0
    return s, t


@njit(**KERNEL_FLAGS)
def _crosses(ax, ay, dx, dy, bx, by, ex, ey):
    """True when the segments ``[a, a + d]`` and ``[b, b + e]`` properly cross (then their
    closest points coincide and give no direction; rounding would give an arbitrary one)."""
    o1 = dx * (by - ay) - dy * (bx - ax)
    o2 = dx * (by + ey - ay) - dy * (bx + ex - ax)
    o3 = ex * (ay - by) - ey * (ax - bx)
    o4 = ex * (ay + dy - by) - ey * (ax + dx - bx)
    return o1 * o2 < 0.0 and o3 * o4 < 0.0


@njit(**KERNEL_FLAGS)
def pair_constraint(px, py, ex, ey, rad, qx, qy, fx, fy, other_rad, self_first):
    """Agent A's half of the constraint of the pair (A, B).

    ``A`` is at ``p`` with brake future ``[p, p + e]``, ``B`` at ``q`` with ``[q, q + f]``.
    The direction ``n`` and the strip width are computed in a canonical order
    (``self_first``: A is the pair's first agent, by agent id), so that both agents of a
    pair get exactly opposite directions and the same width.

    Returns
    -------
    ok : bool
        False when there is no direction (the agents coincide and neither moves): no line.
    nx, ny : float
        Unit direction from A toward B.
    beta : float
        A requires ``(n . v) (dt + |v| / (2 a)) <= beta`` (``beta >= 0``).
    """
    if self_first:
        ax, ay, aex, aey = px, py, ex, ey
        bx, by, bex, bey = qx, qy, fx, fy
    else:
        ax, ay, aex, aey = qx, qy, fx, fy
        bx, by, bex, bey = px, py, ex, ey
    # Everything relative to the first agent's position.
    dx = bx - ax
    dy = by - ay
    if aex == 0.0 and aey == 0.0 and bex == 0.0 and bey == 0.0:
        # Both brake futures are points (first order, or agents at rest).
        cx = dx
        cy = dy
    else:
        s, t = closest_points(0.0, 0.0, aex, aey, dx, dy, bex, bey)
        cx = (dx + t * bex) - s * aex
        cy = (dy + t * bey) - s * aey
        if _crosses(0.0, 0.0, aex, aey, dx, dy, bex, bey):
            cx = 0.0
            cy = 0.0
    norm = math.sqrt(cx * cx + cy * cy)
    if not norm > 0.0:
        # The brake futures meet: fall back on the line of sight.
        cx = dx
        cy = dy
        norm = math.sqrt(cx * cx + cy * cy)
        if not norm > 0.0:
            return False, 0.0, 0.0, 0.0
    nx = cx / norm
    ny = cy / norm
    # Strip along n: first agent's future below h_a, second's above h_b.
    h_a = max(0.0, nx * aex + ny * aey)
    h_b = min(nx * dx + ny * dy, nx * (dx + bex) + ny * (dy + bey))
    spare = max((h_b - h_a) - (rad + other_rad) * (1.0 + _GAP_MARGIN), 0.0)
    if self_first:
        return True, nx, ny, h_a + 0.5 * spare
    # (For B the strip bound is measured from B's own position, along -n.)
    own = max(0.0, -(nx * ex + ny * ey))
    return True, -nx, -ny, own + 0.5 * spare


@njit(**KERNEL_FLAGS)
def edge_constraint(px, py, ex, ey, rad, ax, ay, bx, by):
    """An agent's constraint against the obstacle edge ``[a, b]`` (it takes the whole spare
    width).  Same returns as :func:`pair_constraint`."""
    ux = ax - px
    uy = ay - py
    s, t = closest_points(0.0, 0.0, ex, ey, ux, uy, bx - ax, by - ay)
    cx = (ux + t * (bx - ax)) - s * ex
    cy = (uy + t * (by - ay)) - s * ey
    norm = math.sqrt(cx * cx + cy * cy)
    if _crosses(0.0, 0.0, ex, ey, ux, uy, bx - ax, by - ay):
        norm = 0.0
    if not norm > 0.0:
        # The brake future touches the edge: nearest point of the edge to the agent.
        _, t0 = closest_points(0.0, 0.0, 0.0, 0.0, ux, uy, bx - ax, by - ay)
        cx = ux + t0 * (bx - ax)
        cy = uy + t0 * (by - ay)
        norm = math.sqrt(cx * cx + cy * cy)
        if not norm > 0.0:
            return False, 0.0, 0.0, 0.0
    nx = cx / norm
    ny = cy / norm
    h_a = max(0.0, nx * ex + ny * ey)
    h_b = min(nx * ux + ny * uy, nx * (bx - px) + ny * (by - py))
    spare = max((h_b - h_a) - rad * (1.0 + _GAP_MARGIN), 0.0)
    return True, nx, ny, h_a + spare


# --------------------------------------------------------------------------- one agent
@njit(**KERNEL_FLAGS)
def _violation(cons, n_cons, vx, vy, k):
    """Largest ``(n . v) k - beta`` over the constraints (``k = dt + |v| / (2a)``)."""
    worst = -np.inf
    for c in range(n_cons):
        g = (cons[c, 0] * vx + cons[c, 1] * vy) * k - cons[c, 2]
        if g > worst:
            worst = g
    return worst


@njit(**KERNEL_FLAGS)
def _feasible(cons, n_cons, vx, vy, accel, time_step):
    k = time_step
    if accel < np.inf:
        k = time_step + math.sqrt(vx * vx + vy * vy) / (2.0 * accel)
    for c in range(n_cons):
        if (cons[c, 0] * vx + cons[c, 1] * vy) * k > cons[c, 2]:
            return False
    return True


@njit(**KERNEL_FLAGS)
def _push(lines, k, ux, uy, h):
    """Half-plane ``u . x <= h`` as an LP line (allowed side left of the direction)."""
    lines[k, 0] = ux * h
    lines[k, 1] = uy * h
    lines[k, 2] = -uy
    lines[k, 3] = ux
    return k + 1


@njit(**KERNEL_FLAGS)
def _inside(lines, n_lines, radius, x, y, tol):
    if x * x + y * y > (radius + tol) * (radius + tol):
        return False
    for k in range(n_lines):
        if lines[k, 2] * (lines[k, 1] - y) - lines[k, 3] * (lines[k, 0] - x) > tol:
            return False
    return True


@njit(**KERNEL_FLAGS)
def closest_enumerated(lines, n_lines, radius, opt_x, opt_y):
    """Closest point to ``opt`` in the disc of ``radius`` and the LP half-planes, found by
    enumerating the candidate vertices (``opt`` clamped to the disc, its projection on each
    line, line-circle and line-line intersections); O(L^3).

    The fallback when RVO2's LP2 gives up (it treats lines within 1e-5 rad as parallel and
    may then report a non-empty set as empty).  Returns ``(ok, x, y)``; ``ok`` is False when
    the set is empty (up to ``1e-14`` relative).
    """
    tol = 1e-14 * (radius + abs(opt_x) + abs(opt_y) + 1.0)
    best = np.inf
    bx = 0.0
    by = 0.0
    found = False
    r_o = math.sqrt(opt_x * opt_x + opt_y * opt_y)
    cx = opt_x
    cy = opt_y
    if r_o > radius:
        cx = opt_x * (radius / r_o)
        cy = opt_y * (radius / r_o)
    for k in range(-1, n_lines):
        for j in range(k, n_lines):
            # (k, j) = (-1, -1): the clamped optimum; (k, k): projection on line k and its
            # circle intersections; (k, j): intersection of lines k and j.
            n_c = 0
            xs = np.empty(3)
            ys = np.empty(3)
            if k == -1 and j == -1:
                xs[0] = cx
                ys[0] = cy
                n_c = 1
            elif k == -1:
                continue
            else:
                ux = lines[k, 3]
                uy = -lines[k, 2]
                h = ux * lines[k, 0] + uy * lines[k, 1]
                if j == k:
                    t = ux * opt_x + uy * opt_y - h
                    xs[0] = opt_x - t * ux
                    ys[0] = opt_y - t * uy
                    disc = radius * radius - h * h
                    n_c = 1
                    if disc >= 0.0:
                        root = math.sqrt(disc)
                        xs[1] = h * ux - root * uy
                        ys[1] = h * uy + root * ux
                        xs[2] = h * ux + root * uy
                        ys[2] = h * uy - root * ux
                        n_c = 3
                else:
                    vx = lines[j, 3]
                    vy = -lines[j, 2]
                    g = vx * lines[j, 0] + vy * lines[j, 1]
                    det = ux * vy - uy * vx
                    if abs(det) <= 1e-12:
                        continue
                    xs[0] = (h * vy - uy * g) / det
                    ys[0] = (ux * g - h * vx) / det
                    n_c = 1
            for c in range(n_c):
                x = xs[c]
                y = ys[c]
                if not _inside(lines, n_lines, radius, x, y, tol):
                    continue
                d = (x - opt_x) * (x - opt_x) + (y - opt_y) * (y - opt_y)
                if d < best:
                    best = d
                    bx = x
                    by = y
                    found = True
    return found, bx, by


@njit(**KERNEL_FLAGS)
def _solve(lines, n_lines, radius, opt_x, opt_y):
    """LP2 (closest point), or the enumeration when LP2 gives up."""
    fail, x, y = linear_program2(lines, n_lines, radius, opt_x, opt_y, False)
    if fail >= n_lines:
        return True, x, y
    return closest_enumerated(lines, n_lines, radius, opt_x, opt_y)


@njit(**KERNEL_FLAGS)
def solve_agent(cons, n_cons, vx, vy, qx, qy, speed, accel, time_step, lines):
    """Final velocity of one agent from its constraints.

    Parameters
    ----------
    cons : (>= n_cons, 3) float64
        Rows ``(n_x, n_y, beta)``: the agent requires ``(n . v) (dt + |v| / (2a)) <= beta``.
    vx, vy : float
        Current velocity ``V`` (m/s).
    qx, qy : float
        Proposed velocity (m/s).
    speed, accel, time_step : float
        ``max_speed`` (m/s), ``max_accel`` (m/s^2, ``inf`` = first order), ``dt`` (s).
    lines : (>= n_cons + 1, 4) float64
        Scratch for the linear program.

    Returns
    -------
    changed : bool
        False when the proposal is returned untouched.
    x, y : float
        The final velocity.
    """
    first = not accel < np.inf
    # ---- the proposal, if it is admissible (bit for bit untouched)
    q_sq = qx * qx + qy * qy
    ok = q_sq <= speed * speed * (1.0 + _LIMIT_TOL)
    if ok and not first:
        wx = qx - vx
        wy = qy - vy
        lim = accel * time_step
        ok = wx * wx + wy * wy <= lim * lim * (1.0 + _LIMIT_TOL)
    if ok and _feasible(cons, n_cons, qx, qy, accel, time_step):
        return False, qx, qy

    if first:
        # ---- first order: closest point to the proposal in the speed disc and half-planes
        # n . v <= beta / dt (all contain v = 0).
        inv_dt = 1.0 / time_step
        n_lines = 0
        for c in range(n_cons):
            h = cons[c, 2] * inv_dt
            n_lines = _push(lines, n_lines, cons[c, 0], cons[c, 1],
                            h - _MARGIN * (h + speed))
        ok, x, y = _solve(lines, n_lines, speed, qx, qy)
        if ok and _feasible(cons, n_cons, x, y, accel, time_step):
            return True, x, y
        # The tightened set is empty (zero width: squeezed between touching neighbours):
        # v = 0 satisfies every constraint exactly.
        return True, 0.0, 0.0

    # ---- second order
    bx, by, _, _ = brake_future(vx, vy, accel, time_step)
    v_len = math.sqrt(vx * vx + vy * vy)
    b_len = math.sqrt(bx * bx + by * by)
    lim = accel * time_step
    cap_max = min(speed, v_len + lim)
    best_d = np.inf
    best_x = bx
    best_y = by
    if cap_max > b_len:
        for j in range(_N_CAPS, 0, -1):
            cap = b_len + (cap_max - b_len) * j / _N_CAPS
            if j == _N_CAPS:
                cap = cap_max
            k = time_step + cap / (2.0 * accel)
            inv_k = 1.0 / k
            n_lines = 0
            if cap < lim - v_len:
                # The speed disc lies inside the acceleration disc: solve in v, disc = cap.
                for c in range(n_cons):
                    h = cons[c, 2] * inv_k
                    n_lines = _push(lines, n_lines, cons[c, 0], cons[c, 1],
                                    h - _MARGIN * (h + cap))
                ok, x, y = _solve(lines, n_lines, cap, qx, qy)
            else:
                # Solve in w = v - V on the acceleration disc; the cap |v| <= cap as the
                # radical line of the two circles: with |w| <= a dt it implies |v| <= cap.
                scale = v_len + lim + cap
                if cap < v_len + lim:
                    ux = vx / v_len
                    uy = vy / v_len
                    h = (cap * cap - v_len * v_len - lim * lim) / (2.0 * v_len)
                    n_lines = _push(lines, n_lines, ux, uy, h - _MARGIN * scale)
                for c in range(n_cons):
                    h = cons[c, 2] * inv_k - (cons[c, 0] * vx + cons[c, 1] * vy)
                    n_lines = _push(lines, n_lines, cons[c, 0], cons[c, 1],
                                    h - _MARGIN * (abs(h) + scale))
                ok, wx, wy = _solve(lines, n_lines, lim, qx - vx, qy - vy)
                x = vx + wx
                y = vy + wy
            if not ok:
                continue
            if not _feasible(cons, n_cons, x, y, accel, time_step):
                continue
            dist = (x - qx) * (x - qx) + (y - qy) * (y - qy)
            if dist < best_d:
                best_d = dist
                best_x = x
                best_y = y
    return True, best_x, best_y


# --------------------------------------------------------------------------- exact checks
@njit(**KERNEL_FLAGS)
def exact_pair(ax, ay, aqx, aqy, bx, by, bqx, bqy, rad_sum, time_step):
    """The exact swept check ``E`` of a pair of first-order agents on their two proposals.

    Call it in the pair's canonical order (agent ``a`` the lower id), so that both agents get
    the same answer bit for bit.  With ``d = P_b - P_a``, ``w = v_b - v_a``, ``R = rad_sum``:
    if ``|d| >= R`` it holds when ``min_{t in [0, dt]} |d + t w| >= R (1 - 1e-12)`` and the
    step ends ``|d + dt w| >= R (1 + 1e-9)`` apart (the conservative rule's margin); if the
    agents already overlap (``|d| < R``) it holds when ``d . w >= 0`` (the distance, convex in
    ``t``, does not decrease over the step).  Squared distances throughout.
    """
    dx = bx - ax
    dy = by - ay
    wx = bqx - aqx
    wy = bqy - aqy
    dw = dx * wx + dy * wy
    if dx * dx + dy * dy < rad_sum * rad_sum:
        return dw >= 0.0
    ww = wx * wx + wy * wy
    t = 0.0
    if ww > 0.0:
        t = -dw / ww
        if t < 0.0:
            t = 0.0
        elif t > time_step:
            t = time_step
    mx = dx + t * wx
    my = dy + t * wy
    low = rad_sum * (1.0 - _EXACT_TOL)
    if not mx * mx + my * my >= low * low:
        return False
    # The step's end keeps the conservative rule's margin (see _END_MARGIN).
    ex = dx + time_step * wx
    ey = dy + time_step * wy
    end = rad_sum * (1.0 + _END_MARGIN)
    return ex * ex + ey * ey >= end * end


# --------------------------------------------------------------------------- the crowd
@njit(**KERNEL_FLAGS)
def safety_work_size(n):
    """Length of the int64 workspace :func:`safety_driver` needs for ``n`` agents (its float
    workspace is ``(13, n)``)."""
    # grid | rejected slots (n) | n_deps (n) | deps (n, _K_DEPS) | accepted_set's work
    return grid_work_size(n) + 2 * n + n * _K_DEPS + (2 * n + 1 + n * _K_DEPS)


@njit(**KERNEL_FLAGS)
def _setup(positions, velocities, proposals, radius, max_speed, max_accel, time_step,
           iwork, fwork):
    """Reaches, the grid, and the agent data in grid order (serial, O(n))."""
    n = positions.shape[0]
    g = grid_work_size(n)
    visit = iwork[g:g + n]
    n_deps = iwork[g + n:g + 2 * n]
    deps = iwork[g + 2 * n:g + 2 * n + n * _K_DEPS].reshape((n, _K_DEPS))
    pwork = iwork[g + 2 * n + n * _K_DEPS:]
    # Pass 1 (by id, sequential): the largest reach without the global term, and the largest
    # radius plus brake-future length (the global term: it bounds the reach any agent needs).
    big = 0.0
    base_max = 0.0
    for i in range(n):
        b_i, _, _, _, e_len = _reach(velocities[i, 0], velocities[i, 1], proposals[i, 0],
                                     proposals[i, 1], radius[i], max_speed[i], max_accel[i],
                                     time_step)
        big = max(big, radius[i] + e_len)
        base_max = max(base_max, b_i)
    # Cells as large as the largest reach: every agent's neighbours lie in the 3 x 3 cells
    # around it (range_scan).
    h = (base_max + big) * (1.0 + _REACH_REL) + _REACH_ABS
    x0, x1, y0, y1 = _bounding_box(positions)
    h = max(h, max(x1 - x0, y1 - y0) / 2.0**30)
    order, sx, sy, scx, scy, cell_start, _, iparams, table = build_grid_into(
        positions, h, iwork, fwork
    )
    # Pass 2 (by sorted slot): the agent data in grid order (the reach recomputed from it:
    # cheaper than storing it by id and gathering it).
    sv = fwork
    for s in range(n):
        i = order[s]
        vx = velocities[i, 0]
        vy = velocities[i, 1]
        qx = proposals[i, 0]
        qy = proposals[i, 1]
        r = radius[i]
        sp = max_speed[i]
        acc = max_accel[i]
        b_i, bo_i, ex, ey, _ = _reach(vx, vy, qx, qy, r, sp, acc, time_step)
        sv[_VX, s] = vx
        sv[_VY, s] = vy
        sv[_QX, s] = qx
        sv[_QY, s] = qy
        sv[_RAD, s] = r
        sv[_SPEED, s] = sp
        sv[_ACC, s] = acc
        sv[_EX, s] = ex
        sv[_EY, s] = ey
        sv[_RHO, s] = (b_i + big) * (1.0 + _REACH_REL) + _REACH_ABS
        sv[_RHO_OBST, s] = bo_i * (1.0 + _REACH_REL) + _REACH_ABS
    return (order, sx, sy, scx, scy, cell_start, iparams, table, visit, n_deps, deps, pwork,
            sv)


@njit(**KERNEL_FLAGS)
def _reach(vx, vy, qx, qy, radius, max_speed, max_accel, time_step):
    """An agent's search ranges before the global term and slack: ``(r + 2 ell + |B|,
    r + ell + |B|, ex, ey, |B|)`` (``e`` the brake-future end, relative).

    ``ell`` bounds the length of any future ``F(v)`` the filter can return; a neighbour whose
    brake future is farther than ``r_i + r_j + 2 ell`` from ``B`` cannot constrain the agent
    (docs/safety.md, "reach").
    """
    q_sq = qx * qx + qy * qy
    if not max_accel < np.inf:
        # first order: B is a point, |v| <= max(max_speed, |proposal|)
        s = max_speed if q_sq <= max_speed * max_speed else math.sqrt(q_sq)
        ell = s * (1.0 + _LIMIT_TOL) * time_step
        return radius + 2.0 * ell, radius + ell, 0.0, 0.0, 0.0
    bx, by, ex, ey = brake_future(vx, vy, max_accel, time_step)
    s = min(max_speed, math.sqrt(vx * vx + vy * vy) + max_accel * time_step)
    s = max(s, math.sqrt(bx * bx + by * by), math.sqrt(q_sq)) * (1.0 + _LIMIT_TOL)
    ell = s * (time_step + s / (2.0 * max_accel))
    e_len = math.sqrt(ex * ex + ey * ey)
    return radius + 2.0 * ell + e_len, radius + ell + e_len, ex, ey, e_len


@njit(**INLINE_FLAGS)
def range_scan(s, range_sq, sx, sy, scx, scy, cell_start, iparams, table, slots, k_max):
    """Sorted slots of all agents strictly within ``sqrt(range_sq)`` of slot ``s`` (itself
    excluded), in the grid of :func:`orcaform.orca.neighbors.build_grid_into`; the cell size
    must be at least the range, so the 3 x 3 cells around the agent hold them all.

    Writes up to ``k_max`` of them into ``slots`` and returns how many there are (which may
    exceed ``k_max``: then call again with a larger buffer).
    """
    nx = iparams[0]
    ny = iparams[1]
    hashed = iparams[2] != 0
    qx = sx[s]
    qy = sy[s]
    cx = scx[s]
    cy = scy[s]
    count = 0
    for gy in range(max(cy - 1, 0), min(cy + 2, ny)):
        for gx in range(max(cx - 1, 0), min(cx + 2, nx)):
            if hashed:
                b = _find_cell(gx, gy, table)
                if b < 0:
                    continue
            else:
                b = gy * nx + gx
            for t in range(cell_start[b], cell_start[b + 1]):
                if t == s:
                    continue
                dx = qx - sx[t]
                dy = qy - sy[t]
                if dx * dx + dy * dy < range_sq:
                    if count < k_max:
                        slots[count] = t
                    count += 1
    return count


@njit(**KERNEL_FLAGS)
def _own_limits_fail(qx, qy, vx, vy, speed, accel, time_step):
    """True when a proposal ``q`` breaks its speed (or, from ``V``, acceleration) limit beyond
    the documented rounding tolerance."""
    if qx * qx + qy * qy > speed * speed * (1.0 + _LIMIT_TOL):
        return True
    if accel < np.inf:
        lim = accel * time_step
        return (qx - vx) ** 2 + (qy - vy) ** 2 > lim * lim * (1.0 + _LIMIT_TOL)
    return False


@njit(**INLINE_FLAGS)
def _all_clear(positions, velocities, proposals, radius, max_speed, max_accel, time_step,
               reach):
    """The cheap path for a few agents and no obstacles: True when every proposal keeps its
    own limits and no agent has another within its reach (then every check passes and the
    layer changes nothing).  All pairs, ``O(n^2)``; ``reach`` (n,) is scratch."""
    n = positions.shape[0]
    big = 0.0
    for i in range(n):
        qx = proposals[i, 0]
        qy = proposals[i, 1]
        vx = velocities[i, 0]
        vy = velocities[i, 1]
        if _own_limits_fail(qx, qy, vx, vy, max_speed[i], max_accel[i], time_step):
            return False
        b_i, _, _, _, e_len = _reach(vx, vy, qx, qy, radius[i], max_speed[i], max_accel[i],
                                     time_step)
        big = max(big, radius[i] + e_len)
        reach[i] = b_i
    for i in range(n):
        reach[i] = (reach[i] + big) * (1.0 + _REACH_REL) + _REACH_ABS
    for i in range(n):
        for j in range(i + 1, n):
            dx = positions[i, 0] - positions[j, 0]
            dy = positions[i, 1] - positions[j, 1]
            d_sq = dx * dx + dy * dy
            rho = max(reach[i], reach[j])
            if d_sq < rho * rho:
                return False
    return True


@njit(**KERNEL_FLAGS)
def _check_chunk(c, time_step, order, sx, sy, scx, scy, cell_start, iparams, table, sv,
                 ob_point, ob_next, ob_tree_vertex, ob_tree_left, ob_tree_right, ok, deps,
                 n_deps, out):
    """Check phase for the sorted slots ``c * _CHUNK .. (c + 1) * _CHUNK - 1``.

    Per agent ``i`` (by id): ``out[i]`` = its proposal, ``ok[i]`` and its dependencies
    ``deps[i, :n_deps[i]]`` (agent ids): for each neighbour whose conservative check ``C_ij``
    fails, the exact check ``E_ij`` on the two proposals (first-order pairs only) either
    holds (``i`` depends on ``j``) or not (``ok[i] = False``); an obstacle edge whose
    conservative check fails makes ``i`` not ok, and so do broken own limits.
    Nothing is solved here.
    """
    n = order.shape[0]
    m = ob_point.shape[0]
    s0 = c * _CHUNK
    s1 = min(n, s0 + _CHUNK)
    nbr = np.empty(_K, dtype=np.int64)
    ob_dist = np.empty(max(m, 1))
    ob_id = np.empty(max(m, 1), dtype=np.int64)
    ob_stack = np.empty(m + 1, dtype=np.int64)
    for s in range(s0, s1):
        i = order[s]
        qx = sv[_QX, s]
        qy = sv[_QY, s]
        out[i, 0] = qx
        out[i, 1] = qy
        n_deps[i] = 0
        if _own_limits_fail(qx, qy, sv[_VX, s], sv[_VY, s], sv[_SPEED, s], sv[_ACC, s],
                            time_step):
            ok[i] = False
            continue
        px = sx[s]
        py = sy[s]
        ex = sv[_EX, s]
        ey = sv[_EY, s]
        rad = sv[_RAD, s]
        accel = sv[_ACC, s]
        first = not accel < np.inf
        k_q = time_step
        if not first:
            k_q = time_step + math.sqrt(qx * qx + qy * qy) / (2.0 * accel)
        r_sq = sv[_RHO, s] * sv[_RHO, s]
        k_n = range_scan(s, r_sq, sx, sy, scx, scy, cell_start, iparams, table, nbr,
                         nbr.shape[0])
        if k_n > nbr.shape[0]:
            # More agents in reach than the buffer holds: grow it and scan again.
            nbr = np.empty(k_n, dtype=np.int64)
            range_scan(s, r_sq, sx, sy, scx, scy, cell_start, iparams, table, nbr, k_n)
        good = True
        nd = 0
        k = 0
        while good and k < k_n:
            t = nbr[k]
            k += 1
            j = order[t]
            fine, nx, ny, beta = pair_constraint(
                px, py, ex, ey, rad, sx[t], sy[t], sv[_EX, t], sv[_EY, t], sv[_RAD, t], i < j,
            )
            if not fine or (nx * qx + ny * qy) * k_q <= beta:
                continue
            # C_ij fails: the exact check on both proposals (first-order pairs), canonical
            # order (lower id first).
            holds = False
            if not (first and not sv[_ACC, t] < np.inf):
                pass
            elif i < j:
                holds = exact_pair(px, py, qx, qy, sx[t], sy[t], sv[_QX, t], sv[_QY, t],
                                   rad + sv[_RAD, t], time_step)
            else:
                holds = exact_pair(sx[t], sy[t], sv[_QX, t], sv[_QY, t], px, py, qx, qy,
                                   sv[_RAD, t] + rad, time_step)
            if not holds or nd == _K_DEPS:
                good = False
            else:
                deps[i, nd] = j
                nd += 1
        if good and m > 0:
            r_o = sv[_RHO_OBST, s]
            k_o = obstacle_edges_near(px, py, r_o * r_o, ob_point, ob_next, ob_tree_vertex,
                                      ob_tree_left, ob_tree_right, ob_dist, ob_id, ob_stack)
            k = 0
            while good and k < k_o:
                o1 = ob_id[k]
                o2 = ob_next[o1]
                k += 1
                fine, nx, ny, beta = edge_constraint(
                    px, py, ex, ey, rad, ob_point[o1, 0], ob_point[o1, 1], ob_point[o2, 0],
                    ob_point[o2, 1],
                )
                if fine and (nx * qx + ny * qy) * k_q > beta:
                    # (obstacles: the conservative rule only; docs/safety.md says why)
                    good = False
        ok[i] = good
        n_deps[i] = nd


@njit(**KERNEL_FLAGS)
def _sort_by_position(slots, k, sx, sy):
    """Insertion-sort ``slots[:k]`` by position (x, then y, then slot): the projection's
    constraint order, and so its rounding, then depends on where the neighbours are, not on
    their ids (the grid keeps agents of one cell in id order)."""
    for a in range(1, k):
        t = slots[a]
        x = sx[t]
        y = sy[t]
        b = a - 1
        while b >= 0:
            u = slots[b]
            if sx[u] < x or (sx[u] == x and (sy[u] < y or (sy[u] == y and u < t))):
                break
            slots[b + 1] = u
            b -= 1
        slots[b + 1] = t


@njit(**KERNEL_FLAGS)
def _project_chunk(c, n_rej, visit, time_step, order, sx, sy, scx, scy, cell_start, iparams,
                   table, sv, ob_point, ob_next, ob_tree_vertex, ob_tree_left, ob_tree_right,
                   out, changed):
    """Projection phase for the rejected agents in sorted slots ``visit[c * _CHUNK:(c + 1) *
    _CHUNK]`` (``visit[:n_rej]``): all their conservative constraints, then the closest
    admissible velocity into ``out[i]`` and ``changed[i]``."""
    m = ob_point.shape[0]
    v0 = c * _CHUNK
    v1 = min(n_rej, v0 + _CHUNK)
    nbr = np.empty(_K, dtype=np.int64)
    cons = np.empty((_K + m, 3))
    lines = np.empty((_K + m + 1, 4))
    ob_dist = np.empty(max(m, 1))
    ob_id = np.empty(max(m, 1), dtype=np.int64)
    ob_stack = np.empty(m + 1, dtype=np.int64)
    for v in range(v0, v1):
        s = visit[v]
        i = order[s]
        px = sx[s]
        py = sy[s]
        ex = sv[_EX, s]
        ey = sv[_EY, s]
        rad = sv[_RAD, s]
        r_sq = sv[_RHO, s] * sv[_RHO, s]
        k_n = range_scan(s, r_sq, sx, sy, scx, scy, cell_start, iparams, table, nbr,
                         nbr.shape[0])
        if k_n > nbr.shape[0]:
            nbr = np.empty(k_n, dtype=np.int64)
            cons = np.empty((k_n + m, 3))
            lines = np.empty((k_n + m + 1, 4))
            range_scan(s, r_sq, sx, sy, scx, scy, cell_start, iparams, table, nbr, k_n)
        _sort_by_position(nbr, k_n, sx, sy)
        n_cons = 0
        for k in range(k_n):
            t = nbr[k]
            fine, nx, ny, beta = pair_constraint(
                px, py, ex, ey, rad, sx[t], sy[t], sv[_EX, t], sv[_EY, t], sv[_RAD, t],
                i < order[t],
            )
            if fine:
                cons[n_cons, 0] = nx
                cons[n_cons, 1] = ny
                cons[n_cons, 2] = beta
                n_cons += 1
        if m > 0:
            r_o = sv[_RHO_OBST, s]
            k_o = obstacle_edges_near(px, py, r_o * r_o, ob_point, ob_next, ob_tree_vertex,
                                      ob_tree_left, ob_tree_right, ob_dist, ob_id, ob_stack)
            for k in range(k_o):
                o1 = ob_id[k]
                o2 = ob_next[o1]
                fine, nx, ny, beta = edge_constraint(
                    px, py, ex, ey, rad, ob_point[o1, 0], ob_point[o1, 1], ob_point[o2, 0],
                    ob_point[o2, 1],
                )
                if fine:
                    cons[n_cons, 0] = nx
                    cons[n_cons, 1] = ny
                    cons[n_cons, 2] = beta
                    n_cons += 1
        ch, x, y = solve_agent(cons, n_cons, sv[_VX, s], sv[_VY, s], sv[_QX, s], sv[_QY, s],
                               sv[_SPEED, s], sv[_ACC, s], time_step, lines)
        out[i, 0] = x
        out[i, 1] = y
        changed[i] = ch


@njit(**INLINE_FLAGS)
def safety_driver(positions, velocities, proposals, radius, max_speed, max_accel, time_step,
                  ob_point, ob_next, ob_tree_vertex, ob_tree_left, ob_tree_right, serial,
                  out, changed, iwork, fwork):
    """The safety layer for all agents (callable from numba code).

    Three phases (:func:`_driver`): the checks (parallel over chunks of agents in grid order:
    own limits, conservative checks, exact checks where those fail, dependencies), the
    accepted set (:func:`orcaform.safety_protocol.accepted_set`, serial) and the projection of
    the rejected agents (parallel over chunks of them).  This entry is inlined into its
    caller and first tries the cheap path for a few agents without obstacles
    (:func:`_all_clear`): a compiled call that passes a dozen arrays costs a few hundred
    nanoseconds, as much as the whole check of four agents.

    Parameters
    ----------
    positions, velocities, proposals : (n, 2) float64, C-contiguous
        ``P``, current velocities ``V`` and the avoidance method's proposals ``v``.
    radius, max_speed, max_accel : (n,) float64
        Validated (radius > 0, max_speed >= 0, max_accel > 0 or ``inf`` = first order).
    time_step : float
        ``dt`` (s), > 0.
    ob_point, ob_next, ob_tree_vertex, ob_tree_left, ob_tree_right
        From :class:`orcaform.orca.Obstacles` (``point, next, tree_vertex, tree_left,
        tree_right``; zero-length arrays for none).
    serial : bool
        Run the chunks in a plain loop (small crowds, one thread) instead of ``prange``.
    out : (n, 2) float64
        Output: final velocities (``out[i] == proposals[i]`` bit for bit when accepted).
    changed : (n,) bool
        Output: True where the filter altered the proposal.
    iwork : (>= safety_work_size(n),) int64
    fwork : (13, n) float64
        Scratch, overwritten.
    """
    n = positions.shape[0]
    if n == 0:
        return
    if n <= _ALL_CLEAR_MAX and ob_point.shape[0] == 0 and _all_clear(
            positions, velocities, proposals, radius, max_speed, max_accel, time_step,
            fwork[_RHO]):
        for i in range(n):
            out[i, 0] = proposals[i, 0]
            out[i, 1] = proposals[i, 1]
            changed[i] = False
        return
    _driver(positions, velocities, proposals, radius, max_speed, max_accel, time_step,
            ob_point, ob_next, ob_tree_vertex, ob_tree_left, ob_tree_right, serial, out,
            changed, iwork, fwork)


@njit(**PARALLEL_FLAGS)
def _driver(positions, velocities, proposals, radius, max_speed, max_accel, time_step,
            ob_point, ob_next, ob_tree_vertex, ob_tree_left, ob_tree_right, serial, out,
            changed, iwork, fwork):
    """The three phases of :func:`safety_driver` (same arguments; ``n > 0``)."""
    n = positions.shape[0]
    (order, sx, sy, scx, scy, cell_start, iparams, table, visit, n_deps, deps, pwork,
     sv) = _setup(positions, velocities, proposals, radius, max_speed, max_accel, time_step,
                  iwork, fwork)
    ok = np.empty(n, dtype=np.bool_)
    n_chunks = (n + _CHUNK - 1) // _CHUNK
    if serial:
        for c in range(n_chunks):
            _check_chunk(c, time_step, order, sx, sy, scx, scy, cell_start, iparams, table, sv,
                         ob_point, ob_next, ob_tree_vertex, ob_tree_left, ob_tree_right, ok,
                         deps, n_deps, out)
    else:
        for c in prange(n_chunks):
            _check_chunk(c, time_step, order, sx, sy, scx, scy, cell_start, iparams, table, sv,
                         ob_point, ob_next, ob_tree_vertex, ob_tree_left, ob_tree_right, ok,
                         deps, n_deps, out)
    # The cheap path: every agent passed its checks without needing a neighbour.
    quiet = True
    for i in range(n):
        changed[i] = False
        if not ok[i] or n_deps[i] != 0:
            quiet = False
    if quiet:
        return
    accepted = np.empty(n, dtype=np.bool_)
    accepted_set(ok, deps, n_deps, accepted, pwork)
    n_rej = 0
    for s in range(n):
        if not accepted[order[s]]:
            visit[n_rej] = s
            n_rej += 1
    if n_rej == 0:
        return
    r_chunks = (n_rej + _CHUNK - 1) // _CHUNK
    if serial or r_chunks == 1:
        for c in range(r_chunks):
            _project_chunk(c, n_rej, visit, time_step, order, sx, sy, scx, scy, cell_start,
                           iparams, table, sv, ob_point, ob_next, ob_tree_vertex,
                           ob_tree_left, ob_tree_right, out, changed)
    else:
        for c in prange(r_chunks):
            _project_chunk(c, n_rej, visit, time_step, order, sx, sy, scx, scy, cell_start,
                           iparams, table, sv, ob_point, ob_next, ob_tree_vertex,
                           ob_tree_left, ob_tree_right, out, changed)


# --------------------------------------------------------------------------- Python tier
_WORK = threading.local()
_EMPTY = Obstacles.empty()


def _workspace(n: int) -> tuple[np.ndarray, np.ndarray]:
    """This thread's scratch for the driver, reused while ``n`` stays the same."""
    work = getattr(_WORK, "arrays", None)
    if work is None or work[1].shape[1] != n:
        work = (np.empty(int(safety_work_size(n)), dtype=np.int64), np.empty((_FROWS, n)))
        _WORK.arrays = work
    return work


def _accel_array(value: Any, n: int) -> np.ndarray:
    """``max_accel``: None (first order), a scalar or (n,), each > 0 or ``inf``."""
    if value is None:
        return _broadcast(np.array([np.inf]), n)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"max_accel must be a real scalar or an array of shape ({n},), got "
                         f"{value!r} ({exc})") from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    elif arr.shape != (n,):
        raise InputError(f"max_accel must be a scalar or have shape ({n},), got shape "
                         f"{arr.shape}")
    bad = np.isnan(arr) | (arr <= 0.0)
    if np.any(bad):
        j = int(np.flatnonzero(bad)[0])
        where = "" if np.ndim(value) == 0 else f" (agent {j})"
        raise InputError(f"max_accel must be > 0 (inf = unbounded), got {float(arr[j])!r}"
                         f"{where}")
    return np.ascontiguousarray(arr)


def _run(pos, vel, prop, rad, speed, acc, dt, obstacles) -> tuple[np.ndarray, np.ndarray]:
    n = pos.shape[0]
    out = np.empty_like(prop)
    changed = np.zeros(n, dtype=np.bool_)
    iwork, fwork = _workspace(n)
    serial = n < _PARALLEL_MIN_AGENTS or numba.get_num_threads() == 1
    ob = (obstacles.point, obstacles.next, obstacles.tree_vertex, obstacles.tree_left,
          obstacles.tree_right)
    if serial:
        safety_driver(pos, vel, prop, rad, speed, acc, dt, *ob, True, out, changed, iwork,
                      fwork)
        return out, changed
    before = numba.get_parallel_chunksize()
    numba.set_parallel_chunksize(1)
    try:
        safety_driver(pos, vel, prop, rad, speed, acc, dt, *ob, False, out, changed, iwork,
                      fwork)
    finally:
        numba.set_parallel_chunksize(before)
    return out, changed


def _obstacles(obstacles: Any) -> Obstacles:
    if obstacles is None:
        return _EMPTY
    if not isinstance(obstacles, Obstacles):
        raise InputError(
            f"obstacles must be an orcaform.orca.Obstacles or None, got {type(obstacles).__name__}"
        )
    return obstacles


def safe_velocities(
    positions: ArrayLike,
    velocities: ArrayLike,
    proposals: ArrayLike,
    *,
    time_step: float,
    radius: ArrayLike,
    max_speed: ArrayLike,
    max_accel: ArrayLike | None = None,
    obstacles: Obstacles | None = None,
    return_changed: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Final velocities after the safety layer (see the module docstring and docs/safety.md).

    Parameters
    ----------
    positions : array-like (n, 2)
        Agent positions ``P`` (m).
    velocities : array-like (n, 2)
        Current velocities ``V`` (m/s), the ones the agents move with now.
    proposals : array-like (n, 2)
        Velocities proposed by the avoidance method for the coming step (m/s).
    time_step : float
        ``dt`` (s), > 0; the agents then move ``P <- P + v dt``.
    radius : float or array-like (n,)
        Radii (m), > 0.
    max_speed : float or array-like (n,)
        Speed limits (m/s), >= 0.
    max_accel : float or array-like (n,), optional
        Acceleration limits (m/s^2), > 0; ``inf`` or None = unbounded (first order).
    obstacles : Obstacles, optional
        Static obstacles; None for none.
    return_changed : bool
        Also return the (n,) bool array of agents whose proposal was altered.

    Returns
    -------
    ndarray (n, 2) float64
        Final velocities; rows not altered equal the proposals bit for bit.

    Examples
    --------
    Two agents 2.1 m apart (radii 1) heading into each other at 1 m/s with ``dt = 1`` would
    overlap; each is slowed to use half of the 0.1 m gap:

    >>> import numpy as np
    >>> p = np.array([[0.0, 0.0], [2.1, 0.0]])
    >>> v = np.array([[1.0, 0.0], [-1.0, 0.0]])
    >>> out = safe_velocities(p, v, v, time_step=1.0, radius=1.0, max_speed=1.0)
    >>> np.round(out, 12).tolist()
    [[0.05, 0.0], [-0.05, 0.0]]
    """
    pos = _state_array(positions, "positions", None)
    n = pos.shape[0]
    vel = _state_array(velocities, "velocities", n)
    prop = _state_array(proposals, "proposals", n)
    dt = _scalar(time_step, "time_step")
    rad = _param_array(radius, "radius", n, positive=True)
    speed = _param_array(max_speed, "max_speed", n, positive=True, allow_zero=True)
    acc = _accel_array(max_accel, n)
    out, changed = _run(pos, vel, prop, rad, speed, acc, dt, _obstacles(obstacles))
    return (out, changed) if return_changed else out


class SafetyFilter:
    """:func:`safe_velocities` with the parameters validated once, for repeated calls.

    Parameters
    ----------
    n : int
        Number of agents.
    time_step, radius, max_speed, max_accel, obstacles
        As for :func:`safe_velocities`.

    Calling it with ``(positions, velocities, proposals)`` returns ``(final, changed)``.
    """

    def __init__(self, n: int, *, time_step: float, radius: ArrayLike, max_speed: ArrayLike,
                 max_accel: ArrayLike | None = None, obstacles: Obstacles | None = None):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise InputError(f"n must be a non-negative integer, got {n!r}")
        self.n = int(n)
        self._dt = _scalar(time_step, "time_step")
        self._rad = _param_array(radius, "radius", self.n, positive=True).copy()
        self._speed = _param_array(max_speed, "max_speed", self.n, positive=True,
                                   allow_zero=True).copy()
        self._acc = _accel_array(max_accel, self.n)
        self._obstacles = _obstacles(obstacles)

    def kernel_args(self) -> tuple:
        """``(radius, max_speed, max_accel, time_step, ob_point, ob_next, ob_tree_vertex,
        ob_tree_left, ob_tree_right, iwork, fwork)``: the validated parameters, the obstacle
        arrays and a fresh workspace, in the argument order of :func:`safety_driver` (for
        compiled loops)."""
        o = self._obstacles
        return (self._rad, self._speed, self._acc, float(self._dt), o.point, o.next,
                o.tree_vertex, o.tree_left, o.tree_right,
                np.empty(int(safety_work_size(self.n)), dtype=np.int64),
                np.empty((_FROWS, self.n)))

    def __call__(self, positions: ArrayLike, velocities: ArrayLike,
                 proposals: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(final (n, 2), changed (n,) bool)`` for this state."""
        pos = _state_array(positions, "positions", self.n)
        vel = _state_array(velocities, "velocities", self.n)
        prop = _state_array(proposals, "proposals", self.n)
        return _run(pos, vel, prop, self._rad, self._speed, self._acc, self._dt,
                    self._obstacles)
