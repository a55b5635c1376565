"""The viewer in a real headless Chromium (Debian's ``chromium``), driven by Playwright.

Playwright is in the test extra; its own browser downloads are never used: the tests launch
the system Chromium through ``executable_path`` (``$ORCAFORM_CHROMIUM``, else ``chromium`` on
the PATH; ``.ci/run`` installs it).  In CI (``CI`` set, as ``.ci/run`` runs) a missing
Chromium or Playwright FAILS these tests: the viewer is only tested when a browser really drew
it.  On a user's machine without Debian's chromium (the README's Quick start installs only
Python packages) they are skipped with that reason instead, so that the Quick start's test
command stays green on a fresh machine.

For paper-1 and paper-2 (full runs, through ``orcaform run --html``): no console or page
errors, no request leaves ``file://``, the slider and its label, play/pause, and at the closest
approach a screenshot whose pixels show the two agents at the distance the trajectory says.
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from orcaform.cli import main

LAUNCH_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
VIEWPORT = {"width": 1400, "height": 900}
OBSTACLE_RGB = [0xB0, 0xBE, 0xC5]  # viewer.js fills obstacles with #b0bec5
OVERLAP_RGB = [0xD5, 0x00, 0x00]  # and rims overlapping agents with #d50000


def _missing(reason: str) -> None:
    """Fail in CI (which installs the browser), skip elsewhere with the reason."""
    if os.environ.get("CI"):
        pytest.fail(reason)
    pytest.skip(reason + " (these browser tests fail instead of skipping when CI is set)")


def chromium_path() -> str:
    """The system Chromium; a failure in CI, a skip elsewhere when there is none."""
    path = os.environ.get("ORCAFORM_CHROMIUM") or shutil.which("chromium")
    if not path or not Path(path).exists():
        _missing("no Chromium: install Debian's chromium (apt-get install -y chromium, as "
                 ".ci/run does) or set ORCAFORM_CHROMIUM to its path")  # fmt: skip
    return path


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:  # pragma: no cover - CI installs the test extra
        _missing("playwright is missing: pip install -e '.[test]'")
    exe = chromium_path()
    pw = sync_playwright().start()
    # launch() gives every browser a fresh temporary profile of its own (--user-data-dir)
    b = pw.chromium.launch(executable_path=exe, args=LAUNCH_ARGS, headless=True)
    try:
        yield b
    finally:
        b.close()
        pw.stop()


class Page:
    """One viewer page plus everything it said and asked for."""

    def __init__(self, browser, html: Path):
        self.context = browser.new_context(viewport=VIEWPORT, device_scale_factor=1)
        self.errors: list[str] = []
        self.requests: list[str] = []
        self.blocked: list[str] = []

        def route(r):
            url = r.request.url
            if url.startswith("file://"):
                r.continue_()
            else:
                self.blocked.append(url)
                r.abort()

        self.context.route("**/*", route)
        self.page = self.context.new_page()
        self.page.on("console", lambda m: m.type == "error" and self.errors.append(m.text))
        self.page.on("pageerror", lambda e: self.errors.append(f"page error: {e}"))
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.goto(html.as_uri())
        self.wait_until("() => document.body.dataset.ready === '1'", timeout=30.0)

    def wait_until(self, fn: str, arg=None, timeout: float = 10.0) -> None:
        """Poll ``fn(arg)`` until true (page.wait_for_function evaluates strings with eval,
        which the page's Content-Security-Policy forbids)."""
        end = time.monotonic() + timeout
        while not self.page.evaluate(fn, arg):
            if time.monotonic() > end:
                raise AssertionError(f"timed out waiting for {fn}")
            self.page.wait_for_timeout(25)

    def js(self, expr: str, arg=None):
        return self.page.evaluate(expr, arg)

    def set_slider(self, value: str) -> None:
        self.js("v => { const s = document.getElementById('time'); s.value = v; "
                "s.dispatchEvent(new Event('input', {bubbles: true})); }", value)  # fmt: skip

    def label(self) -> str:
        return self.page.inner_text("#time-label")

    def canvas_data(self) -> str:
        return self.js("() => document.querySelector('#views canvas').toDataURL()")

    def screenshot(self) -> np.ndarray:
        from PIL import Image

        png = self.page.screenshot()
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)

    def close(self) -> None:
        self.context.close()


def _run_dir(tmp_path_factory, name: str, *extra: str) -> Path:
    out = tmp_path_factory.mktemp(name)
    assert main(["run", name, "--out", str(out), "--html", "--no-figures", "--no-progress",
                 *extra]) == 0
    return out


