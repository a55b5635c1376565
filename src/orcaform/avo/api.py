"""``compute_velocities``: one AVO step for a whole crowd (AVO2 semantics, float64).

Three tiers, as :mod:`orcaform.orca.api`:

* serial kernels: the AVO lines (:mod:`.lines`), and, shared with ORCA, the neighbour grid
  (:mod:`orcaform.orca.neighbors`) and the linear programs (:mod:`orcaform.orca.lp`; AVO2's
  are RVO2's, run on the velocity *change* inside the disc of radius
  ``max_accel * accel_interval``);
* :func:`_avo_driver`, one ``@njit(parallel=True)`` driver over chunks of agents in grid
  order, with a ``serial`` switch that runs the same chunks in a plain loop (for small crowds
  and one thread: the parallel region is only entered on the ``prange`` branch, so the switch
  costs nothing and no serial twin of the driver is needed);
* :func:`compute_velocities`, which validates and coerces with ORCA's helpers and calls the
  driver.
"""

from __future__ import annotations

import threading

import numba
import numpy as np
from numba import njit, prange
from numpy.typing import ArrayLike

from ..config import KERNEL_FLAGS, PARALLEL_FLAGS
from ..errors import InputError
from ..orca.api import _count_array, _param_array, _scalar, _state_array
from ..orca.lp import linear_program2, linear_program3
from ..orca.neighbors import _query_slots, build_grid_into, choose_cell_size, grid_work_size
from .lines import AVO_SAMPLES, avo_agent_line, speed_lines

__all__ = ["AvoSolver", "compute_velocities"]

_CHUNK = 64
_PARALLEL_MIN_AGENTS = 256
# Rows of the float workspace (12, n): 0, 1 the sorted positions (the grid's sx, sy), then the
# agent state and parameters in grid order.
_VX, _VY, _RAD, _PVX, _PVY, _SPEED, _ND, _TAU, _ACC, _DELTA = range(2, 12)
_FROWS = 12


@njit(**KERNEL_FLAGS)
def _setup(positions, velocities, pref_velocities, radius, max_speed, max_accel,
           accel_interval, neighbor_dist, max_neighbors, time_horizon, iwork, fwork):
    """Grid, and the agent state and parameters copied into grid order (serial, O(n))."""
    n = positions.shape[0]
    h = choose_cell_size(positions, neighbor_dist, max_neighbors)
    if h <= 0.0:
        h = 1.0
    order, sx, sy, scx, scy, cell_start, params, iparams, table = build_grid_into(
        positions, h, iwork, fwork
    )
    g = grid_work_size(n)
    visit = iwork[g:g + n]
    skm = iwork[g + n:g + 2 * n]
    sv = fwork
    for s in range(n):
        visit[s] = s
        i = order[s]
        skm[s] = max_neighbors[i]
        sv[_VX, s] = velocities[i, 0]
        sv[_VY, s] = velocities[i, 1]
        sv[_RAD, s] = radius[i]
        sv[_PVX, s] = pref_velocities[i, 0]
        sv[_PVY, s] = pref_velocities[i, 1]
        sv[_SPEED, s] = max_speed[i]
        sv[_ND, s] = neighbor_dist[i]
        sv[_TAU, s] = time_horizon[i]
        sv[_ACC, s] = max_accel[i]
        sv[_DELTA, s] = accel_interval[i]
    k_cap = 0
    for i in range(n):
        k_cap = max(k_cap, min(max_neighbors[i], n - 1))
    return (order, sx, sy, scx, scy, cell_start, params, iparams, table, visit, sv, skm,
            k_cap)


