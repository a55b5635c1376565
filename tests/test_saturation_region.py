"""The Lyapunov level set within which the formation input never exceeds max_accel."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.linalg import expm

from orcaform.cli import main
from orcaform.graph import paper_fig2, ring
from orcaform.stability import saturation_region, system_matrix


@pytest.mark.parametrize("topo", [paper_fig2(), ring(6, pinned=[1, 4])])
def test_no_trajectory_from_the_region_saturates(topo):
    k1, k2, a = 1.5, 3.5, 3.0
    reg = saturation_region(topo, k1, k2, a)
    n = topo.n_followers
    g = topo.lb_matrix().toarray()
    kmat = np.hstack([-k1 * g, -k2 * g])
    m0 = system_matrix(topo, k1, k2, compact=True)
    steps = [expm(m0 * t) for t in np.linspace(0.0, 30.0, 301)]
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(60):
        e = rng.normal(size=(2 * n, 2))
        e *= np.sqrt(reg.level / reg.value(e[:n], e[n:]))  # on the boundary W = c*
        for s in steps:
            worst = max(worst, float(np.max(np.linalg.norm(kmat @ (s @ e), axis=1))))
    # W never increases along de/dt = M e, and |u_i| <= sqrt(W) g_i on {W <= c*}.
    assert worst <= a * (1 + 1e-9)
    # The bound is tight at t = 0: along P0^-1 k_i the input reaches the limit.
    i = int(np.argmax(reg.gains))
    d = np.linalg.solve(reg.p0, kmat[i])
    e = np.zeros((2 * n, 2))
    e[:, 0] = d * np.sqrt(reg.level / (d @ reg.p0 @ d))
    assert np.linalg.norm(kmat[i] @ e) == pytest.approx(a, rel=1e-9)
    # The ball is inside the region.
    u = rng.normal(size=(2 * n, 2))
    u *= reg.ball_radius / np.linalg.norm(u)
    assert reg.inside(u[:n], u[n:])


def test_feedforward_shrinks_the_region_and_can_close_it():
    topo = paper_fig2()
    full = saturation_region(topo, 1.5, 3.5, 3.0)
    less = saturation_region(topo, 1.5, 3.5, 3.0, feedforward=1.0)
    assert less.level == pytest.approx(full.level * (2.0 / 3.0) ** 2)
    assert saturation_region(topo, 1.5, 3.5, 3.0, feedforward=3.0).level == 0.0


def test_check_reports_the_region(capsys):
    assert main(["check", "paper-1-avo"]) == 0
    out = capsys.readouterr().out
    assert "u never saturates while W(e)" in out and "smooth transition" in out
    assert main(["check", "paper-1", "--max-accel", "3", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)["saturation"]
    assert d["max_accel"] == [3.0] * 4 and not d["initial_inside"]
    assert d["instant_changes"][0]["time"] == 100.0 and not d["instant_changes"][0]["inside"]
    assert d["initial_linear_peak_input"] > 3.0
    assert main(["check", "paper-1"]) == 0
    assert "saturation" not in capsys.readouterr().out
    assert main(["check", "paper-1", "--max-accel", "-1"]) == 2