@pytest.fixture(scope="module", params=["paper-1", "paper-2"])
def paper(request, tmp_path_factory, browser):
    """(run folder, metrics, trajectory, open page) of a full paper run."""
    # The drawing checks were written against the plain ORCA runs (their closest approaches:
    # two discs touching, nothing else within a few pixels); the safety layer changes
    # paper-2's closest approach (a third agent 8.6 cm away), so these runs keep it off.
    out = _run_dir(tmp_path_factory, request.param, "--no-safety")
    metrics = json.loads((out / "metrics.json").read_text())
    with np.load(out / "trajectory.npz") as z:
        traj = {k: z[k] for k in ("time", "positions", "velocities", "leader_position",
                                  "offsets", "radius")}  # fmt: skip
    page = Page(browser, out / "viewer.html")
    yield out, metrics, traj, page
    page.close()


def test_loads_offline_without_errors(paper):
    out, metrics, _, page = paper
    assert page.errors == []
    assert page.blocked == []
    assert page.requests and all(u.startswith("file://") for u in page.requests), page.requests
    # the panel shows the scenario and its headline numbers
    assert page.page.inner_text("#title") == metrics["scenario"]
    text = page.page.inner_text("#metrics-table")
    assert f"{metrics['min_clearance']:.4g}" in text and "collisions" in text
    assert page.page.locator("#views canvas").count() == 1 and page.js(
        "() => document.querySelectorAll('canvas').length") == 2  # fmt: skip


def test_slider_sets_time_and_redraws(paper):
    _, _, _, page = paper
    page.set_slider("0")
    before = page.canvas_data()
    page.set_slider("101.45")
    assert page.label() == "t = 101.45 s"
    assert page.js("() => window.orcaformViewer.time()") == pytest.approx(101.45, abs=1e-9)
    assert page.canvas_data() != before
    assert page.errors == []


def test_play_advances_and_pause_stops(paper):
    _, _, _, page = paper
    page.set_slider("20")
    t0 = page.js("() => window.orcaformViewer.time()")
    page.page.click("#play")
    page.wait_until("t0 => window.orcaformViewer.time() > t0 + 0.5", t0)
    assert page.js("() => window.orcaformViewer.playing()") is True
    page.page.click("#play")
    assert page.js("() => window.orcaformViewer.playing()") is False
    t1 = page.js("() => window.orcaformViewer.time()")
    page.page.wait_for_timeout(300)
    assert page.js("() => window.orcaformViewer.time()") == t1  # paused: time stays
    assert float(page.label().split()[2]) == pytest.approx(t1, abs=1e-6)
    # the speed menu sets simulated seconds per second
    page.page.select_option("#speed", "10")
    page.set_slider("20")
    page.page.click("#play")
    a = page.js("() => [performance.now(), window.orcaformViewer.time()]")
    page.page.wait_for_timeout(1500)
    b = page.js("() => [performance.now(), window.orcaformViewer.time()]")
    page.page.click("#play")
    rate = (b[1] - a[1]) / ((b[0] - a[0]) / 1000)
    # 30 %: the time shown moves in whole rows and frames, each up to ~0.1 s on a busy machine
    assert rate == pytest.approx(10, rel=0.3)
    assert page.errors == []


def _extent(img: np.ndarray, c: np.ndarray, u: np.ndarray, color: np.ndarray) -> float:
    """Distance (px) from c along u to the first pixel that is not ``color``."""
    s = 0.0
    while s < 2000:
        x, y = np.rint(c + s * u).astype(int)
        if np.abs(img[y, x] - color).sum() > 60:
            return s
        s += 0.25
    raise AssertionError("no edge found")


