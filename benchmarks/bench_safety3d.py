"""Benchmark: the 3-D safety layer's cost relative to the ORCA-3D step it follows.

Scene: ``swarm`` of ``benchmarks/bench_orca3d.py`` (agents on a jittered cubic lattice,
spacing 4 radii, each flying to its mirror point through the centre; dt 0.25 s), the dense
3-D crossing scene.  Every step runs ORCA-3D (``orcaform.orca3d.compute_velocities``) and
then the safety layer (``orcaform.safety3d.safe_velocities3``) on the same state; both are
timed in the same loop, so machine load hits both alike, and the ratio is reported with the
load average.  ``--small`` times the layer's driver alone on small crowds, the brute-force
pair search against the 3-D grid (which places ``orcaform.safety3d._BRUTE_MIN/_MAX``).

Usage::

    python benchmarks/bench_safety3d.py                   # n = 1e4, 1e5; 1 and 2 threads
    python benchmarks/bench_safety3d.py --sizes 100000 --steps 20
    python benchmarks/bench_safety3d.py --small
"""

from __future__ import annotations

import argparse
import os
import time

import numba
import numpy as np

from bench_orca3d import SWARM, make_scene, pref_velocities
from orcaform.orca3d import compute_velocities
from orcaform.safety3d import safe_velocities3, safety3_driver


def run(n: int, steps: int, threads: int, warm: int = 3) -> dict:
    pos, goal, p = make_scene("swarm", n)
    vel = np.zeros_like(pos)
    t_orca = t_safe = 0.0
    acted = 0
    numba.set_num_threads(threads)
    for k in range(warm + steps):
        pref = pref_velocities(pos, goal, p["max_speed"])
        t0 = time.perf_counter()
        v = compute_velocities(pos, vel, pref, **p)
        t1 = time.perf_counter()
        v_safe, changed = safe_velocities3(pos, v, time_step=p["time_step"],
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


def small(sizes: list[int], reps: int = 3000) -> None:
    """Time per call of the layer's driver on small swarms, the brute-force pair search
    against the 3-D grid, in turns within the same loop, alternating which goes first (to
    place ``_BRUTE_MIN`` and ``_BRUTE_MAX``)."""
    numba.set_num_threads(1)
    print("| n | brute force (us) | grid (us) | grid / brute |")
    print("|---|---|---|---|")
    for n in sizes:
        pos, goal, p = make_scene("swarm", n)
        # a crowded moment: everybody heads for the centre at full speed
        v = pref_velocities(pos, np.zeros_like(pos), p["max_speed"])
        rad = np.full(n, p["radius"])
        speed = np.full(n, p["max_speed"])
        e4, e6 = np.zeros((0, 4)), np.zeros((0, 6))
        out = np.empty((n, 3))
        changed = np.zeros(n, dtype=bool)
        t = {True: 0.0, False: 0.0}
        for k in range(reps + 100):
            for brute in ((True, False) if k % 2 else (False, True)):
                t0 = time.perf_counter()
                safety3_driver(pos, v, rad, speed, p["time_step"], e4, e6, True, brute, out,
                               changed)
                if k >= 100:
                    t[brute] += time.perf_counter() - t0
        b, g = 1e6 * t[True] / reps, 1e6 * t[False] / reps
        print(f"| {n} | {b:.1f} | {g:.1f} | {g / b:.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--small", action="store_true")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}; "
          f"swarm scene, radius {SWARM['radius']}, dt {SWARM['time_step']}")
    if args.small:
        small([4, 8, 16, 32, 64, 128, 256, 512, 1024, 2048])
        return
    print("| n | threads | steps | ORCA-3D step (ms) | safety layer (ms) | safety / ORCA-3D | "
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
