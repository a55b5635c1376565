"""``Simulator``: a small AVO2-style stateful wrapper around :func:`compute_velocities`.

The same struct-of-arrays facade as :class:`orcaform.orca.Simulator` (add agents, set
preferred velocities, step), with AVO2's per-agent parameters and no obstacles (AVO2 has
none).  :meth:`Simulator.step` is AVO2's ``doStep``: all new velocities from the same snapshot,
then ``v <- v_new`` and ``p <- p + v_new * time_step``.  It is not a second implementation.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from ..orca.api import _count_array, _param_array
from ..orca.simulator import Simulator as _OrcaSimulator
from .api import compute_velocities

__all__ = ["AGENT_DEFAULTS", "Simulator"]

#: AVO2's per-agent parameters and the defaults used when neither the simulator nor the agent
#: sets them: its Circle example's ``setAgentDefaults(15, 10, 10, 1.5, 4, 2, 2)``.
AGENT_DEFAULTS: dict[str, float | int] = {
    "radius": 1.5,
    "max_speed": 4.0,
    "max_accel": 2.0,
    "accel_interval": 2.0,
    "neighbor_dist": 15.0,
    "max_neighbors": 10,
    "time_horizon": 10.0,
}


class Simulator(_OrcaSimulator):
    """AVO2-like crowd simulator (float64).

    Parameters
    ----------
    time_step : float
        Step length (s), > 0.
    **agent_defaults
        Defaults for the agents added later: ``radius`` (m), ``max_speed`` (m/s),
        ``max_accel`` (m/s²), ``accel_interval`` (s), ``neighbor_dist`` (m),
        ``max_neighbors``, ``time_horizon`` (s), ``velocity`` (m/s, (2,)).  Missing keys take
        :data:`AGENT_DEFAULTS` (AVO2's Circle example values) and a zero velocity.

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
    """

    AGENT_DEFAULTS = AGENT_DEFAULTS

    @staticmethod
    def _validate_params(params: dict[str, Any]) -> None:
        try:
            for key in ("radius", "max_accel", "accel_interval", "time_horizon"):
                _param_array(params[key], key, 1, positive=True)
            for key in ("max_speed", "neighbor_dist"):
                _param_array(params[key], key, 1, positive=True, allow_zero=True)
            _count_array(params["max_neighbors"], "max_neighbors", 1)
        except InputError as exc:
            raise InputError(f"add_agent: {exc}") from None

    def add_obstacle(self, vertices: ArrayLike) -> int:
        """Not available: AVO2 has no obstacles."""
        raise InputError("AVO has no obstacles (AVO2 has none); use orcaform.orca.Simulator")

    def process_obstacles(self) -> None:
        """Not available: AVO2 has no obstacles."""
        raise InputError("AVO has no obstacles (AVO2 has none); use orcaform.orca.Simulator")

    def compute_new_velocities(self) -> np.ndarray:
        """The new velocities (n, 2) of the current state, without moving anybody."""
        a = self._arrays
        n = self._n
        return compute_velocities(
            a["positions"][:n], a["velocities"][:n], a["pref_velocities"][:n],
            time_step=self.time_step, radius=a["radius"][:n], max_speed=a["max_speed"][:n],
            max_accel=a["max_accel"][:n], accel_interval=a["accel_interval"][:n],
            neighbor_dist=a["neighbor_dist"][:n], max_neighbors=a["max_neighbors"][:n],
            time_horizon=a["time_horizon"][:n],
        )
