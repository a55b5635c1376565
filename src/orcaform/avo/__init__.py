"""AVO collision avoidance for agents with bounded acceleration (a float64 re-implementation
of AVO2 in numba).

Knows nothing about formations: it maps preferred velocities to new velocities whose change
per step is bounded by ``max_accel * accel_interval``.  Shares the neighbour grid and the
linear programs with :mod:`orcaform.orca`.
"""

from __future__ import annotations

from .api import AvoSolver, compute_velocities
from .simulator import Simulator

__all__ = ["AvoSolver", "Simulator", "compute_velocities"]
