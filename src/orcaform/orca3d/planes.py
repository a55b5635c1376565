"""ORCA planes induced by other agents (numba kernel, serial, no allocation).

Rows ``(point_x, point_y, point_z, normal_x, normal_y, normal_z)``; the allowed half-space is
the side the unit normal points to (see :mod:`orcaform.orca3d.lp`).  The obstacle planes
live in :mod:`orcaform.orca3d.obstacles`.
"""

from __future__ import annotations

import math

from numba import njit

from ..config import KERNEL_FLAGS

__all__ = ["agent_orca_plane", "vo_projection"]


@njit(**KERNEL_FLAGS)
def vo_projection(px, py, pz, vx, vy, vz, r, inv_time_horizon, inv_time_step):
    """The smallest change ``u`` that moves ``v`` onto the boundary of the velocity obstacle
    of a sphere of radius ``r`` at relative position ``p``, and the boundary's outward normal
    there.

    RVO2-3D's case split (``Agent::computeNewVelocity``): without overlap (``|p|^2 > r^2``)
    the velocity obstacle truncated at time ``1 / inv_time_horizon``: either the cut-off
    sphere (``w = v - p / tau``; when ``w . p < 0`` and ``(w . p)^2 > r^2 |w|^2``) or the cone
    (no left and right legs as in 2-D: ``t = (b + sqrt(b^2 - a c)) / a`` is the point ``t p``
    of the cone's axis from which ``v`` lies along the cone's outward normal).  With overlap,
    the velocity obstacle of one time step, without the cut-off test.

    Exactly head-on pairs in the cone case give NaN (``sqrt`` of a discriminant rounded below
    zero, or ``0 / 0``); the caller keeps the NaN, which the LPs' comparisons make inert, as
    in RVO2-3D.

    Returns
    -------
    ux, uy, uz, nx, ny, nz : float
    """
    dist_sq = px * px + py * py + pz * pz
    r_sq = r * r
    if dist_sq > r_sq:
        # No collision.
        wx = vx - inv_time_horizon * px
        wy = vy - inv_time_horizon * py
        wz = vz - inv_time_horizon * pz
        w_len_sq = wx * wx + wy * wy + wz * wz
        dot = wx * px + wy * py + wz * pz
        if dot < 0.0 and dot * dot > r_sq * w_len_sq:
            # Project on the cut-off sphere.
            w_len = math.sqrt(w_len_sq)
            inv_len = 1.0 / w_len
            nx = wx * inv_len
            ny = wy * inv_len
            nz = wz * inv_len
            s = r * inv_time_horizon - w_len
        else:
            # Project on the cone.
            a = dist_sq
            b = px * vx + py * vy + pz * vz
            cx = py * vz - pz * vy
            cy = pz * vx - px * vz
            cz = px * vy - py * vx
            c = (vx * vx + vy * vy + vz * vz) - (cx * cx + cy * cy + cz * cz) / (dist_sq - r_sq)
            t = (b + math.sqrt(b * b - a * c)) / a
            wx = vx - t * px
            wy = vy - t * py
            wz = vz - t * pz
            w_len = math.sqrt(wx * wx + wy * wy + wz * wz)
            inv_len = 1.0 / w_len
            nx = wx * inv_len
            ny = wy * inv_len
            nz = wz * inv_len
            s = r * t - w_len
    else:
        # Collision: the velocity obstacle of one time step.
        wx = vx - inv_time_step * px
        wy = vy - inv_time_step * py
        wz = vz - inv_time_step * pz
        w_len = math.sqrt(wx * wx + wy * wy + wz * wz)
        inv_len = 1.0 / w_len
        nx = wx * inv_len
        ny = wy * inv_len
        nz = wz * inv_len
        s = r * inv_time_step - w_len
    return s * nx, s * ny, s * nz, nx, ny, nz


@njit(**KERNEL_FLAGS)
def agent_orca_plane(px, py, pz, vx, vy, vz, radius, ox, oy, oz, ovx, ovy, ovz, other_radius,
                     inv_time_horizon, inv_time_step):
    """The ORCA plane of agent A (self) induced by agent B (other): each agent takes half of
    the correction, so the plane passes through ``v_A + u / 2`` with normal ``n`` (see
    :func:`vo_projection`; ``p = B - A``, ``v = v_A - v_B``, ``r = r_A + r_B``).

    Returns
    -------
    point_x, point_y, point_z, normal_x, normal_y, normal_z : float
        May hold NaN for an exactly head-on pair (inert in the LPs).
    """
    ux, uy, uz, nx, ny, nz = vo_projection(
        ox - px, oy - py, oz - pz, vx - ovx, vy - ovy, vz - ovz, radius + other_radius,
        inv_time_horizon, inv_time_step,
    )
    return vx + 0.5 * ux, vy + 0.5 * uy, vz + 0.5 * uz, nx, ny, nz