def test_closest_approach_is_drawn_at_the_right_distance(paper):
    _, metrics, traj, page = paper
    a, b = metrics["min_clearance_pair"]  # 1-based
    t = metrics["min_clearance_time"]
    # the closest-approach event jumps there
    page.page.click("#events button.closest")
    assert page.label() == f"t = {page.js('t => window.orcaformViewer.run.formatTime(t)', t)} s"
    assert page.js("() => window.orcaformViewer.time()") == pytest.approx(t, abs=1e-9)
    # only the discs: no trails, slots, edges, ids, grid or leader drawn over or beside them
    for name in ("edges", "slots", "trails", "ids", "grid", "leader"):
        page.page.uncheck(f"#show-{name}")
    page.js(f"() => window.orcaformViewer.focus([{a}, {b}], 0.35)")
    A = page.js(f"() => window.orcaformViewer.agentOnScreen({a})")
    B = page.js(f"() => window.orcaformViewer.agentOnScreen({b})")
    img = page.screenshot()
    k = int(np.argmin(np.abs(traj["time"] - t)))
    p = traj["positions"][k]
    true_d = float(np.hypot(*(p[a - 1] - p[b - 1])))
    scale = A["scale"]
    assert scale > 50  # zoomed in: one pixel is under 2 cm
    ca, cb = np.array([A["x"], A["y"]]), np.array([B["x"], B["y"]])
    # the hook's centres and scale reproduce the trajectory: float32 positions at |x| < 50 m
    # are exact to ~4e-6 m
    assert np.hypot(*(ca - cb)) / scale == pytest.approx(true_d, abs=1e-4)
    u = (ca - cb) / np.hypot(*(ca - cb))
    perp = np.array([-u[1], u[0]])
    for c, info, away in ((ca, A, u), (cb, B, -u)):
        color = np.array(info["color"])
        # the screenshot has the agent's colour at its claimed centre ...
        assert np.abs(img[int(round(c[1])), int(round(c[0]))] - color).max() <= 3
        # ... and a disc of radius r * scale around it, in every direction, including the
        # one toward the other agent (their edges touch there): so the pixels put the two
        # centres where the hook says.  2 px: the 1 px outline and anti-aliasing.
        for direction in (away, -away, perp, -perp):
            assert _extent(img, c, direction, color) == pytest.approx(info["r"], abs=2.0)
    # the drawn radii are the agents' radii at the view's scale
    assert A["r"] / scale == pytest.approx(traj["radius"][a - 1], rel=1e-9)
    assert B["r"] / scale == pytest.approx(traj["radius"][b - 1], rel=1e-9)
    # the two discs touch: between them, at most the two outlines (clearance < 1 px)
    gap_px = np.hypot(*(ca - cb)) - A["r"] - B["r"]
    assert gap_px / scale == pytest.approx(metrics["min_clearance"], abs=4.0 / scale)
    assert page.errors == []


def test_chart_click_jumps_and_hover_names_the_agent(paper):
    _, _, traj, page = paper
    page.js("() => window.orcaformViewer.fit()")
    box = page.page.locator("#chart").bounding_box()
    left, right = 58, box["width"] - 12  # the chart's plot area (Chart.resize)
    t_end = page.js("() => window.orcaformViewer.run.t(window.orcaformViewer.run.T - 1)")
    x = left + 0.25 * (right - left)
    page.page.mouse.click(box["x"] + x, box["y"] + box["height"] / 2)
    assert page.js("() => window.orcaformViewer.time()") == pytest.approx(0.25 * t_end, abs=1.0)
    # hover agent 1
    page.js("() => window.orcaformViewer.focus([1], 0.2)")
    A = page.js("() => window.orcaformViewer.agentOnScreen(1)")
    page.page.mouse.move(A["x"], A["y"])
    tip = page.page.locator("#tooltip")
    tip.wait_for(state="visible")
    text = tip.inner_text()
    assert text.startswith("agent 1") and "speed" in text and "error" in text
    # the numbers are the trajectory's at the current row (3 decimals shown)
    k = int(np.argmin(np.abs(traj["time"] - page.js("() => window.orcaformViewer.time()"))))
    speed = float(np.hypot(*traj["velocities"][k, 0]))
    err = traj["positions"][k, 0] - traj["leader_position"][k] - traj["offsets"][k, 0]
    shown = [float(w) for w in text.split() if w.replace(".", "").isdigit()]
    assert shown == [1.0, pytest.approx(speed, abs=6e-4), pytest.approx(np.hypot(*err), abs=6e-4)]
    assert page.errors == []


def test_wheel_zooms_about_the_cursor_and_drag_pans(paper):
    _, _, _, page = paper
    page.set_slider("50")
    page.js("() => window.orcaformViewer.focus([1, 2, 3, 4], 0.5)")
    A = page.js("() => window.orcaformViewer.agentOnScreen(1)")
    cursor = np.array([round(A["x"]) + 30, round(A["y"]) - 20])  # mouse events: whole px
    page.page.mouse.move(float(cursor[0]), float(cursor[1]))
    page.page.mouse.wheel(0, -300)  # zoom in
    page.wait_until("s => window.orcaformViewer.agentOnScreen(1).scale > s * 1.2", A["scale"])
    B = page.js("() => window.orcaformViewer.agentOnScreen(1)")
    # zoom about the cursor: the point under it stays, agent 1 moves away from it by the zoom
    zoom = B["scale"] / A["scale"]
    expected = cursor + zoom * (np.array([A["x"], A["y"]]) - cursor)
    np.testing.assert_allclose([B["x"], B["y"]], expected, atol=1e-6)
    page.page.mouse.down()
    page.page.mouse.move(float(cursor[0]) + 40, float(cursor[1]) - 25, steps=4)
    page.page.mouse.up()
    C = page.js("() => window.orcaformViewer.agentOnScreen(1)")
    assert (C["x"] - B["x"], C["y"] - B["y"]) == (pytest.approx(40, abs=0.5),
                                                  pytest.approx(-25, abs=0.5))  # fmt: skip
    assert C["scale"] == B["scale"] and page.errors == []


