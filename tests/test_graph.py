"""Tests of orcaform.graph: conventions, builders, spanning tree, errors."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from orcaform import graph
from orcaform.errors import GraphError, InputError
from orcaform.graph import Topology, chain, complete, k_nearest, paper_fig2, ring, star


def naive_unreachable(n, a_dense, b):
    """BFS over 'j sends to i' (a_ij > 0), written out plainly."""
    seen = {i for i in range(n) if b[i] > 0}
    frontier = list(seen)
    while frontier:
        j = frontier.pop()
        for i in range(n):
            if a_dense[i][j] > 0 and i not in seen:
                seen.add(i)
                frontier.append(i)
    return [i + 1 for i in range(n) if i not in seen]


@st.composite
def random_graphs(draw, max_n=8):
    n = draw(st.integers(1, max_n))
    directed = draw(st.booleans())
    pairs = [(i, j) for i in range(1, n + 1) for j in range(1, n + 1) if i != j]
    if not directed:
        pairs = [(i, j) for i, j in pairs if i < j]
    edges = draw(st.lists(st.sampled_from(pairs), unique=True)) if pairs else []
    weights = draw(st.lists(st.floats(0.1, 5.0), min_size=len(edges), max_size=len(edges)))
    b = draw(st.lists(st.sampled_from([0.0, 0.0, 0.5, 1.0, 2.0]), min_size=n, max_size=n))
    return Topology(n, edges if edges else (), b, weights=weights if edges else 1.0,
                    directed=directed)


# --------------------------------------------------------------------------- conventions
def test_paper_fig2_matrices_by_hand():
    t = paper_fig2()
    # undirected 1-2, 1-3, 2-4, 3-4; leader -> 1, 2
    a = np.array([[0, 1, 1, 0], [1, 0, 0, 1], [1, 0, 0, 1], [0, 1, 1, 0]], dtype=float)
    np.testing.assert_array_equal(t.adjacency().toarray(), a)
    np.testing.assert_array_equal(t.laplacian().toarray(), np.diag([2, 2, 2, 2]) - a)
    np.testing.assert_array_equal(t.pinning().toarray(), np.diag([1.0, 1.0, 0.0, 0.0]))
    np.testing.assert_array_equal(t.lb_matrix().toarray(), np.diag([3, 3, 2, 2]) - a)
    assert t.has_spanning_tree() and t.unreachable() == []
    assert isinstance(t.lb_matrix(), sp.csr_matrix)
    assert t.is_symmetric() and not t.directed


def test_directed_edge_means_sender_then_receiver():
    # (1, 2): follower 1 sends to follower 2, so a_21 > 0 (row 2 receives from column 1)
    t = Topology(3, [(1, 2), (2, 3)], [1, 0, 0], weights=[2.0, 0.5], directed=True)
    a = t.adjacency().toarray()
    assert a[1, 0] == 2.0 and a[0, 1] == 0.0 and a[2, 1] == 0.5
    assert t.neighbors(2) == [1] and t.neighbors(1) == []
    assert t.has_spanning_tree()
    # reverse the flow: the leader talks to 1, but 1 receives from nobody who reaches 2, 3
    r = Topology(3, [(2, 1), (3, 2)], [1, 0, 0], directed=True)
    assert r.unreachable() == [2, 3]
    assert not r.is_symmetric()


@given(random_graphs())
def test_laplacian_rows_sum_to_zero_and_lb(t):
    lap = t.laplacian()
    # A degree sums <= 7 weights <= 5 (<= 35): recursive summation errs by <= 6 u * 35
    # = 2.3e-14, and summing a row of L (8 terms, sum of sizes <= 70) adds <= 7 u * 70
    # = 5.4e-14.  Dense and sparse sums add in different orders (measured 7e-15 apart).
    np.testing.assert_allclose(np.asarray(lap.sum(axis=1)).ravel(), 0.0, atol=1e-13)
    a = t.adjacency().toarray()
    np.testing.assert_allclose(lap.toarray(), np.diag(a.sum(axis=1)) - a, rtol=0, atol=1e-13)
    # both sides add b_i to the same rounded degree: bit-identical
    np.testing.assert_array_equal(t.lb_matrix().toarray(), lap.toarray() + np.diag(t.b))
    assert np.all(np.diag(a) == 0)


@given(random_graphs())
def test_spanning_tree_matches_naive_bfs_and_csgraph(t):
    a = t.adjacency().toarray()
    expected = naive_unreachable(t.n_followers, a, t.b)
    assert t.unreachable() == expected
    assert t.has_spanning_tree() == (not expected)
    assert graph._unreachable_csgraph(t.adjacency(), t.b) == expected
    assert graph._unreachable_bfs(t.adjacency(), t.b) == expected  # the small-graph path


@given(random_graphs())
def test_from_adjacency_round_trip(t):
    u = Topology.from_adjacency(t.adjacency(), t.b)
    np.testing.assert_array_equal(u.lb_matrix().toarray(), t.lb_matrix().toarray())
    assert u.unreachable() == t.unreachable()
    v = Topology.from_matrices(t.adjacency().toarray(), t.b)
    np.testing.assert_array_equal(v.lb_matrix().toarray(), t.lb_matrix().toarray())


def test_scipy_reachability_on_small_and_large_graphs():
    assert Topology(6, [(1, 2), (2, 3), (4, 5)], [1, 0, 0, 0, 0, 0]).unreachable() == [4, 5, 6]
    assert ring(30000, directed=True, pinned=[1]).unreachable() == []


@settings(max_examples=60)
@given(random_graphs())
def test_unreachable_matches_networkx(t):
    # An independent reference: networkx's descendants of the leader in to_networkx().
    reach = nx.descendants(t.to_networkx(), 0)
    assert t.unreachable() == [i for i in range(1, t.n_followers + 1) if i not in reach]


# --------------------------------------------------------------------------- builders
def test_builders_structure():
    c = chain(5)
    assert len(c.edges) == 4 and c.has_spanning_tree()
    np.testing.assert_array_equal(c.in_degree(), [1, 2, 2, 2, 1])
    assert chain(5, pinned=3, directed=True).unreachable() == [1, 2]
    r = ring(6)
    np.testing.assert_array_equal(r.in_degree(), np.full(6, 2.0))
    rd = ring(6, directed=True)
    np.testing.assert_array_equal(rd.in_degree(), np.ones(6))
    assert rd.neighbors(1) == [6] and rd.has_spanning_tree()
    s0 = star(4)
    np.testing.assert_array_equal(s0.lb_matrix().toarray(), np.eye(4))
    s2 = star(4, hub=2, directed=True)
    assert s2.neighbors(1) == [2] and s2.neighbors(2) == [] and s2.has_spanning_tree()
    k = complete(5, pinned="all", gain=0.5)
    assert len(k.edges) == 10
    np.testing.assert_array_equal(k.b, np.full(5, 0.5))
    np.testing.assert_array_equal(k.in_degree(), np.full(5, 4.0))


def test_k_nearest_matches_brute_force():
    rng = np.random.default_rng(3)
    p = rng.random((40, 2))
    t = k_nearest(p, 3, directed=True)
    a = t.adjacency().toarray()
    for i in range(40):
        d = np.hypot(*(p - p[i]).T)
        d[i] = np.inf
        expected = set(np.argsort(d, kind="stable")[:3].tolist())
        assert set(np.flatnonzero(a[i]).tolist()) == expected
    u = k_nearest(p, 3)
    au = u.adjacency().toarray()
    np.testing.assert_array_equal(au, au.T)
    np.testing.assert_array_equal(au > 0, (a > 0) | (a.T > 0))


def test_k_nearest_with_coincident_points():
    p = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    t = k_nearest(p, 2, directed=True)
    a = t.adjacency().toarray()
    assert np.all(np.diag(a) == 0) and np.all(a.sum(axis=1) == 2)


# --------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"edges": [(1, 1)]}, "edges[0] = (1, 1) is a self-loop"),
        ({"edges": [(1, 2), (0, 3)]}, "edges[1] = (0, 3) has an id out of range 1..4"),
        ({"edges": [(1, 5)]}, "out of range 1..4"),
        ({"edges": [(1, 2), (2, 1)]}, "edges[1] = (2, 1) duplicates edges[0] = (1, 2)"),
        ({"edges": [(1, 2), (1, 2)], "directed": True}, "duplicates"),
        ({"edges": [(1, 2)], "weights": [-1.0]}, "weight -1.0"),
        ({"edges": [(1, 2)], "weights": [0.0]}, "weight 0.0"),
        ({"edges": [(1, 2)], "weights": [1.0, 2.0]}, "weights: expected a number or 1"),
        ({"edges": [(1.5, 2)]}, "edges: expected pairs of 1-based follower ids"),
        ({"edges": [(1, 2, 3)]}, "shape (E, 2)"),
        ({"pinning": [1, 0, -1, 0]}, "follower 3 has b = -1.0"),
        ({"pinning": [1, 0]}, "expected 4 gains"),
        ({"pinning": {7: 1.0}}, "follower id 7 is out of range"),
    ],
)
def test_bad_graphs_raise_graph_error(kwargs, fragment):
    with pytest.raises(GraphError) as info:
        Topology(4, **kwargs)
    assert fragment in str(info.value)
    assert isinstance(info.value, InputError)


def test_directed_opposite_edges_are_not_duplicates():
    t = Topology(2, [(1, 2), (2, 1)], [1, 0], directed=True)
    np.testing.assert_array_equal(t.adjacency().toarray(), [[0, 1], [1, 0]])


def test_bad_n_followers():
    with pytest.raises(GraphError, match="n_followers"):
        Topology(0)
    with pytest.raises(GraphError, match="n_followers"):
        Topology(2.5)


def test_require_spanning_tree_names_unreachable():
    t = Topology(5, [(1, 2), (3, 4)], [1, 0, 0, 0, 0])
    with pytest.raises(GraphError) as info:
        t.require_spanning_tree()
    assert info.value.unreachable == [3, 4, 5]
    assert "followers 3, 4, 5" in str(info.value)
    with pytest.raises(GraphError, match="no follower is pinned"):
        Topology(2, [(1, 2)]).require_spanning_tree()
    paper_fig2().require_spanning_tree()  # no error


def test_bad_adjacency():
    with pytest.raises(GraphError, match="square"):
        Topology.from_adjacency(np.zeros((2, 3)), [1, 0])
    with pytest.raises(GraphError, match="diagonal"):
        Topology.from_adjacency(np.eye(2), [1, 0])
    with pytest.raises(GraphError, match="-1.0"):
        Topology.from_adjacency(np.array([[0, -1.0], [1, 0]]), [1, 0])
