"""Benchmark: orcaform.avo.compute_velocities against a native AVO2 build (float32, C++).

Scenes:

* ``circle``: AVO2's Circle.cc parameters (radius 1.5, max speed 4, max accel 2, accel
  interval 2, neighbour distance 15, 10 neighbours, horizon 10, dt 0.25), n agents at rest on
  a ring of Circle.cc's arc spacing (250 agents on radius 200), goal the antipode;
* ``crowd``: a jittered square grid, spacing 4 radii (radius 0.5), every agent walking to its
  mirror point; max speed 1, max accel 1, accel interval 0.25, neighbour distance 5 (about 20
  agents in range), 10 neighbours, horizon 2.

Preferred velocities follow Circle.cc's rule (unit direction to the goal, ``g`` itself within
1 m).  The native peer is a small driver around the unmodified AVO2 sources, built outside the
repository (never committed)::

    g++ -O3 -DNDEBUG -std=c++17 -fopenmp -Isrc src/*.cc bench_driver.cc -o bench_avo2

(``bench_driver.cc`` reads ``n`` lines ``px py gx gy`` on stdin, runs the steps and prints the
mean seconds per ``doStep``; the thread count comes from ``OMP_NUM_THREADS``).  Pass its path
with ``--native``; without it (or when it is missing) only orcaform is timed.  Timed: AVO2's
``doStep`` alone, orcaform's ``compute_velocities`` (validation included, update excluded),
each on its own trajectory from the same start.  The two engines alternate ``--repeats`` times
per case and the best (least disturbed) time of each is kept, so that both see the same load;
the load average is printed, since the machine is shared.

Usage::

    python benchmarks/bench_avo.py --native /work/native/avo2/bench_avo2
    python benchmarks/bench_avo.py --sizes 10000 --steps 20 --threads 1
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numba
import numpy as np

from orcaform.avo import AvoSolver

CIRCLE = dict(time_step=0.25, radius=1.5, max_speed=4.0, max_accel=2.0, accel_interval=2.0,
              neighbor_dist=15.0, max_neighbors=10, time_horizon=10.0)
CROWD = dict(time_step=0.25, radius=0.5, max_speed=1.0, max_accel=1.0, accel_interval=0.25,
             neighbor_dist=5.0, max_neighbors=10, time_horizon=2.0)


def make_scene(kind: str, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    if kind == "circle":
        ring = n * (2.0 * np.pi * 200.0 / 250.0) / (2.0 * np.pi)
        ang = 2.0 * np.pi * np.arange(n) / n
        pos = ring * np.column_stack([np.cos(ang), np.sin(ang)])
        return pos, -pos, CIRCLE
    side = int(np.ceil(np.sqrt(n)))
    spacing = 4.0 * CROWD["radius"]
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    pos = (g - g.mean(axis=0)) * spacing
    pos = pos + rng.uniform(-0.25, 0.25, pos.shape) * spacing
    return pos, -pos, CROWD


def pref_velocities(pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
    g = goal - pos
    far = np.sum(g * g, axis=1) > 1.0
    g[far] /= np.sqrt(np.sum(g[far] ** 2, axis=1))[:, None]
    return g


def time_orcaform(kind: str, n: int, steps: int, threads: int) -> float:
    pos, goal, p = make_scene(kind, n)
    vel = np.zeros_like(pos)
    solver = AvoSolver(n, **p)
    numba.set_num_threads(threads)
    solver(pos, vel, pref_velocities(pos, goal))  # warm-up (compiled already, caches)
    total = 0.0
    for _ in range(steps):
        pref = pref_velocities(pos, goal)
        t0 = time.perf_counter()
        new = solver(pos, vel, pref)
        total += time.perf_counter() - t0
        vel = new
        pos = pos + new * p["time_step"]
    return total / steps


def time_native(binary: Path, kind: str, n: int, steps: int, threads: int) -> float:
    pos, goal, _ = make_scene(kind, n)
    text = "\n".join(f"{a:.9g} {b:.9g} {c:.9g} {d:.9g}"
                     for (a, b), (c, d) in zip(pos, goal))
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    out = subprocess.run([str(binary), kind, str(n), str(steps)], input=text, text=True,
                         capture_output=True, env=env, check=True)
    return float(out.stdout.strip())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--native", type=Path, default=None, help="path of the AVO2 driver")
    ap.add_argument("--sizes", type=int, nargs="*", default=[10_000, 100_000])
    ap.add_argument("--scenes", nargs="*", default=["circle", "crowd"])
    ap.add_argument("--threads", type=int, nargs="*", default=[1, 2])
    ap.add_argument("--steps", type=int, default=None, help="steps per case (default: 20 at "
                    "10k agents, 5 at 100k)")
    ap.add_argument("--repeats", type=int, default=3, help="alternations per case (best kept)")
    args = ap.parse_args(argv)
    native = args.native if args.native is not None and args.native.is_file() else None
    if args.native is not None and native is None:
        print(f"native AVO2 driver {args.native} not found: timing orcaform only",
              file=sys.stderr)
    print(f"load average {os.getloadavg()[0]:.2f}, numba threads available "
          f"{numba.config.NUMBA_NUM_THREADS}")
    print("| scene | n | steps | threads | AVO2 M agent-steps/s | orcaform M agent-steps/s "
          "| ratio |")
    print("|---|---|---|---|---|---|---|")
    for kind in args.scenes:
        for n in args.sizes:
            steps = args.steps or (20 if n <= 10_000 else 5)
            for t in args.threads:
                t = min(t, numba.config.NUMBA_NUM_THREADS)
                ours = peer = None
                for _ in range(max(args.repeats, 1)):
                    x = time_orcaform(kind, n, steps, t)
                    ours = x if ours is None else min(ours, x)
                    if native:
                        y = time_native(native, kind, n, steps, t)
                        peer = y if peer is None else min(peer, y)
                rate = n / ours / 1e6
                prate = f"{n / peer / 1e6:.3f}" if peer else "-"
                ratio = f"{peer / ours:.2f}x" if peer else "-"
                print(f"| {kind} | {n} | {steps} | {t} | {prate} | {rate:.3f} | {ratio} |",
                      flush=True)
    print(f"load average {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
