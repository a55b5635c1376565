"""Benchmark: orcaform.orca3d.compute_velocities against a native RVO2-3D build (float32, C++).

The native peer is a shared library built outside the repository (never committed) from
snape/RVO2-3D's sources plus a tiny C ABI shim (``rvo3d_new``, ``rvo3d_step``,
``rvo3d_state``); see docs/orca3d.md for the build lines.  Pass it with ``--native PATH``
(``--native-omp PATH`` for the ``-fopenmp`` build, timed on 2 threads); without it the
peer is skipped and only orcaform's rates are printed.

Scenes:

* ``sphere``: RVO2-3D's Sphere example scaled up: n agents on a sphere (Fibonacci lattice)
  whose radius keeps Sphere.cc's area per agent (812 agents on radius 100), each heading for
  its antipode; Sphere.cc's parameters.
* ``swarm``: agents on a jittered cubic lattice (spacing 4 radii), each flying to its mirror
  point through the centre; ``neighbor_dist`` 3.5 puts about 20 agents in range, of which
  ``max_neighbors = 10`` are used.

Both engines run the same scene side by side, each on its own trajectory, timed in turns of a
few consecutive steps so that a changing machine load hits both alike: the native
``doStep`` only, and ``compute_velocities`` (validation included, the position update
excluded).  Rates are agent-steps per second; the ratio is orcaform / native.

Usage::

    python benchmarks/bench_orca3d.py --native /work/native/rvo2-3d/librvo3d_bench.so \\
        --native-omp /work/native/rvo2-3d/librvo3d_bench_omp.so
    python benchmarks/bench_orca3d.py --quick      # n = 1e3, 1e4
"""

from __future__ import annotations

import argparse
import ctypes
import os
import time

import numba
import numpy as np

from orcaform.orca3d import compute_velocities

SPHERE = dict(time_step=0.125, radius=1.5, max_speed=2.0, neighbor_dist=15.0,
              max_neighbors=10, time_horizon=10.0)
SWARM = dict(time_step=0.25, radius=0.5, max_speed=1.0, neighbor_dist=3.5, max_neighbors=10,
             time_horizon=2.0)


def make_scene(kind: str, n: int, seed: int = 0):
    """``(positions (n, 3), goals (n, 3), parameters)``."""
    rng = np.random.default_rng(seed)
    if kind == "sphere":
        big = 100.0 * np.sqrt(n / 812.0)
        k = np.arange(n) + 0.5
        z = 1.0 - 2.0 * k / n
        phi = np.pi * (1.0 + 5.0**0.5) * k
        r = np.sqrt(1.0 - z * z)
        pos = big * np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
        return pos, -pos, SPHERE
    side = int(np.ceil(n ** (1.0 / 3.0)))
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    spacing = 4.0 * SWARM["radius"]
    pos = (g - g.mean(axis=0)) * spacing + rng.uniform(-0.25, 0.25, (n, 3)) * spacing
    return pos, -pos, SWARM


def pref_velocities(pos, goal, max_speed):
    d = goal - pos
    dist = np.linalg.norm(d, axis=1)
    scale = np.where(dist > max_speed, max_speed / np.maximum(dist, 1e-300), 1.0)
    return d * scale[:, None]


class Native:
    """The native RVO2-3D through the shim (float32 inside)."""

    def __init__(self, path: str):
        self.lib = ctypes.CDLL(os.path.abspath(path))
        dp = ctypes.POINTER(ctypes.c_double)
        self.lib.rvo3d_new.restype = ctypes.c_void_p
        self.lib.rvo3d_new.argtypes = [ctypes.c_float, ctypes.c_float, ctypes.c_long,
                                       ctypes.c_float, ctypes.c_float, ctypes.c_float,
                                       ctypes.c_long, dp]
        self.lib.rvo3d_free.argtypes = [ctypes.c_void_p]
        self.lib.rvo3d_step.restype = ctypes.c_double
        self.lib.rvo3d_step.argtypes = [ctypes.c_void_p, dp, ctypes.c_float]
        self.lib.rvo3d_state.argtypes = [ctypes.c_void_p, dp, dp]
        self._dp = dp
        try:
            self._set_threads = self.lib.omp_set_num_threads
        except AttributeError:
            self._set_threads = None

    @property
    def openmp(self) -> bool:
        return self._set_threads is not None

    def threads(self, k: int) -> None:
        if self._set_threads is not None:
            self._set_threads(ctypes.c_int(k))

    def simulator(self, pos: np.ndarray, p: dict):
        pos = np.ascontiguousarray(pos, dtype=np.float64)
        return self.lib.rvo3d_new(p["time_step"], p["neighbor_dist"], p["max_neighbors"],
                                  p["time_horizon"], p["radius"], p["max_speed"], len(pos),
                                  pos.ctypes.data_as(self._dp))

    def step(self, sim, goal: np.ndarray, speed: float) -> float:
        return self.lib.rvo3d_step(sim, goal.ctypes.data_as(self._dp), speed)

    def free(self, sim) -> None:
        self.lib.rvo3d_free(sim)


