"""The command line: outputs of `run`, `check`, `list`, and one clean line per user mistake."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from orcaform.cli import main

PAPER1 = Path(__file__).parents[1] / "src" / "orcaform" / "scenarios" / "paper-1.toml"


def _one_line_error(capsys, argv, needle: str) -> str:
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert needle in lines[0], lines[0]
    return lines[0]


def test_run_paper1_writes_everything(tmp_path: Path, capsys):
    out = tmp_path / "p1"
    assert main(["run", "paper-1", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "min clearance" in text and "(no overlap)" in text and "settle times" in text
    for name in ("trajectory.npz", "metrics.json", "scenario.json", "trajectories.png",
                 "errors.png"):  # fmt: skip
        assert (out / name).stat().st_size > 1000 or name.endswith(".json")
    with np.load(out / "trajectory.npz") as z:
        assert z["time"].shape == (4001,)
        assert z["positions"].shape == z["velocities"].shape == z["offsets"].shape
        assert z["positions"].shape == (4001, 4, 2)
        assert z["leader_position"].shape == (4001, 2)
        np.testing.assert_array_equal(z["positions"][0], [[-10, -10], [10, -10], [-10, 10],
                                                          [10, 10]])  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert m["collisions"] == 0 and m["min_clearance"] >= 0
    assert m["formation_error_max"] < 1e-3  # the paper's claim (test_paper: 7e-14 m measured)
    assert json.loads((out / "scenario.json").read_text())["name"] == "paper-1"
    # same command again: bit-identical trajectory
    first = (out / "trajectory.npz").read_bytes()
    assert main(["run", "paper-1", "--out", str(out), "--no-progress", "--no-figures"]) == 0
    assert (out / "trajectory.npz").read_bytes() == first


def test_run_no_avoidance_reports_collisions(tmp_path: Path, capsys):
    out = tmp_path / "p1off"
    code = main(["run", "paper-1", "--out", str(out), "--no-avoidance", "--no-figures", "--json"])
    assert code == 0
    m = json.loads(capsys.readouterr().out)
    assert m["collision_avoidance"] is False and m["collisions"] > 0 and m["min_clearance"] < 0


def test_run_overrides_dt_duration_record_every_set(tmp_path: Path, capsys):
    out = tmp_path / "short"
    argv = ["run", str(PAPER1), "--out", str(out), "--dt", "0.1", "--duration", "3",
            "--record-every", "2", "--set", "agents.radius=0.25", "--no-figures"]  # fmt: skip
    assert main(argv) == 0
    with np.load(out / "trajectory.npz") as z:
        # step * 0.1: one rounding each
        np.testing.assert_allclose(z["time"], [0, 0.2, 0.4, 0.6, 0.8, 1, 1.2, 1.4, 1.6, 1.8,
                                               2.0, 2.2, 2.4, 2.6, 2.8, 3.0],
                                   rtol=1e-15)  # fmt: skip
        np.testing.assert_array_equal(z["radius"], 0.25)


def test_run_animate_writes_a_gif(tmp_path: Path, monkeypatch, capsys):
    from orcaform import viz

    real = viz.animate
    monkeypatch.setattr(viz, "animate", lambda r, p: real(r, p, max_frames=6, dpi=40))
    out = tmp_path / "anim"
    assert main(["run", "paper-1", "--duration", "2", "--out", str(out), "--animate",
                 "--no-figures"]) == 0  # fmt: skip
    assert (out / "animation.gif").read_bytes()[:6] in (b"GIF89a", b"GIF87a")


def test_check_prints_the_stability_report(capsys):
    assert main(["check", "paper-1"]) == 0
    text = capsys.readouterr().out
    assert "stability: OK" in text and "max stable dt" in text
    assert main(["check", "paper-1", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ok"] and rep["spanning_tree"] and rep["hurwitz"]
    # the Fig. 2 bound worked out by hand in test_stability: 0.12062 s to the quoted 5 decimals
    assert rep["max_stable_dt"] == pytest.approx(0.12062, abs=5e-6)
    # a time step above the bound is a problem (exit code 1), not a user error
    assert main(["check", "paper-1", "--dt", "0.5"]) == 1
    assert "PROBLEMS" in capsys.readouterr().out


def test_list_names_the_builtins(capsys):
    assert main(["list"]) == 0
    names = [line.split()[0] for line in capsys.readouterr().out.splitlines()]
    assert names == ["avo-circle", "blocks", "circle", "paper-1", "paper-1-avo", "paper-2",
                     "sphere", "uav-cube"]


# --------------------------------------------------------------------------- mistakes


def test_unknown_scenario(capsys):
    _one_line_error(capsys, ["run", "paper-9"], "unknown scenario 'paper-9'")
    _one_line_error(capsys, ["check", "nope.toml"], "unknown scenario 'nope.toml'")


def test_malformed_toml(tmp_path: Path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text("dt = = 1\n")
    _one_line_error(capsys, ["run", str(f)], "malformed TOML")


def _variant(tmp_path: Path, old: str, new: str) -> str:
    text = PAPER1.read_text()
    assert old in text
    f = tmp_path / "variant.toml"
    f.write_text(text.replace(old, new, 1))
    return str(f)


def test_unknown_key(tmp_path: Path, capsys):
    f = _variant(tmp_path, "radius = 0.3", "radius = 0.3\nradios = 0.3")
    _one_line_error(capsys, ["run", f], "unknown key 'agents.radios'")


def test_wrong_type_and_range(tmp_path: Path, capsys):
    f = _variant(tmp_path, "max_speed = 10.0", 'max_speed = "fast"')
    _one_line_error(capsys, ["run", f], "agents.max_speed = 'fast': expected a finite number")
    f = _variant(tmp_path, "k2 = 3.5", "k2 = -3.5")
    _one_line_error(capsys, ["run", f], "control.k2 = -3.5: expected a finite number > 0")
    _one_line_error(capsys, ["run", "paper-1", "--dt", "0"], "dt = 0.0: expected")
    _one_line_error(capsys, ["run", "paper-1", "--set", "agents.max_neighbors=0"],
                    "agents.max_neighbors = 0")  # fmt: skip


def test_offsets_not_matching_agents(tmp_path: Path, capsys):
    f = _variant(tmp_path, "offsets = [[-5.0, -5.0], [5.0, -5.0], [-5.0, 5.0], [5.0, 5.0]]",
                 "offsets = [[-5.0, -5.0], [5.0, -5.0], [-5.0, 5.0]]")  # fmt: skip
    _one_line_error(capsys, ["run", f], "formation.offsets")


def test_graph_without_spanning_tree_names_followers(tmp_path: Path, capsys):
    f = _variant(tmp_path, "edges = [[1, 2], [1, 3], [2, 4], [3, 4]]", "edges = [[1, 2], [3, 4]]")
    line = _one_line_error(capsys, ["run", f], "followers 3, 4 cannot be reached")
    assert "spanning tree" in line


def test_check_reports_a_graph_without_spanning_tree(tmp_path: Path, capsys):
    """`check` is there to name the failing condition: a full report, exit code 1."""
    f = _variant(tmp_path, "edges = [[1, 2], [1, 3], [2, 4], [3, 4]]", "edges = [[1, 2], [3, 4]]")
    assert main(["check", f, "--json"]) == 1
    out, err = capsys.readouterr()
    rep = json.loads(out)
    assert err == ""
    assert rep["ok"] is False and rep["spanning_tree"] is False
    assert rep["unreachable"] == [3, 4] and rep["hurwitz"] is False
    assert any("followers 3, 4" in p for p in rep["problems"])
    assert main(["check", f]) == 1
    text = capsys.readouterr().out
    assert "stability: PROBLEMS" in text and "unreachable followers: 3, 4" in text
    # `run` still refuses it with one line naming the followers
    _one_line_error(capsys, ["run", f, "--no-figures", "--no-progress"],
                    "followers 3, 4 cannot be reached")  # fmt: skip


def test_check_reports_gains_that_are_not_positive(tmp_path: Path, capsys):
    f = _variant(tmp_path, "k1 = 1.5", "k1 = 0")
    assert main(["check", f, "--json"]) == 1
    rep = json.loads(capsys.readouterr().out)
    assert rep["ok"] is False and rep["k1"] == 0.0 and rep["spanning_tree"] is True
    assert any("gain k1 = 0 <= 0" in p for p in rep["problems"])
    f = _variant(tmp_path, "k2 = 3.5", "k2 = -3.5")
    assert main(["check", f]) == 1
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "gain k2 = -3.5 <= 0" in out
    _one_line_error(capsys, ["run", f], "control.k2 = -3.5: expected a finite number > 0")
    # the non-strict load for `check` keeps every other check: still one line, exit 2
    f = _variant(tmp_path, "k1 = 1.5", 'k1 = "fast"')
    _one_line_error(capsys, ["check", f], "control.k1 = 'fast': expected a finite number")
    f = _variant(tmp_path, "radius = 0.3", "radius = 0.3\nradios = 0.3")
    _one_line_error(capsys, ["check", f], "unknown key 'agents.radios'")
    f = _variant(tmp_path, "edges = [[1, 2], [1, 3], [2, 4], [3, 4]]", "edges = [[1, 9]]")
    _one_line_error(capsys, ["check", f], "graph.edges")


def test_bad_options_are_one_line(capsys):
    with pytest.raises(SystemExit) as info:
        main(["run", "paper-1", "--dt", "fast"])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--dt" in err[0]
    with pytest.raises(SystemExit):
        main(["frobnicate"])
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    _one_line_error(capsys, ["run", "paper-1", "--set", "novalue"], "expected KEY=VALUE")


def test_check_on_a_goal_scenario(capsys):
    _one_line_error(capsys, ["check", "circle"], "goal scenario")


def test_out_is_a_file(tmp_path: Path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    _one_line_error(capsys, ["run", "paper-1", "--out", str(f)], "not a folder")


def test_unwritable_out_fails_before_simulating(tmp_path: Path, capsys, monkeypatch):
    import orcaform.simulation

    def boom(*a, **k):
        raise AssertionError("the simulation must not start")

    monkeypatch.setattr(orcaform.simulation.Simulation, "run", boom)
    f = tmp_path / "file"
    f.write_text("x")
    _one_line_error(capsys, ["run", "paper-1", "--out", str(f / "sub")], "cannot write there")


def test_sweep_subcommand_forwards_arguments(monkeypatch, capsys):
    import orcaform.sweep

    seen = {}

    def fake(args):
        seen.update(vars(args))
        return 0

    monkeypatch.setattr(orcaform.sweep, "cli_sweep", fake)
    assert main(["sweep", "s.toml", "--workers", "3", "--out", "o", "--no-progress"]) == 0
    assert seen["sweep"] == "s.toml" and seen["workers"] == 3 and seen["out"] == "o"
    assert seen["no_progress"] is True and seen["scheduler"] is None
    assert main(["sweep", "s.toml"]) == 0 and seen["workers"] == 2


def test_sweep_user_error_is_one_line(tmp_path: Path, capsys):
    _one_line_error(capsys, ["sweep", str(tmp_path / "missing.toml")], "missing.toml")


def test_console_entry_point_and_module():
    proc = subprocess.run([sys.executable, "-m", "orcaform", "run", "paper-7"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "unknown scenario" in proc.stderr


def test_sweep_parser_passes_retry_errors_to_cli_sweep():
    from orcaform.cli import _build_parser

    args = _build_parser().parse_args(["sweep", "x.toml", "--retry-errors", "--workers", "1"])
    assert args.retry_errors is True and args.workers == 1
    args = _build_parser().parse_args(["sweep", "x.toml"])
    assert args.retry_errors is False and args.workers == 2
