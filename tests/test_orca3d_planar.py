"""A planar 2-D scene padded to 3-D (z = 0): orca3d against the 2-D engine (orcaform.orca).

RVO2-3D's LPs are not RVO2's, but on vertical planes they solve the same problem one
dimension up.  Measured (docs/orca3d.md, "Planar scenes"): where the LP is feasible the new
velocity is the 2-D one to rounding and stays in the plane; where it is not (linearProgram4),
the horizontal part is the 2-D one but RVO2-3D's direction-mode linearProgram1 takes the
end of a vertical chord, so the agent gets a vertical velocity and leaves the plane.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from orcaform.orca import compute_velocities as velocities_2d
from orcaform.orca3d import compute_velocities as velocities_3d


def _f32(x):
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def _pad(a):
    return np.column_stack([a, np.zeros(len(a))])


def _one_step_rows(ref_dir, name):
    meta = json.loads((ref_dir / f"{name}.json").read_text())
    rows = pd.read_csv(ref_dir / f"{name}.csv.gz").to_numpy()
    lp3 = pd.read_csv(ref_dir / f"{name}.diag.csv.gz")["lp3"].to_numpy() > 0
    agents = meta["agents"]
    p = dict(time_step=float(np.float32(meta["time_step"])),
             radius=_f32([a["radius"] for a in agents]),
             max_speed=_f32([a["max_speed"] for a in agents]),
             neighbor_dist=_f32([a["neighbor_dist"] for a in agents]),
             max_neighbors=np.array([a["max_neighbors"] for a in agents]),
             time_horizon=_f32([a["time_horizon"] for a in agents]))
    n = meta["num_agents"]
    data = _f32(rows[:, 2:])
    d_xy = []
    v_z = []
    for s in range(0, len(rows), n):
        b = data[s:s + n]
        v2 = velocities_2d(b[:, 0:2], b[:, 2:4], b[:, 4:6], time_horizon_obst=p["time_horizon"],
                           **p)
        v3 = velocities_3d(_pad(b[:, 0:2]), _pad(b[:, 2:4]), _pad(b[:, 4:6]), **p)
        d_xy.append(np.linalg.norm(v3[:, :2] - v2, axis=1))
        v_z.append(v3[:, 2])
    return np.concatenate(d_xy), np.concatenate(v_z), lp3


def test_feasible_rows_equal_2d_and_stay_in_plane(rvo2_reference_dir):
    """circle32 (no row needs RVO2's linearProgram3 fallback): every row equals the 2-D
    engine to rounding (1e-12: both solve the same LP, in different operation orders) and
    has v_z exactly 0 (every plane is vertical, the target has z = 0)."""
    d_xy, v_z, lp3 = _one_step_rows(rvo2_reference_dir, "circle32")
    assert not lp3.any()
    assert d_xy.max() <= 1e-12
    assert np.all(v_z == 0.0)


def test_infeasible_rows_leave_the_plane(rvo2_reference_dir):
    """circle250's jams: the rows that need the fallback LP keep the 2-D horizontal answer in
    nearly all rows but get a vertical velocity (the end of a vertical chord of the speed
    sphere: up or down by the sign of a cross product, about half each)."""
    d_xy, v_z, lp3 = _one_step_rows(rvo2_reference_dir, "circle250")
    # Measured: 2 of 73 619 rows that 2-D solves without the fallback need linearProgram4 in
    # 3-D (an epsilon test on a squared quantity lands the other way) and leave the plane.
    assert np.mean(v_z[~lp3] == 0.0) >= 0.9999
    assert np.all(d_xy[~lp3] <= 1e-12)
    assert np.mean(v_z[lp3] != 0.0) > 0.99
    # Measured: 8342 up, 8031 down.
    assert 0.3 < np.mean(v_z[lp3] > 0.0) < 0.7
    # Measured: 45 of 16 381 fallback rows differ in the plane by more than 1e-12 (the
    # LPs' epsilon tests compare different quantities); 0.5 % leaves room for rounding.
    assert np.mean(d_xy[lp3] <= 1e-12) > 0.995


def test_planar_rollout_without_jams_equals_2d(rvo2_reference_dir):
    """RVO2's Circle example with 32 agents, 1000 steps, both engines on their own
    trajectories: the paths agree to 1e-12 m and never leave the plane.  (A jammed crowd
    does not: circle_dense's agents leave the plane from step 4 on; see the docs.)"""
    meta = json.loads((rvo2_reference_dir / "circle32.json").read_text())
    agents = meta["agents"]
    a0 = agents[0]
    kw = dict(time_step=meta["time_step"], radius=a0["radius"], max_speed=a0["max_speed"],
              neighbor_dist=a0["neighbor_dist"], max_neighbors=a0["max_neighbors"],
              time_horizon=a0["time_horizon"])
    p2 = np.array([a["position"] for a in agents], dtype=float)
    goal = np.array([a["goal"] for a in agents], dtype=float)
    p3, g3 = _pad(p2), _pad(goal)
    v2 = np.zeros_like(p2)
    v3 = np.zeros_like(p3)

    def pref(p, g):
        # Circle.cc's rule: unit speed towards the goal, the remainder once within 1 m.
        d = g - p
        l2 = np.sum(d * d, axis=1, keepdims=True)
        return np.where(l2 > 1.0, d / np.sqrt(np.maximum(l2, 1e-300)), d)

    for _ in range(meta["steps"]):
        v2 = velocities_2d(p2, v2, pref(p2, goal), time_horizon_obst=10.0, **kw)
        p2 = p2 + v2 * kw["time_step"]
        v3 = velocities_3d(p3, v3, pref(p3, g3), **kw)
        p3 = p3 + v3 * kw["time_step"]
    assert np.all(p3[:, 2] == 0.0)
    # Measured 1.8e-14 m after 1000 steps: rounding differences that never trigger a
    # different branch.
    assert np.abs(p3[:, :2] - p2).max() <= 1e-12
