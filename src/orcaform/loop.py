"""The hybrid step compiled: a whole run in numba, no Python per step.

:class:`~orcaform.simulation.Simulation` runs the hybrid method step by step in Python
(controller, preferred velocity, ORCA, integration, records).  For a small formation nearly
all of that time is the Python around tiny kernel calls.  This module composes the same
compiled pieces into one loop over the steps:

1. the controller: :func:`orcaform.formation.consensus_serial` (eq. 3; knows nothing of ORCA),
   or straight-to-goal preferred velocities in goal scenarios;
2. the preferred velocity ``v_pref = V + u dt``; where the jam resolver
   (:func:`orcaform.deadlock.jam_step`) finds an agent jammed, its detour velocity
   (:func:`orcaform.deadlock.detour_velocities`); plus the pre-drawn perturbation, clamped to
   ``max_speed`` (:func:`clamp_speed_into`, the arithmetic of
   :func:`orcaform.simulation.clamp_speed`);
3. avoidance: :func:`orcaform.orca.api.orca_step` (knows nothing of formations), or none;
4. integration ``V <- v_new``, ``P <- P + v_new dt`` and the recorded rows.

Each piece does the same floating-point operations in the same order as the Python loop, so
the results are bit for bit the same (``tests/test_loop.py`` checks it on every shipped
scenario).  The loop is entered once per block of steps (:func:`run_steps`); a progress bar
is updated between blocks.

Which configurations it covers is decided by
:func:`orcaform.simulation.compiled_loop_support`; the others run the Python loop.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .config import KERNEL_FLAGS
from .deadlock import detour_velocities, jam_step
from .formation import consensus_serial
from .orca.api import orca_step
from .safety import safety_driver

__all__ = ["clamp_speed_into", "goal_velocities_into", "pairwise_sum", "run_steps"]


@njit(**KERNEL_FLAGS)
def pairwise_sum(a, n):
    """``np.sum(a[:n])`` bit for bit: numpy's pairwise summation of a contiguous float64 array
    (a plain loop below 8 elements, eight accumulators up to 128, halves above)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    if n <= 128:
        r0, r1, r2, r3 = a[0], a[1], a[2], a[3]
        r4, r5, r6, r7 = a[4], a[5], a[6], a[7]
        i = 8
        while i < n - (n % 8):
            r0 += a[i]
            r1 += a[i + 1]
            r2 += a[i + 2]
            r3 += a[i + 3]
            r4 += a[i + 4]
            r5 += a[i + 5]
            r6 += a[i + 6]
            r7 += a[i + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            res += a[i]
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return pairwise_sum(a, n2) + pairwise_sum(a[n2:], n - n2)


@njit(**KERNEL_FLAGS)
def clamp_speed_into(vp, max_speed):
    """Scale each row of ``vp`` (n, 2) down to at most ``max_speed`` (n,), in place.

    The arithmetic of :func:`orcaform.simulation.clamp_speed`: ``|v|`` by ``hypot``, rows at
    or below the limit untouched, the others multiplied by ``max_speed / |v|``.
    """
    for i in range(vp.shape[0]):
        s = math.hypot(vp[i, 0], vp[i, 1])
        if s > max_speed[i]:
            f = max_speed[i] / s
            vp[i, 0] *= f
            vp[i, 1] *= f


@njit(**KERNEL_FLAGS)
def goal_velocities_into(p, goals, pref_speed, dt, out):
    """:func:`orcaform.simulation.goal_velocities` into ``out`` (n, 2), same arithmetic."""
    for i in range(p.shape[0]):
        gx = goals[i, 0] - p[i, 0]
        gy = goals[i, 1] - p[i, 1]
        dist = math.hypot(gx, gy)
        if dist > pref_speed[i] * dt:
            f = pref_speed[i] / dist
            out[i, 0] = gx * f
            out[i, 1] = gy * f
        else:
            out[i, 0] = gx / dt
            out[i, 1] = gy / dt


@njit(**KERNEL_FLAGS)
def _preferred(k, formation, ctl_args, h, lp, lv, la, goals, pref_speed, dt, p, v, u, pl, vl,
               al, vp):
    """The controller's preferred velocities of step ``k`` into ``vp`` (``u``, ``pl``, ``vl``,
    ``al`` are scratch: the leader's state of step ``k`` is copied into them, which costs
    less than a view per step); the jam resolver (:func:`_steer_jammed`) and the
    perturbation (:func:`_perturb`) follow."""
    n = p.shape[0]
    if formation:
        indptr, indices, a, b, k1, k2 = ctl_args
        for c in range(2):
            pl[c] = lp[k, c]
            vl[c] = lv[k, c]
            al[c] = la[k, c]
        consensus_serial(indptr, indices, a, b, p, v, h, k1, k2, pl, vl, al, u)
        for i in range(n):
            vp[i, 0] = v[i, 0] + u[i, 0] * dt
            vp[i, 1] = v[i, 1] + u[i, 1] * dt
    else:
        goal_velocities_into(p, goals, pref_speed, dt, vp)


@njit(**KERNEL_FLAGS)
def _steer_jammed(k, formation, h, goals, pl, vl, p, dt, jam, reset, vp, err):
    """The jam resolver on step ``k``: where it finds an agent jammed, its detour velocity
    replaces its preferred one in ``vp``.  ``jam = (on, state, params, speed, rate)``;
    ``reset``: the formation changed at this step; ``err`` is scratch.  (Called only when the
    resolver is on: passing its state costs more than the rest of a 4-agent step.)"""
    n = p.shape[0]
    _, jam_state, jam_params, jam_speed, jam_rate = jam
    # the arithmetic of Simulation.run: err = P - P_L - H (formation) or P - goals
    for i in range(n):
        if formation:
            err[i, 0] = p[i, 0] - pl[0] - h[i, 0]
            err[i, 1] = p[i, 1] - pl[1] - h[i, 1]
        else:
            err[i, 0] = p[i, 0] - goals[i, 0]
            err[i, 1] = p[i, 1] - goals[i, 1]
    if jam_step(k, err, reset, jam_state, jam_params) > 0:
        sx = vl[0] if formation else 0.0
        sy = vl[1] if formation else 0.0
        detour_velocities(vp, err, jam_state[9], jam_state[3], sx, sy, jam_speed, jam_rate, dt)


@njit(**KERNEL_FLAGS)
def _perturb(k, noise, max_speed, vp):
    """Add step ``k``'s pre-drawn perturbation (none when ``noise`` is empty) to ``vp`` and
    clamp it to ``max_speed``."""
    if noise.shape[0] > 0:
        for i in range(vp.shape[0]):
            vp[i, 0] = vp[i, 0] + noise[k, i, 0]
            vp[i, 1] = vp[i, 1] + noise[k, i, 1]
    clamp_speed_into(vp, max_speed)


@njit(**KERNEL_FLAGS)
def _record(row, p, v, vp, out_pos, out_vel, out_pref):
    for i in range(p.shape[0]):
        for c in range(2):
            out_pos[row, i, c] = p[i, c]
            out_vel[row, i, c] = v[i, c]
            out_pref[row, i, c] = vp[i, c]


@njit(**KERNEL_FLAGS)
def run_steps(k_start, k_stop, n_steps, row, formation, ctl_args, offsets, phase_of_step,
              lp, lv, la, goals, pref_speed, noise, max_speed, dt, avoid, solver_args, rec,
              p, v, out_pos, out_vel, out_pref, jam, safety):
    """Steps ``k_start .. k_stop - 1`` of a run, in place; returns the next record row.

    Parameters
    ----------
    k_start, k_stop : int
        Step range; ``k_stop == n_steps`` also records the final row.
    n_steps : int
        Steps in the whole run.
    row : int
        Next row of the records to fill.
    formation : bool
        Consensus controller (``ctl_args`` from
        :meth:`~orcaform.formation.ConsensusController.kernel_args`, ``offsets`` (phases, n,
        2), ``phase_of_step`` (n_steps + 1,), leader ``lp, lv, la`` (n_steps + 1, 2)); else
        goal scenario (``goals`` (n, 2), ``pref_speed`` (n,)).
    noise : (n_steps + 1, n, 2) or (0, n, 2) float64
        The perturbation added to each step's preferred velocity (none when empty).
    max_speed : (n,) float64
    dt : float
    avoid : bool
        ORCA on (``solver_args`` from :meth:`~orcaform.orca.api.VelocitySolver.kernel_args`).
    rec : (T,) int64
        Recorded steps.
    p, v : (n, 2) float64
        State, updated in place.
    out_pos, out_vel, out_pref : (T, n, 2) float64
        Records: state and preferred velocity at each recorded step.
    safety : tuple
        ``(on, args, acted, dv_max, dv_sum)``: the safety layer (``args`` from
        :meth:`~orcaform.safety.SafetyFilter.kernel_args`) after avoidance, and its per-step
        records (n_steps,) (the arithmetic of Simulation.run's Python loop).
    jam : tuple
        ``(on, state, params, speed, rate)``: the jam resolver (``state``, ``params`` from
        :meth:`~orcaform.deadlock.JamResolver.kernel_state` / ``kernel_params``, updated in
        place; ``speed`` (n,) and ``rate`` of :func:`~orcaform.deadlock.detour_velocities`).
    """
    n = p.shape[0]
    u = np.empty((n, 2))
    vp = np.empty((n, 2))
    v_new = np.empty((n, 2))
    pl = np.empty(2)
    vl = np.empty(2)
    al = np.empty(2)
    err = np.empty((n, 2))
    safety_on, sa, acted, dv_max, dv_sum = safety
    v_safe = np.empty((n, 2))
    changed = np.zeros(n, dtype=np.bool_)
    dv = np.empty(n)
    jam_on = jam[0]
    phase = phase_of_step[k_start]
    h = offsets[phase]
    for k in range(k_start, k_stop):
        if phase_of_step[k] != phase:
            phase = phase_of_step[k]
            h = offsets[phase]
        reset = formation and k > 0 and phase_of_step[k] != phase_of_step[k - 1]
        _preferred(k, formation, ctl_args, h, lp, lv, la, goals, pref_speed, dt, p, v, u, pl, vl,
                   al, vp)
        if jam_on:
            _steer_jammed(k, formation, h, goals, pl, vl, p, dt, jam, reset, vp, err)
        _perturb(k, noise, max_speed, vp)
        if k == rec[row]:
            _record(row, p, v, vp, out_pos, out_vel, out_pref)
            row += 1
        if avoid:
            orca_step(p, v, vp, solver_args, v_new)
            if safety_on:
                safety_driver(p, v, v_new, sa[0], sa[1], sa[2], sa[3], sa[4], sa[5], sa[6],
                              sa[7], sa[8], True, v_safe, changed, sa[9], sa[10])
                m = 0
                for i in range(n):
                    if changed[i]:
                        dv[m] = math.hypot(v_safe[i, 0] - v_new[i, 0],
                                           v_safe[i, 1] - v_new[i, 1])
                        m += 1
                if m > 0:
                    acted[k] = m
                    top = dv[0]
                    for j in range(1, m):
                        top = max(top, dv[j])
                    dv_max[k] = top
                    dv_sum[k] = pairwise_sum(dv, m)
                for i in range(n):
                    v_new[i, 0] = v_safe[i, 0]
                    v_new[i, 1] = v_safe[i, 1]
        else:
            for i in range(n):
                v_new[i, 0] = vp[i, 0]
                v_new[i, 1] = vp[i, 1]
        for i in range(n):
            v[i, 0] = v_new[i, 0]
            v[i, 1] = v_new[i, 1]
            p[i, 0] = p[i, 0] + v_new[i, 0] * dt
            p[i, 1] = p[i, 1] + v_new[i, 1] * dt
    if k_stop == n_steps:
        _preferred(n_steps, formation, ctl_args, offsets[phase_of_step[n_steps]], lp, lv, la,
                   goals, pref_speed, dt, p, v, u, pl, vl, al, vp)
        _perturb(n_steps, noise, max_speed, vp)  # (no jam resolution for the final record)
        _record(row, p, v, vp, out_pos, out_vel, out_pref)
        row += 1
    return row
