"""Benchmark: one warm paper-1 run (4 agents, 4000 steps) against a plain pyrvo + numpy loop.

The peer is the same method written the way a user would without orcaform: the corrected
eq. (3) controller in numpy with the dense ``L + B`` matrix, ``v_pref = V + u dt`` clamped to
``max_speed``, pyrvo's ``do_step`` (RVO2's ORCA step, which also does ``V <- v_new``,
``P <- P + v_new dt``), and the positions recorded every step.  Both run in this process,
interleaved (peer, orcaform, peer, ...), after a warm-up run of each; reported: the median of
each (wall clock, and the process's CPU time, which other load on a shared machine
disturbs less), their ratio, and orcaform's time split into loading the scenario, simulating and
computing the metrics.

orcaform is timed as ``Simulation(scenario).run()`` with the scenario loaded (the default: the
compiled loop of ``orcaform.loop``), and for comparison with ``compiled=False`` (the Python
loop).  One numba thread, as in a sweep worker.

Usage::

    python benchmarks/bench_small_run.py [--repeat 15] [--scenario paper-1]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numba
import numpy as np

from orcaform.metrics import compute_metrics
from orcaform.scenario import load_scenario
from orcaform.simulation import Simulation


def pyrvo_numpy_run(sc) -> np.ndarray:
    """The peer: paper-1 with pyrvo for ORCA and numpy for the controller; returns the
    recorded positions (n_steps + 1, n, 2)."""
    import pyrvo

    a = sc.agents
    n, dt, n_steps = sc.n_agents, sc.dt, sc.n_steps
    g = sc.topology().lb_matrix().toarray()
    k1, k2 = sc.k1, sc.k2
    t = np.arange(n_steps + 1) * dt
    lp, lv, la = (np.asarray(x) for x in sc.leader_trajectory().state(t))
    change = [(int(round(time_ / dt)), np.asarray(h)) for time_, h in sc.formation.changes]
    max_speed = np.asarray(a.max_speed, dtype=np.float64)
    sim = pyrvo.RVOSimulator(dt, float(a.neighbor_dist[0]), int(a.max_neighbors[0]),
                             float(a.time_horizon[0]), float(a.time_horizon_obst[0]),
                             float(a.radius[0]), float(max_speed[0]))
    for x, y in a.positions:
        sim.add_agent((float(x), float(y)))
    P = np.array(a.positions, dtype=np.float64)
    V = np.array(a.velocities, dtype=np.float64)
    for i in range(n):
        sim.set_agent_velocity(i, (float(V[i, 0]), float(V[i, 1])))
    out = np.empty((n_steps + 1, n, 2))
    out[0] = P
    H = np.asarray(sc.formation.offsets)
    for k in range(n_steps):
        for k_change, h in change:
            if k == k_change:
                H = h
        u = la[k] - g @ (k1 * (P - lp[k] - H) + k2 * (V - lv[k]))
        vp = V + u * dt
        s = np.hypot(vp[:, 0], vp[:, 1])
        over = s > max_speed
        vp[over] *= (max_speed[over] / s[over])[:, None]
        for i in range(n):
            sim.set_agent_pref_velocity(i, (float(vp[i, 0]), float(vp[i, 1])))
        sim.do_step()
        for i in range(n):
            P[i] = sim.get_agent_position(i).to_tuple()
            V[i] = sim.get_agent_velocity(i).to_tuple()
        out[k + 1] = P
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--scenario", default="paper-1")
    args = ap.parse_args(argv)
    numba.set_num_threads(1)
    sc = load_scenario(args.scenario)
    # the same run without the no-overlap safety layer (on by default; the peer has none)
    sc_plain = load_scenario(args.scenario, {"collision_avoidance.safety": False})
    # Warm-up: numba kernels from the cache (or compiled), pyrvo loaded.
    Simulation(sc).run()
    Simulation(sc_plain).run()
    Simulation(sc).run(compiled=False)
    pyrvo_numpy_run(sc)
    load0 = os.getloadavg()

    peer, ours, python_loop, loading, metrics = [], [], [], [], []
    peer_cpu, ours_cpu, plain = [], [], []
    for _ in range(args.repeat):
        c0 = time.process_time()
        t0 = time.perf_counter()
        pyrvo_numpy_run(sc)
        peer.append(time.perf_counter() - t0)
        peer_cpu.append(time.process_time() - c0)
        c0 = time.process_time()
        Simulation(sc).run()
        ours_cpu.append(time.process_time() - c0)
        t0 = time.perf_counter()
        Simulation(sc_plain).run()
        plain.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        scn = load_scenario(args.scenario)
        t1 = time.perf_counter()
        res = Simulation(scn).run()
        t2 = time.perf_counter()
        compute_metrics(res)
        t3 = time.perf_counter()
        loading.append(t1 - t0)
        ours.append(t2 - t1)
        metrics.append(t3 - t2)
    for _ in range(max(3, args.repeat // 5)):
        t0 = time.perf_counter()
        Simulation(sc).run(compiled=False)
        python_loop.append(time.perf_counter() - t0)

    med = statistics.median
    print(f"scenario {args.scenario}: {sc.n_agents} agents, {sc.n_steps} steps; "
          f"load average {load0[0]:.2f} before, {os.getloadavg()[0]:.2f} after")
    print("| what | median ms | vs peer |")
    print("|---|---|---|")
    print(f"| pyrvo + numpy loop (peer) | {med(peer) * 1e3:.1f} | 1.00x |")
    print(f"| orcaform Simulation.run() (compiled loop) | {med(ours) * 1e3:.2f} | "
          f"{med(peer) / med(ours):.1f}x |")
    print(f"| orcaform Simulation.run(), safety = false | {med(plain) * 1e3:.2f} | "
          f"{med(peer) / med(plain):.1f}x |")
    whole = [a + b + c for a, b, c in zip(loading, ours, metrics)]
    print(f"| orcaform load_scenario + run + compute_metrics | {med(whole) * 1e3:.2f} | "
          f"{med(peer) / med(whole):.1f}x |")
    print(f"| orcaform Simulation.run(compiled=False) (Python loop) | "
          f"{med(python_loop) * 1e3:.1f} | {med(peer) / med(python_loop):.2f}x |")
    print(f"CPU time of this process (less sensitive to other load on the machine): peer "
          f"{med(peer_cpu) * 1e3:.1f} ms, orcaform run {med(ours_cpu) * 1e3:.2f} ms, ratio "
          f"{med(peer_cpu) / med(ours_cpu):.1f}x")
    print(f"(orcaform parts: load_scenario {med(loading) * 1e3:.2f} ms, compute_metrics "
          f"{med(metrics) * 1e3:.2f} ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
