"""The four linear programs of 3-D ORCA (numba kernels, serial, no allocation).

A constraint plane ``k`` is row ``planes[k] = (point_x, point_y, point_z, normal_x, normal_y,
normal_z)`` with a unit normal; the allowed half-space is the side the normal points to, i.e.
a velocity ``v`` violates plane ``k`` when ``normal . (point - v) > 0``.  The optimisation
region is the max-speed sphere of radius ``radius`` centred at the origin.

The kernels follow RVO2-3D's ``linearProgram1..4`` step by step: the same case split, the
same epsilon (compared with *squared* quantities), the same order of planes and the same
operation order (dot products summed x + y then + z, a vector divided by a length as a
multiplication by the reciprocal), so that a float64 run reproduces RVO2-3D's double build
to the last bit.  Bounds are updated with plain comparisons, never with ``max``/``min``
functions: a plane that holds a NaN (RVO2-3D makes one from an exactly head-on pair) then
stays inert, as in the library (``std::max(bound, nan)`` keeps the bound).

Unlike RVO2-3D, :func:`linear_program4` can keep the first ``n_hard`` planes hard (orcaform's
static obstacles): they are copied into every projected problem instead of being relaxed.
With ``n_hard = 0`` it is the library's linearProgram4.
"""

from __future__ import annotations

import math

from numba import njit

from ..config import KERNEL_FLAGS, RVO_EPSILON

__all__ = ["linear_program1", "linear_program2", "linear_program3", "linear_program4"]

_EPS = RVO_EPSILON


@njit(**KERNEL_FLAGS)
def linear_program1(planes, plane_no, qx, qy, qz, ex, ey, ez, radius, ox, oy, oz,
                    direction_opt):
    """Optimise on the line ``q + t e`` (unit ``e``) subject to planes ``0..plane_no-1`` and
    the speed sphere.

    Returns
    -------
    ok : bool
        False when the 1-D problem is infeasible.
    x, y, z : float
        The optimum on the line (meaningless when ``ok`` is False).
    """
    dot = qx * ex + qy * ey + qz * ez
    discriminant = dot * dot + radius * radius - (qx * qx + qy * qy + qz * qz)
    if discriminant < 0.0:
        # The speed sphere misses the line.
        return False, 0.0, 0.0, 0.0
    sqrt_disc = math.sqrt(discriminant)
    t_left = -dot - sqrt_disc
    t_right = -dot + sqrt_disc
    for i in range(plane_no):
        nx = planes[i, 3]
        ny = planes[i, 4]
        nz = planes[i, 5]
        numerator = (planes[i, 0] - qx) * nx + (planes[i, 1] - qy) * ny + (planes[i, 2] - qz) * nz
        denominator = ex * nx + ey * ny + ez * nz
        if denominator * denominator <= _EPS:
            # The line is (almost) parallel to plane i.
            if numerator > 0.0:
                return False, 0.0, 0.0, 0.0
            continue
        t = numerator / denominator
        # Plain comparisons: a NaN t leaves the bound unchanged (std::max / std::min).
        if denominator >= 0.0:
            # Plane i bounds the line on the left.
            if t_left < t:
                t_left = t
        else:
            # Plane i bounds the line on the right.
            if t < t_right:
                t_right = t
        if t_left > t_right:
            return False, 0.0, 0.0, 0.0
    if direction_opt:
        if ox * ex + oy * ey + oz * ez > 0.0:
            t = t_right
        else:
            t = t_left
    else:
        t = ex * (ox - qx) + ey * (oy - qy) + ez * (oz - qz)
        if t < t_left:
            t = t_left
        elif t > t_right:
            t = t_right
    return True, qx + t * ex, qy + t * ey, qz + t * ez


