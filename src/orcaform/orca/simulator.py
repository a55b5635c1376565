"""``Simulator``: a small RVO2-style stateful wrapper around :func:`compute_velocities`.

For users who think in RVO2 terms (``RVOSimulator``: add agents, add obstacles, process them,
set preferred velocities, step).  The state is a struct of arrays; :meth:`Simulator.step`
calls :func:`~orcaform.orca.compute_velocities` and then moves every agent, exactly as RVO2's
``doStep`` (all new velocities from the same snapshot, then ``v <- v_new``,
``p <- p + v_new * time_step``).  It is not a second implementation.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from .api import _count_array, _param_array, _scalar, compute_velocities
from .obstacles import Obstacles

__all__ = ["Simulator"]

#: RVO2's per-agent parameters and the defaults used when neither the simulator nor the
#: agent sets them (RVO2 has no built-in defaults; these are its Circle example's).
AGENT_DEFAULTS: dict[str, float | int] = {
    "radius": 1.5,
    "max_speed": 2.0,
    "neighbor_dist": 15.0,
    "max_neighbors": 10,
    "time_horizon": 10.0,
    "time_horizon_obst": 10.0,
}
_VECTOR_KEYS = ("velocity", "pref_velocity")


class Simulator:
    """RVO2-like crowd simulator (float64).

    Parameters
    ----------
    time_step : float
        Step length (s), > 0.
    **agent_defaults
        Defaults for the agents added later: ``radius`` (m), ``max_speed`` (m/s),
        ``neighbor_dist`` (m), ``max_neighbors``, ``time_horizon`` (s),
        ``time_horizon_obst`` (s), ``velocity`` (m/s, (2,)).  Missing keys take
        :data:`AGENT_DEFAULTS` (RVO2's Circle example values) and a zero velocity.

    Examples
    --------
    >>> sim = Simulator(0.25, radius=0.5, max_speed=1.0, neighbor_dist=5.0)
    >>> a = sim.add_agent((-3.0, 0.0))
    >>> b = sim.add_agent((3.0, 0.0))
    >>> sim.set_pref_velocities([[1.0, 0.0], [-1.0, 0.0]])
    >>> for _ in range(40):
    ...     sim.step()
    >>> float(np.hypot(*(sim.positions[a] - sim.positions[b]))) > 1.0
    True
    >>> sim.global_time
    10.0
    """

    #: The per-agent parameters and their defaults (a subclass for another engine, such as
    #: :class:`orcaform.avo.Simulator`, replaces them and :meth:`_validate_params`).
    AGENT_DEFAULTS: dict[str, float | int] = AGENT_DEFAULTS
    #: Dimension of positions and velocities (:class:`orcaform.orca3d.Simulator3D`: 3).
    _DIM = 2

    def __init__(self, time_step: float, **agent_defaults: Any):
        self.time_step = _scalar(time_step, "time_step")
        self._defaults: dict[str, Any] = dict(self.AGENT_DEFAULTS)
        self._defaults["velocity"] = (0.0,) * self._DIM
        self._defaults.update(self._check_keys(agent_defaults, "agent_defaults"))
        self._n = 0
        self._cap = 0
        self._arrays: dict[str, np.ndarray] = {}
        self._grow(16)
        self._polygons: list[np.ndarray] = []
        self._obstacles: Obstacles | None = None
        self.global_time = 0.0

    # ------------------------------------------------------------------ set-up
    @classmethod
    def _check_keys(cls, values: dict[str, Any], where: str) -> dict[str, Any]:
        known = set(cls.AGENT_DEFAULTS) | set(_VECTOR_KEYS)
        unknown = sorted(set(values) - known)
        if unknown:
            raise InputError(
                f"{where}: unknown key(s) {unknown}; expected some of {sorted(known)}"
            )
        return values

    @staticmethod
    def _validate_params(params: dict[str, Any]) -> None:
        """The same checks as compute_velocities, on one agent's values."""
        _validate_orca_params(params)

    def _grow(self, cap: int) -> None:
        new: dict[str, np.ndarray] = {}
        for key in ("positions", "velocities", "pref_velocities"):
            arr = np.zeros((cap, self._DIM))
            if key in self._arrays:
                arr[: self._n] = self._arrays[key][: self._n]
            new[key] = arr
        for key in self.AGENT_DEFAULTS:
            arr = np.zeros(cap, dtype=np.int64 if key == "max_neighbors" else np.float64)
            if key in self._arrays:
                arr[: self._n] = self._arrays[key][: self._n]
            new[key] = arr
        self._arrays = new
        self._cap = cap

    def add_agent(self, position: ArrayLike, **overrides: Any) -> int:
        """Add an agent at ``position`` (m, (2,)); ``overrides`` replace the defaults for this
        agent (same keys as the constructor, plus ``pref_velocity``).  Returns its id (0, 1,
        ...), the row of the state arrays."""
        self._check_keys(overrides, "add_agent")
        values = {**self._defaults, **overrides}
        pos = _vector(position, "position", self._DIM)
        vel = _vector(values["velocity"], "velocity", self._DIM)
        pref = _vector(values.get("pref_velocity", (0.0,) * self._DIM), "pref_velocity",
                       self._DIM)
        params = {}
        for key in self.AGENT_DEFAULTS:
            value = values[key]
            if np.ndim(value) != 0:
                raise InputError(f"{key} must be a scalar for one agent, got {value!r}")
            params[key] = value
        # Reuse the library's validation for the parameter values.
        self._validate_params(params)
        if self._n == self._cap:
            self._grow(2 * self._cap)
        i = self._n
        a = self._arrays
        a["positions"][i] = pos
        a["velocities"][i] = vel
        a["pref_velocities"][i] = pref
        for key, value in params.items():
            a[key][i] = value
        self._n += 1
        return i

    def add_obstacle(self, vertices: ArrayLike) -> int:
        """Add a polygon (k, 2) (counter-clockwise = solid, clockwise = agents inside,
        2 vertices = a segment).  It takes effect at :meth:`process_obstacles`, as in RVO2.
        Returns the polygon's index."""
        # Validate now, so the error points at this call.
        Obstacles([vertices])
        self._polygons.append(np.array(vertices, dtype=np.float64))
        return len(self._polygons) - 1

    def process_obstacles(self) -> None:
        """Build the obstacle structure from every polygon added so far."""
        self._obstacles = Obstacles(self._polygons) if self._polygons else None

    # ------------------------------------------------------------------ per-step input
    def set_pref_velocity(self, i: int, velocity: ArrayLike) -> None:
        """Set agent ``i``'s preferred velocity (m/s, (2,))."""
        self._arrays["pref_velocities"][self._index(i)] = _vector(velocity, "velocity",
                                                                  self._DIM)

    def set_pref_velocities(self, velocities: ArrayLike) -> None:
        """Set every agent's preferred velocity at once, ``(n, 2)``."""
        arr = np.asarray(velocities, dtype=np.float64)
        if arr.shape != (self._n, self._DIM):
            raise InputError(
                f"velocities must have shape ({self._n}, {self._DIM}), got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise InputError("velocities must be finite")
        self._arrays["pref_velocities"][: self._n] = arr

    def set_position(self, i: int, position: ArrayLike) -> None:
        """Move agent ``i`` to ``position`` (m)."""
        self._arrays["positions"][self._index(i)] = _vector(position, "position", self._DIM)

    def set_velocity(self, i: int, velocity: ArrayLike) -> None:
        """Set agent ``i``'s current velocity (m/s)."""
        self._arrays["velocities"][self._index(i)] = _vector(velocity, "velocity", self._DIM)

    def _index(self, i: int) -> int:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < self._n:
            raise InputError(f"agent id must be an integer in [0, {self._n}), got {i!r}")
        return int(i)

    # ------------------------------------------------------------------ stepping
    def compute_new_velocities(self) -> np.ndarray:
        """The new velocities (n, 2) of the current state, without moving anybody."""
        a = self._arrays
        n = self._n
        return compute_velocities(
            a["positions"][:n], a["velocities"][:n], a["pref_velocities"][:n],
            time_step=self.time_step, radius=a["radius"][:n], max_speed=a["max_speed"][:n],
            neighbor_dist=a["neighbor_dist"][:n], max_neighbors=a["max_neighbors"][:n],
            time_horizon=a["time_horizon"][:n], time_horizon_obst=a["time_horizon_obst"][:n],
            obstacles=self._obstacles,
        )

    def step(self) -> None:
        """One RVO2 ``doStep``: new velocities for all, then ``v <- v_new``,
        ``p <- p + v_new * time_step``, ``global_time += time_step``."""
        new = self.compute_new_velocities()
        n = self._n
        self._arrays["velocities"][:n] = new
        self._arrays["positions"][:n] += new * self.time_step
        self.global_time += self.time_step

    # ------------------------------------------------------------------ read-out
    @property
    def num_agents(self) -> int:
        return self._n

    def _view(self, key: str) -> np.ndarray:
        v = self._arrays[key][: self._n].view()
        v.setflags(write=False)
        return v

    @property
    def positions(self) -> np.ndarray:
        """(n, 2) read-only view of the positions (m)."""
        return self._view("positions")

    @property
    def velocities(self) -> np.ndarray:
        """(n, 2) read-only view of the current velocities (m/s)."""
        return self._view("velocities")

    @property
    def pref_velocities(self) -> np.ndarray:
        """(n, 2) read-only view of the preferred velocities (m/s)."""
        return self._view("pref_velocities")

    def agent_params(self) -> dict[str, np.ndarray]:
        """The per-agent parameter arrays (n,), read-only views, keyed like the defaults."""
        return {key: self._view(key) for key in self.AGENT_DEFAULTS}

    @property
    def obstacles(self) -> Obstacles | None:
        """The processed obstacles (None before :meth:`process_obstacles` or without any)."""
        return self._obstacles


def _vector(value: Any, name: str, dim: int = 2) -> np.ndarray:
    what = "pair (x, y)" if dim == 2 else "triple (x, y, z)"
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a finite {what} of real numbers, got {value!r}") from None
    if arr.shape != (dim,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be a finite {what}, got {value!r}")
    return arr


def _validate_orca_params(params: dict[str, Any]) -> None:
    """The same checks as compute_velocities, on one agent's values."""
    try:
        for key in ("radius", "time_horizon", "time_horizon_obst"):
            _param_array(params[key], key, 1, positive=True)
        for key in ("max_speed", "neighbor_dist"):
            _param_array(params[key], key, 1, positive=True, allow_zero=True)
        _count_array(params["max_neighbors"], "max_neighbors", 1)
    except InputError as exc:
        raise InputError(f"add_agent: {exc}") from None
