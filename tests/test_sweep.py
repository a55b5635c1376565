"""Sweeps: file validation, the run plan, the Dask engine, resume after SIGINT or a killed
worker, the summary.

The machinery is tested with a cheap fake runner (a module-level function, so Dask workers can
import it from this file); ``test_sweep_e2e.py`` runs real simulations through the CLI.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orcaform.errors import ScenarioError
from orcaform.sweep import (
    Distribution,
    PositionSampler,
    _read_parts,
    flatten_metrics,
    list_sweeps,
    load_sweep,
    parse_sweep,
    plan_sweep,
    read_results,
    run_sweep,
)

TESTS_DIR = Path(__file__).resolve().parent
SRC_DIR = TESTS_DIR.parent / "src"
VOLATILE = ["wall_time"]  # the only column allowed to differ between equivalent sweeps

SWEEP = """\
base = "paper-1"
runs = {runs}
[grid]
"agents.time_horizon" = [1.0, 2.0]
[random]
"control.k1" = {{uniform = [0.5, 3.0]}}
[initial]
positions = {{box = [[-15, -15], [15, 15]], min_spacing = 1.0}}
"""


# ---------------------------------------------------------------------------- fake runners
# Deterministic functions of the overrides, with known answers; they log the worker pid and
# a per-process call count to $ORCAFORM_TEST_LOG so the tests can see which processes ran.

_CALLS = 0


def _log(kind: str) -> None:
    folder = os.environ.get("ORCAFORM_TEST_LOG")
    if folder:
        with open(Path(folder) / f"{kind}-{os.getpid()}", "a") as fh:
            fh.write(f"{_CALLS}\n")


def fake_runner(base: str, overrides: dict) -> dict:
    global _CALLS
    _CALLS += 1
    _log("run")
    seed = overrides["seed"]
    th = overrides["agents.time_horizon"]
    k1 = overrides["control.k1"]
    pos = np.asarray(overrides["agents.positions"], dtype=float)
    if th == 2.0 and seed == 3:
        raise RuntimeError("diverged at step 12\nsecond line of the message")
    return {
        "collisions": 2 if seed % 3 == 0 else 0,
        "deadlock": seed % 4 == 1,
        "settle_time": None if seed == 5 else th * k1,
        "min_clearance": float(pos[:, 0].min()),
        "formation": {"error": [0.5 * th, np.float64(seed)]},
        "seed": seed,  # equal to the run seed: dropped
        "wall_time": 1.0,  # collides with the row's wall_time: kept as metric.wall_time
    }


def slow_runner(base: str, overrides: dict) -> dict:
    time.sleep(0.25)  # long enough that SIGINT lands mid-sweep even on a busy machine
    return fake_runner(base, overrides)


def kill_once_runner(base: str, overrides: dict) -> dict:
    """Kills its worker process the first time it meets (time_horizon 1, seed 4)."""
    marker = Path(os.environ["ORCAFORM_TEST_LOG"]) / "killed"
    if overrides["agents.time_horizon"] == 1.0 and overrides["seed"] == 4 and not marker.exists():
        marker.write_text("x")
        os._exit(1)
    return fake_runner(base, overrides)


def kill_always_runner(base: str, overrides: dict) -> dict:
    if overrides["seed"] == 1:
        os._exit(1)
    return fake_runner(base, overrides)


def fake_warm_up() -> None:
    _log("warm")


# ---------------------------------------------------------------------------- helpers


def write_sweep(tmp_path: Path, runs: int = 6, name: str = "s.toml", text: str | None = None):
    path = tmp_path / name
    path.write_text(text if text is not None else SWEEP.format(runs=runs))
    return path


@pytest.fixture
def log_dir(tmp_path, monkeypatch):
    folder = tmp_path / "log"
    folder.mkdir()
    monkeypatch.setenv("ORCAFORM_TEST_LOG", str(folder))
    return folder


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted sweep, run serially in this process (workers=0)."""
    tmp = tmp_path_factory.mktemp("reference")
    spec = load_sweep(write_sweep(tmp))
    outcome = run_sweep(spec, tmp / "out", workers=0, runner=fake_runner, plots=False)
    return spec, outcome


