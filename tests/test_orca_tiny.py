"""The serial ORCA step for tiny crowds (no grid) against the grid path, bit for bit.

Up to ``orcaform.orca.api._TINY_CROWD`` agents the serial driver scans every pair instead of
building the neighbour grid (``_orca_tiny_into``).  It must select the same neighbour lists
(nearest first, ties by id, the search radius shrinking once a list is full) and do the same
arithmetic, so its results -- and the intermediate counts of the profiling stages -- are
those of the grid path exactly.  The grid path is run through the ``prange`` driver, which
never takes the tiny path.  (Agreement with RVO2 and with the naive reference is tested for
every size in test_orca_reference.py and test_orca_properties.py.)
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from orcaform.orca import Obstacles, api
from test_orca_properties import POLYGON_SETS, _scene


def _grid_path(args: tuple, stage: int) -> np.ndarray:
    pos, vel, pref, rad, speed, nd, kmax, tau, tau_obst, dt, obstacles = args
    out = np.empty_like(pos)
    n = pos.shape[0]
    iwork = np.empty(int(api.grid_work_size(n)) + 2 * n, dtype=np.int64)
    fwork = np.empty((11, n))
    api._orca_driver(pos, vel, pref, rad, speed, nd, kmax, tau, tau_obst, dt,
                     *obstacles.kernel_args(), stage, out, iwork, fwork)  # fmt: skip
    return out


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 2**31),
    st.integers(1, api._TINY_CROWD),
    st.sampled_from(["spread", "dense", "coincident", "lattice"]),
    st.booleans(),
    st.sampled_from(sorted(POLYGON_SETS)),
)
def test_tiny_path_equals_the_grid_path_bit_for_bit(seed, n, kind, hetero, poly_key):
    pos, vel, pref, params = _scene(seed, n, kind, hetero)
    obstacles = Obstacles(POLYGON_SETS[poly_key]) if POLYGON_SETS[poly_key] else None
    args = api._prepare(pos, vel, pref, 0.25, params["radius"], params["max_speed"],
                        params["neighbor_dist"], params["max_neighbors"],
                        params["time_horizon"], params["time_horizon_obst"], obstacles)
    for stage in (api.STAGE_NEIGHBORS, api.STAGE_LINES, api.STAGE_FULL):
        tiny = api._run(args, stage)  # the serial driver: the tiny path at this size
        grid = _grid_path(args, stage)
        assert tiny.tobytes() == grid.tobytes(), stage


def test_solver_kernel_args_take_the_tiny_path_with_the_same_results():
    # A compiled loop calls orca_step with VelocitySolver.kernel_args (preallocated scratch):
    # the same numbers as the solver, and as the grid path, on a lattice (exact ties).
    pos, vel, pref, params = _scene(7, 9, "lattice", False)
    solver = api.VelocitySolver(9, time_step=0.25, **params)
    out = np.empty((9, 2))
    api.orca_step(pos, vel, pref, solver.kernel_args(), out)
    args = api._prepare(pos, vel, pref, 0.25, params["radius"], params["max_speed"],
                        params["neighbor_dist"], params["max_neighbors"],
                        params["time_horizon"], params["time_horizon_obst"], None)
    assert out.tobytes() == solver(pos, vel, pref).tobytes()
    assert out.tobytes() == _grid_path(args, api.STAGE_FULL).tobytes()
