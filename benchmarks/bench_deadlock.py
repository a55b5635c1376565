"""Benchmark: the jam resolver -- what it costs per step, and how well each mechanism works.

``cost``: one ``jam_update`` step (detection for every agent, the compiled kernel) against one
ORCA step (``compute_velocities``) on the same crowd, measured in the same run, for n agents
on a jittered grid (spacing 3 radii, about 6 neighbours each).  Reported: median ms of each
and the ratio.

``cases``: the five jams of issue 13 (circle 1000 s, blocks 1200 s, paper-1 with 0.5 s
horizons, the ring of 24, the triangle swap) under each resolver variant: ``off`` (plain
RVO2), ``default``, ``side-only`` (no escalation), ``perturb`` (seeded random turns only) and
``side-60`` (a 60 degree first turn).  Reported: the time at which every agent is within the
case's tolerance of its target for good (``never`` when that does not happen by the end), the
number of episodes and the smallest clearance.  Whatever the other layers of the default step
are (the safety layer, when present) is on in every variant.

Usage::

    python benchmarks/bench_deadlock.py cost [--sizes 1000 10000 100000]
    python benchmarks/bench_deadlock.py cases [--variants off default ...] [--only ring24 ...]
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import numpy as np

from orcaform import Simulation, load_scenario
from orcaform.deadlock import JamParams, JamResolver
from orcaform.metrics import pair_clearance

EXAMPLES = Path(__file__).parents[1] / "examples"

VARIANTS = {
    "off": None,
    "default": JamParams(),
    "side-only": JamParams(escalate=False),
    "perturb": JamParams(mechanism="perturb"),
    "side-60": JamParams(side_angle=60.0),
}

CASES = {  # name: (scenario, overrides, tolerance (m))
    "circle": ("circle", {"duration": 1000.0}, 1.0),
    "blocks": ("blocks", {"duration": 1200.0}, 20.0),
    "paper-1@0.5": ("paper-1", {"agents.time_horizon": 0.5, "agents.time_horizon_obst": 0.5},
                    0.01),
    "ring24": (str(EXAMPLES / "ring24.toml"), {}, 1.0),
    "triangle": (str(EXAMPLES / "triangle_swap.toml"), {}, 1.0),
}


def _median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def _jam_stepper(resolver: JamResolver, err: np.ndarray):
    k = [0]

    def step() -> None:
        resolver.update(k[0], err)
        k[0] += 1

    return step


def cost(sizes: list[int], repeats: int) -> None:
    from orcaform.orca import compute_velocities

    print(f"load average {os.getloadavg()[0]:.2f}")
    print(f"{'n':>8} {'jam_update ms':>14} {'ORCA step ms':>13} {'ratio':>8}")
    rng = np.random.default_rng(0)
    for n in sizes:
        side = math.ceil(math.sqrt(n))
        g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
        pos = g * 1.5 + rng.uniform(-0.2, 0.2, (n, 2))
        vel = rng.normal(0, 0.3, (n, 2))
        goals = pos[::-1].copy()
        pref = (goals - pos) / np.maximum(np.hypot(*(goals - pos).T), 1e-9)[:, None]
        t_jam = _median_ms(_jam_stepper(JamResolver(n, 0.25), pos - goals), repeats)
        t_orca = _median_ms(lambda p=pos, v=vel, w=pref: compute_velocities(
            p, v, w, time_step=0.25, radius=0.5, max_speed=2.0, neighbor_dist=5.0,
            max_neighbors=10, time_horizon=5.0, time_horizon_obst=5.0), repeats)  # fmt: skip
        print(f"{n:>8} {t_jam:>14.4f} {t_orca:>13.3f} {t_jam / t_orca:>8.4f}")


def _arrival(res, tol: float) -> float | None:
    err = np.hypot(*np.moveaxis(res.formation_error, -1, 0))
    ok = np.all(err <= tol, axis=1)
    if not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(res.time[bad[-1] + 1]) if bad.size else 0.0


def cases(variants: list[str], only: list[str] | None) -> None:
    import orcaform.simulation as simulation

    print(f"load average {os.getloadavg()[0]:.2f}")
    print(f"{'case':<12} {'variant':<10} {'arrived (s)':>11} {'episodes':>8} "
          f"{'min clearance (m)':>17} {'wall (s)':>8}")  # fmt: skip
    original = simulation._jam_resolver
    try:
        for name, (scen, over, tol) in CASES.items():
            if only and name not in only:
                continue
            for var in variants:
                params = VARIANTS[var]
                ov = dict(over)
                if params is None:
                    ov["collision_avoidance.deadlock"] = "off"
                simulation._jam_resolver = (
                    original if params is None else
                    lambda s, p=params: JamResolver(s.n_agents, s.dt, seed=s.seed, params=p)
                )  # fmt: skip
                t0 = time.perf_counter()
                res = Simulation(load_scenario(scen, ov)).run()
                wall = time.perf_counter() - t0
                arr = _arrival(res, tol)
                eps = res.deadlock_log["count"] if res.deadlock_log else 0
                clear = float(pair_clearance(res.positions, res.radius)[0].min())
                shown = "never" if arr is None else f"{arr:.2f}"
                print(f"{name:<12} {var:<10} {shown:>11} {eps:>8} {clear:>17.3g} {wall:>8.2f}",
                      flush=True)  # fmt: skip
    finally:
        simulation._jam_resolver = original


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    c = sub.add_parser("cost")
    c.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 100_000])
    c.add_argument("--repeats", type=int, default=30)
    m = sub.add_parser("cases")
    m.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    m.add_argument("--only", nargs="+", choices=list(CASES))
    args = ap.parse_args()
    if args.what == "cost":
        cost(args.sizes, args.repeats)
    else:
        cases(args.variants, args.only)


if __name__ == "__main__":
    main()
