"""Second-order pieces of the hybrid step: bounded input, velocity relaxation, smooth changes.

The paper's agents are double integrators (``dP/dt = V``, ``dV/dt = u``).  This module holds the
per-step pieces that keep a run physical when ``[agents] max_accel`` is set, and the smooth
formation changes of ``[[formation.changes]] transition``.  Every piece is a pure array
function or a numba kernel over preallocated arrays, so that a compiled hybrid step can call
them; :mod:`orcaform.simulation` only composes them.

* :func:`saturate` — the formation input ``u`` clipped to ``|u_i| <= max_accel_i`` (its
  direction kept); returns how many rows were clipped.
* :func:`relax_velocities` — AVO's motion model over one step: the velocity relaxes
  exponentially towards the avoidance's new velocity with time constant ``accel_interval``.
* :func:`smoothstep5` and :class:`OffsetPlan` — the quintic blend of the offsets during a
  transition, with the feed-forward ``Hdot`` and ``Hddot`` the controller needs so that the
  error dynamics stay ``de/dt = M e`` (Lemma 2 unchanged).

The integration with ``max_accel`` (docs/avo.md, "The hybrid loop with bounded
acceleration"): with ``accel_interval <= dt`` the agent takes AVO's new velocity at once
(AVO2's own update, ``V <- v_new``); AVO keeps ``|v_new - V| <= max_accel * accel_interval <=
max_accel * dt``.  With ``accel_interval = delta > dt`` AVO plans with the relaxation
``v(t) = v_new + (V - v_new) exp(-t / delta)``, and the loop follows that model over the step:
``V <- v_new + (V - v_new) exp(-dt / delta)``, so ``|dV| = (1 - exp(-dt/delta)) |v_new - V| <=
(1 - exp(-dt/delta)) max_accel delta < max_accel dt`` (because ``1 - exp(-x) < x``).  The
position then advances with the new velocity, ``P <- P + V dt``, as in every other mode.  In
formation scenarios, where the preferred velocity ``V + u dt`` stands for an acceleration
``u``, AVO is then asked for ``V + u dt / (1 - exp(-dt/delta))``, so that the relaxed step is
``u dt`` when nothing is in the way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .config import KERNEL_FLAGS

__all__ = [
    "SMOOTHSTEP_PEAK_D1",
    "SMOOTHSTEP_PEAK_D2",
    "OffsetPlan",
    "relax_velocities",
    "saturate",
    "smoothstep5",
    "transition_peak_input",
]

#: max of s'(x) and |s''(x)| for the quintic smoothstep s(x) = 10x³ - 15x⁴ + 6x⁵ on [0, 1]:
#: s' = 30x²(1 - x)², largest at x = 1/2 (15/8); s'' = 60x(1 - x)(1 - 2x), largest at
#: x = 1/2 ± sqrt(3)/6 (10 / sqrt(3)).
SMOOTHSTEP_PEAK_D1 = 15.0 / 8.0
SMOOTHSTEP_PEAK_D2 = 10.0 / math.sqrt(3.0)


@njit(**KERNEL_FLAGS)
def saturate(u, max_accel, out):
    """Clip each row of ``u`` (n, d) to length ``max_accel[i]`` (n,), keeping its direction.

    Writes into ``out`` (may be ``u`` itself) and returns the number of rows clipped.  Rows
    within the limit are copied bit for bit.
    """
    count = 0
    d = u.shape[1]
    for i in range(u.shape[0]):
        sq = 0.0
        for j in range(d):
            sq += u[i, j] * u[i, j]
        norm = math.sqrt(sq)
        a = max_accel[i]
        k = 1.0
        if norm > a:
            k = a / norm
            count += 1
        for j in range(d):
            out[i, j] = u[i, j] * k if norm > a else u[i, j]
    return count


@njit(**KERNEL_FLAGS)
def relax_velocities(v, v_new, dt, accel_interval, out):
    """One step of AVO's motion model: ``out = v_new + (v - v_new) exp(-dt / delta)`` for
    agents with ``delta = accel_interval[i] > dt``, and ``out = v_new`` (AVO2's update) for
    ``delta <= dt``.  All arrays (n, 2), ``accel_interval`` (n,); ``out`` may be ``v_new``."""
    for i in range(v.shape[0]):
        delta = accel_interval[i]
        if delta > dt:
            f = math.exp(-dt / delta)
            out[i, 0] = v_new[i, 0] + (v[i, 0] - v_new[i, 0]) * f
            out[i, 1] = v_new[i, 1] + (v[i, 1] - v_new[i, 1]) * f
        else:
            out[i, 0] = v_new[i, 0]
            out[i, 1] = v_new[i, 1]


def smoothstep5(x: np.ndarray | float) -> tuple:
    """The quintic smoothstep and its first two derivatives at ``x`` (clipped to [0, 1]).

    ``s = 10x³ - 15x⁴ + 6x⁵``: ``s(0) = 0``, ``s(1) = 1``, and ``s', s''`` vanish at both ends,
    so offsets blended with it are C² in time (no jump in the feed-forward acceleration).
    """
    x = np.clip(x, 0.0, 1.0)
    s = x * x * x * (10.0 + x * (-15.0 + 6.0 * x))
    d1 = 30.0 * x * x * (1.0 - x) * (1.0 - x)
    d2 = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x)
    return s, d1, d2


def transition_peak_input(h_from: np.ndarray, h_to: np.ndarray, duration: float) -> dict:
    """What a transition of ``duration`` seconds from offsets ``h_from`` to ``h_to`` costs.

    Returns ``{"peak_offset_speed": max_i |dH_i| 15/(8T), "peak_feedforward": max_i |dH_i|
    10/(sqrt(3) T²)}`` (m/s and m/s²): with the formation error at zero, the input ``u`` of
    follower i is the leader's acceleration plus ``Hddot_i``, so the transition adds at most
    ``peak_feedforward`` to ``|u|``.  An instant change (``duration = 0``) is an error step
    of ``max_i |dH_i|`` instead, which the feedback answers with ``k1 lambda_max |dH|``-size
    inputs.
    """
    dh = float(np.max(np.hypot(*(np.asarray(h_to) - np.asarray(h_from)).T))) if len(h_to) else 0.0
    if duration <= 0.0:
        return {"max_offset_change": dh, "peak_offset_speed": math.inf if dh else 0.0,
                "peak_feedforward": math.inf if dh else 0.0}
    return {"max_offset_change": dh,
            "peak_offset_speed": dh * SMOOTHSTEP_PEAK_D1 / duration,
            "peak_feedforward": dh * SMOOTHSTEP_PEAK_D2 / duration**2}


@dataclass(frozen=True)
class OffsetPlan:
    """Offsets over time: phases ``offsets[c]`` from ``times[c]`` on (``times[0] = 0``), each
    change blended from the previous offsets over ``transitions[c]`` seconds (0 = instant).

    :meth:`at` gives ``(H, Hdot, Hddot)`` (each (n, 2)) at time t and whether t lies inside a
    blend (outside, ``Hdot = Hddot = 0`` and ``H`` is the phase's offsets array itself).
    """

    times: tuple[float, ...]
    offsets: tuple[np.ndarray, ...]
    transitions: tuple[float, ...]

    def window(self, phase: int) -> tuple[float, float]:
        """Start and end (s) of the blend into ``phase`` (equal when instant)."""
        t0 = self.times[phase]
        return t0, t0 + self.transitions[phase]

    def at(self, phase: int, t: float) -> tuple[np.ndarray, np.ndarray | None,
                                                np.ndarray | None]:
        """``(H, Hdot, Hddot)`` at time ``t`` in ``phase`` (the index of the last change with
        ``times[c] <= t``, as the loop computes it); ``Hdot, Hddot`` are None outside a blend."""
        t0, t1 = self.window(phase)
        if phase == 0 or not t < t1:
            return self.offsets[phase], None, None
        T = self.transitions[phase]
        s, d1, d2 = smoothstep5((t - t0) / T)
        dh = self.offsets[phase] - self.offsets[phase - 1]
        return (self.offsets[phase - 1] + float(s) * dh, (float(d1) / T) * dh,
                (float(d2) / (T * T)) * dh)


def offset_plan(scenario) -> OffsetPlan:
    """The :class:`OffsetPlan` of a formation scenario (change times at their steps)."""
    f = scenario.formation
    transitions = tuple(f.transitions) if f.transitions else (0.0,) * len(f.changes)
    times = (0.0,) + tuple(k * scenario.dt for k in scenario.change_steps())
    return OffsetPlan(times=times, offsets=(f.offsets,) + tuple(h for _, h in f.changes),
                      transitions=(0.0,) + transitions)


def avo_stepper(scenario):
    """``(P, V, v_pref) -> V_next`` for ``method = "avo"``: AVO's new velocity, then the
    velocity relaxation of AVO's motion model over one step (see the module docstring)."""
    from .avo import AvoSolver

    a = scenario.agents
    n = a.n
    dt = float(scenario.dt)
    delta = (np.full(n, dt) if a.accel_interval is None
             else np.ascontiguousarray(a.accel_interval, dtype=np.float64))
    solver = AvoSolver(n, time_step=dt, radius=a.radius, max_speed=a.max_speed,
                       max_accel=a.max_accel, accel_interval=delta,
                       neighbor_dist=a.neighbor_dist, max_neighbors=a.max_neighbors,
                       time_horizon=a.time_horizon)
    relax = bool(np.any(delta > dt))
    # A formation's preferred velocity V + u dt encodes an acceleration u.  Under the
    # relaxation, a target v_new moves V by (1 - exp(-dt/delta)) (v_new - V) in a step, so
    # the target for u is V + u dt / (1 - exp(-dt/delta)): unobstructed, the loop then keeps
    # V <- V + u dt.  A goal scenario's preferred velocity is a target velocity (AVO2's
    # meaning) and is passed on as it is.
    x = dt / delta
    gain = np.where(delta > dt, 1.0 / -np.expm1(-x), 1.0)[:, None]
    scale = relax and scenario.is_formation

    def step(p: np.ndarray, v: np.ndarray, vp: np.ndarray) -> np.ndarray:
        if scale:
            vp = v + (vp - v) * gain
        v_new = solver(p, v, vp)
        if relax:
            relax_velocities(v, v_new, dt, delta, v_new)
        return v_new

    return step


def circle_goal_velocities(positions: np.ndarray, goals: np.ndarray,
                           pref_speed: np.ndarray) -> np.ndarray:
    """RVO2's and AVO2's Circle.cc rule: ``g = goal - position``; ``g / |g| * pref_speed``
    when ``|g|² > 1``, else ``g * pref_speed`` (``agents.goal_rule = "circle"``)."""
    g = goals - positions
    far = np.sum(g * g, axis=1) > 1.0
    out = g.copy()
    out[far] = g[far] * (1.0 / np.sqrt(np.sum(g[far] ** 2, axis=1)))[:, None]
    return out * pref_speed[:, None]


def saturation_check(scenario, max_accel=None) -> dict:
    """For ``orcaform check``: the non-saturating region of a formation scenario.

    ``max_accel`` (scalar or (N,), m/s²) defaults to the scenario's ``agents.max_accel``.  The
    feed-forward bound is the largest leader acceleration over the run (sampled at every
    step) plus, per follower, the largest ``|Hddot_i|`` of the smooth transitions.  Reports the
    Lyapunov level ``c*``, the ball radius, and where the scenario's own errors lie: the
    initial error and, for each instant change, the error jump ``[dH; 0]`` it causes (both
    must satisfy ``W <= c*`` for the linear analysis to cover the clipped loop).
    """
    from .stability import saturation_region

    a = scenario.agents.max_accel if max_accel is None else max_accel
    if a is None:
        return {}
    sc = scenario
    times = np.arange(sc.n_steps + 1) * sc.dt
    lp, lv, la = (np.asarray(x, dtype=np.float64) for x in sc.leader_trajectory().state(times))
    lead = float(np.max(np.linalg.norm(la, axis=1))) if la.size else 0.0
    plan = offset_plan(sc)
    hdd = np.zeros(sc.n_agents)
    jumps = []
    for c in range(1, len(plan.offsets)):
        dh = plan.offsets[c] - plan.offsets[c - 1]
        T = plan.transitions[c]
        if T > 0:
            hdd = np.maximum(hdd, np.linalg.norm(dh, axis=1) * SMOOTHSTEP_PEAK_D2 / T**2)
        else:
            jumps.append((plan.times[c], dh))
    topo = sc.topology()
    n = sc.n_agents
    # The level set of Q = I is needlessly thin along the position errors; among
    # Q = diag(q I, I) keep the one whose region contains the largest ball (small N only).
    best, best_q = None, 1.0
    for q in (np.logspace(-3, 1, 17) if n <= 300 else [1.0]):
        Q = np.diag(np.r_[np.full(n, q), np.ones(n)])
        r = saturation_region(topo, sc.k1, sc.k2, a, feedforward=lead + hdd, Q=Q)
        if best is None or r.ball_radius > best.ball_radius:
            best, best_q = r, float(q)
    region = best
    e_p = sc.agents.positions - lp[0] - sc.formation.offsets
    e_v = sc.agents.velocities - lv[0]
    linear_peak = None
    if n <= 300:
        # Exact for the unclipped loop: iterate the discrete error map from e(0) over the run
        # and take the largest |u_i| = |k_i . e| (plus the feed-forward bound).
        from .stability import discrete_matrix

        a_d = discrete_matrix(topo, sc.k1, sc.k2, sc.dt, compact=True)
        gd = topo.lb_matrix().toarray()
        kmat = np.hstack([-sc.k1 * gd, -sc.k2 * gd])
        e = np.concatenate([e_p, e_v], axis=0)
        peak = 0.0
        for _ in range(min(sc.n_steps, 20000)):
            peak = max(peak, float(np.max(np.linalg.norm(kmat @ e, axis=1))))
            e = a_d @ e
        linear_peak = peak + float(np.max(lead + hdd))
    out = {
        "lyapunov_Q": f"diag({best_q:.3g} I, I)",
        "initial_linear_peak_input": linear_peak,
        "max_accel": region.max_accel.tolist(),
        "feedforward_max": float(region.feedforward.max()),
        "leader_acceleration_max": lead,
        "level": region.level,
        "ball_radius": region.ball_radius,
        "initial_W": region.value(e_p, e_v),
        "initial_inside": region.inside(e_p, e_v),
        "initial_peak_input_bound": float(region.peak_input(e_p, e_v).max()),
        "transition_peak_feedforward": [
            transition_peak_input(plan.offsets[c - 1], plan.offsets[c],
                                  plan.transitions[c])["peak_feedforward"]
            for c in range(1, len(plan.offsets)) if plan.transitions[c] > 0],
        "instant_changes": [
            {"time": float(t), "W": region.value(dh, np.zeros_like(dh)),
             "inside": region.inside(dh, np.zeros_like(dh))} for t, dh in jumps],
    }
    return out


def format_saturation_check(d: dict) -> str:
    """Plain text of :func:`saturation_check` for the CLI."""
    if not d:
        return ""
    a = d["max_accel"]
    a_txt = f"{a[0]:g}" if len(set(a)) == 1 else f"{min(a):g}..{max(a):g}"
    lines = [
        f"input saturation (max_accel = {a_txt} m/s^2):",
        f"  u never saturates while W(e) = e^T P e <= {d['level']:.4g} (Lyapunov level set, "
        f"Q = {d['lyapunov_Q']}; feed-forward up to {d['feedforward_max']:.3g} m/s^2),",
        f"  e.g. for every |e(0)| <= {d['ball_radius']:.4g} (positions m and velocities m/s "
        "together)",
        f"  initial error: W = {d['initial_W']:.4g} -> "
        + ("inside: Lemma 2's linear analysis covers the clipped loop" if d["initial_inside"]
           else f"OUTSIDE: u may saturate (level-set bound "
                f"{d['initial_peak_input_bound']:.3g} m/s^2); the clipped loop is then not the "
                "linear one"),
    ]
    if d["initial_linear_peak_input"] is not None:
        lines.append(f"  the unclipped linear loop from this initial error peaks at |u| = "
                     f"{d['initial_linear_peak_input']:.4g} m/s^2 (exact, discrete loop, "
                     "feed-forward bound included)")
    for peak in d["transition_peak_feedforward"]:
        lines.append(f"  smooth transition: feed-forward |Hddot| up to {peak:.3g} m/s^2")
    for ch in d["instant_changes"]:
        lines.append(f"  instant change at t = {ch['time']:g} s: error jump W = {ch['W']:.4g} "
                     + ("(inside)" if ch["inside"] else "(OUTSIDE: u will saturate; use "
                        "transition = T)"))
    return "\n".join(lines)

