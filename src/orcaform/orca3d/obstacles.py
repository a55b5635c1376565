"""Static 3-D obstacles (RVO2-3D has none): spheres and axis-aligned boxes.

:class:`Obstacles3D` validates and stores them; :func:`obstacle_planes` (numba, serial, no
allocation) writes one hard ORCA plane per obstacle within reach.  The obstacle does not
move, so the agent takes the whole avoidance (the plane passes through ``v + u``, not
``v + u / 2``).  Both constructions keep the velocity 0 allowed while the agent does not
overlap the obstacle, so the obstacle planes alone are always feasible then.

**Sphere** (centre ``c``, radius ``R``; ``p = c - x``, ``rho = R + r``).  The velocity
obstacle for the look-ahead ``tau`` is ``VO = {v : |t v - p| < rho for some t in (0, tau]}
= {s b : s >= 1 / tau, b in B(p, rho)}``, which is convex (a convex combination of ``s1 b1``
and ``s2 b2`` is ``S b`` with ``S = l s1 + (1 - l) s2 >= 1 / tau`` and ``b`` a convex
combination of ``b1, b2``).  The plane is the supporting plane of VO at the boundary point
nearest to ``v``: on the cut-off sphere ``B(p / tau, rho / tau)`` when ``w = v - p / tau``
has ``w . p < 0`` and ``(w . p)^2 > rho^2 |w|^2``, else the tangent plane of the cone along
the generator nearest to ``v`` (through the origin; an axis-parallel ``v`` takes a fixed
perpendicular, so there is no head-on NaN as in the agent planes).  A supporting plane of
a convex set keeps the whole set on its other side: every allowed velocity is outside VO,
i.e. the agent does not touch the sphere for ``t`` in ``(0, tau]``.  Overlapping agents get
the one-step plane (RVO2's collision case, full share), which moves them out within a step.

**Box** (``lo <= x <= hi``).  Let ``q`` be the point of the box nearest to the agent's
centre, ``d = |x - q|`` and ``m = (x - q) / d``.  The box lies in the half-space
``(y - q) . m <= 0`` (``q`` is a projection onto a convex set), so the agent, moving as
``x + t v``, keeps its distance ``d + t v . m`` to that half-space at least ``r`` for ``t``
in ``[0, tau]`` if ``v . m >= -(d - r) / tau`` (linear in ``t``: both ends suffice).  That is
the plane.  It is exact for a face ahead and conservative near edges and corners (it forbids
approaching the supporting plane, not only the box), so it never lets the agent in.
Overlapping agents (``d <= r``) must leave at ``(r - d) / time_step``; a centre inside the
box leaves through the nearest face (``(r + depth) / time_step``).

The look-ahead used is ``max(time_horizon_obst, time_step)``: the guarantee then covers the
whole step.  Obstacles whose surface is farther than ``tau * max_speed + r`` (with a relative
margin of 1e-6) are skipped: no velocity within the speed sphere reaches them in time.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from ..config import KERNEL_FLAGS
from ..errors import InputError

__all__ = ["Obstacles3D", "obstacle_planes"]

# Relative margin on the reach test (speeds exceed max_speed by rounding only).
_REACH_MARGIN = 1e-6


class Obstacles3D:
    """Static spheres and axis-aligned boxes for :func:`orcaform.orca3d.compute_velocities`.

    Parameters
    ----------
    spheres : array-like (m, 4), optional
        Rows ``(cx, cy, cz, radius)`` (m); radius > 0.
    boxes : array-like (k, 6), optional
        Rows ``(min_x, min_y, min_z, max_x, max_y, max_z)`` (m); ``min < max`` on every axis.

    Examples
    --------
    >>> obs = Obstacles3D(spheres=[[0.0, 0.0, 0.0, 2.0]], boxes=[[5, 5, 0, 6, 6, 3]])
    >>> len(obs)
    2
    """

    def __init__(self, spheres: ArrayLike | None = None, boxes: ArrayLike | None = None):
        self.spheres = self._rows(spheres, "spheres", 4)
        self.boxes = self._rows(boxes, "boxes", 6)
        bad = ~(self.spheres[:, 3] > 0.0)
        if np.any(bad):
            j = int(np.flatnonzero(bad)[0])
            raise InputError(f"spheres[{j}] radius must be > 0, got {_num(self.spheres[j, 3])}")
        bad = ~np.all(self.boxes[:, :3] < self.boxes[:, 3:], axis=1)
        if np.any(bad):
            j = int(np.flatnonzero(bad)[0])
            raise InputError(
                f"boxes[{j}] must have min < max on every axis, got min "
                f"{[_num(x) for x in self.boxes[j, :3]]} and max "
                f"{[_num(x) for x in self.boxes[j, 3:]]}"
            )
        self.spheres.setflags(write=False)
        self.boxes.setflags(write=False)

    @staticmethod
    def _rows(value: Any, name: str, width: int) -> np.ndarray:
        if value is None:
            return np.zeros((0, width))
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{name} must be a real array of shape (m, {width}), got "
                             f"{value!r} ({exc})") from None
        if arr.size == 0:
            return np.zeros((0, width))
        if arr.ndim == 1 and arr.shape[0] == width:
            arr = arr[None, :]
        if arr.ndim != 2 or arr.shape[1] != width:
            raise InputError(f"{name} must have shape (m, {width}), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            j = int(np.argwhere(~np.isfinite(arr))[0, 0])
            raise InputError(f"{name}[{j}] must be finite, got {[_num(x) for x in arr[j]]}")
        return np.ascontiguousarray(arr)

    @classmethod
    def empty(cls) -> Obstacles3D:
        """No obstacles."""
        return cls()

    def __len__(self) -> int:
        return self.spheres.shape[0] + self.boxes.shape[0]

    def __repr__(self) -> str:
        return f"Obstacles3D({self.spheres.shape[0]} spheres, {self.boxes.shape[0]} boxes)"

    def kernel_args(self) -> tuple[np.ndarray, np.ndarray]:
        """``(spheres, boxes)`` for the kernels."""
        return self.spheres, self.boxes

    def signed_distance(self, points: ArrayLike) -> np.ndarray:
        """Distance (m) from each point ``(n, 3)`` to the nearest obstacle surface, negative
        inside an obstacle; ``inf`` without obstacles.  For checks and metrics."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        best = np.full(pts.shape[0], np.inf)
        for c in self.spheres:
            best = np.minimum(best, np.linalg.norm(pts - c[:3], axis=1) - c[3])
        for b in self.boxes:
            lo, hi = b[:3], b[3:]
            outside = np.linalg.norm(np.maximum(np.maximum(lo - pts, pts - hi), 0.0), axis=1)
            inside = np.minimum(np.min(pts - lo, axis=1), np.min(hi - pts, axis=1))
            best = np.minimum(best, np.where(inside > 0.0, -inside, outside))
        return best


