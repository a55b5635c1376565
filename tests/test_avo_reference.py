"""orcaform.avo.compute_velocities against recorded AVO2 runs, one logged step at a time.

For every scenario in tests/data/avo2 and every logged step, the step's inputs (rounded to
float32 and widened, as AVO2 saw them) go through one ``compute_velocities`` call; the new
velocities are compared with AVO2's double build (``NAME.f64.csv.gz``, tight) and with the
float32 library itself (``NAME.csv.gz``, by the README's rule for a float64 implementation).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from orcaform.avo import compute_velocities

SCENARIOS = ["circle", "circle_small", "paper_params", "random_mix", "dense"]


def _f32(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def _params(meta) -> dict:
    agents = meta["agents"]
    return {
        "time_step": float(np.float32(meta["time_step"])),
        "max_neighbors": np.array([a["max_neighbors"] for a in agents]),
        **{k: _f32([a[k] for a in agents]) for k in (
            "radius", "max_speed", "max_accel", "accel_interval", "neighbor_dist",
            "time_horizon")},
    }


def _replay(ref_dir, name):
    meta = json.loads((ref_dir / f"{name}.json").read_text())
    rows = pd.read_csv(ref_dir / f"{name}.csv.gz").to_numpy()
    f64 = pd.read_csv(ref_dir / f"{name}.f64.csv.gz").to_numpy()
    assert np.array_equal(rows[:, :2], f64[:, :2])
    data = _f32(rows[:, 2:])
    params = _params(meta)
    n = meta["num_agents"]
    assert len(rows) % n == 0
    new = np.empty((len(rows), 2))
    for start in range(0, len(rows), n):
        block = data[start:start + n]
        assert np.all(rows[start:start + n, 1] == np.arange(n))
        new[start:start + n] = compute_velocities(
            block[:, 0:2], block[:, 2:4], block[:, 4:6], **params
        )
    return rows, new, f64[:, 2:4], data[:, 6:8], data, params


def _worst(rows, err, k=5):
    idx = np.argsort(err)[::-1][:k]
    return [(int(rows[i, 0]), int(rows[i, 1]), float(err[i])) for i in idx]


@pytest.fixture(scope="module")
def replays(avo2_reference_dir):
    return {name: _replay(avo2_reference_dir, name) for name in SCENARIOS}


@pytest.mark.parametrize("name", SCENARIOS)
def test_matches_avo2_double_build(replays, name):
    rows, new, ref64, _, _, _ = replays[name]
    # AVO2 with float -> double has our semantics and operation order: only rounding may
    # differ (README: two double builds differ by <= 7.1e-11; an independent float64 model
    # reproduced every row but 2, by 6.9e-18, which are neighbour ties broken differently).
    # The 1e-9 / 1e-6 levels are the acceptance rule.
    assert np.all(np.isfinite(new))
    err64 = np.hypot(*(new - ref64).T)
    assert np.mean(err64 <= 1e-9) >= 0.999, _worst(rows, err64)
    assert err64.max() <= 1e-6, _worst(rows, err64)


@pytest.mark.parametrize("name", SCENARIOS)
def test_matches_avo2_float32_by_readme_rule(replays, name):
    rows, new, _, ref32, _, _ = replays[name]
    # Against the float32 library the differences are branch flips (the kink test's absolute
    # 1e-5 on float32 noise, the speed slab at exactly max speed): the README's rule for a
    # float64 implementation is <= 1e-3 and <= 1e-5 on at least 97 % of the rows; its double
    # build reaches 97.08 % (paper_params) to 99.84 %.
    err32 = np.hypot(*(new - ref32).T)
    assert np.mean(err32 <= 1e-3) >= 0.97, _worst(rows, err32)
    assert np.mean(err32 <= 1e-5) >= 0.97, _worst(rows, err32)


@pytest.mark.parametrize("name", SCENARIOS)
def test_acceleration_disc_holds(replays, name):
    """|v_new - v| <= max_accel * accel_interval on every row (AVO2's one guarantee), up to
    the rounding of v + dv (a few ulps of the velocity)."""
    rows, new, _, _, data, params = replays[name]
    n = len(params["radius"])
    disc = np.tile(params["max_accel"] * params["accel_interval"], len(rows) // n)
    dv = np.hypot(*(new - data[:, 2:4]).T)
    speed = np.hypot(*data[:, 2:4].T) + np.hypot(*new.T)
    assert np.all(dv <= disc + 1e-14 * np.maximum(speed, 1.0)), _worst(rows, dv - disc)


def test_zero_speed_rows_are_finite_and_ignore_the_speed_lines(replays):
    """At speed 0 AVO2's speed lines are NaN and ignored (README, Zero speed): every such
    row is finite and equal to the double build, and an isolated agent at rest just takes
    pref - v clipped to the disc, even beyond max_speed."""
    rows, new, ref64, _, data, _ = replays["random_mix"]
    still = np.all(data[:, 2:4] == 0.0, axis=1)
    assert still.sum() > 0
    assert np.all(np.isfinite(new[still]))
    assert np.max(np.hypot(*(new[still] - ref64[still]).T)) <= 1e-12
    v = compute_velocities([[0.0, 0.0]], [[0.0, 0.0]], [[5.0, 0.0]], time_step=0.1,
                           radius=0.5, max_speed=1.0, max_accel=10.0, accel_interval=0.3,
                           neighbor_dist=5.0, max_neighbors=5, time_horizon=2.0)
    np.testing.assert_array_equal(v, [[3.0, 0.0]])


def test_reference_inputs_are_consistent(avo2_reference_dir):
    """The logged state really is AVO2's update of the previous row (guards the parsing)."""
    meta = json.loads((avo2_reference_dir / "paper_params.json").read_text())
    rows = pd.read_csv(avo2_reference_dir / "paper_params.csv.gz").to_numpy()
    n = meta["num_agents"]
    data = rows[:, 2:].astype(np.float32)
    dt = np.float32(meta["time_step"])
    prev, nxt = data[:-n], data[n:]
    assert np.array_equal(nxt[:, 2:4], prev[:, 6:8])
    assert np.array_equal(nxt[:, 0:2], prev[:, 0:2] + (prev[:, 6:8] * dt).astype(np.float32))


@pytest.mark.parametrize("name", SCENARIOS)
def test_naive_model_reproduces_double_build(avo2_reference_dir, name):
    """The slow naive model (tests/naive_avo.py), which the property tests compare the kernels
    with, is itself checked against AVO2's double build on a few logged steps."""
    from naive_avo import naive_avo_velocities

    meta = json.loads((avo2_reference_dir / f"{name}.json").read_text())
    rows = pd.read_csv(avo2_reference_dir / f"{name}.csv.gz").to_numpy()
    f64 = pd.read_csv(avo2_reference_dir / f"{name}.f64.csv.gz").to_numpy()
    data = _f32(rows[:, 2:])
    params = _params(meta)
    n = meta["num_agents"]
    agents = range(n) if n <= 64 else range(0, n, 10)
    for step in (0, 1, len(rows) // n // 2):
        block = data[step * n:(step + 1) * n]
        got = naive_avo_velocities(block[:, 0:2], block[:, 2:4], block[:, 4:6], **params)
        want = f64[step * n:(step + 1) * n, 2:4]
        # The README's own independent model matched to <= 6.9e-18 (neighbour ties).
        np.testing.assert_allclose(np.array(got)[list(agents)], want[list(agents)],
                                   rtol=0.0, atol=1e-15)
