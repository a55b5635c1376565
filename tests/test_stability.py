"""Tests of orcaform.stability: Lemmas 1-2, Lyapunov, the discrete update and its dt bound."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import assume, example, given
from hypothesis import strategies as st

from orcaform.errors import InputError
from orcaform.formation import ConsensusController, square
from orcaform.graph import Topology, chain, paper_fig2, ring
from orcaform.leader import make_leader
from orcaform.stability import (
    decay_rate,
    discrete_matrix,
    dt_bound,
    eigenvalues,
    is_hurwitz,
    lb_eigenvalues,
    lyapunov,
    max_stable_dt,
    spectral_radius,
    stability_report,
    system_matrix,
)

K1, K2 = 1.5, 3.5  # Table 1


@st.composite
def random_graphs(draw, max_n=6, directed=None):
    n = draw(st.integers(1, max_n))
    d = draw(st.booleans()) if directed is None else directed
    pairs = [(i, j) for i in range(1, n + 1) for j in range(1, n + 1) if i != j]
    if not d:
        pairs = [(i, j) for i, j in pairs if i < j]
    edges = draw(st.lists(st.sampled_from(pairs), unique=True)) if pairs else []
    w = draw(st.lists(st.floats(0.2, 4.0), min_size=len(edges), max_size=len(edges)))
    b = draw(st.lists(st.sampled_from([0.0, 0.0, 0.3, 1.0, 2.0]), min_size=n, max_size=n))
    return Topology(n, edges if edges else (), b, weights=w if edges else 1.0, directed=d)


gains = st.floats(0.1, 5.0)


def error_vector(P, V, H, pl, vl):
    return np.concatenate([(P - pl - H).ravel(), (V - vl).ravel()])


# --------------------------------------------------------------------------- Lemmas 1 and 2
@given(random_graphs())
def test_lemma1_spanning_tree_iff_lb_positive_stable(t):
    lam = np.linalg.eigvals(t.lb_matrix().toarray())
    # Without a tree, 0 is an exact, semisimple eigenvalue (a Laplacian's zero always is), so
    # LAPACK returns it within ~N u |L+B| ~ 1e-14; with one, weights >= 0.2 and pins >= 0.3
    # keep Re(lam) far above 1e-9 (measured min 3.3e-3 over 3000 random graphs).
    assert t.has_spanning_tree() == bool(lam.real.min() > 1e-9)


@given(random_graphs(directed=False), gains, gains)
def test_lemma2_undirected_hurwitz_iff_spanning_tree(t, k1, k2):
    assert is_hurwitz(t, k1, k2) == t.has_spanning_tree()
    assert (decay_rate(t, k1, k2) > 0) == t.has_spanning_tree()


@given(random_graphs(directed=True), gains, gains)
def test_lemma2_directed_needs_the_gain_condition(t, k1, k2):
    """For complex eigenvalues lam of L+B, s^2 + k2 lam s + k1 lam is Hurwitz iff
    k2^2/k1 > Im(lam)^2 / (Re(lam) |lam|^2): Lemma 2 as printed omits this condition."""
    lam = np.linalg.eigvals(t.lb_matrix().toarray())
    if not t.has_spanning_tree():
        assert not is_hurwitz(t, k1, k2)
        return
    need = max(z.imag ** 2 / (z.real * abs(z) ** 2) for z in lam)
    # On the boundary the verdict is decided by rounding: eigenvalues are good to ~N u |L+B|
    # times their condition, which moves `need` by far less than 1e-6 of itself.
    assume(abs(k2 * k2 / k1 - need) > 1e-6 * (1 + need))
    assert is_hurwitz(t, k1, k2) == (k2 * k2 / k1 > need)


def test_directed_ring_breaks_lemma2_with_table1_gains():
    t = ring(20, directed=True)
    assert t.has_spanning_tree()
    assert lb_eigenvalues(t).real.min() > 0  # L+B positive stable (Lemma 1 holds)
    assert not is_hurwitz(t, K1, K2)  # ... but M is not Hurwitz
    m = system_matrix(t, K1, K2)
    # independent check on the dense M: its rightmost eigenvalue is at +0.080, far outside
    # LAPACK's rounding (~1e-14) and above 1e-3
    assert np.linalg.eigvals(m).real.max() > 1e-3
    report = stability_report(t, K1, K2)
    assert not report.ok and any("k2^2/k1" in p for p in report.problems)
    assert is_hurwitz(t, K1, 10.0)  # a larger velocity gain fixes it


def _check_eigenvalues_of(m, s):
    """``s`` is the spectrum of ``m``, judged by backward error, not by distance.

    Near a Jordan block of size k a dense solver's eigenvalues are only good to about
    (u |M|)^(1/k): a directed chain with equal weights has a block of size N in L+B (and in M),
    where the distance between two correct answers reaches 2e-3 for N = 6.  Backward errors do
    not degrade: each s comes from an eigenvalue of L+B perturbed by LAPACK's backward error
    E (|E| ~ N u |L+B|), so s is an exact eigenvalue of M + (k1 + k2)|E| up to the rounding of
    the quadratic (u |s|), and sigma_min(M - s I) <= 1e-12 |M| has a wide margin (measured
    2e-15 |M|).  Traces of M, M^2, M^3 are sums, well conditioned at any multiplicity (relative
    rounding a few u), so they check that every eigenvalue is there as often as it should be.
    """
    eye = np.eye(m.shape[0])
    norm = np.linalg.norm(m, 2)
    for z in s:
        assert np.linalg.svd(m - z * eye, compute_uv=False)[-1] <= 1e-12 * norm, z
    mp = eye
    for power in (1, 2, 3):
        mp = mp @ m
        size = np.sum(np.abs(s) ** power)
        assert abs(np.sum(s**power) - np.trace(mp)) <= 1e-12 * size, power


@given(random_graphs(), gains, gains)
# regression: a directed chain of equal weights (one Jordan block of size 6); the dense
# eigenvalues of M are off by 2e-3 (1 + max|s|); ours are exact (L+B is triangular)
@example(Topology(6, [(1, 2), (2, 3), (3, 4), (4, 5), (5, 6)], [1, 0, 0, 0, 0, 0],
                  directed=True), 1.5, 3.5)
def test_eigenvalues_from_lb_match_dense_m(t, k1, k2):
    assume(t.has_spanning_tree())
    m = system_matrix(t, k1, k2)
    ours = eigenvalues(t, k1, k2)
    assert ours.shape == (4 * t.n_followers,)
    _check_eigenvalues_of(m, ours)
    compact = eigenvalues(t, k1, k2, compact=True)
    assert compact.shape == (2 * t.n_followers,)
    _check_eigenvalues_of(system_matrix(t, k1, k2, compact=True), compact)
    # the rate is -max Re of these eigenvalues, snapped to 0 within 1e-10 max|s|
    snap = 1e-10 * max(1.0, float(np.abs(compact).max()))
    assert decay_rate(t, k1, k2) == pytest.approx(-ours.real.max(), rel=1e-15, abs=snap)


def test_system_matrix_layout():
    t = paper_fig2()
    g = t.lb_matrix().toarray()
    m0 = system_matrix(t, K1, K2, compact=True)
    np.testing.assert_array_equal(m0[:4, :4], 0)
    np.testing.assert_array_equal(m0[:4, 4:], np.eye(4))
    np.testing.assert_array_equal(m0[4:, :4], -K1 * g)
    np.testing.assert_array_equal(m0[4:, 4:], -K2 * g)
    np.testing.assert_array_equal(system_matrix(t, K1, K2), np.kron(m0, np.eye(2)))
    np.testing.assert_array_equal(system_matrix(t, K1, K2, sparse=True).toarray(),
                                  np.kron(m0, np.eye(2)))


# --------------------------------------------------------------------------- Lyapunov
@given(random_graphs(), gains, gains)
def test_lyapunov_solution_is_spd_and_solves_the_equation(t, k1, k2):
    assume(is_hurwitz(t, k1, k2))
    # |P| grows like 1 / rate: near 0 the equation is ill-posed and P's positivity is rounding
    assume(decay_rate(t, k1, k2) > 1e-3)
    m = system_matrix(t, k1, k2)
    p = lyapunov(t, k1, k2)
    q = np.eye(m.shape[0])
    np.testing.assert_array_equal(p, p.T)  # lyapunov returns (P + P^T) / 2: exactly symmetric
    assert np.linalg.eigvalsh(p).min() > 0
    # Bartels-Stewart is backward stable: the residual is ~ n u |M| |P| (n = 4N <= 24, so
    # <= 3e-15 |M| |P|; measured 8.7e-16 |M| |P| over 3000 random graphs).
    assert np.linalg.norm(m.T @ p + p @ m + q) < 1e-13 * np.linalg.norm(m) * np.linalg.norm(p)


def test_lyapunov_with_given_q_and_the_energy_decreases():
    t = paper_fig2()
    rng = np.random.default_rng(2)
    x = rng.normal(size=(16, 16))
    q = x @ x.T + 16 * np.eye(16)
    p = lyapunov(t, K1, K2, q)
    m = system_matrix(t, K1, K2)
    # backward-stable solver: residual ~ n u |M| |P| = 16 u 17.6 62 ~ 2e-12 (measured 3.5e-13)
    np.testing.assert_allclose(m.T @ p + p @ m, -q, rtol=0, atol=1e-11)
    # V = e'Pe/2 has dV/dt = -e'Qe/2 along de/dt = M e
    e0 = rng.normal(size=16)
    energy = [0.5 * e @ p @ e for e in (sla.expm(m * s) @ e0 for s in np.linspace(0, 10, 51))]
    assert np.all(np.diff(energy) < 0)
    with pytest.raises(InputError, match=r"Q: expected shape \(16, 16\)"):
        lyapunov(t, K1, K2, np.eye(8))
    with pytest.raises(InputError, match="positive definite"):
        lyapunov(t, K1, K2, -np.eye(16))


# --------------------------------------------------------------------------- discrete update
def _iterate(topology, k1, k2, dt, steps, rng):
    """The simulator's update with avoidance off: V += u dt, then P += V dt."""
    n = topology.n_followers
    ctl = ConsensusController(topology, k1, k2)
    leader = make_leader("line", start=[1.0, -2.0], velocity=[0.3, 0.1])
    H = rng.normal(size=(n, 2)) * 4
    P = rng.normal(size=(n, 2)) * 10
    V = rng.normal(size=(n, 2))
    errors = []
    for k in range(steps + 1):
        pl, vl, al = leader.state(k * dt)
        errors.append(error_vector(P, V, H, pl, vl))
        if k == steps:
            break
        u = ctl.acceleration(P, V, H, pl, vl, al)
        V = V + u * dt
        P = P + V * dt
    return np.array(errors)