@njit(**KERNEL_FLAGS)
def linear_program2(planes, plane_no, radius, ox, oy, oz, direction_opt):
    """Optimise on plane ``plane_no`` subject to planes ``0..plane_no-1`` and the speed sphere.

    Returns
    -------
    ok : bool
        False when the 2-D problem is infeasible.
    x, y, z : float
        The optimum (meaningless when ``ok`` is False).
    """
    kpx = planes[plane_no, 0]
    kpy = planes[plane_no, 1]
    kpz = planes[plane_no, 2]
    knx = planes[plane_no, 3]
    kny = planes[plane_no, 4]
    knz = planes[plane_no, 5]
    plane_dist = kpx * knx + kpy * kny + kpz * knz
    plane_dist_sq = plane_dist * plane_dist
    radius_sq = radius * radius
    if plane_dist_sq > radius_sq:
        # The speed sphere misses the plane.
        return False, 0.0, 0.0, 0.0
    plane_radius_sq = radius_sq - plane_dist_sq
    cx = plane_dist * knx
    cy = plane_dist * kny
    cz = plane_dist * knz
    if direction_opt:
        # The direction's component within the plane, scaled to the disc's rim.
        on = ox * knx + oy * kny + oz * knz
        qx = ox - on * knx
        qy = oy - on * kny
        qz = oz - on * knz
        q_sq = qx * qx + qy * qy + qz * qz
        if q_sq <= _EPS:
            rx = cx
            ry = cy
            rz = cz
        else:
            s = math.sqrt(plane_radius_sq / q_sq)
            rx = cx + s * qx
            ry = cy + s * qy
            rz = cz + s * qz
    else:
        # The target projected onto the plane, pulled onto the disc's rim if outside.
        d = (kpx - ox) * knx + (kpy - oy) * kny + (kpz - oz) * knz
        rx = ox + d * knx
        ry = oy + d * kny
        rz = oz + d * knz
        if rx * rx + ry * ry + rz * rz > radius_sq:
            wx = rx - cx
            wy = ry - cy
            wz = rz - cz
            s = math.sqrt(plane_radius_sq / (wx * wx + wy * wy + wz * wz))
            rx = cx + s * wx
            ry = cy + s * wy
            rz = cz + s * wz
    for i in range(plane_no):
        ipx = planes[i, 0]
        ipy = planes[i, 1]
        ipz = planes[i, 2]
        inx = planes[i, 3]
        iny = planes[i, 4]
        inz = planes[i, 5]
        if inx * (ipx - rx) + iny * (ipy - ry) + inz * (ipz - rz) > 0.0:
            # The result violates plane i: optimise on the line where planes i and k meet.
            crx = iny * knz - inz * kny
            cry = inz * knx - inx * knz
            crz = inx * kny - iny * knx
            cr_sq = crx * crx + cry * cry + crz * crz
            if cr_sq <= _EPS:
                # Planes i and k are (almost) parallel, and plane i rules out plane k.
                return False, 0.0, 0.0, 0.0
            inv_len = 1.0 / math.sqrt(cr_sq)
            ex = crx * inv_len
            ey = cry * inv_len
            ez = crz * inv_len
            # The line's normal within plane k.
            mx = ey * knz - ez * kny
            my = ez * knx - ex * knz
            mz = ex * kny - ey * knx
            s = (((ipx - kpx) * inx + (ipy - kpy) * iny + (ipz - kpz) * inz)
                 / (mx * inx + my * iny + mz * inz))
            ok, rx, ry, rz = linear_program1(
                planes, i, kpx + s * mx, kpy + s * my, kpz + s * mz, ex, ey, ez, radius,
                ox, oy, oz, direction_opt,
            )
            if not ok:
                return False, 0.0, 0.0, 0.0
    return True, rx, ry, rz


@njit(**KERNEL_FLAGS)
def linear_program3(planes, n_planes, radius, ox, oy, oz, direction_opt):
    """Optimise subject to planes ``0..n_planes-1`` and the speed sphere.

    Returns
    -------
    fail : int
        ``n_planes`` on success, else the index of the plane at which the problem became
        infeasible.
    x, y, z : float
        The optimum, or on failure the best point for planes ``0..fail-1``.
    """
    if direction_opt:
        # The target is a unit direction.
        rx = ox * radius
        ry = oy * radius
        rz = oz * radius
    elif ox * ox + oy * oy + oz * oz > radius * radius:
        inv_len = 1.0 / math.sqrt(ox * ox + oy * oy + oz * oz)
        rx = ox * inv_len * radius
        ry = oy * inv_len * radius
        rz = oz * inv_len * radius
    else:
        rx = ox
        ry = oy
        rz = oz
    for i in range(n_planes):
        if (planes[i, 3] * (planes[i, 0] - rx) + planes[i, 4] * (planes[i, 1] - ry)
                + planes[i, 5] * (planes[i, 2] - rz)) > 0.0:
            ok, nx, ny, nz = linear_program2(planes, i, radius, ox, oy, oz, direction_opt)
            if not ok:
                return i, rx, ry, rz
            rx = nx
            ry = ny
            rz = nz
    return n_planes, rx, ry, rz