@njit(**KERNEL_FLAGS)
def avo_new_velocity(px, py, vx, vy, pvx, pvy, rad, speed, accel, delta, tau, time_step,
                     nbr_x, nbr_y, nbr_vx, nbr_vy, nbr_rad, nbr_accel, n_nbrs,
                     lines, proj_lines, tab, smp, inter):
    """AVO2's ``computeNewVelocity`` for one agent, given its neighbours (nearest first).

    ``nbr_*`` are ``(>= n_nbrs,)`` arrays of the neighbours' positions, velocities, radii and
    maximum accelerations; ``lines``, ``proj_lines`` (``(>= n_nbrs + 2, 4)``), ``tab``,
    ``smp`` and ``inter`` (see :func:`~orcaform.avo.lines.avo_agent_line`) are scratch.
    Returns the new velocity.  This is the per-agent kernel that a compiled hybrid step can
    call directly.
    """
    speed_lines(vx, vy, speed, lines)
    n_lines = 2
    tab[AVO_SAMPLES, 0] = 0.0  # this agent's sample table is empty
    for k in range(n_nbrs):
        ok, lpx, lpy, ldx, ldy = avo_agent_line(
            px, py, vx, vy, rad, accel, delta, tau,
            nbr_x[k], nbr_y[k], nbr_vx[k], nbr_vy[k], nbr_rad[k], nbr_accel[k], time_step,
            tab, smp, inter,
        )
        if ok:
            lines[n_lines, 0] = lpx
            lines[n_lines, 1] = lpy
            lines[n_lines, 2] = ldx
            lines[n_lines, 3] = ldy
            n_lines += 1
    disc = accel * delta
    fail, rx, ry = linear_program2(lines, n_lines, disc, pvx - vx, pvy - vy, False)
    if fail == 0:
        # Only reachable when the speed slab misses the disc (|v| > max_speed + disc); the
        # speed lines are the fixed lines, as AVO2's linearProgram3(lines, 2, ...).
        rx, ry = linear_program3(lines, n_lines, 2, 2, disc, rx, ry, proj_lines)
    # An infeasible neighbour line (0 < fail < n_lines) keeps LP2's partial result: AVO2
    # runs no linearProgram3 there.
    return rx + vx, ry + vy


@njit(**KERNEL_FLAGS)
def _avo_chunk(c, time_step, order, sx, sy, scx, scy, cell_start, params, iparams, table,
               visit, sv, skm, k_cap, out):
    """All the work for the agents in sorted slots ``visit[c * _CHUNK:(c + 1) * _CHUNK]``;
    the chunk's scratch is allocated once."""
    n = order.shape[0]
    k_buf = max(k_cap, 1)
    v0 = c * _CHUNK
    v1 = min(n, v0 + _CHUNK)
    nbr_slot = np.empty((_CHUNK, k_buf), dtype=np.int64)
    nbr_dsq = np.empty((_CHUNK, k_buf))
    nbr_count = np.empty(_CHUNK, dtype=np.int64)
    nb = np.empty((6, k_buf))
    lines = np.empty((k_buf + 2, 4))
    proj_lines = np.empty((k_buf + 2, 4))
    tab = np.empty((AVO_SAMPLES + 1, 6))
    smp = np.empty((AVO_SAMPLES, 2))
    inter = np.empty((2 * AVO_SAMPLES, 2))
    res = np.empty((_CHUNK, 2))
    _query_slots(
        v0, v1, visit, sv[_ND], skm, k_cap, order, sx, sy, scx, scy, cell_start, params,
        iparams, table, nbr_slot, nbr_dsq, nbr_count,
    )
    for v in range(v0, v1):
        row = v - v0
        s = visit[v]
        n_nbrs = nbr_count[row]
        for k in range(n_nbrs):
            t = nbr_slot[row, k]
            nb[0, k] = sx[t]
            nb[1, k] = sy[t]
            nb[2, k] = sv[_VX, t]
            nb[3, k] = sv[_VY, t]
            nb[4, k] = sv[_RAD, t]
            nb[5, k] = sv[_ACC, t]
        res[row, 0], res[row, 1] = avo_new_velocity(
            sx[s], sy[s], sv[_VX, s], sv[_VY, s], sv[_PVX, s], sv[_PVY, s], sv[_RAD, s],
            sv[_SPEED, s], sv[_ACC, s], sv[_DELTA, s], sv[_TAU, s], time_step,
            nb[0], nb[1], nb[2], nb[3], nb[4], nb[5], n_nbrs, lines, proj_lines, tab, smp,
            inter,
        )
    for v in range(v0, v1):
        i = order[visit[v]]
        out[i, 0] = res[v - v0, 0]
        out[i, 1] = res[v - v0, 1]


