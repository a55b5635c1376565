"""Sweep throughput: runs per second with 0 (in-process), 1 and 2 Dask workers.

    python benchmarks/bench_sweep.py [--runs 40] [--workers 0 1 2] [--json out.json]
    python benchmarks/bench_sweep.py --end-to-end 500 [--peer-runs 20]

``--end-to-end R``: the shipped ``paper-1-horizons`` sweep with ``runs = R`` (4 horizons, so
4R runs) through ``python -m orcaform sweep FILE --workers 2 --no-progress``, timed from the
command's start to its exit (interpreter start, imports, Dask cluster, warm-up, runs, results,
summary and plots), against the peer of ``bench_small_run.py`` -- a plain pyrvo + numpy loop
of the same method -- run in this process on the first ``--peer-runs`` cases of the same sweep
(their random starts and horizons), before and after the sweep; reported: both runs/s and
their ratio.

Runs the same sweep (paper-1, 200 s = 4000 steps per run, random starts in a 30 m box, the
Table 1 time horizon) once per worker count, each into a fresh folder, and reports the
running phase's runs/s (cluster start-up and warm-up excluded, reported separately), the
speed-up over one worker, and for comparison the cost of one run in a fresh Python process (what
a shell loop over ``orcaform run`` pays: import + numba cache load per run).  The machine's load
average is printed because other work on the same cores changes the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from orcaform.sweep import parse_sweep, run_sweep

SWEEP = {
    "name": "bench",
    "base": "paper-1",
    "runs": 40,
    "initial": {"positions": {"box": [[-15.0, -15.0], [15.0, 15.0]], "min_spacing": 1.0}},
}


def fresh_process_run_seconds() -> float:
    code = (
        "from orcaform.sweep import default_runner; "
        "default_runner('paper-1', {'seed': 0})"
    )
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True)
    return time.perf_counter() - t0


def peer_runs_per_second(cases) -> tuple[float, float]:
    """Runs per second of the pyrvo + numpy loop (bench_small_run.py) on these sweep cases:
    by wall clock and by this process's CPU time."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_small_run import pyrvo_numpy_run
    from orcaform.scenario import load_scenario

    scenarios = [load_scenario(c.base, dict(c.overrides)) for c in cases]
    pyrvo_numpy_run(scenarios[0])  # warm-up
    c0 = time.process_time()
    t0 = time.perf_counter()
    for sc in scenarios:
        pyrvo_numpy_run(sc)
    return (len(scenarios) / (time.perf_counter() - t0),
            len(scenarios) / (time.process_time() - c0))


