"""AVO half-planes induced by other agents (numba kernels, serial, no allocation).

An AVO line lives in *velocity-change* space: the origin means "keep the current velocity",
and the agent may change its velocity by at most ``max_accel * accel_interval`` per step (the
radius of the linear program's disc).  Rows are ``(point_x, point_y, dir_x, dir_y)`` with the
allowed side to the left of the direction, exactly as ORCA's lines (:mod:`orcaform.orca.lp`
solves both).

The construction follows AVO2's ``Agent::computeNewVelocity`` (van den Berg, Snape, Guy and
Manocha, "Reciprocal collision avoidance with acceleration-velocity obstacles", ICRA 2011)
step by step and in the same operation order, so that a float64 run agrees with AVO2's double
build to rounding.  The agent's velocity relaxes towards a new velocity ``v_new`` with time
constant ``delta`` (the acceleration interval): ``v(t) = v_new + (v - v_new) exp(-t/delta)``;
the set of changes that collide with a neighbour within ``[time_step, time_horizon]`` is a
union of discs whose centre ``C(t)`` and radius ``rho(t)`` are below, and its boundary is
sampled at 101 times.  The quirks of AVO2 are reproduced on purpose (see ``docs/avo.md``):
the convexity ("kink") test with an absolute epsilon, the cut-off time that stays one sample
behind after a kink, a line through a single intersection (a NaN line), and so on.  A line
that contains NaN is kept: the linear programs' comparisons are all false on NaN, so it
occupies its slot and never constrains anything, as in AVO2.
"""

from __future__ import annotations

import math

from numba import njit

from ..config import KERNEL_FLAGS, RVO_EPSILON

__all__ = ["AVO_SAMPLES", "avo_agent_line", "sample_row", "speed_lines"]

_EPS = RVO_EPSILON
#: AVO2's AVO_MAX_STEPS + 1: the number of boundary samples between time step and horizon.
AVO_SAMPLES = 101
_STEPS = 100.0


@njit(**KERNEL_FLAGS)
def _tangent_point(qx, qy, s):
    """The point where a tangent from the origin touches the circle of radius ``|s|`` about
    ``q`` (the sign of ``s`` picks the side); NaN when ``|q| < |s|``."""
    q_sq = qx * qx + qy * qy
    ell = math.sqrt(q_sq - s * s)
    k = ell / q_sq
    return (ell * qx - s * qy) * k, (s * qx + ell * qy) * k


@njit(**KERNEL_FLAGS)
def _center(px, py, vx, vy, delta, t):
    """Centre ``C(t)`` of the disc of velocity changes that reach the neighbour at time t."""
    temp = delta * (math.exp(-t / delta) - 1.0)
    inv = 1.0 / (t + temp)
    return (temp * vx - px) * inv - vx, (temp * vy - py) * inv - vy


@njit(**KERNEL_FLAGS)
def _radius(r, delta, t):
    """Radius ``rho(t)`` of that disc."""
    return r / (t + delta * (math.exp(-t / delta) - 1.0))


#: Columns of the per-agent sample table (:func:`sample_table`).
_T, _E, _H, _S, _K, _DE = range(6)


@njit(**KERNEL_FLAGS)
def sample_row(time_step, time_horizon, accel_interval, tab, i):
    """Row i of an agent's table of the neighbour-independent parts of the boundary samples,
    for ``t_i = time_step + i (time_horizon - time_step) / 100``: ``t``,
    ``E = exp(-t/delta) - 1``, ``h = 1 / (t + delta E)``, ``s = delta E + (E + 1) t``,
    ``k = delta + t / E``, ``delta E``.  Filled on first use and reused for every neighbour
    (the same expressions, so the same bits as AVO2's per-sample evaluation)."""
    delta = accel_interval
    dt = time_step
    t = dt + (float(i) * (time_horizon - dt)) / _STEPS
    e = math.exp(-t / delta) - 1.0
    tab[i, _T] = t
    tab[i, _E] = e
    tab[i, _H] = 1.0 / (t + delta * e)
    tab[i, _S] = delta * e + (e + 1.0) * t
    tab[i, _K] = delta + t / e
    tab[i, _DE] = delta * e


