"""An interactive viewer of a run: one self-contained, offline HTML file.

:func:`write_viewer` reads a run folder written by ``orcaform run`` (``trajectory.npz``,
``metrics.json``, ``scenario.json``) and writes ``viewer.html`` beside them: the data (JSON,
large arrays as base64 float32/float64) and the page's code (vanilla JavaScript on
``<canvas>``, no library, no CDN) are inlined, so the file opens from disk without a server or
network.  ``orcaform view DIR`` and ``orcaform run ... --html`` call it.

The data layout (:func:`viewer_payload`) is separate from the drawing (``viewer.js``): the
page reads positions of shape ``(T, n, d)`` with ``d = 2`` (one top view) or ``d = 3`` (a
top view x-y and a side view x-z).

Size: the file is kept under ``max_bytes`` (:data:`MAX_BYTES`, 20 MB, by default).  A run
whose arrays would not fit is decimated in time -- every k-th recorded row is kept, plus the
rows of the events (closest approach, the start of every collision and deadlock episode,
formation changes) -- and the page says so.  The chart is computed on all recorded rows and
reduced per kept row (the minimum clearance and the largest error of the rows each kept row
stands for), so no spike is lost.  Nothing is ever truncated silently.
"""

from __future__ import annotations

import base64
import json
import math
import os
import webbrowser
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..io import atomic_write_text

__all__ = [
    "MAX_BYTES",
    "RunFiles",
    "load_run",
    "open_in_browser",
    "viewer_html",
    "viewer_payload",
    "write_viewer",
]

MAX_BYTES = 20_000_000
"""Default size limit of ``viewer.html`` (bytes); larger runs are decimated in time."""

_MIN_ROWS = 50  # never decimate below this many rows: refuse instead
_MAX_MARKS = 500  # collision / deadlock markers listed on the page (the count is always shown)

_REQUIRED = ("time", "positions", "velocities", "leader_position", "offsets", "radius")


@dataclass(frozen=True)
class RunFiles:
    """The contents of a run folder.

    Attributes
    ----------
    arrays : dict of ndarray
        ``trajectory.npz`` (``positions`` of shape ``(T, n, d)``, ``d`` = 2 or 3).
    metrics : dict
        ``metrics.json``.
    scenario : dict
        ``scenario.json`` (the scenario as loaded, TOML-shaped).
    """

    arrays: dict[str, np.ndarray]
    metrics: dict[str, Any]
    scenario: dict[str, Any]


def load_run(run_dir: str | os.PathLike[str]) -> RunFiles:
    """Read a run folder written by ``orcaform run``.

    Raises
    ------
    InputError
        The folder or one of its files is missing or unreadable (one line naming it).
    """
    d = Path(run_dir)
    if not d.is_dir():
        raise InputError(f"run folder {str(d)!r}: not a folder (expected the --out folder of "
                         "`orcaform run`)")  # fmt: skip
    files = {}
    for name in ("trajectory.npz", "metrics.json", "scenario.json"):
        if not (d / name).is_file():
            raise InputError(f"run folder {str(d)!r}: has no {name} (expected the --out folder "
                             "of `orcaform run`)")  # fmt: skip
        files[name] = d / name
    try:
        with np.load(files["trajectory.npz"]) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"{files['trajectory.npz']}: cannot read ({exc})") from None
    missing = [k for k in _REQUIRED if k not in arrays]
    if missing:
        raise InputError(f"{files['trajectory.npz']}: missing arrays {', '.join(missing)}")
    js = []
    for name in ("metrics.json", "scenario.json"):
        try:
            js.append(json.loads(files[name].read_text(encoding="utf-8")))
        except (OSError, ValueError) as exc:
            raise InputError(f"{files[name]}: not readable JSON ({exc})") from None
    return RunFiles(arrays, js[0], js[1])


# --------------------------------------------------------------------------- data layout


def _b64(x: np.ndarray, dtype: str = "<f4") -> str:
    """Little-endian float32 (or ``dtype``) bytes of ``x``, base64 encoded."""
    return base64.b64encode(np.ascontiguousarray(x, dtype=dtype).tobytes()).decode("ascii")


def _b64_len(count: int, itemsize: int = 4) -> int:
    return 4 * math.ceil(count * itemsize / 3)