def test_discrete_iteration_matches_a_d_power():
    rng = np.random.default_rng(4)
    t = Topology(5, [(1, 2), (2, 3), (3, 4), (4, 5), (5, 1), (2, 4)], [1, 0, 0, 0.5, 0],
                 weights=[1, 2, 0.5, 1, 1.5, 1], directed=True)
    dt = 0.05
    errs = _iterate(t, K1, K2, dt, 200, rng)
    a_d = discrete_matrix(t, K1, K2, dt)
    expected = errs[0].copy()
    # Each step the loop and a_d @ e round differently by a few u |A_d| |e| (|e| <= 25) and
    # a fresh u |p_l|; A_d is stable, so the gaps at most add up: <= 200 * 4 u * 25 ~ 2e-12
    # (measured 2.6e-14).
    for k in range(1, 201):
        expected = a_d @ expected
        np.testing.assert_allclose(errs[k], expected, rtol=0, atol=1e-11)


def test_discrete_matrix_block_form():
    t = paper_fig2()
    g = t.lb_matrix().toarray()
    dt = 0.1
    a = discrete_matrix(t, K1, K2, dt, compact=True)
    i = np.eye(4)
    # the same products of entries <= 2, perhaps grouped differently: a few roundings
    np.testing.assert_allclose(a[:4, :4], i - dt**2 * K1 * g, rtol=0, atol=1e-15)
    np.testing.assert_allclose(a[:4, 4:], dt * i - dt**2 * K2 * g, rtol=0, atol=1e-15)
    np.testing.assert_allclose(a[4:, :4], -dt * K1 * g, rtol=0, atol=1e-15)
    np.testing.assert_allclose(a[4:, 4:], i - dt * K2 * g, rtol=0, atol=1e-15)
    # products with 1 and 0 only: exact
    np.testing.assert_array_equal(discrete_matrix(t, K1, K2, dt), np.kron(a, np.eye(2)))


