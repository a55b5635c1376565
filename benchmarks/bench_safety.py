"""Benchmark: the safety layer's cost relative to the ORCA step it follows.

Scene: ``crowd`` of ``benchmarks/bench_orca.py`` (agents on a jittered square grid, spacing 4
radii, each walking to its mirror point through the centre; RVO2-like parameters, dt 0.25 s),
the dense crossing scene.  Every step runs ORCA (``orcaform.orca.compute_velocities``) and then
the safety layer (``orcaform.safety.safe_velocities``) on the same state; both are timed in the
same loop, so machine load hits both alike, and the ratio is reported with the load average.

Usage::

    python benchmarks/bench_safety.py                   # n = 1e4, 1e5; 1 and 2 threads
    python benchmarks/bench_safety.py --sizes 100000 --steps 20
"""

from __future__ import annotations

import argparse
import os
import time

import numba
import numpy as np

from bench_orca import CROWD, make_scene, pref_velocities
from orcaform.orca import compute_velocities
from orcaform.safety import safe_velocities


def run(n: int, steps: int, threads: int, warm: int = 3) -> dict:
    pos, goal, p = make_scene("crowd", n)
    vel = np.zeros_like(pos)
    t_orca = t_safe = 0.0
    acted = 0
    numba.set_num_threads(threads)
    for k in range(warm + steps):
        pref = pref_velocities(pos, goal, p["max_speed"])
        t0 = time.perf_counter()
        v = compute_velocities(pos, vel, pref, **p)
        t1 = time.perf_counter()
        v_safe, changed = safe_velocities(pos, vel, v, time_step=p["time_step"],
                                          radius=p["radius"], max_speed=p["max_speed"],
                                          return_changed=True)
        t2 = time.perf_counter()
        if k >= warm:
            t_orca += t1 - t0
            t_safe += t2 - t1
            acted += int(changed.sum())
        vel = v_safe
        pos = pos + v_safe * p["time_step"]
    return {"n": n, "threads": threads, "steps": steps, "orca_ms": 1e3 * t_orca / steps,
            "safety_ms": 1e3 * t_safe / steps, "ratio": t_safe / t_orca,
            "acted_per_step": acted / steps}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}; "
          f"crowd scene, radius {CROWD['radius']}, dt {CROWD['time_step']}")
    print("| n | threads | steps | ORCA step (ms) | safety layer (ms) | safety / ORCA | "
          "agents altered per step |")
    print("|---|---|---|---|---|---|---|")
    for n in args.sizes:
        for th in args.threads:
            r = run(n, args.steps, th)
            print(f"| {r['n']} | {r['threads']} | {r['steps']} | {r['orca_ms']:.2f} | "
                  f"{r['safety_ms']:.2f} | {100 * r['ratio']:.1f} % | "
                  f"{r['acted_per_step']:.0f} |")
    print(f"load average after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
