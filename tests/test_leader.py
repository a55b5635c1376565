"""Tests of orcaform.leader: exact derivatives, shapes, the registry and its errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from orcaform.errors import InputError
from orcaform.leader import LEADER_KINDS, LeaderTrajectory, make_leader

SMOOTH = {
    "static": {"start": [1.0, -2.0]},
    "line": {"start": [1.0, 2.0], "velocity": [0.2, -0.1]},
    "sine": {"start": [0.0, 0.0], "velocity": [0.2, 0.0], "amplitude": 5.0, "period": 40.0},
    "sine_diag": {"velocity": [1.0, 1.0], "amplitude": 2.0, "period": 7.0, "phase": 0.3},
    "circle": {"center": [1.0, 1.0], "radius": 3.0, "period": 20.0, "phase": 0.5},
    "circle_cw": {"radius": 2.0, "period": 10.0, "clockwise": True},
}


def build(name):
    kind = name.split("_")[0]
    return make_leader(kind, **SMOOTH[name])


@pytest.mark.parametrize("name", list(SMOOTH))
def test_derivatives_match_finite_differences(name):
    leader = build(name)
    t = np.linspace(0.0, 60.0, 241)
    h = 1e-4
    p_plus, v_plus, _ = leader.state(t + h)
    p_minus, v_minus, _ = leader.state(t - h)
    _, vel, acc = leader.state(t)
    # Central difference: truncation h^2 |f'''| / 6 <= 1e-8 * 1.45 / 6 = 2.4e-9 (sine_diag,
    # A w^3 and A w^4 with w = 2 pi / 7), rounding u |p| / h <= 1e-16 * 61 / 1e-4 = 7e-11;
    # measured 1.7e-9.
    np.testing.assert_allclose((p_plus - p_minus) / (2 * h), vel, rtol=0, atol=1e-8)
    np.testing.assert_allclose((v_plus - v_minus) / (2 * h), acc, rtol=0, atol=1e-8)


@pytest.mark.parametrize("name", [*SMOOTH, "waypoints"])
def test_scalar_and_vector_shapes_agree(name):
    leader = (make_leader("waypoints", points=[[0, 0], [3, 0], [3, 4]], speed=0.5)
              if name == "waypoints" else build(name))
    t = np.array([0.0, 1.5, 7.25, 13.0])
    pos, vel, acc = leader.state(t)
    assert pos.shape == vel.shape == acc.shape == (4, 2)
    assert pos.dtype == np.float64
    for k, tk in enumerate(t):
        p, v, a = leader.state(float(tk))
        assert p.shape == v.shape == a.shape == (2,)
        np.testing.assert_array_equal(p, pos[k])
        np.testing.assert_array_equal(v, vel[k])
        np.testing.assert_array_equal(a, acc[k])
    assert isinstance(leader, LeaderTrajectory)
    rebuilt = make_leader(leader.kind, **json.loads(json.dumps(leader.params())))
    np.testing.assert_array_equal(rebuilt.state(t)[0], pos)


def test_sine_is_the_papers_scenario_2_leader():
    leader = make_leader("sine", start=[0, 0], velocity=[0.2, 0], amplitude=5, period=40)
    t = np.linspace(0, 200, 11)
    pos = leader.position(t)
    # x: the normal is (-0, 1), so the sine adds 5 |n_x| <= 3e-16 even if n came from an angle;
    # y may group 2 pi t / 40 differently: a rounding of the argument (<= u 10 pi) moves 5 sin
    # by <= 2e-14
    np.testing.assert_allclose(pos[:, 0], 0.2 * t, rtol=0, atol=1e-15)
    np.testing.assert_allclose(pos[:, 1], 5 * np.sin(2 * np.pi * t / 40), rtol=0, atol=1e-13)


def test_sine_offset_is_left_of_travel():
    leader = make_leader("sine", velocity=[0.0, 2.0], amplitude=1.0, period=4.0)
    # quarter period: full amplitude along the left normal of +y, which is -x
    # sin(fl(pi/2)) rounds to 1 and cos to 6e-17: a few roundings of numbers <= 2
    np.testing.assert_allclose(leader.position(1.0), [-1.0, 2.0], rtol=0, atol=1e-15)


def test_circle_geometry_and_direction():
    c = make_leader("circle", center=[1, 1], radius=3, period=20, phase=0.5)
    t = np.linspace(0, 40, 81)
    pos, vel, acc = c.state(t)
    r = pos - [1, 1]
    # |pos| <= 4: adding and removing the centre costs <= 2 roundings of 4 (1e-15), the
    # trigonometry and hypot a few more of 3; rates are a few roundings of their size.
    np.testing.assert_allclose(np.hypot(*r.T), 3.0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.hypot(*vel.T), 2 * np.pi * 3 / 20, rtol=0, atol=1e-14)
    assert np.all(r[:, 0] * vel[:, 1] - r[:, 1] * vel[:, 0] > 0)  # counter-clockwise
    np.testing.assert_allclose(acc, -((2 * np.pi / 20) ** 2) * r, rtol=0, atol=1e-14)
    # the same formula at the same exact angle 0.5 (numpy's and math's cos may differ by 1 ulp)
    np.testing.assert_allclose(c.position(0.0), [1 + 3 * math.cos(0.5), 1 + 3 * math.sin(0.5)],
                               rtol=1e-15)
    # one period later the angle 0.5 + 2 pi carries the rounding of 2 pi and of the sum
    # (<= 2e-15 rad), times the radius 3
    np.testing.assert_allclose(c.position(20.0), c.position(0.0), rtol=0, atol=1e-14)
    cw = make_leader("circle", radius=2, period=10, clockwise=True)
    p, v, _ = cw.state(1.0)
    assert p[0] * v[1] - p[1] * v[0] < 0


def test_waypoints_corners_and_end():
    w = make_leader("waypoints", points=[[0, 0], [3, 0], [3, 4]], speed=0.5)
    # lengths 3 and 4, speed 0.5 and these times are exact binary numbers, so every
    # position and velocity is exact up to a rounding or two of numbers <= 14
    assert w.duration == pytest.approx(14.0, rel=1e-15)
    pos, vel, acc = w.state(np.array([-1.0, 0.0, 2.0, 6.0, 8.0, 14.0, 20.0]))
    np.testing.assert_allclose(pos, [[0, 0], [0, 0], [1, 0], [3, 0], [3, 1], [3, 4], [3, 4]],
                               rtol=0, atol=1e-14)
    # at the corner t = 6 the outgoing segment's velocity holds (right-continuous)
    np.testing.assert_allclose(vel, [[0, 0], [0.5, 0], [0.5, 0], [0, 0.5], [0, 0.5], [0, 0],
                                     [0, 0]], rtol=0, atol=1e-14)
    assert np.all(acc == 0.0)


def test_waypoints_loop():
    w = make_leader("waypoints", points=[[0, 0], [2, 0], [2, 2]], speed=1.0, loop=True)
    lap = 4 + math.sqrt(8)
    assert w.duration == pytest.approx(lap, rel=1e-15)  # the same sum, up to one rounding
    t = np.linspace(0.0, 3 * lap, 301)
    pos, vel, _ = w.state(t)
    # t + lap and the wrap (mod is exact) move the time by <= a few roundings of 4 lap (1e-14 s)
    # at speed 1; the path is continuous, also across the closing corner
    np.testing.assert_allclose(w.state(t + lap)[0], pos, rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.hypot(*vel.T), 1.0, rtol=0, atol=1e-14)  # unit direction
    # 1e-9 s before the end, at speed 1: 1e-9 m from the start, 0.71e-9 per coordinate
    np.testing.assert_allclose(w.position(lap - 1e-9), [0, 0], rtol=0, atol=1e-9)


def test_registry_lists_the_scenario_kinds():
    assert set(LEADER_KINDS) == {"static", "line", "sine", "circle", "helix", "waypoints"}
    assert np.all(make_leader("static").position(3.0) == 0.0)
    np.testing.assert_array_equal(make_leader("line", velocity=[1, 0]).position(2.0), [2, 0])


@pytest.mark.parametrize(
    "kind, params, fragment",
    [
        ("orbit", {}, "unknown leader kind 'orbit'"),
        ("line", {}, "needs parameter velocity"),
        ("line", {"velocity": [1, 0], "speed": 2}, "unknown parameter speed"),
        ("sine", {"velocity": [1, 0], "amplitude": 1}, "needs parameter period"),
        ("sine", {"velocity": [0, 0], "amplitude": 1, "period": 2}, "nonzero velocity"),
        ("sine", {"velocity": [1, 0], "amplitude": 1, "period": 0}, "period: expected"),
        ("circle", {"radius": -1, "period": 2}, "radius: expected a number > 0, got -1"),
        ("circle", {"radius": 1, "period": 2, "clockwise": "yes"}, "clockwise"),
        ("line", {"velocity": [1, 2, 3, 4]}, "velocity: expected a finite 2- or 3-vector"),
        ("line", {"velocity": [1, 2, 3], "start": [0, 0]}, "start: expected a finite 3-vector"),
        ("helix", {"radius": 1, "period": 2, "center": [0, 0]}, "center: expected a finite"),
        ("line", {"velocity": "fast"}, "velocity"),
        ("static", {"start": [float("nan"), 0]}, "start"),
        ("waypoints", {"points": [[0, 0]], "speed": 1}, "at least 2 waypoints"),
        ("waypoints", {"points": [[0, 0], [0, 0]], "speed": 1}, "coincide"),
        ("waypoints", {"points": [[0, 0], [1, 0]], "speed": 0}, "speed"),
    ],
)
def test_bad_parameters_are_named(kind, params, fragment):
    with pytest.raises(InputError) as info:
        make_leader(kind, **params)
    assert fragment in str(info.value)


def test_bad_times():
    leader = make_leader("line", velocity=[1, 0])
    with pytest.raises(InputError, match="t:"):
        leader.state(np.zeros((2, 2)))
    with pytest.raises(InputError, match="finite"):
        leader.state(float("inf"))