def test_discrete_converges_to_continuous_at_first_order():
    t = paper_fig2()
    m = system_matrix(t, K1, K2)
    horizon = 4.0
    errs = []
    for dt in (0.04, 0.02, 0.01, 0.005):
        steps = round(horizon / dt)
        e = _iterate(t, K1, K2, dt, steps, np.random.default_rng(9))
        errs.append(np.linalg.norm(e[-1] - sla.expm(m * horizon) @ e[0]))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    # first order: 2 + O(dt), measured 1.984, 1.992, 1.996
    assert np.all((ratios > 1.9) & (ratios < 2.1)), ratios


# --------------------------------------------------------------------------- the dt bound
def test_paper_graph_bound_by_hand():
    # eigenvalues of L+B for Fig. 2 are (3 +- sqrt 5)/2 and (7 +- sqrt 5)/2 (by symmetry)
    lam = np.sort(lb_eigenvalues(paper_fig2()).real)
    # symmetric eigensolver: |error| <= ~N u |L+B| ~ 3e-15 (measured 1.3e-15)
    np.testing.assert_allclose(lam, [(3 - 5**0.5) / 2, (7 - 5**0.5) / 2, (3 + 5**0.5) / 2,
                                     (7 + 5**0.5) / 2], rtol=0, atol=1e-14)
    lmax = (7 + 5**0.5) / 2
    # semi-implicit: 4 - 2 k2 lam dt - k1 lam dt^2 > 0 is the binding Jury condition
    expected = (-K2 * lmax + math.sqrt(K2**2 * lmax**2 + 4 * K1 * lmax)) / (K1 * lmax)
    got = max_stable_dt(paper_fig2(), K1, K2)
    # `expected` cancels (16.2 - 17.0): ~20 u, plus lmax's rounding; measured 2e-15
    assert got == pytest.approx(expected, rel=1e-13)
    assert got == pytest.approx(0.12062, abs=5e-6)  # the quoted 5 decimals
    # forward Euler (what PAPER_NOTES' 0.127 s refers to): dt < 2 / |fast root|
    s_fast = (-K2 * lmax - math.sqrt(K2**2 * lmax**2 - 4 * K1 * lmax)) / 2
    explicit = max_stable_dt(paper_fig2(), K1, K2, scheme="explicit")
    assert explicit == pytest.approx(-2 / s_fast, rel=1e-13)  # no cancellation: a few u
    assert explicit == pytest.approx(0.12721, abs=5e-6)  # the quoted 5 decimals


