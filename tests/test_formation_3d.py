"""The formation side in 3-D: controller, offsets, leaders, stability, scenario files, the
simulation with avoidance off, metrics and figures.  2-D stays bit for bit what it was."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from orcaform.errors import InputError, ScenarioError
from orcaform.formation import ConsensusController, FormationSchedule, cube, pad, permute, square
from orcaform.graph import paper_fig2, ring
from orcaform.leader import make_leader
from orcaform.metrics import compute_metrics, pair_clearance
from orcaform.scenario import load_scenario, scenario_from_dict
from orcaform.simulation import Simulation
from orcaform.solids import Box, Sphere, solid_clearance
from orcaform.stability import discrete_matrix, eigenvalues, lyapunov, system_matrix


# --------------------------------------------------------------------------- controller
def _old_2d_kernel(indptr, indices, a, b, P, V, H, k1, k2, pl, vl, al):
    """The 2-D kernel as it was before it became dimension-generic (plain Python floats:
    the same IEEE operations in the same order), kept as the bit-for-bit reference."""
    out = np.empty_like(P)
    for i in range(P.shape[0]):
        pix, piy = P[i, 0] - H[i, 0], P[i, 1] - H[i, 1]
        vix, viy = V[i, 0], V[i, 1]
        sx = sy = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            j, w = indices[k], a[k]
            sx += w * (k1 * (pix - (P[j, 0] - H[j, 0])) + k2 * (vix - V[j, 0]))
            sy += w * (k1 * (piy - (P[j, 1] - H[j, 1])) + k2 * (viy - V[j, 1]))
        if b[i] != 0.0:
            sx += b[i] * (k1 * (pix - pl[0]) + k2 * (vix - vl[0]))
            sy += b[i] * (k1 * (piy - pl[1]) + k2 * (viy - vl[1]))
        out[i, 0], out[i, 1] = al[0] - sx, al[1] - sy
    return out


@given(st.integers(0, 2**32 - 1), st.integers(2, 12))
def test_2d_controller_unchanged_bit_for_bit(seed, n):
    rng = np.random.default_rng(seed)
    topo = ring(n) if n > 2 else paper_fig2()
    n = topo.n_followers
    ctl = ConsensusController(topo, float(rng.uniform(0.1, 3)), float(rng.uniform(0.1, 5)))
    P, V, H = (rng.normal(scale=10, size=(n, 2)) for _ in range(3))
    pl, vl, al = (rng.normal(size=2) for _ in range(3))
    u = ctl.acceleration(P, V, H, pl, vl, al)
    ref = _old_2d_kernel(ctl._indptr, ctl._indices, ctl._a, ctl._b, P, V, H, ctl.k1, ctl.k2,
                         pl, vl, al)  # fmt: skip
    np.testing.assert_array_equal(u, ref)


@given(st.integers(0, 2**32 - 1))
def test_3d_controller_is_the_2d_law_per_axis(seed):
    """``u`` is computed axis by axis, so a 3-D state's (x, y) and (x, z) parts give exactly
    the 2-D law's answer on those parts; and it equals the stacked form to rounding."""
    rng = np.random.default_rng(seed)
    ctl = ConsensusController(paper_fig2(), 1.5, 3.5)
    P, V, H = (rng.normal(scale=10, size=(4, 3)) for _ in range(3))
    pl, vl, al = (rng.normal(size=3) for _ in range(3))
    u = ctl.acceleration(P, V, H, pl, vl, al)
    assert u.shape == (4, 3)
    for cols in ([0, 1], [0, 2]):
        u2 = ctl.acceleration(P[:, cols], V[:, cols], H[:, cols], pl[cols], vl[cols], al[cols])
        np.testing.assert_array_equal(u[:, cols], u2)
    # the stacked (scipy) form sums in another order: equal to a few ulps of the terms
    np.testing.assert_allclose(u, ctl.acceleration_stacked(P, V, H, pl, vl, al),
                               rtol=1e-12, atol=1e-10)  # fmt: skip