def stable(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=VOLATILE)


def pids(log_dir: Path, kind: str) -> dict[int, list[int]]:
    out = {}
    for p in log_dir.glob(f"{kind}-*"):
        out[int(p.name.split("-")[1])] = [int(x) for x in p.read_text().split()]
    return out


# ---------------------------------------------------------------------------- validation


def test_shipped_sweeps_validate_against_their_base():
    names = list_sweeps()
    assert "paper-1-horizons" in names
    for name in names:
        spec = load_sweep(name)
        assert spec.n_runs == spec.runs * spec.n_points >= 100
    spec = load_sweep("paper-1-horizons")
    assert spec.grid == {"agents.time_horizon": [0.5, 1.0, 2.0, 5.0]} and spec.runs == 200


BAD = [
    ("base = 'paper-1'\nruns = 2\ncolour = 'red'\n", "colour"),
    ("runs = 2\n", "base"),
    ("base = 'paper-1'\nruns = 0\n", "runs"),
    ("base = 'paper-1'\nruns = 2.5\n", "runs"),
    ("base = 'paper-1'\nruns = 2\n[grid]\n'agents.time_horizon' = 5\n", "grid.agents.time_horizon"),
    ("base = 'paper-1'\nruns = 2\n[grid]\n'agents.time_horizon' = []\n",
     "grid.agents.time_horizon"),
    ("base = 'paper-1'\nruns = 2\n[grid]\n'agents.time_horizon' = [1, 1]\n",
     "grid.agents.time_horizon"),
    ("base = 'paper-1'\nruns = 2\n[grid]\n'agents.time_horizon' = [1, 'a']\n",
     "grid.agents.time_horizon"),
    ("base = 'paper-1'\nruns = 2\n[random]\n'control.k1' = {gauss = [0, 1]}\n",
     "random.control.k1"),
    ("base = 'paper-1'\nruns = 2\n[random]\n'control.k1' = {uniform = [3, 1]}\n",
     "random.control.k1"),
    ("base = 'paper-1'\nruns = 2\n[random]\n'control.k1' = {uniform = [1]}\n", "random.control.k1"),
    ("base = 'paper-1'\nruns = 2\n[random]\n'control.k1' = {loguniform = [0, 1]}\n",
     "random.control.k1"),
    ("base = 'paper-1'\nruns = 2\n[random]\n'control.k1' = {normal = [1, -1]}\n",
     "random.control.k1"),
    ("base = 'paper-1'\nruns = 2\n[random]\n'control.k1' = 1.5\n", "random.control.k1"),
    ("base = 'paper-1'\nruns = 2\n[grid]\n'control.k1' = [1]\n[random]\n"
     "'control.k1' = {uniform = [1, 2]}\n", "random.control.k1"),
    ("base = 'paper-1'\nruns = 2\n[grid]\nseed = [1, 2]\n", "grid.seed"),
    ("base = 'paper-1'\nruns = 2\n[initial]\nvelocities = 1\n", "initial.velocities"),
    ("base = 'paper-1'\nruns = 2\n[initial]\npositions = {box = [[1, 1], [0, 0]]}\n",
     "initial.positions.box"),
    ("base = 'paper-1'\nruns = 2\n[initial]\npositions = {box = [[0, 0], [1, 1]], disc = 1}\n",
     "initial.positions"),
    ("base = 'paper-1'\nruns = 2\n[initial]\npositions = {box = [[0, 0], [1, 1]], spacing = 1}\n",
     "initial.positions.spacing"),
    ("base = 'paper-1'\nruns = 2\n[initial]\npositions = {box = [[0, 0], [1, 1]]}\n[grid]\n"
     "'agents.positions' = [[[0, 0]]]\n", "grid.agents.positions"),
    ("base = 'no-such-scenario.toml'\nruns = 2\n", "base"),
]


@pytest.mark.parametrize(("text", "key"), BAD)
def test_malformed_sweeps_name_the_key(tmp_path, text, key):
    with pytest.raises(ScenarioError) as info:
        load_sweep(write_sweep(tmp_path, text=text), check_base=False)
    assert info.value.key == key
    assert key.split(".")[-1] in str(info.value)


