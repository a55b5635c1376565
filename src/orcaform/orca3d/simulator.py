"""``Simulator3D``: the RVO2-3D-style stateful wrapper around
:func:`orcaform.orca3d.compute_velocities`.

The 2-D :class:`orcaform.orca.Simulator` with 3-D state (its set-up, per-step input and
read-out are dimension-generic) and RVO2-3D's engine; obstacles are spheres and boxes
(:class:`Obstacles3D`) instead of polygons.  ``step`` is RVO2-3D's ``doStep``: all new
velocities from the same snapshot, then ``v <- v_new`` and ``p <- p + v_new * time_step``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..orca.simulator import Simulator
from .api import compute_velocities
from .obstacles import Obstacles3D

__all__ = ["Simulator3D"]


class Simulator3D(Simulator):
    """RVO2-3D-like crowd simulator (float64), with static spheres and boxes.

    Parameters
    ----------
    time_step : float
        Step length (s), > 0.
    **agent_defaults
        As for :class:`orcaform.orca.Simulator` (``velocity`` is a triple).
        ``time_horizon_obst`` applies to the obstacles only.

    Examples
    --------
    >>> sim = Simulator3D(0.25, radius=0.5, max_speed=1.0, neighbor_dist=5.0)
    >>> a = sim.add_agent((-3.0, 0.0, 0.0))
    >>> b = sim.add_agent((3.0, 0.0, 0.1))
    >>> sim.set_pref_velocities([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    >>> for _ in range(40):
    ...     sim.step()
    >>> float(np.linalg.norm(sim.positions[a] - sim.positions[b])) > 1.0
    True
    """

    _DIM = 3

    def __init__(self, time_step: float, **agent_defaults: Any):
        super().__init__(time_step, **agent_defaults)
        self._spheres: list[np.ndarray] = []
        self._boxes: list[np.ndarray] = []

    def add_obstacle(self, vertices: ArrayLike) -> int:  # noqa: D102
        raise TypeError("Simulator3D has no polygon obstacles; use add_sphere or add_box")

    def add_sphere(self, center: ArrayLike, radius: float) -> int:
        """Add a static sphere (m); it takes effect at :meth:`process_obstacles`.  Returns
        its index among the spheres."""
        row = np.append(np.asarray(center, dtype=np.float64).reshape(-1), float(radius))
        Obstacles3D(spheres=[row])
        self._spheres.append(row)
        return len(self._spheres) - 1

    def add_box(self, lower: ArrayLike, upper: ArrayLike) -> int:
        """Add a static axis-aligned box with corners ``lower < upper`` (m); it takes effect
        at :meth:`process_obstacles`.  Returns its index among the boxes."""
        row = np.concatenate([np.asarray(lower, dtype=np.float64).reshape(-1),
                              np.asarray(upper, dtype=np.float64).reshape(-1)])
        Obstacles3D(boxes=[row])
        self._boxes.append(row)
        return len(self._boxes) - 1

    def process_obstacles(self) -> None:
        """Use every sphere and box added so far."""
        if self._spheres or self._boxes:
            self._obstacles = Obstacles3D(spheres=self._spheres or None,
                                          boxes=self._boxes or None)
        else:
            self._obstacles = None

    def compute_new_velocities(self) -> np.ndarray:
        """The new velocities (n, 3) of the current state, without moving anybody."""
        a = self._arrays
        n = self._n
        return compute_velocities(
            a["positions"][:n], a["velocities"][:n], a["pref_velocities"][:n],
            time_step=self.time_step, radius=a["radius"][:n], max_speed=a["max_speed"][:n],
            neighbor_dist=a["neighbor_dist"][:n], max_neighbors=a["max_neighbors"][:n],
            time_horizon=a["time_horizon"][:n], time_horizon_obst=a["time_horizon_obst"][:n],
            obstacles=self._obstacles,
        )
