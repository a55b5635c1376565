"""Metrics of a run: safety, formation quality, effort and deadlock.

:func:`compute_metrics` turns a :class:`~orcaform.simulation.SimulationResult` into a JSON-able
dict (``metrics.json``).  Everything is measured on the recorded rows (all steps unless the
scenario sets ``record_every > 1``).  Keys:

``min_clearance`` (m)
    Minimum over rows and agent pairs of ``distance - (r_i + r_j)``; ``>= 0`` means no two
    agents ever overlap.  ``min_clearance_time``, ``min_clearance_pair`` (1-based ids).
``collisions``
    Number of (row, pair) combinations with negative clearance; ``first_collision_time``.
``min_obstacle_clearance`` (m)
    Minimum over rows and agents of the distance to the nearest obstacle edge minus the
    radius (negative inside a solid obstacle); ``obstacle_collisions`` counts (row, agent).
    In 3-D runs the obstacles are spheres and boxes (:mod:`orcaform.solids`): the signed
    distance to the nearest one minus the radius.

Every distance and speed is a Euclidean norm in the run's dimension (2 or 3).
``formation_error_max``, ``formation_error_rms`` (m)
    Max and RMS over agents of ``|P_i - P_L - H_i|`` at the end (goal scenarios: the
    distance to the goal).  ``phases`` holds the same at the end of each formation phase,
    with the phase's ``settle_time``.
``settle_time`` (s)
    For the first phase (after the start); ``settle_times`` lists one per phase: the time
    from the phase start until every agent is within ``settle_tolerance`` of its slot and
    stays there until the phase ends (``None`` when that never happens).
``path_length_max``, ``path_length_mean``, ``path_length`` (per agent, m); ``peak_speed``
(m/s); ``peak_acceleration`` (m/s², largest ``|dV| / dt`` between rows).
``avoidance_method``, ``max_accel`` (m/s², the largest limit; None = unbounded),
``saturated_step_share`` (share of steps in which some agent's formation input ``u`` was
clipped to ``max_accel``; None without a limit) and ``saturated_agent_step_share`` (share of
agent-steps).
``deadlock``
    True when some agent is farther than ``deadlock_distance`` from its slot (goal) and
    is nearly still -- relative to its slot, ``|V_i - V_slot| < deadlock_speed``, or
    relative to the world, ``|V_i| < deadlock_speed`` -- for longer than ``deadlock_time``:
    ORCA's known failure in symmetric crowds, or an agent pressed head-on against an
    obstacle.  ``V_slot`` is the recorded leader velocity in formation scenarios (the
    offsets are constant within a phase, so the slot moves with the leader: an agent jammed
    behind a moving leader drifts along with it, while one pressed against an obstacle
    stops dead) and 0 for goals, where the two tests are the same.
    ``deadlock_agents`` (1-based), ``deadlock_first_time`` and ``deadlock_episodes``
    (``agent, start, end`` of each such stretch) say which and when;
    ``deadlock_unresolved_agents`` are those still stuck at the end of the run.
``safety``
    Whether the safety layer (:mod:`orcaform.safety`) was on; ``safety_steps`` is the number
    of simulation steps in which it altered at least one velocity, ``safety_agent_steps``
    the number of (step, agent) alterations, ``safety_dv_max`` and ``safety_dv_mean`` (m/s)
    the largest and mean ``|v_final - v_avoidance|`` over those alterations, and
    ``safety_first_time`` the time of the first step it acted in.  Counted over every
    simulation step, not only the recorded rows.

``deadlock_resolution``
    What the jam resolver (:mod:`orcaform.deadlock`) did, ``None`` when it was off:
    ``episodes`` (how many times an agent was found jammed), ``cleared`` (episodes after which
    the agent got through), ``gave_up`` (episodes after which it rested), ``by_mechanism``
    (``side``: the consistent right turn, ``perturb``: the seeded random turn),
    ``active_steps`` (steps in which some agent steered to a detour), ``agents`` (1-based),
    ``first_time``, and ``log``: the first 100 episodes as ``agent, detected, mechanism,
    action_end, cleared, gave_up`` (times in s; ``log_truncated`` when there were more).

Tolerances come from the scenario's ``[metrics]`` table (defaults in
``orcaform.scenario.METRICS_DEFAULTS``) or the keyword arguments.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from .config import KERNEL_FLAGS

if TYPE_CHECKING:  # pragma: no cover
    from .simulation import SimulationResult

__all__ = ["compute_metrics", "obstacle_clearance", "pair_clearance"]

_MAX_EPISODES = 100


# --------------------------------------------------------------------------- kernels


@njit(**KERNEL_FLAGS)
def _pair_clearance_kernel(pos, radius, min_out, pair_out, count_out):
    """Per row: min clearance over pairs, its pair, and the number of overlapping pairs."""
    T, n, d = pos.shape[0], pos.shape[1], pos.shape[2]
    for t in range(T):
        best = np.inf
        bi = -1
        bj = -1
        cnt = 0
        for i in range(n):
            ri = radius[i]
            for j in range(i + 1, n):
                # any dimension; in 2-D (0 + dx^2) + dy^2 is dx^2 + dy^2 bit for bit
                s = 0.0
                for k in range(d):
                    dk = pos[t, j, k] - pos[t, i, k]
                    s += dk * dk
                c = math.sqrt(s) - (ri + radius[j])
                if c < 0.0:
                    cnt += 1
                if c < best:
                    best = c
                    bi = i
                    bj = j
        min_out[t] = best
        pair_out[t, 0] = bi
        pair_out[t, 1] = bj
        count_out[t] = cnt


@njit(**KERNEL_FLAGS)
def _obstacle_clearance_kernel(pos, radius, ax, ay, bx, by, poly, solid_inside, n_poly, out):
    """out[t, i] = signed distance from agent i to the obstacles minus its radius."""
    T, n = pos.shape[0], pos.shape[1]
    m = ax.shape[0]
    dist = np.empty(n_poly)
    inside = np.empty(n_poly, dtype=np.bool_)
    for t in range(T):
        for i in range(n):
            px = pos[t, i, 0]
            py = pos[t, i, 1]
            for q in range(n_poly):
                dist[q] = np.inf
                inside[q] = False
            for e in range(m):
                q = poly[e]
                ex = bx[e] - ax[e]
                ey = by[e] - ay[e]
                len_sq = ex * ex + ey * ey
                s = 0.0
                if len_sq > 0.0:
                    s = ((px - ax[e]) * ex + (py - ay[e]) * ey) / len_sq
                    s = min(1.0, max(0.0, s))
                dx = px - (ax[e] + s * ex)
                dy = py - (ay[e] + s * ey)
                d = math.sqrt(dx * dx + dy * dy)
                if d < dist[q]:
                    dist[q] = d
                # even-odd rule (ray toward +x)
                if (ay[e] > py) != (by[e] > py):
                    xc = ax[e] + (py - ay[e]) * ex / ey
                    if px < xc:
                        inside[q] = not inside[q]
            best = np.inf
            for q in range(n_poly):
                d = dist[q]
                if solid_inside[q] >= 0 and inside[q] == (solid_inside[q] == 1):
                    d = -d
                if d < best:
                    best = d
            out[t, i] = best - radius[i]


@njit(**KERNEL_FLAGS)
def _motion_kernel(pos, vel, time, lp, lv, offsets, formation, dl_dist, dl_speed, err, steps,
                   stuck, peaks):
    """The per-row passes of :func:`compute_metrics` over a planar run, in one sweep.

    Each value is computed with the operations, in the order, of the numpy expressions it
    replaces (``tests/test_metrics.py`` checks them bit for bit): ``err[t, i] = |(P - P_L) -
    H|``, ``steps[t, i] = |P[t + 1, i] - P[t, i]|``, ``stuck[t, i] = err > dl_dist and
    (|V| < dl_speed or |V - V_L| < dl_speed)`` (formation; goals: ``|V| < dl_speed``),
    ``peaks = (max |V|, max |V[t + 1] - V[t]| / (t_{t+1} - t_t))``, NaN if any value is NaN
    (as ``np.max``).  Norms by ``hypot``, as ``np.hypot``.
    """
    T, n = pos.shape[0], pos.shape[1]
    peak_v = -np.inf
    peak_a = -np.inf
    for t in range(T):
        for i in range(n):
            ex = (pos[t, i, 0] - lp[t, 0]) - offsets[t, i, 0]
            ey = (pos[t, i, 1] - lp[t, 1]) - offsets[t, i, 1]
            e = math.hypot(ex, ey)
            err[t, i] = e
            sp = math.hypot(vel[t, i, 0], vel[t, i, 1])
            if not sp <= peak_v:  # a larger value, or NaN (which then stays)
                if peak_v == peak_v:
                    peak_v = sp
            still = sp < dl_speed
            if formation and not still and e > dl_dist:
                still = math.hypot(vel[t, i, 0] - lv[t, 0], vel[t, i, 1] - lv[t, 1]) < dl_speed
            stuck[t, i] = e > dl_dist and still
            if t + 1 < T:
                steps[t, i] = math.hypot(pos[t + 1, i, 0] - pos[t, i, 0],
                                         pos[t + 1, i, 1] - pos[t, i, 1])
                a = math.hypot(vel[t + 1, i, 0] - vel[t, i, 0],
                               vel[t + 1, i, 1] - vel[t, i, 1]) / (time[t + 1] - time[t])
                if not a <= peak_a:
                    if peak_a == peak_a:
                        peak_a = a
    peaks[0] = peak_v
    peaks[1] = peak_a


# --------------------------------------------------------------------------- wrappers


def pair_clearance(positions: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, ...]:
    """Minimum pairwise clearance of each row.

    Parameters
    ----------
    positions : ndarray, shape (T, n, d), d = 2 or 3
        Positions (m).
    radius : ndarray, shape (n,)
        Radii (m).

    Returns
    -------
    min_clearance : ndarray, shape (T,)
        ``min_{i<j} |p_i - p_j| - r_i - r_j`` per row (inf when ``n < 2``).
    pair : ndarray, shape (T, 2), int64
        The 0-based pair achieving it (-1 when ``n < 2``).
    overlaps : ndarray, shape (T,), int64
        Number of pairs with negative clearance per row.
    """
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    T = pos.shape[0]
    mins = np.empty(T)
    pairs = np.empty((T, 2), dtype=np.int64)
    counts = np.empty(T, dtype=np.int64)
    _pair_clearance_kernel(pos, np.ascontiguousarray(radius, dtype=np.float64), mins, pairs,
                           counts)  # fmt: skip
    return mins, pairs, counts


def obstacle_clearance(
    positions: np.ndarray, radius: np.ndarray, polygons: list[np.ndarray] | tuple
) -> np.ndarray:
    """Signed clearance of every agent to the obstacles, shape (T, n) (m).

    Distance to the nearest obstacle edge minus the agent's radius; the distance counts
    negative inside a solid region.  Polygons follow RVO2: counter-clockwise = solid inside,
    clockwise = solid outside (agents kept inside), two vertices = a segment (no inside).
    Returns ``+inf`` everywhere when there are no obstacles.
    """
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    T, n = pos.shape[:2]
    if not polygons:
        return np.full((T, n), np.inf)
    ax, ay, bx, by, poly, solid = [], [], [], [], [], []
    for q, verts in enumerate(polygons):
        v = np.asarray(verts, dtype=np.float64)
        k = v.shape[0]
        edges = [(0, 1)] if k == 2 else [(a, (a + 1) % k) for a in range(k)]
        for a, b in edges:
            ax.append(v[a, 0])
            ay.append(v[a, 1])
            bx.append(v[b, 0])
            by.append(v[b, 1])
            poly.append(q)
        if k == 2:
            solid.append(-1)
        else:
            area2 = float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
            solid.append(1 if area2 > 0 else 0)
    out = np.empty((T, n))
    arr = [np.array(x, dtype=np.float64) for x in (ax, ay, bx, by)]
    _obstacle_clearance_kernel(
        pos, np.ascontiguousarray(radius, dtype=np.float64), *arr,
        np.array(poly, dtype=np.int64), np.array(solid, dtype=np.int64), len(polygons), out,
    )  # fmt: skip
    return out


def _norms(x: np.ndarray) -> np.ndarray:
    """Norms over the last axis (2 or 3): ``np.hypot`` in 2-D, as 2-D metrics always were."""
    if x.shape[-1] == 2:
        return np.hypot(x[..., 0], x[..., 1])
    return np.sqrt(np.sum(x * x, axis=-1))


def _t(x: float) -> float:
    """A reported time: ``k * dt`` rounded to 1e-9 s (2.55, not 2.5500000000000003)."""
    return round(float(x), 9)


def _json_float(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True in a 1-D bool array as (first, last) index pairs."""
    if not mask.any():
        return []
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist()))


