"""The acceptance protocol of the safety layers (:mod:`orcaform.safety_protocol`).

Checked against the definition itself: the largest fixed point of ``A -> {i : ok_i and
D_i is in A}``, computed naively by iterating from "everybody accepted" until nothing changes.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from orcaform.safety_protocol import (
    _check_shapes,
    accepted_set,
    accepted_set_work_size,
)


def _naive(ok: np.ndarray, deps: list[list[int]]) -> np.ndarray:
    acc = ok.copy()
    while True:
        new = np.array([acc[i] and all(acc[j] for j in deps[i]) for i in range(len(ok))],
                       dtype=bool)
        if np.array_equal(new, acc):
            return acc
        acc = new


def _pack(deps: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    k = max((len(d) for d in deps), default=0)
    arr = np.full((len(deps), max(k, 1)), -1, dtype=np.int64)
    for i, d in enumerate(deps):
        arr[i, : len(d)] = d
    return arr, np.array([len(d) for d in deps], dtype=np.int64)


def _run(ok: np.ndarray, deps: list[list[int]]) -> tuple[np.ndarray, int]:
    arr, nd = _pack(deps)
    _check_shapes(ok, arr, nd)
    out = np.empty(len(ok), dtype=bool)
    work = np.empty(accepted_set_work_size(len(ok), int(nd.sum())), dtype=np.int64)
    extra = accepted_set(ok, arr, nd, out, work)
    return out, int(extra)


@st.composite
def _graphs(draw):
    n = draw(st.integers(1, 40))
    ok = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool)
    deps = [sorted(set(draw(st.lists(st.integers(0, n - 1), max_size=6)))) for _ in range(n)]
    return ok, deps


@given(_graphs())
def test_equals_the_largest_fixed_point(graph):
    ok, deps = graph
    got, extra = _run(ok, deps)
    want = _naive(ok, deps)
    np.testing.assert_array_equal(got, want)
    # ``extra`` counts the agents rejected only through a dependency.
    assert extra == int(np.sum(ok & ~want))


@given(_graphs(), st.randoms(use_true_random=False))
def test_independent_of_agent_order(graph, rnd):
    ok, deps = graph
    n = len(ok)
    perm = list(range(n))
    rnd.shuffle(perm)
    inv = np.argsort(perm)  # new id of old agent i is inv[i]
    ok2 = ok[perm]
    deps2 = [[int(inv[j]) for j in deps[perm[k]]] for k in range(n)]
    got, _ = _run(ok, deps)
    got2, _ = _run(ok2, deps2)
    np.testing.assert_array_equal(got2, got[perm])


def test_chain_and_cycle():
    # 0 -> 1 -> 2 (fails): the rejection travels the whole chain; the cycle 3 <-> 4 with
    # both ok keeps both (each vouches for the other), 5 alone with no deps is kept.
    ok = np.array([True, True, False, True, True, True])
    got, extra = _run(ok, [[1], [2], [], [4], [3], []])
    np.testing.assert_array_equal(got, [False, False, False, True, True, True])
    assert extra == 2


def test_no_dependencies_is_ok_itself():
    ok = np.array([True, False, True])
    got, extra = _run(ok, [[], [], []])
    np.testing.assert_array_equal(got, ok)
    assert extra == 0


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="outside"):
        _check_shapes(np.ones(2, bool), np.array([[5], [0]]), np.array([1, 1]))
    with pytest.raises(ValueError, match="n_deps"):
        _check_shapes(np.ones(2, bool), np.array([[1], [0]]), np.array([2, 1]))