@pytest.mark.parametrize("topology", [paper_fig2(), chain(6),
                                      ring(7, directed=True, gain=2.0)],
                         ids=["paper", "chain6", "directed-ring7"])
def test_just_below_the_bound_decays_just_above_grows(topology):
    dt_max = max_stable_dt(topology, K1, K2)
    assert 0 < dt_max < 1
    below = discrete_matrix(topology, K1, K2, 0.99 * dt_max)
    above = discrete_matrix(topology, K1, K2, 1.01 * dt_max)
    assert np.abs(np.linalg.eigvals(below)).max() < 1
    assert np.abs(np.linalg.eigvals(above)).max() > 1
    assert spectral_radius(topology, K1, K2, 0.99 * dt_max) < 1
    rng = np.random.default_rng(1)
    e0 = rng.normal(size=below.shape[0])
    steps = 3000
    low = np.linalg.matrix_power(below, steps) @ e0
    high = np.linalg.matrix_power(above, steps) @ e0
    # rho is <= 0.986 below and >= 1.021 above for these graphs: 3000 steps give factors
    # <= 1e-18 and >= 1e27 (times eigenvector conditions and e0's components, O(1)); the
    # rounding floor of the loop is ~u |p_l| / |e0| ~ 1e-15.
    assert np.linalg.norm(low) < 1e-10 * np.linalg.norm(e0)
    assert np.linalg.norm(high) > 1e10 * np.linalg.norm(e0)
    # the simulator loop itself, just below: the formation error shrinks
    errs = _iterate(topology, K1, K2, 0.99 * dt_max, steps, rng)
    assert np.linalg.norm(errs[-1]) < 1e-10 * np.linalg.norm(errs[0])


