"""Which proposals the safety layer may keep: the acceptance protocol, in any dimension.

The safety layers (:mod:`orcaform.safety` in the plane, :mod:`orcaform.safety3d` in space)
check every agent's proposed velocity ``v_i`` against each neighbour ``j`` in two ways:

* **conservative** (``C_ij``): agent ``i``'s proposal keeps to its own side of the pair's
  strip (half of the spare gap).  If both agents of a pair satisfy it, the pair cannot
  overlap, whatever else either of them does;
* **exact** (``E_ij``, symmetric): the two *proposals*, followed for one step, keep the pair
  apart (the swept distance stays at least touching, or an existing overlap does not deepen).
  It vouches for the pair only if *both* agents keep their proposals.

An agent keeps its proposal (is *accepted*) when its own limits hold (speed, acceleration,
obstacles) and, for every neighbour ``j`` whose ``C_ij`` fails, ``E_ij`` holds **and** ``j``
is accepted too.  Every other agent is projected onto all of its conservative constraints.
Each pair is then safe: if neither is accepted both satisfy ``C``; if only ``i`` is, its
check could not use ``E_ij`` (``j`` is not accepted), so ``C_ij`` holds, and ``C_ji`` holds
for the projected ``j``; if both are, either one of them used ``E_ij`` on the two final
velocities, or both satisfy ``C``.  Projection is always feasible (``docs/safety.md``,
Theorem 1), so the rule is too.

The accepted set is defined by a fixed point: ``A = {i : ok_i and every j in D_i is in A}``,
where ``ok_i`` says that ``i`` has no failing check that ``E`` cannot rescue and ``D_i`` lists
the neighbours ``i`` depends on (``C_ij`` fails, ``E_ij`` holds).  This module computes the
**largest** such set: an agent is rejected exactly when a chain of dependencies leads from it
to an agent with ``ok = False``.  It is unique (so independent of agent order and threads) and
local: a rejection travels only along pairs that are close and closing, one neighbour per
round of communication.  The agents' geometry is not needed here, so one kernel serves 2-D
and 3-D.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .config import KERNEL_FLAGS

__all__ = ["accepted_set"]


@njit(**KERNEL_FLAGS)
def accepted_set(ok, deps, n_deps, accepted, work):
    """The largest set of agents that may keep their proposals.

    Parameters
    ----------
    ok : (n,) bool
        ``False`` for an agent that must be projected whatever its neighbours do (a limit or
        obstacle check failed, a pair failed both checks, or its dependency slots overflowed).
    deps : (n, k) int64
        ``deps[i, :n_deps[i]]``: the neighbours ``i`` depends on (``C_ij`` fails, ``E_ij``
        holds).
    n_deps : (n,) int64
        Number of valid entries per row of ``deps``.
    accepted : (n,) bool
        Output: ``accepted[i]`` is True when agent ``i`` keeps its proposal.
    work : (>= 2 n + 1 + sum(n_deps),) int64
        Scratch, overwritten.

    Returns
    -------
    int
        The number of agents rejected although ``ok`` (rejected through a dependency).
    """
    n = ok.shape[0]
    n_edges = 0
    for i in range(n):
        accepted[i] = ok[i]
        n_edges += n_deps[i]
    if n_edges == 0:
        return 0
    # Reverse dependencies in CSR form: who depends on j.  work = [start (n + 1) | who
    # (n_edges) | queue (n)].
    start = work[: n + 1]
    who = work[n + 1 : n + 1 + n_edges]
    queue = work[n + 1 + n_edges : 2 * n + 1 + n_edges]
    start[:] = 0
    for i in range(n):
        for k in range(n_deps[i]):
            start[deps[i, k] + 1] += 1
    for j in range(n):
        start[j + 1] += start[j]
    fill = queue  # borrowed as the fill pointer per j until the BFS starts
    for j in range(n):
        fill[j] = start[j]
    for i in range(n):
        for k in range(n_deps[i]):
            j = deps[i, k]
            who[fill[j]] = i
            fill[j] += 1
    # Breadth-first from every agent that failed on its own, against the dependencies.
    head = 0
    tail = 0
    for j in range(n):
        if not ok[j]:
            queue[tail] = j
            tail += 1
    extra = 0
    while head < tail:
        j = queue[head]
        head += 1
        for k in range(start[j], start[j + 1]):
            i = who[k]
            if accepted[i]:
                accepted[i] = False
                extra += 1
                queue[tail] = i
                tail += 1
    return extra


def accepted_set_work_size(n: int, n_edges: int) -> int:
    """Length of the ``work`` array :func:`accepted_set` needs."""
    return 2 * n + 1 + n_edges


def _check_shapes(ok: np.ndarray, deps: np.ndarray, n_deps: np.ndarray) -> None:
    """Raise ValueError when the protocol's arrays disagree (for tests and callers)."""
    n = ok.shape[0]
    if deps.ndim != 2 or deps.shape[0] != n or n_deps.shape != (n,):
        raise ValueError("accepted_set: ok (n,), deps (n, k) and n_deps (n,) must agree")
    if np.any(n_deps < 0) or np.any(n_deps > deps.shape[1]):
        raise ValueError("accepted_set: n_deps must lie in [0, deps.shape[1]]")
    for i in range(n):
        row = deps[i, : n_deps[i]]
        if np.any((row < 0) | (row >= n)):
            raise ValueError(f"accepted_set: agent {i} depends on an agent id outside [0, n)")
