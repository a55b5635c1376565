"""compute_velocities: input validation and coercion."""

from __future__ import annotations

import numpy as np
import pytest

from orcaform.errors import InputError
from orcaform.orca import Obstacles, VelocitySolver, compute_velocities

N = 4


def _good():
    rng = np.random.default_rng(3)
    return dict(
        positions=rng.uniform(-3, 3, (N, 2)),
        velocities=rng.normal(size=(N, 2)),
        pref_velocities=rng.normal(size=(N, 2)),
        time_step=0.25, radius=0.4, max_speed=1.5, neighbor_dist=5.0, max_neighbors=3,
        time_horizon=2.0, time_horizon_obst=1.0,
    )


def _call(**changes):
    kw = _good()
    kw.update(changes)
    pos = kw.pop("positions")
    vel = kw.pop("velocities")
    pref = kw.pop("pref_velocities")
    return compute_velocities(pos, vel, pref, **kw)


BAD = [
    ("positions", np.zeros((N, 3)), "shape"),
    ("positions", np.zeros(2 * N), "shape"),
    ("positions", [["a", "b"]] * N, "real"),
    ("positions", np.array([[0.0, np.nan]] + [[1.0, 1.0]] * (N - 1)), "finite"),
    ("velocities", np.zeros((N + 1, 2)), "shape"),
    ("velocities", np.array([[np.inf, 0.0]] * N), "finite"),
    ("pref_velocities", np.zeros((N - 1, 2)), "shape"),
    ("pref_velocities", np.array([[0.0, -np.inf]] * N), "finite"),
    ("time_step", 0.0, "> 0"),
    ("time_step", -0.1, "> 0"),
    ("time_step", np.nan, "> 0"),
    ("time_step", [0.1, 0.2], "scalar"),
    ("time_step", "fast", "real"),
    ("radius", 0.0, "> 0"),
    ("radius", -1.0, "> 0"),
    ("radius", np.array([0.5, 0.5, -0.5, 0.5]), "agent 2"),
    ("radius", np.ones(N + 1), "shape"),
    ("max_speed", -1.0, ">= 0"),
    ("max_speed", np.inf, "finite"),
    ("neighbor_dist", -2.0, ">= 0"),
    ("neighbor_dist", np.inf, "finite"),
    ("max_neighbors", -1, ">= 0"),
    ("max_neighbors", 2.5, "integer"),
    ("max_neighbors", np.array([1, 2, 3, -4]), ">= 0"),
    ("max_neighbors", True, "integer"),
    ("max_neighbors", "ten", "integer"),
    ("time_horizon", 0.0, "> 0"),
    ("time_horizon", np.array([1.0, 1.0, 0.0, 1.0]), "agent 2"),
    ("time_horizon_obst", -3.0, "> 0"),
    ("obstacles", [[(0, 0), (1, 0), (1, 1)]], "Obstacles"),
]


@pytest.mark.parametrize("name,value,fragment", BAD, ids=[f"{b[0]}-{i}" for i, b in
                                                         enumerate(BAD)])
def test_bad_input_raises_input_error_naming_the_argument(name, value, fragment):
    with pytest.raises(InputError) as info:
        _call(**{name: value})
    msg = str(info.value)
    assert name in msg
    assert fragment in msg
    assert isinstance(info.value, ValueError)


def test_scalars_and_arrays_are_equivalent_and_inputs_are_coerced():
    kw = _good()
    a = _call()
    per_agent = {k: np.full(N, kw[k]) for k in
                 ("radius", "max_speed", "neighbor_dist", "time_horizon", "time_horizon_obst")}
    b = _call(**per_agent, max_neighbors=np.full(N, 3.0))
    assert np.array_equal(a, b)
    # float32, Fortran order, lists: same answer as the float64 arrays of the same values.
    pos32 = kw["positions"].astype(np.float32)
    c = _call(positions=np.asfortranarray(pos32), velocities=kw["velocities"].tolist())
    d = _call(positions=pos32.astype(np.float64))
    assert np.array_equal(c, d)
    assert c.dtype == np.float64 and c.shape == (N, 2)


def test_inputs_are_not_modified_and_output_is_new():
    kw = _good()
    copies = {k: np.copy(v) for k, v in kw.items() if isinstance(v, np.ndarray)}
    out = _call(**{k: kw[k] for k in copies})
    for k, v in copies.items():
        assert np.array_equal(kw[k], v)
        assert not np.shares_memory(out, kw[k])


def test_zero_max_speed_and_zero_neighbours():
    out = _call(max_speed=0.0)
    assert np.array_equal(out, np.zeros((N, 2)))
    kw = _good()
    alone = _call(max_neighbors=0, max_speed=100.0)
    np.testing.assert_array_equal(alone, kw["pref_velocities"])
    alone = _call(neighbor_dist=0.0, max_speed=100.0)
    np.testing.assert_array_equal(alone, kw["pref_velocities"])


def test_empty_obstacles_equal_none():
    assert np.array_equal(_call(obstacles=Obstacles.empty()), _call(obstacles=None))


def test_velocity_solver_equals_compute_velocities_and_validates():
    kw = _good()
    pos, vel, pref = kw.pop("positions"), kw.pop("velocities"), kw.pop("pref_velocities")
    kw["obstacles"] = Obstacles([[(5.0, 5.0), (6.0, 5.0), (6.0, 6.0)]])
    solver = VelocitySolver(N, **kw)
    assert np.array_equal(solver(pos, vel, pref), compute_velocities(pos, vel, pref, **kw))
    with pytest.raises(InputError, match="velocities"):
        solver(pos, np.zeros((N + 1, 2)), pref)
    with pytest.raises(InputError, match="positions"):
        solver(np.full((N, 2), np.nan), vel, pref)
    with pytest.raises(InputError, match="radius"):
        VelocitySolver(N, **{**kw, "radius": -1.0})
    with pytest.raises(InputError, match="n must be"):
        VelocitySolver(-1, **kw)
