"""Stability tools for the consensus formation law (Lemmas 1-2 and the Theorem of the paper).

Notation: ``G = L + B`` (N, N); the error state is ``e = [e_P; e_V]`` with ``e_P``, ``e_V`` the
(N, d) tracking errors flattened row-major (``e_P.ravel()``: x1, y1, x2, y2, ... in the plane,
x1, y1, z1, ... in space).  The dimension only enters as ``(x) I_d`` (keyword ``dim``, default
2; 3 for 3-D runs): it duplicates eigenvalues, so every verdict (Hurwitz, decay rate, dt bound)
is the same in 2-D and 3-D; only the sizes of ``M``, ``A_d`` and ``P`` change.

* Continuous error dynamics ``de/dt = M e`` with ``M = M0 (x) I_2`` and the compact
  ``M0 = [[0, I_N], [-k1 G, -k2 G]]`` (2N, 2N); ``(x) I_2`` only duplicates eigenvalues.
* Each eigenvalue ``lam`` of ``G`` gives the two eigenvalues of ``M0`` that solve
  ``s^2 + k2 lam s + k1 lam = 0``; this module computes eigenvalues that way (exact, and
  free of the Jordan block ``M0`` has when ``lam = 0``).
* The simulator's discrete update (avoidance off, no speed clamp) is semi-implicit Euler,
  ``V+ = V + u dt``, ``P+ = P + V+ dt``, so the error evolves by ``A_d`` (see
  :func:`discrete_matrix`); per ``lam`` its 2 x 2 block has characteristic polynomial
  ``z^2 - (2 - k2 lam dt - k1 lam dt^2) z + (1 - k2 lam dt)``.

For real ``lam > 0`` the discrete update is stable iff ``dt < 4 / (k2 lam + sqrt(k2^2 lam^2 +
4 k1 lam))``; complex ``lam`` (directed graphs) are handled exactly with the Schur-Cohn test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from numpy.polynomial import polynomial as npoly
from numpy.typing import ArrayLike

from ._checks import finite_number as _gain
from .errors import InputError
from .graph import Topology

__all__ = [
    "SCHEMES",
    "SaturationRegion",
    "StabilityReport",
    "decay_rate",
    "discrete_matrix",
    "dt_bound",
    "eigenvalues",
    "is_hurwitz",
    "lb_eigenvalues",
    "lyapunov",
    "max_stable_dt",
    "saturation_region",
    "spectral_radius",
    "stability_report",
    "system_matrix",
]

#: the discrete schemes :func:`max_stable_dt` knows: the simulator's semi-implicit Euler
#: (position uses the new velocity) and forward Euler ``e+ = (I + dt M) e``
SCHEMES = ("semi_implicit", "explicit")

GraphLike = Topology | sp.spmatrix | sp.sparray | np.ndarray


def _lb(g: GraphLike | ArrayLike) -> sp.csr_matrix:
    """``L + B`` from a Topology or an (N, N) matrix, as CSR float64."""
    if isinstance(g, Topology):
        return g.lb_matrix()
    m = sp.csr_matrix(g, dtype=np.float64)
    if m.ndim != 2 or m.shape[0] != m.shape[1]:
        raise InputError(f"G: expected a square (N, N) matrix L + B, got shape {m.shape}")
    if not np.all(np.isfinite(m.data)):
        raise InputError("G: L + B has non-finite entries")
    return m


def _dim(value: Any) -> int:
    if isinstance(value, bool) or value not in (2, 3):
        raise InputError(f"dim: expected 2 (planar) or 3 (spatial), got {value!r}")
    return int(value)


def _dt(value: Any) -> float:
    x = _gain(value, "dt")
    if x <= 0:
        raise InputError(f"dt: expected a time step > 0 s, got {value!r}")
    return x


def _is_symmetric(m: sp.csr_matrix) -> bool:
    return (abs(m - m.T) > 0).nnz == 0


# --------------------------------------------------------------------------- matrices
def system_matrix(
    G: GraphLike, k1: float, k2: float, *, compact: bool = False, sparse: bool = False,
    dim: int = 2,
) -> np.ndarray | sp.csr_matrix:
    """The error-dynamics matrix ``M`` of ``de/dt = M e``.

    Parameters
    ----------
    G : Topology or (N, N) matrix
        The graph, or ``L + B`` itself.
    k1, k2 : float
        Formation gains.
    compact : bool
        Return ``M0 = [[0, I], [-k1 G, -k2 G]]`` (2N, 2N) instead of ``M = M0 (x) I_d``
        (2dN, 2dN).
    sparse : bool
        Return a CSR matrix instead of a dense array.
    dim : {2, 3}
        Dimension ``d`` of the agents' space.
    """
    dim = _dim(dim)
    g = _lb(G)
    k1, k2 = _gain(k1, "k1"), _gain(k2, "k2")
    n = g.shape[0]
    m0 = sp.bmat([[None, sp.identity(n)], [-k1 * g, -k2 * g]], format="csr")
    if n and m0.shape != (2 * n, 2 * n):  # bmat drops an all-empty block row/col
        m0.resize((2 * n, 2 * n))
    m = m0 if compact else sp.kron(m0, sp.identity(dim), format="csr")
    return m.tocsr() if sparse else m.toarray()


def discrete_matrix(
    G: GraphLike, k1: float, k2: float, dt: float, *, compact: bool = False, dim: int = 2
) -> np.ndarray:
    """One step of the simulator's update acting on the error, ``e_{k+1} = A_d e_k``.

    With ``V+ = V + u dt`` then ``P+ = P + V+ dt`` and a constant-velocity leader::

        A_d = [[I - dt^2 k1 G,  dt I - dt^2 k2 G],
               [  - dt k1 G,     I - dt k2 G    ]]

    (``e_V+ = e_V - dt G (k1 e_P + k2 e_V)``, ``e_P+ = e_P + dt e_V+``).  Dense, (2N, 2N) with
    ``compact`` else (2dN, 2dN) (``(x) I_d``, ``d = dim``).
    """
    dim = _dim(dim)
    g = _lb(G).toarray()
    k1, k2, dt = _gain(k1, "k1"), _gain(k2, "k2"), _dt(dt)
    eye = np.eye(g.shape[0])
    a = np.block([
        [eye - dt * dt * k1 * g, dt * eye - dt * dt * k2 * g],
        [-dt * k1 * g, eye - dt * k2 * g],
    ])
    return a if compact else np.kron(a, np.eye(dim))


# --------------------------------------------------------------------------- spectra
def lb_eigenvalues(G: GraphLike) -> np.ndarray:
    """Eigenvalues of ``L + B`` (N,), complex, sorted by real part then imaginary part.

    Dense; meant for N up to a few thousand.  Eigenvalues within ``1e-10 |G|_inf`` of zero
    are returned as exactly 0: a dense solver cannot resolve them, and the zero eigenvalue
    that exists iff there is no spanning tree (Lemma 1) would otherwise come back as
    ``+-1e-16`` noise and make the ``dt`` bound and the decay rate look positive."""
    g = _lb(G)
    if _is_symmetric(g):
        lam = sla.eigvalsh(g.toarray()).astype(np.complex128)
    else:
        lam = sla.eigvals(g.toarray())
    scale = max(1.0, float(abs(g).sum(axis=1).max())) if g.shape[0] else 1.0
    lam[np.abs(lam) <= 1e-10 * scale] = 0.0
    return lam[np.lexsort((lam.imag, lam.real))]


def _roots(lam: np.ndarray, k1: float, k2: float) -> tuple[np.ndarray, np.ndarray]:
    """Both roots of ``s^2 + k2 lam s + k1 lam = 0`` per ``lam`` (no cancellation)."""
    lam = np.asarray(lam, dtype=np.complex128)
    b = k2 * lam
    c = k1 * lam
    disc = np.sqrt(b * b - 4.0 * c)
    disc = np.where((np.conj(b) * disc).real >= 0, disc, -disc)
    q = -0.5 * (b + disc)
    with np.errstate(divide="ignore", invalid="ignore"):
        other = np.where(q != 0, c / np.where(q != 0, q, 1.0), 0.0)
    return q, other


def _m_eigs_from_lam(
    lam: np.ndarray, k1: float, k2: float, compact: bool, dim: int = 2
) -> np.ndarray:
    s1, s2 = _roots(lam, k1, k2)
    s = np.concatenate([s1, s2])
    if not compact:
        s = np.repeat(s, dim)
    return s[np.lexsort((s.imag, s.real))]


def eigenvalues(
    G: GraphLike, k1: float, k2: float, *, compact: bool = False, dim: int = 2
) -> np.ndarray:
    """Eigenvalues of ``M`` (2dN,) (or of ``M0`` (2N,) with ``compact``), complex, sorted by
    real part.  Computed from the eigenvalues of ``L + B`` (each ``lam`` gives the roots of
    ``s^2 + k2 lam s + k1 lam``, ``dim`` times each); dense."""
    return _m_eigs_from_lam(lb_eigenvalues(G), _gain(k1, "k1"), _gain(k2, "k2"), compact,
                            _dim(dim))  # fmt: skip


def _hurwitz_tol(s: np.ndarray) -> float:
    # decay rates this small are indistinguishable from rounding of the eigenvalue solver
    return 1e-10 * max(1.0, float(np.max(np.abs(s))) if s.size else 1.0)


def decay_rate(G: GraphLike, k1: float, k2: float) -> float:
    """Slowest decay rate of the continuous error, ``-max Re(eig M)`` (1/s).  Positive iff
    ``M`` is Hurwitz (rates within the :func:`is_hurwitz` tolerance of 0 are returned as 0);
    asymptotically ``|e(t)| ~ exp(-rate t)`` for a generic initial error."""
    s = eigenvalues(G, k1, k2, compact=True)
    return _rate(s)


def _rate(s: np.ndarray) -> float:
    """``-max Re s``, snapped to 0 within the Hurwitz tolerance (no rounding-noise rates)."""
    rate = float(-np.max(s.real))
    return 0.0 if abs(rate) <= _hurwitz_tol(s) else rate


def is_hurwitz(G: GraphLike, k1: float, k2: float, *, tol: float | None = None) -> bool:
    """Whether every eigenvalue of ``M`` has real part < ``-tol``.

    ``tol`` defaults to ``1e-10 * max(1, max |eig M|)``: a decay rate below it cannot be told
    from zero in float64."""
    s = eigenvalues(G, k1, k2, compact=True)
    t = _hurwitz_tol(s) if tol is None else float(tol)
    return bool(np.max(s.real) < -t)


def lyapunov(
    G: GraphLike, k1: float, k2: float, Q: ArrayLike | None = None, *, compact: bool = False,
    dim: int = 2,
) -> np.ndarray:
    """Solve ``M^T P + P M = -Q`` for ``P`` (dense).

    Parameters
    ----------
    Q : array_like, optional
        Symmetric positive definite, (2dN, 2dN) (4N in the plane; (2N, 2N) with ``compact``,
        where ``M0`` replaces ``M``).  Default identity; then ``P = P0 (x) I_d`` is computed
        from the compact problem, which is much cheaper.

    Returns
    -------
    P : ndarray, (2dN, 2dN) or (2N, 2N)
        Symmetric positive definite iff ``M`` is Hurwitz (for positive definite ``Q``).
    """
    dim = _dim(dim)
    g = _lb(G)
    n = g.shape[0]
    size = 2 * n if compact else 2 * dim * n
    if Q is None:
        m0 = system_matrix(g, k1, k2, compact=True)
        p0 = sla.solve_continuous_lyapunov(m0.T, -np.eye(2 * n))
        p0 = 0.5 * (p0 + p0.T)
        return p0 if compact else np.kron(p0, np.eye(dim))
    q = _check_q(Q, size, n)
    m = system_matrix(g, k1, k2, compact=compact, dim=dim)
    p = sla.solve_continuous_lyapunov(m.T, -q)
    return 0.5 * (p + p.T)


def _check_q(Q: ArrayLike, size: int, n: int) -> np.ndarray:
    try:
        q = np.asarray(Q, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"Q: expected a ({size}, {size}) matrix, got {Q!r}") from exc
    if q.shape != (size, size):
        raise InputError(f"Q: expected shape ({size}, {size}) for N = {n} followers, got "
                         f"{q.shape}")
    if not np.all(np.isfinite(q)) or not np.allclose(q, q.T, rtol=1e-12, atol=1e-12):
        raise InputError("Q: expected a finite symmetric matrix")
    if np.min(np.linalg.eigvalsh(q)) <= 0:
        raise InputError("Q: expected a positive definite matrix (all eigenvalues > 0)")
    return q


# --------------------------------------------------------------------------- discrete bound
def _block_excess(lam: complex, k1: float, k2: float, dt: float) -> float:
    """``rho^2 - 1`` for the semi-implicit 2 x 2 block of eigenvalue ``lam`` (< 0: stable).

    With ``z = 1 + w`` the characteristic polynomial becomes ``w^2 + p w + q`` with
    ``p = k2 lam dt + k1 lam dt^2`` and ``q = k1 lam dt^2``, and ``|z|^2 - 1 = 2 Re w + |w|^2``;
    unlike ``|z| - 1`` this keeps full relative accuracy for small ``dt``."""
    w1, w2 = _roots_monic(k2 * lam * dt + k1 * lam * dt * dt, k1 * lam * dt * dt)
    return max(2.0 * w.real + abs(w) ** 2 for w in (w1, w2))


def _roots_monic(p: complex, q: complex) -> tuple[complex, complex]:
    """Roots of ``w^2 + p w + q`` without cancellation."""
    disc = np.sqrt(complex(p * p - 4.0 * q))
    if (np.conj(p) * disc).real < 0:
        disc = -disc
    r1 = -0.5 * (p + disc)
    r2 = q / r1 if r1 != 0 else 0.0
    return complex(r1), complex(r2)


def _block_radius(lam: complex, k1: float, k2: float, dt: float) -> float:
    """Spectral radius of the semi-implicit 2 x 2 block of eigenvalue ``lam``."""
    w1, w2 = _roots_monic(k2 * lam * dt + k1 * lam * dt * dt, k1 * lam * dt * dt)
    return max(abs(1.0 + w1), abs(1.0 + w2))


def _semi_implicit_bound(lam: complex, k1: float, k2: float) -> float:
    """sup{dt : block of ``lam`` has spectral radius < 1 on (0, dt]}."""
    s1, s2 = _roots(np.array([lam]), k1, k2)
    if max(s1[0].real, s2[0].real) >= 0:  # z ~ 1 + s dt: unstable (or marginal) for small dt
        return 0.0
    if abs(lam.imag) <= 1e-14 * abs(lam):
        x = lam.real
        return 4.0 / (k2 * x + math.sqrt(k2 * k2 * x * x + 4.0 * k1 * x))
    # complex lam: Schur-Cohn on z^2 + c1 z + c0 with c0, c1 polynomials in dt:
    # stable iff f1 = 1 - |c0|^2 > 0 and f2 = f1^2 - |c1 - c0 conj(c1)|^2 > 0
    c0 = np.array([1.0, -k2 * lam])
    c1 = np.array([-2.0, k2 * lam, k1 * lam])
    f1 = npoly.polysub([1.0], npoly.polymul(c0, np.conj(c0)))
    g = npoly.polysub(c1, npoly.polymul(c0, np.conj(c1)))
    f2 = npoly.polysub(npoly.polymul(f1, f1), npoly.polymul(g, np.conj(g)))
    upper = 2.0 * lam.real / (k2 * abs(lam) ** 2)  # |det| = |1 - k2 lam dt| >= 1 beyond it
    cands = []
    for f in (f1, f2):
        f = np.real(f)
        nz = np.flatnonzero(np.abs(f) > 0)
        if nz.size < 2:
            continue
        for r in npoly.polyroots(f[: nz[-1] + 1]):
            if abs(r.imag) <= 1e-7 * max(abs(r), upper) and 1e-9 * upper < r.real < upper:
                cands.append(r.real)
    points = [0.0, *sorted(cands), upper]
    for lo, hi in zip(points[:-1], points[1:]):
        if hi - lo <= 1e-12 * upper:
            continue
        if _block_excess(lam, k1, k2, 0.5 * (lo + hi)) >= 0.0:
            return lo
    return upper


def _explicit_bound(lam: complex, k1: float, k2: float) -> float:
    """Forward Euler ``e+ = (I + dt M) e``: ``|1 + dt s| < 1`` iff ``dt < -2 Re s / |s|^2``."""
    out = math.inf
    for s in _roots(np.array([lam]), k1, k2):
        s = complex(s[0])
        if s.real >= 0:
            return 0.0
        out = min(out, -2.0 * s.real / abs(s) ** 2)
    return out


def dt_bound(lam: complex, k1: float, k2: float, scheme: str = "semi_implicit") -> float:
    """Largest stable time step (s) contributed by one eigenvalue ``lam`` of ``L + B``:
    the supremum of ``dt`` with spectral radius < 1 on (0, dt] (0 if none)."""
    if scheme not in SCHEMES:
        raise InputError(f"scheme: expected one of {', '.join(SCHEMES)}, got {scheme!r}")
    k1, k2 = _gain(k1, "k1"), _gain(k2, "k2")
    lam = complex(lam)
    if k1 <= 0 or k2 <= 0:
        return 0.0
    fn = _semi_implicit_bound if scheme == "semi_implicit" else _explicit_bound
    return float(fn(lam, k1, k2))


def _bound_from_lams(lams: np.ndarray, k1: float, k2: float, scheme: str) -> float:
    """min over ``lams`` of :func:`dt_bound`, vectorised for the real eigenvalues."""
    lams = np.asarray(lams, dtype=np.complex128)
    if lams.size == 0:
        return math.inf
    if k1 <= 0 or k2 <= 0:
        return 0.0
    s1, s2 = _roots(lams, k1, k2)
    if max(s1.real.max(), s2.real.max()) >= 0:
        return 0.0
    if scheme == "explicit":
        both = np.concatenate([s1, s2])
        return float(np.min(-2.0 * both.real / np.abs(both) ** 2))
    real = np.abs(lams.imag) <= 1e-14 * np.abs(lams)
    x = lams.real[real]
    out = math.inf
    if x.size:
        out = float(np.min(4.0 / (k2 * x + np.sqrt(k2 * k2 * x * x + 4.0 * k1 * x))))
    for lam in lams[~real]:
        out = min(out, _semi_implicit_bound(complex(lam), k1, k2))
    return out


def max_stable_dt(
    G: GraphLike, k1: float, k2: float, *, scheme: str = "semi_implicit"
) -> float:
    """Largest time step (s) for which the discrete error update stays stable.

    The supremum of ``dt`` such that the spectral radius of the update matrix is < 1 for every
    step in (0, dt], computed per eigenvalue of ``L + B`` (each gives a 2 x 2 block) and
    minimised.  ``scheme="semi_implicit"`` is the simulator's update (:func:`discrete_matrix`);
    ``"explicit"`` is forward Euler ``e+ = (I + dt M) e``.  0 when no step is stable (e.g. no
    spanning tree: the block of ``lam = 0`` has a double eigenvalue 1)."""
    if scheme not in SCHEMES:
        raise InputError(f"scheme: expected one of {', '.join(SCHEMES)}, got {scheme!r}")
    return _bound_from_lams(lb_eigenvalues(G), _gain(k1, "k1"), _gain(k2, "k2"), scheme)


def spectral_radius(G: GraphLike, k1: float, k2: float, dt: float) -> float:
    """Spectral radius of :func:`discrete_matrix` (from the per-eigenvalue 2 x 2 blocks)."""
    k1, k2, dt = _gain(k1, "k1"), _gain(k2, "k2"), _dt(dt)
    return max(_block_radius(complex(lam), k1, k2, dt) for lam in lb_eigenvalues(G))


# --------------------------------------------------------------------------- report
def _pairs(z: np.ndarray) -> list[list[float]]:
    return [[float(v.real), float(v.imag)] for v in z]


def _num(x: float | None) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return float(x)


@dataclass
class StabilityReport:
    """What the stability tools say about a topology, gains and (optionally) a time step.

    Attributes
    ----------
    spanning_tree : bool
        A spanning tree rooted at the leader exists (Lemma 1: iff ``L + B`` positive stable).
    unreachable : list of int
        Followers (1-based) the leader cannot reach.
    hurwitz : bool or None
        ``M`` Hurwitz: the continuous error decays to zero (None: not computed, large N).
    eigenvalues : ndarray (4N,) complex or None
        Eigenvalues of ``M`` (None for large N).
    lb_eigenvalues : ndarray (N,) complex or None
        Eigenvalues of ``L + B`` (for large N only the extreme ones).
    decay_rate : float or None
        ``-max Re(eig M)`` (1/s): the error's slowest exponential decay rate.
    max_stable_dt : float or None
        Largest stable step (s) of the simulator's semi-implicit update.
    max_stable_dt_explicit : float or None
        The same for forward Euler (for comparison; not what the simulator does).
    lyapunov_ok : bool or None
        The Lyapunov solution ``P`` of ``M^T P + P M = -Q`` is symmetric positive definite and
        satisfies the equation (None: skipped).
    lyapunov_residual : float or None
        ``|M^T P + P M + Q|_F / |Q|_F``.
    problems : list of str
        Why the configuration is not fine, including verdicts that could not be decided;
        empty iff ``ok``.
    notes : list of str
        What was skipped or approximated.
    """

    n_followers: int
    directed: bool
    k1: float
    k2: float
    dt: float | None
    spanning_tree: bool
    unreachable: list[int]
    hurwitz: bool | None
    eigenvalues: np.ndarray | None
    lb_eigenvalues: np.ndarray | None
    decay_rate: float | None
    max_stable_dt: float | None
    max_stable_dt_explicit: float | None
    lyapunov_ok: bool | None
    lyapunov_residual: float | None
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """No problems: spanning tree, positive gains, Hurwitz, and ``dt`` (if given) below
        the bound.  A verdict that could not be computed (large directed graph, solver
        failure) is a problem, so ``ok`` is never True on missing information."""
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (eigenvalues as lists of ``[re, im]``, non-finite numbers as None)."""
        return {
            "ok": self.ok,
            "n_followers": self.n_followers,
            "directed": self.directed,
            "k1": self.k1,
            "k2": self.k2,
            "dt": self.dt,
            "spanning_tree": self.spanning_tree,
            "unreachable": list(self.unreachable),
            "hurwitz": self.hurwitz,
            "eigenvalues": None if self.eigenvalues is None else _pairs(self.eigenvalues),
            "lb_eigenvalues": None if self.lb_eigenvalues is None
            else _pairs(self.lb_eigenvalues),
            "decay_rate": _num(self.decay_rate),
            "max_stable_dt": _num(self.max_stable_dt),
            "max_stable_dt_explicit": _num(self.max_stable_dt_explicit),
            "lyapunov_ok": self.lyapunov_ok,
            "lyapunov_residual": _num(self.lyapunov_residual),
            "problems": list(self.problems),
            "notes": list(self.notes),
        }

    def format(self) -> str:
        """Plain-text rendering for the CLI."""

        def fmt(x: float | None, unit: str = "") -> str:
            return "n/a" if x is None else f"{x:.6g}{unit}"

        kind = "directed" if self.directed else "undirected"
        lines = [
            f"stability: {'OK' if self.ok else 'PROBLEMS'}",
            f"  graph: {self.n_followers} followers ({kind}), spanning tree rooted at the "
            f"leader: {'yes' if self.spanning_tree else 'no'}",
        ]
        if self.unreachable:
            more = f" ... ({len(self.unreachable)} in all)" if len(self.unreachable) > 20 else ""
            lines.append("  unreachable followers: "
                         + ", ".join(map(str, self.unreachable[:20])) + more)
        lines.append(f"  gains: k1 = {self.k1:g}, k2 = {self.k2:g}")
        if self.lb_eigenvalues is not None and self.lb_eigenvalues.size <= 12:
            lam = ", ".join(_cfmt(v) for v in self.lb_eigenvalues)
            lines.append(f"  eig(L+B): {lam}")
        hz = "n/a" if self.hurwitz is None else ("yes" if self.hurwitz else "no")
        lines.append(f"  M Hurwitz: {hz}; slowest decay rate: {fmt(self.decay_rate, ' 1/s')}"
                     + (f" (time constant {1 / self.decay_rate:.4g} s)"
                        if self.decay_rate and self.decay_rate > 0 else ""))
        lines.append(f"  Lyapunov P (M^T P + P M = -Q) positive definite: "
                     f"{'n/a' if self.lyapunov_ok is None else self.lyapunov_ok}")
        lines.append(f"  max stable dt: {fmt(self.max_stable_dt, ' s')} (simulator update: "
                     f"V += u dt, P += V dt); forward Euler: "
                     f"{fmt(self.max_stable_dt_explicit, ' s')}")
        if self.dt is not None:
            lines.append(f"  dt = {self.dt:g} s")
        lines += [f"  problem: {p}" for p in self.problems]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def _cfmt(z: complex) -> str:
    if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.4g}"
    return f"{z.real:.4g}{z.imag:+.4g}j"


