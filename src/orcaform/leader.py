"""Leader trajectories with exact position, velocity and acceleration.

Every trajectory has ``state(t) -> (pos, vel, acc)``: for a scalar ``t`` (s) three ``(d,)``
arrays, for ``t`` of shape ``(T,)`` three ``(T, d)`` arrays (m, m/s, m/s^2), float64, with
``d = 2`` (the plane) or ``d = 3`` (space), given by the trajectory's points and vectors
(``.dim``): ``start = [x, y, z]`` makes a 3-D leader, and every point-valued parameter of one
leader must have the same length.  Omitted points default to the origin of that dimension.
:func:`make_leader` builds one from a kind name and keyword parameters (the scenario file's
``[leader]`` table) and rejects unknown or bad parameters by name.

Kinds and parameters (defaults in brackets):

=============  ===============================================================================
``static``     ``start`` [(0, 0)]
``line``       ``start`` [(0, 0)], ``velocity``: ``P(t) = start + velocity t``
``sine``       ``start`` [(0, 0)], ``velocity``, ``amplitude``, ``period``, ``phase`` [0]:
               ``P(t) = start + velocity t + amplitude sin(2 pi t / period + phase) n``, with
               ``n`` the unit normal to the left of ``velocity`` (in 3-D the horizontal one,
               ``z x velocity`` normalised: ``velocity`` must not be vertical)
``circle``     ``center`` [(0, 0)], ``radius``, ``period``, ``phase`` [0], ``clockwise``
               [false]: ``P(t) = center + radius (cos w, sin w)``, ``w = phase +- 2 pi t/period``
               (in 3-D a horizontal circle at the height of ``center``)
``helix``      3-D only: ``center`` [(0, 0, 0)], ``radius``, ``period``, ``climb`` [0] (m/s),
               ``phase`` [0], ``clockwise`` [false]: the circle with ``z = center_z + climb t``
``waypoints``  ``points`` (m, d), ``speed``, ``loop`` [false]: along the polyline at constant
               speed from ``points[0]`` at t = 0
=============  ===============================================================================

Waypoint corners: the velocity turns instantly (the acceleration there is an impulse that is
not represented: ``acc`` is zero everywhere, corners included).  At a corner time the state
is that of the outgoing segment (right-continuous).  Without ``loop`` the leader stops at the
last point (velocity zero afterwards); with ``loop`` it goes back to ``points[0]`` along a
closing segment and repeats.  Before t = 0 every kind follows its formula (waypoints: rests
at ``points[0]``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ._checks import finite_number as _number
from .errors import InputError

__all__ = [
    "LEADER_KINDS",
    "CircleLeader",
    "HelixLeader",
    "LeaderTrajectory",
    "LineLeader",
    "SineLeader",
    "StaticLeader",
    "WaypointLeader",
    "make_leader",
]

State = tuple[np.ndarray, np.ndarray, np.ndarray]


def _vec(value: Any, name: str, dim: int | None = None) -> np.ndarray:
    """A finite 2- or 3-vector (of length ``dim`` when given)."""
    what = {2: "2-vector [x, y]", 3: "3-vector [x, y, z]", None: "2- or 3-vector"}[dim]
    try:
        v = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: expected a {what}, got {value!r}") from exc
    if v.ndim != 1 or v.shape[0] not in (2, 3) or not np.all(np.isfinite(v)):
        raise InputError(f"{name}: expected a finite {what}, got {value!r}")
    if dim is not None and v.shape[0] != dim:
        raise InputError(f"{name}: expected a finite {what} (the dimension of the leader's "
                         f"other points), got {value!r}")
    return v


def _vecs(**named: Any) -> dict[str, np.ndarray]:
    """Several vectors of one dimension (the first given one sets it); ``None`` values become
    the origin of that dimension (2-D when every one is ``None``)."""
    dim = None
    out: dict[str, np.ndarray] = {}
    for name, value in named.items():
        if value is not None:
            out[name] = _vec(value, name, dim)
            dim = out[name].shape[0]
    for name, value in named.items():
        if value is None:
            out[name] = np.zeros(dim or 2)
    return out


def _norms(x: np.ndarray) -> np.ndarray:
    """Row norms of (m, d): ``np.hypot`` in 2-D (the historical rounding, kept bit for bit)."""
    if x.shape[1] == 2:
        return np.hypot(x[:, 0], x[:, 1])
    return np.sqrt(np.sum(x * x, axis=1))


def _times(t: ArrayLike) -> tuple[np.ndarray, bool]:
    """``t`` as float64 of shape (T,), and whether it was a scalar."""
    arr = np.asarray(t, dtype=np.float64)
    if arr.ndim > 1:
        raise InputError(f"t: expected a scalar or a (T,) array of times, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError("t: times must be finite")
    return arr.reshape(-1), arr.ndim == 0


class LeaderTrajectory(ABC):
    """A leader path with exact derivatives.  Subclasses implement :meth:`_state`."""

    #: registry name of the kind (``make_leader(kind, ...)``)
    kind: str = ""

    @property
    def dim(self) -> int:
        """2 (planar) or 3 (spatial)."""
        return int(self.state(0.0)[0].shape[0])

    def state(self, t: float | ArrayLike) -> State:
        """Position, velocity and acceleration at time ``t`` (s).

        Parameters
        ----------
        t : float or array_like, shape (T,)

        Returns
        -------
        pos, vel, acc : ndarray, shape (d,) for a scalar ``t``, else (T, d)
            In m, m/s and m/s^2.
        """
        times, scalar = _times(t)
        pos, vel, acc = self._state(times)
        if scalar:
            return pos[0], vel[0], acc[0]
        return pos, vel, acc

    def position(self, t: float | ArrayLike) -> np.ndarray:
        return self.state(t)[0]

    def velocity(self, t: float | ArrayLike) -> np.ndarray:
        return self.state(t)[1]

    def acceleration(self, t: float | ArrayLike) -> np.ndarray:
        return self.state(t)[2]

    @abstractmethod
    def _state(self, t: np.ndarray) -> State:
        """``t`` (T,) float64 -> three (T, d) arrays."""

    @abstractmethod
    def params(self) -> dict[str, Any]:
        """Parameters as plain Python values (``make_leader(self.kind, **self.params())``
        rebuilds the trajectory)."""

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}={v!r}" for k, v in self.params().items())
        return f"{type(self).__name__}({inner})"


class StaticLeader(LeaderTrajectory):
    """A leader that stays at ``start`` (m)."""

    kind = "static"

    def __init__(self, start: ArrayLike | None = None) -> None:
        self.start = _vecs(start=start)["start"]

    def _state(self, t: np.ndarray) -> State:
        d = self.start.shape[0]
        z = np.zeros((t.size, d))
        return np.broadcast_to(self.start, (t.size, d)).copy(), z, z.copy()

    def params(self) -> dict[str, Any]:
        return {"start": self.start.tolist()}


class LineLeader(LeaderTrajectory):
    """Constant velocity: ``P(t) = start + velocity t``."""

    kind = "line"

    def __init__(self, velocity: ArrayLike, start: ArrayLike | None = None) -> None:
        v = _vecs(velocity=velocity, start=start)
        self.start, self.velocity_ = v["start"], v["velocity"]

    def _state(self, t: np.ndarray) -> State:
        pos = self.start + t[:, None] * self.velocity_
        return pos, np.broadcast_to(self.velocity_, pos.shape).copy(), np.zeros_like(pos)

    def params(self) -> dict[str, Any]:
        return {"start": self.start.tolist(), "velocity": self.velocity_.tolist()}


class SineLeader(LeaderTrajectory):
    """A sinusoid about a straight line.

    ``P(t) = start + velocity t + amplitude sin(2 pi t / period + phase) n`` with ``n`` the unit
    vector perpendicular to ``velocity``, to its left (``velocity`` rotated by +90 degrees).
    """

    kind = "sine"

    def __init__(
        self,
        velocity: ArrayLike,
        amplitude: float,
        period: float,
        start: ArrayLike | None = None,
        phase: float = 0.0,
    ) -> None:
        v = _vecs(velocity=velocity, start=start)
        self.start, self.velocity_ = v["start"], v["velocity"]
        # the horizontal part sets the normal (all of it in 2-D)
        speed = float(np.hypot(self.velocity_[0], self.velocity_[1]))
        if speed == 0.0:
            raise InputError(
                f"velocity: a sine leader needs a nonzero "
                f"{'horizontal ' if self.velocity_.size == 3 else ''}velocity (it sets the "
                f"direction the sinusoid is perpendicular to), got {velocity!r}"
            )
        self.amplitude = _number(amplitude, "amplitude")
        self.period = _number(period, "period", positive=True)
        self.phase = _number(phase, "phase")
        normal = [-self.velocity_[1], self.velocity_[0]] + [0.0] * (self.velocity_.size - 2)
        self.normal = np.array(normal) / speed

    def _state(self, t: np.ndarray) -> State:
        w = 2.0 * math.pi / self.period
        arg = w * t + self.phase
        s, c = np.sin(arg)[:, None], np.cos(arg)[:, None]
        pos = self.start + t[:, None] * self.velocity_ + self.amplitude * s * self.normal
        vel = self.velocity_ + self.amplitude * w * c * self.normal
        acc = -self.amplitude * w * w * s * self.normal
        return pos, vel, acc

    def params(self) -> dict[str, Any]:
        return {
            "start": self.start.tolist(), "velocity": self.velocity_.tolist(),
            "amplitude": self.amplitude, "period": self.period, "phase": self.phase,
        }


class CircleLeader(LeaderTrajectory):
    """Uniform circular motion, counter-clockwise unless ``clockwise``.

    ``P(t) = center + radius (cos a, sin a)``, ``a = phase + 2 pi t / period`` (minus for
    clockwise); ``phase`` in radians.
    """

    kind = "circle"

    def __init__(
        self,
        radius: float,
        period: float,
        center: ArrayLike | None = None,
        phase: float = 0.0,
        clockwise: bool = False,
    ) -> None:
        self.center = _vecs(center=center)["center"]
        self.radius = _number(radius, "radius", positive=True)
        self.period = _number(period, "period", positive=True)
        self.phase = _number(phase, "phase")
        if not isinstance(clockwise, bool | np.bool_):
            raise InputError(f"clockwise: expected true or false, got {clockwise!r}")
        self.clockwise = bool(clockwise)

    def _state(self, t: np.ndarray) -> State:
        w = (-2.0 if self.clockwise else 2.0) * math.pi / self.period
        a = self.phase + w * t
        cs = np.column_stack([np.cos(a), np.sin(a)])
        vel = self.radius * w * np.column_stack([-cs[:, 1], cs[:, 0]])
        acc = -(w * w) * self.radius * cs
        if self.center.size == 3:  # horizontal circle at the height of the centre
            z = np.zeros((t.size, 1))
            cs, vel, acc = np.hstack([cs, z]), np.hstack([vel, z]), np.hstack([acc, z])
        pos = self.center + self.radius * cs
        return pos, vel, acc

    def params(self) -> dict[str, Any]:
        return {
            "center": self.center.tolist(), "radius": self.radius, "period": self.period,
            "phase": self.phase, "clockwise": self.clockwise,
        }


class HelixLeader(CircleLeader):
    """A climbing circle in 3-D (a helix about the vertical axis through ``center``).

    ``P(t) = center + (radius cos a, radius sin a, climb t)``, ``a = phase +- 2 pi t/period``:
    the horizontal motion of :class:`CircleLeader`, climbing at ``climb`` m/s (negative:
    descending; 0: a level circle).
    """

    kind = "helix"

    def __init__(
        self,
        radius: float,
        period: float,
        center: ArrayLike | None = None,
        climb: float = 0.0,
        phase: float = 0.0,
        clockwise: bool = False,
    ) -> None:
        super().__init__(radius, period, _vec(center, "center", 3) if center is not None
                         else np.zeros(3), phase, clockwise)  # fmt: skip
        self.climb = _number(climb, "climb")

    def _state(self, t: np.ndarray) -> State:
        pos, vel, acc = super()._state(t)
        pos[:, 2] += self.climb * t
        vel[:, 2] = self.climb
        return pos, vel, acc

    def params(self) -> dict[str, Any]:
        return {**super().params(), "climb": self.climb}


class WaypointLeader(LeaderTrajectory):
    """Piecewise-linear path through ``points`` (m, d) at constant ``speed`` (m/s).

    Starts at ``points[0]`` at t = 0.  Acceleration is zero everywhere (corner impulses are not
    represented); the velocity jumps at corners and the state at a corner time belongs to the
    outgoing segment.  Without ``loop`` the leader rests at the last point after arriving;
    with ``loop`` it returns to ``points[0]`` and repeats.  It rests at ``points[0]`` for t < 0.
    """

    kind = "waypoints"

    def __init__(self, points: ArrayLike, speed: float, loop: bool = False) -> None:
        try:
            p = np.array(points, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"points: expected an (m, d) list of [x, y] or [x, y, z], got "
                             f"{points!r}") from exc
        if p.ndim != 2 or p.shape[1] not in (2, 3) or p.shape[0] < 2:
            raise InputError(
                f"points: expected at least 2 waypoints as an (m, 2) or (m, 3) list, got shape "
                f"{p.shape}"
            )
        if not np.all(np.isfinite(p)):
            raise InputError("points: waypoints must be finite")
        if not isinstance(loop, bool | np.bool_):
            raise InputError(f"loop: expected true or false, got {loop!r}")
        self.points = p
        self.speed = _number(speed, "speed", positive=True)
        self.loop = bool(loop)
        path = np.vstack([p, p[:1]]) if self.loop else p
        seg = np.diff(path, axis=0)
        length = _norms(seg)
        zero = np.flatnonzero(length == 0.0)
        if zero.size:
            k = zero[0]
            raise InputError(
                f"points: waypoints {k} and {(k + 1) % len(p)} coincide at {p[k].tolist()}; "
                "consecutive waypoints must differ"
            )
        self._start = path[:-1]
        self._dir = seg / length[:, None]
        # cumulative arrival times at each vertex of the path
        self._t = np.concatenate([[0.0], np.cumsum(length / self.speed)])

    @property
    def duration(self) -> float:
        """Time (s) to travel the path once (one lap with ``loop``)."""
        return float(self._t[-1])

    def _state(self, t: np.ndarray) -> State:
        total = self._t[-1]
        tt = np.mod(t, total) if self.loop else t
        if self.loop:
            tt = np.where(t < 0, 0.0, tt)
        k = np.clip(np.searchsorted(self._t, tt, side="right") - 1, 0, len(self._dir) - 1)
        moving = (t >= 0.0) & (tt < total) if not self.loop else t >= 0.0
        tau = np.clip(tt - self._t[k], 0.0, None)
        vel = np.where(moving[:, None], self.speed * self._dir[k], 0.0)
        pos = self._start[k] + tau[:, None] * self.speed * self._dir[k]
        if not self.loop:
            pos = np.where((tt >= total)[:, None], self.points[-1], pos)
            pos = np.where((tt < 0.0)[:, None], self.points[0], pos)
        return pos, vel, np.zeros_like(pos)

    def params(self) -> dict[str, Any]:
        return {"points": self.points.tolist(), "speed": self.speed, "loop": self.loop}


#: kind name -> (class, required parameters, optional parameters)
LEADER_KINDS: dict[str, tuple[type[LeaderTrajectory], frozenset[str], frozenset[str]]] = {
    "static": (StaticLeader, frozenset(), frozenset({"start"})),
    "line": (LineLeader, frozenset({"velocity"}), frozenset({"start"})),
    "sine": (SineLeader, frozenset({"velocity", "amplitude", "period"}),
             frozenset({"start", "phase"})),
    "circle": (CircleLeader, frozenset({"radius", "period"}),
               frozenset({"center", "phase", "clockwise"})),
    "helix": (HelixLeader, frozenset({"radius", "period"}),
              frozenset({"center", "climb", "phase", "clockwise"})),
    "waypoints": (WaypointLeader, frozenset({"points", "speed"}), frozenset({"loop"})),
}


def make_leader(kind: str, **params: Any) -> LeaderTrajectory:
    """Build a leader trajectory from its kind name and parameters.

    Parameters
    ----------
    kind : {"static", "line", "sine", "circle", "helix", "waypoints"}
        The scenario file's ``leader.trajectory``.
    **params
        The kind's parameters (see the module docstring); unknown names are rejected.

    Raises
    ------
    InputError
        Unknown kind, unknown or missing parameter, or a bad value (the message names it).

    Examples
    --------
    >>> leader = make_leader("line", start=[0, 0], velocity=[0.2, 0])
    >>> pos, vel, acc = leader.state(10.0)
    >>> pos.tolist(), vel.tolist(), acc.tolist()
    ([2.0, 0.0], [0.2, 0.0], [0.0, 0.0])
    """
    if kind not in LEADER_KINDS:
        raise InputError(
            f"trajectory: unknown leader kind {kind!r}; expected one of "
            + ", ".join(repr(k) for k in LEADER_KINDS)
        )
    cls, required, optional = LEADER_KINDS[kind]
    unknown = sorted(set(params) - required - optional)
    if unknown:
        allowed = ", ".join(sorted(required | optional))
        raise InputError(
            f"leader: unknown parameter{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(unknown)} for trajectory {kind!r}; expected {allowed}"
        )
    missing = sorted(required - set(params))
    if missing:
        raise InputError(
            f"leader: trajectory {kind!r} needs parameter{'s' if len(missing) > 1 else ''} "
            f"{', '.join(missing)}"
        )
    return cls(**params)