@njit(**KERNEL_FLAGS)
def linear_program4(planes, n_planes, n_hard, begin_plane, radius, rx, ry, rz, proj_planes):
    """Minimise the largest violation of the soft planes, starting from linearProgram3's
    result ``(rx, ry, rz)`` (which satisfies planes ``0..begin_plane-1``).

    Planes ``0..n_hard-1`` are hard: they are copied unchanged into every projected problem
    (``n_hard = 0`` is RVO2-3D's linearProgram4, where every plane is soft).  The loop starts
    at ``max(begin_plane, n_hard)``.

    Parameters
    ----------
    proj_planes : (>= n_planes, 6) float64
        Scratch for the projected planes.

    Returns
    -------
    x, y, z : float
        The new velocity.
    """
    for j in range(n_hard):
        for c in range(6):
            proj_planes[j, c] = planes[j, c]
    distance = 0.0
    for i in range(max(begin_plane, n_hard), n_planes):
        ipx = planes[i, 0]
        ipy = planes[i, 1]
        ipz = planes[i, 2]
        inx = planes[i, 3]
        iny = planes[i, 4]
        inz = planes[i, 5]
        if inx * (ipx - rx) + iny * (ipy - ry) + inz * (ipz - rz) > distance:
            # The result violates plane i by more than the current penetration.
            n_proj = n_hard
            for j in range(n_hard, i):
                jpx = planes[j, 0]
                jpy = planes[j, 1]
                jpz = planes[j, 2]
                jnx = planes[j, 3]
                jny = planes[j, 4]
                jnz = planes[j, 5]
                crx = jny * inz - jnz * iny
                cry = jnz * inx - jnx * inz
                crz = jnx * iny - jny * inx
                if crx * crx + cry * cry + crz * crz <= _EPS:
                    # Planes i and j are (almost) parallel.
                    if inx * jnx + iny * jny + inz * jnz > 0.0:
                        # Same direction: plane j adds nothing.
                        continue
                    # Opposite directions: the plane halfway between them.
                    px = 0.5 * (ipx + jpx)
                    py = 0.5 * (ipy + jpy)
                    pz = 0.5 * (ipz + jpz)
                else:
                    # A point on the line where planes i and j meet.
                    mx = cry * inz - crz * iny
                    my = crz * inx - crx * inz
                    mz = crx * iny - cry * inx
                    s = (((jpx - ipx) * jnx + (jpy - ipy) * jny + (jpz - ipz) * jnz)
                         / (mx * jnx + my * jny + mz * jnz))
                    px = ipx + s * mx
                    py = ipy + s * my
                    pz = ipz + s * mz
                dx = jnx - inx
                dy = jny - iny
                dz = jnz - inz
                inv_len = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
                proj_planes[n_proj, 0] = px
                proj_planes[n_proj, 1] = py
                proj_planes[n_proj, 2] = pz
                proj_planes[n_proj, 3] = dx * inv_len
                proj_planes[n_proj, 4] = dy * inv_len
                proj_planes[n_proj, 5] = dz * inv_len
                n_proj += 1
            fail, nx, ny, nz = linear_program3(proj_planes, n_proj, radius, inx, iny, inz, True)
            if fail >= n_proj:
                rx = nx
                ry = ny
                rz = nz
            # (Otherwise: rounding noise in a problem feasible by construction; keep the
            # previous result, as RVO2-3D does.)
            distance = inx * (ipx - rx) + iny * (ipy - ry) + inz * (ipz - rz)
    return rx, ry, rz
