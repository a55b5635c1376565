"""compute_velocities against recorded RVO2 runs, one logged step at a time.

For every scenario in the reference folder and every logged step, the step's inputs (rounded to
float32 and widened, as RVO2 saw them) go through one ``compute_velocities`` call; the new
velocities are compared with RVO2's double build (``NAME.f64.csv.gz``, tight) and with the
float32 library itself (``NAME.csv.gz``, by the README's suggested float64 rule).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from orcaform.orca import Obstacles, compute_velocities

SCENARIOS = ["circle32", "circle250", "circle_dense", "blocks", "random_mix", "paper_params"]


def _f32(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def _replay(ref_dir, name):
    meta = json.loads((ref_dir / f"{name}.json").read_text())
    rows = pd.read_csv(ref_dir / f"{name}.csv.gz").to_numpy()
    f64 = pd.read_csv(ref_dir / f"{name}.f64.csv.gz").to_numpy()
    assert np.array_equal(rows[:, :2], f64[:, :2])
    data = _f32(rows[:, 2:])
    agents = meta["agents"]
    params = {
        "time_step": float(np.float32(meta["time_step"])),
        "radius": _f32([a["radius"] for a in agents]),
        "max_speed": _f32([a["max_speed"] for a in agents]),
        "neighbor_dist": _f32([a["neighbor_dist"] for a in agents]),
        "max_neighbors": np.array([a["max_neighbors"] for a in agents]),
        "time_horizon": _f32([a["time_horizon"] for a in agents]),
        "time_horizon_obst": _f32([a["time_horizon_obst"] for a in agents]),
    }
    polygons = [_f32(p) for p in meta.get("obstacles", [])]
    obstacles = Obstacles(polygons) if polygons else None
    n = meta["num_agents"]
    assert len(rows) % n == 0
    new = np.empty((len(rows), 2))
    for start in range(0, len(rows), n):
        block = data[start:start + n]
        assert np.all(rows[start:start + n, 1] == np.arange(n))
        new[start:start + n] = compute_velocities(
            block[:, 0:2], block[:, 2:4], block[:, 4:6], obstacles=obstacles, **params
        )
    return rows, new, f64[:, 2:4], data[:, 6:8]


def _worst(rows, err, k=5):
    idx = np.argsort(err)[::-1][:k]
    return [(int(rows[i, 0]), int(rows[i, 1]), float(err[i])) for i in idx]


@pytest.mark.parametrize("name", SCENARIOS)
def test_matches_rvo2(rvo2_reference_dir, name):
    rows, new, ref64, ref32 = _replay(rvo2_reference_dir, name)
    assert np.all(np.isfinite(new))

    # RVO2 with float -> double, built without FMA: our kernels do the same IEEE operations in
    # the same order, so the rows are bit-identical (measured: 0 on all 202 400).  An FMA
    # build would differ by <= 1e-13 (README); only neighbours at exactly equal distance taken
    # in another order change more, by <= 7.5e-9 in 2 of 202 400 rows (README).
    err64 = np.hypot(*(new - ref64).T)
    assert np.sum(err64 > 1e-12) <= 2, _worst(rows, err64)
    assert err64.max() <= 1e-8, _worst(rows, err64)

    # RVO2 itself (float32): the README's rule for a float64 re-implementation.  As we equal
    # the double build, these are exactly the README's double-vs-float32 numbers (tightest:
    # circle_dense, 99.90 % <= 1e-3, 99.23 % <= 1e-5, max 1.1e-2).
    err32 = np.hypot(*(new - ref32).T)
    assert np.mean(err32 <= 1e-3) >= 0.998, _worst(rows, err32)
    assert np.mean(err32 <= 1e-5) >= 0.99, _worst(rows, err32)
    assert err32.max() <= 5e-2, _worst(rows, err32)


def test_reference_inputs_are_consistent(rvo2_reference_dir):
    """The logged state really is RVO2's update of the previous row (guards the parsing)."""
    meta = json.loads((rvo2_reference_dir / "paper_params.json").read_text())
    rows = pd.read_csv(rvo2_reference_dir / "paper_params.csv.gz").to_numpy()
    n = meta["num_agents"]
    data = rows[:, 2:].astype(np.float32)
    dt = np.float32(meta["time_step"])
    prev, nxt = data[:-n], data[n:]
    assert np.array_equal(nxt[:, 2:4], prev[:, 6:8])
    assert np.array_equal(nxt[:, 0:2], prev[:, 0:2] + (prev[:, 6:8] * dt).astype(np.float32))