def _settle_index(ok: np.ndarray) -> int | None:
    """First index from which ``ok`` stays True to the end (None if the last is False)."""
    if ok.size == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return 0 if bad.size == 0 else int(bad[-1]) + 1


def compute_metrics(
    result: SimulationResult,
    *,
    settle_tolerance: float | None = None,
    deadlock_distance: float | None = None,
    deadlock_speed: float | None = None,
    deadlock_time: float | None = None,
) -> dict[str, Any]:
    """Metrics of one run as a JSON-able dict (see the module docstring for the keys).

    Parameters
    ----------
    result : SimulationResult
    settle_tolerance, deadlock_distance, deadlock_speed, deadlock_time : float, optional
        Override the scenario's ``[metrics]`` tolerances (m, m, m/s, s).

    Returns
    -------
    dict
        Flat scalars where possible (``None`` stands for "never" / "not applicable").
    """
    sc = result.scenario
    tol = sc.metrics.settle_tolerance if settle_tolerance is None else float(settle_tolerance)
    dl_dist = sc.metrics.deadlock_distance if deadlock_distance is None else deadlock_distance
    dl_speed = sc.metrics.deadlock_speed if deadlock_speed is None else deadlock_speed
    dl_time = sc.metrics.deadlock_time if deadlock_time is None else deadlock_time

    time = result.time
    pos, vel = result.positions, result.velocities
    T, n = pos.shape[:2]
    out: dict[str, Any] = {
        "scenario": sc.name,
        "kind": "formation" if sc.is_formation else "goals",
        "n_agents": n,
        "n_steps": int(result.step[-1]),
        "dt": sc.dt,
        "duration": _t(time[-1]),
        "recorded_rows": T,
        "collision_avoidance": bool(result.collision_avoidance),
        "seed": sc.seed,
    }

    # ---- safety between agents
    mins, pairs, counts = pair_clearance(pos, result.radius)
    k = int(np.argmin(mins)) if n >= 2 else 0
    out["min_clearance"] = _json_float(mins[k]) if n >= 2 else None
    out["min_clearance_time"] = _t(time[k]) if n >= 2 else None
    out["min_clearance_pair"] = [int(pairs[k, 0]) + 1, int(pairs[k, 1]) + 1] if n >= 2 else None
    out["collisions"] = int(counts.sum())
    hit = np.flatnonzero(counts > 0)
    out["first_collision_time"] = _t(time[hit[0]]) if hit.size else None
    out["collision_rows"] = int(hit.size)

    # ---- safety against obstacles (polygons in 2-D, spheres and boxes in 3-D)
    if sc.obstacles or getattr(sc, "solids", ()):
        if sc.obstacles:
            oc = obstacle_clearance(pos, result.radius, list(sc.obstacles))
        else:
            from .solids import solid_clearance

            oc = solid_clearance(pos, result.radius, sc.solids)
        t_o, i_o = np.unravel_index(int(np.argmin(oc)), oc.shape)
        out["min_obstacle_clearance"] = _json_float(oc[t_o, i_o])
        out["min_obstacle_clearance_time"] = _t(time[t_o])
        out["min_obstacle_clearance_agent"] = int(i_o) + 1
        out["obstacle_collisions"] = int((oc < 0).sum())
    else:
        out["min_obstacle_clearance"] = None
        out["obstacle_collisions"] = 0

    # ---- the per-row passes: errors, path steps, speeds, accelerations, "stuck"
    motion = _motion(result, dl_dist, dl_speed)
    if motion is not None:
        err, steps, stuck, peak_speed, peak_acc = motion
    else:
        err = _norms(result.formation_error)  # (T, n)

    # ---- formation (or goal) error, per phase
    boundaries = [0] + [int(np.searchsorted(time, tc - 1e-9 * sc.dt)) for tc in result.change_times]
    boundaries.append(T)
    phases = []
    for j in range(len(boundaries) - 1):
        a, b = boundaries[j], boundaries[j + 1]
        if b <= a:
            continue
        seg = err[a:b]
        s_idx = _settle_index(np.all(seg <= tol, axis=1))
        settle = None if s_idx is None else round(float(time[a + s_idx] - time[a]), 9)
        phases.append(
            {
                "start": _t(time[a]),
                "end": _t(time[b - 1]),
                "error_max_end": float(seg[-1].max()),
                "error_rms_end": float(np.sqrt(np.mean(seg[-1] ** 2))),
                "error_peak": float(seg.max()),
                "settle_time": settle,
            }
        )
    out["formation_error_max"] = float(err[-1].max())
    out["formation_error_rms"] = float(np.sqrt(np.mean(err[-1] ** 2)))
    out["settle_tolerance"] = tol
    out["settle_time"] = phases[0]["settle_time"] if phases else None
    out["settle_times"] = [p["settle_time"] for p in phases]
    if len(phases) > 1:
        out["formation_error_max_before_change"] = phases[0]["error_max_end"]
    out["phases"] = phases

    # ---- effort
    if motion is None:
        steps = _norms(np.diff(pos, axis=0))  # (T-1, n)
    path = steps.sum(axis=0)
    out["path_length"] = [float(x) for x in path]
    out["path_length_max"] = float(path.max())
    out["path_length_mean"] = float(path.mean())
    if motion is None:
        speed = _norms(vel)
        peak_speed = float(speed.max())
        peak_acc = 0.0
        if T > 1:
            peak_acc = float((_norms(np.diff(vel, axis=0)) / np.diff(time)[:, None]).max())
    out["peak_speed"] = float(peak_speed)
    out["peak_acceleration"] = float(peak_acc) if T > 1 else 0.0
    out.update(_second_order_metrics(result))

    # ---- deadlock: far from the slot (goal) and nearly still, for long enough.  "Still" is
    # either relative to the slot or to the (static) world.  The slot P_L + H_i moves with the
    # leader (offsets are constant within a phase): an agent jammed among its neighbours behind
    # a moving leader drifts at V_L and is still only relative to its slot; an agent pressed
    # against an obstacle stops dead (|V| ~ 0) while its slot moves on.  Goals do not move
    # (V_slot = 0): both tests coincide and goal scenarios keep the own-speed criterion.
    if motion is None:
        if sc.is_formation:
            rel = vel - result.leader_velocity[:, None, :]
            rel_speed = _norms(rel)  # (T, n), m/s
            still = (rel_speed < dl_speed) | (speed < dl_speed)
        else:
            still = speed < dl_speed
        stuck = (err > dl_dist) & still
    episodes = []
    for i in range(n):
        for a, b in _runs(stuck[:, i]):
            if time[b] - time[a] > dl_time:
                episodes.append({"agent": i + 1, "start": _t(time[a]), "end": _t(time[b])})
    episodes.sort(key=lambda e: (e["start"], e["agent"]))
    out["deadlock"] = bool(episodes)
    out["deadlock_agents"] = sorted({e["agent"] for e in episodes})
    out["deadlock_first_time"] = episodes[0]["start"] if episodes else None
    # stuck until the end of the run (a jam that later dissolves is still reported above)
    out["deadlock_unresolved_agents"] = sorted(
        {e["agent"] for e in episodes if e["end"] == _t(time[-1])}
    )
    out["deadlock_episodes"] = episodes[:_MAX_EPISODES]
    out["deadlock_criteria"] = {
        "distance": float(dl_dist), "speed": float(dl_speed), "time": float(dl_time),
    }  # fmt: skip
    out["deadlock_resolution"] = _resolution(getattr(result, "deadlock_log", None))

    # ---- safety layer
    acted = np.asarray(result.safety_acted)
    n_alt = int(acted.sum())
    out["safety"] = bool(result.safety)
    out["safety_steps"] = int(np.count_nonzero(acted))
    out["safety_agent_steps"] = n_alt
    out["safety_dv_max"] = float(np.max(result.safety_dv_max)) if n_alt else 0.0
    out["safety_dv_mean"] = float(np.sum(result.safety_dv_sum) / n_alt) if n_alt else 0.0
    first = np.flatnonzero(acted)
    out["safety_first_time"] = _t(first[0] * sc.dt) if first.size else None
    out["wall_time"] = float(result.wall_time)
    return out