@njit(**PARALLEL_FLAGS)
def _avo_driver(positions, velocities, pref_velocities, radius, max_speed, max_accel,
                accel_interval, neighbor_dist, max_neighbors, time_horizon, time_step,
                serial, out, iwork, fwork):
    """AVO step for all agents; writes the new velocities into ``out`` (n, 2).

    Per-agent arrays are ``(n,)`` float64 (``max_neighbors`` int64), already validated.
    ``serial`` runs the chunks in a plain loop (no parallel region is started); otherwise
    they are spread over the threads.  Every result goes to its own row, so the answer does
    not depend on the number of threads.
    """
    n = positions.shape[0]
    if n == 0:
        return
    (order, sx, sy, scx, scy, cell_start, params, iparams, table, visit, sv, skm,
     k_cap) = _setup(positions, velocities, pref_velocities, radius, max_speed, max_accel,
                     accel_interval, neighbor_dist, max_neighbors, time_horizon, iwork, fwork)
    n_chunks = (n + _CHUNK - 1) // _CHUNK
    if serial:
        for c in range(n_chunks):
            _avo_chunk(c, time_step, order, sx, sy, scx, scy, cell_start, params, iparams,
                       table, visit, sv, skm, k_cap, out)
    else:
        for c in prange(n_chunks):
            _avo_chunk(c, time_step, order, sx, sy, scx, scy, cell_start, params, iparams,
                       table, visit, sv, skm, k_cap, out)


# ---------------------------------------------------------------------------- validation
def _prepare_params(n, time_step, radius, max_speed, max_accel, accel_interval,
                    neighbor_dist, max_neighbors, time_horizon) -> tuple:
    dt = _scalar(time_step, "time_step")
    rad = _param_array(radius, "radius", n, positive=True)
    speed = _param_array(max_speed, "max_speed", n, positive=True, allow_zero=True)
    acc = _param_array(max_accel, "max_accel", n, positive=True)
    delta = _param_array(accel_interval, "accel_interval", n, positive=True)
    nd = _param_array(neighbor_dist, "neighbor_dist", n, positive=True, allow_zero=True)
    kmax = _count_array(max_neighbors, "max_neighbors", n)
    tau = _param_array(time_horizon, "time_horizon", n, positive=True)
    return rad, speed, acc, delta, nd, kmax, tau, dt


_WORK = threading.local()


def _workspace(n: int) -> tuple[np.ndarray, np.ndarray]:
    """This thread's scratch for the driver, reused while the number of agents stays the same
    (fresh arrays per call cost a page fault per 4 kB page, see :mod:`orcaform.orca.api`)."""
    work = getattr(_WORK, "arrays", None)
    if work is None or work[1].shape[1] != n:
        work = (np.empty(int(grid_work_size(n)) + 2 * n, dtype=np.int64),
                np.empty((_FROWS, n)))
        _WORK.arrays = work
    return work


def _run(pos, vel, pref, params) -> np.ndarray:
    rad, speed, acc, delta, nd, kmax, tau, dt = params
    out = np.empty_like(pos)
    iwork, fwork = _workspace(pos.shape[0])
    serial = pos.shape[0] < _PARALLEL_MIN_AGENTS or numba.get_num_threads() == 1
    if serial:
        _avo_driver(pos, vel, pref, rad, speed, acc, delta, nd, kmax, tau, dt, True, out,
                    iwork, fwork)
        return out
    # Chunks handed out dynamically (a preempted thread does not hold up the others).
    with numba.parallel_chunksize(1):
        _avo_driver(pos, vel, pref, rad, speed, acc, delta, nd, kmax, tau, dt, False, out,
                    iwork, fwork)
    return out


