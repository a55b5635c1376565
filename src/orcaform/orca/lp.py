"""The three small linear programs of ORCA (numba kernels, serial, no allocation).

A constraint line ``k`` is row ``lines[k] = (point_x, point_y, dir_x, dir_y)`` with a unit
direction; the allowed half-plane lies to the *left* of the direction, i.e. a velocity ``v``
violates line ``k`` when ``det(dir, point - v) > 0``.  The optimisation disc is the max-speed
circle of radius ``radius`` (velocity units) centred at the origin.

The kernels follow RVO2's ``linearProgram1/2/3`` step by step (the same case split, the same
epsilon and the same order of lines), so that a float64 run agrees with RVO2's double build to
rounding.  Results are returned as tuples instead of being written through a reference, which
lets numba keep them in registers.
"""

from __future__ import annotations

import math

from numba import njit

from ..config import INLINE_FLAGS, KERNEL_FLAGS, RVO_EPSILON

__all__ = ["linear_program1", "linear_program2", "linear_program3"]

_EPS = RVO_EPSILON


@njit(**INLINE_FLAGS)
def linear_program1(lines, line_no, radius, opt_x, opt_y, direction_opt):
    """Optimise on line ``line_no`` subject to lines ``0..line_no-1`` and the speed circle.

    Parameters
    ----------
    lines : (L, 4) float64
        Constraint lines, see the module docstring.
    line_no : int
        The line to move along.
    radius : float
        Radius of the speed circle.
    opt_x, opt_y : float
        Preferred velocity (closest-point mode) or a unit direction (direction mode).
    direction_opt : bool
        Maximise along ``opt`` instead of minimising the distance to it.

    Returns
    -------
    ok : bool
        False when the 1-D problem is infeasible.
    x, y : float
        The optimum on the line (meaningless when ``ok`` is False).
    """
    ppx = lines[line_no, 0]
    ppy = lines[line_no, 1]
    ddx = lines[line_no, 2]
    ddy = lines[line_no, 3]
    dot = ppx * ddx + ppy * ddy
    discriminant = dot * dot + radius * radius - (ppx * ppx + ppy * ppy)
    if discriminant < 0.0:
        # The speed circle lies entirely on the forbidden side of this line.
        return False, 0.0, 0.0
    sqrt_disc = math.sqrt(discriminant)
    t_left = -dot - sqrt_disc
    t_right = -dot + sqrt_disc

    for i in range(line_no):
        qx = lines[i, 0]
        qy = lines[i, 1]
        ex = lines[i, 2]
        ey = lines[i, 3]
        denominator = ddx * ey - ddy * ex
        numerator = ex * (ppy - qy) - ey * (ppx - qx)
        if abs(denominator) <= _EPS:
            # Lines line_no and i are (almost) parallel.
            if numerator < 0.0:
                return False, 0.0, 0.0
            continue
        t = numerator / denominator
        if denominator >= 0.0:
            # Line i bounds line line_no on the right.
            if t < t_right:
                t_right = t
        else:
            # Line i bounds line line_no on the left.
            if t > t_left:
                t_left = t
        if t_left > t_right:
            return False, 0.0, 0.0

    if direction_opt:
        if opt_x * ddx + opt_y * ddy > 0.0:
            return True, ppx + t_right * ddx, ppy + t_right * ddy
        return True, ppx + t_left * ddx, ppy + t_left * ddy

    t = ddx * (opt_x - ppx) + ddy * (opt_y - ppy)
    if t < t_left:
        t = t_left
    elif t > t_right:
        t = t_right
    return True, ppx + t * ddx, ppy + t * ddy