def test_complex_eigenvalue_bound_against_a_scan():
    """Directed graph: the exact per-eigenvalue bound agrees with a fine dt scan of the dense
    spectral radius (the first unstable step)."""
    t = Topology(4, [(1, 2), (2, 3), (3, 4), (4, 2)], [1, 0, 0, 0], weights=[1, 2, 1, 3],
                 directed=True)
    assert np.abs(lb_eigenvalues(t).imag).max() > 0.1
    dt_max = max_stable_dt(t, K1, K2)
    dts = np.linspace(dt_max * 0.5, dt_max * 1.5, 2001)
    rho = np.array([np.abs(np.linalg.eigvals(discrete_matrix(t, K1, K2, d, compact=True))).max()
                    for d in dts])
    first = dts[np.argmax(rho >= 1)]
    # the first unstable grid point lies within one grid step above dt_max; 1 % of a step
    # (5e-6 dt_max) covers where rounding of rho (~1e-15, slope O(1)) puts the crossing
    assert abs(first - dt_max) <= 1.01 * (dts[1] - dts[0])
    for lam in lb_eigenvalues(t):
        assert dt_bound(lam, K1, K2) >= dt_max


@pytest.mark.parametrize("topology", [
    Topology(3, [(1, 2)], [1, 0, 0]),
    # regression: the unreachable block's zero eigenvalue came back as +2.4e-16 and the bound
    # as 0.196 s
    Topology(5, [(1, 2), (3, 4), (4, 5), (3, 5)], [1, 0, 0, 0, 0], weights=[1, 0.3, 0.7, 1.1]),
    # ... and as -1.5e-16 with a decay rate of -1.5e-8
    Topology(5, [(1, 2), (3, 4), (4, 5), (5, 3)], [1, 0, 0, 0, 0], weights=[1, 0.3, 0.7, 1.1],
             directed=True),
])
def test_no_spanning_tree_has_no_stable_step(topology):
    assert not topology.has_spanning_tree()
    assert max_stable_dt(topology, K1, K2) == 0.0
    assert max_stable_dt(topology, K1, K2, scheme="explicit") == 0.0
    # the zero eigenvalue is returned as exactly 0 and its block [[1, dt], [0, 1]] has radius 1
    assert spectral_radius(topology, K1, K2, 0.01) >= 1.0
    assert decay_rate(topology, K1, K2) == 0.0
    assert not is_hurwitz(topology, K1, K2)


