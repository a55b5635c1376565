"""Static polygonal obstacles: the vertex table and obstacle k-d tree that RVO2 builds.

An :class:`Obstacles` is built once from polygons and is read-only afterwards.  Its arrays are
exactly the state RVO2 has after ``RVOSimulator::addObstacle`` (for every polygon, in order)
and ``RVOSimulator::processObstacles``: one *vertex* per obstacle edge (the edge runs from
``point[i]`` to ``point[next[i]]``), edges cut by the k-d tree build split in two by a new
vertex, and the tree itself as flat node arrays.  Vertex ids follow RVO2's numbering: the
given vertices in the order added, then the split vertices in the order they were created.

Conventions (the same as RVO2's):

* a polygon listed **counter-clockwise** is a solid obstacle; agents stay outside it;
* a polygon listed **clockwise** is a "room": agents stay inside it (its edges face inwards);
* a polygon with **two vertices** is a segment, an obstacle with two edges (``a -> b`` and
  ``b -> a``), both vertices convex, blocking from both sides.

An agent only sees an edge from the edge's right-hand side, which is the outside of a
counter-clockwise polygon.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from orcaform.config import RVO_EPSILON
from orcaform.errors import InputError

__all__ = ["Obstacles"]

# Candidate rows of the edge-pair matrices evaluated at once when choosing a split edge, and
# the most matrix cells per chunk: bounds the tree build's scratch to a few tens of MB.
_CHUNK = 512
_MAX_CELLS = 1 << 21


def _as_polygon(poly: Any, i: int) -> np.ndarray:
    """Validate one polygon and return it as a float64 array (k, 2)."""
    name = f"polygons[{i}]"
    try:
        arr = np.array(poly, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"{name} must be an array-like of shape (k, 2) of real numbers, got {poly!r} ({exc})"
        ) from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InputError(
            f"{name} must have shape (k, 2) (k vertices with x, y), got shape {arr.shape}"
        )
    k = arr.shape[0]
    if k < 2:
        raise InputError(
            f"{name} must have at least 2 vertices (2 = a segment), got {k}"
        )
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise InputError(
            f"{name} must hold finite coordinates, vertex {bad} is {arr[bad].tolist()}"
        )
    nxt = np.roll(arr, -1, axis=0)
    same = np.all(arr == nxt, axis=1)
    if k == 2:
        same = same[:1]
    if np.any(same):
        a = int(np.flatnonzero(same)[0])
        b = (a + 1) % k
        raise InputError(
            f"{name} repeats a vertex: vertices {a} and {b} are both {arr[a].tolist()}; "
            "consecutive vertices (including last -> first) must differ"
        )
    return arr


def _normalize(dx: float, dy: float) -> tuple[float, float]:
    # As RVO2: multiply by the reciprocal of the length.
    inv = 1.0 / np.sqrt(dx * dx + dy * dy)
    return float(dx * inv), float(dy * inv)


class Obstacles:
    """Static obstacles as RVO2 stores them after ``processObstacles``.

    Parameters
    ----------
    polygons : sequence of array-like (k, 2)
        Each polygon's vertices in order (units of length), ``k >= 2``.  Counter-clockwise =
        solid obstacle, clockwise = agents inside (a room), 2 vertices = a segment.
        Consecutive vertices (last -> first included) must differ.

    Attributes
    ----------
    polygons : list of ndarray (k, 2) float64
        The polygons as given (for plotting).
    point : ndarray (m, 2) float64
        Vertex positions; edge ``i`` runs from ``point[i]`` to ``point[next[i]]``.
    direction : ndarray (m, 2) float64
        Unit direction of edge ``i`` (a split vertex keeps the direction of the edge it cut).
    next, prev : ndarray (m,) int64
        Neighbouring vertices along the polygon, splits included.
    is_convex : ndarray (m,) bool
        ``leftOf(prev, this, next) >= 0`` on the given polygon; segment and split vertices
        are convex.
    is_split : ndarray (m,) bool
        True for the vertices created by the tree build.
    tree_vertex, tree_left, tree_right : ndarray (m,) int64
        Obstacle k-d tree, one node per edge, nodes numbered in pre-order, root node 0;
        ``tree_vertex[node]`` is the vertex starting the node's edge, children are node
        indices, -1 = none.
    num_vertices : int
        ``m``, the number of vertices (= edges = tree nodes).

    Notes
    -----
    The tree build is RVO2's ``buildObstacleTreeRecursive``: at every node the splitting
    edge is the first one that minimises ``(max(left, right), min(left, right))`` of the edge
    counts on both sides of its line (an edge within ``RVO_EPSILON`` of the line counts on
    that side), and every edge crossing the line is cut in two at the crossing.  Building
    costs ``O(m^2)`` per tree level; see ``docs/obstacles.md``.

    Examples
    --------
    A U-shaped (non-convex) block.  The tree build splits it along the line through the
    inner edge (11, -2) -> (11, -7), which cuts the bottom edge at x = 11, and then along
    y = -7, which cuts the left edge; pyrvo (RVO2) gives the same vertices.

    >>> u = Obstacles([[(4, -10), (14, -10), (14, -2), (11, -2), (11, -7), (7, -7),
    ...                 (7, -2), (4, -2)]])
    >>> u.num_vertices, u.point[u.is_split].tolist()
    (10, [[11.0, -10.0], [4.0, -7.0]])
    >>> u.is_convex.tolist()
    [True, True, True, True, False, False, True, True, True, True]
    >>> u.next.tolist()   # bottom edge 0 -> 8 -> 1, left edge 7 -> 9 -> 0
    [8, 2, 3, 4, 5, 6, 7, 9, 1, 0]
    """

    def __init__(self, polygons: Sequence[ArrayLike]):
        if polygons is None or isinstance(polygons, (str, bytes)):
            raise InputError(
                f"polygons must be a sequence of (k, 2) array-likes, got {polygons!r}"
            )
        if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
            raise InputError(
                "polygons must be a sequence of polygons, got one array of shape "
                f"{polygons.shape}; wrap a single polygon in a list"
            )
        try:
            items = list(polygons)
        except TypeError:
            raise InputError(
                f"polygons must be a sequence of (k, 2) array-likes, got {polygons!r}"
            ) from None
        self.polygons: list[np.ndarray] = [_as_polygon(p, i) for i, p in enumerate(items)]
        for p in self.polygons:
            p.setflags(write=False)

        pts: list[tuple[float, float]] = []
        dirs: list[tuple[float, float]] = []
        nxt: list[int] = []
        prv: list[int] = []
        convex: list[bool] = []
        for poly in self.polygons:
            k = poly.shape[0]
            base = len(pts)
            for i in range(k):
                x, y = float(poly[i, 0]), float(poly[i, 1])
                j = (i + 1) % k
                h = (i - 1) % k
                pts.append((x, y))
                dirs.append(_normalize(float(poly[j, 0]) - x, float(poly[j, 1]) - y))
                nxt.append(base + j)
                prv.append(base + h)
                if k == 2:
                    convex.append(True)
                else:
                    convex.append(
                        _left_of(
                            float(poly[h, 0]), float(poly[h, 1]), x, y,
                            float(poly[j, 0]), float(poly[j, 1]),
                        )
                        >= 0.0
                    )
        self._finish(pts, dirs, nxt, prv, convex, [False] * len(pts))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def empty(cls) -> Obstacles:
        """No obstacles (``num_vertices == 0``)."""
        return cls([])

    @classmethod
    def from_vertex_table(cls, records: Iterable[dict]) -> Obstacles:
        """Build from an RVO2 vertex table, e.g. a reference JSON's
        ``obstacle_vertices_after_processObstacles``.

        Parameters
        ----------
        records : iterable of dict
            Keys ``id`` (0..m-1 in order), ``point`` [x, y], ``next``, ``prev``, ``is_convex``
            and optionally ``split_vertex``.  ``direction`` is ignored: it is recomputed in
            float64 as ``normalize(point[next] - point)``.

        Notes
        -----
        The table already holds RVO2's splits, but not its tree: the tree is rebuilt over the
        given edges with the same rule (which may split further; new vertices are appended).
        Neighbour sets are unaffected by the tree; only the order of exact distance ties can
        differ from RVO2's.  ``polygons`` holds each closed vertex chain (splits included).
        """
        recs = list(records)
        m = len(recs)
        pts, nxt, prv, convex, split = [], [], [], [], []
        for i, r in enumerate(recs):
            name = f"records[{i}]"
            try:
                rid = int(r["id"])
                x, y = (float(v) for v in r["point"])
                n_, p_ = int(r["next"]), int(r["prev"])
                c_ = bool(r["is_convex"])
            except (KeyError, TypeError, ValueError) as exc:
                raise InputError(
                    f"{name} must have keys id, point [x, y], next, prev, is_convex: {exc!r}"
                ) from None
            if rid != i:
                raise InputError(f"{name}['id'] must be {i} (ids in order), got {rid}")
            if not (0 <= n_ < m and 0 <= p_ < m):
                raise InputError(
                    f"{name} next={n_}, prev={p_} must be vertex ids in 0..{m - 1}"
                )
            if not (np.isfinite(x) and np.isfinite(y)):
                raise InputError(f"{name}['point'] must be finite, got {[x, y]}")
            pts.append((x, y))
            nxt.append(n_)
            prv.append(p_)
            convex.append(c_)
            split.append(bool(r.get("split_vertex", False)))
        for i in range(m):
            if prv[nxt[i]] != i:
                raise InputError(
                    f"records[{i}]['next'] = {nxt[i]} but records[{nxt[i]}]['prev'] = "
                    f"{prv[nxt[i]]}; expected {i}"
                )
            if pts[nxt[i]] == pts[i]:
                raise InputError(
                    f"records[{i}] and its next records[{nxt[i]}] are the same point {pts[i]}"
                )
        dirs = [
            _normalize(pts[nxt[i]][0] - pts[i][0], pts[nxt[i]][1] - pts[i][1])
            for i in range(m)
        ]
        self = cls.__new__(cls)
        seen = [False] * m
        self.polygons = []
        for i in range(m):
            if seen[i]:
                continue
            chain, j = [], i
            while not seen[j]:
                seen[j] = True
                chain.append(pts[j])
                j = nxt[j]
            arr = np.array(chain, dtype=np.float64)
            arr.setflags(write=False)
            self.polygons.append(arr)
        self._finish(pts, dirs, nxt, prv, convex, split)
        return self

    # ------------------------------------------------------------------ build
    def _finish(self, pts, dirs, nxt, prv, convex, split) -> None:
        pts = list(pts)
        dirs = list(dirs)
        nxt = list(nxt)
        prv = list(prv)
        convex = list(convex)
        split = list(split)
        tree_vertex, tree_left, tree_right = _build_tree(pts, dirs, nxt, prv, convex, split)
        m = len(pts)
        self.num_vertices: int = m
        self.point = np.array(pts, dtype=np.float64).reshape(m, 2)
        self.direction = np.array(dirs, dtype=np.float64).reshape(m, 2)
        self.next = np.array(nxt, dtype=np.int64)
        self.prev = np.array(prv, dtype=np.int64)
        self.is_convex = np.array(convex, dtype=np.bool_)
        self.is_split = np.array(split, dtype=np.bool_)
        self.tree_vertex = np.array(tree_vertex, dtype=np.int64)
        self.tree_left = np.array(tree_left, dtype=np.int64)
        self.tree_right = np.array(tree_right, dtype=np.int64)
        for a in (
            self.point, self.direction, self.next, self.prev, self.is_convex, self.is_split,
            self.tree_vertex, self.tree_left, self.tree_right,
        ):
            a.setflags(write=False)

    # ------------------------------------------------------------------ helpers
    def __len__(self) -> int:
        return self.num_vertices

    def __repr__(self) -> str:
        return (
            f"Obstacles({len(self.polygons)} polygons, {self.num_vertices} vertices, "
            f"{int(self.is_split.sum())} split)"
        )

    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """The arrays in the argument order of ``obstacle_orca_lines``:
        ``point, direction, next, prev, is_convex, tree_vertex, tree_left, tree_right``."""
        return (
            self.point, self.direction, self.next, self.prev, self.is_convex,
            self.tree_vertex, self.tree_left, self.tree_right,
        )

    def vertex_table(self) -> list[dict]:
        """The vertex table as records shaped like the reference JSON's
        ``obstacle_vertices_after_processObstacles``."""
        return [
            {
                "id": i,
                "point": self.point[i].tolist(),
                "next": int(self.next[i]),
                "prev": int(self.prev[i]),
                "is_convex": bool(self.is_convex[i]),
                "direction": self.direction[i].tolist(),
                "split_vertex": bool(self.is_split[i]),
            }
            for i in range(self.num_vertices)
        ]


def _left_of(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> float:
    """RVO2's ``leftOf(a, b, c) = det(a - c, b - a)``: > 0 when c is left of a -> b."""
    return (ax - cx) * (by - ay) - (ay - cy) * (bx - ax)


