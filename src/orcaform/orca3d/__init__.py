"""3-D ORCA collision avoidance (a float64 re-implementation of RVO2-3D in numba), with
static sphere and box obstacles that RVO2-3D lacks.

Knows nothing about formations: it maps preferred velocities to collision-free ones.
"""

from __future__ import annotations

from .api import VelocitySolver3D, compute_velocities
from .obstacles import Obstacles3D
from .simulator import Simulator3D

__all__ = ["Obstacles3D", "Simulator3D", "VelocitySolver3D", "compute_velocities"]
