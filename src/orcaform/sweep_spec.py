"""Sweep files: parsing and validation into a :class:`SweepSpec` (no scenario is run here).

A sweep file (TOML) names a base scenario, a grid of dotted scenario keys to vary (full
product), per-seed random draws (:class:`Distribution`), randomized initial positions
(:class:`PositionSampler`) and a number of runs per grid point.  :func:`load_sweep` reads and
validates it; :func:`parse_sweep` validates already parsed TOML.  Also here: the canonical
JSON and the stable hashes that run ids and random streams are made of.  See
``docs/sweeps.md`` for the format.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ScenarioError

_TOP_KEYS = {"name", "description", "base", "runs", "paired", "grid", "random", "initial", "fixed"}
_INITIAL_KEYS = {"positions"}
_POSITION_KEYS = {"box", "disc", "ball", "jitter", "min_spacing", "count", "max_tries"}
_DIST_KINDS = ("uniform", "normal", "loguniform", "integers", "choice")
#: Columns every results table has besides the parameter and metric columns.
_TAIL_COLUMNS = ("wall_time", "error", "grid_index", "run_id")
_POSITIONS_COLUMN = "initial.positions"
_POSITIONS_KEY = "agents.positions"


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
        from .sweep_sampling import validate_against_base  # (it draws: the layer above)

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