def _motion(result: SimulationResult, dl_dist: float, dl_speed: float) -> tuple | None:
    """:func:`_motion_kernel` on a planar result: ``(err, steps, stuck, peak_speed,
    peak_acceleration)``; None for a 3-D one (numpy computes the same there)."""
    pos = result.positions
    if pos.ndim != 3 or pos.shape[2] != 2:
        return None
    T, n = pos.shape[:2]
    err = np.empty((T, n))
    steps = np.empty((max(T - 1, 0), n))
    stuck = np.empty((T, n), dtype=np.bool_)
    peaks = np.empty(2)

    def c(x: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(x, dtype=np.float64)

    offsets = np.broadcast_to(np.asarray(result.offsets, dtype=np.float64), pos.shape)
    _motion_kernel(c(pos), c(result.velocities), c(result.time), c(result.leader_position),
                   c(result.leader_velocity), c(offsets), bool(result.scenario.is_formation),
                   float(dl_dist), float(dl_speed), err, steps, stuck, peaks)  # fmt: skip
    return err, steps, stuck, peaks[0], peaks[1]


def _resolution(log: dict[str, Any] | None) -> dict[str, Any] | None:
    """What the jam resolver did (``None`` when it was off): counts, then the episodes."""
    if log is None:
        return None
    eps = log["episodes"]
    by_mech: dict[str, int] = {}
    for e in eps:
        by_mech[e["mechanism"]] = by_mech.get(e["mechanism"], 0) + 1
    return {
        "episodes": int(log["count"]),
        "cleared": sum(e["cleared"] is not None for e in eps),
        "gave_up": sum(e["gave_up"] is not None for e in eps),
        "by_mechanism": by_mech,
        "active_steps": int(log["active_steps"]),
        "agents": sorted({e["agent"] for e in eps}),
        "first_time": eps[0]["detected"] if eps else None,
        "log": eps[:_MAX_EPISODES],
        "log_truncated": len(eps) > _MAX_EPISODES or int(log["count"]) > len(eps),
    }


def _second_order_metrics(result: Any) -> dict[str, Any]:
    """The acceleration limit and how often it clipped the formation input."""
    a = result.scenario.agents
    sat = getattr(result, "saturated", None)
    out: dict[str, Any] = {
        "avoidance_method": getattr(result, "avoidance_method", "orca"),
        "max_accel": float(np.max(a.max_accel)) if a.max_accel is not None else None,
        "saturated_step_share": None,
        "saturated_agent_step_share": None,
    }
    if sat is not None and sat.size:
        out["saturated_step_share"] = float(np.mean(sat > 0))
        out["saturated_agent_step_share"] = float(sat.sum() / (sat.size * a.n))
    return out
