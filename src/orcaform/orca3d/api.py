"""``compute_velocities``: one 3-D ORCA step for a whole crowd (RVO2-3D semantics, float64).

Three tiers, as in :mod:`orcaform.orca.api`:

* serial kernels (:mod:`.neighbors`, :mod:`.planes`, :mod:`.obstacles`, :mod:`.lp`) that
  write into preallocated buffers;
* one driver over chunks of agents in grid order, compiled twice from the same body
  (:func:`_make_driver`): with ``prange`` for threads, and without (``prange`` is ``range``
  in a serial compile) for small crowds and one-thread runs, where starting a parallel
  region costs more than it saves;
* :func:`compute_velocities`, which validates and coerces with the 2-D engine's helpers and
  calls a driver.

Every agent's result goes to its own row, from the same snapshot of everybody: the answer
does not depend on the number of threads or on the chunk schedule.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
from numba import njit, prange
from numpy.typing import ArrayLike

from ..config import KERNEL_FLAGS, PARALLEL_FLAGS
from ..errors import InputError
from ..orca.api import _count_array, _param_array, _scalar
from ..orca.api import _state_array as _state_array_nd
from .lp import linear_program3, linear_program4
from .neighbors import build_grid3, choose_cell_size3, query_neighbors3
from .obstacles import Obstacles3D, obstacle_planes
from .planes import agent_orca_plane

__all__ = ["STAGE_FULL", "STAGE_NEIGHBORS", "VelocitySolver3D", "compute_velocities"]

#: Stages of the driver: stop after the neighbour search (row = (count, 0, 0)) or run all.
STAGE_NEIGHBORS = 1
STAGE_FULL = 3

# Agents per parallel work item: scratch is allocated once per chunk.
_CHUNK = 64
# Below this many agents the serial compile of the driver runs.
_PARALLEL_MIN_AGENTS = 512


@njit(**KERNEL_FLAGS)
def _setup(positions, velocities, pref_velocities, radius, max_speed, neighbor_dist,
           max_neighbors, time_horizon, time_horizon_obst):
    """Grid and agent state in grid order (serial, O(n))."""
    n = positions.shape[0]
    h = choose_cell_size3(positions, neighbor_dist, max_neighbors)
    order, sp, scell, cell_start, table, lo, ncell = build_grid3(positions, h)
    sv = np.empty((n, 3))
    spref = np.empty((n, 3))
    # Per-slot scalars: radius, max speed, neighbour distance, 1 / tau, tau_obst.
    sf = np.empty((5, n))
    skm = np.empty(n, dtype=np.int64)
    k_cap = 0
    for s in range(n):
        i = order[s]
        for a in range(3):
            sv[s, a] = velocities[i, a]
            spref[s, a] = pref_velocities[i, a]
        sf[0, s] = radius[i]
        sf[1, s] = max_speed[i]
        sf[2, s] = neighbor_dist[i]
        sf[3, s] = 1.0 / time_horizon[i]
        sf[4, s] = time_horizon_obst[i]
        skm[s] = max_neighbors[i]
        k_cap = max(k_cap, min(max_neighbors[i], n - 1))
    return h, order, sp, scell, cell_start, table, lo, ncell, sv, spref, sf, skm, k_cap


@njit(**KERNEL_FLAGS)
def _chunk(c, time_step, h, order, sp, scell, cell_start, table, lo, ncell, sv, spref, sf,
           skm, k_cap, spheres, boxes, stage, out):
    """All the work for the agents in sorted slots ``c * _CHUNK .. (c + 1) * _CHUNK - 1``."""
    n = order.shape[0]
    m = spheres.shape[0] + boxes.shape[0]
    k_buf = max(k_cap, 1)
    s0 = c * _CHUNK
    s1 = min(n, s0 + _CHUNK)
    nbr_slot = np.empty((_CHUNK, k_buf), dtype=np.int64)
    nbr_dsq = np.empty((_CHUNK, k_buf))
    counts = np.empty(_CHUNK, dtype=np.int64)
    planes = np.empty((m + k_buf, 6))
    proj = np.empty((m + k_buf, 6))
    inv_time_step = 1.0 / time_step
    query_neighbors3(s0, s1, sf[2], skm, k_cap, order, sp, scell, cell_start, table, lo,
                     ncell, h, nbr_slot, nbr_dsq, counts)
    for s in range(s0, s1):
        row = s - s0
        i = order[s]
        n_nbrs = counts[row]
        if stage == 1:
            out[i, 0] = n_nbrs
            out[i, 1] = 0.0
            out[i, 2] = 0.0
            continue
        px = sp[s, 0]
        py = sp[s, 1]
        pz = sp[s, 2]
        vx = sv[s, 0]
        vy = sv[s, 1]
        vz = sv[s, 2]
        rad = sf[0, s]
        speed = sf[1, s]
        n_obst = 0
        if m > 0:
            n_obst = obstacle_planes(px, py, pz, vx, vy, vz, rad, sf[4, s], speed, time_step,
                                     spheres, boxes, planes)
        inv_tau = sf[3, s]
        for k in range(n_nbrs):
            t = nbr_slot[row, k]
            j = n_obst + k
            (planes[j, 0], planes[j, 1], planes[j, 2], planes[j, 3], planes[j, 4],
             planes[j, 5]) = agent_orca_plane(
                px, py, pz, vx, vy, vz, rad, sp[t, 0], sp[t, 1], sp[t, 2], sv[t, 0], sv[t, 1],
                sv[t, 2], sf[0, t], inv_tau, inv_time_step,
            )
        n_planes = n_obst + n_nbrs
        fail, rx, ry, rz = linear_program3(planes, n_planes, speed, spref[s, 0], spref[s, 1],
                                           spref[s, 2], False)
        if fail < n_planes:
            if fail >= n_obst:
                rx, ry, rz = linear_program4(planes, n_planes, n_obst, fail, speed, rx, ry, rz,
                                             proj)
            else:
                # The obstacle planes alone failed (the epsilon tests of the LPs, or an agent
                # that overlaps obstacles): the least violation of the obstacle planes only.
                rx, ry, rz = linear_program4(planes, n_obst, 0, fail, speed, rx, ry, rz, proj)
        if not (math.isfinite(rx) and math.isfinite(ry) and math.isfinite(rz)):
            # Never seen (NaN planes are inert); a product must not return NaN: stop.
            rx = 0.0
            ry = 0.0
            rz = 0.0
        out[i, 0] = rx
        out[i, 1] = ry
        out[i, 2] = rz


def _make_driver(flags: dict):
    """The driver compiled with ``flags``: parallel over chunks when ``flags`` say so."""
    parallel = bool(flags.get("parallel", False))

    def driver(positions, velocities, pref_velocities, radius, max_speed, neighbor_dist,
               max_neighbors, time_horizon, time_horizon_obst, time_step, spheres, boxes,
               stage, out):
        n = positions.shape[0]
        if n == 0:
            return parallel
        (h, order, sp, scell, cell_start, table, lo, ncell, sv, spref, sf, skm,
         k_cap) = _setup(positions, velocities, pref_velocities, radius, max_speed,
                         neighbor_dist, max_neighbors, time_horizon, time_horizon_obst)
        for c in prange((n + _CHUNK - 1) // _CHUNK):
            _chunk(c, time_step, h, order, sp, scell, cell_start, table, lo, ncell, sv, spref,
                   sf, skm, k_cap, spheres, boxes, stage, out)
        # (Returning the flag also makes it part of the closure, so the two compiles have
        # distinct cache keys.)
        return parallel

    return njit(**flags)(driver)


_driver_parallel = _make_driver(PARALLEL_FLAGS)
_driver_serial = _make_driver(KERNEL_FLAGS)


# ---------------------------------------------------------------------------- validation
def _state_array(value: Any, name: str, n: int | None) -> np.ndarray:
    return _state_array_nd(value, name, n, 3)


def _prepare_params(n, time_step, radius, max_speed, neighbor_dist, max_neighbors,
                    time_horizon, time_horizon_obst, obstacles) -> tuple:
    dt = _scalar(time_step, "time_step")
    rad = _param_array(radius, "radius", n, positive=True)
    speed = _param_array(max_speed, "max_speed", n, positive=True, allow_zero=True)
    nd = _param_array(neighbor_dist, "neighbor_dist", n, positive=True, allow_zero=True)
    kmax = _count_array(max_neighbors, "max_neighbors", n)
    tau = _param_array(time_horizon, "time_horizon", n, positive=True)
    if time_horizon_obst is None:
        tau_obst = tau
    else:
        tau_obst = _param_array(time_horizon_obst, "time_horizon_obst", n, positive=True)
    if obstacles is None:
        obstacles = _EMPTY
    elif not isinstance(obstacles, Obstacles3D):
        raise InputError(f"obstacles must be an orcaform.orca3d.Obstacles3D or None, got "
                         f"{type(obstacles).__name__}")
    return rad, speed, nd, kmax, tau, tau_obst, dt, obstacles


_EMPTY = Obstacles3D.empty()


def _run(pos, vel, pref, params: tuple, stage: int) -> np.ndarray:
    rad, speed, nd, kmax, tau, tau_obst, dt, obstacles = params
    out = np.empty_like(pos)
    spheres, boxes = obstacles.kernel_args()
    if pos.shape[0] < _PARALLEL_MIN_AGENTS or numba.get_num_threads() == 1:
        _driver_serial(pos, vel, pref, rad, speed, nd, kmax, tau, tau_obst, dt, spheres, boxes,
                       stage, out)
        return out
    # Hand out chunks dynamically (a preempted thread does not hold up the others); the
    # answer does not depend on the schedule.
    with numba.parallel_chunksize(1):
        _driver_parallel(pos, vel, pref, rad, speed, nd, kmax, tau, tau_obst, dt, spheres,
                         boxes, stage, out)
    return out


def compute_velocities(
    positions: ArrayLike,
    velocities: ArrayLike,
    pref_velocities: ArrayLike,
    *,
    time_step: float,
    radius: ArrayLike,
    max_speed: ArrayLike,
    neighbor_dist: ArrayLike,
    max_neighbors: ArrayLike,
    time_horizon: ArrayLike,
    time_horizon_obst: ArrayLike | None = None,
    obstacles: Obstacles3D | None = None,
) -> np.ndarray:
    """New collision-free velocities in 3-D: one RVO2-3D ``doStep`` without the update.

    Neighbour search, ORCA planes and linearProgram1-4 exactly as RVO2-3D, in float64, every
    agent from the same snapshot.  The caller then moves the agents
    (``p += v_new * time_step``).  Static obstacles (which RVO2-3D lacks) add one hard plane
    each (see :mod:`orcaform.orca3d.obstacles`).

    Parameters
    ----------
    positions, velocities, pref_velocities : array-like (n, 3)
        Positions (m), current and preferred velocities (m/s).
    time_step : float
        Simulation step (s), > 0; overlapping agents are pushed apart within one step.
    radius : float or array-like (n,)
        Agent radii (m), > 0.
    max_speed : float or array-like (n,)
        Speed limits (m/s), >= 0.
    neighbor_dist : float or array-like (n,)
        Only agents strictly closer than this (m, >= 0) are considered.
    max_neighbors : int or array-like (n,)
        At most this many nearest agents are considered (>= 0).
    time_horizon : float or array-like (n,)
        Look-ahead against other agents (s), > 0.
    time_horizon_obst : float or array-like (n,), optional
        Look-ahead against obstacles (s), > 0; defaults to ``time_horizon``.  The obstacle
        planes use ``max(time_horizon_obst, time_step)``.
    obstacles : Obstacles3D, optional
        Static spheres and boxes; None for none.

    Returns
    -------
    ndarray (n, 3) float64
        The new velocities (m/s).  Always finite; ``|v| <= max_speed`` up to rounding.

    Raises
    ------
    orcaform.errors.InputError
        On a wrong shape, a non-finite state, a non-positive radius, time step or horizon, a
        negative speed or neighbour distance, or a non-integer or negative ``max_neighbors``.

    Examples
    --------
    Two agents flying into each other side-step:

    >>> import numpy as np
    >>> p = np.array([[-2.0, 0.0, 0.0], [2.0, 0.0, 0.05]])
    >>> pref = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    >>> v = compute_velocities(p, pref, pref, time_step=0.25, radius=0.5, max_speed=1.0,
    ...                        neighbor_dist=10.0, max_neighbors=10, time_horizon=5.0)
    >>> bool(abs(v[0, 2]) > 0.05 and np.allclose(v[0], -v[1]))
    True
    """
    pos = _state_array(positions, "positions", None)
    n = pos.shape[0]
    vel = _state_array(velocities, "velocities", n)
    pref = _state_array(pref_velocities, "pref_velocities", n)
    params = _prepare_params(n, time_step, radius, max_speed, neighbor_dist, max_neighbors,
                             time_horizon, time_horizon_obst, obstacles)
    return _run(pos, vel, pref, params, STAGE_FULL)


class VelocitySolver3D:
    """:func:`compute_velocities` with the parameters validated once, for repeated calls.

    Parameters
    ----------
    n : int
        Number of agents.
    time_step, radius, max_speed, neighbor_dist, max_neighbors, time_horizon,
    time_horizon_obst, obstacles
        As for :func:`compute_velocities`.

    Examples
    --------
    >>> solver = VelocitySolver3D(2, time_step=0.25, radius=0.5, max_speed=1.0,
    ...                           neighbor_dist=10.0, max_neighbors=10, time_horizon=5.0)
    >>> p = np.array([[-2.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    >>> solver(p, -p / 2, -p / 2).shape
    (2, 3)
    """

    def __init__(self, n: int, *, time_step: float, radius: ArrayLike, max_speed: ArrayLike,
                 neighbor_dist: ArrayLike, max_neighbors: ArrayLike, time_horizon: ArrayLike,
                 time_horizon_obst: ArrayLike | None = None,
                 obstacles: Obstacles3D | None = None):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise InputError(f"n must be a non-negative integer, got {n!r}")
        self.n = int(n)
        self._params = _prepare_params(self.n, time_step, radius, max_speed, neighbor_dist,
                                       max_neighbors, time_horizon, time_horizon_obst,
                                       obstacles)

    def __call__(self, positions: ArrayLike, velocities: ArrayLike,
                 pref_velocities: ArrayLike) -> np.ndarray:
        """New velocities ``(n, 3)`` for this state (see :func:`compute_velocities`)."""
        pos = _state_array(positions, "positions", self.n)
        vel = _state_array(velocities, "velocities", self.n)
        pref = _state_array(pref_velocities, "pref_velocities", self.n)
        return _run(pos, vel, pref, self._params, STAGE_FULL)
