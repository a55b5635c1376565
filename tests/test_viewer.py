"""viewer.html on the Python side: self-contained, small, faithful to the run, decimated (and
saying so) when large, and the `view` / `run --html` commands.  The page in a real browser is
tested in test_viewer_browser.py."""

from __future__ import annotations

import base64
import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

from orcaform.cli import main
from orcaform.errors import InputError
from orcaform.io import atomic_save_npz
from orcaform.viewer import MAX_BYTES, load_run, viewer_html, viewer_payload, write_viewer

_DATA = re.compile(r'<script type="application/json" id="orcaform-data">(.*?)</script>', re.S)


def payload_of(html: str) -> dict:
    m = _DATA.search(html)
    assert m, "no data element"
    return json.loads(m.group(1))


def f32(b64: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(b64), dtype="<f4")


def synthetic_run_3d(folder: Path, T: int = 61, n: int = 3) -> Path:
    """A run folder with (T, n, 3) arrays, as 3-D runs write them (helix paths)."""
    t = np.arange(T) * 0.05
    pos = np.zeros((T, n, 3))
    for i in range(n):
        pos[:, i, 0] = 2.0 * i + t
        pos[:, i, 1] = np.cos(t + i)
        pos[:, i, 2] = 1.0 + 0.5 * i + 0.3 * np.sin(2 * t)
    vel = np.gradient(pos, t, axis=0)
    leader = np.zeros((T, 3))
    leader[:, 0] = t
    offsets = np.broadcast_to(pos[0] - leader[0], (T, n, 3)).copy()
    atomic_save_npz(folder / "trajectory.npz", time=t, step=np.arange(T), positions=pos,
                    velocities=vel, pref_velocities=vel, leader_position=leader,
                    leader_velocity=np.gradient(leader, t, axis=0), offsets=offsets,
                    radius=np.full(n, 0.25), change_times=np.zeros(0), dt=np.float64(0.05),
                    collision_avoidance=np.bool_(True))  # fmt: skip
    metrics = {"scenario": "helix-3d", "kind": "formation", "n_agents": n, "dt": 0.05,
               "duration": float(t[-1]), "collision_avoidance": True, "collisions": 0,
               "deadlock": False, "deadlock_episodes": []}  # fmt: skip
    (folder / "metrics.json").write_text(json.dumps(metrics))
    scenario = {"name": "helix-3d", "description": "three agents on helices", "dt": 0.05,
                "graph": {"edges": [[1, 2], [2, 3]], "leader": [1]},
                "obstacles": [{"center": [1.0, -3.0, -1.5], "radius": 0.5},
                              {"min": [4.0, 2.0, -2.0], "max": [5.0, 3.0, -1.0]}]}  # fmt: skip
    (folder / "scenario.json").write_text(json.dumps(scenario))
    return folder


@pytest.fixture(scope="module")
def paper1_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("p1")
    assert main(["run", "paper-1", "--out", str(out), "--html", "--no-figures",
                 "--no-progress"]) == 0  # fmt: skip
    return out


@pytest.fixture(scope="module")
def circle_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("circle")
    assert main(["run", "circle", "--out", str(out), "--no-figures", "--no-progress"]) == 0
    return out


def test_run_html_writes_a_self_contained_page(paper1_dir: Path):
    html = (paper1_dir / "viewer.html").read_text(encoding="utf-8")
    # nothing fetched from anywhere: no external script, style, image, font or link
    assert not re.search(r"https?://", html)
    assert not re.search(r"<script[^>]*\ssrc=", html)
    assert not re.search(r"<link(?![^>]*href=\"data:)[^>]*href=", html)
    assert "@import" not in html and "url(" not in html
    assert "default-src 'none'" in html  # and the page's CSP forbids any fetch anyway
    # the DOM contract of the tests
    for needle in ('<input type="range" id="time"', 'id="time-label"', 'id="play"'):
        assert needle in html
    # small: paper-1 (4001 rows, 4 agents) is well under "a few MB"
    assert (paper1_dir / "viewer.html").stat().st_size < 1_500_000