@given(random_graphs(), gains, gains)
def test_dt_bound_is_zero_iff_not_hurwitz(t, k1, k2):
    assert (max_stable_dt(t, k1, k2) > 0) == is_hurwitz(t, k1, k2)


# --------------------------------------------------------------------------- the report
def test_report_for_the_paper_graph():
    r = stability_report(paper_fig2(), K1, K2, dt=0.05)
    assert r.ok and r.problems == []
    d = r.to_dict()
    json.dumps(d)
    for key in ("spanning_tree", "unreachable", "hurwitz", "eigenvalues", "decay_rate",
                "max_stable_dt", "k1", "k2", "dt", "lyapunov_ok"):
        assert key in d
    assert d["spanning_tree"] and d["unreachable"] == [] and d["hurwitz"] and d["lyapunov_ok"]
    assert len(d["eigenvalues"]) == 16 and all(len(p) == 2 for p in d["eigenvalues"])
    assert d["max_stable_dt"] == pytest.approx(max_stable_dt(paper_fig2(), K1, K2), rel=1e-15)
    # dense eig: u |M| kappa / rate = u 17.6 1.6 / 0.44 ~ 7e-15 (two semisimple real modes)
    assert d["decay_rate"] == pytest.approx(-np.linalg.eigvals(
        system_matrix(paper_fig2(), K1, K2)).real.max(), rel=1e-12)
    text = r.format()
    assert "OK" in text and "0.120621" in text and "spanning tree" in text


def test_report_problems_are_named():
    broken = Topology(4, [(1, 2), (3, 4)], [1, 0, 0, 0])
    r = stability_report(broken, K1, K2)
    assert not r.ok and r.unreachable == [3, 4]
    assert any("followers 3, 4" in p for p in r.problems)
    assert r.hurwitz is False and r.lyapunov_ok is False
    assert "unreachable followers: 3, 4" in r.format()
    r = stability_report(paper_fig2(), -1.0, K2)
    assert any("k1 = -1" in p for p in r.problems)
    r = stability_report(paper_fig2(), K1, 0.0)
    assert any("k2 = 0" in p for p in r.problems)
    r = stability_report(broken, 0.0, K2, dt=0.05)  # both at once, no traceback
    assert not r.ok and any("k1 = 0" in p for p in r.problems)
    assert any("followers 3, 4" in p for p in r.problems) and r.max_stable_dt == 0.0
    json.dumps(r.to_dict())
    r.format()
    r = stability_report(paper_fig2(), K1, K2, dt=0.125)
    assert any("dt = 0.125" in p and "0.120621" in p for p in r.problems)
    assert not stability_report(paper_fig2(), K1, K2, dt=0.12).problems


def test_report_input_errors():
    with pytest.raises(InputError, match="dt"):
        stability_report(paper_fig2(), K1, K2, dt=-0.1)
    with pytest.raises(InputError, match="k1"):
        stability_report(paper_fig2(), "fast", K2)
    with pytest.raises(InputError, match="topology"):
        stability_report(np.eye(3), K1, K2)
    with pytest.raises(InputError, match="scheme"):
        max_stable_dt(paper_fig2(), K1, K2, scheme="rk4")
    with pytest.raises(InputError, match=r"Q: expected shape \(16, 16\)"):
        stability_report(Topology(4, [(1, 2)], [1, 0, 0, 0]), K1, K2, Q=np.eye(3))


@pytest.mark.parametrize("module", ["graph", "leader", "formation", "stability"])
def test_docstring_examples(module):
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(f"orcaform.{module}"))
    assert result.failed == 0