def _extreme_lams(g: sp.csr_matrix, symmetric: bool, spanning: bool, notes: list[str]):
    """A few extreme eigenvalues of a large sparse ``L + B``, and why not (``(None, reason)``)
    when they cannot be trusted."""
    from scipy.sparse.linalg import ArpackError, ArpackNoConvergence, eigsh

    # a fixed start vector keeps ARPACK deterministic (its default is random)
    v0 = np.random.default_rng(0).random(g.shape[0]) + 0.5
    try:
        if symmetric:
            hi = eigsh(g, k=1, which="LA", return_eigenvectors=False, tol=1e-10, v0=v0)
            lo = (eigsh(g, k=1, sigma=0.0, which="LM", return_eigenvectors=False, tol=1e-10,
                        v0=v0) if spanning else np.array([0.0]))
            notes.append("large N: only the smallest and largest eigenvalues of L+B were "
                         "computed (sparse eigsh); for symmetric L+B they decide Hurwitz, the "
                         "decay rate and the dt bound exactly")
            return np.concatenate([lo, hi]).astype(np.complex128), ""
        notes.append("large N, directed graph: sparse eigen-solvers are unreliable for "
                     "non-symmetric L+B (ARPACK often fails to converge); Hurwitz, the decay "
                     "rate and the dt bound were not computed -- use dense_limit to force a "
                     "dense solve")
        return None, ("sparse eigen-solvers are unreliable for a non-symmetric L+B; raise "
                      "dense_limit to solve densely")
    except (ArpackError, ArpackNoConvergence, RuntimeError, ValueError) as exc:
        notes.append(f"large N: the sparse eigen-solver failed ({exc}); spectral quantities "
                     "were skipped")
        return None, f"the sparse eigen-solver failed ({exc})"