def _row_clearance(pos: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum pairwise clearance and number of overlapping pairs of each row (any d)."""
    T, n, d = pos.shape
    if n < 2:
        return np.full(T, np.inf), np.zeros(T, dtype=np.int64)
    if d == 2:
        from ..metrics import pair_clearance

        mins, _, counts = pair_clearance(pos, radius)
        return mins, counts
    iu, ju = np.triu_indices(n, 1)
    rsum = radius[iu] + radius[ju]
    mins = np.empty(T)
    counts = np.empty(T, dtype=np.int64)
    chunk = max(1, 2_000_000 // max(iu.size, 1))
    for a in range(0, T, chunk):
        p = pos[a : a + chunk]
        c = np.linalg.norm(p[:, iu] - p[:, ju], axis=-1) - rsum
        mins[a : a + chunk] = c.min(axis=1)
        counts[a : a + chunk] = (c < 0).sum(axis=1)
    return mins, counts


def _offset_phases(offsets: np.ndarray) -> tuple[list[int], np.ndarray]:
    """Rows where the offsets change (first row 0) and the offsets of each phase."""
    T = offsets.shape[0]
    if T == 0:
        return [0], offsets[:1]
    changed = np.flatnonzero(np.any(offsets[1:] != offsets[:-1], axis=(1, 2))) + 1
    starts = [0] + changed.tolist()
    return starts, offsets[starts]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    if not mask.any():
        return []
    m = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(m == 1).tolist(), (np.flatnonzero(m == -1) - 1).tolist()))


def _row_at(time: np.ndarray, t: float) -> int:
    """Index of the recorded row nearest to time ``t``."""
    k = int(np.searchsorted(time, t))
    if k >= time.size:
        return time.size - 1
    if k > 0 and abs(time[k - 1] - t) <= abs(time[k] - t):
        return k - 1
    return k


def _scenario_geometry(sc: Mapping[str, Any], n: int) -> dict[str, Any]:
    """Graph edges (0-based), the followers that hear the leader and the obstacles: 2-D
    polygons (``vertices``), 3-D spheres (``center``, ``radius``) and boxes (``min``, ``max``)."""
    g = sc.get("graph") or {}
    edges = [
        [int(i) - 1, int(j) - 1]
        for i, j in (g.get("edges") or [])
        if 1 <= int(i) <= n and 1 <= int(j) <= n
    ]
    leader_links = [int(i) - 1 for i in (g.get("leader") or []) if 1 <= int(i) <= n]
    obstacles, solids = [], []
    for ob in sc.get("obstacles") or []:
        if not isinstance(ob, Mapping):
            continue
        if "vertices" in ob:  # 2-D polygon (2 vertices: a segment)
            obstacles.append([[float(c) for c in v] for v in ob["vertices"]])
        elif "center" in ob and "radius" in ob:  # 3-D sphere
            solids.append({"kind": "sphere", "center": [float(c) for c in ob["center"]],
                           "radius": float(ob["radius"])})  # fmt: skip
        elif "min" in ob and "max" in ob:  # 3-D axis-aligned box
            solids.append({"kind": "box", "min": [float(c) for c in ob["min"]],
                           "max": [float(c) for c in ob["max"]]})  # fmt: skip
    return {
        "edges": edges,
        "directed": bool(g.get("directed", False)),
        "leader_links": leader_links,
        "obstacles": obstacles,
        "solids": solids,
    }


def _params(sc: Mapping[str, Any]) -> list[list[str]]:
    """Scenario keys as (dotted key, value text) rows; long arrays are summarised."""
    rows: list[list[str]] = []

    def walk(prefix: str, v: Any) -> None:
        if isinstance(v, Mapping):
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), x)
        elif isinstance(v, list) and v and all(isinstance(x, Mapping) for x in v):
            for i, x in enumerate(v):  # arrays of tables: formation.changes, obstacles
                walk(f"{prefix}[{i}]", x)
        elif isinstance(v, list):
            text = json.dumps(v, default=str)
            rows.append([prefix, text if len(text) <= 60 else f"[{len(v)} entries]"])
        elif isinstance(v, bool):
            rows.append([prefix, "true" if v else "false"])  # as in the TOML file
        else:
            rows.append([prefix, str(v)])

    for key, value in sc.items():
        if key in ("name", "description"):
            continue
        walk(key, value)
    return rows


def _choose_rows(T: int, stride: int, must: list[int]) -> np.ndarray:
    rows = np.union1d(np.arange(0, T, stride), np.asarray(must, dtype=np.int64))
    return np.union1d(rows, [T - 1]).astype(np.int64)


def viewer_payload(
    arrays: Mapping[str, np.ndarray],
    metrics: Mapping[str, Any],
    scenario: Mapping[str, Any],
    *,
    max_bytes: int = MAX_BYTES,
) -> dict[str, Any]:
    """The data the page draws, as a JSON-able dict (arrays base64, little-endian).

    Parameters
    ----------
    arrays : mapping of ndarray
        ``trajectory.npz``: ``time (T,)``, ``positions, velocities, offsets (T, n, d)``,
        ``leader_position (T, d)``, ``radius (n,)``, optional ``change_times``, ``dt``.
    metrics, scenario : mapping
        ``metrics.json`` and ``scenario.json``.
    max_bytes : int
        Size limit of the whole HTML file; decide the time decimation from it.

    Returns
    -------
    dict
        ``T`` kept rows: ``time`` (float64), ``positions`` (float32, ``T*n*d``, row-major),
        ``speed`` and ``error`` (float32, ``T*n``), ``leader`` (float32, ``T*d``), the chart
        (``clearance``, ``error_max``, ``error_rms``: float32, ``T``), offset phases, events,
        geometry and the texts of the side panel; ``decimation`` says what was left out.
    """
    time = np.asarray(arrays["time"], dtype=np.float64)
    pos = np.asarray(arrays["positions"], dtype=np.float64)
    if pos.ndim != 3 or pos.shape[2] not in (2, 3) or pos.shape[0] != time.size:
        raise InputError(f"positions: expected shape (T, n, 2) or (T, n, 3) with T = "
                         f"{time.size}, got {pos.shape}")  # fmt: skip
    T, n, d = pos.shape
    vel = np.asarray(arrays["velocities"], dtype=np.float64)
    leader = np.asarray(arrays["leader_position"], dtype=np.float64).reshape(T, d)
    offsets = np.asarray(arrays["offsets"], dtype=np.float64).reshape(T, n, d)
    radius = np.broadcast_to(np.asarray(arrays["radius"], dtype=np.float64), (n,))
    change_times = np.asarray(arrays.get("change_times", np.zeros(0)), dtype=np.float64)
    formation = metrics.get("kind", "formation") == "formation"

    speed = np.linalg.norm(vel, axis=-1)  # (T, n)
    err = np.linalg.norm(pos - leader[:, None, :] - offsets, axis=-1)  # (T, n)
    clear, overlaps = _row_clearance(pos, radius)

    # ---- events: always kept as rows of their own, whatever the decimation
    events: list[dict[str, Any]] = []
    if n >= 2 and np.isfinite(clear).any():
        k = int(np.argmin(clear))
        # the pair at that row (the first in i < j order, as metrics.pair_clearance picks it)
        gap = np.linalg.norm(pos[k][:, None] - pos[k][None], axis=-1) - radius[:, None] - radius
        gap[np.tril_indices(n)] = np.inf
        i, j = np.unravel_index(int(np.argmin(gap)), gap.shape)
        events.append({"kind": "closest", "row": k, "t": float(time[k]),
                       "agents": [int(i), int(j)], "value": float(clear[k])})  # fmt: skip
    coll_runs = _runs(overlaps > 0)
    for a, b in coll_runs[:_MAX_MARKS]:
        worst = float(clear[a : b + 1].min())
        events.append({"kind": "collision", "row": a, "end_row": b, "t": float(time[a]),
                       "t_end": float(time[b]), "value": worst})  # fmt: skip
    episodes = list(metrics.get("deadlock_episodes") or [])
    for e in episodes[:_MAX_MARKS]:
        a, b = _row_at(time, e["start"]), _row_at(time, e["end"])
        events.append({"kind": "deadlock", "row": a, "end_row": b, "t": float(time[a]),
                       "t_end": float(time[b]), "agents": [int(e["agent"]) - 1]})  # fmt: skip
    for tc in change_times:
        k = min(int(np.searchsorted(time, tc - 1e-9)), T - 1)
        events.append({"kind": "change", "row": k, "t": float(time[k])})
    phase_starts, phase_offsets = _offset_phases(offsets)

    # ---- decimation: every stride-th row plus the event rows, until the file fits
    template = _template()
    meta = {
        "name": scenario.get("name", metrics.get("scenario", "run")),
        "description": scenario.get("description", ""),
        "dim": d, "n": n, "formation": formation,
        "collision_avoidance": bool(metrics.get("collision_avoidance", True)),
        "dt": float(np.asarray(arrays.get("dt", scenario.get("dt", 0.0)))),
        "radius": radius.tolist(),
        "metrics": _clean_nan({k: v for k, v in metrics.items() if k != "path_length"}),
        "params": _params(scenario),
        "geometry": _scenario_geometry(scenario, n),
        "n_collision_runs": len(coll_runs), "n_deadlock_episodes": len(episodes),
        "phase_offsets": _b64(phase_offsets),
    }  # fmt: skip
    fixed = len(template) + len(json.dumps(meta)) + 200 * len(events) + 4096
    per_row = _b64_len(n * d + 2 * n + d + 3) + _b64_len(1, 8) + 8
    budget = max_bytes - fixed
    must = [e["row"] for e in events] + [e.get("end_row", e["row"]) for e in events]
    must += [min(s, T - 1) for s in phase_starts]
    stride = max(1, math.ceil(T * per_row / budget)) if budget > 0 else T
    rows = _choose_rows(T, stride, must)
    while rows.size * per_row > budget and stride < T:
        stride = math.ceil(stride * 1.25) + 1
        rows = _choose_rows(T, stride, must)
    if rows.size * per_row > budget or rows.size < min(T, _MIN_ROWS) and stride > 1:
        raise InputError(
            f"run too large for the viewer: {n} agents x {T} rows do not fit in max_bytes = "
            f"{max_bytes} even when decimated to {_MIN_ROWS} rows; raise the limit"
        )
    # a kept row stands for the rows up to the next kept one: reduce the chart over them
    clear_k = np.minimum.reduceat(np.where(np.isfinite(clear), clear, np.nan), rows)
    emax = err.max(axis=1)
    emax_k = np.maximum.reduceat(emax, rows)
    erms_k = np.sqrt(np.mean(err[rows] ** 2, axis=1))
    row_of = {int(r): i for i, r in enumerate(rows)}
    for e in events:
        e["row"] = row_of[e["row"]]
        if "end_row" in e:
            e["end_row"] = row_of[e["end_row"]]
    phase_rows = [int(np.searchsorted(rows, min(s, T - 1))) for s in phase_starts]

    payload = dict(meta)
    payload.update(
        {
            "T": int(rows.size),
            "T_recorded": T,
            "decimation": {
                "stride": int(stride),
                "kept": int(rows.size),
                "recorded": T,
                "max_bytes": int(max_bytes),
            },
            "time": _b64(time[rows], "<f8"),
            "positions": _b64(pos[rows]),
            "speed": _b64(speed[rows]),
            "error": _b64(err[rows]),
            "leader": _b64(leader[rows]),
            "clearance": _b64(clear_k),
            "error_max": _b64(emax_k),
            "error_rms": _b64(erms_k),
            "phase_rows": phase_rows,
            "events": events,
        }
    )
    return payload


# --------------------------------------------------------------------------- the page


def _read_asset(name: str) -> str:
    return resources.files(__package__).joinpath(name).read_text(encoding="utf-8")


_TEMPLATE_CACHE: list[str] = []


def _template() -> str:
    """The page with its CSS and JavaScript inlined (the data slot still empty)."""
    if not _TEMPLATE_CACHE:
        html = _read_asset("viewer.html")
        html = html.replace("/*__CSS__*/", _read_asset("viewer.css"))
        html = html.replace("/*__JS__*/", _read_asset("viewer.js"))
        _TEMPLATE_CACHE.append(html)
    return _TEMPLATE_CACHE[0]


def viewer_html(
    arrays: Mapping[str, np.ndarray],
    metrics: Mapping[str, Any],
    scenario: Mapping[str, Any],
    *,
    max_bytes: int = MAX_BYTES,
) -> str:
    """The complete, self-contained page of a run (see :func:`viewer_payload`)."""
    payload = viewer_payload(arrays, metrics, scenario, max_bytes=max_bytes)
    # inside <script type="application/json">: only "</" could end the element early
    data = json.dumps(payload, separators=(",", ":"), allow_nan=False, default=_json_default)
    data = data.replace("</", "<\\/")
    title = str(payload["name"]).replace("&", "&amp;").replace("<", "&lt;")
    return _template().replace("__TITLE__", title, 1).replace("/*__DATA__*/", data, 1)


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON-able: {type(x).__name__}")


def write_viewer(
    run_dir: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    *,
    max_bytes: int = MAX_BYTES,
) -> Path:
    """Write the viewer of a run folder (atomically); return its path.

    Parameters
    ----------
    run_dir : path-like
        Folder written by ``orcaform run`` (trajectory.npz, metrics.json, scenario.json).
    out : path-like, optional
        Destination (default ``run_dir/viewer.html``).
    max_bytes : int
        Size limit of the file (default :data:`MAX_BYTES`); longer runs are decimated in time.
    """
    run = load_run(run_dir)
    html = viewer_html(run.arrays, run.metrics, run.scenario, max_bytes=max_bytes)
    return atomic_write_text(Path(out) if out is not None else Path(run_dir) / "viewer.html",
                             html)  # fmt: skip


def _clean_nan(x: Any) -> Any:
    """``x`` with non-finite floats as None (JSON has no inf or NaN)."""
    if isinstance(x, dict):
        return {k: _clean_nan(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_clean_nan(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def open_in_browser(path: str | os.PathLike[str]) -> bool:
    """Open ``path`` in the default browser; False (never an exception) when there is none."""
    try:
        return bool(webbrowser.open(Path(path).resolve().as_uri()))
    except Exception:  # noqa: BLE001 -- a headless machine must not crash the command
        return False
