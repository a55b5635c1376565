"""Tests of orcaform.formation: offsets, schedules and the consensus controller."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from orcaform import formation
from orcaform.errors import GraphError, InputError
from orcaform.formation import (
    ConsensusController,
    FormationSchedule,
    as_offsets,
    circle,
    grid,
    line,
    permute,
    square,
    tracking_errors,
    wedge,
)
from orcaform.graph import Topology, paper_fig2, ring


def naive_eq3(topology, k1, k2, P, V, H, pl, vl, al):
    """Eq. (3), corrected, for each follower from its own neighbour list (plain Python)."""
    n = topology.n_followers
    a = topology.adjacency().toarray()
    b = topology.b
    u = np.zeros((n, 2))
    for i in range(n):
        for c in range(2):
            total = 0.0
            for j in range(n):
                if a[i, j] > 0:
                    total += a[i, j] * (k1 * ((P[i, c] - H[i, c]) - (P[j, c] - H[j, c]))
                                        + k2 * (V[i, c] - V[j, c]))
            total += b[i] * (k1 * (P[i, c] - pl[c] - H[i, c]) + k2 * (V[i, c] - vl[c]))
            u[i, c] = -total + al[c]
    return u


@st.composite
def spanning_graphs(draw, max_n=7):
    """Random graphs that have a spanning tree: a random tree from the leader plus extras."""
    n = draw(st.integers(1, max_n))
    directed = draw(st.booleans())
    parents = [draw(st.integers(0, i - 1)) for i in range(1, n + 1)]  # parent of i (0 = leader)
    pairs = {(p, i) for i, p in zip(range(1, n + 1), parents) if p > 0}
    extra = draw(st.lists(st.tuples(st.integers(1, n), st.integers(1, n)), max_size=2 * n))
    pairs |= {(x, y) for x, y in extra if x != y}
    if not directed:
        pairs = {tuple(sorted(p)) for p in pairs}
    edges = sorted(pairs)
    w = draw(st.lists(st.floats(0.2, 3.0), min_size=len(edges), max_size=len(edges)))
    b = np.array([draw(st.floats(0.2, 2.0)) if p == 0 else
                  draw(st.sampled_from([0.0, 0.0, 1.0])) for p in parents])
    return Topology(n, edges if edges else (), b, weights=w if edges else 1.0,
                    directed=directed)


# --------------------------------------------------------------------------- offsets
def test_square_is_the_papers_offsets():
    np.testing.assert_array_equal(square(10.0), [[-5, -5], [5, -5], [-5, 5], [5, 5]])


def test_grid_line_circle_wedge():
    g = grid(2, 3, 2.0)
    # offsets are small integers, so their sum and mean are exact
    np.testing.assert_array_equal(g.mean(axis=0), 0.0)
    np.testing.assert_array_equal(g[0], [-2, -1])
    np.testing.assert_array_equal(g[5], [2, 1])
    ln = line(4, 1.5, angle=math.pi / 2)
    # cos(fl(pi/2)) = 6.1e-17 (pi/2 is not a double) times |s| <= 2.25; sin(fl(pi/2)) rounds
    # to 1, so the steps of +-0.75, +-2.25 are exact
    np.testing.assert_allclose(ln[:, 0], 0.0, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(np.diff(ln[:, 1]), 1.5)
    c = circle(6, 2.0, phase=0.1)
    # a few roundings (relative u each) in r cos, r sin and hypot; numpy's cos may differ
    # from math's by 1 ulp
    np.testing.assert_allclose(np.hypot(*c.T), 2.0, rtol=1e-15)
    np.testing.assert_allclose(c[0], [2 * math.cos(0.1), 2 * math.sin(0.1)], rtol=1e-15)
    w = wedge(5, 1.0, half_angle=math.pi / 6)
    np.testing.assert_array_equal(w[0], [0, 0])
    assert np.all(w[1:, 0] < 0)  # behind the apex for heading 0
    # heading 0 rotates by cos 0 = 1, sin 0 = 0 exactly: the arms are the same products with
    # the sign of y flipped, and follower 2 is exactly (-cos, sin) of the half angle
    np.testing.assert_array_equal(w[1], [w[2, 0], -w[2, 1]])  # the arms mirror each other
    np.testing.assert_array_equal(w[1], [-math.cos(math.pi / 6), math.sin(math.pi / 6)])
    assert w[1, 1] > 0 > w[2, 1]  # 2 on the left arm, 3 on the right
    np.testing.assert_allclose(np.hypot(*w[3]), 2.0, rtol=1e-15)  # cos, sin, hypot: a few u
    up = wedge(3, 1.0, heading=math.pi / 2)
    assert np.all(up[1:, 1] < 0)


def test_permute_swaps_diagonals():
    h = square(10.0)
    np.testing.assert_array_equal(permute(h, [4, 3, 2, 1]), [[5, 5], [-5, 5], [5, -5], [-5, -5]])
    with pytest.raises(InputError, match="permutation of the ids 1..4"):
        permute(h, [1, 1, 2, 3])


def test_bad_offsets():
    with pytest.raises(InputError, match="expected 4 offsets .* got 3"):
        as_offsets(np.zeros((3, 2)), 4)
    with pytest.raises(InputError, match="shape"):
        as_offsets(np.zeros((3, 4)))  # 2-D and 3-D offsets are fine, 4-D is not
    with pytest.raises(InputError, match="shape"):
        as_offsets(np.zeros((3, 3)), dim=2)
    with pytest.raises(InputError, match="follower 2"):
        as_offsets([[0, 0], [np.nan, 1]])
    with pytest.raises(InputError, match="spacing"):
        grid(2, 2, -1.0)
    with pytest.raises(InputError, match="n: expected an int"):
        circle(0, 1.0)


# --------------------------------------------------------------------------- schedules
def test_schedule_switches_at_change_time():
    h = square(10.0)
    swapped = permute(h, [4, 3, 2, 1])
    s = FormationSchedule(h, changes=[(100.0, swapped), {"time": 150.0, "offsets": h * 2}])
    assert s.n == 4
    np.testing.assert_array_equal(s.change_times, [100.0, 150.0])
    np.testing.assert_array_equal(s.offsets_at(0.0), h)
    np.testing.assert_array_equal(s.offsets_at(-5.0), h)
    np.testing.assert_array_equal(s.offsets_at(np.nextafter(100.0, 0)), h)
    np.testing.assert_array_equal(s.offsets_at(100.0), swapped)
    np.testing.assert_array_equal(s.offsets_at(1e6), 2 * h)
    many = s.offsets_at(np.array([0.0, 120.0, 150.0]))
    assert many.shape == (3, 4, 2)
    np.testing.assert_array_equal(many[1], swapped)
    phases = s.phases()
    assert [(p.start, p.end) for p in phases] == [(0.0, 100.0), (100.0, 150.0), (150.0, math.inf)]
    np.testing.assert_array_equal(phases[1].offsets, swapped)
    assert s.index_at(149.0) == 1
    # the schedule owns copies
    got = s.offsets_at(0.0)
    got[:] = 99
    np.testing.assert_array_equal(s.offsets_at(0.0), h)


@pytest.mark.parametrize(
    "changes, fragment",
    [
        ([(100.0, np.zeros((3, 2)))], "changes[0].offsets: expected 4 offsets"),
        ([(100.0, square(1)), (50.0, square(2))], "increase strictly"),
        ([(0.0, square(1))], "changes[0].time: expected a finite time > 0"),
        ([(float("nan"), square(1))], "changes[0].time"),
        ([(1.0,)], "changes[0]: expected a (time, offsets) pair"),
        ([{"time": 1.0}], "expected keys 'time' and 'offsets'"),
    ],
)
def test_bad_schedules(changes, fragment):
    with pytest.raises(InputError) as info:
        FormationSchedule(square(10.0), changes=changes)
    assert fragment in str(info.value)


# --------------------------------------------------------------------------- controller
def random_state(rng, n):
    return (rng.normal(size=(n, 2)) * 5, rng.normal(size=(n, 2)), rng.normal(size=(n, 2)) * 3,
            rng.normal(size=2), rng.normal(size=2), rng.normal(size=2))


@given(spanning_graphs(), st.floats(0.1, 5.0), st.floats(0.1, 5.0), st.integers(0, 2**32 - 1))
def test_kernel_equals_naive_eq3_and_stacked_form(topology, k1, k2, seed):
    rng = np.random.default_rng(seed)
    P, V, H, pl, vl, al = random_state(rng, topology.n_followers)
    ctl = ConsensusController(topology, k1, k2)
    u = ctl.acceleration(P, V, H, pl, vl, al)
    expected = naive_eq3(topology, k1, k2, P, V, H, pl, vl, al)
    # Both sum <= 8 terms of size <= 3 (5 * 60 + 5 * 8) ~ 1e3 (weights, gains, |dP - dH|, |dV|)
    # in different orders: recursive summation bounds the gap by 8 u * 8e3 ~ 7e-12.
    np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-11)
    # (L+B) e_P expands to the neighbour differences because the rows of L sum to zero
    np.testing.assert_allclose(ctl.acceleration_stacked(P, V, H, pl, vl, al), expected,
                               rtol=1e-12, atol=1e-11)


def test_parallel_driver_equals_serial(monkeypatch):
    rng = np.random.default_rng(7)
    t = ring(500, directed=False, pinned=[1, 250])
    ctl = ConsensusController(t, 1.5, 3.5)
    state = random_state(rng, 500)
    serial = ctl.acceleration(*state)
    monkeypatch.setattr(formation, "PARALLEL_MIN_FOLLOWERS", 1)
    parallel = ctl.acceleration(*state)
    np.testing.assert_array_equal(parallel, serial)


def test_each_agent_uses_only_its_neighbours():
    rng = np.random.default_rng(11)
    t = Topology(6, [(1, 2), (2, 3), (3, 4), (4, 5), (5, 6)], [1, 0, 0, 0, 0, 0])
    ctl = ConsensusController(t, 1.5, 3.5)
    P, V, H, pl, vl, al = random_state(rng, 6)
    u = ctl.acceleration(P, V, H, pl, vl, al)
    # move follower 6 and the leader: follower 3 (neighbours 2, 4; not pinned) is unaffected,
    # bit for bit
    P2, V2 = P.copy(), V.copy()
    P2[5] += 10.0
    V2[5] -= 3.0
    u2 = ctl.acceleration(P2, V2, H, pl + 7.0, vl - 1.0, al)
    np.testing.assert_array_equal(u2[1:4], u[1:4])
    assert not np.allclose(u2[0], u[0])  # pinned follower 1 sees the leader
    assert not np.allclose(u2[4], u[4])  # follower 5 sees follower 6


def test_permuting_followers_permutes_the_output():
    rng = np.random.default_rng(5)
    t = Topology(5, [(1, 2), (2, 3), (3, 4), (4, 5), (5, 1)], [1, 0, 0.5, 0, 0], directed=True)
    perm = np.array([3, 0, 4, 1, 2])  # new follower k is old follower perm[k]
    inv = np.argsort(perm)
    e = t.edges - 1
    tp = Topology(5, inv[e] + 1, t.b[perm], directed=True)
    P, V, H, pl, vl, al = random_state(rng, 5)
    u = ConsensusController(t, 1.2, 2.0).acceleration(P, V, H, pl, vl, al)
    up = ConsensusController(tp, 1.2, 2.0).acceleration(P[perm], V[perm], H[perm], pl, vl, al)
    # a ring: one in-neighbour each, so each row is the same operations in the same order
    np.testing.assert_array_equal(up, u[perm])


def test_in_formation_the_law_is_pure_feed_forward():
    t = paper_fig2()
    ctl = ConsensusController(t, 1.5, 3.5)
    H = square(10.0)
    pl, vl, al = np.array([3.0, -1.0]), np.array([0.2, 0.1]), np.array([0.01, -0.02])
    P = pl + H
    V = np.tile(vl, (4, 1))
    u = ctl.acceleration(P, V, H, pl, vl, al)
    # pl + H and back is exact for these small binary values (e_p == 0 below), so every
    # feedback term is an exact zero
    np.testing.assert_array_equal(u, np.tile(al, (4, 1)))
    e_p, e_v = tracking_errors(P, V, H, pl, vl)
    assert np.all(e_p == 0) and np.all(e_v == 0)
    out = np.empty((4, 2))
    assert ctl.acceleration(P, V, H, pl, vl, None, out=out) is out
    np.testing.assert_array_equal(out, 0.0)


def test_controller_errors():
    t = paper_fig2()
    for k1, k2 in [(0.0, 1.0), (1.0, -2.0), (float("nan"), 1.0), (True, 1.0)]:
        with pytest.raises(InputError, match="k1, k2 > 0"):
            ConsensusController(t, k1, k2)
    broken = Topology(4, [(1, 2), (3, 4)], [1, 0, 0, 0])
    with pytest.raises(GraphError) as info:
        ConsensusController(broken, 1.5, 3.5)
    assert info.value.unreachable == [3, 4] and "3, 4" in str(info.value)
    ConsensusController(broken, 1.5, 3.5, require_spanning_tree=False)  # allowed on request
    ctl = ConsensusController(t, 1.5, 3.5)
    z = np.zeros((4, 2))
    with pytest.raises(InputError, match=r"H: expected shape \(4, 2\)"):
        ctl.acceleration(z, z, np.zeros((3, 2)), [0, 0], [0, 0], [0, 0])
    with pytest.raises(InputError, match="leader_vel"):
        ctl.acceleration(z, z, z, [0, 0], [0, 0, 0], [0, 0])
    with pytest.raises(InputError, match="out"):
        ctl.acceleration(z, z, z, [0, 0], [0, 0], [0, 0], out=np.empty((4, 3)))
    with pytest.raises(InputError, match="topology"):
        ConsensusController(t.lb_matrix(), 1.5, 3.5)
