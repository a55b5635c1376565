"""Benchmark: per-agent cost of one ORCA step from 10 000 to 2 000 000 agents, one thread.

The dense crossing scene of ``bench_orca.py`` (``crowd``: a jittered square lattice, spacing 4
radii, every agent walking to its mirror point; about 20 agents within the neighbour distance,
10 used).  For each crowd size, orcaform's ``compute_velocities`` (validation included) and
pyrvo's ``do_step`` (RVO2, float32 C++, single-threaded) step the same scene, each on its own
trajectory, in alternating blocks, so that a changing machine load hits both alike, timed by
this process's CPU time (both run on its one thread; ``--wall`` for the wall clock).  Reported:
millions of agent-steps per second, the ratio to pyrvo, orcaform's throughput relative to
100 000 agents, and the memory orcaform allocates per agent (peak of the first call, traced by
``tracemalloc``: the workspace, the broadcast parameters and the result; not the caller's
state arrays).

Usage::

    python benchmarks/bench_orca_scale.py                      # 1e4 1e5 5e5 7e5 1e6 2e6
    python benchmarks/bench_orca_scale.py --sizes 100000 1000000 --no-pyrvo-above 1000000
"""

from __future__ import annotations

import argparse
import os
import time
import tracemalloc

import numba
import numpy as np

from bench_orca import make_scene, pref_velocities
from orcaform.orca import compute_velocities

# Both engines run on this process's one thread, so its CPU time is the time they computed,
# whatever else the machine's cores were doing (on a shared machine the wall clock measures
# the load as much as the code).  Both clocks are reported.
CLOCK = time.process_time


def orcaform_steps(pos, vel, goal, p, steps):
    """Time ``steps`` consecutive calls; returns (seconds, positions, velocities)."""
    t = 0.0
    for _ in range(steps):
        pref = pref_velocities(pos, goal, p["max_speed"])
        t0 = CLOCK()
        vel = compute_velocities(pos, vel, pref, **p)
        t += CLOCK() - t0
        pos = pos + vel * p["time_step"]
    return t, pos, vel


def pyrvo_steps(sim, n, goal, p, steps):
    """Time ``steps`` calls of ``do_step`` (the Python loop setting preferred velocities is not
    timed)."""
    t = 0.0
    for _ in range(steps):
        rvo_pos = np.array([sim.get_agent_position(i).to_tuple() for i in range(n)])
        rvo_pref = pref_velocities(rvo_pos, goal, p["max_speed"])
        for i in range(n):
            sim.set_agent_pref_velocity(i, (float(rvo_pref[i, 0]), float(rvo_pref[i, 1])))
        t0 = CLOCK()
        sim.do_step()
        t += CLOCK() - t0
    return t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="*",
                    default=[10_000, 100_000, 500_000, 700_000, 1_000_000, 2_000_000])
    ap.add_argument("--agent-steps", type=float, default=4e6,
                    help="orcaform agent-steps per size (default 4e6; at least 3 steps)")
    ap.add_argument("--rounds", type=int, default=2,
                    help="alternating blocks per engine and size (default 2)")
    ap.add_argument("--wall", action="store_true",
                    help="time with the wall clock instead of this process's CPU time")
    ap.add_argument("--no-pyrvo-above", type=int, default=None,
                    help="skip pyrvo for larger crowds (it takes ~3 s per step at 1M)")
    args = ap.parse_args(argv)
    global CLOCK
    if args.wall:
        CLOCK = time.perf_counter
    numba.set_num_threads(1)
    import pyrvo

    # Load the compiled drivers from numba's cache (or compile them) before anything is traced.
    pos, goal, p = make_scene("crowd", 2048)
    compute_velocities(pos, pos * 0.0, -pos, **p)
    print(f"load average before: {os.getloadavg()}; clock: "
          f"{'wall' if args.wall else 'CPU time of this process'}")
    print("| n | steps (orcaform / pyrvo) | pyrvo M agent-steps/s | orcaform M agent-steps/s "
          "| ratio | orcaform vs 100k | orcaform bytes/agent |")
    print("|---|---|---|---|---|---|---|")
    ref = None
    rows = []
    for n in args.sizes:
        pos, goal, p = make_scene("crowd", n)
        vel = np.zeros_like(pos)
        # First call untimed (allocates the workspace), with the allocation traced.
        tracemalloc.start()
        vel = compute_velocities(pos, vel, pref_velocities(pos, goal, p["max_speed"]), **p)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        pos = pos + vel * p["time_step"]
        block = max(1, int(args.agent_steps / n / args.rounds))
        rvo_block = max(1, min(block, int(4e6 / n)))
        use_rvo = args.no_pyrvo_above is None or n <= args.no_pyrvo_above
        sim = None
        if use_rvo:
            sim = pyrvo.RVOSimulator(p["time_step"], p["neighbor_dist"], p["max_neighbors"],
                                     p["time_horizon"], p["time_horizon_obst"], p["radius"],
                                     p["max_speed"])
            p0, _, _ = make_scene("crowd", n)
            for x, y in p0:
                sim.add_agent((float(x), float(y)))
            pyrvo_steps(sim, n, goal, p, 1)  # (its first step builds the k-d tree storage)
        t_ours = t_rvo = 0.0
        s_ours = s_rvo = 0
        for _ in range(args.rounds):
            dt, pos, vel = orcaform_steps(pos, vel, goal, p, block)
            t_ours += dt
            s_ours += block
            if sim is not None:
                t_rvo += pyrvo_steps(sim, n, goal, p, rvo_block)
                s_rvo += rvo_block
        r_ours = n * s_ours / t_ours
        if n == 100_000:
            ref = r_ours
        r_rvo = n * s_rvo / t_rvo if sim is not None else float("nan")
        rows.append((n, r_ours))
        rel = f"{r_ours / ref:.2f}" if ref else "-"
        print(f"| {n} | {s_ours} / {s_rvo} | {r_rvo / 1e6:.3f} | {r_ours / 1e6:.3f} | "
              f"{r_ours / r_rvo:.2f}x | {rel} | {peak / n:.0f} |", flush=True)
        del sim
    if ref:
        print("orcaform throughput relative to 100k: "
              + ", ".join(f"{n}: {r / ref:.2f}" for n, r in rows))
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