@njit(**INLINE_FLAGS)
def linear_program2(lines, n_lines, radius, opt_x, opt_y, direction_opt):
    """Solve the 2-D program over lines ``0..n_lines-1`` and the speed circle (RVO2's LP2).

    Parameters
    ----------
    lines : (L, 4) float64
        Constraint lines; only the first ``n_lines`` rows are read.
    n_lines : int
        Number of lines in use.
    radius : float
        Radius of the speed circle.
    opt_x, opt_y : float
        Preferred velocity, or a unit direction when ``direction_opt``.
    direction_opt : bool
        Maximise along ``opt`` instead of minimising the distance to it.

    Returns
    -------
    fail : int
        ``n_lines`` on success, else the index of the first line that could not be satisfied.
    x, y : float
        The optimum; on failure the best result before line ``fail``.
    """
    if direction_opt:
        # opt is a unit vector here: start from the extreme point of the circle.
        rx = opt_x * radius
        ry = opt_y * radius
    else:
        opt_sq = opt_x * opt_x + opt_y * opt_y
        if opt_sq > radius * radius:
            inv_norm = 1.0 / math.sqrt(opt_sq)
            rx = opt_x * inv_norm * radius
            ry = opt_y * inv_norm * radius
        else:
            rx = opt_x
            ry = opt_y

    for i in range(n_lines):
        if lines[i, 2] * (lines[i, 1] - ry) - lines[i, 3] * (lines[i, 0] - rx) > 0.0:
            # The current result violates line i: re-optimise on that line.
            ok, nx, ny = linear_program1(lines, i, radius, opt_x, opt_y, direction_opt)
            if not ok:
                return i, rx, ry
            rx = nx
            ry = ny
    return n_lines, rx, ry


@njit(**KERNEL_FLAGS)
def linear_program3(lines, n_lines, n_obst_lines, begin_line, radius, res_x, res_y, proj_lines):
    """Least-violation fallback when LP2 fails at ``begin_line`` (RVO2's LP3).

    Obstacle lines (the first ``n_obst_lines``) stay hard; agent lines are relaxed so that the
    largest violation distance is minimised.

    Parameters
    ----------
    lines : (L, 4) float64
        Constraint lines, obstacle lines first.
    n_lines, n_obst_lines, begin_line : int
        Lines in use, how many of them come from obstacles, and the line LP2 failed on.
    radius : float
        Radius of the speed circle.
    res_x, res_y : float
        LP2's partial result.
    proj_lines : (L, 4) float64
        Scratch for the projected lines (overwritten).

    Returns
    -------
    x, y : float
        The new velocity.
    """
    distance = 0.0
    for i in range(begin_line, n_lines):
        ppx = lines[i, 0]
        ppy = lines[i, 1]
        ddx = lines[i, 2]
        ddy = lines[i, 3]
        if ddx * (ppy - res_y) - ddy * (ppx - res_x) > distance:
            # The result violates line i by more than the current penetration.
            for k in range(n_obst_lines):
                proj_lines[k, 0] = lines[k, 0]
                proj_lines[k, 1] = lines[k, 1]
                proj_lines[k, 2] = lines[k, 2]
                proj_lines[k, 3] = lines[k, 3]
            n_proj = n_obst_lines
            for j in range(n_obst_lines, i):
                qx = lines[j, 0]
                qy = lines[j, 1]
                ex = lines[j, 2]
                ey = lines[j, 3]
                determinant = ddx * ey - ddy * ex
                if abs(determinant) <= _EPS:
                    # Lines i and j are (almost) parallel.
                    if ddx * ex + ddy * ey > 0.0:
                        # Same direction: line j adds nothing.
                        continue
                    # Opposite directions: the bisector runs through the midpoint.
                    lx = 0.5 * (ppx + qx)
                    ly = 0.5 * (ppy + qy)
                else:
                    s = (ex * (ppy - qy) - ey * (ppx - qx)) / determinant
                    lx = ppx + s * ddx
                    ly = ppy + s * ddy
                bx = ex - ddx
                by = ey - ddy
                inv_blen = 1.0 / math.sqrt(bx * bx + by * by)
                proj_lines[n_proj, 0] = lx
                proj_lines[n_proj, 1] = ly
                proj_lines[n_proj, 2] = bx * inv_blen
                proj_lines[n_proj, 3] = by * inv_blen
                n_proj += 1

            fail, nx, ny = linear_program2(proj_lines, n_proj, radius, -ddy, ddx, True)
            if fail >= n_proj:
                # Otherwise (in principle impossible; rounding) keep the previous result.
                res_x = nx
                res_y = ny
            distance = ddx * (ppy - res_y) - ddy * (ppx - res_x)
    return res_x, res_y
