"""Slow, obviously-correct reference of the jam detector (orcaform.deadlock), from its rules.

Written from the rules in docs/deadlock.md, one agent object at a time, in plain Python floats,
without looking at the kernel.  Each step, for each agent, in this order:

1. a formation change forgets everything (best distance, running action, open episode,
   failure count);
2. the step an action ends, progress is measured afresh from here; otherwise getting at
   least ``progress`` closer than the best distance is progress;
3. an open episode clears once the agent is within ``detect_distance`` of its target or
   ``clear_distance`` closer than at detection;
4. far from the target, no progress for ``window`` steps and no action running = jammed: a
   repeat (the last episode is still open) counts as a failure; ``attempts`` failures in a
   row = give up and rest (next detection no sooner than ``rest`` steps later); otherwise a
   new episode starts: the m-th in a row (m = failures) turns right by (1 + turn_step m) side angles
   while m < side_turns, else by the seeded random angle (when ``escalate``); it acts
   ``min(h growth^m, max_hold)`` steps, ``h = max(hold, min(max_hold, floor(hold_rate d)))``;
5. the agent acts while its action runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from orcaform.deadlock import _hash01


@dataclass
class _Agent:
    best: float = math.inf
    since: int = 0
    until: int = -1
    open_episode: dict | None = None
    failures: int = 0
    d_detect: float = 0.0
    angle: float = 0.0


@dataclass
class NaiveJam:
    n: int
    detect_distance: float
    window: int  # steps
    progress: float
    hold: int  # steps
    clear_distance: float
    side_angle: float  # radians
    first: str = "side"
    escalate: bool = True
    side_turns: int = 2
    attempts: int = 4
    rest: int = 120  # steps
    seed: int = 0
    hold_growth: int = 1
    max_hold: int = 10**9  # steps
    turn_step: float = 1.0
    hold_rate: float = 0.0  # steps per metre of distance at detection
    agents: list = field(default_factory=list)
    episodes: list = field(default_factory=list)

    def __post_init__(self):
        self.agents = [_Agent() for _ in range(self.n)]

    def step(self, k: int, err, reset: bool = False) -> list[bool]:
        active = []
        for i, a in enumerate(self.agents):
            d = math.hypot(float(err[i][0]), float(err[i][1]))
            if reset:
                a.best, a.until, a.open_episode, a.failures = math.inf, -1, None, 0
            if k == a.until:
                a.best, a.since = d, k
            elif d < a.best - self.progress:
                a.best, a.since = d, k
            if a.open_episode is not None and (
                d <= self.detect_distance or d < a.d_detect - self.clear_distance
            ):
                a.open_episode["cleared"] = k
                a.open_episode = None
                a.failures = 0
            jammed = d > self.detect_distance and k - a.since >= self.window and k >= a.until
            if jammed:
                if a.open_episode is not None:
                    a.failures += 1
                if a.failures >= self.attempts:
                    a.open_episode["gave_up"] = k
                    a.open_episode = None
                    a.failures = 0
                    a.since = k + self.rest - self.window
                else:
                    mech = self.first
                    if self.escalate and a.failures >= self.side_turns:
                        mech = "perturb"
                    if mech == "side":
                        turns = 1.0 + self.turn_step * (a.failures if self.escalate else 0)
                        a.angle = -self.side_angle * turns
                    else:
                        a.angle = (_hash01(self.seed, i, k) - 0.5) * math.pi
                    base = max(self.hold, min(self.max_hold, int(self.hold_rate * d)))
                    hold = min(base * self.hold_growth ** a.failures,
                               max(self.max_hold, self.hold))  # fmt: skip
                    ep = {"agent": i, "start": k, "mechanism": mech, "action_end": k + hold,
                          "cleared": -1, "gave_up": -1}  # fmt: skip
                    self.episodes.append(ep)
                    a.open_episode = ep
                    a.until = k + hold
                    a.d_detect = d
                    a.best, a.since = d, k
            active.append(k < a.until)
        return active


def naive_detour(err, angle: float, slot_velocity, speed: float, rate: float, dt: float):
    """The detour velocity of one active agent: toward its target rotated by ``angle`` about
    itself, at ``min(speed, rate d, d / dt)`` relative to the target's velocity."""
    tx, ty = -float(err[0]), -float(err[1])
    d = math.hypot(tx, ty)
    s = min(speed, rate * d, d / dt)
    ux, uy = tx / d * s, ty / d * s
    c, sn = math.cos(angle), math.sin(angle)
    return (slot_velocity[0] + c * ux - sn * uy, slot_velocity[1] + sn * ux + c * uy)
