"""Benchmark: one evaluation of the consensus formation controller (corrected eq. 3).

Graphs: a ring (each follower hears 2 neighbours) and an undirected k-nearest graph (k = 6 on
uniform random positions: about 8 neighbours each after symmetrisation), both pinned at
follower 1, at N = 1 000 and 100 000 followers.  For each we time

* ``kernel``: ``ConsensusController.acceleration(..., out=...)`` -- the numba CSR kernel
  (serial below ``PARALLEL_MIN_FOLLOWERS``, ``prange`` above), validation included;
* ``stacked``: ``acceleration_stacked`` -- the same law as ``-G (k1 e_P + k2 e_V) + a_L`` with
  ``G = L + B`` a scipy CSR matrix (for comparison);

and report the median over repeats (ms).  Also the one-off costs: building the topology and
checking its spanning tree.  The machine is shared, so expect noise; the load average is
printed.

Usage::

    python benchmarks/bench_formation.py [--repeats 50] [--sizes 1000 100000]
"""

from __future__ import annotations

import argparse
import os
import time

import numba
import numpy as np

from orcaform.formation import PARALLEL_MIN_FOLLOWERS, ConsensusController
from orcaform.graph import k_nearest, ring


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up (numba dispatch, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def bench(n: int, kind: str, repeats: int, rng: np.random.Generator) -> dict:
    t0 = time.perf_counter()
    if kind == "ring":
        topology = ring(n)
    else:
        topology = k_nearest(rng.random((n, 2)) * np.sqrt(n), 6)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    spanning = topology.has_spanning_tree()
    check = time.perf_counter() - t0
    ctl = ConsensusController(topology, 1.5, 3.5, require_spanning_tree=False)
    P = rng.normal(size=(n, 2)) * 10
    V = rng.normal(size=(n, 2))
    H = rng.normal(size=(n, 2)) * 5
    pl, vl, al = np.array([1.0, 2.0]), np.array([0.2, 0.0]), np.array([0.0, -0.01])
    out = np.empty((n, 2))
    kernel = _median_ms(lambda: ctl.acceleration(P, V, H, pl, vl, al, out=out), repeats)
    stacked = _median_ms(lambda: ctl.acceleration_stacked(P, V, H, pl, vl, al), repeats)
    nnz = topology.adjacency().nnz
    return dict(n=n, graph=kind, nnz=nnz, spanning=spanning, build_s=build, check_s=check,
                kernel_ms=kernel, stacked_ms=stacked)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 100_000])
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print(f"numba threads: {numba.get_num_threads()}, parallel driver from N >= "
          f"{PARALLEL_MIN_FOLLOWERS}, load average: {os.getloadavg()[0]:.2f}")
    print(f"{'N':>7} {'graph':>6} {'a_ij>0':>8} {'build s':>8} {'tree s':>7} "
          f"{'kernel ms':>10} {'stacked ms':>11}")
    for n in args.sizes:
        for kind in ("ring", "knn"):
            r = bench(n, kind, args.repeats, rng)
            print(f"{r['n']:>7} {r['graph']:>6} {r['nnz']:>8} {r['build_s']:>8.3f} "
                  f"{r['check_s']:>7.3f} {r['kernel_ms']:>10.3f} {r['stacked_ms']:>11.3f}")


if __name__ == "__main__":
    main()