def end_to_end(runs: int, peer_runs: int) -> dict:
    from importlib import resources

    from orcaform.sweep import load_sweep, plan_sweep

    shipped = Path(str(resources.files("orcaform") / "sweeps" / "paper-1-horizons.toml"))
    text = shipped.read_text().replace("runs = 200", f"runs = {runs}")
    assert f"runs = {runs}" in text
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "paper-1-horizons.toml"
        path.write_text(text)
        cases = plan_sweep(load_sweep(path))
        # every horizon in the peer sample, as in the sweep
        sample = [cases[(i % 4) * runs + i // 4] for i in range(min(peer_runs, len(cases)))]
        load0 = os.getloadavg()
        peer_before, peer_cpu_before = peer_runs_per_second(sample)
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "orcaform", "sweep", str(path), "--workers", "2",
                        "--out", str(Path(tmp) / "out"), "--no-progress"], check=True,
                       stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        peer_after, peer_cpu_after = peer_runs_per_second(sample)
    # CPU seconds of the sweep's processes (the command, its Dask workers): what it costs
    # whatever else runs on the machine; on two otherwise idle cores the wall time would be
    # at least half of it
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    ours = len(cases) / wall
    peer = (peer_before + peer_after) / 2
    peer_cpu = (peer_cpu_before + peer_cpu_after) / 2
    ours_cpu = len(cases) / (cpu / 2)
    out = {"runs": len(cases), "wall_seconds": wall, "runs_per_second": ours,
           "peer_runs_per_second_before": peer_before, "peer_runs_per_second_after": peer_after,
           "ratio": ours / peer, "cpu_seconds": cpu, "runs_per_second_of_two_cores": ours_cpu,
           "peer_runs_per_cpu_second": peer_cpu, "cpu_ratio": ours_cpu / peer_cpu,
           "loadavg_before": load0, "loadavg_after": os.getloadavg()}
    print(f"orcaform sweep, {len(cases)} paper-1 runs on 2 workers, end to end: {wall:.1f} s = "
          f"{ours:.1f} runs/s")
    print(f"pyrvo + numpy loop, one process: {peer_before:.2f} runs/s before, {peer_after:.2f} "
          f"after ({len(sample)} runs each)")
    print(f"ratio: {ours / peer:.1f}x; load average {load0} before, {out['loadavg_after']} after")
    print(f"by CPU time: the sweep's processes used {cpu:.1f} s = {ours_cpu:.1f} runs per "
          f"second of two cores; the peer {peer_cpu:.2f} runs per CPU second; ratio "
          f"{ours_cpu / peer_cpu:.1f}x")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--runs", type=int, default=40, help="runs per measurement (default 40)")
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--repeat", type=int, default=1,
                    help="measure each worker count this many times, interleaved (1 2 1 2 ...), "
                    "and report the median: other load on the machine then biases no count")
    ap.add_argument("--json", type=Path, help="also write the numbers here")
    ap.add_argument("--end-to-end", type=int, metavar="R", default=None,
                    help="time `orcaform sweep` of paper-1-horizons with runs = R (4R runs) "
                    "against the pyrvo + numpy loop instead")
    ap.add_argument("--peer-runs", type=int, default=20)
    args = ap.parse_args()
    if args.end_to_end:
        result = end_to_end(args.end_to_end, args.peer_runs)
        if args.json:
            args.json.write_text(json.dumps(result, indent=2) + "\n")
        return

    spec = parse_sweep({**SWEEP, "runs": args.runs}, name="bench")
    results = {"runs": args.runs, "cpu_count": os.cpu_count(), "loadavg_before": os.getloadavg()}
    samples: dict[int, list[dict[str, float]]] = {w: [] for w in args.workers}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeat):
            for w in args.workers:
                t0 = time.perf_counter()
                outcome = run_sweep(spec, Path(tmp) / f"w{w}-{rep}", workers=w, plots=False)
                total = time.perf_counter() - t0
                assert outcome.n_ran == args.runs and outcome.n_failed == 0
                sample = {
                    "runs_per_second": outcome.runs_per_second,
                    "running_seconds": outcome.elapsed,
                    "total_seconds": total,
                    "overhead_seconds": total - outcome.elapsed,
                    "mean_run_wall_time": float(outcome.table["wall_time"].mean()),
                }
                samples[w].append(sample)
                print(
                    f"workers={w}: {sample['runs_per_second']:6.2f} runs/s "
                    f"({outcome.elapsed:.1f} s running, {sample['overhead_seconds']:.1f} s "
                    f"start-up, warm-up and writing; mean run {sample['mean_run_wall_time']:.3f}"
                    f" s; load {os.getloadavg()[0]:.2f})",
                    flush=True,
                )
    per_workers = {
        w: {k: statistics.median(s[k] for s in v) for k in v[0]} | {"samples": v}
        for w, v in samples.items()
    }
    results["workers"] = per_workers
    if 1 in per_workers and 2 in per_workers:
        speedup = per_workers[2]["runs_per_second"] / per_workers[1]["runs_per_second"]
        results["speedup_2_over_1"] = speedup
        print(f"median runs/s: 1 worker {per_workers[1]['runs_per_second']:.2f}, 2 workers "
              f"{per_workers[2]['runs_per_second']:.2f}; speed-up {speedup:.2f}x")
    fresh = fresh_process_run_seconds()
    results["fresh_process_run_seconds"] = fresh
    print(f"one run in a fresh process (import + cache load + run): {fresh:.2f} s")
    results["loadavg_after"] = os.getloadavg()
    print(f"load average before/after: {results['loadavg_before']} / {results['loadavg_after']}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":  # the Dask workers are spawned: guard the main module
    main()