def stability_report(
    topology: Topology,
    k1: float,
    k2: float,
    dt: float | None = None,
    Q: ArrayLike | None = None,
    *,
    dense_limit: int = 2000,
    lyapunov_limit: int = 300,
) -> StabilityReport:
    """Check a topology and gains (and a time step) against the paper's stability results.

    Parameters
    ----------
    topology : Topology
    k1, k2 : float
        Formation gains (non-positive gains are reported as problems, not raised).
    dt : float, optional
        Time step (s) to check against :func:`max_stable_dt`.
    Q : array_like (4N, 4N), optional
        Right-hand side of the Lyapunov equation (default identity).
    dense_limit : int
        Above this many followers, dense eigen-decompositions are replaced by sparse solvers
        for the extreme eigenvalues of ``L + B`` and ``eigenvalues`` is None.
    lyapunov_limit : int
        Above this many followers the Lyapunov solve is skipped (it is O(N^3)).
    """
    if not isinstance(topology, Topology):
        raise InputError(
            f"topology: expected an orcaform.graph.Topology, got {type(topology).__name__}"
        )
    k1, k2 = _gain(k1, "k1"), _gain(k2, "k2")
    dt = None if dt is None else _dt(dt)
    n = topology.n_followers
    if Q is not None:
        Q = _check_q(Q, 4 * n, n)
    g = topology.lb_matrix()
    symmetric = topology.is_symmetric()
    problems: list[str] = []
    notes: list[str] = []

    spanning = topology.has_spanning_tree()
    unreachable = topology.unreachable()
    if not spanning:
        ids = ", ".join(map(str, unreachable[:20])) + (" ..." if len(unreachable) > 20 else "")
        problems.append(
            f"no spanning tree rooted at the leader: the leader cannot reach follower"
            f"{'s' if len(unreachable) > 1 else ''} {ids}"
        )
    for name, k in (("k1", k1), ("k2", k2)):
        if k <= 0:
            problems.append(f"gain {name} = {k:g} <= 0: the formation law needs k1, k2 > 0")

    dense = n <= dense_limit
    if dense:
        lams = lb_eigenvalues(g)
        s = _m_eigs_from_lam(lams, k1, k2, compact=True)
        eig_m = _m_eigs_from_lam(lams, k1, k2, compact=False)
    else:
        lams, why = _extreme_lams(g, symmetric, spanning, notes)
        s = None if lams is None else _m_eigs_from_lam(lams, k1, k2, compact=True)
        eig_m = None
        notes.append(f"N = {n} > {dense_limit}: eigenvalues of M not listed")
        if s is None:
            kind = "directed" if topology.directed else "undirected"
            where = f"{kind} graph with {n} followers > dense_limit = {dense_limit}"
            # a verdict the report cannot give is not a pass: ok must be False
            problems.append(f"Hurwitz stability not decided: {where}; {why}")
            if dt is not None:
                problems.append(f"dt = {dt:g} s not checked against the stable-step bound: "
                                f"{where}; {why}")

    hurwitz = rate = dt_max = dt_exp = None
    if s is not None:
        rate = _rate(s)
        hurwitz = bool(np.max(s.real) < -_hurwitz_tol(s))
        dt_max = _bound_from_lams(lams, k1, k2, "semi_implicit")
        dt_exp = _bound_from_lams(lams, k1, k2, "explicit")
        if spanning and k1 > 0 and k2 > 0 and not hurwitz:
            ratio = [(z.imag ** 2) / (z.real * abs(z) ** 2) for z in lams if z.real > 0]
            problems.append(
                "M is not Hurwitz although the leader reaches every follower: L+B has complex "
                f"eigenvalues (directed graph) and k2^2/k1 = {k2 * k2 / k1:.4g} does not exceed "
                f"max Im(lam)^2 / (Re(lam) |lam|^2) = {max(ratio, default=0.0):.4g}; "
                "raise k2 or lower k1"
            )
        if dt is not None and hurwitz and k1 > 0 and k2 > 0 and dt >= dt_max:
            problems.append(
                f"dt = {dt:g} s is too large: the update V += u dt, P += V dt is stable only "
                f"for dt < {dt_max:.6g} s"
            )

    lyap_ok = lyap_res = None
    if hurwitz is False:
        lyap_ok = False
        notes.append("Lyapunov: no positive definite P exists because M is not Hurwitz")
    elif hurwitz and n <= lyapunov_limit:
        # with Q = I the problem splits as P = P0 (x) I_2: check the compact one (8x cheaper)
        compact = Q is None
        q = np.eye(2 * n) if compact else np.asarray(Q, dtype=np.float64)
        p = lyapunov(g, k1, k2, Q, compact=compact)
        m = system_matrix(g, k1, k2, compact=compact)
        lyap_res = float(np.linalg.norm(m.T @ p + p @ m + q) / np.linalg.norm(q))
        sym = bool(np.allclose(p, p.T, rtol=1e-10, atol=1e-12 * np.abs(p).max()))
        try:
            np.linalg.cholesky(p)
            pd = True
        except np.linalg.LinAlgError:
            pd = False
        lyap_ok = sym and pd and lyap_res < 1e-8
    elif hurwitz:
        notes.append(f"N = {n} > {lyapunov_limit}: Lyapunov solve skipped (O(N^3))")

    return StabilityReport(
        n_followers=n, directed=topology.directed, k1=k1, k2=k2, dt=dt,
        spanning_tree=spanning, unreachable=unreachable, hurwitz=hurwitz,
        eigenvalues=eig_m, lb_eigenvalues=lams, decay_rate=rate,
        max_stable_dt=dt_max, max_stable_dt_explicit=dt_exp,
        lyapunov_ok=lyap_ok, lyapunov_residual=lyap_res,
        problems=problems, notes=notes,
    )


