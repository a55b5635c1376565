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


def run_interleaved(pos0, goal, p, steps, n_threads, block=1):
    """Step pyrvo and orcaform (on ``n_threads`` numba threads) side by side, each on its own
    trajectory, timing pyrvo's ``do_step`` and orcaform's ``compute_velocities`` in turns of
    ``block`` consecutive steps, so that a changing machine load hits both alike.  Returns
    ``(t_pyrvo, t_orcaform)`` in seconds and orcaform's final ``(positions, velocities)``.

    Why blocks: with ``block = 1`` every orcaform call follows a long pyrvo step (plus its
    Python loop), during which numba's OpenMP worker threads go to sleep; waking them costs
    80 us at the median and over 1 ms in the slowest tenth on this VM, as much as a whole
    10 000-agent call.  A user's loop calls ``compute_velocities`` back to back, so the
    default times each engine over a few consecutive steps.
    """
    import pyrvo

    sim = pyrvo.RVOSimulator(p["time_step"], p["neighbor_dist"], p["max_neighbors"],
                             p["time_horizon"], p["time_horizon_obst"], p["radius"],
                             p["max_speed"])
    for x, y in pos0:
        sim.add_agent((float(x), float(y)))
    n = len(pos0)
    numba.set_num_threads(n_threads)
    t_rvo = 0.0
    t_ours = 0.0
    pos = pos0.copy()
    vel = np.zeros_like(pos)
    done = 0
    while done < steps:
        k = min(block, steps - done)
        for _ in range(k):
            rvo_pos = np.array([sim.get_agent_position(i).to_tuple() for i in range(n)])
            rvo_pref = pref_velocities(rvo_pos, goal, p["max_speed"])
            for i in range(n):
                sim.set_agent_pref_velocity(i, (float(rvo_pref[i, 0]), float(rvo_pref[i, 1])))
            t0 = time.perf_counter()
            sim.do_step()
            t_rvo += time.perf_counter() - t0
        for _ in range(k):
            pref = pref_velocities(pos, goal, p["max_speed"])
            t0 = time.perf_counter()
            vel = compute_velocities(pos, vel, pref, **p)
            t_ours += time.perf_counter() - t0
            pos = pos + vel * p["time_step"]
        done += k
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
    """(cold compile + first calls, warm-cache first calls) of compute_velocities in fresh
    processes (import included), with an empty numba cache directory for the cold run."""
    code = (
        "import time; t0 = time.perf_counter();"
        "import numpy as np; from orcaform.orca import compute_velocities;"
        "kw = dict(time_step=0.25, radius=0.3, max_speed=1.0, neighbor_dist=3.0,"
        " max_neighbors=5, time_horizon=2.0, time_horizon_obst=2.0);"
        "rng = np.random.default_rng(0);"
        # 50 agents run the serial driver, 2000 the parallel one: compile both.
        "[compute_velocities(p, 0*p, 0*p+1, **kw) for p in"
        " (rng.uniform(-5, 5, (50, 2)), rng.uniform(-50, 50, (2000, 2)))];"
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
    ap.add_argument("--block", type=int, default=None,
                    help="consecutive steps per engine before switching (default: a quarter "
                    "of the steps, at most 10; 1 = strict step-by-step alternation)")
    args = ap.parse_args(argv)
    sizes = args.sizes or ([1000, 10000] if args.quick else [1000, 10000, 100000])
    max_threads = min(2, numba.config.NUMBA_NUM_THREADS)

    if not args.no_compile:
        cold, warm = compile_times()
        print(f"numba: cold compile + first call {cold:.2f} s; warm-cache start {warm:.2f} s")

    # Compile (or load from the cache) both drivers before timing.
    for n_warm in (64, 2048):
        pos, goal, p = make_scene("crowd", n_warm)
        compute_velocities(pos, pos * 0.0, -pos, **p)

    print()
    print("| scene | n | steps | threads | pyrvo M agent-steps/s | orcaform M agent-steps/s "
          "| ratio |")
    print("|---|---|---|---|---|---|---|")
    details = []
    for kind in ("circle", "crowd"):
        for n in sizes:
            steps = min(100, max(3, int((2e5 if args.quick else 1e6) // n)))
            pos0, goal, p = make_scene(kind, n)
            for thr in sorted({1, max_threads}):
                block = args.block or max(1, min(10, steps // 4))
                t_rvo, t_ours, state = run_interleaved(pos0, goal, p, steps, thr, block)
                r_rvo = n * steps / t_rvo
                r_ours = n * steps / t_ours
                print(f"| {kind} | {n} | {steps} | {thr} | {r_rvo / 1e6:.3f} | "
                      f"{r_ours / 1e6:.3f} | {r_ours / r_rvo:.2f}x |", flush=True)
            numba.set_num_threads(1)
            details.append((kind, n, breakdown(state[0], state[1], goal, p, 5)))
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