def test_sparse_path_agrees_with_dense():
    t = ring(300, pinned=[1, 150])
    dense = stability_report(t, K1, K2, dt=0.05, lyapunov_limit=0)
    sparse = stability_report(t, K1, K2, dt=0.05, dense_limit=100, lyapunov_limit=0)
    assert sparse.eigenvalues is None and any("large N" in n for n in sparse.notes)
    assert sparse.hurwitz and dense.hurwitz
    # eigsh(tol=1e-10) returns lam to 1e-10 |lam|; the decay rate (~ k2 lam_min / 2) and the
    # dt bound change by at most that relative amount (measured 4e-13 and 2e-15)
    assert sparse.decay_rate == pytest.approx(dense.decay_rate, rel=1e-9)
    assert sparse.max_stable_dt == pytest.approx(dense.max_stable_dt, rel=1e-9)
    json.dumps(sparse.to_dict())


def test_large_directed_graph_is_skipped_gracefully():
    r = stability_report(ring(50, directed=True), K1, K2, dt=0.05, dense_limit=20)
    assert r.hurwitz is None and r.max_stable_dt is None
    assert any("directed" in n for n in r.notes)
    json.dumps(r.to_dict())


def test_undecided_verdicts_are_problems_not_ok():
    """Above dense_limit a directed graph gets no Hurwitz verdict; that must not read as OK
    (solved densely, this ring is in fact not Hurwitz with the Table 1 gains)."""
    t = ring(50, directed=True)
    assert stability_report(t, K1, K2, dt=0.05).hurwitz is False
    r = stability_report(t, K1, K2, dt=0.05, dense_limit=20)
    assert not r.ok and not r.to_dict()["ok"]
    assert any(p.startswith("Hurwitz stability not decided") and "50 followers" in p
               and "dense_limit = 20" in p for p in r.problems)
    assert any("dt = 0.05" in p and "not checked" in p for p in r.problems)
    assert "stability: PROBLEMS" in r.format()
    # without a dt only the Hurwitz verdict is missing
    r = stability_report(t, K1, K2, dense_limit=20)
    assert len(r.problems) == 1 and "Hurwitz stability not decided" in r.problems[0]
    # a symmetric large graph is decided by the sparse extremes: still OK
    assert stability_report(ring(50), K1, K2, dt=0.05, dense_limit=20).ok


def test_square_formation_error_follows_expm():
    """Continuous consequence of the Theorem: e(t) = expm(M t) e(0) decays, no slower than
    decay_rate, and exactly at decay_rate along the slowest eigenvector."""
    t = paper_fig2()
    m = system_matrix(t, K1, K2)
    rate = decay_rate(t, K1, K2)
    p0 = np.array([[-10.0, -10.0], [10.0, -10.0], [-10.0, 10.0], [10.0, 10.0]])
    e0 = error_vector(p0, np.zeros((4, 2)), square(10.0), np.zeros(2), np.array([0.2, 0.0]))
    norms = [np.linalg.norm(sla.expm(m * s) @ e0) for s in (0.0, 50.0, 100.0, 150.0)]
    assert np.all(np.diff(norms) < 0)
    # For a normal M the log-ratio is a weighted mean of the modes' rates, so >= rate; M is not
    # normal, 1e-3 allows for that (measured 1.7 % above rate; expm's rounding is ~1e-13 / 50 s).
    assert math.log(norms[2] / norms[3]) / 50.0 >= rate * (1 - 1e-3)
    w, vecs = np.linalg.eig(m)
    slow = vecs[:, np.argmax(w.real)].real
    n10 = np.linalg.norm(sla.expm(m * 10.0) @ slow)
    n20 = np.linalg.norm(sla.expm(m * 20.0) @ slow)
    # along a real eigenvector the ratio is exactly exp(10 rate); expm's relative error
    # (~u |M t| kappa) and the eigenvector's (u |M| / gap 0.01 ~ 2e-13) move it by << 1e-10
    assert math.log(n10 / n20) / 10.0 == pytest.approx(rate, rel=1e-10)
