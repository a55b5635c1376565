"""Benchmark: orcaform's compute_velocities against pyrvo's do_step (RVO2, float32, C++).

Scenes (RVO2 Circle.cc parameters unless said otherwise):

* ``circle``: n agents evenly on a ring, goal the antipode; the ring radius keeps Circle.cc's
  arc spacing (250 agents on radius 200), so every agent starts with a handful of neighbours.
* ``crowd``: agents on a jittered square grid, spacing 4 radii, each walking to its mirror
  point through the centre; ``neighbor_dist`` chosen so that about 20 agents are in range and
  ``max_neighbors = 10`` of them are used.

Both simulators run the same scene side by side, each on its own trajectory; we time only
``do_step`` for pyrvo (not the Python loop that sets preferred velocities) and only
``compute_velocities`` for orcaform (validation included, the position update excluded).

Usage::

    python benchmarks/bench_orca.py            # n = 1e3, 1e4, 1e5
    python benchmarks/bench_orca.py --quick    # fewer steps, n = 1e3, 1e4
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numba
import numpy as np

from orcaform.orca import compute_velocities
from orcaform.orca.api import STAGE_FULL, STAGE_LINES, STAGE_NEIGHBORS, _prepare, _run
from orcaform.orca.neighbors import build_grid, choose_cell_size

CIRCLE = dict(time_step=0.25, radius=1.5, max_speed=2.0, neighbor_dist=15.0, max_neighbors=10,
              time_horizon=10.0, time_horizon_obst=10.0)
CROWD = dict(time_step=0.25, radius=0.5, max_speed=1.0, neighbor_dist=5.0, max_neighbors=10,
             time_horizon=2.0, time_horizon_obst=2.0)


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


def pref_velocities(pos, goal, max_speed):
    d = goal - pos
    dist = np.hypot(d[:, 0], d[:, 1])
    scale = np.where(dist > max_speed, max_speed / np.maximum(dist, 1e-300), 1.0)
    return d * scale[:, None]


def run_interleaved(pos0, goal, p, steps, threads):
    """Step pyrvo and orcaform side by side, each on its own trajectory.

    Every step is timed for pyrvo's ``do_step`` and for ``compute_velocities`` once per thread
    count in ``threads`` (the results are identical, so one orcaform trajectory serves all);
    interleaving keeps a changing machine load from favouring either side.  Returns the total
    seconds ``(pyrvo, {threads: orcaform})`` and orcaform's final ``(positions, velocities)``.
    """
    import pyrvo

    sim = pyrvo.RVOSimulator(p["time_step"], p["neighbor_dist"], p["max_neighbors"],
                             p["time_horizon"], p["time_horizon_obst"], p["radius"],
                             p["max_speed"])
    for x, y in pos0:
        sim.add_agent((float(x), float(y)))
    n = len(pos0)
    t_rvo = 0.0
    t_ours = {thr: 0.0 for thr in threads}
    pos = pos0.copy()
    vel = np.zeros_like(pos)
    for _ in range(steps):
        rvo_pos = np.array([sim.get_agent_position(i).to_tuple() for i in range(n)])
        rvo_pref = pref_velocities(rvo_pos, goal, p["max_speed"])
        for i in range(n):
            sim.set_agent_pref_velocity(i, (float(rvo_pref[i, 0]), float(rvo_pref[i, 1])))
        t0 = time.perf_counter()
        sim.do_step()
        t_rvo += time.perf_counter() - t0

        pref = pref_velocities(pos, goal, p["max_speed"])
        new = None
        for thr in threads:
            numba.set_num_threads(thr)
            t0 = time.perf_counter()
            out = compute_velocities(pos, vel, pref, **p)
            t_ours[thr] += time.perf_counter() - t0
            assert new is None or np.array_equal(new, out)
            new = out
        vel = new
        pos = pos + vel * p["time_step"]
    return t_rvo, t_ours, (pos, vel)


def breakdown(pos, vel, goal, p, repeats):
    """Seconds per call of: grid build, + neighbour search, + ORCA lines, + linear programs."""
    pref = pref_velocities(pos, goal, p["max_speed"])
    args = _prepare(pos, vel, pref, p["time_step"], p["radius"], p["max_speed"],
                    p["neighbor_dist"], p["max_neighbors"], p["time_horizon"],
                    p["time_horizon_obst"], None)
    nd, kmax = args[5], args[6]
    out = {}

    def best(fn):
        fn()
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return min(ts)

    out["grid"] = best(lambda: build_grid(args[0], choose_cell_size(args[0], nd, kmax)))
    out["neighbours"] = best(lambda: _run(args, STAGE_NEIGHBORS))
    out["lines"] = best(lambda: _run(args, STAGE_LINES))
    out["full"] = best(lambda: _run(args, STAGE_FULL))
    return out


def compile_times() -> tuple[float, float]:
    """(cold compile + first call, warm-cache first call) of compute_velocities, in fresh
    processes, with an empty numba cache directory for the cold run."""
    code = (
        "import time; t0 = time.perf_counter();"
        "import numpy as np; from orcaform.orca import compute_velocities;"
        "p = np.random.default_rng(0).uniform(-5, 5, (50, 2));"
        "compute_velocities(p, 0*p, 0*p+1, time_step=0.25, radius=0.3, max_speed=1.0,"
        " neighbor_dist=3.0, max_neighbors=5, time_horizon=2.0, time_horizon_obst=2.0);"
        "print(time.perf_counter() - t0)"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cold = float(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                    capture_output=True, text=True).stdout.split()[-1])
        warm = float(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                    capture_output=True, text=True).stdout.split()[-1])
    return cold, warm


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run (n <= 1e4, few steps)")
    ap.add_argument("--sizes", type=int, nargs="*", default=None)
    ap.add_argument("--no-compile", action="store_true", help="skip the compile-time runs")
    args = ap.parse_args(argv)
    sizes = args.sizes or ([1000, 10000] if args.quick else [1000, 10000, 100000])
    max_threads = min(2, numba.config.NUMBA_NUM_THREADS)

    if not args.no_compile:
        cold, warm = compile_times()
        print(f"numba: cold compile + first call {cold:.2f} s; warm-cache start {warm:.2f} s")

    # Compile in this process before timing.
    pos, goal, p = make_scene("crowd", 64)
    compute_velocities(pos, pos * 0.0, -pos, **p)

    threads = sorted({1, max_threads})
    print()
    print("| scene | n | steps | pyrvo M agent-steps/s | orcaform 1 thread | ratio | "
          f"orcaform {max_threads} threads | ratio |")
    print("|---|---|---|---|---|---|---|---|")
    details = []
    for kind in ("circle", "crowd"):
        for n in sizes:
            steps = min(100, max(3, int((2e5 if args.quick else 1e6) // n)))
            pos0, goal, p = make_scene(kind, n)
            t_rvo, t_ours, state = run_interleaved(pos0, goal, p, steps, threads)
            r_rvo = n * steps / t_rvo
            r1 = n * steps / t_ours[1]
            r2 = n * steps / t_ours[max_threads]
            print(f"| {kind} | {n} | {steps} | {r_rvo / 1e6:.3f} | {r1 / 1e6:.3f} | "
                  f"{r1 / r_rvo:.2f}x | {r2 / 1e6:.3f} | {r2 / r_rvo:.2f}x |", flush=True)
            numba.set_num_threads(1)
            details.append((kind, n, breakdown(state[0], state[1], goal, p, 3 if n > 1e4 else 7)))
            numba.set_num_threads(max_threads)

    print()
    print("Breakdown on 1 thread at the final state (ms per call; stages are cumulative runs):")
    print("| scene | n | grid build | neighbour search | ORCA lines | linear programs | total |")
    print("|---|---|---|---|---|---|---|")
    for kind, n, b in details:
        search = b["neighbours"] - b["grid"]
        lines = b["lines"] - b["neighbours"]
        lps = b["full"] - b["lines"]
        print(f"| {kind} | {n} | {b['grid'] * 1e3:.2f} | {search * 1e3:.2f} | "
              f"{lines * 1e3:.2f} | {lps * 1e3:.2f} | {b['full'] * 1e3:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
