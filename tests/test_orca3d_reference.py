"""orcaform.orca3d.compute_velocities against recorded RVO2-3D runs, one logged step at a
time (tests/data/rvo2-3d/README.md: "One-step check").

Every logged step's inputs (float32 values, widened, exactly as RVO2-3D saw them) go through
one ``compute_velocities`` call; the new velocities are compared with RVO2-3D's double build
(``NAME.f64.csv.gz``, tight) and with the float32 library itself (``NAME.csv.gz``, by the
README's suggested rule for a float64 re-implementation).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from orcaform.orca3d import compute_velocities

SCENARIOS = ["sphere", "sphere_small", "paper_params_3d", "random_mix", "dense"]


def _f32(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def load_reference(ref_dir, name):
    """``(meta, params, rows, f64, diag)``: parameters rounded to float32 as the README asks."""
    meta = json.loads((ref_dir / f"{name}.json").read_text())
    rows = pd.read_csv(ref_dir / f"{name}.csv.gz").to_numpy()
    f64 = pd.read_csv(ref_dir / f"{name}.f64.csv.gz").to_numpy()
    diag = pd.read_csv(ref_dir / f"{name}.diag.csv.gz", keep_default_na=False)
    assert np.array_equal(rows[:, :2], f64[:, :2])
    agents = meta["agents"]
    params = {
        "time_step": float(np.float32(meta["time_step"])),
        "radius": _f32([a["radius"] for a in agents]),
        "max_speed": _f32([a["max_speed"] for a in agents]),
        "neighbor_dist": _f32([a["neighbor_dist"] for a in agents]),
        "max_neighbors": np.array([a["max_neighbors"] for a in agents]),
        "time_horizon": _f32([a["time_horizon"] for a in agents]),
    }
    return meta, params, rows, f64, diag


def replay(ref_dir, name, solver=compute_velocities):
    meta, params, rows, f64, diag = load_reference(ref_dir, name)
    n = meta["num_agents"]
    data = _f32(rows[:, 2:])
    new = np.empty((len(rows), 3))
    for start in range(0, len(rows), n):
        block = data[start:start + n]
        assert np.all(rows[start:start + n, 1] == np.arange(n))
        new[start:start + n] = solver(block[:, 0:3], block[:, 3:6], block[:, 6:9], **params)
    return rows, new, f64[:, 2:5], data[:, 9:12], diag


def _worst(rows, err, k=5):
    idx = np.argsort(err)[::-1][:k]
    return [(int(rows[i, 0]), int(rows[i, 1]), float(err[i])) for i in idx]


@pytest.fixture(scope="module")
def replays(rvo2_3d_reference_dir):
    cache: dict = {}

    def get(name):
        if name not in cache:
            cache[name] = replay(rvo2_3d_reference_dir, name)
        return cache[name]

    return get


@pytest.mark.parametrize("name", SCENARIOS)
def test_matches_double_build(replays, name):
    rows, new, f64, _, diag = replays(name)
    err = np.linalg.norm(new - f64, axis=1)
    # The README's rule: the rows flagged f64_fma_sensitive (exactly head-on pairs, whose
    # plane is rounding noise that only the library's exact operation order reproduces) are
    # not counted.  We use that operation order and no FMA, so we expect them to match too;
    # they are checked separately below.
    keep = diag["f64_fma_sensitive"].to_numpy() == 0
    assert np.all(np.isfinite(new))
    # 1e-9 on 99.9 % and 1e-6 on all rows: the README's acceptance rule.  A plain float64
    # port in the library's operation order reproduces every row bit for bit, so in practice
    # the error is 0; any row above 1e-6 means a different neighbour set, branch or LP step.
    assert np.quantile(err[keep], 0.999) <= 1e-9, _worst(rows, err)
    assert err[keep].max() <= 1e-6, _worst(rows, err)
    # Stronger, and what we get: bit-exact on every row (numba without fastmath does not
    # contract to FMA, and the kernels keep the library's operation order).
    assert err.max() == 0.0, _worst(rows, err)


def test_head_on_rows_match_double_build(replays):
    """paper_params_3d's exactly head-on rows: with the library's operation order (dot
    products x + y then + z, no FMA) the NaN planes come out as in the double build and are
    inert, so even these rows agree."""
    rows, new, f64, _, diag = replays("paper_params_3d")
    flagged = diag["f64_fma_sensitive"].to_numpy() == 1
    assert flagged.sum() == 72
    err = np.linalg.norm(new - f64, axis=1)[flagged]
    # Not part of the README's rule (it excludes these rows): bit-exact, as every other row.
    assert err.max() == 0.0, _worst(rows[flagged], err)


@pytest.mark.parametrize("name", SCENARIOS)
def test_matches_float32_library(replays, name):
    rows, new, _, nv32, diag = replays(name)
    err = np.linalg.norm(new - nv32, axis=1)
    if name == "paper_params_3d":
        # The README: without the 144 rows with a NaN plane in either build (float32 turns
        # some head-on discriminants into finite "slow down" planes, double into NaN) the
        # rest agree within 3.1e-8, float32 rounding of inputs ~1e-7 relative to speeds ~10.
        nan_rows = (diag["nan_planes"].to_numpy() > 0) | (diag["f64_nan_planes"].to_numpy() > 0)
        assert nan_rows.sum() == 144
        assert err[~nan_rows].max() <= 1e-7, _worst(rows, err)
        return
    # The README's rule for a float64 re-implementation against the float32 library, which
    # it measured with the double build itself: float32 rounding, plus discrete decisions
    # (contact, cut-off/cone boundary, LP4) that land the other way in a few rows.
    assert np.mean(err <= 1e-3) >= 0.9998, _worst(rows, err)
    assert np.mean(err <= 1e-5) >= 0.99, _worst(rows, err)
    assert err.max() <= 5e-2, _worst(rows, err)


def test_symmetric_cube_swap_freezes_as_the_double_build(rvo2_3d_reference_dir):
    """paper_params_3d run freely in float64 (the README: "Does the symmetric swap freeze?"):
    the double build stops moving for good at step 3657 with the agents at the corners of a
    cube of edge 0.6000000238 around the centre.  Bit-exact steps give exactly that."""
    from orcaform.orca3d import VelocitySolver3D

    meta = json.loads((rvo2_3d_reference_dir / "paper_params_3d.json").read_text())
    agents = meta["agents"]
    f32 = lambda x: float(np.float32(x))  # noqa: E731
    a0 = agents[0]
    dt = f32(meta["time_step"])
    solver = VelocitySolver3D(8, time_step=dt, radius=f32(a0["radius"]),
                              max_speed=f32(a0["max_speed"]),
                              neighbor_dist=f32(a0["neighbor_dist"]),
                              max_neighbors=a0["max_neighbors"],
                              time_horizon=f32(a0["time_horizon"]))
    p = np.array([a["position"] for a in agents], dtype=float)
    goal = np.array([a["goal"] for a in agents], dtype=float)
    v = np.zeros_like(p)
    last_move = 0
    for k in range(4000):
        # The JSON's rule (Sphere.cc) in double: unit speed, g * (1 / |g|).
        g = goal - p
        g_sq = (g[:, 0] * g[:, 0] + g[:, 1] * g[:, 1]) + g[:, 2] * g[:, 2]
        pref = np.where((g_sq > 1.0)[:, None], g * (1.0 / np.sqrt(g_sq))[:, None], g)
        v = solver(p, v, pref)
        new = p + v * dt
        if np.any(new != p):
            last_move = k + 1
        p = new
    assert last_move == 3657
    np.testing.assert_array_equal(np.abs(p), 0.3000000119209317)