@pytest.mark.parametrize(
    ("text", "key"),
    [
        # keys the base scenario does not have, and values it rejects
        ("[grid]\n'agents.time_horzon' = [1.0, 2.0]\n", "grid.agents.time_horzon"),
        ("[grid]\n'agents.time_horizon' = [1.0, -2.0]\n", "grid.agents.time_horizon"),
        ("[random]\n'control.k3' = {uniform = [1, 2]}\n", "random.control.k3"),
        ("[fixed]\ndurashun = 10\n", "fixed.durashun"),
        ("[initial]\npositions = {box = [[0, 0], [1, 1]], count = 3}\n",
         "initial.positions"),
    ],
)
def test_keys_are_checked_against_the_base_scenario(tmp_path, text, key):
    path = write_sweep(tmp_path, text="base = 'paper-1'\nruns = 2\n" + text)
    with pytest.raises(ScenarioError) as info:
        load_sweep(path)
    assert info.value.key.startswith(key)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load_sweep(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match="malformed TOML"):
        load_sweep(write_sweep(tmp_path, text="base = \n"))


def test_default_min_spacing_is_twice_the_radius(tmp_path):
    # paper-1's radius is 0.3: in a 3 m box, 4 agents drawn without min_spacing would often
    # come closer than 0.6 m; by default they never do
    text = "base = 'paper-1'\nruns = 40\n[initial]\npositions = {box = [[0, 0], [3, 3]]}\n"
    plan = plan_sweep(load_sweep(write_sweep(tmp_path, text=text)))
    closest = []
    for case in plan:
        p = np.asarray(case.overrides["agents.positions"])
        d = np.hypot(*(p[:, None] - p[None, :]).transpose(2, 0, 1))
        closest.append(d[~np.eye(4, dtype=bool)].min())
    assert min(closest) >= 0.6
    assert min(closest) < 0.9  # the constraint was active, not trivially satisfied


def test_impossible_min_spacing_is_a_clear_error():
    sampler = PositionSampler.from_toml(
        {"box": [[0, 0], [1, 1]], "min_spacing": 2.0, "max_tries": 20}
    )
    with pytest.raises(ScenarioError, match="could not place 3 agents") as info:
        sampler.sample(3, np.random.default_rng(0))
    assert info.value.key == "initial.positions.min_spacing"


# ---------------------------------------------------------------------------- the plan


@settings(max_examples=40)
@given(
    lo=st.floats(-100, 100),
    width=st.floats(0.0, 50.0),
    kind=st.sampled_from(["uniform", "loguniform", "integers"]),
    seed=st.integers(0, 2**32),
)
def test_distribution_draws_stay_in_bounds(lo, width, kind, seed):
    if kind == "loguniform":
        lo = abs(lo) + 1e-3
    if kind == "integers":
        lo, width = int(lo), int(width)
    d = Distribution.from_toml("k", {kind: [lo, lo + width]})
    rng = np.random.default_rng(seed)
    for _ in range(20):
        x = d.draw(rng)
        # uniform: lo + width U rounds by <= 2 u (|lo| + width); loguniform: exp of a point
        # between log(lo) and log(hi), rounded by u |log| <= 7 u each, i.e. <= 8 u relative
        slack = 16 * 2.0**-53 * (1.0 + abs(lo) + width)
        assert lo - slack <= x <= lo + width + slack
        assert isinstance(x, int if kind == "integers" else float)


