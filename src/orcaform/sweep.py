"""Monte Carlo sweeps over scenarios, run on Dask.

A sweep file (TOML) names a base scenario, a grid of dotted scenario keys to vary (full
product), per-seed random draws, randomized initial positions and a number of runs per grid
point.  :func:`load_sweep` validates it into a :class:`SweepSpec`, :func:`plan_sweep` expands it
into :class:`RunCase` objects (one per grid point and seed, each with a stable id), and
:func:`run_sweep` runs the cases on a ``dask.distributed`` cluster, persisting finished rows
incrementally so that an interrupted sweep resumes where it stopped.

Layout of an output folder ``DIR``::

    DIR/parts/part-*.parquet    finished rows, one small file per flush (written atomically)
    DIR/results.parquet         the consolidated table, one row per run, sorted (grid, seed)
    DIR/summary.csv             rates and quantiles per grid point
    DIR/*.png                   metric vs parameter plots
    DIR/sweep.json              the normalized sweep specification (provenance)

Every run is a pure function of its overrides (which include the run seed), so a run's
result does not depend on the worker it ran on, the number of workers or the order of
completion.  See ``docs/sweeps.md`` for the file format and the design decisions.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import itertools
import json
import logging
import math
import os
import signal
import sys
import threading
import time
import tomllib
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, ScenarioError
from .io import atomic_write_bytes, atomic_write_text

__all__ = [
    "Distribution",
    "PositionSampler",
    "RunCase",
    "SweepOutcome",
    "SweepSpec",
    "cli_sweep",
    "default_runner",
    "default_warm_up",
    "flatten_metrics",
    "list_sweeps",
    "load_sweep",
    "plan_sweep",
    "read_results",
    "run_sweep",
]

#: A runner maps ``(base, overrides)`` to the run's metrics (a JSON-able, possibly nested dict).
Runner = Callable[[str, dict[str, Any]], Mapping[str, Any]]
#: A warm-up is called once per worker process before any run (no arguments).
WarmUp = Callable[[], Any]

_TOP_KEYS = {"name", "description", "base", "runs", "paired", "grid", "random", "initial", "fixed"}
_INITIAL_KEYS = {"positions"}
_POSITION_KEYS = {"box", "disc", "ball", "jitter", "min_spacing", "count", "max_tries"}
_DIST_KINDS = ("uniform", "normal", "loguniform", "integers", "choice")
#: Columns every results table has besides the parameter and metric columns.
_TAIL_COLUMNS = ("wall_time", "error", "grid_index", "run_id")
_POSITIONS_COLUMN = "initial.positions"
_POSITIONS_KEY = "agents.positions"


# ----------------------------------------------------------------------------------------------
# Specification
# ----------------------------------------------------------------------------------------------


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


@dataclass(frozen=True)
class Distribution:
    """A distribution drawn once per run for a ``[random]`` key.

    Parameters
    ----------
    kind : {"uniform", "normal", "loguniform", "integers", "choice"}
        ``uniform = [low, high]``, ``normal = [mean, std]``, ``loguniform = [low, high]``
        (``0 < low``), ``integers = [low, high]`` (both inclusive), ``choice = [v1, v2, ...]``.
    params : tuple
        The list given in the file.
    """

    kind: str
    params: tuple

    @classmethod
    def from_toml(cls, key: str, value: object) -> Distribution:
        """Validate ``{kind = [...]}`` from the file; ``key`` names the entry in errors."""
        where = f"random.{key!r}"
        if not isinstance(value, dict) or len(value) != 1:
            raise ScenarioError(
                f"{where}: expected a table with exactly one of {', '.join(_DIST_KINDS)} "
                f"(e.g. {{uniform = [0.5, 3.0]}}), got {value!r}",
                key=f"random.{key}",
            )
        ((kind, params),) = value.items()
        if kind not in _DIST_KINDS:
            raise ScenarioError(
                f"{where}: unknown distribution {kind!r}; expected one of {', '.join(_DIST_KINDS)}",
                key=f"random.{key}",
            )
        if not isinstance(params, list) or not params:
            raise ScenarioError(
                f"{where}: {kind} needs a non-empty list, got {params!r}", key=f"random.{key}"
            )
        if kind == "choice":
            _check_homogeneous(params, f"random.{key}")
            return cls(kind, tuple(params))
        if len(params) != 2 or not all(_is_number(p) for p in params):
            raise ScenarioError(
                f"{where}: {kind} needs two numbers [a, b], got {params!r}", key=f"random.{key}"
            )
        a, b = params
        if kind == "integers":
            if not all(isinstance(p, int) for p in params) or a > b:
                raise ScenarioError(
                    f"{where}: integers needs two integers low <= high, got {params!r}",
                    key=f"random.{key}",
                )
        elif kind == "normal":
            if not (math.isfinite(a) and math.isfinite(b) and b >= 0):
                raise ScenarioError(
                    f"{where}: normal needs [mean, std] with finite mean and std >= 0, "
                    f"got {params!r}",
                    key=f"random.{key}",
                )
        else:
            if not (math.isfinite(a) and math.isfinite(b) and a <= b):
                raise ScenarioError(
                    f"{where}: {kind} needs finite [low, high] with low <= high, got {params!r}",
                    key=f"random.{key}",
                )
            if kind == "loguniform" and a <= 0:
                raise ScenarioError(
                    f"{where}: loguniform needs 0 < low, got {params!r}", key=f"random.{key}"
                )
        return cls(kind, (a, b))

    def draw(self, rng: np.random.Generator) -> Any:
        """One value (a Python scalar, or an element of ``choice``)."""
        if self.kind == "uniform":
            return float(rng.uniform(self.params[0], self.params[1]))
        if self.kind == "normal":
            return float(rng.normal(self.params[0], self.params[1]))
        if self.kind == "loguniform":
            lo, hi = math.log(self.params[0]), math.log(self.params[1])
            return float(math.exp(rng.uniform(lo, hi)))
        if self.kind == "integers":
            return int(rng.integers(self.params[0], self.params[1] + 1))
        return self.params[int(rng.integers(len(self.params)))]

    def to_dict(self) -> dict[str, list]:
        return {self.kind: list(self.params)}


@dataclass(frozen=True)
class PositionSampler:
    """Random initial positions for ``[initial] positions``.

    Exactly one region: ``box = [[xmin, ymin], [xmax, ymax]]`` (uniform in the rectangle;
    ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]``: uniform in the 3-D box), ``disc = {center =
    [x, y], radius = r}`` (uniform in the disc), ``ball = {center = [x, y, z], radius = r}``
    (uniform in the 3-D ball) or ``jitter = sigma`` (the base scenario's positions plus
    N(0, sigma^2) noise per coordinate, in metres, in the base scenario's dimension).  The
    region's dimension must be the base scenario's (2 for ``[x, y]`` positions, 3 for
    ``[x, y, z]``).
    ``min_spacing`` (metres, centre to centre) is enforced by rejection sampling: each agent is
    redrawn up to ``max_tries`` times; if an agent cannot be placed the whole configuration is
    redrawn, and after ``max_tries`` failed configurations a :class:`ScenarioError` says so.
    """

    region: str
    params: tuple
    min_spacing: float | None = None
    count: int | None = None
    max_tries: int = 1000

    @classmethod
    def from_toml(cls, value: object) -> PositionSampler:
        key = "initial.positions"
        if not isinstance(value, dict):
            raise ScenarioError(
                f"{key}: expected a table such as {{box = [[-15, -15], [15, 15]], "
                f"min_spacing = 1.0}}, got {value!r}",
                key=key,
            )
        unknown = sorted(set(value) - _POSITION_KEYS)
        if unknown:
            raise ScenarioError(
                f"{key}: unknown key(s) {', '.join(map(repr, unknown))}; expected "
                f"{', '.join(sorted(_POSITION_KEYS))}",
                key=f"{key}.{unknown[0]}",
            )
        regions = [r for r in ("box", "disc", "ball", "jitter") if r in value]
        if len(regions) != 1:
            raise ScenarioError(
                f"{key}: give exactly one of box, disc, ball, jitter; got {regions or 'none'}",
                key=key,
            )
        region = regions[0]
        raw = value[region]
        if region == "box":
            ok = (
                isinstance(raw, list)
                and len(raw) == 2
                and all(isinstance(c, list) and len(c) in (2, 3) for c in raw)
                and len(raw[0]) == len(raw[1])
                and all(_is_number(x) and math.isfinite(x) for c in raw for x in c)
            )
            if not ok or not all(a < b for a, b in zip(raw[0], raw[1])):
                raise ScenarioError(
                    f"{key}.box: expected [[xmin, ymin], [xmax, ymax]] with xmin < xmax and "
                    f"ymin < ymax (or [[xmin, ymin, zmin], [xmax, ymax, zmax]] in 3-D), got "
                    f"{raw!r}",
                    key=f"{key}.box",
                )
            params: tuple = (tuple(map(float, raw[0])), tuple(map(float, raw[1])))
        elif region in ("disc", "ball"):
            d = 2 if region == "disc" else 3
            ok = (
                isinstance(raw, dict)
                and set(raw) == {"center", "radius"}
                and isinstance(raw["center"], list)
                and len(raw["center"]) == d
                and all(_is_number(x) and math.isfinite(x) for x in raw["center"])
                and _is_number(raw["radius"])
                and math.isfinite(raw["radius"])
                and raw["radius"] > 0
            )
            if not ok:
                pt = "[x, y]" if d == 2 else "[x, y, z]"
                raise ScenarioError(
                    f"{key}.{region}: expected {{center = {pt}, radius = r}} with r > 0, "
                    f"got {raw!r}",
                    key=f"{key}.{region}",
                )
            params = (tuple(map(float, raw["center"])), float(raw["radius"]))
        else:
            if not (_is_number(raw) and math.isfinite(raw) and raw >= 0):
                raise ScenarioError(
                    f"{key}.jitter: expected a standard deviation >= 0 (metres), got {raw!r}",
                    key=f"{key}.jitter",
                )
            params = (float(raw),)
        spacing = value.get("min_spacing")
        if spacing is not None and not (_is_number(spacing) and spacing >= 0):
            raise ScenarioError(
                f"{key}.min_spacing: expected a distance >= 0 (metres), got {spacing!r}",
                key=f"{key}.min_spacing",
            )
        count = value.get("count")
        if count is not None and not (isinstance(count, int) and not isinstance(count, bool)
                                      and count >= 1):
            raise ScenarioError(
                f"{key}.count: expected a number of agents >= 1, got {count!r}",
                key=f"{key}.count",
            )
        tries = value.get("max_tries", 1000)
        if not (isinstance(tries, int) and not isinstance(tries, bool) and tries >= 1):
            raise ScenarioError(
                f"{key}.max_tries: expected an integer >= 1, got {tries!r}", key=f"{key}.max_tries"
            )
        return cls(region, params, None if spacing is None else float(spacing), count, tries)

    def to_dict(self) -> dict[str, Any]:
        if self.region == "box":
            d: dict[str, Any] = {"box": [list(self.params[0]), list(self.params[1])]}
        elif self.region in ("disc", "ball"):
            d = {self.region: {"center": list(self.params[0]), "radius": self.params[1]}}
        else:
            d = {"jitter": self.params[0]}
        if self.min_spacing is not None:
            d["min_spacing"] = self.min_spacing
        if self.count is not None:
            d["count"] = self.count
        d["max_tries"] = self.max_tries
        return d

    @property
    def dim(self) -> int | None:
        """Dimension of the region (``None`` for ``jitter``: the base scenario's)."""
        if self.region == "box":
            return len(self.params[0])
        return {"disc": 2, "ball": 3}.get(self.region)

    def _draw_one(self, rng: np.random.Generator, anchor: np.ndarray | None) -> np.ndarray:
        if self.region == "box":
            lo, hi = self.params
            return rng.uniform(lo, hi)
        if self.region == "disc":
            (cx, cy), r = self.params
            # sqrt of a uniform radius fraction gives a uniform density over the disc
            rho = r * math.sqrt(rng.uniform())
            phi = rng.uniform(0.0, 2.0 * math.pi)
            return np.array([cx + rho * math.cos(phi), cy + rho * math.sin(phi)])
        if self.region == "ball":
            c, r = self.params
            # cube root of a uniform volume fraction: uniform density over the ball; the
            # direction is uniform on the sphere (uniform z = cos(polar angle) and azimuth)
            rho = r * rng.uniform() ** (1.0 / 3.0)
            z = rng.uniform(-1.0, 1.0)
            phi = rng.uniform(0.0, 2.0 * math.pi)
            q = math.sqrt(max(1.0 - z * z, 0.0))
            return np.array(c) + rho * np.array([q * math.cos(phi), q * math.sin(phi), z])
        assert anchor is not None
        return anchor + rng.normal(0.0, self.params[0], size=anchor.shape[0])

    def sample(
        self,
        n: int,
        rng: np.random.Generator,
        base_positions: np.ndarray | None = None,
        min_spacing: float = 0.0,
    ) -> np.ndarray:
        """Draw ``n`` positions, shape ``(n, d)``, float64, metres (``d`` the region's
        dimension, or the base positions' for ``jitter``).

        ``base_positions`` ``(n, d)`` is required for ``jitter``.  ``min_spacing`` is used when
        the sampler has none of its own.
        """
        if self.region == "jitter" and (base_positions is None or len(base_positions) != n):
            raise ScenarioError(
                "initial.positions.jitter needs the base scenario's positions for all "
                f"{n} agents",
                key="initial.positions.jitter",
            )
        spacing = self.min_spacing if self.min_spacing is not None else min_spacing
        spacing_sq = spacing * spacing
        dim = self.dim or (2 if base_positions is None else int(base_positions.shape[1]))
        out = np.empty((n, dim), dtype=np.float64)
        for _attempt in range(self.max_tries):
            placed = 0
            while placed < n:
                anchor = None if base_positions is None else base_positions[placed]
                for _ in range(self.max_tries):
                    p = self._draw_one(rng, anchor)
                    if placed == 0 or spacing_sq == 0.0:
                        break
                    d = out[:placed] - p
                    if float(np.min(np.einsum("ij,ij->i", d, d))) >= spacing_sq:
                        break
                else:
                    break  # this agent cannot be placed: redraw the whole configuration
                out[placed] = p
                placed += 1
            if placed == n:
                return out
        raise ScenarioError(
            f"initial.positions: could not place {n} agents {spacing} m apart in "
            f"{self.to_dict()} after {self.max_tries} attempts; enlarge the region or lower "
            "min_spacing",
            key="initial.positions.min_spacing",
        )


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file.

    Attributes
    ----------
    name : str
        Sweep name (defaults to the file stem).
    base : str
        The base scenario as passed to ``load_scenario``: a built-in name or an absolute path.
    runs : int
        Seeds ``0 .. runs-1`` for every grid point.
    grid : dict[str, list]
        Dotted scenario keys -> values; the sweep runs their full product (file order, the last
        key varies fastest).
    random : dict[str, Distribution]
        Dotted scenario keys drawn per run.
    positions : PositionSampler or None
        Randomized initial positions (``[initial] positions``), overriding ``agents.positions``.
    fixed : dict[str, object]
        Dotted scenario keys set to the same value in every run (e.g. a shorter ``duration``).
    paired : bool
        If true (default), the random draws of seed ``s`` are the same at every grid point
        (common random numbers: grid points are compared on the same starts).  If false, they
        also depend on the grid point.
    description : str
    base_digest : str
        sha256 of the base scenario file's bytes ("" when unknown); part of every run id.
    source : str
        Where the sweep was loaded from.
    """

    name: str
    base: str
    runs: int
    grid: dict[str, list] = field(default_factory=dict)
    random: dict[str, Distribution] = field(default_factory=dict)
    positions: PositionSampler | None = None
    fixed: dict[str, Any] = field(default_factory=dict)
    paired: bool = True
    description: str = ""
    base_digest: str = ""
    source: str = ""

    @property
    def n_points(self) -> int:
        """Number of grid points (1 without a grid)."""
        return math.prod(len(v) for v in self.grid.values())

    @property
    def n_runs(self) -> int:
        """Total number of runs, ``n_points * runs``."""
        return self.n_points * self.runs

    @property
    def param_columns(self) -> list[str]:
        """Names of the parameter columns of the results table, in order."""
        cols = list(self.grid) + list(self.random)
        if self.positions is not None:
            cols.append(_POSITIONS_COLUMN)
        return cols

    def grid_points(self) -> list[dict[str, Any]]:
        """The grid points in plan order, each a dict ``key -> value``."""
        keys = list(self.grid)
        return [dict(zip(keys, combo)) for combo in itertools.product(*self.grid.values())]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (what ``DIR/sweep.json`` holds)."""
        return {
            "name": self.name,
            "description": self.description,
            "base": self.base,
            "base_digest": self.base_digest,
            "runs": self.runs,
            "paired": self.paired,
            "grid": self.grid,
            "random": {k: d.to_dict() for k, d in self.random.items()},
            "initial": {} if self.positions is None else {"positions": self.positions.to_dict()},
            "fixed": self.fixed,
            "source": self.source,
        }


def _check_homogeneous(values: list, key: str) -> None:
    """Values of one column must share a type so the Parquet column has one type."""
    if all(_is_number(v) for v in values):
        return
    for kind in (bool, str, list):
        if all(isinstance(v, kind) for v in values):
            return
    raise ScenarioError(
        f"{key}: values must all be numbers, all booleans, all strings or all lists, "
        f"got {values!r}",
        key=key,
    )


def _canonical(obj: Any) -> str:
    return json.dumps(_jsonable(obj), sort_keys=True, separators=(",", ":"), allow_nan=True)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _stream_key(text: str) -> int:
    """A stable 64-bit integer for seeding (Python's ``hash`` is salted per process)."""
    return int(_digest(text)[:16], 16)


def list_sweeps() -> list[str]:
    """Names of the example sweeps shipped with orcaform (``orcaform/sweeps/*.toml``)."""
    folder = resources.files("orcaform") / "sweeps"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _builtin_scenario_file(name: str) -> Path | None:
    path = Path(str(resources.files("orcaform") / "scenarios" / f"{name}.toml"))
    return path if path.is_file() else None


def _looks_like_path(s: str) -> bool:
    return s.endswith(".toml") or "/" in s or os.sep in s


def load_sweep(
    source: str | os.PathLike[str],
    *,
    check_base: bool = True,
) -> SweepSpec:
    """Read and validate a sweep file.

    Parameters
    ----------
    source : str or path-like
        A path to a ``.toml`` file, or the name of a shipped sweep (see :func:`list_sweeps`).
    check_base : bool
        Load the base scenario and check that every varied key exists there and accepts the
        values (each grid value, a draw of each random key, a draw of the initial positions).
        Needs :mod:`orcaform.scenario`; tests of the sweep machinery turn it off.

    Returns
    -------
    SweepSpec

    Raises
    ------
    ScenarioError
        For a missing file, malformed TOML, unknown keys, bad distributions, non-list grid
        values, keys that the base scenario does not have; ``.key`` names the offending key.
    """
    src = str(source)
    path = Path(src)
    if not path.is_file() and not _looks_like_path(src) and src in list_sweeps():
        path = Path(str(resources.files("orcaform") / "sweeps" / f"{src}.toml"))
    if not path.is_file():
        shipped = ", ".join(list_sweeps()) or "none"
        raise ScenarioError(
            f"sweep {src!r}: no such file, and not a shipped sweep (shipped: {shipped})",
            key="sweep",
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"sweep {str(path)!r}: malformed TOML: {exc}", key="sweep") from None
    spec = parse_sweep(data, name=path.stem, folder=path.parent, source=str(path))
    if check_base:
        validate_against_base(spec)
    return spec


def parse_sweep(
    data: Mapping[str, Any],
    *,
    name: str = "sweep",
    folder: str | os.PathLike[str] = ".",
    source: str = "",
) -> SweepSpec:
    """Validate the parsed TOML of a sweep file (see :func:`load_sweep`); no scenario needed.

    ``folder`` is where a relative ``base`` path is resolved (the sweep file's folder).
    """
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise ScenarioError(
            f"sweep: unknown key(s) {', '.join(map(repr, unknown))}; expected "
            f"{', '.join(sorted(_TOP_KEYS))}",
            key=unknown[0],
        )
    base = data.get("base")
    if not isinstance(base, str) or not base:
        raise ScenarioError(
            f"base: expected a built-in scenario name or a path, got {base!r}", key="base"
        )
    digest = ""
    if _looks_like_path(base):
        bpath = Path(base)
        if not bpath.is_absolute():
            bpath = Path(folder) / bpath
        bpath = bpath.resolve()
        if not bpath.is_file():
            raise ScenarioError(f"base: scenario file {str(bpath)!r} does not exist", key="base")
        base = str(bpath)
        digest = hashlib.sha256(bpath.read_bytes()).hexdigest()
    else:
        builtin = _builtin_scenario_file(base)
        if builtin is not None:
            digest = hashlib.sha256(builtin.read_bytes()).hexdigest()
    runs = data.get("runs")
    if not (isinstance(runs, int) and not isinstance(runs, bool) and runs >= 1):
        raise ScenarioError(f"runs: expected an integer >= 1, got {runs!r}", key="runs")
    paired = data.get("paired", True)
    if not isinstance(paired, bool):
        raise ScenarioError(f"paired: expected true or false, got {paired!r}", key="paired")
    sweep_name = data.get("name", name)
    description = data.get("description", "")
    for k, v in (("name", sweep_name), ("description", description)):
        if not isinstance(v, str):
            raise ScenarioError(f"{k}: expected a string, got {v!r}", key=k)

    tables = {}
    for section in ("grid", "random", "initial", "fixed"):
        t = data.get(section, {})
        if not isinstance(t, dict):
            raise ScenarioError(f"[{section}]: expected a table, got {t!r}", key=section)
        tables[section] = t

    grid: dict[str, list] = {}
    for key, values in tables["grid"].items():
        where = f"grid.{key}"
        if not isinstance(values, list) or not values:
            raise ScenarioError(
                f"grid.{key!r}: expected a non-empty list of values, got {values!r}", key=where
            )
        _check_homogeneous(values, where)
        seen = set()
        for v in values:
            c = _canonical(v)
            if c in seen:
                raise ScenarioError(f"grid.{key!r}: value {v!r} is listed twice", key=where)
            seen.add(c)
        grid[key] = list(values)
    random = {k: Distribution.from_toml(k, v) for k, v in tables["random"].items()}

    unknown = sorted(set(tables["initial"]) - _INITIAL_KEYS)
    if unknown:
        raise ScenarioError(
            f"[initial]: unknown key(s) {', '.join(map(repr, unknown))}; expected "
            f"{', '.join(sorted(_INITIAL_KEYS))}",
            key=f"initial.{unknown[0]}",
        )
    positions = None
    if "positions" in tables["initial"]:
        positions = PositionSampler.from_toml(tables["initial"]["positions"])
    fixed = dict(tables["fixed"])

    # one owner per scenario key
    owners: dict[str, str] = {}
    claims = [("initial", _POSITIONS_KEY)] if positions is not None else []
    claims += [("grid", k) for k in grid] + [("random", k) for k in random]
    claims += [("fixed", k) for k in fixed]
    for section, key in claims:
        if key == "seed":
            raise ScenarioError(
                f"{section}.'seed': the scenario seed is set to the run seed (0..runs-1); "
                "do not vary or fix it",
                key=f"{section}.seed",
            )
        if key in owners:
            raise ScenarioError(
                f"{section}.{key!r}: the key is also set in [{owners[key]}]; give it in one "
                "place only",
                key=f"{section}.{key}",
            )
        owners[key] = section
    return SweepSpec(
        name=sweep_name,
        base=base,
        runs=runs,
        grid=grid,
        random=random,
        positions=positions,
        fixed=fixed,
        paired=paired,
        description=description,
        base_digest=digest,
        source=source,
    )


def _base_agents(spec: SweepSpec) -> tuple[np.ndarray | None, float]:
    """The base scenario's initial positions ``(n, d)`` and largest radius (metres)."""
    from .scenario import load_scenario  # lazy: keeps the spec layer importable on its own

    agents = load_scenario(spec.base, spec.fixed or None).agents
    positions = np.asarray(agents.positions, dtype=np.float64)
    radius = np.asarray(agents.radius, dtype=np.float64)
    return positions, float(radius.max()) if radius.size else 0.0


def validate_against_base(spec: SweepSpec) -> None:
    """Check every varied and fixed key against the base scenario (see :func:`load_sweep`)."""
    from .scenario import load_scenario

    def attempt(section: str, key: str, overrides: dict[str, Any]) -> None:
        try:
            load_scenario(spec.base, overrides)
        except InputError as exc:
            raise ScenarioError(
                f"sweep {section}.{key!r}: the base scenario {spec.base!r} rejects it: {exc}",
                key=f"{section}.{key}",
            ) from None

    try:
        load_scenario(spec.base)
    except InputError as exc:
        raise ScenarioError(f"base: {exc}", key="base") from None
    for key, value in spec.fixed.items():
        attempt("fixed", key, {key: value})
    for key, values in spec.grid.items():
        for v in values:
            attempt("grid", key, {**spec.fixed, key: v})
    rng = np.random.default_rng(0)
    for key, dist in spec.random.items():
        attempt("random", key, {**spec.fixed, key: dist.draw(rng)})
    if spec.positions is not None:
        base_pos, _ = _base_agents(spec)
        dim = spec.positions.dim
        if dim is not None and base_pos is not None and dim != base_pos.shape[1]:
            region = spec.positions.region
            raise ScenarioError(
                f"initial.positions.{region}: a {dim}-D region, but the base scenario "
                f"{spec.base!r} is {base_pos.shape[1]}-D (its agents.positions are "
                f"{'[x, y]' if base_pos.shape[1] == 2 else '[x, y, z]'})",
                key=f"initial.positions.{region}",
            )
        first = plan_sweep(spec, limit=1)[0]
        attempt("initial", "positions", dict(first.overrides))
        if spec.positions.count is not None and base_pos is not None:
            if spec.positions.count != len(base_pos):
                raise ScenarioError(
                    f"initial.positions.count: {spec.positions.count} agents, but the base "
                    f"scenario has {len(base_pos)}",
                    key="initial.positions.count",
                )


# ----------------------------------------------------------------------------------------------
# Plan
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunCase:
    """One run of a sweep: a grid point, a seed and everything drawn for it.

    Attributes
    ----------
    run_id : str
        16 hex digits of sha256(base, base file digest, overrides, seed): stable across
        machines, processes and worker counts.
    grid_index : int
        Position of the grid point in plan order.
    seed : int
        The run seed, ``0 .. runs-1``; also the scenario's ``seed``.
    params : dict
        Column values of the varied keys (named as in the file); ``initial.positions`` as JSON.
    overrides : dict
        Dotted scenario keys -> values passed to ``load_scenario``.
    base : str
        The base scenario (name or absolute path).
    """

    run_id: str
    grid_index: int
    seed: int
    params: dict[str, Any]
    overrides: dict[str, Any]
    base: str


def _rng(seed: int, key: str, point: dict[str, Any] | None) -> np.random.Generator:
    # One stream per (seed, key): adding a random key later does not change the others' draws.
    entropy = [seed, _stream_key(key)]
    if point is not None:
        entropy.append(_stream_key(_canonical(point)))
    return np.random.default_rng(entropy)


def plan_sweep(spec: SweepSpec, *, limit: int | None = None) -> list[RunCase]:
    """Expand a sweep into its runs, in plan order (grid index, then seed).

    Parameters
    ----------
    spec : SweepSpec
    limit : int, optional
        Only the first ``limit`` cases (used for validation).

    Returns
    -------
    list of RunCase
        ``spec.n_runs`` cases (or ``limit``).
    """
    base_positions: np.ndarray | None = None
    default_spacing = 0.0
    n_agents = 0
    if spec.positions is not None:
        # default spacing: twice the largest radius, so no two agents start overlapping
        base_positions, radius = _base_agents(spec)
        default_spacing = 2.0 * radius
        if base_positions is None:
            raise ScenarioError(
                "initial.positions: the base scenario has no agents.positions",
                key="initial.positions",
            )
        n_agents = spec.positions.count or len(base_positions)
    cases: list[RunCase] = []
    for gi, point in enumerate(spec.grid_points()):
        rpoint = None if spec.paired else point
        for seed in range(spec.runs):
            if limit is not None and len(cases) >= limit:
                return cases
            params: dict[str, Any] = dict(point)
            overrides: dict[str, Any] = {**spec.fixed, **point}
            for key, dist in spec.random.items():
                value = dist.draw(_rng(seed, f"random.{key}", rpoint))
                params[key] = value
                overrides[key] = value
            if spec.positions is not None:
                pos = spec.positions.sample(
                    n_agents,
                    _rng(seed, "initial.positions", rpoint),
                    base_positions,
                    default_spacing,
                )
                overrides[_POSITIONS_KEY] = pos.tolist()
                params[_POSITIONS_COLUMN] = json.dumps(pos.tolist())
            overrides["seed"] = seed
            run_id = _digest(
                _canonical(
                    {
                        "base": spec.base if not spec.base_digest else Path(spec.base).name,
                        "base_digest": spec.base_digest,
                        "overrides": overrides,
                        "seed": seed,
                    }
                )
            )[:16]
            cases.append(RunCase(run_id, gi, seed, params, overrides, spec.base))
    return cases


# ----------------------------------------------------------------------------------------------
# Running one case (worker side)
# ----------------------------------------------------------------------------------------------


def flatten_metrics(metrics: Mapping[str, Any], *, max_list: int = 32) -> dict[str, Any]:
    """Flatten nested metrics to dotted scalar columns.

    Dicts nest with ``.``.  A list of at most ``max_list`` real numbers (floats or ``None``,
    e.g. one settle time per formation phase) becomes columns ``key.0``, ``key.1``, ...; any
    other list -- integers such as agent ids, strings, dicts, long or empty lists -- is one
    column holding JSON text, so a ragged list never spreads over a varying set of columns.
    An empty dict is ``None``; numpy scalars become Python scalars.

    >>> flatten_metrics({"a": {"b": 1, "c": [2.0, None]}, "ids": [2, 4], "d": [{"e": 1}]})
    {'a.b': 1, 'a.c.0': 2.0, 'a.c.1': None, 'ids': '[2, 4]', 'd': '[{"e": 1}]'}
    """
    out: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, np.ndarray):
            value = value.tolist()
        elif isinstance(value, np.generic):
            value = value.item()
        if isinstance(value, Mapping):
            if not value and prefix:
                out[prefix] = None
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        elif isinstance(value, list | tuple):
            items = [v.item() if isinstance(v, np.generic) else v for v in value]
            numeric = all(v is None or _is_number(v) for v in items)
            real = any(v is None or isinstance(v, float) for v in items)
            if items and len(items) <= max_list and numeric and real:
                for i, v in enumerate(items):
                    out[f"{prefix}.{i}"] = v
            else:
                out[prefix] = json.dumps(_jsonable(items), allow_nan=True)
        else:
            out[prefix] = value

    walk("", metrics)
    return out


def _error_text(exc: BaseException) -> str:
    msg = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {msg[0] if msg else ''}".rstrip(": ").rstrip()


def execute_case(case: RunCase, runner: Runner) -> dict[str, Any]:
    """Run one case and return its row (never raises for a failing run).

    The row holds the parameters, ``seed``, the flattened metrics, ``wall_time`` (seconds),
    ``error`` (``"ExceptionType: message"`` or ``None``), ``grid_index`` and ``run_id``.
    """
    t0 = time.perf_counter()
    metrics: dict[str, Any] = {}
    error = None
    try:
        metrics = flatten_metrics(runner(case.base, dict(case.overrides)))
    except Exception as exc:  # a failing run is data, not a reason to stop the sweep
        error = _error_text(exc)
        logging.getLogger("orcaform.sweep").debug("run %s failed:\n%s", case.run_id,
                                                  traceback.format_exc())
    wall = time.perf_counter() - t0
    row: dict[str, Any] = {**case.params, "seed": case.seed}
    for k, v in metrics.items():
        if k in row or k in _TAIL_COLUMNS:
            if row.get(k) == v:
                continue  # e.g. the scenario's seed, which is the run seed
            k = f"metric.{k}"  # e.g. the simulation's own wall time
        row[k] = v
    row.update(wall_time=wall, error=error, grid_index=case.grid_index, run_id=case.run_id)
    return row


def _execute_chunk(cases: Sequence[RunCase], runner: Runner) -> list[dict[str, Any]]:
    return [execute_case(c, runner) for c in cases]


def default_runner(base: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """Load ``base`` with ``overrides``, simulate it and return its metrics."""
    from .metrics import compute_metrics
    from .scenario import load_scenario
    from .simulation import run_scenario

    return dict(compute_metrics(run_scenario(load_scenario(base, overrides))))


@dataclass(frozen=True)
class default_warm_up:  # noqa: N801 - used like a function
    """Compile (or load from numba's on-disk cache) the simulation kernels in this process.

    Runs the base scenario for a few steps, so later runs in the same process pay neither
    import nor compile time.  Picklable, so it can be sent to every Dask worker.
    """

    base: str
    overrides: tuple[tuple[str, Any], ...] = ()
    steps: int = 3

    def __call__(self) -> None:
        from .scenario import load_scenario

        overrides = dict(self.overrides)
        scenario = load_scenario(self.base, overrides or None)
        dt = float(getattr(scenario, "dt", 0.05))
        overrides["duration"] = self.steps * dt
        default_runner(self.base, overrides)


# ----------------------------------------------------------------------------------------------
# Persistence
# ----------------------------------------------------------------------------------------------


def _parts_dir(out_dir: Path) -> Path:
    return out_dir / "parts"


def _read_parts(out_dir: Path) -> list[dict[str, Any]]:
    """All persisted rows, in write order (part files are named by time)."""
    import pyarrow.parquet as pq

    rows: list[dict[str, Any]] = []
    folder = _parts_dir(out_dir)
    if not folder.is_dir():
        return rows
    for path in sorted(folder.glob("part-*.parquet")):
        table = pq.read_table(path, columns=["row"])
        rows.extend(json.loads(s) for s in table.column("row").to_pylist())
    return rows


class _PartWriter:
    """Buffers finished rows and writes them as small Parquet files, atomically.

    A part holds ``run_id``, ``error`` and ``row`` (the whole row as JSON).  Keeping the row
    as JSON makes the parts schema-free: the consolidated table is built from the same Python
    values however the rows were split into parts, so a resumed sweep gives exactly the table
    of an uninterrupted one.
    """

    def __init__(self, out_dir: Path, every: int, seconds: float):
        self.folder = _parts_dir(out_dir)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.every = max(1, every)
        self.seconds = seconds
        self.buffer: list[dict[str, Any]] = []
        self.last = time.monotonic()
        self.count = 0
        self.written = 0

    def add(self, row: dict[str, Any]) -> None:
        self.buffer.append(row)
        if len(self.buffer) >= self.every or time.monotonic() - self.last >= self.seconds:
            self.flush()

    def flush(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.last = time.monotonic()
        if not self.buffer:
            return
        table = pa.table(
            {
                "run_id": [r["run_id"] for r in self.buffer],
                "error": [r["error"] for r in self.buffer],
                "row": [json.dumps(_jsonable(r), allow_nan=True) for r in self.buffer],
            },
            schema=pa.schema([("run_id", pa.string()), ("error", pa.string()),
                              ("row", pa.string())]),
        )
        buf = io.BytesIO()
        pq.write_table(table, buf)
        name = f"part-{time.time_ns():020d}-{os.getpid()}-{self.count:05d}.parquet"
        atomic_write_bytes(self.folder / name, buf.getvalue())
        self.count += 1
        self.written += len(self.buffer)
        self.buffer = []


def _compact_parts(out_dir: Path, rows: list[dict[str, Any]]) -> None:
    """Replace the many small part files by one holding ``rows`` (the selected rows).

    The new part is written (atomically) before the old ones are removed, so an interruption
    here leaves duplicates, which reading tolerates, and never loses a row.  Rows of other
    sweeps that shared the folder are dropped.
    """
    old = sorted(_parts_dir(out_dir).glob("part-*.parquet"))
    if len(old) <= 1:
        return
    writer = _PartWriter(out_dir, len(rows) + 1, math.inf)
    writer.buffer = list(rows)
    writer.flush()
    for path in old:
        path.unlink(missing_ok=True)


def _select_rows(
    rows: Iterable[dict[str, Any]], wanted: set[str], retry_errors: bool
) -> dict[str, dict[str, Any]]:
    """One row per wanted run id, from rows in write order.

    The first successful row wins; without one, the latest failed row (a retried run's newer
    error).  With ``retry_errors`` failed rows are left out, so those runs count as not done.
    """
    chosen: dict[str, dict[str, Any]] = {}
    for row in rows:
        rid = row.get("run_id")
        if rid not in wanted:
            continue
        failed = row.get("error") is not None
        if retry_errors and failed:
            continue
        old = chosen.get(rid)
        if old is None or old.get("error") is not None:
            chosen[rid] = row
    return chosen


def _build_table(spec: SweepSpec, rows: list[dict[str, Any]]):
    """The results table from rows: sorted (grid_index, seed), columns in a fixed order."""
    import pandas as pd

    rows = sorted(rows, key=lambda r: (r["grid_index"], r["seed"]))
    lead = spec.param_columns + ["seed"]
    metric_cols: list[str] = []
    seen = set(lead) | set(_TAIL_COLUMNS)
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                metric_cols.append(k)
    columns = lead + metric_cols + list(_TAIL_COLUMNS)
    data = {c: [r.get(c) for r in rows] for c in columns}
    for c in metric_cols:
        data[c] = _uniform_column(data[c])
    df = pd.DataFrame(data, columns=columns)
    if not rows:
        return df
    df["seed"] = df["seed"].astype("int64")
    df["grid_index"] = df["grid_index"].astype("int64")
    df["wall_time"] = df["wall_time"].astype("float64")
    df["error"] = df["error"].astype(object).where(df["error"].notna(), None)
    return df


def _uniform_column(values: list[Any]) -> list[Any]:
    """Make a metric column storable as one Parquet type.

    Numbers (ints, floats, None) stay numbers; booleans with None stay booleans; anything mixed
    is stored as text (JSON for non-strings).
    """
    present = [v for v in values if v is not None]
    if all(_is_number(v) for v in present):
        return values
    if all(isinstance(v, bool) for v in present) or all(isinstance(v, str) for v in present):
        return values
    return [None if v is None else (v if isinstance(v, str) else json.dumps(v)) for v in values]


def read_results(out_dir: str | os.PathLike[str]):
    """Read ``DIR/results.parquet`` as a pandas DataFrame."""
    import pandas as pd

    return pd.read_parquet(Path(out_dir) / "results.parquet")


# ----------------------------------------------------------------------------------------------
# Engines
# ----------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@dataclass(frozen=True)
class _WorkerSetup:
    """Prepares a Dask worker process once: ignore SIGINT (the client stops the workers) and
    warm up (imports and numba kernels), so no run pays for either."""

    warm_up: WarmUp | None
    ignore_sigint: bool = True

    def __call__(self) -> None:
        if self.ignore_sigint and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        if self.warm_up is not None:
            self.warm_up()


class _SerialEngine:
    """Runs cases one by one in this process (``workers=0``): for debugging and profiling."""

    def __init__(self, warm_up: WarmUp | None):
        self.warm_up = warm_up
        self._threads: int | None = None

    def __enter__(self) -> _SerialEngine:
        # as in the Dask workers: one numba thread (the kernels' prange over a handful of
        # agents costs more in thread wake-ups than it gains)
        import numba

        self._threads = numba.get_num_threads()
        numba.set_num_threads(1)
        if self.warm_up is not None:
            self.warm_up()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._threads is not None:
            import numba

            numba.set_num_threads(self._threads)

    def rows(self, chunks: list[list[RunCase]], runner: Runner) -> Iterator[dict[str, Any]]:
        for chunk in chunks:
            yield from _execute_chunk(chunk, runner)


class _DaskEngine:
    """Runs chunks of cases on a ``dask.distributed`` cluster and streams their rows."""

    def __init__(
        self,
        workers: int,
        scheduler: str | None,
        warm_up: WarmUp | None,
        timeout: float,
    ):
        self.workers = workers
        self.scheduler = scheduler
        self.warm_up = warm_up
        self.timeout = timeout
        self.cluster: Any = None
        self.client: Any = None
        self._quiet: list[tuple[logging.Logger, int]] = []

    def __enter__(self) -> _DaskEngine:
        from distributed import Client, LocalCluster

        # Dask logs every worker start/stop and, on Ctrl-C, every closed comm: keep that off
        # the terminal (real errors reach the user through the rows and exceptions).
        names = {"distributed", "tornado", "asyncio", "bokeh"}
        names |= {n for n in logging.root.manager.loggerDict if n.startswith("distributed.")}
        for name in sorted(names):
            logger = logging.getLogger(name)
            self._quiet.append((logger, logger.level))
            logger.setLevel(logging.CRITICAL)
        try:
            if self.scheduler:
                self.client = Client(self.scheduler, timeout=self.timeout)
            else:
                if self.warm_up is not None:
                    # fills numba's on-disk cache once, so the workers load instead of compile
                    self.warm_up()
                # Ctrl-C in a terminal reaches the whole process group; the workers ignore it
                # (the disposition is inherited by the spawned processes) and this process
                # shuts them down, instead of every worker printing a traceback.
                with _sigint_ignored():
                    self.cluster = LocalCluster(
                        n_workers=self.workers,
                        threads_per_worker=1,
                        processes=True,
                        dashboard_address=None,
                        silence_logs=logging.CRITICAL,
                        # parallelism comes from the workers; one numba thread each avoids
                        # oversubscribing the cores
                        env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"},
                    )
                self.client = Client(self.cluster, timeout=self.timeout)
            if self.cluster is not None:
                # runs now on every worker, and on any worker that joins later (a restarted one)
                self.client.register_worker_callbacks(setup=_WorkerSetup(self.warm_up, True))
            elif self.warm_up is not None:
                # someone else's cluster: warm its current workers, leave their signals alone
                # and register nothing that outlives this sweep
                self.client.run(_WorkerSetup(self.warm_up, False))
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            if self.client is not None:
                self.client.close(timeout=self.timeout)
        except Exception:  # closing after Ctrl-C may find comms already gone
            pass
        finally:
            try:
                if self.cluster is not None:
                    self.cluster.close(timeout=self.timeout)
            except Exception:
                pass
            for logger, level in self._quiet:
                logger.setLevel(level)

    def rows(self, chunks: list[list[RunCase]], runner: Runner) -> Iterator[dict[str, Any]]:
        from distributed import as_completed

        futures = [
            self.client.submit(
                _execute_chunk, chunk, runner, key=f"orcaform-run-{chunk[0].run_id}", pure=False
            )
            for chunk in chunks
        ]
        by_key = {f.key: chunk for f, chunk in zip(futures, chunks)}
        for fut in as_completed(futures):
            try:
                rows = fut.result()
            except Exception as exc:  # e.g. KilledWorker: the task killed its workers
                err = _error_text(exc)
                rows = []
                for case in by_key[fut.key]:
                    row = {**case.params, "seed": case.seed, "wall_time": float("nan"),
                           "error": err, "grid_index": case.grid_index, "run_id": case.run_id}
                    rows.append(row)
            fut.release()
            yield from rows


# ----------------------------------------------------------------------------------------------
# The sweep
# ----------------------------------------------------------------------------------------------


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    out_dir : Path
    table : pandas.DataFrame
        The results table (as written to ``results.parquet``).
    summary : pandas.DataFrame
        Rates and quantiles per grid point (as written to ``summary.csv``).
    n_total, n_skipped, n_ran, n_failed : int
        Runs in the plan, already persisted before this call, run by this call, failed (in
        the whole table).
    elapsed : float
        Seconds spent running cases in this call.
    """

    out_dir: Path
    table: Any
    summary: Any
    n_total: int
    n_skipped: int
    n_ran: int
    n_failed: int
    elapsed: float

    @property
    def runs_per_second(self) -> float:
        return self.n_ran / self.elapsed if self.elapsed > 0 else float("nan")


def run_sweep(
    spec: SweepSpec | str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    workers: int = 2,
    scheduler: str | None = None,
    runner: Runner = default_runner,
    warm_up: WarmUp | None = None,
    progress: bool = False,
    chunk_size: int = 1,
    flush_every: int = 50,
    flush_seconds: float = 1.0,
    retry_errors: bool = False,
    plots: bool = True,
    timeout: float = 60.0,
) -> SweepOutcome:
    """Run (or resume) a sweep and write its results.

    Parameters
    ----------
    spec : SweepSpec or path
        The sweep (a path or shipped name is loaded with :func:`load_sweep`).
    out_dir : path-like
        Output folder (created).  Runs already persisted in ``out_dir/parts`` are skipped.
    workers : int
        Local worker processes (one thread each); ``0`` runs in this process without Dask.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); ``workers`` is then
        ignored and the cluster is left running.
    runner : callable
        ``runner(base, overrides) -> metrics``; the default simulates the scenario.  Must be
        picklable (a module-level function) when run on Dask.
    warm_up : callable, optional
        Called once in every worker (and once here for a local cluster) before any run.
        Default: :class:`default_warm_up` when ``runner`` is :func:`default_runner`, else none.
    progress : bool
        Show a tqdm bar on stderr (only if stderr is a terminal).
    chunk_size : int
        Cases per Dask task (raise it for very short runs).
    flush_every, flush_seconds : int, float
        Persist finished rows after this many rows or seconds, whichever comes first.
    retry_errors : bool
        Run again the cases whose persisted row has an error.
    plots : bool
        Write the metric-vs-parameter figures.
    timeout : float
        Seconds to wait for the cluster to start or close.

    Returns
    -------
    SweepOutcome

    Raises
    ------
    KeyboardInterrupt
        After persisting every finished row and closing the cluster; rerun to resume.
    """
    from .sweep_report import summarize, write_plots

    if not isinstance(spec, SweepSpec):
        spec = load_sweep(spec)
    if not (isinstance(workers, int) and workers >= 0):
        raise ScenarioError(f"workers: expected an integer >= 0, got {workers!r}", key="workers")
    if not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise ScenarioError(
            f"chunk_size: expected an integer >= 1, got {chunk_size!r}", key="chunk_size"
        )
    plan = plan_sweep(spec)  # before touching the folder: a bad sweep leaves nothing behind
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "sweep.json", json.dumps(_jsonable(spec.to_dict()), indent=2) + "\n")
    wanted = {c.run_id for c in plan}
    done = _select_rows(_read_parts(out), wanted, retry_errors)
    todo = [c for c in plan if c.run_id not in done]
    if warm_up is None and runner is default_runner and todo:
        warm_up = default_warm_up(spec.base, tuple(spec.fixed.items()))

    elapsed = 0.0
    if todo:
        chunks = [todo[i : i + chunk_size] for i in range(0, len(todo), chunk_size)]
        engine: Any = (
            _SerialEngine(warm_up)
            if workers == 0 and not scheduler
            else _DaskEngine(workers, scheduler, warm_up, timeout)
        )
        writer = _PartWriter(out, flush_every, flush_seconds)
        failed = 0
        with engine:
            # the bar starts once the workers are up and warm, so its rate is the runs' rate
            bar = _progress_bar(len(plan), len(plan) - len(todo), progress, spec.name)
            t0 = time.perf_counter()
            try:
                for row in engine.rows(chunks, runner):
                    writer.add(row)
                    if row.get("error") is not None:
                        failed += 1
                        bar.set_postfix(failed=failed, refresh=False)
                    bar.update(1)
            finally:
                elapsed = time.perf_counter() - t0
                writer.flush()
                bar.close()
        done = _select_rows(_read_parts(out), wanted, False)
        _compact_parts(out, [done[c.run_id] for c in plan if c.run_id in done])

    rows = [done[c.run_id] for c in plan if c.run_id in done]
    table = _build_table(spec, rows)
    import pyarrow as pa
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(pa.Table.from_pandas(table, preserve_index=False), buf)
    atomic_write_bytes(out / "results.parquet", buf.getvalue())
    # hand back exactly what a reader of results.parquet gets
    table = pq.read_table(io.BytesIO(buf.getvalue())).to_pandas()
    summary = summarize(table, spec)
    atomic_write_text(out / "summary.csv", summary.to_csv(index=False))
    if plots and len(table):
        write_plots(table, spec, out)
    n_failed = int(table["error"].notna().sum()) if len(table) else 0
    return SweepOutcome(out, table, summary, len(plan), len(plan) - len(todo), len(todo),
                        n_failed, elapsed)


def _progress_bar(total: int, initial: int, enabled: bool, name: str) -> Any:
    import shutil

    from tqdm.auto import tqdm

    return tqdm(
        total=total,
        initial=initial,
        desc=f"sweep {name}",
        unit="run",
        file=sys.stderr,
        disable=not (enabled and sys.stderr.isatty()),
        # a terminal that reports no size (0 columns) would get an empty bar
        ncols=min(shutil.get_terminal_size((100, 24)).columns, 120),
        smoothing=0.05,
    )


# ----------------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------------


def cli_sweep(args: argparse.Namespace) -> int:
    """The ``orcaform sweep`` command: run or resume a sweep, print its summary.

    ``args`` has ``sweep`` (path or shipped name), ``workers`` (int), ``scheduler`` (address or
    None), ``out`` (folder or None: ``sweep-NAME`` in the current folder) and ``no_progress``.
    Returns the exit code: 0 when the sweep is complete (failed runs are recorded, not fatal),
    130 when interrupted (finished runs are kept; rerun the same command to resume).
    User mistakes raise :class:`~orcaform.errors.ScenarioError` for the CLI to report.
    """
    from .sweep_report import format_summary

    spec = load_sweep(args.sweep)
    out = getattr(args, "out", None) or f"sweep-{spec.name}"
    workers = getattr(args, "workers", 2)
    if workers is None:
        workers = 2
    try:
        outcome = run_sweep(
            spec,
            out,
            workers=workers,
            scheduler=getattr(args, "scheduler", None),
            progress=not getattr(args, "no_progress", False),
            # not in the parser yet; a ``--retry-errors`` flag would set it
            retry_errors=bool(getattr(args, "retry_errors", False)),
        )
    except KeyboardInterrupt:
        persisted = len(_select_rows(_read_parts(Path(out)), {c.run_id for c in plan_sweep(spec)},
                                     False))
        print(
            f"\ninterrupted: {persisted} of {spec.n_runs} runs are saved in {out}/parts; "
            "run the same command again to resume",
            file=sys.stderr,
        )
        return 130
    print(format_summary(outcome, spec))
    return 0