def _build_tree(pts, dirs, nxt, prv, convex, split):
    """RVO2's ``buildObstacleTreeRecursive`` on the mutable vertex lists (splits appended).

    Returns ``tree_vertex, tree_left, tree_right`` as lists, nodes in pre-order.
    """
    m0 = len(pts)
    tree_vertex: list[int] = []
    tree_left: list[int] = []
    tree_right: list[int] = []
    if m0 == 0:
        return tree_vertex, tree_left, tree_right
    # Work items: (edge list, parent node, 0 = left child / 1 = right child).  Pushing the
    # right list before the left one processes nodes, and creates split vertices, in the
    # order of RVO2's recursion (node, whole left subtree, whole right subtree).
    work: list[tuple[list[int], int, int]] = [(list(range(m0)), -1, 0)]
    while work:
        edges, parent, side = work.pop()
        node = len(tree_vertex)
        if parent >= 0:
            (tree_left if side == 0 else tree_right)[parent] = node
        left, right, split_edge = _split_node(edges, pts, dirs, nxt, prv, convex, split)
        tree_vertex.append(split_edge)
        tree_left.append(-1)
        tree_right.append(-1)
        if right:
            work.append((right, node, 1))
        if left:
            work.append((left, node, 0))
    return tree_vertex, tree_left, tree_right