def test_controller_dimension_errors():
    ctl = ConsensusController(paper_fig2(), 1.5, 3.5)
    p3, p2 = np.zeros((4, 3)), np.zeros((4, 2))
    with pytest.raises(InputError, match=r"V: expected shape \(4, 3\)"):
        ctl.acceleration(p3, p2, p3, [0, 0, 0], [0, 0, 0])
    with pytest.raises(InputError, match="leader_pos: expected a 3-vector"):
        ctl.acceleration(p3, p3, p3, [0, 0], [0, 0, 0])
    with pytest.raises(InputError, match=r"P: expected shape \(4, 2 or 3\)"):
        ctl.acceleration(np.zeros((4, 4)), p3, p3, [0, 0, 0], [0, 0, 0])
    with pytest.raises(InputError, match=r"out: expected .* shape \(4, 3\)"):
        ctl.acceleration(p3, p3, p3, [0, 0, 0], [0, 0, 0], out=np.empty((4, 2)))


def test_cube_offsets_and_opposite_swap():
    h = cube(10.0)
    assert h.shape == (8, 3)
    np.testing.assert_array_equal(h[:4, :2], square(10.0))  # 1..4: the square at z = -5
    np.testing.assert_array_equal(h[:4, 2], -5.0)
    np.testing.assert_array_equal(h[4:, :2], square(10.0))
    swapped = permute(h, list(range(8, 0, -1)))
    np.testing.assert_array_equal(swapped, -h)  # everybody to the opposite vertex
    np.testing.assert_array_equal(pad(square(10.0), 2.0)[:, 2], 2.0)
    s = FormationSchedule(h, changes=[(100.0, swapped)])
    assert s.dim == 3 and s.offsets_at([0.0, 100.0]).shape == (2, 8, 3)
    with pytest.raises(InputError, match=r"changes\[0\].offsets: expected an \(n, 3\)"):
        FormationSchedule(h, changes=[(1.0, np.zeros((8, 2)))])


# --------------------------------------------------------------------------- leaders
def _check_derivatives(leader, t):
    """Velocity and acceleration are the exact derivatives: central differences agree to
    O(h^2) ~ 1e-8 of the motion's scale (h = 1e-4 s)."""
    h = 1e-4
    p, v, a = leader.state(t)
    pp, vp, _ = leader.state(t + h)
    pm, vm, _ = leader.state(t - h)
    np.testing.assert_allclose((pp - pm) / (2 * h), v, atol=1e-7)
    np.testing.assert_allclose((vp - vm) / (2 * h), a, atol=1e-7)


