"""The 3-D safety layer in the hybrid loop: on by default in 3-D as in 2-D, the switches, the
second-order refusal, the metrics, and the jammed 812-agent Sphere example."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from orcaform.cli import main
from orcaform.errors import ScenarioError
from orcaform.metrics import pair_clearance
from orcaform.scenario import load_scenario
from orcaform.simulation import Simulation
from orcaform.solids import solid_clearance

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_on_by_default_in_3d_and_off_with_either_switch():
    short = {"duration": 2.0}
    assert Simulation(load_scenario("uav-cube", short)).run().safety
    off = Simulation(load_scenario("uav-cube", {**short, "collision_avoidance.safety": False}))
    assert not off.run().safety
    bare = Simulation(load_scenario("uav-cube", short), collision_avoidance=False).run()
    assert not bare.safety  # no avoidance of any kind, the layer included
    np.testing.assert_array_equal(bare.velocities[1:], bare.pref_velocities[:-1])


def test_3d_second_order_with_the_layer_is_refused_with_one_line():
    with pytest.raises(ScenarioError, match=r"agents\.max_accel.*collision_avoidance\.safety = "
                                            r"false") as exc:
        load_scenario("uav-cube", {"agents.max_accel": 3.0})
    assert "\n" not in str(exc.value) and exc.value.key == "agents.max_accel"
    # either switch accepts it: the layer off, or no avoidance at all
    assert load_scenario("uav-cube", {"agents.max_accel": 3.0,
                                      "collision_avoidance.safety": False}).agents.max_accel[0] == 3
    load_scenario("uav-cube", {"agents.max_accel": 3.0, "collision_avoidance.enabled": False})


def test_cli_no_safety_in_3d(tmp_path: Path, capsys):
    out = tmp_path / "c"
    base = ["run", str(EXAMPLES / "cube_swap_3d.toml"), "--duration", "30", "--out", str(out),
            "--no-figures", "--no-progress", "--json"]
    assert main(base) == 0
    on = json.loads(capsys.readouterr().out.split("\nwrote")[0])
    assert main([*base, "--no-safety"]) == 0
    off = json.loads(capsys.readouterr().out.split("\nwrote")[0])
    assert on["safety"] is True and off["safety"] is False
    with np.load(out / "trajectory.npz") as z:
        assert not bool(z["safety"])


@pytest.mark.slow
def test_sphere_example_never_overlaps_with_the_defaults():
    """RVO2-3D's Sphere (812 agents through the centre): plain ORCA-3D overlaps by up to
    0.20 m in the central jam; with the defaults no pair overlaps in any row after the
    first (whose three overlapping pairs are Sphere.cc's own starts), the layer acts in the
    jam, and no deadlock is left unresolved.  (Arrival is slower: docs/3d.md.)"""
    res = Simulation(load_scenario("sphere")).run()
    pc, _, overlaps = pair_clearance(res.positions, res.radius)
    assert overlaps[0] == 3  # Sphere.cc's starts
    assert pc[1:].min() >= -1e-9
    assert res.safety and res.safety_acted.sum() > 0
    m = res.metrics()
    assert m["deadlock_unresolved_agents"] == []
    assert np.isfinite(solid_clearance(res.positions, res.radius, ())).sum() == 0
