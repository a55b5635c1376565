"""Jam detection and resolution: ORCA's symmetric deadlocks, found and broken.

ORCA (and so RVO2) freezes in symmetric crowds: a ring of agents heading for the antipodes, a
formation swapping across its diagonals with a short time horizon, an agent pressed face-on
against a wall.  Every agent's velocity is allowed, but its preferred velocity points straight
into the jam and the closest allowed velocity is (nearly) standing still, or a tiny oscillation.

This module watches each agent's *progress toward its target* (its slot ``P_L + H_i`` in a
formation, its goal otherwise) and, when an agent stops making progress while still far from
its target, steers it to a **detour target: the target rotated by ``side_angle`` to the right
about the agent** (a consistent side-passing rule, as drivers keep right): for ``hold``
seconds its preferred velocity heads there (relative to the moving slot in a formation).
ORCA itself is untouched (it stays RVO2-exact).  The choice of mechanism is measured in
``docs/deadlock.md``.

Detection (per agent, O(1) per step, from its own state only -- decentralised):

* ``d_i = |P_i - target_i|``; ``best_i`` is the smallest ``d_i`` seen since the last reset,
  lowered only when ``d_i < best_i - progress`` (so a slow creep counts as no progress);
* the agent is **jammed** at step ``k`` when ``d_i > detect_distance`` and ``best_i`` has not
  been lowered for ``window`` seconds -- standing still, oscillating and drifting sideways all
  qualify, an agent that is getting closer never does;
* a jammed agent steers to its detour target for ``hold`` seconds, or ``hold_per_metre`` per
  metre of its distance if longer, up to ``max_hold`` (the **action**: 30 s near, 75 s from
  100 m on -- a long way through a crowd needs a long detour for lanes to form); progress is
  then measured from its distance at detection;
* the **episode** clears when the agent is ``clear_distance`` closer than at detection, or
  within ``detect_distance`` of its target.  An agent that jams again before clearing
  escalates: the next action turns by an angle drawn from a seeded, counter-based hash of
  ``(seed, agent, step)`` in ``[-90, 90]`` degrees instead (a deterministic perturbation that
  breaks ties the consistent rule cannot, e.g. two agents circling each other).
* a formation change resets every agent's progress (its target jumped).

Until an agent is jammed nothing is changed, bit for bit: a run without a jam equals a run
with resolution off.

Two tiers: numba kernels over explicit state arrays (``jam_update``,
``detour_velocities``; callable from other ``@njit`` code), and the Python
:class:`JamResolver` that owns the arrays and turns the event table into dicts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from .config import INLINE_FLAGS, KERNEL_FLAGS
from .errors import InputError

__all__ = [
    "EVENT_FIELDS",
    "JamParams",
    "JamResolver",
    "MECHANISMS",
    "detour_velocities",
    "detour_velocities3",
    "jam_step",
    "jam_update",
]

#: Columns of the integer event table: agent (0-based), step of detection, mechanism code,
#: step at which the action ends, step at which the episode cleared (-1: not (yet) cleared),
#: step at which the agent gave up after it (-1: it did not).
EVENT_FIELDS = ("agent", "start", "mechanism", "action_end", "cleared", "gave_up")
#: Mechanism codes in the event table.
MECHANISMS = ("side", "perturb")
_SIDE, _PERTURB = 0, 1


@dataclass(frozen=True)
class JamParams:
    """Tuning of the detector and resolver (defaults measured in ``docs/deadlock.md``).

    Attributes
    ----------
    detect_distance : float
        An agent closer than this to its target is never jammed (m).
    window : float
        No progress for this long while far = jammed (s).
    progress : float
        Progress = getting at least this much closer than the best distance so far (m).
    hold : float
        How long one action steers to the detour target at least (s); see
        ``hold_per_metre``.
    approach : float
        In a formation the detour speed relative to the slot is ``min(max_speed, d /
        approach)``: the distance ``d`` would be covered in ``approach`` seconds (s).
    hold_growth : int
        Each repeat (an episode in a row after one that did not clear) acts this many times
        longer than the last, up to ``max_hold`` (s).
    max_hold : float
        Longest action (s).
    clear_distance : float
        The episode clears once the agent is this much closer than at detection (m).
    side_angle : float
        Rotation of the target about the agent, to the right (degrees).
    mechanism : str
        First action of an episode: ``"side"`` (the consistent right turn) or ``"perturb"``
        (the seeded random turn).
    escalate : bool
        An agent that jams again before clearing turns further to the right, ``m side_angle``
        for the m-th episode in a row up to ``side_turns``, then by the seeded random angle.
    side_turns : int
        Consistent turns before the random one.
    turn_step : float
        The m-th repeat turns by ``side_angle (1 + turn_step m)`` (0: always ``side_angle``).
    attempts : int
        After this many episodes in a row without clearing the agent rests (it is blocked by
        agents that have arrived, e.g. at a goal they share, or by a dead end).
    rest : float
        How long it rests before it tries again, unless it makes progress by itself (s).
    hold_per_metre : float
        An action lasts at least this long per metre of distance to the target at detection,
        up to ``max_hold`` (s/m; 0: always ``hold``): a long way through a crowd gets a
        long detour (75 s for 100 m), a short jam a short one.
    max_events : int
        Size of the event table (episodes beyond it are counted, not stored).
    """

    detect_distance: float = 1.0
    window: float = 3.0
    progress: float = 0.25
    hold: float = 30.0
    hold_growth: int = 1
    approach: float = 5.0
    max_hold: float = 75.0
    clear_distance: float = 1.0
    side_angle: float = 45.0
    mechanism: str = "side"
    escalate: bool = True
    side_turns: int = 2
    turn_step: float = 1.0
    attempts: int = 4
    rest: float = 30.0
    hold_per_metre: float = 0.75
    max_events: int = 10_000


# --------------------------------------------------------------------------- kernels


@njit(**KERNEL_FLAGS)
def _hash01(seed, agent, step):
    """A uniform number in [0, 1) from (seed, agent, step): splitmix64 of a mixed key."""
    x = np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15)
    x ^= np.uint64(agent) * np.uint64(0xBF58476D1CE4E5B9)
    x ^= np.uint64(step) * np.uint64(0x94D049BB133111EB)
    x += np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    x ^= x >> np.uint64(31)
    return float(x >> np.uint64(11)) * (1.0 / 9007199254740992.0)


# Inlined into its callers (orcaform.loop calls it every step): passing its arguments cost
# 0.15 us per step, more than the work for a handful of agents.  Keep a call to it below 31
# arguments: CPython compiles a longer call as f(*args), which numba cannot inline.
@njit(**INLINE_FLAGS)
def jam_update(k, err, reset, best, since, until, angle, d_detect, episode, failures, events,
               n_events, detect_distance, window_steps, progress, hold_steps, clear_distance,
               side_angle, first_mechanism, escalate, side_turns, attempts, rest_steps,
               seed, hold_growth, max_hold_steps, turn_step, hold_rate, active):  # fmt: skip
    """Advance the jam detector by one step; mark the agents that act now.

    Parameters
    ----------
    k : int
        Step index.
    err : ndarray (n, d), d = 2 or 3
        ``P - target`` of every agent (m).
    reset : bool
        The targets jumped this step (formation change): forget progress, close episodes.
    best, d_detect : ndarray (n,) float64
        State: best distance so far; distance at the last detection (m).
    since, until, episode, failures : ndarray (n,) int64
        State: step of the last progress; step at which the current action ends; index of
        the open (not cleared) episode in ``events`` (-1: none); episodes in a row that did
        not clear.
    angle : ndarray (n,) float64
        State: rotation of the current action (radians, counter-clockwise; right = negative).
    events : ndarray (E, 6) int64
        Event table, columns ``EVENT_FIELDS``.
    n_events : ndarray (1,) int64
        Number of episodes so far (may exceed E; rows beyond E are not stored).
    detect_distance, progress, clear_distance : float
        See :class:`JamParams` (m).
    window_steps, hold_steps : int
        ``window`` and ``hold`` in steps.
    side_angle : float
        Right turn of the consistent rule (radians, > 0).
    first_mechanism : int
        0: an episode starts with the right turn, 1: with the seeded random turn.
    escalate : bool
        A repeated episode (the last did not clear) turns further: by ``m side_angle`` for
        the m-th episode in a row while ``m <= side_turns``, then by the seeded random angle.
    side_turns : int
        How many consistent turns before the random one.
    attempts : int
        Episodes in a row without clearing after which the agent rests.
    rest_steps : int
        ``rest`` in steps (>= ``window_steps``).
    seed : int
        Seed of the perturbation hash (>= 0).
    hold_growth, max_hold_steps : int
        The m-th episode in a row acts ``min(hold_steps hold_growth^m, max_hold_steps)``
        steps (a jam that resists a short detour gets a longer one).
    turn_step : float
        The m-th consistent turn is by ``side_angle (1 + turn_step m)``.
    hold_rate : float
        An action lasts at least ``hold_rate d`` steps (d: the distance at detection), up to
        ``max_hold_steps``: a long way through a crowd gets a long detour.
    active : ndarray (n,) bool
        Output: True for the agents whose action is running at step ``k``.

    Returns
    -------
    int
        Number of active agents.
    """
    n = err.shape[0]
    cap = events.shape[0]
    count = 0
    for i in range(n):
        # any dimension; in 2-D (0 + x^2) + y^2 is x^2 + y^2 bit for bit
        sq = 0.0
        for c in range(err.shape[1]):
            sq += err[i, c] * err[i, c]
        d = math.sqrt(sq)
        if reset:
            best[i] = np.inf
            until[i] = -1
            episode[i] = -1
            failures[i] = 0
        if k == until[i]:
            # an action just ended: judge the progress from here (a turn may back off first)
            best[i] = d
            since[i] = k
        elif d < best[i] - progress:
            best[i] = d
            since[i] = k
        e = episode[i]
        if e >= 0 and (d <= detect_distance or d < d_detect[i] - clear_distance):
            if e < cap:
                events[e, 4] = k
            episode[i] = -1
            failures[i] = 0
            e = -1
        if d > detect_distance and k - since[i] >= window_steps and k >= until[i]:
            if e >= 0:
                failures[i] += 1
            if failures[i] >= attempts:
                # blocked by agents that have arrived (a shared goal) or by a dead end: rest,
                # then start over with the consistent rule
                if e < cap:
                    events[e, 5] = k
                episode[i] = -1
                failures[i] = 0
                since[i] = k + rest_steps - window_steps
            else:
                idx = n_events[0]
                n_events[0] = idx + 1
                hs = max(hold_steps, min(max_hold_steps, int(hold_rate * d)))
                for _ in range(failures[i]):
                    hs = min(hs * hold_growth, max_hold_steps)
                mech = first_mechanism
                if escalate and failures[i] >= side_turns:
                    mech = _PERTURB
                if mech == _SIDE:
                    # the consistent rule; a repeat turns further (120 deg: back off to the right)
                    angle[i] = -side_angle * (1.0 + turn_step * (failures[i] if escalate else 0))
                else:
                    angle[i] = (_hash01(seed, i, k) - 0.5) * math.pi
                if idx < cap:
                    events[idx, 0] = i
                    events[idx, 1] = k
                    events[idx, 2] = mech
                    events[idx, 3] = k + hs
                    events[idx, 4] = -1
                    events[idx, 5] = -1
                episode[i] = idx
                until[i] = k + hs
                d_detect[i] = d
                best[i] = d
                since[i] = k
        act = k < until[i]
        active[i] = act
        if act:
            count += 1
    return count


@njit(**INLINE_FLAGS)
def jam_step(k, err, reset, state, params):
    """:func:`jam_update` on the tuples of :meth:`JamResolver.kernel_state` and
    :meth:`JamResolver.kernel_params`; also counts the steps with an active agent.

    ``state = (best, since, until, angle, d_detect, episode, failures, events, n_events,
    active, active_steps)`` (``active_steps`` an int64 (1,) counter); ``params =
    (detect_distance, window_steps, progress, hold_steps, clear_distance, side_angle,
    first_mechanism, escalate, side_turns, attempts, rest_steps, seed, hold_growth,
    max_hold_steps, turn_step, hold_rate)``.  Returns the number
    of active agents (their rows of ``state[9]`` are True)."""
    best, since, until, angle, d_detect, episode, failures, events, n_events, active, steps = \
        state
    (detect_distance, window_steps, progress, hold_steps, clear_distance, side_angle,
     first_mechanism, escalate, side_turns, attempts, rest_steps, seed, hold_growth,
     max_hold_steps, turn_step, hold_rate) = params
    count = jam_update(k, err, reset, best, since, until, angle, d_detect, episode, failures,
                       events, n_events, detect_distance, window_steps, progress, hold_steps,
                       clear_distance, side_angle, first_mechanism, escalate, side_turns,
                       attempts, rest_steps, seed, hold_growth, max_hold_steps, turn_step,
                       hold_rate, active)
    if count > 0:
        steps[0] += 1
    return count


@njit(**KERNEL_FLAGS)
def detour_velocities(v_pref, err, active, angle, slot_vx, slot_vy, speed, rate, dt):
    """Point the active agents' preferred velocities at their detour targets, in place.

    ``v_pref[i] = V_slot + s_i R(angle_i) (-err_i / |err_i|)`` for active ``i``, with
    ``s_i = min(speed_i, rate |err_i|, |err_i| / dt)`` (never past the target in one step);
    other rows are not touched.

    Parameters
    ----------
    v_pref : ndarray (n, 2)
        Preferred velocities (m/s), overwritten where active.
    err : ndarray (n, 2)
        ``P - target`` (m).
    active : ndarray (n,) bool
    angle : ndarray (n,)
        Rotation (radians, counter-clockwise).
    slot_vx, slot_vy : float
        Velocity of the targets (the leader's in a formation, 0 for goals) (m/s).
    speed : ndarray (n,)
        Speed of the detour relative to the target (m/s): the preferred speed toward goals,
        ``max_speed`` in a formation.
    rate : float
        Speed per metre of distance (1/s): ``1 / approach`` in a formation (cover the distance in
        ``approach`` seconds), ``inf`` toward goals.
    dt : float
        Time step (s).
    """
    for i in range(err.shape[0]):
        if active[i]:
            d = math.sqrt(err[i, 0] * err[i, 0] + err[i, 1] * err[i, 1])
            if d > 0.0:
                sp = min(speed[i], rate * d, d / dt) / d
                tx = -err[i, 0] * sp
                ty = -err[i, 1] * sp
                c = math.cos(angle[i])
                s = math.sin(angle[i])
                v_pref[i, 0] = slot_vx + c * tx - s * ty
                v_pref[i, 1] = slot_vy + s * tx + c * ty


@njit(**KERNEL_FLAGS)
def detour_velocities3(v_pref, err, active, angle, slot_v, speed, rate, dt):
    """:func:`detour_velocities` in 3-D: the turn is about the vertical axis through the agent.

    ``v_pref[i] = V_slot + s_i R_z(angle_i) (-err_i / |err_i|)``: the horizontal part of the
    direction to the target is rotated (to the right for ``angle < 0``, seen from above), its
    vertical part is kept, so the rule is the same consistent side-passing as in the plane
    (and exactly it for agents in one horizontal plane).  ``slot_v`` (3,) is the targets'
    velocity; the other arguments as in :func:`detour_velocities`.
    """
    for i in range(err.shape[0]):
        if active[i]:
            d = math.sqrt(err[i, 0] * err[i, 0] + err[i, 1] * err[i, 1] + err[i, 2] * err[i, 2])
            if d > 0.0:
                sp = min(speed[i], rate * d, d / dt) / d
                tx = -err[i, 0] * sp
                ty = -err[i, 1] * sp
                c = math.cos(angle[i])
                s = math.sin(angle[i])
                v_pref[i, 0] = slot_v[0] + c * tx - s * ty
                v_pref[i, 1] = slot_v[1] + s * tx + c * ty
                v_pref[i, 2] = slot_v[2] - err[i, 2] * sp


# --------------------------------------------------------------------------- wrapper


class JamResolver:
    """State of the jam detector for ``n`` agents, and its event log.

    Parameters
    ----------
    n : int
        Number of agents.
    dt : float
        Time step (s).
    seed : int
        Seed of the escalation perturbation (the scenario's seed).
    params : JamParams, optional

    Examples
    --------
    >>> import numpy as np
    >>> r = JamResolver(1, dt=0.5, seed=0, params=JamParams(window=1.0))
    >>> err = np.array([[8.0, 0.0]])            # 8 m from the target, never getting closer
    >>> [bool(r.update(k, err)[0]) for k in range(4)]
    [False, False, True, True]
    >>> r.episodes(dt=0.5)[0]["mechanism"]
    'side'
    """

    def __init__(self, n: int, dt: float, seed: int = 0, params: JamParams | None = None):
        p = JamParams() if params is None else params
        for name in ("detect_distance", "progress", "clear_distance"):
            v = getattr(p, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise InputError(f"{name} = {v}: expected a finite number >= 0")
        for name in ("window", "hold", "side_angle", "rest", "max_hold", "approach"):
            v = getattr(p, name)
            if not (math.isfinite(v) and v > 0.0):
                raise InputError(f"{name} = {v}: expected a finite number > 0")
        if not (math.isfinite(p.hold_per_metre) and p.hold_per_metre >= 0.0):
            raise InputError(f"hold_per_metre = {p.hold_per_metre}: expected a finite number >= 0")
        if p.mechanism not in MECHANISMS:
            raise InputError(f"mechanism = {p.mechanism!r}: expected 'side' or 'perturb'")
        if p.hold_growth < 1 or not (math.isfinite(p.turn_step) and p.turn_step >= 0.0):
            raise InputError(f"hold_growth = {p.hold_growth}, turn_step = {p.turn_step}: "
                             "expected hold_growth >= 1 and turn_step >= 0")  # fmt: skip
        if p.attempts < 1 or p.max_events < 0:
            raise InputError(f"attempts = {p.attempts}, max_events = {p.max_events}: expected "
                             "attempts >= 1 and max_events >= 0")  # fmt: skip
        if not (math.isfinite(dt) and dt > 0.0):
            raise InputError(f"dt = {dt}: expected a finite number > 0")
        self.params = p
        self.dt = float(dt)
        self.n = int(n)
        self.seed = int(seed)
        self.window_steps = max(1, math.ceil(p.window / dt - 1e-9))
        self.hold_steps = max(1, math.ceil(p.hold / dt - 1e-9))
        self.rest_steps = max(self.window_steps, math.ceil(p.rest / dt - 1e-9))
        self.max_hold_steps = max(self.hold_steps, math.ceil(p.max_hold / dt - 1e-9))
        self.best = np.full(n, np.inf)
        self.d_detect = np.zeros(n)
        self.since = np.zeros(n, dtype=np.int64)
        self.until = np.full(n, -1, dtype=np.int64)
        self.episode = np.full(n, -1, dtype=np.int64)
        self.failures = np.zeros(n, dtype=np.int64)
        self.angle = np.zeros(n)
        self.events = np.full((p.max_events, len(EVENT_FIELDS)), -1, dtype=np.int64)
        self.n_events = np.zeros(1, dtype=np.int64)
        self.active = np.zeros(n, dtype=np.bool_)
        self.n_active = 0
        self._active_steps = np.zeros(1, dtype=np.int64)

    def kernel_state(self) -> tuple:
        """The state arrays, in the order :func:`jam_step` takes them (updated in place)."""
        return (self.best, self.since, self.until, self.angle, self.d_detect, self.episode,
                self.failures, self.events, self.n_events, self.active,
                self._active_steps)  # fmt: skip

    def kernel_params(self) -> tuple:
        """The parameters in steps and radians, in the order :func:`jam_step` takes them."""
        p = self.params
        return (float(p.detect_distance), int(self.window_steps), float(p.progress),
                int(self.hold_steps), float(p.clear_distance), math.radians(p.side_angle),
                MECHANISMS.index(p.mechanism), bool(p.escalate), int(p.side_turns),
                int(p.attempts), int(self.rest_steps), int(self.seed), int(p.hold_growth),
                int(self.max_hold_steps), float(p.turn_step),
                float(p.hold_per_metre) / self.dt)  # fmt: skip

    @property
    def active_steps(self) -> int:
        """Steps so far in which at least one agent steered to a detour."""
        return int(self._active_steps[0])

    def update(self, k: int, err: np.ndarray, reset: bool = False) -> np.ndarray:
        """One step of the detector; returns the ``active`` mask (n,) (a view of state).

        ``err`` (n, 2) is ``P - target`` (m); ``reset`` after the targets jumped."""
        self.n_active = jam_step(k, np.ascontiguousarray(err, dtype=np.float64), bool(reset),
                                 self.kernel_state(), self.kernel_params())  # fmt: skip
        return self.active

    def steer(self, v_pref: np.ndarray, err: np.ndarray, slot_velocity: np.ndarray,
              speed: np.ndarray, rate: float, dt: float) -> None:
        """Point the active agents' preferred velocities at their detour targets, in place
        (see :func:`detour_velocities`; 3-D states: :func:`detour_velocities3`)."""
        if v_pref.shape[1] == 3:
            detour_velocities3(v_pref, np.ascontiguousarray(err, dtype=np.float64), self.active,
                               self.angle, np.ascontiguousarray(slot_velocity, dtype=np.float64),
                               np.ascontiguousarray(speed, dtype=np.float64), float(rate),
                               float(dt))  # fmt: skip
            return
        detour_velocities(v_pref, np.ascontiguousarray(err, dtype=np.float64), self.active,
                          self.angle, float(slot_velocity[0]), float(slot_velocity[1]),
                          np.ascontiguousarray(speed, dtype=np.float64), float(rate),
                          float(dt))  # fmt: skip

    def episodes(self, dt: float) -> list[dict[str, Any]]:
        """The stored episodes as dicts (times in s, agents 1-based), in detection order.

        Keys: ``agent``, ``detected`` (time of detection), ``mechanism`` (``"side"`` or
        ``"perturb"``), ``action_end`` (when the steering stopped, possibly after the run),
        ``cleared`` (when the agent had got ``clear_distance`` closer or reached its target;
        ``None``: it never did before the next episode or the end), ``gave_up`` (when the
        agent stopped trying after this episode, ``attempts`` in a row without clearing).
        """
        m = min(int(self.n_events[0]), self.events.shape[0])
        out = []
        for a, s, mech, end, clr, gave in self.events[:m].tolist():
            out.append({
                "agent": a + 1,
                "detected": round(s * dt, 9),
                "mechanism": MECHANISMS[mech],
                "action_end": round(end * dt, 9),
                "cleared": None if clr < 0 else round(clr * dt, 9),
                "gave_up": None if gave < 0 else round(gave * dt, 9),
            })  # fmt: skip
        return out

    def summary(self, dt: float) -> dict[str, Any]:
        """JSON-able log: ``episodes`` (see :meth:`episodes`), their total ``count``, and
        ``active_steps`` (steps in which at least one agent steered)."""
        return {
            "count": int(self.n_events[0]),
            "active_steps": int(self.active_steps),
            "episodes": self.episodes(dt),
        }