def test_payload_is_the_trajectory(paper1_dir: Path):
    d = payload_of((paper1_dir / "viewer.html").read_text(encoding="utf-8"))
    run = load_run(paper1_dir)
    pos = run.arrays["positions"]
    assert d["T"] == d["T_recorded"] == pos.shape[0] and d["decimation"]["stride"] == 1
    assert (d["n"], d["dim"]) == (4, 2)
    np.testing.assert_array_equal(f32(d["positions"]).reshape(pos.shape), pos.astype("<f4"))
    time_ = np.frombuffer(base64.b64decode(d["time"]), dtype="<f8")
    np.testing.assert_array_equal(time_, run.arrays["time"])  # exact times: 101.45 is a row
    speed = np.hypot(*np.moveaxis(run.arrays["velocities"], -1, 0))
    np.testing.assert_allclose(f32(d["speed"]).reshape(speed.shape), speed, rtol=1e-6)
    # chart: min clearance per row, its minimum is the metrics' closest approach
    m = run.metrics
    clear = f32(d["clearance"])
    assert clear.min() == pytest.approx(m["min_clearance"], rel=1e-6)  # float32
    closest = [e for e in d["events"] if e["kind"] == "closest"]
    assert len(closest) == 1 and closest[0]["t"] == m["min_clearance_time"] == 101.45
    assert [i + 1 for i in closest[0]["agents"]] == m["min_clearance_pair"]
    assert [e["t"] for e in d["events"] if e["kind"] == "change"] == [100.0]
    # the graph (0-based) and the formation slots of both phases
    assert d["geometry"]["edges"] == [[0, 1], [0, 2], [1, 3], [2, 3]]
    assert d["geometry"]["leader_links"] == [0, 1]
    assert d["phase_rows"] == [0, 2000]
    # the parameters panel: every key, arrays of tables walked into, long arrays summarised
    params = dict(map(tuple, d["params"]))
    assert params["formation.changes[0].time"] == "100.0"
    assert params["collision_avoidance.enabled"] == "true" and params["control.k2"] == "3.5"
    H = f32(d["phase_offsets"]).reshape(2, 4, 2)
    np.testing.assert_array_equal(H[1], run.arrays["offsets"][-1])


def test_write_viewer_from_the_package_root(paper1_dir: Path):
    import orcaform

    assert orcaform.write_viewer is write_viewer
    path = orcaform.write_viewer(paper1_dir, paper1_dir / "root.html")
    assert path.read_bytes() == (paper1_dir / "viewer.html").read_bytes()  # deterministic


def test_writing_the_viewer_is_fast(paper1_dir: Path):
    write_viewer(paper1_dir, paper1_dir / "warm.html")  # numba's cached kernel, loaded once
    t0 = time.perf_counter()
    write_viewer(paper1_dir)
    # measured ~0.1 s on a loaded 2-core machine (docs/viewer.md); the GIF takes 7 s
    assert time.perf_counter() - t0 < 2.0


def test_250_agents_fit_under_the_limit(circle_dir: Path):
    path = write_viewer(circle_dir)
    size = path.stat().st_size
    assert size <= MAX_BYTES
    d = payload_of(path.read_text(encoding="utf-8"))
    assert d["n"] == 250 and d["decimation"]["max_bytes"] == MAX_BYTES
    # whatever the decimation, the events are there and the closest approach is exact
    m = load_run(circle_dir).metrics
    closest = next(e for e in d["events"] if e["kind"] == "closest")
    assert closest["t"] == m["min_clearance_time"]
    assert d["n_deadlock_episodes"] == len(m["deadlock_episodes"]) > 0


@pytest.mark.parametrize("limit", [5_000_000, 2_000_000])
def test_large_runs_are_decimated_with_a_note(circle_dir: Path, limit: int):
    path = write_viewer(circle_dir, circle_dir / f"small-{limit}.html", max_bytes=limit)
    assert path.stat().st_size <= limit
    d = payload_of(path.read_text(encoding="utf-8"))
    dec = d["decimation"]
    assert dec["stride"] > 1 and dec["kept"] < dec["recorded"] == 3601 and d["T"] == dec["kept"]
    run = load_run(circle_dir)
    time_ = np.frombuffer(base64.b64decode(d["time"]), dtype="<f8")
    # every kept row is a recorded row; the event rows are among them, exactly
    assert np.isin(time_, run.arrays["time"]).all()
    for e in d["events"]:
        assert time_[e["row"]] == e["t"]
    closest = next(e for e in d["events"] if e["kind"] == "closest")
    assert closest["t"] == run.metrics["min_clearance_time"]
    # the chart keeps the minimum over the rows left out (no spike lost)
    assert f32(d["clearance"]).min() == pytest.approx(run.metrics["min_clearance"], rel=1e-6)
    # the page states it (the note's text is built by the page from these numbers)
    assert "decimation-note" in path.read_text(encoding="utf-8")