@njit(**KERNEL_FLAGS)
def _boundary(px, py, vx, vy, r_signed, tab, i):
    """The sample ``B(t_i)`` of the AVO boundary on the side given by the sign of
    ``r_signed`` (the tangent point of the envelope of the discs)."""
    e = tab[i, _E]
    h = tab[i, _H]
    s = tab[i, _S]
    gx = ((-e) * px - s * vx) * h * h
    gy = ((-e) * py - s * vy) * h * h
    k = tab[i, _K]
    wx = k * gx
    wy = k * gy
    de = tab[i, _DE]
    cx = (de * vx - px) * h
    cy = (de * vy - py) * h
    tx, ty = _tangent_point(wx, wy, r_signed * h)
    return ((cx - wx) + tx) - vx, ((cy - wy) + ty) - vy


@njit(**KERNEL_FLAGS)
def _circle_circle(big_r, r, cx, cy):
    """AVO2's closed-form intersection of the circles (0, big_r) and (c, r) (divides by c_x)."""
    big_sq = big_r * big_r
    r_sq = r * r
    xs = cx * cx
    ys = cy * cy
    root = math.sqrt(
        -xs * (xs * xs + ys * ys + 2.0 * xs * (ys - r_sq - big_sq)
               + (r_sq - big_sq) * (r_sq - big_sq) - 2.0 * ys * (r_sq + big_sq))
    )
    x_num = xs * xs + xs * ys - xs * r_sq + xs * big_sq
    y_num = xs * cy + cy * ys - cy * r_sq + cy * big_sq
    y_den = 2.0 * (xs + ys)
    x_den = y_den * cx
    return ((x_num - cy * root) / x_den, (y_num + root) / y_den,
            (x_num + cy * root) / x_den, (y_num - root) / y_den)


@njit(**KERNEL_FLAGS)
def speed_lines(vx, vy, max_speed, lines):
    """AVO2's two speed lines (rows 0 and 1 of ``lines``): a slab of half-width
    ``max_speed - |v|`` about the current velocity, along its direction.  NaN at zero speed
    (no speed limit in that step), as in AVO2."""
    speed = math.sqrt(vx * vx + vy * vy)
    inv = 1.0 / speed
    dx = vx * inv
    dy = vy * inv
    gap = max_speed - speed
    lines[0, 0] = gap * dx
    lines[0, 1] = gap * dy
    lines[0, 2] = -dy
    lines[0, 3] = dx
    lines[1, 0] = gap * -dx
    lines[1, 1] = gap * -dy
    lines[1, 2] = dy
    lines[1, 3] = -dx