@settings(max_examples=25)
@given(
    n=st.integers(1, 12),
    spacing=st.floats(0.0, 3.0),
    seed=st.integers(0, 1000),
    region=st.sampled_from(["box", "disc"]),
)
def test_sampled_positions_respect_region_and_spacing(n, spacing, seed, region):
    raw = {"box": [[-10, -5], [10, 5]]} if region == "box" else {
        "disc": {"center": [1.0, -2.0], "radius": 8.0}}
    sampler = PositionSampler.from_toml({**raw, "min_spacing": spacing})
    pos = sampler.sample(n, np.random.default_rng(seed))
    assert pos.shape == (n, 2) and pos.dtype == np.float64
    if region == "box":
        assert np.all(pos >= [-10, -5]) and np.all(pos <= [10, 5])
    else:
        # c + rho (cos, sin) and back: a few roundings of |p| <= 11 and of rho <= 8
        assert np.all(np.hypot(pos[:, 0] - 1.0, pos[:, 1] + 2.0) <= 8.0 + 1e-14)
    d = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
    assert np.all(d[~np.eye(n, dtype=bool)] >= spacing)
    again = sampler.sample(n, np.random.default_rng(seed))
    assert np.array_equal(pos, again)


def test_plan_order_ids_and_pairing(tmp_path):
    spec = load_sweep(write_sweep(tmp_path))
    plan = plan_sweep(spec)
    assert [(c.grid_index, c.seed) for c in plan] == [(g, s) for g in range(2) for s in range(6)]
    assert len({c.run_id for c in plan}) == len(plan)
    assert all(c.overrides["seed"] == c.seed for c in plan)
    by = {(c.grid_index, c.seed): c for c in plan}
    for s in range(6):
        a, b = by[0, s], by[1, s]
        # paired (common random numbers): the same starts and draws at every grid point
        assert a.overrides["agents.positions"] == b.overrides["agents.positions"]
        assert a.params["control.k1"] == b.params["control.k1"]
        assert a.params["agents.time_horizon"] == 1.0 and b.params["agents.time_horizon"] == 2.0
        pos = np.asarray(a.overrides["agents.positions"])
        assert pos.shape == (4, 2) and np.all(np.abs(pos) <= 15)
        assert json.loads(a.params["initial.positions"]) == a.overrides["agents.positions"]
    assert len({json.dumps(by[0, s].overrides["agents.positions"]) for s in range(6)}) == 6
    # unpaired: the draws also depend on the grid point
    unpaired = plan_sweep(parse_sweep({**_toml(spec), "paired": False}, folder=tmp_path))
    u = {(c.grid_index, c.seed): c for c in unpaired}
    assert u[0, 0].params["control.k1"] != u[1, 0].params["control.k1"]


def _toml(spec):
    d = spec.to_dict()
    return {"base": d["base"], "runs": d["runs"], "grid": d["grid"], "random": d["random"],
            "initial": {"positions": {k: v for k, v in d["initial"]["positions"].items()}}}


def test_run_ids_survive_growing_the_sweep_and_adding_keys(tmp_path):
    small = {c.seed: c for c in plan_sweep(load_sweep(write_sweep(tmp_path, runs=3)))
             if c.grid_index == 0}
    big = {c.seed: c for c in plan_sweep(load_sweep(write_sweep(tmp_path, runs=6)))
           if c.grid_index == 0}
    assert all(small[s].run_id == big[s].run_id for s in small)
    # another random key leaves the existing keys' draws alone (one stream per key)
    text = SWEEP.format(runs=3) + "\n"
    text = text.replace("[initial]", "'control.k2' = {uniform = [2.0, 4.0]}\n[initial]")
    more = {c.seed: c for c in plan_sweep(load_sweep(write_sweep(tmp_path, text=text)))
            if c.grid_index == 0}
    for s in small:
        assert more[s].params["control.k1"] == small[s].params["control.k1"]
        assert more[s].overrides["agents.positions"] == small[s].overrides["agents.positions"]
        assert more[s].run_id != small[s].run_id


def test_plan_is_identical_in_another_process(tmp_path):
    path = write_sweep(tmp_path)
    here = [(c.run_id, c.params["control.k1"], c.params["initial.positions"])
            for c in plan_sweep(load_sweep(path))]
    code = (
        "import json, sys; from orcaform.sweep import load_sweep, plan_sweep; "
        f"p = plan_sweep(load_sweep({str(path)!r})); "
        "print(json.dumps([(c.run_id, c.params['control.k1'], c.params['initial.positions']) "
        "for c in p]))"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=60, check=True)
    assert [tuple(x) for x in json.loads(out.stdout)] == here