def test_a_run_too_large_even_decimated_is_refused(circle_dir: Path):
    run = load_run(circle_dir)
    with pytest.raises(InputError, match="too large for the viewer"):
        viewer_html(run.arrays, run.metrics, run.scenario, max_bytes=200_000)


def test_three_d_layout(tmp_path: Path):
    run = load_run(synthetic_run_3d(tmp_path))
    d = viewer_payload(run.arrays, run.metrics, run.scenario)
    assert d["dim"] == 3 and d["n"] == 3
    assert d["geometry"]["solids"] == [
        {"kind": "sphere", "center": [1.0, -3.0, -1.5], "radius": 0.5},
        {"kind": "box", "min": [4.0, 2.0, -2.0], "max": [5.0, 3.0, -1.0]},
    ]
    np.testing.assert_array_equal(f32(d["positions"]).reshape(61, 3, 3),
                                  run.arrays["positions"].astype("<f4"))  # fmt: skip
    # clearance in 3-D: distance of the centres (all three coordinates) minus the radii
    p = run.arrays["positions"]
    ref = min(np.linalg.norm(p[:, i] - p[:, j], axis=-1).min() for i, j in ((0, 1), (0, 2),
                                                                            (1, 2))) - 0.5
    assert f32(d["clearance"]).min() == pytest.approx(ref, rel=1e-6)
    closest = next(e for e in d["events"] if e["kind"] == "closest")
    k = closest["row"]
    pairs = [(np.linalg.norm(p[k, i] - p[k, j]), [i, j]) for i, j in ((0, 1), (0, 2), (1, 2))]
    assert closest["agents"] == min(pairs)[1]
    # metrics a JSON file cannot hold (inf, NaN) become null rather than an error
    html = viewer_html(run.arrays, dict(run.metrics, peak_speed=float("inf")), run.scenario)
    assert payload_of(html)["metrics"]["peak_speed"] is None


def test_bad_positions_shape_is_one_clear_error(tmp_path: Path):
    run = load_run(synthetic_run_3d(tmp_path))
    arrays = dict(run.arrays, positions=run.arrays["positions"][..., :1])
    with pytest.raises(InputError, match=r"positions: expected shape \(T, n, 2\) or"):
        viewer_payload(arrays, run.metrics, run.scenario)


# --------------------------------------------------------------------------- the commands


def test_view_writes_and_prints_the_path(paper1_dir: Path, capsys, monkeypatch):
    opened = []
    monkeypatch.setattr("webbrowser.open", lambda url: opened.append(url) or True)
    (paper1_dir / "viewer.html").unlink()
    assert main(["view", str(paper1_dir), "--no-open"]) == 0
    out = capsys.readouterr().out.strip()
    assert out == str(paper1_dir / "viewer.html") and Path(out).is_file() and opened == []
    assert main(["view", str(paper1_dir)]) == 0
    assert opened == [(paper1_dir / "viewer.html").resolve().as_uri()]


def test_view_without_a_browser_does_not_crash(paper1_dir: Path, capsys, monkeypatch):
    import webbrowser

    def fail(url):
        raise webbrowser.Error("could not locate runnable browser")

    monkeypatch.setattr("webbrowser.open", fail)
    assert main(["view", str(paper1_dir)]) == 0
    out, err = capsys.readouterr()
    assert out.strip().endswith("viewer.html") and "no browser" in err
    monkeypatch.setattr("webbrowser.open", lambda url: False)  # headless: nothing opened
    assert main(["view", str(paper1_dir)]) == 0


@pytest.mark.parametrize("missing", [None, "trajectory.npz", "metrics.json"])
def test_view_of_a_folder_that_is_not_a_run(tmp_path: Path, capsys, missing):
    folder = tmp_path / "run"
    if missing is not None:
        synthetic_run_3d(folder.mkdir() or folder)
        (folder / missing).unlink()
    code = main(["view", str(folder), "--no-open"])
    _, err = capsys.readouterr()
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert (missing or "not a folder") in err