# --------------------------------------------------------------------------- saturation
@dataclass(frozen=True)
class SaturationRegion:
    """Where Lemma 2's linear analysis covers a run whose input is clipped to ``max_accel``.

    With ``e = [e_P; e_V]`` and ``u_i = -k1 (G e_P)_i - k2 (G e_V)_i + f_i`` (``f_i`` the
    leader's acceleration plus a transition's ``Hddot_i``), the Lyapunov function
    ``W = e^T P e`` (``M^T P + P M = -Q``) never increases along ``de/dt = M e``, so ``e``
    stays in its initial level set ``{W <= c}``; there ``|u_i| <= sqrt(c) g_i + |f_i|`` with
    ``g_i = sqrt(k_i^T P0^-1 k_i)`` (``k_i`` the i-th row of ``[-k1 G, -k2 G]``; the maximum of
    a linear form over an ellipsoid, both axes together).  So ``u`` never saturates, and the
    saturated loop IS the linear one, when ``W(e(0)) <= level``.

    Attributes
    ----------
    max_accel : ndarray (N,)
        The limits (m/s²).
    feedforward : ndarray (N,)
        Bound on ``|f_i|`` used (m/s²).
    gains : ndarray (N,)
        ``g_i`` (m/s² per unit of ``sqrt(W)``).
    level : float
        ``c* = min_i ((a_i - |f_i|) / g_i)²`` (0 when the feed-forward alone reaches a limit).
    ball_radius : float
        The largest ``|e(0)|`` (Euclidean norm over all followers and both axes of position
        error, m, and velocity error, m/s) that is inside the region in every direction:
        ``sqrt(c* / lambda_max(P0))``.
    p0 : ndarray (2N, 2N)
        The compact Lyapunov matrix (per axis).
    """

    max_accel: np.ndarray
    feedforward: np.ndarray
    gains: np.ndarray
    level: float
    ball_radius: float
    p0: np.ndarray

    def value(self, e_p: ArrayLike, e_v: ArrayLike) -> float:
        """``W(e) = e^T P e`` for position and velocity errors ``(N, 2)`` each."""
        e = np.concatenate([np.asarray(e_p, float), np.asarray(e_v, float)], axis=0)  # (2N, 2)
        return float(np.einsum("ia,ij,ja->", e, self.p0, e))

    def inside(self, e_p: ArrayLike, e_v: ArrayLike) -> bool:
        """Whether an error is within the non-saturating region."""
        return self.value(e_p, e_v) <= self.level

    def peak_input(self, e_p: ArrayLike, e_v: ArrayLike) -> np.ndarray:
        """Bound on ``|u_i|`` along the linear closed loop started from this error (m/s²)."""
        return np.sqrt(self.value(e_p, e_v)) * self.gains + self.feedforward

    def to_dict(self) -> dict[str, Any]:
        return {"max_accel": self.max_accel.tolist(), "feedforward": self.feedforward.tolist(),
                "gains": self.gains.tolist(), "level": self.level,
                "ball_radius": self.ball_radius}