@njit(**KERNEL_FLAGS)
def avo_agent_line(
    px, py, vx, vy, radius, max_accel, accel_interval, time_horizon,
    ox, oy, ovx, ovy, other_radius, other_max_accel, time_step, tab, smp, inter,
):
    """The AVO line of agent A (self) induced by agent B (other).

    Parameters
    ----------
    px, py, vx, vy, radius, max_accel : float
        Position (m), velocity (m/s), radius (m) and maximum acceleration (m/s²) of A.
    accel_interval, time_horizon : float
        A's acceleration interval (s, the time constant of its velocity relaxation) and time
        horizon (s).
    ox, oy, ovx, ovy, other_radius, other_max_accel : float
        The same for B.
    time_step : float
        Simulation step (s).
    tab : (AVO_SAMPLES + 1, 6) float64
        A's sample table (:func:`sample_row`); ``tab[AVO_SAMPLES, 0]`` counts the rows filled
        so far (set it to 0 for a new agent).
    smp : (>= AVO_SAMPLES, 2) float64
        Scratch for the boundary samples (overwritten).
    inter : (>= 2 * (AVO_SAMPLES - 1), 2) float64
        Scratch for the intersections of the boundary with the acceleration disc.

    Returns
    -------
    ok : bool
        False when B adds no line (AVO2's "nothing in disc").
    point_x, point_y, dir_x, dir_y : float
        The line in velocity-change space; may contain NaN (then it never constrains).
    """
    rpx = px - ox
    rpy = py - oy
    rvx = vx - ovx
    rvy = vy - ovy
    r = radius + other_radius
    accel = max_accel + other_max_accel
    delta = accel_interval
    tau = time_horizon
    dt = time_step
    rp_sq = rpx * rpx + rpy * rpy
    r_sq = r * r
    det_pv = rpx * rvy - rpy * rvx
    lam = -1.0 if det_pv > 0.0 else 1.0

    # The boundary b_0, b_1, ... (b_0 the newest sample) is smp[m - 1], smp[m - 2], ...
    m = 0
    if rp_sq <= r_sq:
        # Collision: the discs of the time step and the time horizon, and their tangent.
        cdx, cdy = _center(rpx, rpy, rvx, rvy, delta, dt)
        ctx, cty = _center(rpx, rpy, rvx, rvy, delta, tau)
        rho_dt = _radius(r, delta, dt)
        rho_tau = _radius(r, delta, tau)
        mx = cdx - ctx
        my = cdy - cty
        m_sq = mx * mx + my * my
        drho = lam * (rho_dt - rho_tau)
        if m_sq > drho * drho:
            ell = math.sqrt(m_sq - drho * drho)
            inv = 1.0 / m_sq
            ux = (ell * mx - drho * my) * inv
            uy = (drho * mx + ell * my) * inv
            nx = -lam * uy
            ny = lam * ux
            smp[1, 0] = ctx + rho_tau * nx
            smp[1, 1] = cty + rho_tau * ny
            smp[0, 0] = cdx + rho_dt * nx
            smp[0, 1] = cdy + rho_dt * ny
            m = 2
            ccx = ctx
            ccy = cty
            rho_c = rho_tau
        else:
            ccx = cdx
            ccy = cdy
            rho_c = rho_dt
    else:
        # No collision: sample the boundary from the time step to the time horizon.
        discr = r_sq * (rvx * rvx + rvy * rvy) - det_pv * det_pv
        convex = False
        if discr >= 0.0:
            convex = math.sqrt(discr) - (rpx * rvx + rpy * rvy) >= 0.0
        last_time = dt
        r_signed = lam * r
        for i in range(AVO_SAMPLES):
            if i >= tab[AVO_SAMPLES, 0]:
                sample_row(dt, tau, delta, tab, i)
                tab[AVO_SAMPLES, 0] = i + 1
            t = tab[i, _T]
            bx, by = _boundary(rpx, rpy, rvx, rvy, r_signed, tab, i)
            if bx != bx:
                # Boundary not well-defined.
                convex = True
                break
            smp[m, 0] = bx
            smp[m, 1] = by
            m += 1
            if convex and i >= 2:
                # det(b_0 - b_2, b_1 - b_0) with b_0 the newest sample.
                b0x = smp[m - 1, 0]
                b0y = smp[m - 1, 1]
                kink = ((b0x - smp[m - 3, 0]) * (smp[m - 2, 1] - b0y)
                        - (b0y - smp[m - 3, 1]) * (smp[m - 2, 0] - b0x))
                if lam * kink > _EPS:
                    # A non-convex vertex: drop the last two samples (the cut-off time stays
                    # at the previous sample, as in AVO2).
                    m -= 2
                    break
            last_time = t
        ccx, ccy = _center(rpx, rpy, rvx, rvy, delta, last_time)
        rho_c = _radius(r, delta, last_time)

        if not convex:
            # Non-convex boundary (all samples present): where does it cross the disc?
            d_sq = delta * delta * accel * accel
            n_int = 0
            for k in range(m - 1):
                # P = b_k, V = b_{k+1} - b_k.
                qx = smp[m - 1 - k, 0]
                qy = smp[m - 1 - k, 1]
                sx = smp[m - 2 - k, 0] - qx
                sy = smp[m - 2 - k, 1] - qy
                s_sq = sx * sx + sy * sy
                det_qs = qx * sy - qy * sx
                discr2 = d_sq * s_sq - det_qs * det_qs
                dist1 = qx * qx + qy * qy
                nxt_x = smp[m - 2 - k, 0]
                nxt_y = smp[m - 2 - k, 1]
                dist2 = nxt_x * nxt_x + nxt_y * nxt_y
                if not discr2 > 0.0:
                    continue
                crosses = (dist1 < d_sq and dist2 > d_sq) or (dist1 >= d_sq and dist2 <= d_sq)
                if not crosses and dist1 >= d_sq and dist2 > d_sq:
                    f = (qx * sx + qy * sy) / s_sq
                    fx = qx - f * sx
                    fy = qy - f * sy
                    crosses = fx * fx + fy * fy < d_sq
                if crosses:
                    root = math.sqrt(discr2)
                    qs = qx * sx + qy * sy
                    t1 = -(qs + root) / s_sq
                    t2 = -(qs - root) / s_sq
                    if t1 >= 0.0 and t1 < 1.0:
                        inter[n_int, 0] = qx + t1 * sx
                        inter[n_int, 1] = qy + t1 * sy
                        n_int += 1
                    if t2 >= 0.0 and t2 < 1.0:
                        inter[n_int, 0] = qx + t2 * sx
                        inter[n_int, 1] = qy + t2 * sy
                        n_int += 1

            b0x = smp[m - 1, 0]
            b0y = smp[m - 1, 1]
            b0_sq = b0x * b0x + b0y * b0y
            reach = delta * accel + rho_c
            cutoff_in_disc = (ccx * ccx + ccy * ccy < reach * reach
                              and (b0_sq < d_sq or lam * ((-b0x) * ccy - (-b0y) * ccx) > 0.0))
            if not cutoff_in_disc:
                if n_int > 0:
                    # Line between the first and the last intersection.
                    lx = inter[n_int - 1, 0] - inter[0, 0]
                    ly = inter[n_int - 1, 1] - inter[0, 1]
                    inv = 1.0 / math.sqrt(lx * lx + ly * ly)
                    return (True, 0.5 * inter[0, 0], 0.5 * inter[0, 1],
                            lam * (lx * inv), lam * (ly * inv))
                # Nothing in the disc.
                return False, 0.0, 0.0, 0.0, 0.0
            # The cut-off arc meets the disc: connect the last intersection to it.
            if n_int == 0 and b0_sq <= d_sq:
                # Boundary too short to reach the disc: use its oldest sample.
                inter[0, 0] = smp[0, 0]
                inter[0, 1] = smp[0, 1]
                n_int = 1
            elif n_int > 0:
                ex = b0x - inter[n_int - 1, 0]
                ey = b0y - inter[n_int - 1, 1]
                if ex * ex + ey * ey < _EPS:
                    # The boundary starts exactly at the disc.
                    n_int = 0
            if n_int > 0:
                lx = inter[n_int - 1, 0]
                ly = inter[n_int - 1, 1]
                tx, ty = _tangent_point(ccx - lx, ccy - ly, -lam * rho_c)
                qx = tx + lx
                qy = ty + ly
                if qx * qx + qy * qy > d_sq:
                    # Through an intersection point of the cut-off circle and the disc.
                    fx, fy, gx, gy = _circle_circle(delta * accel, rho_c, ccx, ccy)
                    if -lam * ((lx - fx) * (ccy - ly) - (ly - fy) * (ccx - lx)) > 0.0:
                        qx = fx
                        qy = fy
                    else:
                        qx = gx
                        qy = gy
                    sx = lx - qx
                    sy = ly - qy
                    inv = 1.0 / math.sqrt(sx * sx + sy * sy)
                    return True, 0.5 * qx, 0.5 * qy, lam * (sx * inv), lam * (sy * inv)
                # The boundary becomes [q, last intersection].
                smp[1, 0] = qx
                smp[1, 1] = qy
                smp[0, 0] = lx
                smp[0, 1] = ly
                m = 2
            else:
                m = 0

    # A convex obstacle: the cut-off circle, or the boundary segment nearest to the origin.
    if m <= 1 or lam * (ccx * (smp[m - 1, 1] - ccy) - ccy * (smp[m - 1, 0] - ccx)) >= 0.0:
        w = math.sqrt(ccx * ccx + ccy * ccy)
        inv = 1.0 / -w
        ux = ccx * inv
        uy = ccy * inv
        k = 0.5 * (rho_c - w)
        return True, k * ux, k * uy, uy, -ux
    best = math.inf
    seg = 0
    for k in range(m - 1):
        ax = smp[m - 1 - k, 0]
        ay = smp[m - 1 - k, 1]
        sx = smp[m - 2 - k, 0] - ax
        sy = smp[m - 2 - k, 1] - ay
        f = ((-ax) * sx + (-ay) * sy) / (sx * sx + sy * sy)
        if f < 0.0:
            d = ax * ax + ay * ay
        elif f > 1.0:
            bx = smp[m - 2 - k, 0]
            by = smp[m - 2 - k, 1]
            d = bx * bx + by * by
        else:
            cx = ax + f * sx
            cy = ay + f * sy
            d = cx * cx + cy * cy
        if d < best:
            best = d
            seg = k
    ax = smp[m - 1 - seg, 0]
    ay = smp[m - 1 - seg, 1]
    sx = smp[m - 2 - seg, 0] - ax
    sy = smp[m - 2 - seg, 1] - ay
    inv = 1.0 / math.sqrt(sx * sx + sy * sy)
    return True, 0.5 * ax, 0.5 * ay, lam * (sx * inv), lam * (sy * inv)
