"""ORCA half-planes induced by other agents (numba kernel, serial, no allocation).

The obstacle half-planes live in :mod:`orcaform.orca.obstacle_lines`; both write rows
``(point_x, point_y, dir_x, dir_y)`` whose allowed side is to the left of the direction.
"""

from __future__ import annotations

import math

from numba import njit

from ..config import KERNEL_FLAGS

__all__ = ["agent_orca_line"]


@njit(**KERNEL_FLAGS)
def agent_orca_line(
    px, py, vx, vy, radius, ox, oy, ovx, ovy, other_radius, inv_time_horizon, inv_time_step,
):
    """The ORCA line of agent A (self) induced by agent B (other).

    Follows RVO2's ``Agent::computeNewVelocity`` (agent part): relative position
    ``p = B - A``, relative velocity ``v = v_A - v_B``, combined radius ``r``.  Without overlap
    the velocity obstacle truncated at ``1/tau`` is used; when the agents overlap, the one
    truncated at ``1/time_step`` (so that they separate within one step).  Each agent takes half
    of the correction ``u``.

    Parameters
    ----------
    px, py, vx, vy, radius : float
        Position (m), velocity (m/s) and radius (m) of A.
    ox, oy, ovx, ovy, other_radius : float
        The same for B.
    inv_time_horizon, inv_time_step : float
        ``1 / time_horizon`` and ``1 / time_step`` (1/s).

    Returns
    -------
    ok : bool
        False when there is no line: the agents coincide *and* move identically, so ``w = 0``
        has no direction.  (RVO2 produces a NaN line there, which its comparisons then ignore
        everywhere; leaving the line out is the same answer, finite.)
    point_x, point_y, dir_x, dir_y : float
        The line (the allowed side is to the left of the direction); zeros when not ``ok``.
        Returned as scalars, not written into an array, so that calling this once per
        neighbour costs no array reference counting.
    """
    rpx = ox - px
    rpy = oy - py
    rvx = vx - ovx
    rvy = vy - ovy
    dist_sq = rpx * rpx + rpy * rpy
    combined_radius = radius + other_radius
    combined_radius_sq = combined_radius * combined_radius

    if dist_sq > combined_radius_sq:
        # No collision: w runs from the cut-off centre to the relative velocity.
        wx = rvx - inv_time_horizon * rpx
        wy = rvy - inv_time_horizon * rpy
        w_length_sq = wx * wx + wy * wy
        dot = wx * rpx + wy * rpy
        if dot < 0.0 and dot * dot > combined_radius_sq * w_length_sq:
            # Project on the cut-off circle.
            w_length = math.sqrt(w_length_sq)
            inv_w = 1.0 / w_length
            unit_wx = wx * inv_w
            unit_wy = wy * inv_w
            dir_x = unit_wy
            dir_y = -unit_wx
            scale = combined_radius * inv_time_horizon - w_length
            ux = scale * unit_wx
            uy = scale * unit_wy
        else:
            # Project on a leg of the cone.
            leg = math.sqrt(dist_sq - combined_radius_sq)
            inv_dist_sq = 1.0 / dist_sq
            if rpx * wy - rpy * wx > 0.0:
                # Left leg.
                dir_x = (rpx * leg - rpy * combined_radius) * inv_dist_sq
                dir_y = (rpx * combined_radius + rpy * leg) * inv_dist_sq
            else:
                # Right leg.
                dir_x = -((rpx * leg + rpy * combined_radius) * inv_dist_sq)
                dir_y = -((-rpx * combined_radius + rpy * leg) * inv_dist_sq)
            dot_v = rvx * dir_x + rvy * dir_y
            ux = dot_v * dir_x - rvx
            uy = dot_v * dir_y - rvy
    else:
        # Collision: project on the cut-off circle of one time step.
        wx = rvx - inv_time_step * rpx
        wy = rvy - inv_time_step * rpy
        w_length = math.sqrt(wx * wx + wy * wy)
        if w_length == 0.0:
            return False, 0.0, 0.0, 0.0, 0.0
        inv_w = 1.0 / w_length
        unit_wx = wx * inv_w
        unit_wy = wy * inv_w
        dir_x = unit_wy
        dir_y = -unit_wx
        scale = combined_radius * inv_time_step - w_length
        ux = scale * unit_wx
        uy = scale * unit_wy

    return True, vx + 0.5 * ux, vy + 0.5 * uy, dir_x, dir_y
