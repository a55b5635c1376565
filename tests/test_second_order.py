"""Second-order agents in the hybrid loop: max_accel, avoidance methods, smooth changes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from orcaform.cli import format_summary
from orcaform.errors import ScenarioError
from orcaform.scenario import load_scenario
from orcaform.second_order import (
    SMOOTHSTEP_PEAK_D1,
    SMOOTHSTEP_PEAK_D2,
    relax_velocities,
    saturate,
    smoothstep5,
    transition_peak_input,
)
from orcaform.simulation import Simulation
from orcaform.stability import system_matrix

SWAP = [[5.0, 5.0], [-5.0, 5.0], [5.0, -5.0], [-5.0, -5.0]]


def _run(name="paper-1", **over):
    return Simulation(load_scenario(name, over or None)).run()


def _accel(res) -> np.ndarray:
    return np.hypot(*np.moveaxis(np.diff(res.velocities, axis=0), -1, 0)) / res.dt


# ------------------------------------------------------------------ kernels
def test_saturate_clips_length_keeps_direction_and_counts():
    u = np.array([[3.0, 4.0], [0.3, 0.4], [0.0, 0.0], [-6.0, 8.0]])
    out = np.empty_like(u)
    count = saturate(u, np.array([1.0, 1.0, 1.0, 5.0]), out)
    assert count == 2
    np.testing.assert_allclose(out, [[0.6, 0.8], [0.3, 0.4], [0.0, 0.0], [-3.0, 4.0]],
                               atol=1e-15)
    assert out[1, 0] == 0.3 and out[1, 1] == 0.4  # rows within the limit: bit for bit


def test_relaxation_bound_and_avo2_update():
    rng = np.random.default_rng(3)
    v = rng.normal(0, 2, (200, 2))
    dv = rng.normal(0, 1, (200, 2))
    dv *= (rng.uniform(0, 1, 200) / np.hypot(*dv.T))[:, None]  # |dv| <= a * delta, a delta = 1
    v_new = v + dv
    dt = 0.05
    delta = rng.choice([0.05, 0.03, 0.2, 2.0], 200)
    a = 1.0 / delta
    out = np.empty_like(v)
    relax_velocities(v, v_new, dt, delta, out)
    step = np.hypot(*(out - v).T)
    jump = delta <= dt
    np.testing.assert_array_equal(out[jump], v_new[jump])  # AVO2's update V <- v_new
    # (1 - exp(-dt/delta)) |v_new - v| <= (1 - exp(-dt/delta)) a delta < a dt
    assert np.all(step[~jump] <= a[~jump] * dt)
    f = np.exp(-dt / delta[~jump])
    np.testing.assert_allclose(out[~jump], v_new[~jump] + (v - v_new)[~jump] * f[:, None])


def test_smoothstep_is_c2_and_its_peaks():
    x = np.linspace(0.0, 1.0, 200001)
    s, d1, d2 = smoothstep5(x)
    assert s[0] == 0.0 and s[-1] == 1.0
    assert d1[0] == d1[-1] == 0.0 and d2[0] == 0.0 and abs(d2[-1]) < 1e-12
    h = x[1] - x[0]
    # Central differences (one-sided at the ends: O(h) there, h = 5e-6).
    np.testing.assert_allclose(np.gradient(s, h)[1:-1], d1[1:-1], atol=1e-6)
    np.testing.assert_allclose(np.gradient(d1, h)[1:-1], d2[1:-1], atol=1e-6)
    assert abs(d1.max() - SMOOTHSTEP_PEAK_D1) < 1e-9
    assert abs(np.abs(d2).max() - SMOOTHSTEP_PEAK_D2) < 1e-8
    peak = transition_peak_input(np.zeros((1, 2)), np.array([[3.0, 4.0]]), 10.0)
    assert peak["peak_feedforward"] == pytest.approx(5.0 * SMOOTHSTEP_PEAK_D2 / 100.0)


# ------------------------------------------------------------------ scenario keys
@pytest.mark.parametrize(("over", "match"), [
    ({"collision_avoidance.method": "rvo"}, "collision_avoidance.method = 'rvo': expected"),
    ({"collision_avoidance.method": "none"}, "enabled = true contradicts"),
    ({"collision_avoidance.method": "avo"}, "method = 'avo' needs agents.max_accel"),
    ({"agents.accel_interval": 0.1}, "agents.accel_interval needs agents.max_accel"),
    ({"agents.max_accel": 0.0}, "agents.max_accel = 0.0: expected a finite number > 0"),
    ({"agents.max_accel": [1.0, 2.0]}, "agents.max_accel = .*a scalar or a list of 4"),
    ({"formation.changes": [{"time": 100.0, "offsets": SWAP, "transition": -1.0}]},
     r"transition = -1.0: expected a finite number >= 0"),
    ({"formation.changes": [{"time": 100.0, "offsets": SWAP, "transition": 20.0},
                            {"time": 110.0, "offsets": SWAP}]},
     r"changes\[1\].time = 110.0: expected >= 120"),
    ({"agents.goal_rule": "circle"}, "agents.goal_rule needs agents.goals"),
])
def test_bad_second_order_keys_are_one_clear_error(over, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario("paper-1", over)


def test_method_none_is_enabled_false_and_orca_is_the_default():
    base = load_scenario("paper-1")
    assert base.avoidance_method == "orca" and base.collision_avoidance
    off = load_scenario("paper-1", {"collision_avoidance": {"enabled": False}})
    none = load_scenario("paper-1", {"collision_avoidance": {"method": "none"}})
    assert off.avoidance_method == none.avoidance_method == "none"
    assert not off.collision_avoidance and not none.collision_avoidance
    # Simulation(collision_avoidance=...) switches an "avo" scenario off (no contradiction
    # with its file), leaves it alone when already on, and turns "none" on as ORCA.
    sim = Simulation("paper-1-avo", collision_avoidance=False)
    assert sim.scenario.avoidance_method == "none"
    assert Simulation("paper-1-avo", collision_avoidance=True).scenario.avoidance_method == "avo"
    assert Simulation(sim.scenario, collision_avoidance=True).scenario.avoidance_method == "orca"


def test_defaults_are_todays_behaviour_bit_for_bit():
    """Explicit defaults (method = "orca", transition = 0, a max_accel that never binds) give
    the same arrays as the plain file; "none" equals enabled = false."""
    kw = {"duration": 12.0}
    base = _run(**kw)
    for over in ({"collision_avoidance": {"method": "orca"}},
                 {"formation.changes": [{"time": 100.0, "offsets": SWAP, "transition": 0.0}]},
                 {"agents.max_accel": 1e9}):
        other = _run(**kw, **over)
        np.testing.assert_array_equal(other.positions, base.positions)
        np.testing.assert_array_equal(other.velocities, base.velocities)
    a = _run(**kw, **{"collision_avoidance": {"enabled": False}})
    b = _run(**kw, **{"collision_avoidance": {"method": "none"}})
    np.testing.assert_array_equal(a.positions, b.positions)
    assert base.saturated is None and base.metrics()["saturated_step_share"] is None


# ------------------------------------------------------------------ the loop
def test_orca_with_max_accel_clips_u_and_says_orca_ignores_it():
    res = _run(duration=20.0, **{"agents.max_accel": 3.0})
    m = res.metrics()
    assert 0.0 < m["saturated_step_share"] < 1.0 and m["max_accel"] == 3.0
    text = format_summary(m)
    assert "ORCA ignores max_accel" in text and "u saturated in" in text
    assert "ignores" not in format_summary(_run(duration=5.0).metrics())


@pytest.mark.parametrize("accel_interval", [None, 0.4])
def test_avo_keeps_every_step_within_max_accel(accel_interval):
    over = {"duration": 30.0, "agents.max_accel": 3.0, "collision_avoidance.method": "avo"}
    if accel_interval is not None:
        over["agents.accel_interval"] = accel_interval  # > dt: the relaxation model
    res = _run(**over)
    acc = _accel(res)
    # AVO's disc is max_accel * accel_interval; with accel_interval = dt that is the bound
    # itself (rounding of v + dv: 1e-12 relative), with a longer interval the relaxation
    # takes the fraction 1 - exp(-dt/delta) < dt/delta of it.
    assert acc.max() <= 3.0 * (1 + 1e-12)
    # The limit is (nearly) reached: the start asks for 63 m/s^2; with the relaxation AVO's
    # disc (1.2 m/s) caps the target, and the step takes 1 - exp(-1/8) of it (2.82 m/s^2).
    assert acc.max() > 2.8
    assert res.metrics()["saturated_step_share"] > 0.0


def test_summary_names_the_method():
    m = _run("paper-1-avo", duration=5.0).metrics()
    assert m["avoidance_method"] == "avo"
    assert "AVO on" in format_summary(m) and "ignores" not in format_summary(m)


# ------------------------------------------------------------------ smooth changes
def _transition_run(dt: float):
    over = {"dt": dt, "duration": 40.0, "collision_avoidance.enabled": False,
            "formation.changes": [{"time": 10.0, "offsets": SWAP, "transition": 8.0}]}
    sc = load_scenario("paper-1", over)
    res = Simulation(sc).run()
    speed = np.hypot(res.pref_velocities[..., 0], res.pref_velocities[..., 1])
    assert speed.max() < sc.agents.max_speed.min()  # the clamp never acted: linear regime
    return sc, res


def _hdot(res, sc):
    """Hdot at the recorded rows, from the scenario's blend (the controller's feed-forward)."""
    t0, T = 10.0, 8.0
    x = np.clip((res.time - t0) / T, 0.0, 1.0)
    _, d1, _ = smoothstep5(x)
    dh = np.array(SWAP) - sc.formation.offsets
    return (d1 / T)[:, None, None] * dh[None]


def _transition_gap(dt: float) -> float:
    sc, res = _transition_run(dt)
    e_p = res.formation_error  # uses the blended offsets H(t)
    e_v = res.velocities - res.leader_velocity[:, None, :] - _hdot(res, sc)
    E = np.concatenate([e_p, e_v], axis=1)
    m0 = system_matrix(sc.topology(), sc.k1, sc.k2, compact=True)
    gap = 0.0
    for t in (5.0, 10.0, 12.0, 14.0, 18.0, 25.0, 40.0):
        k = int(round(t / dt))
        gap = max(gap, float(np.abs(expm(m0 * res.time[k]) @ E[0] - E[k]).max()))
    return gap


def test_transition_keeps_the_linear_closed_loop_to_first_order():
    """With Hdot and Hddot fed forward the error obeys de/dt = M e through the blend: the
    discrete loop approaches expm(M t) e(0) at O(dt), as without a change."""
    gaps = [_transition_gap(dt) for dt in (0.04, 0.02, 0.01)]
    assert gaps[0] < 0.5
    for coarse, fine in zip(gaps, gaps[1:]):
        assert 1.7 < coarse / fine < 2.3  # halving dt halves the gap: O(dt)


def test_transition_input_stays_near_the_feedforward_peak():
    sc, res = _transition_run(0.05)
    acc = _accel(res)
    win = (res.time[1:] > 10.0) & (res.time[1:] < 18.0)
    peak = transition_peak_input(sc.formation.offsets, np.array(SWAP), 8.0)["peak_feedforward"]
    # The error is ~1e-6 m at t = 10 s, so u is the feed-forward Hddot (+ O(dt) terms).
    assert acc[win].max() == pytest.approx(peak, rel=0.05)
    # An instant swap asks for far more.
    inst = _run(**{"dt": 0.05, "duration": 12.0, "collision_avoidance.enabled": False,
                   "formation.changes": [{"time": 10.0, "offsets": SWAP}]})
    assert _accel(inst).max() > 20 * peak