def _split_node(edges, pts, dirs, nxt, prv, convex, split):
    """Choose the splitting edge of one node, split crossing edges, return both sides."""
    n = len(edges)
    if n == 1:
        return [], [], edges[0]
    a = np.array([pts[j] for j in edges], dtype=np.float64).reshape(n, 2)
    b = np.array([pts[nxt[j]] for j in edges], dtype=np.float64).reshape(n, 2)
    x1, y1 = a[:, 0], a[:, 1]
    x2, y2 = b[:, 0], b[:, 1]

    # Counts for every candidate i (row) over every other edge j (column).  RVO2 stops a
    # candidate's count early once it cannot win; that never changes which one wins (counts
    # only grow), so full counts pick the same edge: the first minimum of (max, min).
    best_key = (n, n)
    best_i = 0
    best_counts = (n, n)
    chunk = max(1, min(_CHUNK, _MAX_CELLS // n))
    for r0 in range(0, n, chunk):
        r1 = min(n, r0 + chunk)
        ax, ay = x1[r0:r1, None], y1[r0:r1, None]
        bx, by = x2[r0:r1, None], y2[r0:r1, None]
        j1 = (ax - x1[None, :]) * (by - ay) - (ay - y1[None, :]) * (bx - ax)
        j2 = (ax - x2[None, :]) * (by - ay) - (ay - y2[None, :]) * (bx - ax)
        is_left = (j1 >= -RVO_EPSILON) & (j2 >= -RVO_EPSILON)
        is_right = ~is_left & (j1 <= RVO_EPSILON) & (j2 <= RVO_EPSILON)
        crossing = ~is_left & ~is_right
        rows = np.arange(r1 - r0)
        self_col = np.arange(r0, r1)
        is_left[rows, self_col] = False
        is_right[rows, self_col] = False
        crossing[rows, self_col] = False
        n_cross = crossing.sum(axis=1)
        n_left = is_left.sum(axis=1) + n_cross
        n_right = is_right.sum(axis=1) + n_cross
        hi = np.maximum(n_left, n_right)
        lo = np.minimum(n_left, n_right)
        # lexicographic first minimum within the chunk
        cand = np.flatnonzero(hi == hi.min())
        k = int(cand[np.argmin(lo[cand])])
        key = (int(hi[k]), int(lo[k]))
        if key < best_key:
            best_key = key
            best_i = r0 + k
            best_counts = (int(n_left[k]), int(n_right[k]))

    i = best_i
    i1 = edges[i]
    i2 = nxt[i1]
    ax, ay = pts[i1]
    bx, by = pts[i2]
    left: list[int] = []
    right: list[int] = []
    for jj in range(n):
        if jj == i:
            continue
        j1 = edges[jj]
        j2 = nxt[j1]
        cx, cy = pts[j1]
        dx, dy = pts[j2]
        j1_left = _left_of(ax, ay, bx, by, cx, cy)
        j2_left = _left_of(ax, ay, bx, by, dx, dy)
        if j1_left >= -RVO_EPSILON and j2_left >= -RVO_EPSILON:
            left.append(j1)
        elif j1_left <= RVO_EPSILON and j2_left <= RVO_EPSILON:
            right.append(j1)
        else:
            # Cut edge j1 -> j2 where it crosses the line through the splitting edge.
            ux, uy = bx - ax, by - ay
            t = (ux * (cy - ay) - uy * (cx - ax)) / (ux * (cy - dy) - uy * (cx - dx))
            sx = cx + t * (dx - cx)
            sy = cy + t * (dy - cy)
            new = len(pts)
            pts.append((sx, sy))
            dirs.append(dirs[j1])
            nxt.append(j2)
            prv.append(j1)
            convex.append(True)
            split.append(True)
            nxt[j1] = new
            prv[j2] = new
            if j1_left > 0.0:
                left.append(j1)
                right.append(new)
            else:
                right.append(j1)
                left.append(new)
    assert (len(left), len(right)) == best_counts
    return left, right, i1
