"""``compute_velocities``: one ORCA step for a whole crowd (RVO2 semantics, float64).

Three tiers, as everywhere in orcaform:

* serial kernels (:mod:`.neighbors`, :mod:`.lines`, :mod:`.obstacle_lines`, :mod:`.lp`) that
  write into preallocated buffers;
* :func:`_orca_driver`, an ``@njit(parallel=True)`` loop over chunks of agents in grid order;
  each chunk allocates its scratch (neighbour lists, ORCA lines, projected lines, obstacle
  scratch) once and reuses it for all its agents;
* :func:`compute_velocities`, which validates, coerces (float64, C-contiguous, scalars
  broadcast to ``(n,)``) and calls the driver.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import numba
import numpy as np
from numba import njit, prange
from numpy.typing import ArrayLike

from ..config import INLINE_FLAGS, KERNEL_FLAGS, PARALLEL_FLAGS
from ..errors import InputError
from .lines import agent_orca_line
from .lp import linear_program2, linear_program3
from .neighbors import _query_slots, build_grid_into, choose_cell_size, grid_work_size
from .obstacle_lines import obstacle_orca_lines
from .obstacles import Obstacles

__all__ = [
    "STAGE_FULL", "STAGE_LINES", "STAGE_NEIGHBORS", "VelocitySolver", "compute_velocities",
    "orca_step",
]

#: Stages of :func:`_orca_driver` (for profiling: stop after the neighbour search, after the
#: ORCA lines, or run everything).
STAGE_NEIGHBORS = 1
STAGE_LINES = 2
STAGE_FULL = 3

# Agents per parallel work item: scratch is allocated once per chunk.
_CHUNK = 64
# Up to this many agents the serial driver scans every pair instead of building a grid
# (_orca_tiny_into; the grid is a single cell up to neighbors._SMALL_CROWD = 32 anyway).
_TINY_CROWD = 32
# Below this many agents the serial driver is used (starting threads costs more than it saves).
_PARALLEL_MIN_AGENTS = 512
# Rows of the float workspace (11, n): 0, 1 are the sorted positions (the grid's sx, sy), the
# others the agent state and parameters in grid order (see _setup).
_VX, _VY, _RAD, _PVX, _PVY, _SPEED, _ND, _TAU, _TAU_OBST = range(2, 11)


@njit(**INLINE_FLAGS)
def _setup(positions, velocities, pref_velocities, radius, max_speed, neighbor_dist,
           max_neighbors, time_horizon, time_horizon_obst, iwork, fwork):
    """Grid, agent state and parameters in grid order, and the neighbour-list width (serial,
    O(n)).

    Everything the per-agent work reads is copied into grid order once, so that the agents,
    processed in that order, read it sequentially (reading it by agent id costs a cache miss
    per agent when the ids are not spatially ordered).  Every array is a view into the
    workspace ``iwork`` (>= ``grid_work_size(n) + 2n`` int64) and ``fwork`` (11, n) float64,
    see :func:`_workspace`.
    """
    n = positions.shape[0]
    h = choose_cell_size(positions, neighbor_dist, max_neighbors)
    if h <= 0.0:
        h = 1.0
    order, sx, sy, scx, scy, cell_start, params, iparams, table = build_grid_into(
        positions, h, iwork, fwork
    )
    # The grid stores the agents in a spatially coherent order: process them in that order.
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
        sv[_TAU_OBST, s] = time_horizon_obst[i]
    k_cap = 0
    for i in range(n):
        k_cap = max(k_cap, min(max_neighbors[i], n - 1))
    return (order, sx, sy, scx, scy, cell_start, params, iparams, table, visit, sv, skm,
            k_cap)


@njit(**KERNEL_FLAGS)
def _chunk_scratch(k_cap, m):
    """Scratch of one chunk for neighbour lists of width ``k_cap`` and ``m`` obstacle edges."""
    k_buf = max(k_cap, 1)
    return (
        np.empty((_CHUNK, k_buf), dtype=np.int64),  # neighbour slots
        np.empty((_CHUNK, k_buf)),  # their squared distances
        np.empty(_CHUNK, dtype=np.int64),  # neighbour counts
        np.empty((m + k_buf, 4)),  # ORCA lines
        np.empty((m + k_buf, 4)),  # LP3's projected lines
        np.empty(max(m, 1)),  # obstacle neighbour distances
        np.empty(max(m, 1), dtype=np.int64),  # obstacle neighbour ids
        np.empty(m + 1, dtype=np.int64),  # obstacle tree stack
        np.empty((_CHUNK, 2)),  # results of the chunk
    )


@njit(**INLINE_FLAGS)
def _orca_chunk(
    c, inv_time_step, order, sx, sy, scx, scy, cell_start, params, iparams, table, visit, sv,
    skm, k_cap,
    ob_point, ob_direction, ob_next, ob_prev, ob_convex, ob_tree_vertex, ob_tree_left,
    ob_tree_right, stage, out, scratch,
):
    """All the work for the agents in sorted slots ``visit[c * _CHUNK:(c + 1) * _CHUNK]``.

    ``scratch`` is :func:`_chunk_scratch` (neighbour lists, ORCA lines, projected lines,
    obstacle scratch, results), reused for all the agents of the chunk.  Each agent's new
    velocity goes into its own row of ``out``: first into a chunk buffer, then all at once
    (writing by agent id in between the work would miss the cache on every agent when the
    ids are not spatially ordered).
    """
    n = order.shape[0]
    m = ob_point.shape[0]
    v0 = c * _CHUNK
    v1 = min(n, v0 + _CHUNK)
    nbr_slot, nbr_dsq, nbr_count, lines, proj_lines, ob_dist, ob_id, ob_stack, res = scratch
    _query_slots(
        v0, v1, visit, sv[_ND], skm, k_cap, order, sx, sy, scx, scy, cell_start, params, iparams,
        table, nbr_slot, nbr_dsq, nbr_count,
    )
    for v in range(v0, v1):
        row = v - v0
        s = visit[v]
        n_nbrs = nbr_count[row]
        if stage == 1:
            res[row, 0] = n_nbrs
            res[row, 1] = 0.0
            continue

        px = sx[s]
        py = sy[s]
        vx = sv[_VX, s]
        vy = sv[_VY, s]
        rad = sv[_RAD, s]
        speed = sv[_SPEED, s]
        n_obst = 0
        if m > 0:
            n_obst = obstacle_orca_lines(
                px, py, vx, vy, rad, sv[_TAU_OBST, s], speed,
                ob_point, ob_direction, ob_next, ob_prev, ob_convex,
                ob_tree_vertex, ob_tree_left, ob_tree_right,
                ob_dist, ob_id, ob_stack, lines,
            )
        n_lines = n_obst
        inv_tau = 1.0 / sv[_TAU, s]
        for k in range(n_nbrs):
            t = nbr_slot[row, k]
            ok, lpx, lpy, ldx, ldy = agent_orca_line(
                px, py, vx, vy, rad, sx[t], sy[t], sv[_VX, t], sv[_VY, t], sv[_RAD, t],
                inv_tau, inv_time_step,
            )
            if ok:
                lines[n_lines, 0] = lpx
                lines[n_lines, 1] = lpy
                lines[n_lines, 2] = ldx
                lines[n_lines, 3] = ldy
                n_lines += 1
        if stage == 2:
            res[row, 0] = n_lines
            res[row, 1] = 0.0
            continue

        fail, rx, ry = linear_program2(
            lines, n_lines, speed, sv[_PVX, s], sv[_PVY, s], False
        )
        if fail < n_lines:
            rx, ry = linear_program3(lines, n_lines, n_obst, fail, speed, rx, ry, proj_lines)
        res[row, 0] = rx
        res[row, 1] = ry
    for v in range(v0, v1):
        i = order[visit[v]]
        out[i, 0] = res[v - v0, 0]
        out[i, 1] = res[v - v0, 1]




@njit(**PARALLEL_FLAGS)
def _orca_driver(
    positions, velocities, pref_velocities, radius, max_speed, neighbor_dist, max_neighbors,
    time_horizon, time_horizon_obst, time_step,
    ob_point, ob_direction, ob_next, ob_prev, ob_convex, ob_tree_vertex, ob_tree_left,
    ob_tree_right, stage, out, iwork, fwork,
):
    """Parallel ORCA step; writes the new velocities into ``out`` (n, 2).

    All per-agent arrays are ``(n,)`` float64 (``max_neighbors`` int64), already validated.
    Agents are processed in grid order, in chunks (neighbours of consecutive agents overlap,
    so their data is in cache); each result goes to its own row, so the answer does not
    depend on the number of threads.
    """
    n = positions.shape[0]
    if n == 0:
        return
    (order, sx, sy, scx, scy, cell_start, params, iparams, table, visit, sv, skm,
     k_cap) = _setup(positions, velocities, pref_velocities, radius, max_speed, neighbor_dist,
                     max_neighbors, time_horizon, time_horizon_obst, iwork, fwork)
    inv_time_step = 1.0 / time_step
    m = ob_point.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        _orca_chunk(
            c, inv_time_step, order, sx, sy, scx, scy, cell_start, params, iparams, table,
            visit, sv, skm, k_cap,
            ob_point, ob_direction, ob_next, ob_prev, ob_convex, ob_tree_vertex, ob_tree_left,
            ob_tree_right, stage, out, _chunk_scratch(k_cap, m),
        )


@njit(**KERNEL_FLAGS)
def _orca_driver_serial(
    positions, velocities, pref_velocities, radius, max_speed, neighbor_dist, max_neighbors,
    time_horizon, time_horizon_obst, time_step,
    ob_point, ob_direction, ob_next, ob_prev, ob_convex, ob_tree_vertex, ob_tree_left,
    ob_tree_right, stage, out, iwork, fwork,
):
    """:func:`_orca_driver` without threads, for small crowds and one-thread runs (no
    parallel-region start-up, which dominates below a few hundred agents)."""
    _orca_serial_into(
        positions, velocities, pref_velocities, radius, max_speed, neighbor_dist,
        max_neighbors, time_horizon, time_horizon_obst, time_step,
        ob_point, ob_direction, ob_next, ob_prev, ob_convex, ob_tree_vertex, ob_tree_left,
        ob_tree_right, stage, out, iwork, fwork, None,
    )


@njit(**INLINE_FLAGS)
def _orca_serial_into(
    positions, velocities, pref_velocities, radius, max_speed, neighbor_dist, max_neighbors,
    time_horizon, time_horizon_obst, time_step,
    ob_point, ob_direction, ob_next, ob_prev, ob_convex, ob_tree_vertex, ob_tree_left,
    ob_tree_right, stage, out, iwork, fwork, scratch,
):
    """The serial driver's body; ``scratch`` is one :func:`_chunk_scratch` wide enough for
    this call (reused for every chunk), or None to allocate it here."""
    n = positions.shape[0]
    if n == 0:
        return
    if n <= _TINY_CROWD:
        if scratch is None:
            k_cap = 0
            for i in range(n):
                k_cap = max(k_cap, min(max_neighbors[i], n - 1))
            own = _chunk_scratch(k_cap, ob_point.shape[0])
        else:
            own = scratch
        _orca_tiny_into(
            positions, velocities, pref_velocities, radius, max_speed, neighbor_dist,
            max_neighbors, time_horizon, time_horizon_obst, time_step,
            ob_point, ob_direction, ob_next, ob_prev, ob_convex, ob_tree_vertex, ob_tree_left,
            ob_tree_right, stage, out, own,
        )
        return
    (order, sx, sy, scx, scy, cell_start, params, iparams, table, visit, sv, skm,
     k_cap) = _setup(positions, velocities, pref_velocities, radius, max_speed, neighbor_dist,
                     max_neighbors, time_horizon, time_horizon_obst, iwork, fwork)
    inv_time_step = 1.0 / time_step
    if scratch is None:
        own = _chunk_scratch(k_cap, ob_point.shape[0])
    else:
        own = scratch
    for c in range((n + _CHUNK - 1) // _CHUNK):
        _orca_chunk(
            c, inv_time_step, order, sx, sy, scx, scy, cell_start, params, iparams, table,
            visit, sv, skm, k_cap,
            ob_point, ob_direction, ob_next, ob_prev, ob_convex, ob_tree_vertex, ob_tree_left,
            ob_tree_right, stage, out, own,
        )


@njit(**INLINE_FLAGS)
def _orca_tiny_into(
    positions, velocities, pref_velocities, radius, max_speed, neighbor_dist, max_neighbors,
    time_horizon, time_horizon_obst, time_step,
    ob_point, ob_direction, ob_next, ob_prev, ob_convex, ob_tree_vertex, ob_tree_left,
    ob_tree_right, stage, out, scratch,
):
    """The serial step for a handful of agents (``n <= _TINY_CROWD``): no grid.

    For so few agents the grid is one cell holding everybody (``choose_cell_size``), so its
    query already scans every pair; what costs is the set-up around it (the grid build, the
    copies into grid order, array views and their reference counts: for paper-1's 4 agents
    1.3 us of a 1.4 us step).  Here each agent scans the others by id and keeps the same list
    as :func:`orcaform.orca.neighbors._query_slots` -- the ``max_neighbors`` nearest with a
    squared distance strictly below ``neighbor_dist**2``, sorted by (squared distance, id),
    the search radius shrinking to the farthest entry once the list is full -- and then does
    :func:`_orca_chunk`'s per-agent work (obstacle lines, agent lines in list order, LP2,
    LP3) on the state read where it is.  The same operations on the same numbers, so the
    results are those of the grid path bit for bit (``tests/test_orca_tiny.py`` checks it on
    random crowds, ties and obstacles included).  The selection and the per-agent work are
    written out here rather than shared through helpers: an inlined helper that takes arrays
    pays reference counts on every call, which made the grid path 35 % slower at 100 000
    agents when it called them per candidate and per agent.  About 0.4 us per paper-1 step.
    """
    n = positions.shape[0]
    m = ob_point.shape[0]
    nbr_slot, nbr_dsq, nbr_count, lines, proj_lines, ob_dist, ob_id, ob_stack, res = scratch
    inv_time_step = 1.0 / time_step
    for s in range(n):
        range_sq = neighbor_dist[s] * neighbor_dist[s]
        max_nbrs = min(max_neighbors[s], n - 1)
        px = positions[s, 0]
        py = positions[s, 1]
        count = 0
        if max_nbrs > 0 and range_sq > 0.0:
            cur_sq = range_sq
            for t in range(n):
                if t == s:
                    continue
                dx = px - positions[t, 0]
                dy = py - positions[t, 1]
                d = dx * dx + dy * dy
                if d > cur_sq:
                    continue
                if count < max_nbrs:
                    if not d < range_sq:
                        continue
                    pos = count
                    count += 1
                else:
                    last_d = nbr_dsq[0, max_nbrs - 1]
                    if not (d < last_d or (d == last_d and t < nbr_slot[0, max_nbrs - 1])):
                        continue
                    pos = max_nbrs - 1
                # insertion sort by (squared distance, id)
                while pos > 0:
                    pd = nbr_dsq[0, pos - 1]
                    if d < pd or (d == pd and t < nbr_slot[0, pos - 1]):
                        nbr_dsq[0, pos] = pd
                        nbr_slot[0, pos] = nbr_slot[0, pos - 1]
                        pos -= 1
                    else:
                        break
                nbr_dsq[0, pos] = d
                nbr_slot[0, pos] = t
                if count == max_nbrs:
                    cur_sq = nbr_dsq[0, max_nbrs - 1]
        if stage == 1:
            out[s, 0] = count
            out[s, 1] = 0.0
            continue
        vx = velocities[s, 0]
        vy = velocities[s, 1]
        rad = radius[s]
        speed = max_speed[s]
        n_obst = 0
        if m > 0:
            n_obst = obstacle_orca_lines(
                px, py, vx, vy, rad, time_horizon_obst[s], speed,
                ob_point, ob_direction, ob_next, ob_prev, ob_convex,
                ob_tree_vertex, ob_tree_left, ob_tree_right,
                ob_dist, ob_id, ob_stack, lines,
            )
        n_lines = n_obst
        inv_tau = 1.0 / time_horizon[s]
        for k in range(count):
            t = nbr_slot[0, k]
            ok, lpx, lpy, ldx, ldy = agent_orca_line(
                px, py, vx, vy, rad, positions[t, 0], positions[t, 1], velocities[t, 0],
                velocities[t, 1], radius[t], inv_tau, inv_time_step,
            )
            if ok:
                lines[n_lines, 0] = lpx
                lines[n_lines, 1] = lpy
                lines[n_lines, 2] = ldx
                lines[n_lines, 3] = ldy
                n_lines += 1
        if stage == 2:
            out[s, 0] = n_lines
            out[s, 1] = 0.0
            continue
        fail, rx, ry = linear_program2(
            lines, n_lines, speed, pref_velocities[s, 0], pref_velocities[s, 1], False
        )
        if fail < n_lines:
            rx, ry = linear_program3(lines, n_lines, n_obst, fail, speed, rx, ry, proj_lines)
        out[s, 0] = rx
        out[s, 1] = ry


@njit(**KERNEL_FLAGS)
def orca_step(positions, velocities, pref_velocities, solver_args, out):
    """One ORCA step on one thread, for compiled loops: ``out <- new velocities`` (n, 2).

    ``solver_args`` is :meth:`VelocitySolver.kernel_args` (validated parameters, obstacles and
    a workspace); the result is bit for bit that of calling the solver.  The state arrays
    must be finite, C-contiguous float64 ``(n, 2)`` (the caller's loop guarantees it).
    """
    (radius, max_speed, neighbor_dist, max_neighbors, time_horizon, time_horizon_obst,
     time_step, ob_point, ob_direction, ob_next, ob_prev, ob_convex, ob_tree_vertex,
     ob_tree_left, ob_tree_right, iwork, fwork, scratch) = solver_args
    _orca_serial_into(
        positions, velocities, pref_velocities, radius, max_speed, neighbor_dist,
        max_neighbors, time_horizon, time_horizon_obst, time_step,
        ob_point, ob_direction, ob_next, ob_prev, ob_convex, ob_tree_vertex, ob_tree_left,
        ob_tree_right, STAGE_FULL, out, iwork, fwork, scratch,
    )


# ---------------------------------------------------------------------------- validation
def _state_array(value: Any, name: str, n: int | None, dim: int = 2) -> np.ndarray:
    """A finite C-contiguous float64 ``(n, dim)`` copy of ``value`` (or an ``InputError``)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"{name} must be a real array of shape (n, {dim}), got {value!r} ({exc})"
        ) from None
    if arr.ndim != 2 or arr.shape[1] != dim or (n is not None and arr.shape[0] != n):
        want = f"(n, {dim})" if n is None else f"({n}, {dim})"
        raise InputError(f"{name} must have shape {want}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        row = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise InputError(f"{name} must be finite, row {row} is {arr[row].tolist()}")
    return np.ascontiguousarray(arr)


def _param_array(
    value: Any, name: str, n: int, *, positive: bool, allow_zero: bool = False
) -> np.ndarray:
    """Scalar or (n,) -> (n,) float64, finite, > 0 (or >= 0 when ``allow_zero``)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a real scalar or an array of shape ({n},), got "
                         f"{value!r} ({exc})") from None
    scalar = arr.ndim == 0
    if scalar:
        arr = np.full(min(n, 1), float(arr))
    elif arr.shape != (n,):
        raise InputError(f"{name} must be a scalar or have shape ({n},), got shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if positive:
        bad |= (arr < 0.0) if allow_zero else (arr <= 0.0)
    if np.any(bad):
        j = int(np.flatnonzero(bad)[0])
        what = ">= 0" if allow_zero else "> 0"
        where = "" if np.ndim(value) == 0 else f" (agent {j})"
        raise InputError(f"{name} must be finite and {what}, got {arr[j].item()!r}{where}")
    if scalar:
        return _broadcast(arr, n)
    return np.ascontiguousarray(arr)


def _count_array(value: Any, name: str, n: int) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype == np.bool_ or not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise InputError(f"{name} must be a non-negative integer or an array of them, got "
                         f"{value!r}")
    scalar = arr.ndim == 0
    if scalar:
        arr = np.full(min(n, 1), arr)
    elif arr.shape != (n,):
        raise InputError(f"{name} must be a scalar or have shape ({n},), got shape {arr.shape}")
    if np.issubdtype(arr.dtype, np.floating):
        bad = ~np.isfinite(arr) | (arr != np.round(arr))
        if np.any(bad):
            j = int(np.flatnonzero(bad)[0])
            raise InputError(f"{name} must hold integers, got {arr[j].item()!r}")
    bad = arr < 0
    if np.any(bad):
        j = int(np.flatnonzero(bad)[0])
        raise InputError(f"{name} must be >= 0, got {arr[j].item()!r}")
    arr = np.ascontiguousarray(np.minimum(arr, np.iinfo(np.int64).max // 4).astype(np.int64))
    return _broadcast(arr, n) if scalar else arr


# Parameters given as scalars, broadcast to (n,): kept for reuse, since a fresh 8n-byte array
# per parameter and call costs page faults (about 1 ms per call at n = 100 000).  The
# arrays only ever go to the kernels, which do not write to them.  Arrays for other crowd
# sizes are kept up to _BROADCAST_MAX_BYTES; those of the current size always (a call's six
# parameters at n = 2 000 000 are 96 MB: a fixed cap below that re-allocated them on every
# call).
_BROADCAST: dict = {}
_BROADCAST_MAX_BYTES = 64 * 2**20
_BROADCAST_SAME_SIZE = 12


def _broadcast(value: np.ndarray, n: int) -> np.ndarray:
    """``value`` (shape (1,) or (0,)) broadcast to a C-contiguous (n,) array (cached)."""
    if value.shape[0] == 0:
        return np.empty(n, dtype=value.dtype)
    key = (value.dtype.str, value.tobytes(), n)
    arr = _BROADCAST.get(key)
    if arr is None:
        same = [k for k in _BROADCAST if k[2] == n]
        other = sum(a.nbytes for k, a in _BROADCAST.items() if k[2] != n)
        if other + 8 * n > _BROADCAST_MAX_BYTES:
            for k in [k for k in _BROADCAST if k[2] != n]:
                del _BROADCAST[k]
        if len(same) >= _BROADCAST_SAME_SIZE:
            # (More distinct values at this size than one call has parameters: a value that
            # changes from call to call.  Start afresh rather than grow without bound.)
            for k in same:
                del _BROADCAST[k]
        arr = np.full(n, value[0], dtype=value.dtype)
        _BROADCAST[key] = arr
    return arr


def _scalar(value: Any, name: str) -> float:
    if np.ndim(value) != 0:
        raise InputError(f"{name} must be a scalar > 0, got shape {np.shape(value)}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a real number > 0, got {value!r}") from None
    if not (math.isfinite(x) and x > 0.0):
        raise InputError(f"{name} must be finite and > 0, got {x!r}")
    return x


def _prepare(
    positions, velocities, pref_velocities, time_step, radius, max_speed, neighbor_dist,
    max_neighbors, time_horizon, time_horizon_obst, obstacles,
) -> tuple:
    pos = _state_array(positions, "positions", None)
    n = pos.shape[0]
    vel = _state_array(velocities, "velocities", n)
    pref = _state_array(pref_velocities, "pref_velocities", n)
    dt = _scalar(time_step, "time_step")
    rad = _param_array(radius, "radius", n, positive=True)
    speed = _param_array(max_speed, "max_speed", n, positive=True, allow_zero=True)
    nd = _param_array(neighbor_dist, "neighbor_dist", n, positive=True, allow_zero=True)
    kmax = _count_array(max_neighbors, "max_neighbors", n)
    tau = _param_array(time_horizon, "time_horizon", n, positive=True)
    tau_obst = _param_array(time_horizon_obst, "time_horizon_obst", n, positive=True)
    if obstacles is None:
        obstacles = _EMPTY
    elif not isinstance(obstacles, Obstacles):
        raise InputError(
            f"obstacles must be an orcaform.orca.Obstacles or None, got {type(obstacles).__name__}"
        )
    return (pos, vel, pref, rad, speed, nd, kmax, tau, tau_obst, dt, obstacles)


_EMPTY = Obstacles.empty()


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
    time_horizon_obst: ArrayLike,
    obstacles: Obstacles | None = None,
) -> np.ndarray:
    """New collision-free velocities of all agents: one RVO2 ``doStep`` without the update.

    Every agent's new velocity is computed from the same snapshot of everybody's state,
    exactly as RVO2's ``computeNeighbors`` + ``computeNewVelocity`` (float64 instead of RVO2's
    float32).  The caller then moves the agents (``p += v_new * time_step``).

    Parameters
    ----------
    positions : array-like (n, 2)
        Agent positions (length units, e.g. m).
    velocities : array-like (n, 2)
        Current velocities (length per time unit, e.g. m/s).
    pref_velocities : array-like (n, 2)
        Preferred velocities (m/s).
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
    time_horizon_obst : float or array-like (n,)
        Look-ahead against obstacles (s), > 0.
    obstacles : Obstacles, optional
        Static obstacles; None for none.

    Returns
    -------
    ndarray (n, 2) float64
        The new velocities (m/s).  Always finite; ``|v| <= max_speed`` up to rounding.

    Raises
    ------
    orcaform.errors.InputError
        On a wrong shape, a non-finite state, a non-positive radius, time step or horizon, a
        negative speed or neighbour distance, or a non-integer or negative ``max_neighbors``.

    Examples
    --------
    Two agents walking into each other side-step:

    >>> import numpy as np
    >>> p = np.array([[-2.0, 0.0], [2.0, 0.0]])
    >>> pref = np.array([[1.0, 0.0], [-1.0, 0.0]])
    >>> v = compute_velocities(p, pref, pref, time_step=0.25, radius=0.5, max_speed=1.0,
    ...                        neighbor_dist=10.0, max_neighbors=10, time_horizon=5.0,
    ...                        time_horizon_obst=5.0)
    >>> bool(abs(v[0, 1]) > 0.05 and np.allclose(v[0], -v[1]))
    True
    """
    args = _prepare(
        positions, velocities, pref_velocities, time_step, radius, max_speed, neighbor_dist,
        max_neighbors, time_horizon, time_horizon_obst, obstacles,
    )
    return _run(args, STAGE_FULL)


_WORK = threading.local()


def _workspace(n: int) -> tuple[np.ndarray, np.ndarray]:
    """This thread's scratch arrays for the drivers, reused from call to call.

    Allocating the grid afresh on every call costs a page fault per 4 kB page (some 2 ms per
    100 000 agents, as much as building the grid); one workspace per calling thread avoids
    that (kernels release the GIL, so threads must not share it).  Kept while the number of
    agents stays the same.
    """
    work = getattr(_WORK, "arrays", None)
    if work is None or work[1].shape[1] != n:
        work = (np.empty(int(grid_work_size(n)) + 2 * n, dtype=np.int64), np.empty((11, n)))
        _WORK.arrays = work
    return work


def _run(args: tuple, stage: int) -> np.ndarray:
    pos, vel, pref, rad, speed, nd, kmax, tau, tau_obst, dt, obstacles = args
    out = np.empty_like(pos)
    iwork, fwork = _workspace(pos.shape[0])
    if pos.shape[0] < _PARALLEL_MIN_AGENTS or numba.get_num_threads() == 1:
        _orca_driver_serial(
            pos, vel, pref, rad, speed, nd, kmax, tau, tau_obst, dt, *obstacles.kernel_args(),
            stage, out, iwork, fwork,
        )
        return out
    # Hand out the chunks dynamically: a thread that the OS preempts (a busy machine) then
    # does not hold up the others; the answer does not depend on the schedule.
    with numba.parallel_chunksize(1):
        _orca_driver(
            pos, vel, pref, rad, speed, nd, kmax, tau, tau_obst, dt, *obstacles.kernel_args(),
            stage, out, iwork, fwork,
        )
    return out


class VelocitySolver:
    """``compute_velocities`` with the parameters validated once, for repeated calls.

    For small crowds stepped many times (a formation of a few agents), validating the six
    per-agent parameters costs more than the ORCA step itself; a solver checks them once and
    then only checks the state arrays on each call.  Same results as
    :func:`compute_velocities` with the same arguments.

    Parameters
    ----------
    n : int
        Number of agents.
    time_step, radius, max_speed, neighbor_dist, max_neighbors, time_horizon,
    time_horizon_obst, obstacles
        As for :func:`compute_velocities`.

    Examples
    --------
    >>> solver = VelocitySolver(2, time_step=0.25, radius=0.5, max_speed=1.0,
    ...                         neighbor_dist=10.0, max_neighbors=10, time_horizon=5.0,
    ...                         time_horizon_obst=5.0)
    >>> p = np.array([[-2.0, 0.0], [2.0, 0.0]])
    >>> pref = np.array([[1.0, 0.0], [-1.0, 0.0]])
    >>> bool(np.array_equal(solver(p, pref, pref), compute_velocities(
    ...     p, pref, pref, time_step=0.25, radius=0.5, max_speed=1.0, neighbor_dist=10.0,
    ...     max_neighbors=10, time_horizon=5.0, time_horizon_obst=5.0)))
    True
    """

    def __init__(
        self,
        n: int,
        *,
        time_step: float,
        radius: ArrayLike,
        max_speed: ArrayLike,
        neighbor_dist: ArrayLike,
        max_neighbors: ArrayLike,
        time_horizon: ArrayLike,
        time_horizon_obst: ArrayLike,
        obstacles: Obstacles | None = None,
    ):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise InputError(f"n must be a non-negative integer, got {n!r}")
        self.n = int(n)
        zeros = np.zeros((self.n, 2))
        args = _prepare(zeros, zeros, zeros, time_step, radius, max_speed, neighbor_dist,
                        max_neighbors, time_horizon, time_horizon_obst, obstacles)
        self._params = args[3:]

    def __call__(
        self, positions: ArrayLike, velocities: ArrayLike, pref_velocities: ArrayLike
    ) -> np.ndarray:
        """New velocities ``(n, 2)`` for this state (see :func:`compute_velocities`)."""
        pos = _state_array(positions, "positions", self.n)
        vel = _state_array(velocities, "velocities", self.n)
        pref = _state_array(pref_velocities, "pref_velocities", self.n)
        return _run((pos, vel, pref, *self._params), STAGE_FULL)

    def kernel_args(self) -> tuple:
        """The validated parameters, the obstacle arrays and a fresh workspace, as the tuple
        :func:`orca_step` takes (for compiled loops that call ORCA without Python)."""
        rad, speed, nd, kmax, tau, tau_obst, dt, obstacles = self._params
        n = self.n
        iwork = np.empty(int(grid_work_size(n)) + 2 * n, dtype=np.int64)
        fwork = np.empty((11, n))
        # As wide as the widest neighbour list of any call (_setup's k_cap).
        k_cap = int(min(kmax.max(), n - 1)) if n > 0 else 0
        scratch = _chunk_scratch(k_cap, obstacles.kernel_args()[0].shape[0])
        return (rad, speed, nd, kmax, tau, tau_obst, float(dt), *obstacles.kernel_args(),
                iwork, fwork, scratch)

