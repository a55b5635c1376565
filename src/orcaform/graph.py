"""The communication graph: N followers (ids 1..N) and the leader (node 0).

Conventions (the paper's, see docs/formation.md):

* ``a_ij > 0`` iff follower i *receives* from follower j.  A directed edge ``(j, i)`` (1-based
  ids) means "j sends to i", i.e. it sets ``a_ij``.  An undirected edge sets both ``a_ij`` and
  ``a_ji``.
* ``L = D - A`` with ``D = diag(sum_j a_ij)`` the in-degree (row sums), so every row of ``L``
  sums to zero.
* ``B = diag(b_1..b_N)`` with ``b_i > 0`` iff follower i receives the leader's state.
* Ids are 1-based in the constructor and in every message; arrays and matrices are 0-based
  (row ``i - 1`` belongs to follower ``i``).

Matrices are :mod:`scipy.sparse` CSR so that graphs of 100 000 followers stay cheap; nothing
here builds a dense N x N array.  Reachability from the leader uses :mod:`networkx`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from .errors import GraphError

if TYPE_CHECKING:  # pragma: no cover
    import networkx as nx

__all__ = [
    "Topology",
    "chain",
    "complete",
    "k_nearest",
    "paper_fig2",
    "ring",
    "star",
]


def _ids_text(ids: Sequence[int], limit: int = 20) -> str:
    ids = list(ids)
    head = ", ".join(str(i) for i in ids[:limit])
    return head + (f", ... ({len(ids)} in all)" if len(ids) > limit else "")


def _as_pinning(pinning: ArrayLike | Mapping[int, float] | None, n: int) -> np.ndarray:
    if pinning is None:
        return np.zeros(n)
    if isinstance(pinning, Mapping):
        b = np.zeros(n)
        for key, gain in pinning.items():
            if isinstance(key, bool) or not isinstance(key, int | np.integer):
                raise GraphError(f"pinning: key {key!r} is not a follower id (an int in 1..{n})")
            if not 1 <= key <= n:
                raise GraphError(f"pinning: follower id {key} is out of range 1..{n}")
            b[key - 1] = float(gain)
    else:
        try:
            b = np.array(pinning, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise GraphError(
                f"pinning: expected {n} numbers b_1..b_{n} or a {{id: gain}} mapping, "
                f"got {pinning!r}"
            ) from exc
        if b.shape != (n,):
            raise GraphError(
                f"pinning: expected {n} gains b_1..b_{n} (one per follower), got {b.size}"
            )
    bad = np.flatnonzero(~np.isfinite(b) | (b < 0))
    if bad.size:
        raise GraphError(
            f"pinning: gains must be finite and >= 0; follower {bad[0] + 1} has b = {b[bad[0]]}"
        )
    return b




#: Up to this many followers reachability is a breadth-first search in Python on the CSR arrays
#: (about 10 us for paper-1's 4 followers); above it, scipy's (whose sparse-matrix set-up alone
#: costs about 0.2 ms, paid twice by every run of a sweep).
_PYTHON_BFS_MAX = 64


def _unreachable_bfs(adjacency: sp.csr_matrix, b: np.ndarray) -> list[int]:
    """:func:`_unreachable_csgraph` for small graphs: the same BFS on Python lists."""
    n = adjacency.shape[0]
    indptr = adjacency.indptr.tolist()
    senders = adjacency.indices.tolist()
    # row i of A lists whom follower i receives from; invert to "j sends to i"
    sends_to: list[list[int]] = [[] for _ in range(n)]
    for i in range(n):
        for k in range(indptr[i], indptr[i + 1]):
            sends_to[senders[k]].append(i)
    seen = [bool(x > 0) for x in b.tolist()]  # the leader reaches the pinned followers
    queue = [i for i in range(n) if seen[i]]
    while queue:
        j = queue.pop()
        for i in sends_to[j]:
            if not seen[i]:
                seen[i] = True
                queue.append(i)
    return [i + 1 for i in range(n) if not seen[i]]


def _unreachable_csgraph(adjacency: sp.csr_matrix, b: np.ndarray) -> list[int]:
    """Followers (1-based) not reachable from node 0, by BFS on the information-flow graph."""
    from scipy.sparse.csgraph import breadth_first_order

    n = adjacency.shape[0]
    a = adjacency.tocoo()
    pinned = np.flatnonzero(b > 0)
    rows = np.concatenate([a.col + 1, np.zeros(len(pinned), dtype=np.int64)])  # senders
    cols = np.concatenate([a.row + 1, pinned + 1])  # receivers
    flow = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n + 1, n + 1))
    order = breadth_first_order(flow, 0, directed=True, return_predecessors=False)
    seen = np.zeros(n + 1, dtype=bool)
    seen[order] = True
    return (np.flatnonzero(~seen[1:]) + 1).tolist()


class Topology:
    """Communication graph of N followers and the leader (node 0).

    Parameters
    ----------
    n_followers : int
        Number of followers N >= 1.
    edges : array_like of int, shape (E, 2), optional
        Follower-to-follower edges as pairs of 1-based ids.  Directed: ``(j, i)`` means j sends
        to i (``a_ij > 0``).  Undirected: ``(i, j)`` connects both ways.
    pinning : array_like, shape (N,), or mapping {id: gain}, optional
        Leader gains ``b_i >= 0``; ``b_i > 0`` iff follower i receives the leader's state.
        Default: nobody (which leaves no spanning tree).
    weights : float or array_like, shape (E,), optional
        Edge weights ``a_ij > 0`` (default 1).
    directed : bool
        Whether ``edges`` are directed.

    Raises
    ------
    GraphError
        Self-loops, ids out of range, duplicate edges, non-positive or non-finite weights,
        negative pinning gains.  The message names the offending edge.

    Examples
    --------
    >>> t = Topology(3, edges=[(1, 2), (2, 3)], pinning=[1, 0, 0])
    >>> t.lb_matrix().toarray()
    array([[ 2., -1.,  0.],
           [-1.,  2., -1.],
           [ 0., -1.,  1.]])
    >>> t.has_spanning_tree()
    True
    """

    def __init__(
        self,
        n_followers: int,
        edges: ArrayLike = (),
        pinning: ArrayLike | Mapping[int, float] | None = None,
        *,
        weights: float | ArrayLike = 1.0,
        directed: bool = False,
    ) -> None:
        if isinstance(n_followers, bool) or not isinstance(n_followers, int | np.integer):
            raise GraphError(f"n_followers: expected a positive int, got {n_followers!r}")
        n = int(n_followers)
        if n < 1:
            raise GraphError(f"n_followers: expected a positive int, got {n}")
        self._n = n
        self._directed = bool(directed)

        try:
            raw = np.asarray(edges)
            if raw.size == 0:
                raw = np.zeros((0, 2), dtype=np.int64)
            if raw.ndim != 2 or raw.shape[1] != 2:
                raise ValueError
            if not np.issubdtype(raw.dtype, np.integer):
                as_float = raw.astype(np.float64)
                if not np.all(as_float == np.round(as_float)):
                    raise ValueError
            e = raw.astype(np.int64)
        except (TypeError, ValueError) as exc:
            raise GraphError(
                f"edges: expected pairs of 1-based follower ids, shape (E, 2), got {edges!r}"
            ) from exc

        w = np.array(weights, dtype=np.float64)
        if w.ndim == 0:
            w = np.full(len(e), float(w))
        if w.shape != (len(e),):
            raise GraphError(f"weights: expected a number or {len(e)} numbers (one per edge), "
                             f"got shape {w.shape}")

        def edge_text(k: int) -> str:
            return f"edges[{k}] = ({e[k, 0]}, {e[k, 1]})"

        out = np.flatnonzero((e < 1).any(axis=1) | (e > n).any(axis=1))
        if out.size:
            raise GraphError(f"edges: {edge_text(out[0])} has an id out of range 1..{n}")
        loops = np.flatnonzero(e[:, 0] == e[:, 1])
        if loops.size:
            raise GraphError(f"edges: {edge_text(loops[0])} is a self-loop")
        badw = np.flatnonzero(~np.isfinite(w) | (w <= 0))
        if badw.size:
            raise GraphError(
                f"weights: {edge_text(badw[0])} has weight {w[badw[0]]}; expected a finite "
                "number > 0 (leave the edge out instead of giving it weight 0)"
            )
        key_pairs = e if self._directed else np.sort(e, axis=1)
        keys = (key_pairs[:, 0] - 1) * n + (key_pairs[:, 1] - 1)
        _, first, counts = np.unique(keys, return_index=True, return_counts=True)
        if np.any(counts > 1):
            dup_key = keys[first[np.argmax(counts > 1)]]
            dups = np.flatnonzero(keys == dup_key)
            kind = "directed" if self._directed else "undirected"
            raise GraphError(
                f"edges: {edge_text(dups[1])} duplicates {edge_text(dups[0])} ({kind} graph)"
            )

        self._edges = e
        self._weights = w
        self._b = _as_pinning(pinning, n)

    # ------------------------------------------------------------------ basic properties
    @property
    def n_followers(self) -> int:
        """Number of followers N."""
        return self._n

    @property
    def directed(self) -> bool:
        return self._directed

    @property
    def edges(self) -> np.ndarray:
        """Edges as given, shape (E, 2), 1-based ids (a copy)."""
        return self._edges.copy()

    @property
    def weights(self) -> np.ndarray:
        """Edge weights, shape (E,) (a copy)."""
        return self._weights.copy()

    @property
    def b(self) -> np.ndarray:
        """Leader pinning gains ``b_i``, shape (N,) (a copy)."""
        return self._b.copy()

    def __repr__(self) -> str:
        kind = "directed" if self._directed else "undirected"
        return (
            f"Topology(n_followers={self._n}, {len(self._edges)} {kind} edges, "
            f"pinned={_ids_text((np.flatnonzero(self._b > 0) + 1).tolist(), 8)})"
        )

    # ------------------------------------------------------------------ matrices
    @cached_property
    def _adjacency(self) -> sp.csr_matrix:
        e = self._edges - 1
        if self._directed:
            rows, cols, data = e[:, 1], e[:, 0], self._weights  # (j, i): i receives from j
        else:
            rows = np.concatenate([e[:, 0], e[:, 1]])
            cols = np.concatenate([e[:, 1], e[:, 0]])
            data = np.concatenate([self._weights, self._weights])
        a = sp.csr_matrix((data, (rows, cols)), shape=(self._n, self._n), dtype=np.float64)
        a.sort_indices()
        return a

    def adjacency(self) -> sp.csr_matrix:
        """Adjacency ``A`` (N, N), CSR: ``A[i-1, j-1] = a_ij`` (i receives from j)."""
        return self._adjacency.copy()

    def in_degree(self) -> np.ndarray:
        """Weighted in-degrees ``d_i = sum_j a_ij``, shape (N,)."""
        return np.asarray(self._adjacency.sum(axis=1)).reshape(-1)

    def laplacian(self) -> sp.csr_matrix:
        """Laplacian ``L = D - A`` (N, N), CSR; each row sums to zero."""
        lap = sp.diags(self.in_degree(), format="csr") - self._adjacency
        lap.sort_indices()
        return lap.tocsr()

    def pinning(self) -> sp.csr_matrix:
        """Leader pinning matrix ``B = diag(b)`` (N, N), CSR."""
        return sp.diags(self._b, format="csr")

    @cached_property
    def _lb(self) -> sp.csr_matrix:
        g = (sp.diags(self.in_degree() + self._b, format="csr") - self._adjacency).tocsr()
        g.sort_indices()
        return g

    def lb_matrix(self) -> sp.csr_matrix:
        """``G = L + B`` (N, N), CSR -- the matrix of the formation law and of ``M``."""
        return self._lb.copy()

    def is_symmetric(self) -> bool:
        """Whether ``A`` (hence ``L + B``) is symmetric, e.g. every undirected graph."""
        a = self._adjacency
        return (a != a.T).nnz == 0

    def neighbors(self, i: int) -> list[int]:
        """1-based ids of the followers that follower ``i`` receives from."""
        self._check_id(i, "i")
        a = self._adjacency
        return (a.indices[a.indptr[i - 1] : a.indptr[i]] + 1).tolist()

    def _check_id(self, i: int, name: str) -> None:
        if isinstance(i, bool) or not isinstance(i, int | np.integer) or not 1 <= i <= self._n:
            raise GraphError(f"{name}: expected a follower id in 1..{self._n}, got {i!r}")

    # ------------------------------------------------------------------ reachability
    def to_networkx(self) -> nx.DiGraph:
        """Information-flow digraph on nodes 0..N: edge ``u -> v`` when v receives from u
        (``0 -> i`` for ``b_i > 0``); edge attribute ``weight``."""
        import networkx as nx

        g = nx.DiGraph()
        g.add_nodes_from(range(self._n + 1))
        a = self._adjacency.tocoo()
        g.add_weighted_edges_from(zip((a.col + 1).tolist(), (a.row + 1).tolist(), a.data.tolist()))
        pinned = np.flatnonzero(self._b > 0)
        g.add_weighted_edges_from(zip([0] * len(pinned), (pinned + 1).tolist(),
                                      self._b[pinned].tolist()))
        return g

    @cached_property
    def _unreachable(self) -> list[int]:
        # (networkx's BFS took 0.8 ms for the 4-follower graph of paper-1, paid again by every
        # run of a sweep; scipy's 0.2 ms, a Python one on the CSR arrays 10 us.)
        if self._n <= _PYTHON_BFS_MAX:
            return _unreachable_bfs(self._adjacency, self._b)
        return _unreachable_csgraph(self._adjacency, self._b)

    def unreachable(self) -> list[int]:
        """Followers (1-based ids, ascending) that no path from the leader reaches."""
        return list(self._unreachable)

    def has_spanning_tree(self) -> bool:
        """Whether a directed spanning tree rooted at the leader exists (every follower is
        reachable from node 0 along the information flow)."""
        return not self._unreachable

    def require_spanning_tree(self) -> None:
        """Raise :class:`GraphError` naming the unreachable followers if there is no spanning
        tree rooted at the leader."""
        bad = self._unreachable
        if bad:
            hint = "" if np.any(self._b > 0) else " (no follower is pinned to the leader: b = 0)"
            raise GraphError(
                "graph: no spanning tree rooted at the leader; the leader cannot reach "
                f"follower{'s' if len(bad) > 1 else ''} {_ids_text(bad)}{hint}",
                unreachable=bad,
            )

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_adjacency(
        cls, adjacency: ArrayLike | sp.spmatrix, pinning: ArrayLike | Mapping[int, float]
    ) -> Topology:
        """Build from an adjacency matrix and the pinning gains.

        Parameters
        ----------
        adjacency : array_like or scipy.sparse matrix, shape (N, N)
            ``adjacency[i, j] = a_ij >= 0``: row i receives from column j (0-based indices).
            A symmetric matrix gives an undirected topology.
        pinning : array_like, shape (N,), or mapping {id: gain}
            Leader gains ``b_i >= 0``.
        """
        try:
            a = sp.coo_matrix(adjacency, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise GraphError(f"adjacency: expected an (N, N) matrix, got {adjacency!r}") from exc
        if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] < 1:
            raise GraphError(f"adjacency: expected a square (N, N) matrix, got shape {a.shape}")
        a.sum_duplicates()
        if not np.all(np.isfinite(a.data)) or np.any(a.data < 0):
            k = np.flatnonzero(~np.isfinite(a.data) | (a.data < 0))[0]
            raise GraphError(
                f"adjacency: entry [{a.row[k]}, {a.col[k]}] (0-based) is {a.data[k]}; "
                "expected finite weights >= 0"
            )
        diag = np.flatnonzero((a.row == a.col) & (a.data != 0))
        if diag.size:
            k = diag[0]
            raise GraphError(
                f"adjacency: diagonal entry [{a.row[k]}, {a.col[k]}] is {a.data[k]}; "
                f"follower {a.row[k] + 1} cannot receive from itself"
            )
        n = a.shape[0]
        csr = a.tocsr()
        csr.eliminate_zeros()
        if (csr != csr.T).nnz == 0:
            upper = sp.triu(csr, k=1).tocoo()
            return cls(n, np.column_stack([upper.row + 1, upper.col + 1]), pinning,
                       weights=upper.data)
        c = csr.tocoo()
        directed_edges = np.column_stack([c.col + 1, c.row + 1])  # (j, i): j sends to i
        return cls(n, directed_edges, pinning, weights=c.data, directed=True)

    #: Alias of :meth:`from_adjacency` (the scenario loader's name).
    from_matrices = from_adjacency


# ---------------------------------------------------------------------- builders
def _pin(n: int, pinned: int | Sequence[int] | str, gain: float) -> np.ndarray:
    if isinstance(pinned, str):
        if pinned != "all":
            raise GraphError(f"pinned: expected follower ids or 'all', got {pinned!r}")
        ids = list(range(1, n + 1))
    elif isinstance(pinned, int | np.integer):
        ids = [int(pinned)]
    else:
        ids = [int(i) for i in pinned]
    return _as_pinning({i: gain for i in ids}, n)


def chain(
    n: int, *, pinned: int | Sequence[int] | str = 1, gain: float = 1.0, weight: float = 1.0,
    directed: bool = False,
) -> Topology:
    """Path ``1 - 2 - ... - n`` (directed: ``1 -> 2 -> ... -> n``), leader pinned to
    ``pinned`` (default follower 1) with gain ``gain``."""
    e = np.column_stack([np.arange(1, n), np.arange(2, n + 1)]) if n > 1 else ()
    return Topology(n, e, _pin(n, pinned, gain), weights=weight, directed=directed)


def ring(
    n: int, *, pinned: int | Sequence[int] | str = 1, gain: float = 1.0, weight: float = 1.0,
    directed: bool = False,
) -> Topology:
    """Cycle ``1 - 2 - ... - n - 1`` (directed: each i sends to i+1, n sends to 1)."""
    if n < 3:
        raise GraphError(f"n: a ring needs at least 3 followers, got {n}")
    src = np.arange(1, n + 1)
    e = np.column_stack([src, src % n + 1])
    return Topology(n, e, _pin(n, pinned, gain), weights=weight, directed=directed)


def star(
    n: int, *, hub: int = 0, gain: float = 1.0, weight: float = 1.0, directed: bool = False
) -> Topology:
    """Star.  ``hub=0`` (default): the leader talks to every follower and followers not to each
    other (``L = 0``, ``B = gain * I``).  ``hub=h`` in 1..n: follower h is pinned and linked to
    every other follower (directed: h sends to them)."""
    if hub == 0:
        return Topology(n, (), np.full(n, float(gain)))
    others = [i for i in range(1, n + 1) if i != hub]
    if not 1 <= hub <= n:
        raise GraphError(f"hub: expected 0 (the leader) or a follower id in 1..{n}, got {hub}")
    e = np.column_stack([np.full(len(others), hub), others]) if others else ()
    return Topology(n, e, _pin(n, hub, gain), weights=weight, directed=directed)


def complete(
    n: int, *, pinned: int | Sequence[int] | str = 1, gain: float = 1.0, weight: float = 1.0
) -> Topology:
    """Every pair of followers linked (undirected); ``n (n - 1) / 2`` edges."""
    i, j = np.triu_indices(n, k=1)
    return Topology(n, np.column_stack([i + 1, j + 1]), _pin(n, pinned, gain), weights=weight)


def k_nearest(
    positions: ArrayLike, k: int, *, pinned: int | Sequence[int] | str = 1, gain: float = 1.0,
    weight: float = 1.0, directed: bool = False,
) -> Topology:
    """Each follower receives from its ``k`` nearest followers (Euclidean distance).

    Parameters
    ----------
    positions : array_like, shape (N, 2)
        Follower positions (m) used only to pick neighbours.
    k : int
        Neighbours per follower, 1 <= k < N.
    directed : bool
        True: follower i receives exactly from its k nearest.  False (default): the union made
        symmetric (i and j linked when either is among the other's k nearest).
    """
    from scipy.spatial import cKDTree

    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or not np.all(np.isfinite(p)):
        raise GraphError(f"positions: expected finite (N, 2) coordinates, got shape {p.shape}")
    n = p.shape[0]
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 1 <= k < n:
        raise GraphError(f"k: expected an int in 1..{n - 1} (N = {n} followers), got {k!r}")
    _, idx = cKDTree(p).query(p, k=k + 1)
    receivers = np.repeat(np.arange(n), k)
    senders = idx[:, 1:].reshape(-1)
    # cKDTree may list the point itself later than first when points coincide
    self_hit = senders == receivers
    if np.any(self_hit):
        _, idx = cKDTree(p).query(p, k=k + 2)
        rows = []
        for i in range(n):
            rows.append([j for j in idx[i] if j != i][:k])
        senders = np.asarray(rows).reshape(-1)
    if directed:
        e = np.column_stack([senders + 1, receivers + 1])
    else:
        pairs = np.unique(np.sort(np.column_stack([senders, receivers]), axis=1), axis=0)
        e = pairs + 1
    return Topology(n, e, _pin(n, pinned, gain), weights=weight, directed=directed)


def paper_fig2() -> Topology:
    """The paper's Fig. 2 graph as we read it (PAPER_NOTES section 8): the leader sends to
    followers 1 and 2 (``b = [1, 1, 0, 0]``); undirected follower edges 1-2, 1-3, 2-4, 3-4."""
    return Topology(4, [(1, 2), (1, 3), (2, 4), (3, 4)], [1.0, 1.0, 0.0, 0.0])
