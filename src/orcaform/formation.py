"""Formation shapes, formation schedules and the consensus formation controller.

Offsets ``H`` (n, d) (m) are the desired positions of followers 1..n relative to the leader,
in the plane (``d = 2``) or in space (``d = 3``: the consensus law and its stability do not
depend on the dimension, ``M (x) I_d``).  Every function here takes either; the builders below
make planar offsets, :func:`cube` and :func:`pad` make 3-D ones.
The controller is the paper's eq. (3), corrected (docs/formation.md, PAPER_NOTES section 3)::

    u_i = - sum_j a_ij [ k1 ((P_i - H_i) - (P_j - H_j)) + k2 (V_i - V_j) ]
          - b_i [ k1 (P_i - P_L - H_i) + k2 (V_i - V_L) ] + dV_L/dt

which, stacked, is ``u = -k1 (L+B) e_P - k2 (L+B) e_V + 1 (x) dV_L/dt`` with
``e_P = P - 1 (x) P_L - H`` and ``e_V = V - 1 (x) V_L`` (the rows of L sum to zero).  The
kernel evaluates the neighbour-difference form row by row over the CSR adjacency, so agent i
reads only the states of the followers it receives from (and the leader's if ``b_i > 0``);
the feed-forward ``dV_L/dt`` goes to every follower, as in the paper.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit, prange
from numpy.typing import ArrayLike

from .config import KERNEL_FLAGS, PARALLEL_FLAGS
from .errors import InputError
from .graph import Topology

__all__ = [
    "ConsensusController",
    "FormationPhase",
    "FormationSchedule",
    "as_offsets",
    "circle",
    "cube",
    "grid",
    "line",
    "optimal_assignment",
    "pad",
    "permute",
    "square",
    "tracking_errors",
    "wedge",
]


# --------------------------------------------------------------------------- offsets
def as_offsets(
    offsets: ArrayLike, n: int | None = None, name: str = "offsets", dim: int | None = None
) -> np.ndarray:
    """Validate and copy an offset set.

    Parameters
    ----------
    offsets : array_like, shape (n, d), d = 2 or 3
        Desired positions (m) of followers 1..n relative to the leader.
    n : int, optional
        Required number of followers.
    name : str
        Argument name used in error messages.
    dim : int, optional
        Required dimension (2 or 3).

    Returns
    -------
    ndarray, shape (n, d), float64, C-contiguous (a new array)
    """
    what = "[x, y] or [x, y, z]" if dim is None else ("[x, y]" if dim == 2 else "[x, y, z]")
    try:
        h = np.array(offsets, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: expected an (n, d) list of {what} offsets, got {offsets!r}") \
            from exc
    if h.ndim != 2 or h.shape[1] not in (2, 3) or h.shape[0] < 1 or \
            (dim is not None and h.shape[1] != dim):
        raise InputError(f"{name}: expected an (n, {dim or 'd'}) list of {what} offsets, got "
                         f"shape {h.shape}")
    if n is not None and h.shape[0] != n:
        raise InputError(
            f"{name}: expected {n} offsets (one per follower), got {h.shape[0]}"
        )
    if not np.all(np.isfinite(h)):
        row = int(np.flatnonzero(~np.isfinite(h).all(axis=1))[0])
        raise InputError(f"{name}: offset of follower {row + 1} is not finite: {h[row].tolist()}")
    return np.ascontiguousarray(h)


def _count(value: Any, name: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise InputError(f"{name}: expected an int >= {minimum}, got {value!r}")
    return int(value)


def _positive(value: Any, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: expected a number > 0, got {value!r}") from exc
    if isinstance(value, bool) or not math.isfinite(x) or x <= 0:
        raise InputError(f"{name}: expected a finite number > 0, got {value!r}")
    return x


def grid(rows: int, cols: int, spacing: float) -> np.ndarray:
    """``rows x cols`` grid centred on the leader, row-major from the lower left.

    Returns offsets (rows*cols, 2) (m): follower ``r*cols + c + 1`` sits at
    ``((c - (cols-1)/2) spacing, (r - (rows-1)/2) spacing)``.
    """
    rows, cols = _count(rows, "rows"), _count(cols, "cols")
    spacing = _positive(spacing, "spacing")
    r, c = np.divmod(np.arange(rows * cols), cols)
    return np.column_stack([(c - (cols - 1) / 2) * spacing, (r - (rows - 1) / 2) * spacing])


def square(side: float = 10.0) -> np.ndarray:
    """The paper's square: offsets (4, 2) (m) ``(-s/2,-s/2), (s/2,-s/2), (-s/2,s/2),
    (s/2,s/2)`` for followers 1..4 (side 10 gives H1 = (-5,-5) ... H4 = (5,5)).

    >>> square(10.0).tolist()
    [[-5.0, -5.0], [5.0, -5.0], [-5.0, 5.0], [5.0, 5.0]]
    """
    return grid(2, 2, _positive(side, "side"))


def line(n: int, spacing: float, angle: float = 0.0) -> np.ndarray:
    """``n`` followers evenly spaced along direction ``angle`` (rad from +x), centred on the
    leader; follower 1 at the ``-angle`` end.  ``angle = 0`` with an x-moving leader gives a
    column; ``angle = pi/2`` a line abreast.  Returns (n, 2) (m)."""
    n, spacing = _count(n, "n"), _positive(spacing, "spacing")
    s = (np.arange(n) - (n - 1) / 2) * spacing
    return np.column_stack([s * math.cos(angle), s * math.sin(angle)])


def wedge(
    n: int, spacing: float, half_angle: float = math.pi / 4, heading: float = 0.0
) -> np.ndarray:
    """V formation with follower 1 at the apex (on the leader) pointing along ``heading``
    (rad from +x).  Followers 2, 4, 6, ... form the left arm and 3, 5, 7, ... the right arm,
    ``spacing`` (m) apart along arms that open ``half_angle`` (rad, in (0, pi/2]) from the
    backward direction.  Returns (n, 2) (m); subtract the mean to centre it."""
    n, spacing = _count(n, "n"), _positive(spacing, "spacing")
    if not 0 < half_angle <= math.pi / 2:
        raise InputError(f"half_angle: expected a value in (0, pi/2] rad, got {half_angle!r}")
    k = np.arange(n)
    rank = (k + 1) // 2
    side = np.where(k % 2 == 1, 1.0, -1.0)  # +1 left arm, -1 right arm
    side[0] = 0.0
    # in the heading frame: x forward, y left
    x = -rank * spacing * math.cos(half_angle)
    y = side * rank * spacing * math.sin(half_angle)
    c, s = math.cos(heading), math.sin(heading)
    return np.column_stack([c * x - s * y, s * x + c * y])


def circle(n: int, radius: float, phase: float = 0.0) -> np.ndarray:
    """``n`` followers on a circle of ``radius`` (m) about the leader, follower k at angle
    ``phase + 2 pi (k-1)/n`` (rad, counter-clockwise).  Returns (n, 2) (m)."""
    n, radius = _count(n, "n"), _positive(radius, "radius")
    a = phase + 2.0 * math.pi * np.arange(n) / n
    return np.column_stack([radius * np.cos(a), radius * np.sin(a)])


def cube(side: float = 10.0) -> np.ndarray:
    """Eight followers on the vertices of a cube of edge ``side`` (m) centred on the leader.

    Follower ``k + 1`` (``k = 0..7``) sits at ``(+-s/2, +-s/2, +-s/2)`` with the signs from the
    bits of ``k`` (bit 0: x, bit 1: y, bit 2: z), so followers 1..4 are :func:`square` at
    ``z = -s/2`` and 5..8 the same square at ``z = +s/2``.  The diagonally opposite vertex of
    follower ``i`` is follower ``9 - i``: ``permute(cube(s), [8, 7, ..., 1])`` sends everyone
    through the centre at once.  Returns (8, 3) (m).

    >>> cube(10.0)[[0, 7]].tolist()
    [[-5.0, -5.0, -5.0], [5.0, 5.0, 5.0]]
    """
    half = 0.5 * _positive(side, "side")
    k = np.arange(8)
    return np.column_stack([np.where((k >> b) & 1, half, -half) for b in range(3)])


def pad(offsets: ArrayLike, z: float = 0.0) -> np.ndarray:
    """Planar offsets (n, 2) lifted to space: (n, 3) with the given constant ``z`` (m)."""
    h = as_offsets(offsets, dim=2)
    return np.column_stack([h, np.full(h.shape[0], float(z))])


def permute(offsets: ArrayLike, order: Sequence[int]) -> np.ndarray:
    """Reassign slots: follower i takes the slot of follower ``order[i-1]`` (1-based ids).

    The paper's swap (1 <-> 4, 2 <-> 3) is ``permute(H, [4, 3, 2, 1])``.
    """
    h = as_offsets(offsets)
    n = h.shape[0]
    idx = np.asarray(order)
    if idx.shape != (n,) or not np.issubdtype(idx.dtype, np.integer) or \
            sorted(idx.tolist()) != list(range(1, n + 1)):
        raise InputError(f"order: expected a permutation of the ids 1..{n}, got {order!r}")
    return h[idx - 1].copy()


def optimal_assignment(relative_positions: ArrayLike, offsets: ArrayLike) -> np.ndarray:
    """Assign followers to slots so that the sum of squared distances is least.

    Parameters
    ----------
    relative_positions : array_like, shape (N, 2)
        Follower positions relative to the leader, ``P_i - P_L`` (m).
    offsets : array_like, shape (N, 2)
        The slots ``H`` of the new formation (m).

    Returns
    -------
    ndarray, shape (N, 2)
        The slots reordered: row i is the slot follower i takes.  Among assignments of equal
        cost the one keeping the given order wins (ties broken toward ``offsets`` as given), so
        a formation that already fits keeps its order.

    Notes
    -----
    Squared distances make the straight-line paths of an optimal assignment cross no more
    than needed (two crossing paths can be uncrossed at lower cost, by the triangle
    inequality), which is why this option avoids the jams of crossing swaps.  Solved by
    ``scipy.optimize.linear_sum_assignment`` (O(N^3)); it runs once per formation change.

    Examples
    --------
    >>> import numpy as np
    >>> h = np.array([[-5.0, -5.0], [5.0, -5.0], [-5.0, 5.0], [5.0, 5.0]])
    >>> optimal_assignment(h, h[::-1]).tolist() == h.tolist()   # the diagonal swap undone
    True
    """
    from scipy.optimize import linear_sum_assignment

    p = as_offsets(relative_positions, name="relative_positions")
    h = as_offsets(offsets, p.shape[0])
    diff = p[:, None, :] - h[None, :, :]
    cost = np.einsum("ijk,ijk->ij", diff, diff)
    # prefer the given slot on (near-)ties: a tiny bonus on the diagonal, far below any
    # real cost difference between assignments (relative 1e-12 of the total)
    cost[np.diag_indices_from(cost)] -= 1e-12 * max(float(cost.max()), 1.0)
    rows, cols = linear_sum_assignment(cost)
    return h[cols[np.argsort(rows)]].copy()


# --------------------------------------------------------------------------- schedules
@dataclass(frozen=True)
class FormationPhase:
    """One constant-offset interval ``[start, end)`` of a schedule (s); ``offsets`` (n, d)."""

    index: int
    start: float
    end: float
    offsets: np.ndarray


class FormationSchedule:
    """Offsets that change at given times (the paper's slot swap at t = 100 s).

    Parameters
    ----------
    offsets : array_like, shape (n, d), d = 2 or 3
        Offsets from t = 0 (and before) until the first change.
    changes : iterable of (time, offsets)
        Change times (s, finite, > 0, strictly increasing) and the new (n, d) offsets, which
        apply from that time on (right-continuous: at exactly ``time`` the new offsets hold).
        Items may also be mappings with keys ``time`` and ``offsets``.

    Examples
    --------
    >>> h = square(10.0)
    >>> s = FormationSchedule(h, changes=[(100.0, permute(h, [4, 3, 2, 1]))])
    >>> s.offsets_at(99.9)[0].tolist(), s.offsets_at(100.0)[0].tolist()
    ([-5.0, -5.0], [5.0, 5.0])
    """

    def __init__(
        self,
        offsets: ArrayLike,
        changes: Iterable[tuple[float, ArrayLike] | Mapping[str, Any]] = (),
    ) -> None:
        first = as_offsets(offsets)
        n = first.shape[0]
        times: list[float] = []
        sets = [first]
        for k, item in enumerate(changes):
            if isinstance(item, Mapping):
                extra = set(item) - {"time", "offsets"}
                if extra or not {"time", "offsets"} <= set(item):
                    raise InputError(
                        f"changes[{k}]: expected keys 'time' and 'offsets', got {sorted(item)}"
                    )
                t, h = item["time"], item["offsets"]
            else:
                try:
                    t, h = item
                except (TypeError, ValueError) as exc:
                    raise InputError(
                        f"changes[{k}]: expected a (time, offsets) pair, got {item!r}"
                    ) from exc
            try:
                tf = float(t)
            except (TypeError, ValueError) as exc:
                raise InputError(f"changes[{k}].time: expected a number, got {t!r}") from exc
            if not math.isfinite(tf) or tf <= 0:
                raise InputError(f"changes[{k}].time: expected a finite time > 0 s, got {t!r}")
            if times and tf <= times[-1]:
                raise InputError(
                    f"changes[{k}].time: change times must increase strictly; {tf} follows "
                    f"{times[-1]}"
                )
            times.append(tf)
            sets.append(as_offsets(h, n, name=f"changes[{k}].offsets", dim=first.shape[1]))
        self._times = np.array(times, dtype=np.float64)
        self._sets = sets
        self._stack = np.stack(sets)

    @property
    def n(self) -> int:
        """Number of followers."""
        return self._sets[0].shape[0]

    @property
    def dim(self) -> int:
        """Dimension of the offsets (2 or 3)."""
        return int(self._sets[0].shape[1])

    @property
    def offsets(self) -> np.ndarray:
        """The initial offsets (n, d) (a copy)."""
        return self._sets[0].copy()

    @property
    def change_times(self) -> np.ndarray:
        """Times (s) of the changes, shape (K,)."""
        return self._times.copy()

    def index_at(self, t: float | ArrayLike) -> int | np.ndarray:
        """Phase index in force at ``t`` (0 before the first change)."""
        tt = np.asarray(t, dtype=np.float64)
        idx = np.searchsorted(self._times, tt, side="right")
        return int(idx) if tt.ndim == 0 else idx

    def offsets_at(self, t: float | ArrayLike) -> np.ndarray:
        """Offsets in force at ``t`` (s): (n, d) for a scalar, (T, n, d) for ``t`` (T,)."""
        tt = np.asarray(t, dtype=np.float64)
        if tt.ndim > 1 or not np.all(np.isfinite(tt)):
            raise InputError(f"t: expected a finite scalar or (T,) array, got {t!r}")
        idx = np.searchsorted(self._times, tt, side="right")
        return self._stack[idx].copy()

    def phases(self) -> list[FormationPhase]:
        """The constant-offset intervals: the first starts at 0 s, the last ends at inf."""
        bounds = [0.0, *self._times.tolist(), math.inf]
        return [
            FormationPhase(k, bounds[k], bounds[k + 1], self._sets[k].copy())
            for k in range(len(self._sets))
        ]

    def __repr__(self) -> str:
        return f"FormationSchedule(n={self.n}, changes at {self._times.tolist()} s)"


# --------------------------------------------------------------------------- kernels
@njit(**KERNEL_FLAGS)
def consensus_row(i, indptr, indices, a, b, P, V, H, k1, k2, pl, vl, al, out):
    """Eq. (3) for follower ``i`` (0-based) into ``out[i]``: only i's CSR row is read.

    Dimension-generic (``P.shape[1]`` is 2 or 3): each component is summed on its own in the
    same order as the 2-D form ``sx, sy`` it replaced, so 2-D results are unchanged bit for
    bit (tests/test_formation_3d.py keeps the old 2-D kernel as a reference)."""
    for c in range(P.shape[1]):
        pic = P[i, c] - H[i, c]
        vic = V[i, c]
        s = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            s += a[k] * (k1 * (pic - (P[j, c] - H[j, c])) + k2 * (vic - V[j, c]))
        bi = b[i]
        if bi != 0.0:
            s += bi * (k1 * (pic - pl[c]) + k2 * (vic - vl[c]))
        out[i, c] = al[c] - s


@njit(**KERNEL_FLAGS)
def consensus_serial(indptr, indices, a, b, P, V, H, k1, k2, pl, vl, al, out):
    """Serial driver: every follower, one after the other (small n)."""
    for i in range(P.shape[0]):
        consensus_row(i, indptr, indices, a, b, P, V, H, k1, k2, pl, vl, al, out)


@njit(**PARALLEL_FLAGS)
def consensus_parallel(indptr, indices, a, b, P, V, H, k1, k2, pl, vl, al, out):
    """Parallel driver over followers (rows are independent)."""
    for i in prange(P.shape[0]):
        consensus_row(i, indptr, indices, a, b, P, V, H, k1, k2, pl, vl, al, out)


#: follower count from which the controller uses the ``prange`` driver
PARALLEL_MIN_FOLLOWERS = 20_000


def _state(x: ArrayLike, n: int, name: str, d: int | None = None) -> np.ndarray:
    """``x`` as a C-contiguous float64 (n, d) array; ``d=None`` accepts 2 or 3."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] != n or arr.shape[1] not in (2, 3) or \
            (d is not None and arr.shape[1] != d):
        raise InputError(f"{name}: expected shape ({n}, {d or '2 or 3'}) (one row per "
                         f"follower), got {arr.shape}")
    return np.ascontiguousarray(arr)


def _leader_vec(x: ArrayLike | None, name: str, d: int = 2) -> np.ndarray:
    if x is None:
        return np.zeros(d)
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != (d,):
        what = "a 2-vector (x, y)" if d == 2 else "a 3-vector (x, y, z)"
        raise InputError(f"{name}: expected {what}, got shape {arr.shape}")
    return np.ascontiguousarray(arr)


def tracking_errors(
    P: ArrayLike, V: ArrayLike, H: ArrayLike, leader_pos: ArrayLike, leader_vel: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Formation tracking errors ``e_P = P - P_L - H`` and ``e_V = V - V_L``, each (n, d)."""
    p = np.asarray(P, dtype=np.float64)
    n = p.shape[0] if p.ndim == 2 else -1
    p = _state(p, n, "P")
    d = p.shape[1]
    return (
        p - _leader_vec(leader_pos, "leader_pos", d) - _state(H, n, "H", d),
        _state(V, n, "V", d) - _leader_vec(leader_vel, "leader_vel", d),
    )


# --------------------------------------------------------------------------- controller
class ConsensusController:
    """The leader-follower consensus formation law (corrected eq. 3).

    Parameters
    ----------
    topology : Topology
        Communication graph (N followers, leader 0).
    k1, k2 : float
        Position and velocity gains, both > 0 (1/s^2 and 1/s).
    require_spanning_tree : bool
        Raise :class:`~orcaform.errors.GraphError` (naming the unreachable followers) when
        the leader cannot reach every follower.  Default True.

    Examples
    --------
    >>> from orcaform.graph import paper_fig2
    >>> ctl = ConsensusController(paper_fig2(), 1.5, 3.5)
    >>> H = square(10.0)
    >>> u = ctl.acceleration(H, np.zeros((4, 2)), H, [0, 0], [0, 0], [0, 0])
    >>> bool(np.all(u == 0))
    True
    """

    def __init__(
        self, topology: Topology, k1: float, k2: float, *, require_spanning_tree: bool = True
    ) -> None:
        if not isinstance(topology, Topology):
            raise InputError(
                f"topology: expected an orcaform.graph.Topology, got {type(topology).__name__}"
            )
        for name, k in (("k1", k1), ("k2", k2)):
            if isinstance(k, bool) or not isinstance(k, int | float | np.floating | np.integer) \
                    or not math.isfinite(k) or k <= 0:
                raise InputError(
                    f"{name}: formation gains must be finite numbers > 0 (Lemma 2 needs "
                    f"k1, k2 > 0), got {k!r}"
                )
        if require_spanning_tree:
            topology.require_spanning_tree()
        self.topology = topology
        self.k1 = float(k1)
        self.k2 = float(k2)
        a = topology.adjacency()
        self._indptr = a.indptr.astype(np.int64)
        self._indices = a.indices.astype(np.int64)
        self._a = a.data.astype(np.float64)
        self._b = topology.b
        self._n = topology.n_followers

    @property
    def n_followers(self) -> int:
        return self._n

    def acceleration(
        self,
        P: ArrayLike,
        V: ArrayLike,
        H: ArrayLike,
        leader_pos: ArrayLike,
        leader_vel: ArrayLike,
        leader_acc: ArrayLike | None = None,
        *,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Control input ``u`` of every follower.

        Parameters
        ----------
        P, V : array_like, shape (N, d), d = 2 or 3
            Follower positions (m) and velocities (m/s).
        H : array_like, shape (N, d)
            Offsets (m) in force.
        leader_pos, leader_vel, leader_acc : array_like, shape (d,)
            Leader state (m, m/s, m/s^2); ``leader_acc=None`` means zero.
        out : ndarray, shape (N, d), float64, optional
            Write the result here (no allocation).

        Returns
        -------
        u : ndarray, shape (N, d)
            Accelerations (m/s^2).
        """
        n = self._n
        p = _state(P, n, "P")
        d = p.shape[1]
        v, h = _state(V, n, "V", d), _state(H, n, "H", d)
        pl = _leader_vec(leader_pos, "leader_pos", d)
        vl = _leader_vec(leader_vel, "leader_vel", d)
        al = _leader_vec(leader_acc, "leader_acc", d)
        if out is None:
            out = np.empty((n, d))
        elif out.shape != (n, d) or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise InputError(f"out: expected a C-contiguous float64 array of shape ({n}, {d})")
        driver = consensus_parallel if n >= PARALLEL_MIN_FOLLOWERS else consensus_serial
        driver(self._indptr, self._indices, self._a, self._b, p, v, h, self.k1, self.k2,
               pl, vl, al, out)
        return out

    def kernel_args(self) -> tuple:
        """``(indptr, indices, a, b, k1, k2)``: the graph (CSR adjacency, pinning gains) and
        the gains in the argument order of :func:`consensus_serial`, for compiled loops."""
        return (self._indptr, self._indices, self._a, self._b, self.k1, self.k2)

    def acceleration_stacked(
        self,
        P: ArrayLike,
        V: ArrayLike,
        H: ArrayLike,
        leader_pos: ArrayLike,
        leader_vel: ArrayLike,
        leader_acc: ArrayLike | None = None,
    ) -> np.ndarray:
        """The same law in stacked matrix form, ``-k1 G e_P - k2 G e_V + 1 (x) dV_L/dt`` with
        ``G = L + B`` sparse; equal to :meth:`acceleration` up to rounding.  (N, d)."""
        e_p, e_v = tracking_errors(P, V, H, leader_pos, leader_vel)
        g = self.topology.lb_matrix()
        al = _leader_vec(leader_acc, "leader_acc", e_p.shape[1])
        return al - g @ (self.k1 * e_p + self.k2 * e_v)

    def __repr__(self) -> str:
        return f"ConsensusController({self.topology!r}, k1={self.k1}, k2={self.k2})"
