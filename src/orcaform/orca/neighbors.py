"""Agent neighbour search on a uniform grid (numba kernels).

RVO2 finds, for each agent, the ``max_neighbors`` nearest other agents whose squared distance
is strictly below ``neighbor_dist**2``, sorted nearest first; once the list is full the search
radius shrinks to the current farthest entry.  We give exactly that set (ties in distance are
broken by agent id, which makes the answer independent of the search order) with a grid
instead of a k-d tree:

* The grid is rebuilt on every call: each agent gets integer cell coordinates
  ``floor((p - lower_left) / cell_size)``; cells are mapped to *buckets* (row-major cell index
  when the bounding box has few enough cells, otherwise a hash of the cell coordinates) and the
  agents are counting-sorted by bucket.  The sorted copies of the agent state are what the
  search and the ORCA kernels read, so that neighbours sit close together in memory.
* A query visits the rings of cells around the agent's own cell (Chebyshev distance 0, 1, 2,
  ...), skips every cell whose rectangle is farther than the current search radius, and stops
  as soon as a whole ring is farther.  The search radius starts at the agent's own
  ``neighbor_dist`` (heterogeneous values are fine) and shrinks as the list fills.
* The cell size is chosen from the neighbour distances and the crowd density (see
  :func:`choose_cell_size`); any positive cell size gives the same neighbours, only the speed
  changes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..config import INLINE_FLAGS, KERNEL_FLAGS

__all__ = [
    "Grid", "build_grid", "build_grid_into", "choose_cell_size", "grid_work_size",
    "processing_order", "query_agent_neighbors", "query_neighbors_range",
]

# Odd 64-bit constants of the cell hash (a splitmix64-style finaliser): neighbouring cells
# must land in unrelated buckets, or a regular crowd piles many cells into a few buckets.
_HASH_X = np.uint64(0x9E3779B97F4A7C15)
_HASH_M = np.uint64(0xBF58476D1CE4E5B9)
# Above this many cells per agent the bounding-box grid is replaced by a hash table.
_DENSE_CELLS_PER_AGENT = 4
# choose_cell_size looks at about this many agents.
_SAMPLE = 32768
# Up to this many agents choose_cell_size takes the bounding box as the cell.
_SMALL_CROWD = 32
# Relative slack in the cell-rectangle bounds: a point's cell comes from a rounded division,
# so it may sit a few ulps outside its nominal rectangle.  Never prune on that margin.
_SLACK = 1e-6


@njit(**KERNEL_FLAGS)
def _bucket_count(n):
    size = 1
    while size < 2 * n:
        size *= 2
    return size


@njit(**KERNEL_FLAGS)
def _hash_bucket(cx, cy, mask):
    k = np.uint64(cx) * _HASH_X + np.uint64(cy)
    k ^= k >> np.uint64(31)
    k *= _HASH_M
    k ^= k >> np.uint64(29)
    return np.int64(k & np.uint64(mask))


@njit(**KERNEL_FLAGS)
def _select(a, lo, hi, k):
    """Put the k-th smallest of ``a[lo:hi]`` at ``a[k]`` (quickselect, in place) and return it."""
    while hi - lo > 1:
        pivot = a[(lo + hi) // 2]
        i = lo
        j = hi - 1
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                tmp = a[i]
                a[i] = a[j]
                a[j] = tmp
                i += 1
                j -= 1
        if k <= j:
            hi = j + 1
        elif k >= i:
            lo = i
        else:
            break
    return a[k]


@njit(**KERNEL_FLAGS)
def _median(a, m):
    """Median of ``a[:m]`` (m >= 1, no NaN), as ``np.median``; reorders ``a[:m]``.

    (Our own selection: numba's ``np.median`` costs about two seconds of compile time.)
    """
    upper = _select(a, 0, m, m // 2)
    if m % 2 == 1:
        return upper
    # The lower middle is the largest of the elements left of the upper one.
    lower = a[0]
    for t in range(1, m // 2):
        lower = max(lower, a[t])
    return (lower + upper) / 2.0


@njit(**KERNEL_FLAGS)
def _sampled(i, stride):
    """True for about one agent id in ``stride``, chosen by a hash of the id.

    Bernoulli-like sampling: every ``stride``-th id would be a sample correlated with the
    layout of a regular crowd (ids along the rows of a lattice), and the occupancy estimate of
    :func:`_occupancy` assumes independent draws.  Measured on the 1M-agent crowd of the
    benchmark: every 30th id estimated 8.8 agents per cell instead of 7.2, which shrank the cell
    to a sixth and made a call 8x slower.
    """
    if stride <= 1:
        return True
    k = np.uint64(i) * _HASH_X
    k ^= k >> np.uint64(31)
    k *= _HASH_M
    k ^= k >> np.uint64(29)
    return k % np.uint64(stride) == np.uint64(0)


@njit(**KERNEL_FLAGS)
def _occupancy(positions, stride, x0, y0, inv_h, keys, counts):
    """Estimated mean, over agents, of how many agents share its cell (itself included).

    About one agent in ``stride`` is counted (:func:`_sampled`, a fraction ``p``); for a
    Bernoulli sample, ``E[sum c_s^2] / m = p * q + 1 - p``, which is inverted here.  ``keys``
    and ``counts`` are scratch of one power-of-two size, at least twice the number of
    samples: an open-addressing table of the sampled cells.  The count is exact (a bucket
    shared by two cells would add to the estimate a bias of about ``m / size``, magnified
    by ``1 / p``).
    """
    n = positions.shape[0]
    mask = counts.shape[0] - 1
    keys[:] = -1
    total = 0.0
    m = 0
    for i in range(n):
        if not _sampled(i, stride):
            continue
        cx = np.int64(math.floor((positions[i, 0] - x0) * inv_h))
        cy = np.int64(math.floor((positions[i, 1] - y0) * inv_h))
        key = (cx << 32) | cy
        b = _hash_bucket(cx, cy, mask)
        while keys[b] != key and keys[b] >= 0:
            b = (b + 1) & mask
        if keys[b] != key:
            keys[b] = key
            counts[b] = 0
        total += 2 * counts[b] + 1
        counts[b] += 1
        m += 1
        if 2 * m >= counts.shape[0]:
            # (The hash sampled more than the table holds: estimate from what we have.)
            break
    if m == 0:
        return 1.0
    q_sample = total / m
    p = m / n if 2 * m < counts.shape[0] else 1.0 / stride
    return (q_sample - 1.0 + p) / p


@njit(**INLINE_FLAGS)
def _bounding_box(positions):
    """``(x_min, x_max, y_min, y_max)`` of ``positions`` (n >= 1, (n, 2))."""
    x0 = positions[0, 0]
    x1 = x0
    y0 = positions[0, 1]
    y1 = y0
    for i in range(positions.shape[0]):
        x0 = min(x0, positions[i, 0])
        x1 = max(x1, positions[i, 0])
        y0 = min(y0, positions[i, 1])
        y1 = max(y1, positions[i, 1])
    return x0, x1, y0, y1


@njit(**KERNEL_FLAGS)
def choose_cell_size(positions, neighbor_dist, max_neighbors):
    """Pick the grid cell size (m) for :func:`build_grid`.

    Starts from the median neighbour distance of the agents that search at all (over a
    deterministic sample of about 32768 agents for large crowds).  It is shrunk while the crowd
    is so dense that the ``max_neighbors`` nearest agents lie well inside it (then the search
    radius shrinks and smaller cells mean fewer candidates to scan), and doubled when the crowd
    is so sparse that the neighbour lists will not fill (fewer cells to visit).  The cell
    is kept at least 1/16 of that median so that an agent with few neighbours never walks
    through very many empty cells, and large enough for the cell coordinates of the bounding
    box to stay below 2**30.

    Parameters
    ----------
    positions : (n, 2) float64
    neighbor_dist : (n,) float64
    max_neighbors : (n,) int64

    Returns
    -------
    float
        The cell size, > 0; 0.0 when no agent can have a neighbour (then no grid is needed).
    """
    n = positions.shape[0]
    searching = 0
    k_sum = 0.0
    for i in range(n):
        if max_neighbors[i] > 0 and neighbor_dist[i] > 0.0:
            searching += 1
            k_sum += min(max_neighbors[i], n - 1)
    if searching == 0 or n < 2:
        return 0.0
    if n <= _SMALL_CROWD:
        # A handful of agents: one cell the size of the bounding box (at most 2 x 2 cells);
        # scanning everybody is cheaper than estimating a better cell, and allocates nothing.
        # (Below 1e-200 the reciprocal could overflow: then one cell of 1 m holds everybody.
        # An infinite extent takes the general path.)
        x0, x1, y0, y1 = _bounding_box(positions)
        extent = max(x1 - x0, y1 - y0)
        if extent > 1e-200 and math.isfinite(extent):
            return extent
        if extent <= 1e-200:
            return 1.0
    # The median neighbour distance of (a deterministic sample of) the searching agents.
    stride = max(1, n // _SAMPLE)
    nd = np.empty(n // stride + 1)
    j = 0
    nd_lo = np.inf
    nd_hi = 0.0
    for i in range(0, n, stride):
        if max_neighbors[i] > 0 and neighbor_dist[i] > 0.0:
            nd[j] = neighbor_dist[i]
            nd_lo = min(nd_lo, nd[j])
            nd_hi = max(nd_hi, nd[j])
            j += 1
    if j == 0:
        h = neighbor_dist.max()
    elif nd_lo == nd_hi:
        h = nd_lo
    else:
        h = _median(nd, j)
    k_mean = k_sum / searching

    x0, x1, y0, y1 = _bounding_box(positions)
    extent = max(x1 - x0, y1 - y0)
    min_h = extent / 2.0**30
    if h > extent and extent > 0.0:
        # One cell would hold everybody anyway.
        h = extent
    floor_h = max(h / 16.0, min_h)
    if not math.isfinite(h) or h <= 0.0:
        h = 1.0
        floor_h = min_h

    size = _bucket_count(2 * (n // stride + 1))
    keys = np.empty(size, dtype=np.int64)
    counts = np.empty(size, dtype=np.int64)
    for it in range(4):
        if h <= floor_h:
            break
        q = _occupancy(positions, stride, x0, y0, 1.0 / h, keys, counts)
        # About pi*q agents lie within distance h of an agent in a 2-D crowd.
        expected = math.pi * q
        if it == 0 and expected < 1.5 * k_mean:
            # Sparse: the lists will not fill, every query searches its whole neighbour
            # distance, and then fewer, larger cells are cheaper (about 4 instead of 9).
            # The 1.5 allows for crowds laid out along lines (a ring, a lane), where pi*q
            # overestimates the agents in range: measured on the 10 000-agent Circle ring
            # (pi*q just above k) a call takes 2.44 ms instead of 2.93 ms.
            h = min(2.0 * h, max(extent, h))
            break
        if expected <= 2.0 * k_mean + 2.0:
            break
        factor = max(math.sqrt((k_mean + 1.0) / expected), 0.25)
        h = max(h * factor, floor_h)
    return max(h, min_h) if h > 0.0 else 1.0


class Grid:
    """Documentation of the grid tuple returned by :func:`build_grid` (not instantiated).

    ``(order, sx, sy, scx, scy, cell_start, params, iparams, table)`` where ``order[s]`` is
    the agent id stored at sorted slot ``s``; ``sx, sy`` the sorted positions; ``scx, scy``
    their integer cell coordinates; ``cell_start`` (C+1,) the first slot of each cell (row-major
    cell index on a dense grid, the cell's index from ``table`` on a hashed one);
    ``params = (x0, y0, h)`` the lower-left corner and the cell size; ``iparams =
    (nx, ny, hashed)`` the number of cells along x and y and 1 when cells are hashed;
    ``table`` (2P,) the hash table of the occupied cells (see :func:`_sort_hashed`; a dummy
    entry on a dense grid).
    """


@njit(**KERNEL_FLAGS)
def grid_work_size(n):
    """Length of the int64 workspace :func:`build_grid_into` needs for ``n`` agents."""
    # order, scx, scy, cx, cy; then the larger of the two sorts' scratch.
    dense = 3 * n + 2 * (_DENSE_CELLS_PER_AGENT * n + 66)
    hashed = 2 * _bucket_count(n) + 8 * n + 2 * (_DENSE_CELLS_PER_AGENT * n + 66)
    return 5 * n + max(dense, hashed)


@njit(**KERNEL_FLAGS)
def build_grid(positions, h):
    """Counting-sort the agents into grid cells.

    Parameters
    ----------
    positions : (n, 2) float64
        Agent positions (m), finite.
    h : float
        Cell size (m), > 0; the cell coordinates of the bounding box must stay below 2**31
        (:func:`choose_cell_size` makes sure of that).

    Returns
    -------
    tuple
        See :class:`Grid`.
    """
    n = positions.shape[0]
    return build_grid_into(
        positions, h, np.empty(grid_work_size(n), dtype=np.int64), np.empty((2, n))
    )


@njit(**INLINE_FLAGS)
def build_grid_into(positions, h, iwork, fwork):
    """:func:`build_grid` with all arrays carved out of caller-owned workspace.

    A call that allocates some 15 MB per 100 000 agents pays a page fault for every fresh
    4 kB page (the allocator hands large freed blocks back to the system), about as much as
    the whole grid build; reusing the workspace from call to call avoids that.  The arrays
    of the returned grid are views into ``iwork`` and ``fwork``.

    Parameters
    ----------
    positions, h
        As for :func:`build_grid`.
    iwork : (>= grid_work_size(n),) int64
        Scratch; overwritten.
    fwork : (>= 2, n) float64
        Scratch; overwritten (rows 0 and 1 hold ``sx, sy``).
    """
    n = positions.shape[0]
    x0, x1, y0, y1 = _bounding_box(positions)
    inv_h = 1.0 / h
    nx = np.int64(math.floor((x1 - x0) * inv_h)) + 1
    ny = np.int64(math.floor((y1 - y0) * inv_h)) + 1

    order = iwork[0:n]
    scx = iwork[n:2 * n]
    scy = iwork[2 * n:3 * n]
    cx = iwork[3 * n:4 * n]
    cy = iwork[4 * n:5 * n]
    rest = iwork[5 * n:]
    for i in range(n):
        cx[i] = np.int64(math.floor((positions[i, 0] - x0) * inv_h))
        cy[i] = np.int64(math.floor((positions[i, 1] - y0) * inv_h))

    hashed = nx * ny > _DENSE_CELLS_PER_AGENT * n + 64 or nx > 2**31 or ny > 2**31
    if hashed:
        cell_start, table = _sort_hashed(cx, cy, order, rest)
    else:
        cell_start = _sort_dense(cx, cy, nx, ny, order, rest)
        table = rest[-2:]
        table[0] = -1
        table[1] = -1

    sx = fwork[0]
    sy = fwork[1]
    for s in range(n):
        i = order[s]
        sx[s] = positions[i, 0]
        sy[s] = positions[i, 1]
        scx[s] = cx[i]
        scy[s] = cy[i]
    params = np.array([x0, y0, h])
    iparams = np.array([nx, ny, 1 if hashed else 0], dtype=np.int64)
    return order, sx, sy, scx, scy, cell_start, params, iparams, table


@njit(**INLINE_FLAGS)
def _sort_dense(cx, cy, nx, ny, order, work):
    """Counting sort of the agents by row-major cell index into ``order``; returns
    ``cell_start`` (a view into ``work``)."""
    n = cx.shape[0]
    n_cells = nx * ny
    cell = work[0:n]
    cell_start = work[n:n + n_cells + 1]
    fill = work[n + n_cells + 1:n + 2 * n_cells + 1]
    for b in range(n_cells + 1):
        cell_start[b] = 0
    for i in range(n):
        b = cy[i] * nx + cx[i]
        cell[i] = b
        cell_start[b + 1] += 1
    for b in range(n_cells):
        cell_start[b + 1] += cell_start[b]
    for b in range(n_cells):
        fill[b] = cell_start[b]
    for i in range(n):
        b = cell[i]
        order[fill[b]] = i
        fill[b] += 1
    return cell_start


@njit(**KERNEL_FLAGS)
def _find_cell(gx, gy, table):
    """Index (in sorted cell order) of the occupied cell ``(gx, gy)``, or -1 (linear probing
    in the open-addressing ``table`` of :func:`_sort_hashed`)."""
    mask = (table.shape[0] >> 1) - 1
    key = (gx << 32) | gy
    b = _hash_bucket(gx, gy, mask)
    while True:
        k = table[2 * b]
        if k == key:
            return table[2 * b + 1]
        if k < 0:
            return -1
        b = (b + 1) & mask


@njit(**KERNEL_FLAGS)
def _sort_hashed(cx, cy, order, work):
    """Sort the agents by occupied cell, the cells in a spatially coherent order.

    Every occupied cell gets an entry in an open-addressing hash table (power-of-two size,
    at most half full, linear probing, key ``cx << 32 | cy``).  The cells are then ordered by
    a coarse row-major grid of tiles of ``T x T`` cells (at most about one tile per occupied
    cell) and row-major within a tile, and the agents are counting-sorted by that cell order (by id
    within a cell).  So a cell's agents are contiguous, neighbouring cells are close in
    memory, and processing the agents in sorted order is cache-friendly.

    Parameters
    ----------
    cx, cy : (n,) int64
        Cell coordinates of each agent, in [0, 2**31).
    order : (n,) int64
        Output: the agent id of each sorted slot.
    work : (>= 2 * _bucket_count(n) + 8n + 2 * (4n + 66),) int64
        Scratch; the returned arrays are views into it.

    Returns
    -------
    cell_start : (C+1,) int64
        Slots of cell ``c`` (in sorted cell order) are ``cell_start[c]:cell_start[c+1]``.
    table : (2P,) int64
        Hash table: entry ``b`` is ``table[2b]`` (the key; -1 when empty) and
        ``table[2b + 1]`` (the cell).
    """
    n = cx.shape[0]
    full_size = _bucket_count(n)
    o = 2 * full_size
    cell_of = work[o:o + n]
    cell_key = work[o + n:o + 2 * n]
    count = work[o + 2 * n:o + 3 * n]
    perm = work[o + 3 * n:o + 4 * n]
    rank = work[o + 4 * n:o + 5 * n]
    cell_start = work[o + 5 * n:o + 6 * n + 1]
    fill = work[o + 6 * n + 1:o + 7 * n + 1]
    start = work[o + 7 * n + 1:]
    # (cell_slot shares the memory of fill, which is only needed afterwards.)
    cell_slot = fill
    # Start with a table for about n / 4 cells (clearing and scanning a table sized for n
    # cells costs more than the hashing when cells hold several agents each); if more cells
    # turn up, start again with the full size.
    size = min(_bucket_count(max(n // 4, 32)), full_size)
    while True:
        mask = size - 1
        table = work[0:2 * size]
        for b in range(size):
            table[2 * b] = -1
        n_cells = 0
        last_key = -1
        c = -1
        overflow = False
        for i in range(n):
            gx = cx[i]
            gy = cy[i]
            key = (gx << 32) | gy
            if key != last_key:
                # (Consecutive ids often share a cell: skip the probe then.)
                b = _hash_bucket(gx, gy, mask)
                while True:
                    k = table[2 * b]
                    if k == key:
                        c = table[2 * b + 1]
                        break
                    if k < 0:
                        c = n_cells
                        n_cells += 1
                        table[2 * b] = key
                        table[2 * b + 1] = c
                        cell_key[c] = key
                        cell_slot[c] = b
                        count[c] = 0
                        break
                    b = (b + 1) & mask
                if 2 * n_cells > size:
                    overflow = True
                    break
                last_key = key
            cell_of[i] = c
            count[c] += 1
        if not overflow or size == full_size:
            break
        size = full_size

    # Tiles: grow the tile side until there are at most about as many tiles as cells.
    x_hi = 0
    y_hi = 0
    for c in range(n_cells):
        x_hi = max(x_hi, cell_key[c] >> 32)
        y_hi = max(y_hi, cell_key[c] & 0xFFFFFFFF)
    side = 1
    while (x_hi // side + 1) * (y_hi // side + 1) > n_cells + 64:
        side *= 2
    ntx = x_hi // side + 1
    n_tiles = ntx * (y_hi // side + 1)
    # Two stable counting sorts: by position within the tile (when that is cheap), then by
    # tile.
    for c in range(n_cells):
        perm[c] = c
    if side * side <= _DENSE_CELLS_PER_AGENT * n_cells + 64:
        for k in range(side * side + 1):
            start[k] = 0
        for c in range(n_cells):
            k = ((cell_key[c] & 0xFFFFFFFF) % side) * side + (cell_key[c] >> 32) % side
            start[k + 1] += 1
        for k in range(side * side):
            start[k + 1] += start[k]
        for c in range(n_cells):
            k = ((cell_key[c] & 0xFFFFFFFF) % side) * side + (cell_key[c] >> 32) % side
            perm[start[k]] = c
            start[k] += 1
    for k in range(n_tiles + 1):
        start[k] = 0
    for c in range(n_cells):
        k = ((cell_key[c] & 0xFFFFFFFF) // side) * ntx + (cell_key[c] >> 32) // side
        start[k + 1] += 1
    for k in range(n_tiles):
        start[k + 1] += start[k]
    for j in range(n_cells):
        c = perm[j]
        k = ((cell_key[c] & 0xFFFFFFFF) // side) * ntx + (cell_key[c] >> 32) // side
        rank[c] = start[k]
        start[k] += 1

    cell_start = cell_start[:n_cells + 1]
    cell_start[0] = 0
    for c in range(n_cells):
        cell_start[rank[c] + 1] = count[c]
    for r in range(n_cells):
        cell_start[r + 1] += cell_start[r]
    for c in range(n_cells):
        table[2 * cell_slot[c] + 1] = rank[c]
    for r in range(n_cells):
        fill[r] = cell_start[r]
    for i in range(n):
        r = rank[cell_of[i]]
        order[fill[r]] = i
        fill[r] += 1
    return cell_start, table


@njit(**KERNEL_FLAGS)
def processing_order(sx, sy, params, iparams):
    """Sorted slots in the order the agents should be processed (cache-friendly).

    :func:`build_grid` already stores the agents in a spatially coherent order (row-major
    cells, or tiles of hashed cells), so consecutive slots are near each other and reuse the
    cells already in cache: this is the identity.

    Returns
    -------
    (n,) int64
        A permutation of the slots ``0..n-1``.
    """
    return np.arange(sx.shape[0])


@njit(**KERNEL_FLAGS)
def query_neighbors_range(
    v0, v1, visit, neighbor_dist, max_neighbors, k_cap, order, sx, sy, scx, scy, cell_start,
    params, iparams, table, nbr_slot, nbr_dsq, counts,
):
    """Find the neighbours of the agents in sorted slots ``visit[v0:v1]``.

    One call serves a whole chunk of agents: a numba call that passes arrays costs reference
    count updates, too much to pay once per agent.  (This entry point first copies the two
    per-agent parameters into grid order, O(n); the driver does that once per step and calls
    :func:`_query_slots`.)

    Parameters
    ----------
    v0, v1 : int
        Range of positions in ``visit``.
    visit : (n,) int64
        Sorted slots in processing order (:func:`processing_order`); the agent in slot ``s``
        has id ``order[s]``.
    neighbor_dist : (n,) float64
        Neighbour distance of each agent id (m); only squared distances strictly below its
        square count.
    max_neighbors : (n,) int64
        At most this many neighbours per agent id.
    k_cap : int
        Cap on ``max_neighbors`` (the width of the output rows).
    order, sx, sy, scx, scy, cell_start, params, iparams, table
        The grid from :func:`build_grid`.
    nbr_slot : (>= v1 - v0, >= k_cap) int64
        Output: row ``v - v0`` holds the sorted slots of the neighbours of slot ``visit[v]``,
        nearest first (ties by agent id).
    nbr_dsq : (>= v1 - v0, >= k_cap) float64
        Output: their squared distances (m^2).
    counts : (>= v1 - v0,) int64
        Output: the number of neighbours of each.
    """
    n = order.shape[0]
    snd = np.empty(n)
    skm = np.empty(n, dtype=np.int64)
    for t in range(n):
        snd[t] = neighbor_dist[order[t]]
        skm[t] = max_neighbors[order[t]]
    _query_slots(
        v0, v1, visit, snd, skm, k_cap, order, sx, sy, scx, scy, cell_start, params, iparams,
        table, nbr_slot, nbr_dsq, counts,
    )


@njit(**INLINE_FLAGS)
def _query_slots(
    v0, v1, visit, snd, skm, k_cap, order, sx, sy, scx, scy, cell_start, params, iparams,
    table, nbr_slot, nbr_dsq, counts,
):
    """:func:`query_neighbors_range` with the neighbour distance and ``max_neighbors`` given
    per sorted slot (``snd[s]``, ``skm[s]``) instead of per agent id: the driver copies them
    into grid order once, so that the queries read them sequentially.
    """
    x0 = params[0]
    y0 = params[1]
    h = params[2]
    nx = iparams[0]
    ny = iparams[1]
    hashed = iparams[2] != 0
    n_agents = sx.shape[0]
    slack = _SLACK * h
    # Hashed grids: the cells around the last agent's own cell, looked up once for all the
    # agents of that cell (consecutive slots share a cell); -2 = not looked up yet.
    near = np.empty(9, dtype=np.int64)
    near_cx = -1
    near_cy = -1
    for v in range(v0, v1):
        row = v - v0
        s = visit[v]
        range_sq = snd[s] * snd[s]
        max_nbrs = min(skm[s], k_cap)
        counts[row] = 0
        if max_nbrs <= 0 or not range_sq > 0.0:
            continue
        qx = sx[s]
        qy = sy[s]
        cx = scx[s]
        cy = scy[s]
        # Distance from the agent to the border of its own cell: ring r >= 1 is at least
        # (r - 1) * h + edge away.
        fx = qx - (x0 + cx * h)
        fy = qy - (y0 + cy * h)
        edge = min(min(fx, h - fx), min(fy, h - fy))
        max_ring = max(max(cx, nx - 1 - cx), max(cy, ny - 1 - cy))
        # A hashed grid can hold far more cells than agents; an agent whose search disc covers
        # more cells than that (a huge neighbour distance and too few agents to fill its list)
        # scans every agent once instead of walking through empty cells.
        brute = False
        if hashed:
            rings = min(math.sqrt(range_sq) / h + 2.0, float(max_ring))
            if (2.0 * rings + 1.0) ** 2 > 4.0 * n_agents:
                brute = True
                max_ring = 0

        count = 0
        # The current search radius (squared): the agent's own neighbour distance until the
        # list is full, then the farthest entry.
        cur_sq = range_sq
        for r in range(max_ring + 1):
            if r > 0:
                bound = (r - 1) * h + edge - slack
                if bound > 0.0 and bound * bound > cur_sq:
                    break
            for ddy in range(-r, r + 1):
                gy = cy + ddy
                if gy < 0 or gy >= ny:
                    continue
                # Vertical gap between the agent and this row of cells.
                lo_y = y0 + gy * h
                gap_y = max(max(lo_y - qy, qy - (lo_y + h)) - slack, 0.0)
                gap_y_sq = gap_y * gap_y
                if gap_y_sq > cur_sq:
                    continue
                step = 1 if (ddy == -r or ddy == r) else 2 * r
                for ddx in range(-r, r + 1, step):
                    gx = cx + ddx
                    if gx < 0 or gx >= nx:
                        continue
                    lo_x = x0 + gx * h
                    gap_x = max(max(lo_x - qx, qx - (lo_x + h)) - slack, 0.0)
                    if gap_x * gap_x + gap_y_sq > cur_sq:
                        continue
                    if brute:
                        t_lo = 0
                        t_hi = n_agents
                    else:
                        if hashed:
                            if r <= 1:
                                if cx != near_cx or cy != near_cy:
                                    for k in range(9):
                                        near[k] = -2
                                    near_cx = cx
                                    near_cy = cy
                                k = 3 * ddy + ddx + 4
                                b = near[k]
                                if b == -2:
                                    b = _find_cell(gx, gy, table)
                                    near[k] = b
                            else:
                                b = _find_cell(gx, gy, table)
                            if b < 0:
                                continue
                        else:
                            b = gy * nx + gx
                        t_lo = cell_start[b]
                        t_hi = cell_start[b + 1]
                    for t in range(t_lo, t_hi):
                        if t == s:
                            continue
                        dx = qx - sx[t]
                        dy = qy - sy[t]
                        d = dx * dx + dy * dy
                        if d > cur_sq:
                            continue
                        # (The agent id is only needed to break exact distance ties.)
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
                        # Insertion sort by (squared distance, agent id).
                        while pos > 0:
                            pd = nbr_dsq[row, pos - 1]
                            if d < pd or (d == pd and order[t] < order[nbr_slot[row, pos - 1]]):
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


def query_agent_neighbors(s, range_sq, max_nbrs, grid):
    """Neighbours of the agent in sorted slot ``s`` (a Python convenience for tests).

    Parameters
    ----------
    s : int
        Sorted slot of the agent.
    range_sq : float
        Its squared neighbour distance (m^2).
    max_nbrs : int
        Its ``max_neighbors``.
    grid : tuple
        From :func:`build_grid`.

    Returns
    -------
    ids : (k,) int64
        Agent ids of the neighbours, nearest first (ties by id).
    dsq : (k,) float64
        Their squared distances (m^2).
    """
    order = grid[0]
    n = order.shape[0]
    snd = np.zeros(n)
    skm = np.zeros(n, dtype=np.int64)
    snd[s] = math.sqrt(range_sq)
    skm[s] = max_nbrs
    k = max(int(max_nbrs), 1)
    slots = np.empty((1, k), dtype=np.int64)
    dsq = np.empty((1, k))
    counts = np.empty(1, dtype=np.int64)
    visit = np.array([s], dtype=np.int64)
    _query_slots(0, 1, visit, snd, skm, k, *grid, slots, dsq, counts)
    c = int(counts[0])
    return order[slots[0, :c]], dsq[0, :c]
