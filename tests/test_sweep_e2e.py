"""End to end: the shipped example sweep, in reduced size, through ``orcaform sweep`` on two
local Dask workers running real simulations; Ctrl-C (SIGINT to the whole process group, as a
terminal sends it) and resume give the uninterrupted table."""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from orcaform.sweep import (
    _read_parts,
    default_runner,
    flatten_metrics,
    list_sweeps,
    load_sweep,
    plan_sweep,
    run_sweep,
)

RUNS = 3  # seeds per grid point (the shipped file has 200)
#: columns that legitimately differ between two runs of the same case
VOLATILE = ["wall_time", "metric.wall_time"]


def orcaform_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "orcaform", *args]


@pytest.fixture(scope="module")
def reduced_sweep(tmp_path_factory) -> Path:
    """paper-1-horizons with RUNS seeds per time horizon instead of 200."""
    shipped = load_sweep("paper-1-horizons", check_base=False).source
    text = Path(shipped).read_text()
    text, n = re.subn(r"(?m)^runs = 200\b", f"runs = {RUNS}", text)
    assert n == 1
    path = tmp_path_factory.mktemp("sweep") / "paper-1-horizons-small.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def uninterrupted(reduced_sweep, tmp_path_factory):
    out = tmp_path_factory.mktemp("full") / "out"
    proc = subprocess.run(
        orcaform_cmd("sweep", str(reduced_sweep), "--workers", "2", "--out", str(out),
                     "--no-progress"),
        capture_output=True, text=True, timeout=240,
    )
    return proc, out


def test_shipped_sweep_runs_on_two_workers(uninterrupted, reduced_sweep):
    proc, out = uninterrupted
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip() == ""  # no Dask chatter, no warnings
    spec = load_sweep(reduced_sweep)
    n = spec.n_runs
    assert n == 4 * RUNS
    table = pd.read_parquet(out / "results.parquet")
    assert len(table) == n and table["run_id"].is_unique
    assert table["error"].isna().all()
    for col in ("agents.time_horizon", "initial.positions", "seed", "min_clearance",
                "collisions", "deadlock", "settle_time", "settle_times.1", "wall_time",
                "error"):
        assert col in table.columns, col
    assert sorted(set(table["agents.time_horizon"])) == [0.5, 1.0, 2.0, 5.0]
    # the summary printed and written: one row per time horizon
    assert f"{n} runs (4 grid points x {RUNS} seeds)" in proc.stdout
    summary = pd.read_csv(out / "summary.csv")
    assert list(summary["agents.time_horizon"]) == [0.5, 1.0, 2.0, 5.0]
    assert (summary["runs"] == RUNS).all()
    assert (out / "vs_agents.time_horizon.png").stat().st_size > 10_000
    # a row computed on a worker is the row of the same case run here, directly
    case = plan_sweep(spec)[RUNS + 1]  # time horizon 1.0, seed 1
    direct = flatten_metrics(default_runner(case.base, dict(case.overrides)))
    row = table[table["run_id"] == case.run_id].iloc[0]
    for key, value in direct.items():
        if key in ("wall_time", "seed"):
            continue
        got = row[key]
        if value is None:
            assert got is None or (isinstance(got, float) and np.isnan(got)), key
        else:
            assert got == value, key


def test_ctrl_c_then_resume_gives_the_uninterrupted_table(uninterrupted, reduced_sweep,
                                                          tmp_path):
    proc0, full_out = uninterrupted
    assert proc0.returncode == 0, proc0.stderr
    out = tmp_path / "out"
    cmd = orcaform_cmd("sweep", str(reduced_sweep), "--workers", "2", "--out", str(out),
                       "--no-progress")
    # own session, so the signal goes to this sweep's process group only (like Ctrl-C)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while not _read_parts(out):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no rows persisted in time"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    total = 4 * RUNS
    persisted = {r["run_id"] for r in _read_parts(out)}
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert f"{len(persisted)} of {total} runs are saved" in err
    assert 1 <= len(persisted) < total
    assert not (out / "results.parquet").exists()

    again = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert again.returncode == 0, again.stderr
    assert f"{len(persisted)} already done, {total - len(persisted)} run now" in again.stdout
    resumed = pd.read_parquet(out / "results.parquet")
    full = pd.read_parquet(full_out / "results.parquet")
    assert resumed["run_id"].is_unique and len(resumed) == total
    pd.testing.assert_frame_equal(resumed.drop(columns=VOLATILE), full.drop(columns=VOLATILE))


def test_user_mistakes_are_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("base = 'paper-1'\nruns = 2\n[grid]\n'agents.time_horzon' = [1.0]\n")
    proc = subprocess.run(orcaform_cmd("sweep", str(bad), "--no-progress",
                                       "--out", str(tmp_path / "o")),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "agents.time_horzon" in lines[0], proc.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("name", list_sweeps())
def test_every_shipped_sweep_runs_one_seed_per_grid_point(name, tmp_path):
    spec = dataclasses.replace(load_sweep(name), runs=1)
    outcome = run_sweep(spec, tmp_path / "out", workers=0, plots=False)
    assert len(outcome.table) == spec.n_points
    assert outcome.table["error"].isna().all(), outcome.table["error"].dropna().tolist()
    assert outcome.table["min_clearance"].notna().all()