def test_toggles_change_the_drawing(paper):
    _, _, _, page = paper
    page.set_slider("101.45")
    page.js("() => window.orcaformViewer.fit()")
    page.page.check("#show-edges")
    with_edges = page.canvas_data()
    page.page.uncheck("#show-edges")
    assert page.canvas_data() != with_edges
    page.page.check("#show-edges")
    assert page.canvas_data() == with_edges


# --------------------------------------------------------------------------- other layouts


def test_directed_graph_edges_get_arrowheads(tmp_path, browser):
    pages = {}
    for directed in (False, True):
        out = tmp_path / f"d{directed}"
        assert main(["run", "paper-1", "--duration", "5", "--set",
                     f"graph.directed={str(directed).lower()}", "--out", str(out), "--html",
                     "--no-figures", "--no-progress"]) == 0  # fmt: skip
        page = Page(browser, out / "viewer.html")
        for name in ("slots", "trails", "ids", "grid", "leader"):
            page.page.uncheck(f"#show-{name}")
        page.set_slider("2")
        pages[directed] = page
    try:
        for directed, page in pages.items():
            # edge [1, 2]: "1 sends to 2" when directed; the arrowhead sits at 55 % of the way,
            # tip forward (11 px long, 10 px wide at the back): 2 px beside the 1 px line,
            # 3 px behind the 0.55 point, a pixel is inside the arrowhead (half-width 4.1 px
            # there, the pixel reaches 2.5 px at most) and on white paper otherwise
            P = page.js("() => window.orcaformViewer.agentOnScreen(1)")
            Q = page.js("() => window.orcaformViewer.agentOnScreen(2)")
            p, q = np.array([P["x"], P["y"]]), np.array([Q["x"], Q["y"]])
            u = (q - p) / np.hypot(*(q - p))
            img = page.screenshot()
            for side in (1, -1):
                c = p + 0.55 * (q - p) - 3 * u + side * 2.0 * np.array([-u[1], u[0]])
                x, y = np.rint(c).astype(int)
                px = img[y, x].sum()
                assert (px < 450) if directed else (px > 650), (directed, px)
            assert page.errors == []
    finally:
        for page in pages.values():
            page.close()


def test_decimated_250_agent_run_says_so(tmp_path_factory, browser):
    """The 250-agent circle run, squeezed to 5 MB: decimated, with the note on the page."""
    out = tmp_path_factory.mktemp("circle")
    # --no-safety: RVO2's run, whose overlaps give the collision events checked below (with
    # the safety layer the circle has none)
    assert main(["run", "circle", "--out", str(out), "--no-figures", "--no-progress",
                 "--no-safety"]) == 0
    from orcaform.viewer import write_viewer

    html = write_viewer(out, out / "small.html", max_bytes=5_000_000)
    assert html.stat().st_size <= 5_000_000
    page = Page(browser, html)
    try:
        note = page.page.locator("#decimation-note")
        assert note.is_visible() and "of 3601 recorded rows" in note.inner_text()
        m = json.loads((out / "metrics.json").read_text())
        page.page.click("#events button.closest")
        assert page.js("() => window.orcaformViewer.time()") == pytest.approx(
            m["min_clearance_time"], abs=1e-9)  # fmt: skip
        # at the closest approach (an overlap of 0.56 m) both discs get the red rim on top
        a, b = m["min_clearance_pair"]
        page.js(f"() => window.orcaformViewer.focus([{a}, {b}], 0.35)")
        img = page.screenshot()
        for i, j in ((a, b), (b, a)):
            P = page.js(f"() => window.orcaformViewer.agentOnScreen({i})")
            Q = page.js(f"() => window.orcaformViewer.agentOnScreen({j})")
            u = np.array([Q["x"] - P["x"], Q["y"] - P["y"]])
            perp = np.array([-u[1], u[0]]) / np.hypot(*u)
            x, y = np.rint(np.array([P["x"], P["y"]]) + P["r"] * perp).astype(int)
            assert np.abs(img[y, x] - OVERLAP_RGB).max() <= 40  # anti-aliased 2.5 px rim
        # collisions and deadlock episodes are listed; a click jumps to the exact start
        for kind, starts in (
            ("collision", None),
            ("deadlock", [e["start"] for e in m["deadlock_episodes"]]),
        ):
            buttons = page.page.locator(f"#events button.{kind}")
            assert buttons.count() > 0
            buttons.nth(0).click()
            t = page.js("() => window.orcaformViewer.time()")
            if starts is None:
                assert t == pytest.approx(m["first_collision_time"], abs=1e-9)
            else:
                assert t == pytest.approx(min(starts), abs=1e-9)
        assert page.errors == [] and page.blocked == []
    finally:
        page.close()


