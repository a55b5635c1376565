"""Agent neighbour search in 3-D on a hashed uniform grid (numba kernels).

The 3-D twin of :mod:`orcaform.orca.neighbors` (same answer contract, same search): RVO2-3D
gives each agent its ``max_neighbors`` nearest other agents with squared distance strictly
below ``neighbor_dist**2``, nearest first, the search radius shrinking to the farthest entry
once the list is full.  We return exactly that set, ties in distance broken by agent id (the
library breaks them by its k-d tree's order; in the reference data this differs only in 17
float32 rows and no double row, see ``docs/orca3d.md``).

* Every call rebuilds the grid: cell coordinates ``floor((p - lower corner) / h)`` (each
  below 2**21), a 63-bit Morton key per cell, and a stable LSD radix sort of the agents by
  key.  Agents of one cell are contiguous and in id order; cells are in Morton order, so
  neighbouring cells sit close together in memory.  An open-addressing hash table maps an
  occupied cell's key to its index.
* A query visits the Chebyshev shells of cells around the agent's own cell (0, 1, 2, ...),
  skips every cell whose box is farther than the current search radius, and stops once a
  whole shell is farther.  Agents whose search ball would cover more cells than there are
  agents scan everybody instead.
* The cell size comes from the neighbour distances and the crowd density
  (:func:`choose_cell_size`); any positive cell size gives the same neighbours.

The median and the bucket sizing are shared with the 2-D grid.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..config import KERNEL_FLAGS
from ..orca.neighbors import _bucket_count, _median

__all__ = ["build_grid3", "choose_cell_size3", "query_neighbors3"]

_HASH_M = np.uint64(0xBF58476D1CE4E5B9)
_HASH_M2 = np.uint64(0x94D049BB133111EB)
# Cell coordinates stay below 2**21 so that three of them interleave into 63 bits.
_COORD_BITS = 21
_SAMPLE = 32768
# Relative slack in the cell-box bounds: a point's cell comes from a rounded division, so it
# may sit a few ulps outside its nominal box.  Never prune on that margin.
_SLACK = 1e-6
_RADIX_BITS = 11


@njit(**KERNEL_FLAGS)
def _spread(x):
    """The 21 low bits of ``x`` spread to every third bit (for Morton keys)."""
    x = np.uint64(x) & np.uint64(0x1FFFFF)
    x = (x | (x << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    x = (x | (x << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    x = (x | (x << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    x = (x | (x << np.uint64(2))) & np.uint64(0x1249249249249249)
    return x


@njit(**KERNEL_FLAGS)
def _morton(cx, cy, cz):
    return np.int64(_spread(cx) | (_spread(cy) << np.uint64(1)) | (_spread(cz) << np.uint64(2)))


@njit(**KERNEL_FLAGS)
def _hash(key, mask):
    k = np.uint64(key)
    k ^= k >> np.uint64(30)
    k *= _HASH_M
    k ^= k >> np.uint64(27)
    k *= _HASH_M2
    k ^= k >> np.uint64(31)
    return np.int64(k & np.uint64(mask))


@njit(**KERNEL_FLAGS)
def _bounding_box3(positions):
    lo = np.empty(3)
    hi = np.empty(3)
    for a in range(3):
        lo[a] = positions[0, a]
        hi[a] = positions[0, a]
    for i in range(positions.shape[0]):
        for a in range(3):
            x = positions[i, a]
            if x < lo[a]:
                lo[a] = x
            if x > hi[a]:
                hi[a] = x
    return lo, hi


@njit(**KERNEL_FLAGS)
def _occupancy3(positions, stride, lo, inv_h, counts):
    """Estimated mean, over agents, of how many agents share its cell (itself included), from
    every ``stride``-th agent (see :func:`orcaform.orca.neighbors._occupancy`)."""
    n = positions.shape[0]
    mask = counts.shape[0] - 1
    counts[:] = 0
    total = 0.0
    m = 0
    for i in range(0, n, stride):
        cx = np.int64(math.floor((positions[i, 0] - lo[0]) * inv_h))
        cy = np.int64(math.floor((positions[i, 1] - lo[1]) * inv_h))
        cz = np.int64(math.floor((positions[i, 2] - lo[2]) * inv_h))
        b = _hash(_morton(cx, cy, cz), mask)
        total += 2 * counts[b] + 1
        counts[b] += 1
        m += 1
    p = m / n
    return (total / m - 1.0 + p) / p


@njit(**KERNEL_FLAGS)
def choose_cell_size3(positions, neighbor_dist, max_neighbors):
    """Grid cell size (m) for :func:`build_grid3`, > 0.

    Starts from the median neighbour distance of the searching agents, shrinks it while about
    ``4/3 pi q`` agents (``q`` the mean cell occupancy) within one cell size are well above
    the mean ``max_neighbors`` (then the search radius shrinks and smaller cells mean fewer
    candidates), doubles it once when the lists will not fill, and keeps the cell
    coordinates of the bounding box below 2**21.
    """
    n = positions.shape[0]
    lo, hi = _bounding_box3(positions) if n > 0 else (np.zeros(3), np.zeros(3))
    extent = 0.0
    for a in range(3):
        extent = max(extent, hi[a] - lo[a])
    min_h = extent / (2.0**_COORD_BITS - 2.0)
    searching = 0
    k_sum = 0.0
    for i in range(n):
        if max_neighbors[i] > 0 and neighbor_dist[i] > 0.0:
            searching += 1
            k_sum += min(max_neighbors[i], n - 1)
    if searching == 0 or n < 2:
        return max(1.0, min_h * 2.0)
    stride = max(1, n // _SAMPLE)
    nd = np.empty(n // stride + 1)
    j = 0
    for i in range(0, n, stride):
        if max_neighbors[i] > 0 and neighbor_dist[i] > 0.0:
            nd[j] = neighbor_dist[i]
            j += 1
    h = _median(nd, j) if j > 0 else neighbor_dist.max()
    if h > extent and extent > 0.0:
        h = extent
    if not (math.isfinite(h) and h > 0.0):
        return max(1.0, min_h * 2.0)
    floor_h = max(h / 16.0, min_h)
    k_mean = k_sum / searching
    counts = np.empty(_bucket_count(n // stride + 1), dtype=np.int64)
    for it in range(4):
        if h <= floor_h:
            break
        expected = 4.0 / 3.0 * math.pi * _occupancy3(positions, stride, lo, 1.0 / h, counts)
        if it == 0 and expected < 1.5 * k_mean:
            # Sparse: the lists will not fill; fewer, larger cells are cheaper.
            h = min(2.0 * h, max(extent, h))
            break
        if expected <= 2.0 * k_mean + 2.0:
            break
        h = max(h * max(((k_mean + 1.0) / expected) ** (1.0 / 3.0), 0.25), floor_h)
    return max(h, min_h)


@njit(**KERNEL_FLAGS)
def build_grid3(positions, h):
    """Sort the agents into grid cells of size ``h``.

    Returns
    -------
    order : (n,) int64
        Agent id of each sorted slot.
    sp : (n, 3) float64
        Positions in slot order.
    scell : (n, 3) int64
        Cell coordinates in slot order.
    cell_start : (C + 1,) int64
        Slots of cell ``c`` are ``cell_start[c]:cell_start[c + 1]``.
    table : (2P,) int64
        Hash table: ``table[2b]`` a cell key (-1 empty), ``table[2b + 1]`` its cell index.
    lo : (3,) float64
        The grid's lower corner.
    ncell : (3,) int64
        Cells along each axis.
    """
    n = positions.shape[0]
    lo, hi = _bounding_box3(positions)
    inv_h = 1.0 / h
    ncell = np.empty(3, dtype=np.int64)
    for a in range(3):
        ncell[a] = np.int64(math.floor((hi[a] - lo[a]) * inv_h)) + 1
    cells = np.empty((n, 3), dtype=np.int64)
    key = np.empty(n, dtype=np.int64)
    key_max = 0
    for i in range(n):
        for a in range(3):
            c = np.int64(math.floor((positions[i, a] - lo[a]) * inv_h))
            # (Rounding can put the farthest agent one cell beyond the nominal count.)
            if c >= ncell[a]:
                c = ncell[a] - 1
            cells[i, a] = c
        key[i] = _morton(cells[i, 0], cells[i, 1], cells[i, 2])
        key_max = max(key_max, key[i])
    # Stable LSD radix sort by key: agents of one cell stay in id order.
    order = np.arange(n)
    tmp = np.empty(n, dtype=np.int64)
    n_buckets = 1 << _RADIX_BITS
    count = np.empty(n_buckets + 1, dtype=np.int64)
    shift = 0
    while (key_max >> shift) > 0:
        count[:] = 0
        for s in range(n):
            count[((key[order[s]] >> shift) & (n_buckets - 1)) + 1] += 1
        for b in range(n_buckets):
            count[b + 1] += count[b]
        for s in range(n):
            i = order[s]
            b = (key[i] >> shift) & (n_buckets - 1)
            tmp[count[b]] = i
            count[b] += 1
        order, tmp = tmp, order
        shift += _RADIX_BITS
    sp = np.empty((n, 3))
    scell = np.empty((n, 3), dtype=np.int64)
    cell_start = np.empty(n + 1, dtype=np.int64)
    n_cells = 0
    last = -1
    for s in range(n):
        i = order[s]
        for a in range(3):
            sp[s, a] = positions[i, a]
            scell[s, a] = cells[i, a]
        if key[i] != last:
            cell_start[n_cells] = s
            n_cells += 1
            last = key[i]
    cell_start[n_cells] = n
    cell_start = cell_start[:n_cells + 1]
    size = _bucket_count(n_cells)
    mask = size - 1
    table = np.full(2 * size, -1, dtype=np.int64)
    for c in range(n_cells):
        k = key[order[cell_start[c]]]
        b = _hash(k, mask)
        while table[2 * b] >= 0:
            b = (b + 1) & mask
        table[2 * b] = k
        table[2 * b + 1] = c
    return order, sp, scell, cell_start, table, lo, ncell


@njit(**KERNEL_FLAGS)
def _find_cell(gx, gy, gz, table):
    """Index of the occupied cell ``(gx, gy, gz)``, or -1."""
    mask = (table.shape[0] >> 1) - 1
    key = _morton(gx, gy, gz)
    b = _hash(key, mask)
    while True:
        k = table[2 * b]
        if k == key:
            return table[2 * b + 1]
        if k < 0:
            return -1
        b = (b + 1) & mask


@njit(**KERNEL_FLAGS)
def query_neighbors3(v0, v1, snd, skm, k_cap, order, sp, scell, cell_start, table, lo, ncell,
                     h, nbr_slot, nbr_dsq, counts):
    """Neighbours of the agents in sorted slots ``v0..v1-1``.

    Parameters
    ----------
    snd, skm : (n,) float64, int64
        Neighbour distance and ``max_neighbors`` per sorted slot.
    k_cap : int
        Width of the output rows (>= every ``min(skm, n - 1)``).
    order, sp, scell, cell_start, table, lo, ncell
        The grid from :func:`build_grid3`; ``h`` its cell size.
    nbr_slot, nbr_dsq : (>= v1 - v0, >= k_cap) int64, float64
        Output: row ``s - v0`` holds the sorted slots of the neighbours of slot ``s`` nearest
        first (ties by agent id) and their squared distances.
    counts : (>= v1 - v0,) int64
        Output: the number of neighbours.
    """
    n = sp.shape[0]
    nx = ncell[0]
    ny = ncell[1]
    nz = ncell[2]
    slack = _SLACK * h
    # The 27 cells around the last agent's own cell, looked up once for all the agents of
    # that cell (consecutive slots share a cell); -2 = not looked up yet.
    near = np.empty(27, dtype=np.int64)
    near_key = -1
    for s in range(v0, v1):
        row = s - v0
        range_sq = snd[s] * snd[s]
        max_nbrs = min(skm[s], k_cap)
        counts[row] = 0
        if max_nbrs <= 0 or not range_sq > 0.0:
            continue
        qx = sp[s, 0]
        qy = sp[s, 1]
        qz = sp[s, 2]
        cx = scell[s, 0]
        cy = scell[s, 1]
        cz = scell[s, 2]
        fx = qx - (lo[0] + cx * h)
        fy = qy - (lo[1] + cy * h)
        fz = qz - (lo[2] + cz * h)
        # Distance to the border of the own cell: shell r >= 1 is at least (r - 1) h + edge away.
        edge = min(min(min(fx, h - fx), min(fy, h - fy)), min(fz, h - fz))
        max_ring = max(max(max(cx, nx - 1 - cx), max(cy, ny - 1 - cy)),
                       max(cz, nz - 1 - cz))
        rings = min(math.sqrt(range_sq) / h + 2.0, float(max_ring))
        brute = (2.0 * rings + 1.0) ** 3 > 4.0 * n
        if brute:
            max_ring = 0
        own_key = _morton(cx, cy, cz)
        if own_key != near_key:
            for k in range(27):
                near[k] = -2
            near_key = own_key
        count = 0
        cur_sq = range_sq
        for r in range(max_ring + 1):
            if r > 0:
                bound = (r - 1) * h + edge - slack
                if bound > 0.0 and bound * bound > cur_sq:
                    break
            for ddz in range(-r, r + 1):
                gz = cz + ddz
                if gz < 0 or gz >= nz:
                    continue
                lz = lo[2] + gz * h
                gap = max(max(lz - qz, qz - (lz + h)) - slack, 0.0)
                gap_z_sq = gap * gap
                if gap_z_sq > cur_sq:
                    continue
                for ddy in range(-r, r + 1):
                    gy = cy + ddy
                    if gy < 0 or gy >= ny:
                        continue
                    ly = lo[1] + gy * h
                    gap = max(max(ly - qy, qy - (ly + h)) - slack, 0.0)
                    gap_yz_sq = gap_z_sq + gap * gap
                    if gap_yz_sq > cur_sq:
                        continue
                    # Within the shell only the two x ends, unless y or z is on its surface.
                    step = 1 if (ddz == -r or ddz == r or ddy == -r or ddy == r) else 2 * r
                    for ddx in range(-r, r + 1, step):
                        gx = cx + ddx
                        if gx < 0 or gx >= nx:
                            continue
                        lx = lo[0] + gx * h
                        gap = max(max(lx - qx, qx - (lx + h)) - slack, 0.0)
                        if gap * gap + gap_yz_sq > cur_sq:
                            continue
                        if brute:
                            t_lo = 0
                            t_hi = n
                        else:
                            if r <= 1:
                                k = 9 * (ddz + 1) + 3 * (ddy + 1) + ddx + 1
                                b = near[k]
                                if b == -2:
                                    b = _find_cell(gx, gy, gz, table)
                                    near[k] = b
                            else:
                                b = _find_cell(gx, gy, gz, table)
                            if b < 0:
                                continue
                            t_lo = cell_start[b]
                            t_hi = cell_start[b + 1]
                        for t in range(t_lo, t_hi):
                            if t == s:
                                continue
                            dx = qx - sp[t, 0]
                            dy = qy - sp[t, 1]
                            dz = qz - sp[t, 2]
                            d = dx * dx + dy * dy + dz * dz
                            if d > cur_sq:
                                continue
                            if count < max_nbrs:
                                if not d < range_sq:
                                    continue
                                pos = count
                                count += 1
                            else:
                                last_d = nbr_dsq[row, max_nbrs - 1]
                                if not (d < last_d or (
                                        d == last_d
                                        and order[t] < order[nbr_slot[row, max_nbrs - 1]])):
                                    continue
                                pos = max_nbrs - 1
                            # Insertion by (squared distance, agent id).
                            while pos > 0:
                                pd = nbr_dsq[row, pos - 1]
                                if d < pd or (d == pd
                                              and order[t] < order[nbr_slot[row, pos - 1]]):
                                    nbr_dsq[row, pos] = pd
                                    nbr_slot[row, pos] = nbr_slot[row, pos - 1]
                                    pos -= 1
                                else:
                                    break
                            nbr_dsq[row, pos] = d
                            nbr_slot[row, pos] = t
                            if count == max_nbrs:
                                cur_sq = nbr_dsq[row, max_nbrs - 1]
        counts[row] = count
