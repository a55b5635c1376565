"""Static 3-D obstacles as a scenario describes them: spheres and axis-aligned boxes.

These are plain geometry (no avoidance): a scenario's ``[[obstacles]]`` in a 3-D run become a
tuple of :class:`Sphere` and :class:`Box`; the simulation hands them to the 3-D avoidance
engine, and :func:`solid_clearance` measures how far each agent stays from them (metrics).

Signed distance from a point ``p``:

* sphere: ``|p - center| - radius``;
* box ``[lo, hi]``: outside, the Euclidean distance to the box; inside, minus the distance to
  the nearest face.

An agent of radius ``r`` is clear of the obstacle when the signed distance is ``>= r``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .errors import InputError

__all__ = ["Box", "Sphere", "solid_clearance", "solid_signed_distance"]


def _vec3(value: ArrayLike, name: str) -> np.ndarray:
    v = np.array(value, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InputError(f"{name}: expected a finite point [x, y, z], got {value!r}")
    return v


@dataclass(frozen=True, eq=False)
class Sphere:
    """A solid ball: ``center`` (3,) (m), ``radius`` > 0 (m)."""

    center: np.ndarray
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec3(self.center, "center"))
        r = float(self.radius)
        if not np.isfinite(r) or r <= 0:
            raise InputError(f"radius: expected a finite number > 0, got {self.radius!r}")
        object.__setattr__(self, "radius", r)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """``|p - center| - radius`` for points (..., 3)."""
        d = np.asarray(points, dtype=np.float64) - self.center
        return np.sqrt(np.sum(d * d, axis=-1)) - self.radius

    def to_dict(self) -> dict[str, object]:
        return {"center": self.center.tolist(), "radius": self.radius}


@dataclass(frozen=True, eq=False)
class Box:
    """A solid axis-aligned box between the corners ``lo`` and ``hi`` (3,) (m), ``lo < hi``."""

    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        lo, hi = _vec3(self.lo, "min"), _vec3(self.hi, "max")
        if not np.all(lo < hi):
            raise InputError(f"min, max: expected min < max in every coordinate, got min = "
                             f"{lo.tolist()}, max = {hi.tolist()}")  # fmt: skip
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance to the box outside it, minus the distance to the nearest face inside."""
        p = np.asarray(points, dtype=np.float64)
        centre, half = 0.5 * (self.lo + self.hi), 0.5 * (self.hi - self.lo)
        q = np.abs(p - centre) - half  # > 0 along the axes where p is outside the slab
        outside = np.sqrt(np.sum(np.maximum(q, 0.0) ** 2, axis=-1))
        inside = np.minimum(np.max(q, axis=-1), 0.0)
        return outside + inside

    def to_dict(self) -> dict[str, object]:
        return {"min": self.lo.tolist(), "max": self.hi.tolist()}


Solid = Sphere | Box


def solid_signed_distance(points: ArrayLike, solids: tuple[Solid, ...] | list[Solid]) -> np.ndarray:
    """Signed distance (m) from points (..., 3) to the nearest solid (``+inf`` with none)."""
    p = np.asarray(points, dtype=np.float64)
    out = np.full(p.shape[:-1], np.inf)
    for s in solids:
        np.minimum(out, s.signed_distance(p), out=out)
    return out


def solid_clearance(
    positions: ArrayLike, radius: ArrayLike, solids: tuple[Solid, ...] | list[Solid]
) -> np.ndarray:
    """Clearance of every agent to the solids, shape (T, n) (m): signed distance minus radius.

    Parameters
    ----------
    positions : array_like, shape (T, n, 3)
    radius : array_like, shape (n,)
    solids : sequence of Sphere or Box

    Returns
    -------
    ndarray, shape (T, n); negative where an agent overlaps an obstacle, ``+inf`` with none.
    """
    return solid_signed_distance(positions, solids) - np.asarray(radius, dtype=np.float64)
