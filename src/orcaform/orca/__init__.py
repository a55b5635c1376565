"""ORCA collision avoidance (a float64 re-implementation of RVO2 in numba).

Knows nothing about formations: it maps preferred velocities to collision-free ones.
"""

from __future__ import annotations

from .api import VelocitySolver, compute_velocities
from .obstacles import Obstacles
from .simulator import Simulator

__all__ = ["Obstacles", "Simulator", "VelocitySolver", "compute_velocities"]