def test_helix_leader():
    lead = make_leader("helix", center=[-30, 0, 0], radius=30, period=600, climb=0.1)
    assert lead.dim == 3
    t = np.linspace(0, 300, 31)
    p, v, a = lead.state(t)
    np.testing.assert_allclose(np.hypot(p[:, 0] + 30, p[:, 1]), 30.0, rtol=1e-14)
    np.testing.assert_allclose(p[:, 2], 0.1 * t, atol=1e-12)
    np.testing.assert_allclose(p[0], [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(p[-1], [-60, 0, 30], atol=1e-9)  # half a turn, 30 m up
    np.testing.assert_allclose(v[:, 2], 0.1)
    np.testing.assert_allclose(a[:, 2], 0.0)
    _check_derivatives(lead, t)
    cw = make_leader("helix", radius=2, period=10, clockwise=True)
    assert cw.state(2.5)[0][1] < 0  # clockwise: a quarter turn goes to -y
    assert make_leader("helix", **lead.params()).params() == lead.params()


@pytest.mark.parametrize("kind, params", [
    ("static", {"start": [1, 2, 3]}),
    ("line", {"velocity": [0.2, 0, 0.05]}),
    ("line", {"velocity": [0, 0, 1], "start": [1, 1, 1]}),  # a pure climb
    ("sine", {"velocity": [0.2, 0, 0.1], "amplitude": 5, "period": 40, "start": [0, 0, 3]}),
    ("circle", {"radius": 3, "period": 20, "center": [1, 2, 7]}),
    ("waypoints", {"points": [[0, 0, 0], [3, 4, 0], [3, 4, 12]], "speed": 1.3, "loop": True}),
])
def test_3d_leaders_have_exact_derivatives(kind, params):
    lead = make_leader(kind, **params)
    assert lead.dim == 3
    t = np.array([0.3, 4.1, 7.7, 13.2])
    if kind != "waypoints":
        _check_derivatives(lead, t)
    p, v, a = lead.state(t)
    assert p.shape == v.shape == a.shape == (4, 3)


def test_3d_leaders_reduce_to_2d():
    """A planar kind in 3-D moves like its 2-D self with the third coordinate held (or, for
    line/waypoints, moving linearly); the 2-D part is the 2-D leader's bit for bit."""
    t = np.linspace(0, 50, 11)
    for kind, p2, p3 in [
        ("circle", {"radius": 3, "period": 20}, {"radius": 3, "period": 20,
                                                 "center": [0, 0, 4]}),
        ("sine", {"velocity": [0.2, 0.1], "amplitude": 5, "period": 40},
         {"velocity": [0.2, 0.1, 0.0], "amplitude": 5, "period": 40}),
        ("waypoints", {"points": [[0, 0], [3, 4]], "speed": 1},
         {"points": [[0, 0, 0], [3, 4, 0]], "speed": 1}),
    ]:
        s2, s3 = make_leader(kind, **p2).state(t), make_leader(kind, **p3).state(t)
        for a2, a3 in zip(s2, s3):
            np.testing.assert_array_equal(a3[:, :2], a2)
    lifted = make_leader("circle", radius=3, period=20, center=[0, 0, 4]).state(t)
    np.testing.assert_array_equal(lifted[0][:, 2], 4.0)
    np.testing.assert_array_equal(lifted[1][:, 2], 0.0)


# --------------------------------------------------------------------------- stability
def test_stability_spectrum_is_the_same_in_3d():
    g = paper_fig2()
    e2, e3 = eigenvalues(g, 1.5, 3.5), eigenvalues(g, 1.5, 3.5, dim=3)
    assert e3.size == 24 and e2.size == 16
    np.testing.assert_array_equal(np.unique(e3), np.unique(e2))
    m3 = system_matrix(g, 1.5, 3.5, dim=3)
    assert m3.shape == (24, 24)
    # eig(M (x) I_3) are the compact eigenvalues, each three times (the dense solver is good
    # to ~1e-12 here; values are rounded to 1e-6 so that conjugate pairs sort alike)
    def canon(z):  # conjugate pairs sort the same way whatever the last-bit rounding
        z = np.round(z, 6)
        return z[np.lexsort((z.imag, z.real))]

    np.testing.assert_allclose(canon(np.linalg.eigvals(m3)), canon(e3), atol=1e-5)
    p = lyapunov(g, 1.5, 3.5, dim=3)
    np.testing.assert_allclose(m3.T @ p + p @ m3, -np.eye(24), atol=1e-10)
    with pytest.raises(InputError, match="dim: expected 2"):
        system_matrix(g, 1.5, 3.5, dim=4)


def test_discrete_matrix_predicts_the_3d_run():
    """Avoidance off, constant-velocity leader, speeds below max: the 3-D run's error follows
    ``A_d^k e(0)`` with ``A_d`` of dim = 3 (to 1e-9: 600 steps of rounding)."""
    sc = _cube_scenario({"duration": 30.0, "formation.changes": [],
                         "leader": {"trajectory": "line", "velocity": [0.2, 0.1, 0.05]}})
    res = Simulation(sc).run()
    a_d = discrete_matrix(sc.topology(), sc.k1, sc.k2, sc.dt, dim=3)
    e = np.concatenate([res.formation_error[0].ravel(),
                        (res.velocities[0] - res.leader_velocity[0]).ravel()])  # fmt: skip
    for _ in range(1, res.time.size):
        e = a_d @ e
    np.testing.assert_allclose(e[:24], res.formation_error[-1].ravel(), atol=1e-9)


# --------------------------------------------------------------------------- scenarios
def _cube_raw() -> dict:
    h = cube(10.0)
    return {
        "name": "cube-test", "dt": 0.05, "duration": 20.0,
        "agents": {"positions": (2 * h).tolist(), "radius": 0.3, "max_speed": 10.0,
                   "neighbor_dist": 5.0, "max_neighbors": 5, "time_horizon": 5.0,
                   "time_horizon_obst": 5.0},
        "control": {"k1": 1.5, "k2": 3.5},
        "graph": {"edges": [[1, 2], [1, 3], [1, 5], [8, 4], [8, 6], [8, 7]], "leader": [1, 8]},
        "leader": {"trajectory": "helix", "radius": 30.0, "period": 600.0, "climb": 0.1,
                   "center": [-30.0, 0.0, 0.0]},
        "formation": {"offsets": h.tolist(),
                      "changes": [{"time": 10.0, "offsets": (-h).tolist()}]},
        "collision_avoidance": {"enabled": False},
    }


def _cube_scenario(overrides: dict | None = None):
    raw = _cube_raw()
    for key, value in (overrides or {}).items():
        node = raw
        *head, last = key.split(".")
        for part in head:
            node = node.setdefault(part, {})
        node[last] = value
    return scenario_from_dict(raw, source="cube-test")


def test_3d_scenario_loads():
    sc = _cube_scenario()
    assert sc.dim == 3
    assert sc.agents.positions.shape == sc.agents.velocities.shape == (8, 3)
    assert sc.formation.offsets.shape == (8, 3)
    assert sc.leader_trajectory().dim == 3
    static = _cube_scenario({"leader": {"trajectory": "static"}})
    np.testing.assert_array_equal(static.leader_trajectory().state(1.0)[0], [0, 0, 0])


@pytest.mark.parametrize("key, value, fragment", [
    ("agents.velocities", [[0, 0]] * 8, "agents.velocities[0] = [0, 0]: expected a point "
                                        "[x, y, z] of three finite numbers (a 3-D scenario"),
    ("formation.offsets", [[0, 0]] * 8,
     "formation.offsets[0] = [0, 0]: expected a point [x, y, z]"),
    ("leader.center", [0, 0], "leader.center = [0, 0]: expected a point [x, y, z]"),
    ("agents.goals", [[0, 0, 0, 0]] * 8, "agents.goals[0] = [0, 0, 0, 0]: expected a point"),
])
def test_3d_scenario_point_keys_must_agree(key, value, fragment):
    with pytest.raises(ScenarioError) as info:
        _cube_scenario({key: value})
    assert fragment in str(info.value)


def test_2d_scenario_rejects_3d_points_and_solids():
    with pytest.raises(ScenarioError, match=r"agents.velocities\[0\] = \[0, 0, 0\]: expected a "
                       r"point \[x, y\] of two finite numbers \(a 2-D scenario"):
        load_scenario("paper-1", {"agents.velocities": [[0, 0, 0]] * 4})
    with pytest.raises(ScenarioError, match="'helix' climbs in z"):
        load_scenario("paper-1", {"leader": {"trajectory": "helix", "radius": 1, "period": 9}})
    with pytest.raises(ScenarioError, match=r"obstacles\[0\]: spheres .* are 3-D obstacles"):
        load_scenario("paper-1", {"obstacles": [{"center": [0, 0], "radius": 1}]})
    with pytest.raises(ScenarioError, match="a point .x, y. or .x, y, z. of finite numbers"):
        load_scenario("paper-1", {"agents.positions": [[0, 0, 0, 0]]})


def test_3d_obstacles_parse():
    sc = _cube_scenario({"obstacles": [{"center": [1, 2, 3], "radius": 2.0},
                                       {"min": [0, 0, 0], "max": [1, 2, 3]}]})  # fmt: skip
    (s, b) = sc.solids
    assert isinstance(s, Sphere) and isinstance(b, Box) and sc.obstacles == ()
    np.testing.assert_array_equal(s.center, [1, 2, 3])
    np.testing.assert_array_equal(b.hi, [1, 2, 3])
    for obs, fragment in [
        ({"vertices": [[0, 0], [1, 0], [0, 1]]}, "obstacles[0].vertices: polygons are 2-D"),
        ({"center": [0, 0, 0]}, "missing key 'obstacles[0].radius'"),
        ({"center": [0, 0, 0], "radius": 1, "min": [0, 0, 0]}, "not both"),
        ({"center": [0, 0], "radius": 1},
         "obstacles[0].center = [0, 0]: expected a point [x, y, z]"),
        ({"center": [0, 0, 0], "radius": -1}, "obstacles[0].radius = -1: expected"),
        ({"min": [0, 0, 0], "max": [1, 0, 1]}, "obstacles[0].max = [1, 0, 1]: expected a corner"),
        ({"min": [0, 0, 0]}, "missing key 'obstacles[0].max'"),
        ({"centre": [0, 0, 0]}, "unknown key 'obstacles[0].centre'"),
    ]:
        with pytest.raises(ScenarioError) as info:
            _cube_scenario({"obstacles": [obs]})
        assert fragment in str(info.value), (obs, str(info.value))


# --------------------------------------------------------------------------- simulation
def test_padded_2d_scenario_gives_the_2d_formation_error():
    """paper-1 with z = 0 everywhere, avoidance off: the formation error is the 2-D run's to
    1e-9 (the only difference is the speed clamp's norm, hypot vs sqrt of the sum of
    squares, an ulp apart; the law itself is computed per axis, bit for bit)."""
    over = {"collision_avoidance.enabled": False}
    sc2 = load_scenario("paper-1", over)
    raw = dict(sc2.raw)
    raw["agents"] = {**raw["agents"],
                     "positions": pad(sc2.agents.positions).tolist(),
                     "velocities": pad(sc2.agents.velocities).tolist()}  # fmt: skip
    raw["leader"] = {**raw["leader"], "start": [0.0, 0.0, 0.0], "velocity": [0.2, 0.0, 0.0]}
    raw["formation"] = {"offsets": pad(sc2.formation.offsets).tolist(),
                        "changes": [{"time": t, "offsets": pad(h).tolist()}
                                    for t, h in sc2.formation.changes]}  # fmt: skip
    sc3 = scenario_from_dict(raw, source="padded")
    assert sc3.dim == 3
    r2, r3 = Simulation(sc2).run(), Simulation(sc3).run()
    np.testing.assert_array_equal(r3.positions[..., 2], 0.0)
    np.testing.assert_allclose(r3.formation_error[..., :2], r2.formation_error, rtol=0,
                               atol=1e-9)  # fmt: skip
    m2, m3 = compute_metrics(r2), compute_metrics(r3)
    assert m3["collisions"] == m2["collisions"] > 0  # the swap overlaps with avoidance off
    assert m3["settle_times"] == m2["settle_times"]
    assert abs(m3["formation_error_max"] - m2["formation_error_max"]) < 1e-9


def test_3d_run_avoidance_off_re_forms_and_overlaps():
    sc = _cube_scenario({"duration": 40.0, "formation.changes": [
        {"time": 20.0, "offsets": (-cube(10.0)).tolist()}]})
    res = Simulation(sc).run()
    T = sc.n_steps + 1
    assert res.positions.shape == res.velocities.shape == res.offsets.shape == (T, 8, 3)
    assert res.leader_position.shape == (T, 3)
    m = res.metrics()
    assert m["collisions"] > 0  # all eight meet at the centre
    for ph in m["phases"]:  # decay rate 0.365 /s: 20 s shrink the error by e^-7
        assert ph["error_max_end"] < 0.05
    df = res.to_pandas()
    assert {"z", "vz", "pvz", "ez", "leader_z"} <= set(df.columns)
    # the leader's helix: the centre of the settled cube climbs with it
    np.testing.assert_allclose(res.positions[-1].mean(axis=0), res.leader_position[-1],
                               atol=0.05)  # fmt: skip


def test_3d_pref_noise_is_seeded_and_bounded():
    sc = _cube_scenario({"duration": 1.0, "agents.pref_noise": 1e-3})
    a, b = Simulation(sc).run(), Simulation(sc).run()
    np.testing.assert_array_equal(a.positions, b.positions)
    quiet = Simulation(_cube_scenario({"duration": 1.0})).run()
    dv = np.linalg.norm(a.pref_velocities[0] - quiet.pref_velocities[0], axis=1)
    assert np.all(dv < 1e-3) and np.all(dv > 0)


# --------------------------------------------------------------------------- metrics
def test_pair_clearance_3d_against_naive():
    rng = np.random.default_rng(3)
    pos = rng.normal(scale=2.0, size=(5, 7, 3))
    rad = rng.uniform(0.1, 0.5, 7)
    mins, pairs, counts = pair_clearance(pos, rad)
    for t in range(5):
        c = [(math.dist(pos[t, i], pos[t, j]) - rad[i] - rad[j], i, j)
             for i in range(7) for j in range(i + 1, 7)]  # fmt: skip
        best = min(c)
        assert mins[t] == pytest.approx(best[0], abs=1e-12)
        assert tuple(pairs[t]) == best[1:]
        assert counts[t] == sum(x[0] < 0 for x in c)


def test_solid_clearance_against_naive():
    s, b = Sphere([0, 0, 0], 2.0), Box([3, -1, -1], [5, 1, 1])
    pts = np.array([[[0, 0, 3], [0, 0, 1], [4, 0, 0], [6, 2, 0], [4, 0, 0.9]]], dtype=float)
    c = solid_clearance(pts, np.full(5, 0.5), (s, b))
    # by hand: 3-2; 1-2; inside the box 1 from a face; corner-ish distance sqrt(1+1); 0.1
    np.testing.assert_allclose(c[0], [0.5, -1.5, -1.5, math.sqrt(2) - 0.5, -0.6], atol=1e-12)


def test_3d_metrics_count_obstacle_hits():
    sc = _cube_scenario({"duration": 5.0, "obstacles": [{"center": [0, 0, 0], "radius": 1.0}]})
    res = Simulation(sc).run()
    m = res.metrics()
    assert m["min_obstacle_clearance"] > 0  # the cube's centre is empty: nobody near it
    sc = _cube_scenario({"duration": 5.0, "obstacles": [{"center": [-10, -10, -10],
                                                         "radius": 1.0}]})  # fmt: skip
    m = Simulation(sc).run().metrics()
    assert m["obstacle_collisions"] > 0 and m["min_obstacle_clearance_agent"] == 1


# --------------------------------------------------------------------------- figures
def test_3d_figures(tmp_path):
    from matplotlib.image import imread

    from orcaform import viz
    from orcaform.io import atomic_savefig

    sc = _cube_scenario({"duration": 14.0, "obstacles": [{"center": [-3, 12, 0], "radius": 2},
                                                         {"min": [5, 5, 5], "max": [7, 8, 9]}]})
    res = Simulation(sc).run()
    fig = viz.plot_trajectories(res)
    assert any(getattr(ax, "name", "") == "3d" for ax in fig.axes)
    zoom = fig.axes[-1]
    assert "spheres to scale" in zoom.get_title()
    m = res.metrics()
    assert f"{m['min_clearance']:.3g}" in zoom.get_title()
    errors = viz.plot_errors(res)
    titles = [ax.get_title(loc="left") for ax in errors.axes]
    assert [t[0] for t in titles[:3]] == ["X", "Y", "Z"]
    # the z panel holds e_z of every agent
    z_lines = errors.axes[2].get_lines()
    np.testing.assert_array_equal(z_lines[0].get_ydata(), res.formation_error[:, 0, 2])
    for name, f in (("t.png", fig), ("e.png", errors)):
        img = imread(atomic_savefig(f, tmp_path / name, dpi=60))
        gray = img[..., :3].mean(axis=2)
        assert len(np.unique((gray * 255).astype(int))) > 50  # a real drawing
    gif = viz.animate(res, tmp_path / "a.gif", max_frames=4, dpi=30)
    assert gif.stat().st_size > 1000


def test_cli_runs_and_checks_a_3d_file(tmp_path, capsys):
    import json

    from orcaform.cli import main

    h = cube(10.0)
    text = f"""
name = "cube-cli"
dt = 0.05
duration = 3.0
[agents]
positions = {(2 * h).tolist()}
radius = 0.3
max_speed = 10.0
neighbor_dist = 5.0
max_neighbors = 5
time_horizon = 5.0
time_horizon_obst = 5.0
[control]
k1 = 1.5
k2 = 3.5
[graph]
edges = [[1, 2], [1, 3], [1, 5], [8, 4], [8, 6], [8, 7]]
leader = [1, 8]
[leader]
trajectory = "line"
velocity = [0.2, 0.0, 0.1]
[formation]
offsets = {h.tolist()}
"""
    f = tmp_path / "cube.toml"
    f.write_text(text)
    out = tmp_path / "run"
    assert main(["run", str(f), "--no-avoidance", "--out", str(out), "--no-progress",
                 "--no-figures"]) == 0
    with np.load(out / "trajectory.npz") as z:
        assert z["positions"].shape == (61, 8, 3) and z["leader_position"].shape == (61, 3)
    assert json.loads((out / "metrics.json").read_text())["n_agents"] == 8
    capsys.readouterr()
    assert main(["check", str(f)]) == 0
    assert "stability: OK" in capsys.readouterr().out
    f.write_text(text.replace("velocity = [0.2, 0.0, 0.1]", "velocity = [0.2, 0.0]"))
    assert main(["run", str(f), "--no-avoidance", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "leader.velocity = [0.2, 0.0]: expected a point [x, y, z]" in err
    assert len(err.strip().splitlines()) == 1


# --------------------------------------------------------------------------- sweeps
def _write_cube_file(tmp_path, duration=4.0):
    import json as _json

    raw = _cube_raw()
    raw["duration"] = duration
    lines = [f"dt = {raw['dt']}", f"duration = {duration}"]
    for table in ("agents", "control", "graph", "leader", "collision_avoidance"):
        lines.append(f"[{table}]")
        lines += [f"{k} = {_json.dumps(v)}" for k, v in raw[table].items()]  # JSON is TOML here
    lines.append("[formation]")
    lines.append(f"offsets = {raw['formation']['offsets']}")
    f = tmp_path / "cube.toml"
    f.write_text("\n".join(lines) + "\n")
    return f


def test_sweep_draws_3d_positions_and_runs(tmp_path):
    from orcaform.sweep import PositionSampler, load_sweep, plan_sweep, run_sweep

    base = _write_cube_file(tmp_path)
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'base = "{base}"\nruns = 3\n[initial]\n'
                     'positions = {box = [[-15, -15, -15], [15, 15, 15]], min_spacing = 2.0}\n')
    spec = load_sweep(sweep)
    cases = plan_sweep(spec)
    for case in cases:
        pos = np.array(case.overrides["agents.positions"])
        assert pos.shape == (8, 3) and np.all(np.abs(pos) <= 15)
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + 1e9 * np.eye(8)
        assert d.min() >= 2.0
    df = run_sweep(spec, tmp_path / "out", workers=0, plots=False).table
    assert len(df) == 3 and df["error"].isna().all() and (df["n_agents"] == 8).all()
    # a 2-D region against a 3-D base, and a 3-D ball sampled uniformly inside it
    sweep.write_text(f'base = "{base}"\nruns = 2\n[initial]\n'
                     'positions = {disc = {center = [0, 0], radius = 20}}\n')
    with pytest.raises(ScenarioError, match="initial.positions.disc: a 2-D region, but the "
                       "base scenario .* is 3-D"):
        load_sweep(sweep)
    ball = PositionSampler.from_toml({"ball": {"center": [1, 2, 3], "radius": 4.0}})
    pts = ball.sample(4000, np.random.default_rng(0))
    r = np.linalg.norm(pts - [1, 2, 3], axis=1)
    assert r.max() <= 4.0
    # uniform in volume: the fraction within half the radius is 1/8 (4000 draws: +-0.02 is
    # more than 3 standard deviations, sqrt(0.125 * 0.875 / 4000) = 0.0052)
    assert abs(np.mean(r < 2.0) - 0.125) < 0.02
    jitter = PositionSampler.from_toml({"jitter": 0.1})
    assert jitter.sample(8, np.random.default_rng(0), 2 * cube(10.0)).shape == (8, 3)
