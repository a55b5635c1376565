"""The compiled hybrid loop (orcaform.loop) against the Python loop of Simulation.run.

Both loops do the same floating-point operations in the same order, so every recorded array
must be bit-identical (``np.array_equal``, no tolerance), the safety layer's per-step records
included (``collision_avoidance.safety``, on by default, is composed into the compiled loop).
"""

from __future__ import annotations

import numpy as np
import pytest

from orcaform import loop, simulation
from orcaform.errors import InputError
from orcaform.scenario import list_scenarios, load_scenario
from orcaform.simulation import Simulation, compiled_loop_support

OFF: dict = {}  # (the safety layer is compiled too: defaults)

FIELDS = ("time", "step", "positions", "velocities", "pref_velocities", "leader_position",
          "leader_velocity", "offsets", "radius", "change_times", "safety_acted",
          "safety_dv_max", "safety_dv_sum")


def assert_same(a, b):
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        assert np.array_equal(x, y), (name, float(np.max(np.abs(x - y))))
    assert a.collision_avoidance == b.collision_avoidance


@pytest.mark.parametrize("name", [
    "paper-1",
    "blocks",  # goal scenario, obstacles, pref_noise
    pytest.param("paper-2", marks=pytest.mark.slow),  # 40 000 steps
    pytest.param("circle", marks=pytest.mark.slow),  # 250 agents, 3600 steps
])
def test_compiled_loop_equals_python_loop(name):
    sc = load_scenario(name, OFF)
    assert compiled_loop_support(sc) is None
    assert_same(Simulation(sc).run(compiled=True), Simulation(sc).run(compiled=False))


@pytest.mark.parametrize("overrides", [
    {"collision_avoidance.enabled": False},
    {"record_every": 7, "duration": 30.0},
    {"duration": 0.05},  # one step
    {"agents.pref_noise": 0.05, "duration": 20.0},
])
def test_compiled_loop_equals_python_loop_variants(overrides):
    sc = load_scenario("paper-1", {**OFF, **overrides})
    assert_same(Simulation(sc).run(compiled=True), Simulation(sc).run(compiled=False))


def test_progress_bar_runs_in_blocks_with_the_same_result():
    # progress=True enters the compiled loop once per 1000 steps (to update the bar).
    sc = load_scenario("paper-1", {"duration": 120.0, **OFF})
    assert_same(Simulation(sc).run(progress=True), Simulation(sc).run(compiled=False))


def test_default_is_the_compiled_loop(monkeypatch):
    calls = []
    real = loop.run_steps

    def counting(*args):
        calls.append(args[:2])
        return real(*args)

    monkeypatch.setattr(loop, "run_steps", counting)
    sc = load_scenario("paper-1", {"duration": 5.0, **OFF})
    Simulation(sc).run()
    assert calls == [(0, sc.n_steps)]
    calls.clear()
    Simulation(sc).run(compiled=False)
    assert calls == []


def test_unsupported_configuration_falls_back_to_the_python_loop(monkeypatch):
    # Pre-drawn noise above MAX_NOISE_BYTES: the compiled loop declines, the Python loop runs
    # (same answer), and compiled=True says why in one line.
    monkeypatch.setattr(simulation, "MAX_NOISE_BYTES", 1000)
    sc = load_scenario("blocks", {"duration": 5.0, **OFF})
    reason = compiled_loop_support(sc)
    assert reason is not None and "pref_noise" in reason

    def refuse(*args):
        raise AssertionError("the compiled loop must not run")

    monkeypatch.setattr(loop, "run_steps", refuse)
    got = Simulation(sc).run()
    monkeypatch.undo()
    assert_same(got, Simulation(sc).run(compiled=False))
    monkeypatch.setattr(simulation, "MAX_NOISE_BYTES", 1000)
    with pytest.raises(InputError, match="compiled = True.*pref_noise"):
        Simulation(sc).run(compiled=True)


def test_3d_runs_use_the_python_loop():
    from test_formation_3d import _cube_scenario

    sc = _cube_scenario({"duration": 2.0})
    assert compiled_loop_support(sc) == "3-D runs are not compiled yet"
    assert Simulation(sc).run().positions.shape == (41, 8, 3)
    with pytest.raises(InputError, match="3-D runs"):
        Simulation(sc).run(compiled=True)


@pytest.mark.parametrize("name, overrides, fragment", [
    ("paper-1-avo", {"duration": 2.0}, ""),
    ("paper-1", {"agents.max_accel": 2.0, "duration": 2.0}, "max_accel"),
])
def test_second_order_configurations_use_the_python_loop(name, overrides, fragment):
    sc = load_scenario(name, overrides)
    reason = compiled_loop_support(sc)
    assert reason is not None and fragment in reason
    assert_same(Simulation(sc).run(), Simulation(sc).run(compiled=False))


def test_safety_layer_runs_compiled_with_the_same_records():
    # A 0.5 s horizon jams the diagonal swap, agents touch, and the safety layer acts: its
    # per-step records (count, largest and summed |dv|) must match too.
    sc = load_scenario("paper-1", {"agents.time_horizon": 0.5})
    assert sc.safety and compiled_loop_support(sc) is None
    a, b = Simulation(sc).run(), Simulation(sc).run(compiled=False)
    assert_same(a, b)
    assert a.safety and b.safety


@pytest.mark.parametrize("name", list_scenarios())
def test_every_builtin_gives_the_python_loop_result(name):
    # Whatever the default picks (compiled or, for a configuration it does not cover, the
    # Python loop), the answer is the Python loop's: a feature added to the hybrid step that
    # the compiled loop does not know must show up here.
    sc = load_scenario(name)
    sc = load_scenario(name, {"duration": min(sc.duration, 40 * sc.dt)})
    assert_same(Simulation(sc).run(), Simulation(sc).run(compiled=False))
