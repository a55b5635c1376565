"""The 3-D no-overlap safety layer (orcaform.safety3d): invariants on random crowds with
spheres and boxes, agreement with the naive float64 reference (tests/naive_safety3d.py), the
LP fallback, determinism, and validation."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import naive_safety3d as naive
from orcaform.errors import InputError
from orcaform.orca3d import Obstacles3D
from orcaform.orca3d.lp import linear_program3
from orcaform.safety3d import (
    SafetyFilter3D,
    project_agent,
    safe_velocities3,
    safety3_driver,
    segment_box_dist_sq,
)


def _scene(seed, n, spread, overlap, n_spheres, n_boxes, speed_scale):
    """A random crowd: positions in a cube of side ``spread`` (a fraction ``overlap`` of the
    agents moved next to another, so that pairs touch or overlap), random radii, proposals
    up to 1.3 times the speed limit (so some exceed it), spheres and boxes with no agent
    centre inside (agents may overlap their surfaces)."""
    rng = np.random.default_rng(seed)
    P = rng.uniform(0.0, spread, (n, 3))
    radius = rng.uniform(0.2, 0.6, n)
    for i in range(1, n):
        if rng.random() < overlap:
            j = int(rng.integers(0, i))
            u = rng.normal(size=3)
            P[i] = P[j] + u / np.linalg.norm(u) * (radius[i] + radius[j]) * rng.uniform(0.8,
                                                                                       1.05)
    speed = rng.uniform(0.5, 2.0, n)
    dt = float(rng.uniform(0.05, 1.0))
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    Q = u * (speed * rng.uniform(0.0, 1.3, n) * speed_scale)[:, None]
    spheres = np.column_stack((rng.uniform(0.0, spread, (n_spheres, 3)),
                               rng.uniform(0.3, 2.0, n_spheres)))
    lo = rng.uniform(0.0, spread, (n_boxes, 3))
    boxes = np.column_stack((lo, lo + rng.uniform(0.3, 3.0, (n_boxes, 3))))
    obs = Obstacles3D(spheres=spheres, boxes=boxes)
    keep = obs.signed_distance(P) > 0.0
    P, radius, speed, Q = P[keep], radius[keep], speed[keep], Q[keep]
    return P, Q, dt, radius, speed, spheres, boxes, obs


_scenes = st.builds(
    _scene,
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 70),
    spread=st.floats(1.0, 15.0),
    overlap=st.floats(0.0, 0.8),
    n_spheres=st.integers(0, 3),
    n_boxes=st.integers(0, 3),
    speed_scale=st.sampled_from([0.1, 1.0, 3.0]),
)


def _solid_swept_min(p, v, dt, spheres, boxes):
    """(min over the step of the signed distance to each solid, its value at t = 0)."""
    out = []
    for c in spheres:
        d_sq = naive.swept_min_sq(p - c[:3], v, dt)
        out.append((np.sqrt(d_sq) - c[3], np.linalg.norm(p - c[:3]) - c[3], c[3]))
    for b in boxes:
        lo, hi = b[:3], b[3:]
        out.append((naive.segment_box_min(p, v, dt, lo, hi), naive.box_dist(p, lo, hi), 0.0))
    return out


@settings(max_examples=60)
@given(_scenes)
def test_no_new_overlap_no_obstacle_entry_and_kept_proposals_untouched(scene):
    P, Q, dt, radius, speed, spheres, boxes, obs = scene
    out, changed = safe_velocities3(P, Q, time_step=dt, radius=radius, max_speed=speed,
                                    obstacles=obs, return_changed=True)
    n = P.shape[0]
    # kept agents: the proposal bit for bit
    np.testing.assert_array_equal(out[~changed], Q[~changed])
    # projected agents: within their speed limit (LP answers lie on the ball to rounding)
    sp = np.linalg.norm(out, axis=1)
    assert np.all(sp[changed] <= speed[changed] * (1 + 1e-9))
    # every pair: the swept distance over the step stays >= min(R, now), up to the exact
    # check's documented 1e-12 relative tolerance (the computed distances round at ~1e-16)
    i, j = np.triu_indices(n, 1)
    d = P[j] - P[i]
    w = (out[j] - out[i]) if n else d
    ww = np.sum(w * w, axis=1)
    t = np.clip(-np.sum(d * w, axis=1) / np.where(ww > 0, ww, 1.0), 0.0, dt)
    m = d + t[:, None] * w
    swept = np.sqrt(np.sum(m * m, axis=1))
    R = radius[i] + radius[j]
    D = np.linalg.norm(d, axis=1)
    bad = swept < np.minimum(R, D) - 2e-12 * R
    assert not bad.any(), (i[bad], j[bad], swept[bad], D[bad], R[bad])
    # obstacles: no agent comes closer than min(r, now) to any solid (the same tolerance;
    # the golden-section box distance is exact to ~1e-15 m here)
    for i in range(n):
        for swept, now, cr in _solid_swept_min(P[i], out[i], dt, spheres, boxes):
            assert swept >= min(radius[i], now) - 2e-12 * (radius[i] + cr) - 1e-13, (i, swept)


def _check_against_naive(scene):
    P, Q, dt, radius, speed, spheres, boxes, obs = scene
    out, changed = safe_velocities3(P, Q, time_step=dt, radius=radius, max_speed=speed,
                                    obstacles=obs, return_changed=True)
    want, accepted = naive.safe_velocities3(P, Q, dt, radius, speed, spheres, boxes)
    # the same agents keep their proposals (the checks are the documented formulas in
    # float64; a random scene puts no quantity within rounding of a threshold)
    np.testing.assert_array_equal(~changed, accepted)
    np.testing.assert_array_equal(out[accepted], want[accepted])
    # projected agents: the same closest point (the kernel's half-spaces are tightened by a
    # relative 1e-13 and the LP is exact to a few ulps: 1e-9 m/s is far above both)
    np.testing.assert_allclose(out[changed], want[changed], rtol=0, atol=1e-9)


_small_scenes = st.builds(
    _scene,
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 30),
    spread=st.floats(1.0, 10.0),
    overlap=st.floats(0.0, 0.8),
    n_spheres=st.integers(0, 3),
    n_boxes=st.integers(0, 3),
    speed_scale=st.sampled_from([0.1, 1.0, 3.0]),
)


@settings(max_examples=40)
@given(_small_scenes)
def test_agrees_with_the_naive_reference(scene):
    """Small crowds."""
    _check_against_naive(scene)


@pytest.mark.parametrize("seed, n", [(1, 150), (2, 300)])
def test_agrees_with_the_naive_reference_on_larger_crowds(seed, n):
    """Larger crowds (many cells of the 3-D grid)."""
    _check_against_naive(_scene(seed, n, 14.0 * (n / 150) ** (1 / 3), 0.3, 2, 2, 1.0))


@settings(max_examples=30)
@given(_scenes, st.integers(0, 2**32 - 1))
def test_permuting_the_agents_permutes_the_answer(scene, seed):
    P, Q, dt, radius, speed, _, _, obs = scene
    perm = np.random.default_rng(seed).permutation(P.shape[0])
    a, ca = safe_velocities3(P, Q, time_step=dt, radius=radius, max_speed=speed, obstacles=obs,
                             return_changed=True)
    b, cb = safe_velocities3(P[perm], Q[perm], time_step=dt, radius=radius[perm],
                             max_speed=speed[perm], obstacles=obs, return_changed=True)
    # the accepted set is the unique largest fixed point (order-free); the projections see
    # their half-spaces sorted by the neighbours' positions, so in the same order unless two
    # neighbours share a position (then by slot, and the LP is exact up to rounding)
    np.testing.assert_array_equal(ca[perm], cb)
    np.testing.assert_array_equal(a[perm][~cb], b[~cb])
    np.testing.assert_allclose(a[perm], b, rtol=0, atol=1e-9)


def test_two_agents_head_on_take_half_the_gap_each():
    p = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 2.1]])
    v = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    out, changed = safe_velocities3(p, v, time_step=1.0, radius=1.0, max_speed=1.0,
                                    return_changed=True)
    assert changed.all()
    # each may close half of the 0.1 m gap (less the 1e-9 margin) in the step
    np.testing.assert_allclose(out[:, 2], [0.05, -0.05], rtol=1e-7)


def test_grazing_pair_is_accepted_through_the_exact_check():
    """Two agents passing each other side by side: the conservative check fails (they close
    along the line of sight faster than half the gap allows) but the two proposals keep them
    apart, so both keep them, bit for bit; if a third agent forces one of them to change,
    the other is projected too (it depended on the first)."""
    p = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 1.2]])
    v = np.array([[2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])
    out, changed = safe_velocities3(p, v, time_step=1.0, radius=0.5, max_speed=2.0,
                                    return_changed=True)
    assert not changed.any()
    np.testing.assert_array_equal(out, v)
    # a wall of an agent right in front of agent 1: agent 1 must be projected, so agent 0,
    # whose acceptance rested on agent 1's proposal, is projected too
    p3 = np.vstack((p, [[1.9, 0.0, 1.2]]))
    v3 = np.vstack((v, [[0.0, 0.0, 0.0]]))
    out3, changed3 = safe_velocities3(p3, v3, time_step=1.0, radius=0.5, max_speed=2.0,
                                      return_changed=True)
    assert changed3[1] and changed3[0]
    want, acc = naive.safe_velocities3(p3, v3, 1.0, 0.5, 2.0)
    np.testing.assert_array_equal(acc, ~changed3)
    np.testing.assert_allclose(out3, want, atol=1e-9)


def test_overlapping_pair_may_separate_but_not_approach():
    p = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])  # overlapping by 0.5 (radii 0.5)
    apart = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    out, changed = safe_velocities3(p, apart, time_step=0.1, radius=0.5, max_speed=1.0,
                                    return_changed=True)
    assert not changed.any()
    closer = -apart
    out, changed = safe_velocities3(p, closer, time_step=0.1, radius=0.5, max_speed=1.0,
                                    return_changed=True)
    assert changed.all()
    # no motion toward each other (the LP's half-spaces are tightened by a relative 1e-13,
    # so the answer moves apart by ~1e-13 m/s)
    assert out[0, 0] <= 0.0 <= out[1, 0]
    np.testing.assert_allclose(out, 0.0, atol=1e-12)


def test_sphere_and_box_obstacles_stop_the_agent_at_their_surface():
    obs = Obstacles3D(spheres=[[5.0, 0.0, 0.0, 1.0]], boxes=[[-6.0, -1.0, -1.0, -4.0, 1.0, 1.0]])
    p = np.array([[2.5, 0.0, 0.0], [-3.0, 0.0, 0.0]])  # 1.5 m and 1 m from the surfaces
    v = np.array([[1.2, 0.0, 0.0], [-1.2, 0.0, 0.0]])
    out, changed = safe_velocities3(p, v, time_step=1.0, radius=0.5, max_speed=2.0,
                                    obstacles=obs, return_changed=True)
    assert changed.all()
    # the agent takes the whole gap (the obstacle does not move): 1.0 and 0.5 m, less the
    # 1e-9 r margin (the LP's 1e-13 tightening is far inside rtol)
    np.testing.assert_allclose(out[:, 0], [1.0 - 0.5e-9, -(0.5 - 0.5e-9)], rtol=1e-11)
    # flying past the sphere's side: the conservative check fails, the exact one holds
    p = np.array([[3.0, 1.6, 0.0]])
    v = np.array([[1.0, 0.0, 0.0]])
    out, changed = safe_velocities3(p, v, time_step=4.0, radius=0.5, max_speed=1.0,
                                    obstacles=obs, return_changed=True)
    assert not changed.any()


@given(st.integers(0, 2**32 - 1))
def test_segment_box_distance_is_the_minimum_over_the_segment(seed):
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-2, 2, 3)
    hi = lo + rng.uniform(0.1, 3, 3)
    p = rng.uniform(-5, 5, 3)
    v = rng.normal(size=3) * rng.uniform(0, 4)
    v[rng.random(3) < 0.2] = 0.0  # axis-parallel motion
    dt = float(rng.uniform(0.01, 2))
    got = segment_box_dist_sq(*p, *v, dt, *lo, *hi, np.empty(8))
    # the golden-section minimum of the convex distance (~1e-15 relative in the distance),
    # and a dense sampling that can only be >= the minimum
    want = naive.segment_box_min(p, v, dt, lo, hi) ** 2
    assert got == pytest.approx(want, rel=1e-9, abs=1e-18)
    ts = np.linspace(0, dt, 2001)
    samples = min(naive.box_dist(p + t * v, lo, hi) ** 2 for t in ts)
    assert got <= samples * (1 + 1e-12) + 1e-300


def test_lp_parallel_plane_failure_falls_back_to_the_enumeration():
    """Four half-spaces, two of them 1.1e-3 rad apart (within RVO2-3D's epsilon, sqrt(1e-5)
    rad: the LP treats those planes as parallel and reports the set empty), and a proposal
    violating them (found by a random search: about 1 in 30 000 such constellations): the
    answer is still the closest admissible point, by the enumeration."""
    u = np.array([[-0.7837296802233193, 0.2864836350362295, -0.5510852159090117],
                  [0.7143148564273669, 0.6029001771832772, 0.3553387992318365],
                  [-0.7832269212179714, 0.2860404599299056, -0.5520293879518604],
                  [-0.6236128036937649, -0.780485233270825, 0.044157351770543966]])
    h = np.array([0.3413839343886575, 0.4494085728608546, 0.3418211468527942,
                  0.38410068446039136])
    q = np.array([-1.8488280921424067, 0.1976635359048345, -1.8222791678311385])
    dt, speed = 0.5, 2.0
    cons = np.column_stack((u, h * dt))  # (n . v) dt <= beta
    planes = np.column_stack((u * h[:, None], -u))
    fail, *_ = linear_program3(planes, 4, speed, *q, False)
    assert fail < 4  # the plain LP gives up
    x = np.array(project_agent(cons, 4, *q, speed, dt, np.empty((4, 6)), np.empty((4, 4))))
    want = naive.closest_point(q, speed, list(zip(u, h)))
    np.testing.assert_allclose(x, want, atol=1e-9)
    assert np.all(u @ x * dt <= cons[:, 3]) and x @ x <= speed**2


def test_squeezed_agent_stops():
    """An agent touching neighbours on both sides that it is flying into: the admissible set
    is the plane between them (zero width); the tightened LP set is empty and the answer is
    v = 0, which satisfies every constraint exactly."""
    p = np.array([[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    v = np.array([[1.0, 0.5, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    out, changed = safe_velocities3(p, v, time_step=0.1, radius=0.5, max_speed=1.0,
                                    return_changed=True)
    assert changed[0] and not changed[1:].any()
    np.testing.assert_array_equal(out[0], 0.0)


def test_serial_and_parallel_give_the_same_bits():
    P, Q, dt, radius, speed, _, _, obs = _scene(7, 3000, 40.0, 0.5, 2, 2, 1.0)
    n = P.shape[0]
    spheres, boxes = obs.kernel_args()
    outs = []
    for serial in (True, False):
        out = np.empty((n, 3))
        changed = np.zeros(n, dtype=bool)
        safety3_driver(P, Q, radius, speed, dt, spheres, boxes, serial, False, out, changed)
        outs.append((out, changed))
    assert outs[0][1].any() and (~outs[0][1]).any()
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    np.testing.assert_array_equal(outs[0][1], outs[1][1])
    if numba.config.NUMBA_NUM_THREADS > 1:
        # and through the public function, which runs the prange driver for n >= 512
        np.testing.assert_array_equal(safe_velocities3(P, Q, time_step=dt, radius=radius,
                                                       max_speed=speed, obstacles=obs),
                                      outs[0][0])


def test_nothing_close_changes_nothing():
    rng = np.random.default_rng(3)
    P = np.arange(50)[:, None] * np.array([[10.0, 0.0, 0.0]]) + rng.uniform(-1, 1, (50, 3))
    Q = rng.uniform(-1, 1, (50, 3))
    out, changed = safe_velocities3(P, Q, time_step=0.5, radius=0.5, max_speed=2.0,
                                    return_changed=True)
    assert not changed.any()
    np.testing.assert_array_equal(out, Q)


def test_filter_matches_the_function_and_validates():
    P, Q, dt, radius, speed, _, _, obs = _scene(11, 40, 6.0, 0.5, 1, 1, 1.0)
    n = P.shape[0]
    f = SafetyFilter3D(n, time_step=dt, radius=radius, max_speed=speed, obstacles=obs)
    out, changed = f(P, np.zeros((n, 3)), Q)
    want, wc = safe_velocities3(P, Q, time_step=dt, radius=radius, max_speed=speed,
                                obstacles=obs, return_changed=True)
    np.testing.assert_array_equal(out, want)
    np.testing.assert_array_equal(changed, wc)
    assert safe_velocities3(np.zeros((0, 3)), np.zeros((0, 3)), time_step=1.0, radius=1.0,
                            max_speed=1.0).shape == (0, 3)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(positions=np.zeros((2, 2))), r"positions must have shape \(n, 3\)"),
        (dict(proposals=np.zeros((3, 3))), r"proposals must have shape \(2, 3\)"),
        (dict(time_step=0.0), "time_step must be finite and > 0"),
        (dict(radius=-1.0), "radius must be finite and > 0"),
        (dict(max_speed=[1.0, np.nan]), r"max_speed must be finite and >= 0, got nan \(agent 1\)"),
        (dict(obstacles="sphere"), "obstacles must be an orcaform.orca3d.Obstacles3D or None"),
    ],
)
def test_validation(kwargs, message):
    args = dict(positions=np.zeros((2, 3)), proposals=np.zeros((2, 3)), time_step=0.1,
                radius=0.5, max_speed=1.0)
    args.update(kwargs)
    pos = args.pop("positions")
    prop = args.pop("proposals")
    with pytest.raises(InputError, match=message):
        safe_velocities3(pos, prop, **args)
    with pytest.raises(InputError, match="n must be a non-negative integer"):
        SafetyFilter3D(-1, time_step=0.1, radius=0.5, max_speed=1.0)


@pytest.mark.parametrize("seed", [4, 5])
def test_brute_force_and_grid_find_the_same_pairs(seed):
    P, Q, dt, radius, speed, _, _, obs = _scene(seed, 400, 20.0, 0.5, 2, 2, 1.0)
    n = P.shape[0]
    spheres, boxes = obs.kernel_args()
    res = []
    for brute in (True, False):
        out = np.empty((n, 3))
        changed = np.zeros(n, dtype=bool)
        safety3_driver(P, Q, radius, speed, dt, spheres, boxes, True, brute, out, changed)
        res.append((out, changed))
    assert res[0][1].any()
    np.testing.assert_array_equal(res[0][1], res[1][1])
    # (both paths sort the half-spaces by the neighbours' positions; the tolerance covers
    # neighbours sharing a position, whose order then follows the slots)
    np.testing.assert_allclose(res[0][0], res[1][0], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(res[0][0][~res[0][1]], Q[~res[0][1]])


@settings(max_examples=40)
@given(st.integers(0, 2**32 - 1), st.integers(1, 120), st.floats(2.0, 15.0),
       st.floats(0.0, 0.8))
def test_a_planar_crowd_padded_with_z_0_is_the_2d_layer(seed, n, spread, overlap):
    """The same protocol and the same first-order checks in both dimensions: a planar crowd
    (z = 0 everywhere, proposals in the plane) keeps exactly the proposals the 2-D layer
    keeps, and the projections agree (RVO2's 2-D LP and RVO2-3D's 3-D LP find the same
    closest point; the 3-D one stays in the plane)."""
    from orcaform.safety import safe_velocities

    P, Q, dt, radius, speed, *_ = _scene(seed, n, spread, overlap, 0, 0, 1.0)
    P[:, 2] = 0.0
    Q[:, 2] = 0.0
    out3, ch3 = safe_velocities3(P, Q, time_step=dt, radius=radius, max_speed=speed,
                                 return_changed=True)
    out2, ch2 = safe_velocities(P[:, :2], np.zeros((P.shape[0], 2)), Q[:, :2], time_step=dt,
                                radius=radius, max_speed=speed, return_changed=True)
    np.testing.assert_array_equal(ch3, ch2)
    np.testing.assert_array_equal(out3[~ch3, :2], out2[~ch2])
    # (both LPs are exact to a few ulps on half-spaces tightened by the same 1e-13)
    np.testing.assert_allclose(out3[:, :2], out2, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out3[:, 2], 0.0, rtol=0, atol=1e-15)