def compute_velocities(
    positions: ArrayLike,
    velocities: ArrayLike,
    pref_velocities: ArrayLike,
    *,
    time_step: float,
    radius: ArrayLike,
    max_speed: ArrayLike,
    max_accel: ArrayLike,
    accel_interval: ArrayLike,
    neighbor_dist: ArrayLike,
    max_neighbors: ArrayLike,
    time_horizon: ArrayLike,
) -> np.ndarray:
    """New velocities of all agents by AVO: one AVO2 ``doStep`` without the update.

    Every agent's new velocity is computed from the same snapshot of everybody's state,
    exactly as AVO2's ``computeNeighbors`` + ``computeNewVelocity`` (float64 instead of AVO2's
    float32).  The caller moves the agents (AVO2: ``v <- v_new``, ``p <- p + v_new *
    time_step``).  The velocity change ``|v_new - v|`` is at most ``max_accel *
    accel_interval`` (up to rounding); for AVO2's other guarantees and non-guarantees (speed,
    collisions in crowds) see ``docs/avo.md``.

    Parameters
    ----------
    positions : array-like (n, 2)
        Agent positions (m).
    velocities : array-like (n, 2)
        Current velocities (m/s).
    pref_velocities : array-like (n, 2)
        Preferred velocities (m/s).
    time_step : float
        Simulation step (s), > 0: the earliest time of the collision test.
    radius : float or array-like (n,)
        Agent radii (m), > 0.
    max_speed : float or array-like (n,)
        Speed limits (m/s), >= 0; AVO2 enforces them only along the current direction.
    max_accel : float or array-like (n,)
        Maximum accelerations (m/s²), > 0.
    accel_interval : float or array-like (n,)
        Acceleration intervals (s), > 0: the time constant with which AVO's motion model lets
        the velocity relax towards the new velocity; ``max_accel * accel_interval`` bounds
        the change per step.
    neighbor_dist : float or array-like (n,)
        Only agents strictly closer than this (m, >= 0) are considered.
    max_neighbors : int or array-like (n,)
        At most this many nearest agents are considered (>= 0).
    time_horizon : float or array-like (n,)
        Look-ahead against other agents (s), > 0.

    Returns
    -------
    ndarray (n, 2) float64
        The new velocities (m/s).

    Raises
    ------
    orcaform.errors.InputError
        On a wrong shape, a non-finite state or a parameter out of range (the message names
        it).

    Examples
    --------
    Two agents at rest, each preferring to walk through the other, start to side-step:

    >>> import numpy as np
    >>> p = np.array([[-2.0, 0.0], [2.0, 0.0]])
    >>> pref = np.array([[1.0, 0.0], [-1.0, 0.0]])
    >>> v = compute_velocities(p, pref, pref, time_step=0.25, radius=0.5, max_speed=1.0,
    ...                        max_accel=2.0, accel_interval=0.25, neighbor_dist=10.0,
    ...                        max_neighbors=10, time_horizon=5.0)
    >>> bool(np.allclose(v[0], -v[1]) and abs(v[0, 1]) > 1e-3)
    True
    """
    pos = _state_array(positions, "positions", None)
    n = pos.shape[0]
    vel = _state_array(velocities, "velocities", n)
    pref = _state_array(pref_velocities, "pref_velocities", n)
    params = _prepare_params(n, time_step, radius, max_speed, max_accel, accel_interval,
                             neighbor_dist, max_neighbors, time_horizon)
    return _run(pos, vel, pref, params)


class AvoSolver:
    """:func:`compute_velocities` with the parameters validated once, for repeated calls
    (as :class:`orcaform.orca.VelocitySolver`).

    Parameters
    ----------
    n : int
        Number of agents.
    time_step, radius, max_speed, max_accel, accel_interval, neighbor_dist, max_neighbors,
    time_horizon
        As for :func:`compute_velocities`.
    """

    def __init__(self, n: int, *, time_step: float, radius: ArrayLike, max_speed: ArrayLike,
                 max_accel: ArrayLike, accel_interval: ArrayLike, neighbor_dist: ArrayLike,
                 max_neighbors: ArrayLike, time_horizon: ArrayLike):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise InputError(f"n must be a non-negative integer, got {n!r}")
        self.n = int(n)
        self._params = _prepare_params(self.n, time_step, radius, max_speed, max_accel,
                                       accel_interval, neighbor_dist, max_neighbors,
                                       time_horizon)

    def __call__(self, positions: ArrayLike, velocities: ArrayLike,
                 pref_velocities: ArrayLike) -> np.ndarray:
        """New velocities ``(n, 2)`` for this state (see :func:`compute_velocities`)."""
        pos = _state_array(positions, "positions", self.n)
        vel = _state_array(velocities, "velocities", self.n)
        pref = _state_array(pref_velocities, "pref_velocities", self.n)
        return _run(pos, vel, pref, self._params)