def test_three_d_run_gets_a_top_and_a_side_view(tmp_path, browser):
    """A (T, n, 3) run: two canvases, x-y and x-z, each drawing the agents where they are."""
    from test_viewer import synthetic_run_3d

    out = synthetic_run_3d(tmp_path)
    assert main(["view", str(out), "--no-open"]) == 0
    page = Page(browser, out / "viewer.html")
    try:
        assert page.js("() => document.querySelectorAll('#views canvas').length") == 2
        page.set_slider("1.5")
        assert page.label() == "t = 1.50 s"
        with np.load(out / "trajectory.npz") as z:
            k = int(np.argmin(np.abs(z["time"] - 1.5)))
            p = z["positions"][k]
        for view, (ax0, ax1) in enumerate(((0, 1), (0, 2))):
            A = page.js(f"() => window.orcaformViewer.agentOnScreen(1, {view})")
            B = page.js(f"() => window.orcaformViewer.agentOnScreen(2, {view})")
            drawn = math.hypot(A["x"] - B["x"], A["y"] - B["y"]) / A["scale"]
            true = math.hypot(p[0, ax0] - p[1, ax0], p[0, ax1] - p[1, ax1])
            assert drawn == pytest.approx(true, abs=1e-4)
        # the sphere and the box, projected into both views
        img = page.screenshot()
        for view in (0, 1):
            for point in ([1.0, -3.0, -1.5], [4.5, 2.5, -1.5]):
                q = page.js("([p, v]) => window.orcaformViewer.worldOnScreen(p, v)", [point, view])
                assert list(img[int(round(q["y"])), int(round(q["x"]))]) == OBSTACLE_RGB
        assert page.errors == [] and page.blocked == []
    finally:
        page.close()


CUBE = """
name = "cube-swap"
description = "eight agents form a cube from twice its size, each heading for the opposite vertex"
dt = 0.05
duration = 8.0
[agents]
positions = {positions}
radius = 0.5
max_speed = 5.0
neighbor_dist = 10.0
max_neighbors = 8
time_horizon = 3.0
time_horizon_obst = 3.0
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
offsets = {offsets}
[[obstacles]]
center = [0.0, 12.0, 0.0]
radius = 2.0
"""


def test_a_3d_scenario_run_end_to_end(tmp_path, browser):
    """A real 3-D run (`orcaform run FILE --html`): both views draw the closest approach at the
    distances of its x-y and x-z projections."""
    from orcaform.formation import cube

    h = cube(10.0)
    f = tmp_path / "cube.toml"
    f.write_text(CUBE.format(positions=(2 * h).tolist(), offsets=(-h).tolist()))
    out = tmp_path / "run"
    # avoidance off: the formation side of 3-D runs is independent of the 3-D ORCA engine
    assert main(["run", str(f), "--out", str(out), "--html", "--no-avoidance", "--no-figures",
                 "--no-progress"]) == 0  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    with np.load(out / "trajectory.npz") as z:
        assert z["positions"].shape[2] == 3
        k = int(np.argmin(np.abs(z["time"] - m["min_clearance_time"])))
        p = z["positions"][k]
    page = Page(browser, out / "viewer.html")
    try:
        assert page.js("() => document.querySelectorAll('#views canvas').length") == 2
        page.page.click("#events button.closest")
        a, b = m["min_clearance_pair"]
        for view, (ax0, ax1) in enumerate(((0, 1), (0, 2))):
            A = page.js(f"() => window.orcaformViewer.agentOnScreen({a}, {view})")
            B = page.js(f"() => window.orcaformViewer.agentOnScreen({b}, {view})")
            drawn = math.hypot(A["x"] - B["x"], A["y"] - B["y"]) / A["scale"]
            true = math.hypot(*(p[a - 1, [ax0, ax1]] - p[b - 1, [ax0, ax1]]))
            assert drawn == pytest.approx(true, abs=1e-4)  # float32 positions
        assert page.errors == [] and page.blocked == []
    finally:
        page.close()
