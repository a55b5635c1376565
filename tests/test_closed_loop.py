"""With avoidance off (and speeds below max_speed) the simulation IS the linear closed loop.

Discrete: ``E_{k+1} = A_d E_k`` with ``A_d = stability.discrete_matrix(topology, k1, k2, dt)``
(``V += u dt`` then ``P += V dt``), exact up to rounding for a line leader.  Continuous:
``E(t) = expm(M0 t) E(0)``, approached at first order in ``dt``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from orcaform.scenario import load_scenario
from orcaform.simulation import Simulation
from orcaform.stability import discrete_matrix, system_matrix


def _run(dt: float, duration: float = 30.0, **over):
    sc = load_scenario("paper-1", {"dt": dt, "duration": duration,
                                   "collision_avoidance.enabled": False, **over})  # fmt: skip
    res = Simulation(sc).run()
    speed = np.hypot(res.pref_velocities[..., 0], res.pref_velocities[..., 1])
    assert speed.max() < sc.agents.max_speed.min()  # the clamp never acted: linear regime
    e_p = res.formation_error  # (T, n, 2)
    e_v = res.velocities - res.leader_velocity[:, None, :]
    return sc, res, np.concatenate([e_p, e_v], axis=1)  # (T, 2n, 2): [e_P; e_V] per axis


def test_simulation_equals_discrete_closed_loop():
    sc, res, E = _run(0.05)
    a_d = discrete_matrix(sc.topology(), sc.k1, sc.k2, sc.dt, compact=True)  # (2n, 2n)
    pred = E[0].copy()
    worst = 0.0
    for k in range(1, E.shape[0]):
        pred = a_d @ pred
        worst = max(worst, float(np.abs(pred - E[k]).max()))
    # Each step the loop and a_d @ pred round differently by a few u of |P| <= 15 m; a_d is
    # stable, so over 600 steps the gaps at most add up: <= 600 * 4 u * 15 ~ 4e-12 (measured
    # 8.7e-15).
    assert worst < 1e-11
    # and it is not trivially small: the error starts at 5 m and decays at 0.44 1/s, to
    # ~5 e^(-0.44 * 30) ~ 1e-5 m (measured 9.5e-6)
    assert np.abs(E[0]).max() == 5.0 and np.abs(E[-1]).max() < 1e-4


def test_discrete_loop_holds_across_a_formation_change():
    # a change at t = 10 restarts the loop from the new error: E_k = A_d^(k - k_c) E_{k_c}
    sc, res, E = _run(0.05, duration=25.0, **{"formation.changes": [
        {"time": 10.0, "offsets": [[5, 5], [-5, 5], [5, -5], [-5, -5]]}]})  # fmt: skip
    a_d = discrete_matrix(sc.topology(), sc.k1, sc.k2, sc.dt, compact=True)
    k_c = sc.change_steps()[0]
    pred = E[k_c].copy()
    for _ in range(k_c + 1, E.shape[0]):
        pred = a_d @ pred
    # as above, over 300 steps (measured 1.7e-15)
    assert np.abs(pred - E[-1]).max() < 1e-11
    assert np.abs(E[k_c]).max() > 9.9  # the change made a 10 m jump in the error


def _continuous_gap(dt: float) -> float:
    sc, res, E = _run(dt, duration=20.0)
    m0 = system_matrix(sc.topology(), sc.k1, sc.k2, compact=True)
    gap = 0.0
    for t in (1.0, 2.0, 5.0, 10.0, 20.0):
        k = int(round(t / dt))
        gap = max(gap, float(np.abs(expm(m0 * res.time[k]) @ E[0] - E[k]).max()))
    return gap


def test_simulation_approaches_the_continuous_solution_at_first_order():
    gaps = [_continuous_gap(dt) for dt in (0.04, 0.02, 0.01)]
    # gap = C dt + D dt^2 with C = 1.4 m/s (0.057 m at dt = 0.04, against a 5 m start): the
    # same dynamics, not merely both decaying
    assert gaps[0] < 0.1
    # halving dt halves the gap: ratio 2 + (D / C) dt, measured 1.984 and 1.992 (D / C = -0.4)
    for coarse, fine in zip(gaps, gaps[1:]):
        assert 1.9 < coarse / fine < 2.1


def test_sine_leader_tracking_error_is_first_order_in_dt():
    """paper-2's leader accelerates; the update's residual error at the end is O(dt)."""
    ends = []
    for dt in (0.05, 0.025):
        sc = load_scenario("paper-2", {"dt": dt, "duration": 100.0,
                                       "collision_avoidance.enabled": False})  # fmt: skip
        res = Simulation(sc).run()
        ends.append(float(np.abs(res.formation_error[-400:]).max()))
    # O(dt) with a small dt^2 term, as above (measured ratio 1.9989)
    assert 1.9 < ends[0] / ends[1] < 2.1