def saturation_region(
    G: GraphLike, k1: float, k2: float, max_accel: ArrayLike, *,
    feedforward: ArrayLike = 0.0, Q: ArrayLike | None = None,
) -> SaturationRegion:
    """The initial-error region in which the formation input never exceeds ``max_accel``.

    Parameters
    ----------
    G : Topology or (N, N) matrix
        The graph (``L + B``).
    k1, k2 : float
        Gains.
    max_accel : float or array_like (N,)
        Acceleration limits (m/s², > 0).
    feedforward : float or array_like (N,)
        Bound on each follower's feed-forward ``|dV_L/dt + Hddot_i|`` (m/s²).
    Q : array_like (2N, 2N), optional
        The compact Lyapunov right-hand side (default identity).

    Returns
    -------
    SaturationRegion

    Raises
    ------
    InputError
        On a non-positive limit, or when ``M`` is not Hurwitz (no Lyapunov matrix).
    """
    g = _lb(G)
    n = g.shape[0]
    a = np.broadcast_to(np.asarray(max_accel, dtype=np.float64), (n,)).copy()
    f = np.broadcast_to(np.asarray(feedforward, dtype=np.float64), (n,)).copy()
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise InputError(f"max_accel must be finite and > 0, got {a.tolist()}")
    if not is_hurwitz(g, k1, k2):
        raise InputError("M is not Hurwitz: there is no Lyapunov level set to bound u")
    p0 = lyapunov(g, k1, k2, Q, compact=True)
    gd = g.toarray()
    k = np.hstack([-k1 * gd, -k2 * gd])  # (N, 2N): u_i = k_i . e (per axis)
    p_inv_k = np.linalg.solve(p0, k.T)  # (2N, N)
    gains = np.sqrt(np.einsum("ij,ji->i", k, p_inv_k))
    room = np.maximum(a - f, 0.0)
    level = float(np.min((room / gains) ** 2))
    lam_max = float(np.linalg.eigvalsh(p0)[-1])
    return SaturationRegion(max_accel=a, feedforward=f, gains=gains, level=level,
                            ball_radius=float(np.sqrt(level / lam_max)), p0=p0)