def _num(x: float) -> float | int:
    x = float(x)
    return int(x) if x.is_integer() and abs(x) < 2**53 else x


@njit(**KERNEL_FLAGS)
def _sphere_plane(px, py, pz, vx, vy, vz, rho, inv_tau, inv_dt):
    """Plane ``(point, normal)`` of a static sphere at relative position ``p`` (see the
    module docstring), full share."""
    dist_sq = px * px + py * py + pz * pz
    if dist_sq <= rho * rho:
        # Overlap: leave within one time step.
        wx = vx - inv_dt * px
        wy = vy - inv_dt * py
        wz = vz - inv_dt * pz
        w_len = math.sqrt(wx * wx + wy * wy + wz * wz)
        if w_len > 0.0:
            nx = wx / w_len
            ny = wy / w_len
            nz = wz / w_len
        else:
            # v is exactly p / dt: leave away from the centre.
            d = math.sqrt(dist_sq)
            if d > 0.0:
                nx = -px / d
                ny = -py / d
                nz = -pz / d
            else:
                nx = 0.0
                ny = 0.0
                nz = 1.0
        s = rho * inv_dt
        return inv_dt * px + s * nx, inv_dt * py + s * ny, inv_dt * pz + s * nz, nx, ny, nz
    wx = vx - inv_tau * px
    wy = vy - inv_tau * py
    wz = vz - inv_tau * pz
    w_len_sq = wx * wx + wy * wy + wz * wz
    dot = wx * px + wy * py + wz * pz
    if dot < 0.0 and dot * dot > rho * rho * w_len_sq:
        # The cut-off sphere B(p / tau, rho / tau).
        w_len = math.sqrt(w_len_sq)
        nx = wx / w_len
        ny = wy / w_len
        nz = wz / w_len
        s = rho * inv_tau
        return inv_tau * px + s * nx, inv_tau * py + s * ny, inv_tau * pz + s * nz, nx, ny, nz
    # The cone: in the half-plane of the axis a = p / |p| and e (v's part perpendicular to
    # it), the generator g = cos(al) a + sin(al) e with sin(al) = rho / |p| has the outward
    # normal -sin(al) a + cos(al) e; the tangent plane passes through the apex (the origin).
    d = math.sqrt(dist_sq)
    ax = px / d
    ay = py / d
    az = pz / d
    va = vx * ax + vy * ay + vz * az
    ex = vx - va * ax
    ey = vy - va * ay
    ez = vz - va * az
    e_len = math.sqrt(ex * ex + ey * ey + ez * ez)
    if e_len > 1e-12 * (abs(va) + 1e-300):
        ex /= e_len
        ey /= e_len
        ez /= e_len
    else:
        # v along the axis: every generator is as near; take one perpendicular to the axis
        # (a x the coordinate axis along which a is smallest).
        if abs(ax) <= abs(ay) and abs(ax) <= abs(az):
            ex, ey, ez = 0.0, az, -ay
        elif abs(ay) <= abs(az):
            ex, ey, ez = -az, 0.0, ax
        else:
            ex, ey, ez = ay, -ax, 0.0
        e_len = math.sqrt(ex * ex + ey * ey + ez * ez)
        ex /= e_len
        ey /= e_len
        ez /= e_len
    sin_al = rho / d
    cos_al = math.sqrt(max(1.0 - sin_al * sin_al, 0.0))
    nx = -sin_al * ax + cos_al * ex
    ny = -sin_al * ay + cos_al * ey
    nz = -sin_al * az + cos_al * ez
    return 0.0, 0.0, 0.0, nx, ny, nz