def test_flatten_metrics():
    flat = flatten_metrics({
        "a": {"b": np.float64(1.5), "c": [1, 2.5], "empty": {}},
        "long": [0.5] * 40,
        "ids": [2, 4],
        "none": [],
        "episodes": [{"agent": 1}],
        "arr": np.array([0.5, 1.5]),
        "phases": [None, 3.0],
    })
    assert flat == {"a.b": 1.5, "a.c.0": 1, "a.c.1": 2.5, "a.empty": None,
                    "long": json.dumps([0.5] * 40), "ids": "[2, 4]", "none": "[]",
                    "episodes": '[{"agent": 1}]', "arr.0": 0.5, "arr.1": 1.5,
                    "phases.0": None, "phases.1": 3.0}
    assert type(flat["a.b"]) is float


# ---------------------------------------------------------------------------- running


def test_reference_table_and_summary(reference, tmp_path):
    spec, outcome = reference
    table = outcome.table
    assert len(table) == 12 and outcome.n_ran == 12 and outcome.n_skipped == 0
    assert list(table.columns[:4]) == ["agents.time_horizon", "control.k1", "initial.positions",
                                       "seed"]
    assert list(table.columns[-4:]) == ["wall_time", "error", "grid_index", "run_id"]
    assert "metric.wall_time" in table and "metric.seed" not in table
    assert {"formation.error.0", "formation.error.1"} <= set(table.columns)
    assert list(zip(table["grid_index"], table["seed"])) == [(g, s) for g in (0, 1)
                                                            for s in range(6)]
    # the run that raises is recorded, with its error, and nothing else stops
    failed = table[table["error"].notna()]
    assert list(zip(failed["agents.time_horizon"], failed["seed"])) == [(2.0, 3)]
    assert failed["error"].iloc[0] == "RuntimeError: diverged at step 12"
    assert failed["collisions"].isna().all()
    assert outcome.n_failed == 1
    # the written table is the returned one
    pd.testing.assert_frame_equal(read_results(outcome.out_dir), table, check_dtype=False)
    # the summary, recomputed by hand from the fake runner's known answers
    s = outcome.summary.set_index("agents.time_horizon")
    assert s.loc[1.0, "runs"] == 6 and s.loc[1.0, "failed"] == 0 and s.loc[2.0, "failed"] == 1
    # rates are counts over runs: the same single rounding
    assert s.loc[1.0, "collision_rate"] == pytest.approx(2 / 6, rel=1e-15)  # seeds 0 and 3
    assert s.loc[2.0, "collision_rate"] == pytest.approx(1 / 5, rel=1e-15)  # seed 3 failed
    assert s.loc[1.0, "deadlock_rate"] == pytest.approx(2 / 6, rel=1e-15)  # seeds 1 and 5
    assert s.loc[2.0, "settled_rate"] == pytest.approx(4 / 5, rel=1e-15)  # seed 5 never settles
    k1 = table.set_index(["grid_index", "seed"])["control.k1"]
    for gi, th in ((0, 1.0), (1, 2.0)):
        ok = [sd for sd in range(5) if not (th == 2.0 and sd == 3)]
        settle = np.array([th * k1[gi, sd] for sd in ok])
        for q in (10, 50, 90):
            # the same linear interpolation of the same values: a rounding or two
            assert s.loc[th, f"settle_time_q{q}"] == pytest.approx(np.quantile(settle, q / 100),
                                                                   rel=1e-14)
    summary_csv = pd.read_csv(outcome.out_dir / "summary.csv")
    assert len(summary_csv) == 2