def run_interleaved(pos0, goal, p, steps, n_threads, native: Native | None, block: int):
    """Seconds in the native ``doStep`` (None without a peer) and in ``compute_velocities``
    over ``steps`` steps each, alternating in blocks of ``block`` steps."""
    numba.set_num_threads(n_threads)
    goal = np.ascontiguousarray(goal)
    sim = None
    if native is not None:
        native.threads(n_threads)
        sim = native.simulator(pos0, p)
    t_nat = 0.0
    t_ours = 0.0
    pos = pos0.copy()
    vel = np.zeros_like(pos)
    done = 0
    while done < steps:
        k = min(block, steps - done)
        if sim is not None:
            for _ in range(k):
                t_nat += native.step(sim, goal, p["max_speed"])
        for _ in range(k):
            pref = pref_velocities(pos, goal, p["max_speed"])
            t0 = time.perf_counter()
            vel = compute_velocities(pos, vel, pref, **p)
            t_ours += time.perf_counter() - t0
            pos = pos + vel * p["time_step"]
        done += k
    if sim is not None:
        native.free(sim)
    return (t_nat if sim is not None else None), t_ours


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--native", default=None, help="native RVO2-3D shim library (serial)")
    ap.add_argument("--native-omp", default=None, help="the same built with -fopenmp")
    ap.add_argument("--quick", action="store_true", help="n = 1e3, 1e4, few steps")
    ap.add_argument("--sizes", type=int, nargs="*", default=None)
    ap.add_argument("--scenes", nargs="*", default=["sphere", "swarm"])
    args = ap.parse_args(argv)
    sizes = args.sizes or ([1000, 10000] if args.quick else [10000, 100000])
    max_threads = min(2, numba.config.NUMBA_NUM_THREADS)
    peers = {}
    for key, path in (("serial", args.native), ("omp", args.native_omp)):
        if path and os.path.exists(path):
            peers[key] = Native(path)
        elif path:
            print(f"native library {path} not found: peer skipped")

    # Compile (or load from the cache) both drivers before timing.
    for n_warm in (64, 2048):
        pos, goal, p = make_scene("swarm", n_warm)
        compute_velocities(pos, pos * 0.0, -pos, **p)

    print(f"load average before: {os.getloadavg()[0]:.2f} (1 min), "
          f"{os.cpu_count()} cores, numba threads up to {max_threads}")
    print()
    print("| scene | n | steps | threads | native | native M agent-steps/s | "
          "orcaform M agent-steps/s | ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for kind in args.scenes:
        for n in sizes:
            steps = min(60, max(4, int((2e5 if args.quick else 6e5) // n)))
            pos0, goal, p = make_scene(kind, n)
            for thr in sorted({1, max_threads}):
                # One thread against the serial build; more against the OpenMP build.
                peer_key = "serial" if thr == 1 else "omp"
                native = peers.get(peer_key)
                if thr > 1 and native is None:
                    native = None
                block = max(1, min(5, steps // 4))
                t_nat, t_ours = run_interleaved(pos0, goal, p, steps, thr, native, block)
                r_ours = n * steps / t_ours
                if t_nat is None:
                    nat_s, ratio = "-", "-"
                else:
                    r_nat = n * steps / t_nat
                    nat_s, ratio = f"{r_nat / 1e6:.3f}", f"{r_ours / r_nat:.2f}x"
                name = (f"RVO2-3D {'-fopenmp' if peer_key == 'omp' else 'serial'}"
                        if native is not None else "none")
                print(f"| {kind} | {n} | {steps} | {thr} | {name} | {nat_s} | "
                      f"{r_ours / 1e6:.3f} | {ratio} |", flush=True)
    print()
    print(f"load average after: {os.getloadavg()[0]:.2f} (1 min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