@njit(**KERNEL_FLAGS)
def _box_plane(x, y, z, vx, vy, vz, r, lo, hi, inv_tau, inv_dt):
    """Plane ``(point, normal)`` of a static axis-aligned box (see the module docstring), and
    the distance from the agent's centre to the box (0 inside)."""
    qx = min(max(x, lo[0]), hi[0])
    qy = min(max(y, lo[1]), hi[1])
    qz = min(max(z, lo[2]), hi[2])
    mx = x - qx
    my = y - qy
    mz = z - qz
    d = math.sqrt(mx * mx + my * my + mz * mz)
    if d > 0.0:
        mx /= d
        my /= d
        mz /= d
        if d > r:
            s = -(d - r) * inv_tau
        else:
            s = (r - d) * inv_dt
        return s * mx, s * my, s * mz, mx, my, mz, d
    # Centre inside the box: leave through the nearest face (lowest axis, then min side, on
    # ties).
    depth = np.inf
    mx = 0.0
    my = 0.0
    mz = 0.0
    for a in range(3):
        c = x if a == 0 else (y if a == 1 else z)
        for side in range(2):
            gap = c - lo[a] if side == 0 else hi[a] - c
            if gap < depth:
                depth = gap
                sign = -1.0 if side == 0 else 1.0
                mx = sign if a == 0 else 0.0
                my = sign if a == 1 else 0.0
                mz = sign if a == 2 else 0.0
    s = (r + depth) * inv_dt
    return s * mx, s * my, s * mz, mx, my, mz, 0.0


@njit(**KERNEL_FLAGS)
def obstacle_planes(x, y, z, vx, vy, vz, radius, time_horizon_obst, max_speed, time_step,
                    spheres, boxes, planes):
    """Write the obstacle planes of one agent into ``planes[0:k]`` and return ``k``.

    Spheres first, then boxes, each in index order (the obstacle LP is a projection onto a
    convex set, whose answer does not depend on the order of its planes).

    Parameters
    ----------
    x, y, z, vx, vy, vz, radius : float
        The agent's position (m), velocity (m/s) and radius (m).
    time_horizon_obst, max_speed, time_step : float
        Look-ahead (s; ``max(time_horizon_obst, time_step)`` is used), speed limit (m/s),
        step (s).
    spheres : (m, 4) float64
    boxes : (k, 6) float64
    planes : (>= m + k, 6) float64
        Output rows ``(point, normal)``.
    """
    tau = max(time_horizon_obst, time_step)
    inv_tau = 1.0 / tau
    inv_dt = 1.0 / time_step
    reach = (tau * max_speed + radius) * (1.0 + _REACH_MARGIN)
    k = 0
    for j in range(spheres.shape[0]):
        px = spheres[j, 0] - x
        py = spheres[j, 1] - y
        pz = spheres[j, 2] - z
        d = math.sqrt(px * px + py * py + pz * pz)
        if d - spheres[j, 3] >= reach:
            continue
        ptx, pty, ptz, nx, ny, nz = _sphere_plane(
            px, py, pz, vx, vy, vz, spheres[j, 3] + radius, inv_tau, inv_dt
        )
        planes[k, 0] = ptx
        planes[k, 1] = pty
        planes[k, 2] = ptz
        planes[k, 3] = nx
        planes[k, 4] = ny
        planes[k, 5] = nz
        k += 1
    for j in range(boxes.shape[0]):
        ptx, pty, ptz, nx, ny, nz, d = _box_plane(
            x, y, z, vx, vy, vz, radius, boxes[j, 0:3], boxes[j, 3:6], inv_tau, inv_dt
        )
        if d >= reach:
            continue
        planes[k, 0] = ptx
        planes[k, 1] = pty
        planes[k, 2] = ptz
        planes[k, 3] = nx
        planes[k, 4] = ny
        planes[k, 5] = nz
        k += 1
    return k