def test_dask_two_workers_equals_serial(reference, tmp_path, log_dir):
    spec, ref = reference
    outcome = run_sweep(spec, tmp_path / "out", workers=2, runner=fake_runner,
                        warm_up=fake_warm_up)
    pd.testing.assert_frame_equal(stable(outcome.table), stable(ref.table))
    runs, warms = pids(log_dir, "run"), pids(log_dir, "warm")
    # every run happened in one of two long-lived, warmed-up worker processes (not here)
    assert 1 <= len(runs) <= 2 and set(runs) <= set(warms) and os.getpid() not in runs
    assert all(len(v) == 1 for v in warms.values())
    assert sum(len(v) for v in runs.values()) == 12
    assert max(max(v) for v in runs.values()) >= 6  # a worker imported once, ran many
    assert sorted(p.name for p in outcome.out_dir.glob("*.png")) == [
        "scatter_control.k1.png", "vs_agents.time_horizon.png"]
    # a rerun finds everything done and runs nothing
    again = run_sweep(spec, tmp_path / "out", workers=2, runner=fake_runner, plots=False)
    assert again.n_ran == 0 and again.n_skipped == 12
    pd.testing.assert_frame_equal(again.table, outcome.table)


def test_existing_cluster_by_address(reference, tmp_path, log_dir):
    import logging

    from distributed import LocalCluster

    spec, ref = reference
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None, silence_logs=logging.CRITICAL) as cluster:
        outcome = run_sweep(spec, tmp_path / "out", scheduler=cluster.scheduler_address,
                            runner=fake_runner, warm_up=fake_warm_up, plots=False,
                            chunk_size=5)  # 5 cases per task: 3 tasks
        assert len(cluster.workers) == 1  # left running for its owner
    pd.testing.assert_frame_equal(stable(outcome.table), stable(ref.table))
    assert len(pids(log_dir, "warm")) == 1 and set(pids(log_dir, "run")) == set(
        pids(log_dir, "warm"))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_interrupt_then_resume_gives_the_uninterrupted_table(reference, tmp_path, log_dir, sig):
    """SIGINT: finished rows are flushed, exit 130.  SIGKILL of the client (no chance to
    flush): the rows persisted so far survive, the workers go away, the rest is rerun."""
    spec, ref = reference
    out = tmp_path / "out"
    script = tmp_path / "run.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(TESTS_DIR)!r})
        from test_sweep import slow_runner
        from orcaform.sweep import load_sweep, run_sweep
        if __name__ == "__main__":  # the workers are spawned: guard the main module
            try:
                run_sweep(load_sweep({spec.source!r}), {str(out)!r}, workers=2,
                          runner=slow_runner, flush_every=1, plots=False)
            except KeyboardInterrupt:
                sys.exit(130)
    """))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while len(_read_parts(out)) < 4:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no rows persisted in time"
            time.sleep(0.05)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == (130 if sig == signal.SIGINT else -signal.SIGKILL), err
    assert "Traceback" not in err
    persisted = {r["run_id"] for r in _read_parts(out)}
    assert 4 <= len(persisted) < 12
    # no worker outlives the interrupted sweep
    workers = set(pids(log_dir, "run"))
    deadline = time.monotonic() + 15
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers)
    resumed = run_sweep(spec, out, workers=2, runner=fake_runner, plots=False)
    assert resumed.n_skipped == len(persisted) and resumed.n_ran == 12 - len(persisted)
    assert resumed.table["run_id"].is_unique
    pd.testing.assert_frame_equal(stable(resumed.table), stable(ref.table))
    pd.testing.assert_frame_equal(stable(read_results(out)), stable(read_results(ref.out_dir)))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purpose
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def test_killed_worker_is_replaced_and_no_run_is_lost(reference, tmp_path, log_dir):
    spec, ref = reference
    outcome = run_sweep(spec, tmp_path / "out", workers=2, runner=kill_once_runner, plots=False)
    assert (log_dir / "killed").exists()
    pd.testing.assert_frame_equal(stable(outcome.table), stable(ref.table))


def test_a_run_that_keeps_killing_workers_is_recorded(reference, tmp_path, log_dir):
    import dask

    spec, ref = reference
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        outcome = run_sweep(spec, tmp_path / "out", workers=2, runner=kill_always_runner,
                            plots=False)
    table = outcome.table
    assert len(table) == 12 and table["run_id"].is_unique
    assert table.loc[table["seed"] == 1, "error"].str.startswith("KilledWorker").all()
    # with no failures allowed, a run that shared the dying worker may be failed too; every
    # row that did finish is the reference row
    good = table["error"].isna().to_numpy()
    assert good.sum() >= 7
    assert stable(table)[good].equals(stable(ref.table)[good])
    # rerunning with retry_errors runs only the failed cases again
    retried = run_sweep(spec, tmp_path / "out", workers=0, runner=fake_runner, plots=False,
                        retry_errors=True)
    assert retried.n_ran == 12 - good.sum()
    pd.testing.assert_frame_equal(stable(retried.table), stable(ref.table))


def test_growing_a_sweep_reuses_finished_runs(reference, tmp_path):
    spec, ref = reference
    out = tmp_path / "out"
    small = load_sweep(write_sweep(tmp_path, runs=3, name="small.toml"))
    first = run_sweep(small, out, workers=0, runner=fake_runner, plots=False)
    assert first.n_ran == 6
    grown = run_sweep(spec, out, workers=0, runner=fake_runner, plots=False)
    assert grown.n_skipped == 6 and grown.n_ran == 6
    pd.testing.assert_frame_equal(stable(grown.table), stable(ref.table))


def interrupting_runner(base: str, overrides: dict) -> dict:
    """Ctrl-C arriving during the 8th run (time horizon 2, seed 1)."""
    if overrides["agents.time_horizon"] == 2.0 and overrides["seed"] == 1:
        raise KeyboardInterrupt
    return fake_runner(base, overrides)


def test_rows_are_persisted_in_batches_and_compacted_at_the_end(reference, tmp_path):
    spec, ref = reference
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, workers=0, runner=interrupting_runner, flush_every=5,
                  flush_seconds=math.inf)
    parts = sorted((out / "parts").glob("part-*.parquet"))
    assert [len(pd.read_parquet(p)) for p in parts] == [5, 2]  # a batch, then the rest
    assert not list((out / "parts").glob(".*"))  # no temporary files left behind
    assert not (out / "results.parquet").exists()
    resumed = run_sweep(spec, out, workers=0, runner=fake_runner, plots=False)
    assert resumed.n_skipped == 7 and resumed.n_ran == 5
    pd.testing.assert_frame_equal(stable(resumed.table), stable(ref.table))
    parts = sorted((out / "parts").glob("part-*.parquet"))
    assert [len(pd.read_parquet(p)) for p in parts] == [12]
    assert json.loads((out / "sweep.json").read_text())["runs"] == 6


# ---------------------------------------------------------------------------- batches


def test_batch_size_default():
    from orcaform.sweep import MAX_BATCH, batch_size

    assert batch_size(12, 2) == 1  # small sweeps: one case per task, as before
    assert batch_size(160, 2) == 10
    assert batch_size(2000, 2) == MAX_BATCH
    assert batch_size(5, 0) == 1


def test_batches_give_the_same_table(reference, tmp_path, log_dir):
    # 4 cases per task on 2 workers: same rows as one case per task in this process.
    spec, ref = reference
    outcome = run_sweep(spec, tmp_path / "out", workers=2, runner=fake_runner,
                        warm_up=fake_warm_up, plots=False, chunk_size=4)
    pd.testing.assert_frame_equal(stable(outcome.table), stable(ref.table))


def test_a_killing_case_in_a_batch_fails_alone(reference, tmp_path, log_dir):
    # Both batches of 6 hold a seed-1 case, which kills its worker: as a whole each batch
    # would be 6 KilledWorker rows.  Split into one task per case, only the seed-1 cases (and
    # at most a case that shared the dying worker, as with batches of one: see
    # test_a_run_that_keeps_killing_workers_is_recorded) get the error.
    import dask

    spec, ref = reference
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        outcome = run_sweep(spec, tmp_path / "out", workers=2, runner=kill_always_runner,
                            plots=False, chunk_size=6)
    table = outcome.table
    assert len(table) == 12 and table["run_id"].is_unique
    assert table.loc[table["seed"] == 1, "error"].str.startswith("KilledWorker").all()
    good = table["error"].isna().to_numpy()
    assert good.sum() >= 7
    assert stable(table)[good].equals(stable(ref.table)[good])
