"""Scenario files: TOML loading and validation.

A scenario is one TOML file (see ``docs/scenarios.md``).  :func:`load_scenario` takes the name
of a built-in scenario (``orcaform list``) or a path, applies optional dotted-key overrides
(``{"agents.time_horizon": 2.0}``), validates every key and value and returns a frozen
:class:`Scenario` holding plain numpy arrays.  Every mistake raises
:class:`~orcaform.errors.ScenarioError` (or :class:`~orcaform.errors.GraphError` for a graph
without a spanning tree) whose message names the file, the dotted key, the value and what was
expected; unknown keys are errors, so a typo never silently falls back to a default.

Two kinds of scenario exist:

* **formation** scenarios have ``[control]``, ``[graph]``, ``[leader]`` and ``[formation]``:
  the consensus law gives each follower's preferred velocity;
* **goal** scenarios (pure ORCA, as RVO2's examples) have ``agents.goals`` instead: each agent
  prefers to head straight for its goal.
"""

from __future__ import annotations

import copy
import functools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .errors import GraphError, InputError, ScenarioError

__all__ = [
    "AgentSpec",
    "FormationSpec",
    "GraphSpec",
    "LeaderSpec",
    "MetricsSpec",
    "Scenario",
    "list_scenarios",
    "load_scenario",
    "scenario_from_dict",
]

#: Defaults of the optional ``[metrics]`` table (see :mod:`orcaform.metrics`).
METRICS_DEFAULTS: dict[str, float] = {
    "settle_tolerance": 0.01,  # m: an agent has settled when within this of its slot/goal
    "deadlock_distance": 1.0,  # m: "far from its slot"
    "deadlock_speed": 0.05,  # m/s: "nearly still"
    "deadlock_time": 5.0,  # s: for longer than this
}

#: Values of ``[collision_avoidance] deadlock`` and ``[formation] assignment``.
DEADLOCK_MODES = ("resolve", "off")
ASSIGNMENT_MODES = ("fixed", "optimal")

_TOP_KEYS = {
    "name", "description", "dt", "duration", "seed", "record_every",
    "agents", "control", "graph", "leader", "formation", "collision_avoidance",
    "obstacles", "metrics",
}  # fmt: skip
_AGENT_KEYS = {
    "positions", "velocities", "radius", "max_speed", "neighbor_dist", "max_neighbors",
    "time_horizon", "time_horizon_obst", "goals", "pref_speed", "pref_noise", "max_accel",
    "accel_interval", "goal_rule",
}  # fmt: skip
#: ``[collision_avoidance] method``: ORCA (RVO2), AVO (AVO2, needs ``agents.max_accel``), none.
AVOIDANCE_METHODS = ("orca", "avo", "none")
_LEADER_KEYS = {
    "static": {"start"},
    "line": {"start", "velocity"},
    "sine": {"start", "velocity", "amplitude", "period", "phase"},
    "circle": {"center", "radius", "period", "phase", "clockwise"},
    "helix": {"center", "radius", "period", "climb", "phase", "clockwise"},
    "waypoints": {"points", "speed", "loop"},
}
_LEADER_REQUIRED = {
    "static": set(),
    "line": {"velocity"},
    "sine": {"velocity", "amplitude", "period"},
    "circle": {"radius", "period"},
    "helix": {"radius", "period"},
    "waypoints": {"points", "speed"},
}


# --------------------------------------------------------------------------- specifications


@dataclass(frozen=True)
class AgentSpec:
    """Per-agent state and ORCA parameters (struct of arrays, ``n`` agents).

    Attributes
    ----------
    positions, velocities : ndarray, shape (n, 2), float64
        Initial positions (m) and velocities (m/s).
    radius, max_speed, neighbor_dist, time_horizon, time_horizon_obst : ndarray, shape (n,)
        RVO2's agent parameters (m, m/s, m, s, s).
    max_neighbors : ndarray, shape (n,), int64
    goals : ndarray, shape (n, 2), or None
        Goal positions (goal scenarios only).
    pref_speed : ndarray, shape (n,), or None
        Preferred speed toward the goal (m/s); ``None`` means ``max_speed``.
    pref_noise : float
        Magnitude bound (m/s) of a random perturbation added to every preferred velocity
        each step (RVO2's Blocks example uses 1e-4 to break symmetric deadlocks); 0 = none.
    max_accel : ndarray, shape (n,), or None
        Acceleration limits (m/s²); ``None`` = unbounded (the first-order behaviour).
    accel_interval : ndarray, shape (n,), or None
        AVO's acceleration intervals (s); ``None`` = the time step.
    goal_rule : str
        Goal scenarios: ``"arrive"`` (orcaform's rule, see ``simulation.goal_velocities``) or
        ``"circle"`` (RVO2's and AVO2's Circle.cc: unit direction, ``g`` itself within 1 m).
    """

    positions: np.ndarray
    velocities: np.ndarray
    radius: np.ndarray
    max_speed: np.ndarray
    neighbor_dist: np.ndarray
    max_neighbors: np.ndarray
    time_horizon: np.ndarray
    time_horizon_obst: np.ndarray
    goals: np.ndarray | None = None
    pref_speed: np.ndarray | None = None
    pref_noise: float = 0.0
    max_accel: np.ndarray | None = None
    accel_interval: np.ndarray | None = None
    goal_rule: str = "arrive"

    @property
    def n(self) -> int:
        """Number of agents."""
        return int(self.positions.shape[0])


@dataclass(frozen=True)
class GraphSpec:
    """Communication graph as written in the file (follower ids 1-based)."""

    edges: tuple[tuple[int, int], ...]
    directed: bool
    leader: tuple[int, ...]
    weights: tuple[float, ...]
    leader_weights: tuple[float, ...]


@dataclass(frozen=True)
class LeaderSpec:
    """Leader trajectory kind and its parameters (passed to ``orcaform.leader.make_leader``)."""

    trajectory: str
    params: Mapping[str, Any]


@dataclass(frozen=True)
class FormationSpec:
    """Offsets ``H`` (n, 2) from the leader, and the later changes ``[(time, H), ...]``;
    ``transitions[c]`` is the blend time (s) of change c (0 = instant).

    ``assignment`` is ``"fixed"`` (follower i takes slot i of every change, as the paper) or
    ``"optimal"`` (at each change the followers are assigned to the new slots so that the sum
    of squared distances is least; see :func:`orcaform.formation.optimal_assignment`)."""

    offsets: np.ndarray
    changes: tuple[tuple[float, np.ndarray], ...] = ()
    transitions: tuple[float, ...] = ()
    assignment: str = "fixed"


@dataclass(frozen=True)
class MetricsSpec:
    """Tolerances used by :func:`orcaform.metrics.compute_metrics` (see ``METRICS_DEFAULTS``)."""

    settle_tolerance: float = METRICS_DEFAULTS["settle_tolerance"]
    deadlock_distance: float = METRICS_DEFAULTS["deadlock_distance"]
    deadlock_speed: float = METRICS_DEFAULTS["deadlock_speed"]
    deadlock_time: float = METRICS_DEFAULTS["deadlock_time"]


@dataclass(frozen=True)
class Scenario:
    """A validated scenario.  Build one with :func:`load_scenario`.

    Attributes
    ----------
    name, description : str
    dt : float
        Time step (s).
    duration : float
        Simulated time (s); the run takes ``n_steps = ceil(duration / dt)`` steps.
    seed : int
        Seed of the run's ``numpy.random.Generator``.
    record_every : int
        Keep every k-th step in the result (row 0, the initial state, is always kept).
    agents : AgentSpec
    k1, k2 : float or None
        Formation gains (formation scenarios only).
    graph : GraphSpec or None
    leader : LeaderSpec or None
    formation : FormationSpec or None
    collision_avoidance : bool
        ``False`` gives pure formation control (``v_new = v_pref``).
    deadlock : str
        ``"resolve"`` (default: jams are detected and broken, :mod:`orcaform.deadlock`) or
        ``"off"`` (plain RVO2 behaviour).  Only acts when ``collision_avoidance`` is on.
    avoidance_method : str
        ``"orca"``, ``"avo"`` or ``"none"`` (``collision_avoidance`` is False exactly for
        ``"none"``).
    safety : bool
        ``[collision_avoidance] safety``: the no-overlap safety layer after the avoidance step
        (:mod:`orcaform.safety`; default True).  Only acts when ``collision_avoidance`` is on.
    obstacles : tuple of ndarray (k, 2)
        Obstacle polygons (counter-clockwise = solid); 2-D scenarios only (else empty).
    metrics : MetricsSpec
    source : str
        Where the scenario came from (file path or ``builtin:NAME``).
    raw : dict
        The validated TOML content after overrides (JSON-able), for provenance.
    solids : tuple of orcaform.solids.Sphere / Box
        The obstacles of a 3-D scenario (``center`` + ``radius`` or ``min`` + ``max``); empty
        in 2-D.
    """

    name: str
    description: str
    dt: float
    duration: float
    seed: int
    record_every: int
    agents: AgentSpec
    k1: float | None
    k2: float | None
    graph: GraphSpec | None
    leader: LeaderSpec | None
    formation: FormationSpec | None
    collision_avoidance: bool
    obstacles: tuple[np.ndarray, ...]
    metrics: MetricsSpec
    safety: bool = True
    deadlock: str = "resolve"
    source: str = "<dict>"
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)
    avoidance_method: str = "orca"
    solids: tuple[Any, ...] = ()

    @property
    def dim(self) -> int:
        """2 for a planar scenario, 3 when ``agents.positions`` are ``[x, y, z]`` points."""
        return int(self.agents.positions.shape[1])

    # ---------------------------------------------------------------- derived quantities
    @property
    def n_agents(self) -> int:
        """Number of agents (followers)."""
        return self.agents.n

    @property
    def n_steps(self) -> int:
        """Number of simulation steps, ``ceil(duration / dt)`` (tolerant to rounding)."""
        return max(1, math.ceil(self.duration / self.dt - 1e-9))

    @property
    def is_formation(self) -> bool:
        """True for formation scenarios, False for goal (pure ORCA) scenarios."""
        return self.formation is not None

    def change_steps(self) -> list[int]:
        """Step index at which each formation change takes effect.

        Change ``c`` at time ``t_c`` applies from the first step ``k`` with ``k dt >= t_c``
        (a tolerance of ``1e-9 dt`` absorbs rounding, so ``t_c = 100, dt = 0.05`` gives 2000).
        """
        if self.formation is None:
            return []
        return [math.ceil(t / self.dt - 1e-9) for t, _ in self.formation.changes]

    def topology(self) -> Any:
        """The communication graph as an ``orcaform.graph.Topology``."""
        if self.graph is None:
            raise ScenarioError(f"{self.source}: scenario has no [graph] table", key="graph")
        return _build_topology(self.graph, self.n_agents)

    def leader_trajectory(self) -> Any:
        """The leader as an ``orcaform.leader`` trajectory (``.state(t)``)."""
        if self.leader is None:
            raise ScenarioError(f"{self.source}: scenario has no [leader] table", key="leader")
        from .leader import make_leader

        return make_leader(self.leader.trajectory, **dict(self.leader.params))

    def schedule(self) -> Any:
        """The offsets and their changes as an ``orcaform.formation.FormationSchedule``."""
        if self.formation is None:
            raise ScenarioError(
                f"{self.source}: scenario has no [formation] table", key="formation"
            )
        from .formation import FormationSchedule

        return FormationSchedule(self.formation.offsets, changes=list(self.formation.changes))

    def obstacle_set(self) -> Any:
        """The obstacles as an ``orcaform.orca.Obstacles`` (``None`` when there are none)."""
        if not self.obstacles:
            return None
        from .orca import Obstacles

        return Obstacles([np.asarray(p) for p in self.obstacles])

    def with_overrides(self, overrides: Mapping[str, object]) -> Scenario:
        """A new scenario: this one's TOML content with dotted-key ``overrides`` applied."""
        raw = copy.deepcopy(dict(self.raw))
        _apply_overrides(raw, overrides, self.source)
        return scenario_from_dict(raw, source=self.source)


# --------------------------------------------------------------------------- loading


def list_scenarios() -> list[str]:
    """Names of the built-in scenarios, sorted (``orcaform list``)."""
    folder = resources.files("orcaform") / "scenarios"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def _builtin_text(name: str) -> str | None:
    res = resources.files("orcaform") / "scenarios" / f"{name}.toml"
    return res.read_text(encoding="utf-8") if res.is_file() else None


def load_scenario(
    name_or_path: str | Path,
    overrides: Mapping[str, object] | None = None,
    *,
    strict: bool = True,
) -> Scenario:
    """Load, override and validate a scenario.

    Parameters
    ----------
    name_or_path : str or path-like
        A built-in name (see :func:`list_scenarios`) or a path to a ``.toml`` file.  An
        existing file wins over a built-in of the same name.
    overrides : mapping of str to object, optional
        Dotted keys and values applied on top of the file before validation, e.g.
        ``{"dt": 0.02, "collision_avoidance.enabled": False}``.
    strict : bool
        True (default): require a spanning tree rooted at the leader and gains
        ``control.k1, control.k2 > 0``.  False skips exactly these two checks (any finite
        gain is accepted), for ``orcaform check``, which reports them as stability problems;
        every other check still applies.  Do not simulate a non-strict scenario.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Unknown name, unreadable or malformed file, unknown key, bad value.
    GraphError
        The graph has no spanning tree rooted at the leader (names the unreachable followers;
        only when ``strict``).
    """
    path = Path(name_or_path)
    if path.is_file():
        source = str(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"{source}: cannot read scenario file: {exc}") from None
    else:
        text = _builtin_text(str(name_or_path)) if path.suffix == "" else None
        if text is None:
            raise ScenarioError(
                f"unknown scenario {str(name_or_path)!r}: no such file and no built-in of that "
                f"name (built-ins: {', '.join(list_scenarios())})"
            )
        source = f"builtin:{name_or_path}"
    try:
        raw = _parse_toml(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: malformed TOML: {exc}") from None
    if "name" not in raw:
        raw["name"] = path.stem if path.is_file() else str(name_or_path)
    if overrides:
        _apply_overrides(raw, overrides, source)
    return scenario_from_dict(raw, source=source, strict=strict)


#: Parsed scenario texts (text -> TOML document), so that a sweep, which loads the same base
#: file for every run, parses it once per process: a deep copy costs 0.04 ms, the parse of
#: paper-1 0.3 ms.  Bounded: the oldest entry goes first.
_TOML_CACHE: dict[str, dict[str, Any]] = {}
_TOML_CACHE_SIZE = 16


def _parse_toml(text: str) -> dict[str, Any]:
    """``tomllib.loads(text)``, as a fresh copy of a cached parse."""
    raw = _TOML_CACHE.get(text)
    if raw is None:
        raw = tomllib.loads(text)
        if len(_TOML_CACHE) >= _TOML_CACHE_SIZE:
            _TOML_CACHE.pop(next(iter(_TOML_CACHE)), None)
        _TOML_CACHE[text] = raw
    return copy.deepcopy(raw)


def _apply_overrides(raw: dict, overrides: Mapping[str, object], source: str) -> None:
    for dotted, value in overrides.items():
        parts = str(dotted).split(".")
        node = raw
        for i, part in enumerate(parts[:-1]):
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ScenarioError(
                    f"{source}: override {dotted!r}: {'.'.join(parts[: i + 1])!r} is not a table",
                    key=str(dotted),
                )
            node = nxt
        node[parts[-1]] = value


# --------------------------------------------------------------------------- validation


class _Checker:
    """Value checks that raise ScenarioError naming source, key, value and expectation."""

    def __init__(self, source: str):
        self.source = source
        # 2 or 3 once agents.positions are read (their first point decides); every other
        # point-valued key must then agree
        self.dim: int | None = None

    def fail(self, key: str, value: Any, expected: str) -> ScenarioError:
        shown = repr(value)
        if len(shown) > 80:
            shown = shown[:77] + "..."
        return ScenarioError(f"{self.source}: {key} = {shown}: expected {expected}", key=key)

    def table(self, key: str, value: Any, allowed: set[str]) -> dict:
        if not isinstance(value, dict):
            raise self.fail(key, value, "a table")
        for k in value:
            if k not in allowed:
                where = f"{key}.{k}" if key else k
                raise ScenarioError(
                    f"{self.source}: unknown key {where!r} (allowed here: "
                    f"{', '.join(sorted(allowed))})",
                    key=where,
                )
        return value

    def number(
        self, key: str, value: Any, *, low: float | None = None, strict: bool = True,
        high: float | None = None,
    ) -> float:  # fmt: skip
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if ok:
            value_f = float(value)
            ok = math.isfinite(value_f)
            if ok and low is not None:
                ok = value_f > low if strict else value_f >= low
            if ok and high is not None:
                ok = value_f <= high
        if not ok:
            raise self.fail(key, value, _range_text("a finite number", low, strict, high))
        return value_f

    def integer(self, key: str, value: Any, *, low: int | None = None) -> int:
        if not isinstance(value, int) or isinstance(value, bool) or (
            low is not None and value < low
        ):
            what = "an integer" if low is None else f"an integer >= {low}"
            raise self.fail(key, value, what)
        return int(value)

    def boolean(self, key: str, value: Any) -> bool:
        if not isinstance(value, bool):
            raise self.fail(key, value, "true or false")
        return value

    def string(self, key: str, value: Any) -> str:
        if not isinstance(value, str):
            raise self.fail(key, value, "a string")
        return value

    def point(self, key: str, value: Any) -> np.ndarray:
        dim = self.dim
        ok = isinstance(value, list | tuple) and all(_is_finite_number(v) for v in value)
        if dim is None:
            if not ok or len(value) not in (2, 3):
                raise self.fail(key, value, "a point [x, y] or [x, y, z] of finite numbers")
        elif not ok or len(value) != dim:
            what = ("a point [x, y] of two finite numbers" if dim == 2
                    else "a point [x, y, z] of three finite numbers")  # fmt: skip
            if isinstance(value, list | tuple) and len(value) in (2, 3):
                pts = "[x, y]" if dim == 2 else "[x, y, z]"
                what += f" (a {dim}-D scenario: agents.positions are {pts})"
            raise self.fail(key, value, what)
        return np.array(value, dtype=np.float64)

    def points(self, key: str, value: Any, n: int | None = None, min_len: int = 1) -> np.ndarray:
        pt = "[x, y, z]" if self.dim == 3 else "[x, y]"
        what = (
            f"a list of {n} points {pt} (one per agent)"
            if n is not None
            else f"a list of at least {min_len} points {pt}"
        )
        if not isinstance(value, list | tuple):
            raise self.fail(key, value, what)
        if (n is not None and len(value) != n) or len(value) < min_len:
            raise self.fail(key, value, what + f", got {len(value)}")
        rows = []
        for i, p in enumerate(value):
            rows.append(self.point(f"{key}[{i}]", p))
            if self.dim is None:  # the first point of agents.positions decides
                self.dim = rows[0].size
        return np.array(rows, dtype=np.float64).reshape(len(value), self.dim or 2)

    def per_agent(
        self, key: str, value: Any, n: int, *, low: float | None = 0.0, strict: bool = True,
        integer: bool = False,
    ) -> np.ndarray:  # fmt: skip
        def one(k: str, v: Any) -> float:
            if integer:
                return float(self.integer(k, v, low=1))
            return self.number(k, v, low=low, strict=strict)

        if isinstance(value, list | tuple):
            if len(value) != n:
                raise self.fail(key, value, f"a scalar or a list of {n} values (one per agent)")
            arr = np.array([one(f"{key}[{i}]", v) for i, v in enumerate(value)])
        else:
            arr = np.full(n, one(key, value))
        return arr.astype(np.int64) if integer else arr.astype(np.float64)


def _is_finite_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _range_text(base: str, low: float | None, strict: bool, high: float | None) -> str:
    parts = []
    if low is not None:
        parts.append(f"{'>' if strict else '>='} {low:g}")
    if high is not None:
        parts.append(f"<= {high:g}")
    return base + (" " + " and ".join(parts) if parts else "")


def scenario_from_dict(
    raw: Mapping[str, Any], source: str = "<dict>", *, strict: bool = True
) -> Scenario:
    """Validate a scenario given as a (TOML-shaped) dict; see :func:`load_scenario` (also for
    ``strict``)."""
    c = _Checker(source)
    raw = copy.deepcopy(dict(raw))
    c.table("", raw, _TOP_KEYS)

    name = c.string("name", raw.get("name", "scenario"))
    description = c.string("description", raw.get("description", ""))
    for req in ("dt", "duration", "agents"):
        if req not in raw:
            raise ScenarioError(f"{source}: missing required key {req!r}", key=req)
    dt = c.number("dt", raw["dt"], low=0.0)
    duration = c.number("duration", raw["duration"], low=0.0)
    seed = c.integer("seed", raw.get("seed", 0), low=0)
    record_every = c.integer("record_every", raw.get("record_every", 1), low=1)

    agents = _agents(c, raw["agents"])
    n = agents.n

    has_formation = "formation" in raw
    formation_tables = [k for k in ("control", "graph", "leader", "formation") if k in raw]
    if agents.goals is not None and formation_tables:
        raise ScenarioError(
            f"{source}: agents.goals (a goal scenario) cannot be combined with "
            f"[{formation_tables[0]}] (a formation scenario); use one or the other",
            key="agents.goals",
        )
    if agents.goals is None:
        for req in ("control", "graph", "leader", "formation"):
            if req not in raw:
                raise ScenarioError(
                    f"{source}: missing table [{req}] (a formation scenario needs [control], "
                    f"[graph], [leader] and [formation]; a goal scenario needs agents.goals)",
                    key=req,
                )

    k1 = k2 = None
    graph = leader = formation = None
    if has_formation:
        ctl = c.table("control", raw["control"], {"k1", "k2"})
        for req in ("k1", "k2"):
            if req not in ctl:
                raise ScenarioError(f"{source}: missing required key 'control.{req}'", key=req)
        gain_low = 0.0 if strict else None  # non-strict: check reports gains <= 0 itself
        k1 = c.number("control.k1", ctl["k1"], low=gain_low)
        k2 = c.number("control.k2", ctl["k2"], low=gain_low)
        graph = _graph(c, raw["graph"], n)
        leader = _leader(c, raw["leader"])
        formation = _formation(c, raw["formation"], n)

    ca = c.table("collision_avoidance", raw.get("collision_avoidance", {}),
                 {"enabled", "method", "deadlock", "safety"})  # fmt: skip
    method = _avoidance_method(c, ca, agents, raw)
    enabled = method != "none"
    safety = c.boolean("collision_avoidance.safety", ca.get("safety", True))
    if c.dim == 3 and enabled and safety and agents.max_accel is not None:
        # The 3-D layer is first order (orcaform.safety3d); its second-order rule (brake
        # futures, docs/safety.md) is planar so far: refuse rather than drop |dV| <= a dt.
        raise ScenarioError(
            f"{source}: agents.max_accel in a 3-D run needs collision_avoidance.safety = "
            "false (the 3-D safety layer is first order only, docs/3d.md)",
            key="agents.max_accel")
    deadlock = ca.get("deadlock", "resolve")
    if deadlock not in DEADLOCK_MODES:
        raise c.fail("collision_avoidance.deadlock", deadlock,
                     " or ".join(repr(m) for m in DEADLOCK_MODES))  # fmt: skip

    if c.dim == 3:
        obstacles, solids = (), _solids(c, raw.get("obstacles", []))
    else:
        obstacles, solids = _obstacles(c, raw.get("obstacles", [])), ()
    mt = c.table("metrics", raw.get("metrics", {}), set(METRICS_DEFAULTS))
    metrics = MetricsSpec(
        **{
            k: c.number(f"metrics.{k}", mt.get(k, default), low=0.0)
            for k, default in METRICS_DEFAULTS.items()
        }
    )

    scenario = Scenario(
        name=name, description=description, dt=dt, duration=duration, seed=seed,
        record_every=record_every, agents=agents, k1=k1, k2=k2, graph=graph, leader=leader,
        formation=formation, collision_avoidance=enabled, obstacles=obstacles, metrics=metrics,
        safety=safety, deadlock=deadlock, source=source, raw=raw, avoidance_method=method,
        solids=solids,
    )  # fmt: skip
    if graph is not None:
        _check_graph(graph, n, source, require_spanning_tree=strict)
    if leader is not None:
        from .errors import InputError

        try:
            scenario.leader_trajectory()
        except InputError as exc:
            raise ScenarioError(f"{source}: leader: {exc}", key="leader") from None
    return scenario


def _agents(c: _Checker, value: Any) -> AgentSpec:
    a = c.table("agents", value, _AGENT_KEYS)
    if "positions" not in a:
        raise ScenarioError(f"{c.source}: missing required key 'agents.positions'",
                            key="agents.positions")  # fmt: skip
    pos = c.points("agents.positions", a["positions"])
    n = pos.shape[0]
    vel = (
        c.points("agents.velocities", a["velocities"], n)
        if "velocities" in a
        else np.zeros((n, c.dim or 2))
    )
    for req in ("radius", "max_speed", "neighbor_dist", "max_neighbors", "time_horizon",
                "time_horizon_obst"):  # fmt: skip
        if req not in a:
            raise ScenarioError(f"{c.source}: missing required key 'agents.{req}'",
                                key=f"agents.{req}")  # fmt: skip
    goals = c.points("agents.goals", a["goals"], n) if "goals" in a else None
    pref_speed = (
        c.per_agent("agents.pref_speed", a["pref_speed"], n) if "pref_speed" in a else None
    )
    if pref_speed is not None and goals is None:
        raise ScenarioError(f"{c.source}: agents.pref_speed needs agents.goals",
                            key="agents.pref_speed")  # fmt: skip
    return AgentSpec(
        positions=pos,
        velocities=vel,
        radius=c.per_agent("agents.radius", a["radius"], n),
        max_speed=c.per_agent("agents.max_speed", a["max_speed"], n),
        neighbor_dist=c.per_agent("agents.neighbor_dist", a["neighbor_dist"], n, strict=False),
        max_neighbors=c.per_agent("agents.max_neighbors", a["max_neighbors"], n, integer=True),
        time_horizon=c.per_agent("agents.time_horizon", a["time_horizon"], n),
        time_horizon_obst=c.per_agent("agents.time_horizon_obst", a["time_horizon_obst"], n),
        goals=goals,
        pref_speed=pref_speed,
        pref_noise=c.number("agents.pref_noise", a.get("pref_noise", 0.0), low=0.0,
                            strict=False),  # fmt: skip
        max_accel=(c.per_agent("agents.max_accel", a["max_accel"], n)
                   if "max_accel" in a else None),
        accel_interval=(c.per_agent("agents.accel_interval", a["accel_interval"], n)
                        if "accel_interval" in a else None),
        goal_rule=_goal_rule(c, a, goals),
    )


def _goal_rule(c: _Checker, a: dict, goals: np.ndarray | None) -> str:
    rule = a.get("goal_rule", "arrive")
    if rule not in ("arrive", "circle"):
        raise c.fail("agents.goal_rule", rule, "'arrive' or 'circle'")
    if "goal_rule" in a and goals is None:
        raise ScenarioError(f"{c.source}: agents.goal_rule needs agents.goals",
                            key="agents.goal_rule")
    return rule


def _avoidance_method(c: _Checker, ca: dict, agents: AgentSpec, raw: dict) -> str:
    """``collision_avoidance.method``, reconciled with the older ``enabled`` switch."""
    src = c.source
    if "method" in ca:
        method = ca["method"]
        if method not in AVOIDANCE_METHODS:
            raise c.fail("collision_avoidance.method", method,
                         " or ".join(repr(m) for m in AVOIDANCE_METHODS))
        if "enabled" in ca:
            enabled = c.boolean("collision_avoidance.enabled", ca["enabled"])
            if enabled != (method != "none"):
                raise ScenarioError(
                    f"{src}: collision_avoidance.enabled = {str(enabled).lower()} contradicts "
                    f"collision_avoidance.method = {method!r} ('none' is enabled = false); "
                    "give one of them", key="collision_avoidance.method")
    else:
        method = "orca" if c.boolean("collision_avoidance.enabled",
                                     ca.get("enabled", True)) else "none"
    if agents.accel_interval is not None and agents.max_accel is None:
        raise ScenarioError(f"{src}: agents.accel_interval needs agents.max_accel",
                            key="agents.accel_interval")
    if method == "avo":
        if c.dim == 3:
            raise ScenarioError(f"{src}: collision_avoidance.method = 'avo' is planar only "
                                "(AVO2 is 2-D); use 'orca' in 3-D",
                                key="collision_avoidance.method")
        if agents.max_accel is None:
            raise ScenarioError(f"{src}: collision_avoidance.method = 'avo' needs "
                                "agents.max_accel (m/s^2)", key="agents.max_accel")
        if raw.get("obstacles"):
            raise ScenarioError(f"{src}: collision_avoidance.method = 'avo' cannot be combined "
                                "with [[obstacles]] (AVO has none); use 'orca'",
                                key="collision_avoidance.method")
    return method


def avoidance_overrides(scenario: Scenario, enabled: bool) -> dict[str, object]:
    """Dotted-key overrides that switch ``scenario``'s avoidance off (``method = "none"``) or
    on (its method, or ``"orca"`` when it had none), without contradicting its file."""
    if not enabled:
        return {"collision_avoidance.enabled": False, "collision_avoidance.method": "none"}
    method = scenario.avoidance_method if scenario.avoidance_method != "none" else "orca"
    return {"collision_avoidance.enabled": True, "collision_avoidance.method": method}


def _follower_id(c: _Checker, key: str, value: Any, n: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= n:
        raise c.fail(key, value, f"a follower id between 1 and {n}")
    return int(value)


def _graph(c: _Checker, value: Any, n: int) -> GraphSpec:
    g = c.table("graph", value, {"edges", "directed", "leader", "weights", "leader_weights"})
    edges_raw = g.get("edges", [])
    if not isinstance(edges_raw, list):
        raise c.fail("graph.edges", edges_raw, "a list of [i, j] follower-id pairs")
    edges = []
    for k, e in enumerate(edges_raw):
        key = f"graph.edges[{k}]"
        if not isinstance(e, list | tuple) or len(e) != 2:
            raise c.fail(key, e, "a pair [i, j] of follower ids")
        i, j = (_follower_id(c, key, v, n) for v in e)
        if i == j:
            raise c.fail(key, e, "two different follower ids (no self-loops)")
        edges.append((i, j))
    directed = c.boolean("graph.directed", g.get("directed", False))
    if "leader" not in g:
        raise ScenarioError(f"{c.source}: missing required key 'graph.leader' (the followers "
                            "that receive the leader's state)", key="graph.leader")  # fmt: skip
    lead_raw = g["leader"]
    if not isinstance(lead_raw, list) or not lead_raw:
        raise c.fail("graph.leader", lead_raw, "a non-empty list of follower ids")
    leader = tuple(_follower_id(c, "graph.leader", v, n) for v in lead_raw)
    if len(set(leader)) != len(leader):
        raise c.fail("graph.leader", lead_raw, "follower ids without repeats")

    def weights(key: str, raw_w: Any, m: int, what: str) -> tuple[float, ...]:
        if isinstance(raw_w, list):
            if len(raw_w) != m:
                raise c.fail(key, raw_w, f"a positive number or a list of {m} ({what})")
            return tuple(c.number(f"{key}[{i}]", w, low=0.0) for i, w in enumerate(raw_w))
        return (c.number(key, raw_w, low=0.0),) * m

    return GraphSpec(
        edges=tuple(edges),
        directed=directed,
        leader=leader,
        weights=weights("graph.weights", g.get("weights", 1.0), len(edges), "one per edge"),
        leader_weights=weights("graph.leader_weights", g.get("leader_weights", 1.0),
                               len(leader), "one per graph.leader entry"),  # fmt: skip
    )


def _leader(c: _Checker, value: Any) -> LeaderSpec:
    t = c.table("leader", value, {"trajectory"} | set().union(*_LEADER_KEYS.values()))
    kind = t.get("trajectory")
    if kind not in _LEADER_KEYS:
        kinds = ", ".join(repr(k) for k in _LEADER_KEYS)
        raise c.fail("leader.trajectory", kind, f"one of {kinds}")
    allowed = _LEADER_KEYS[kind]
    for k in t:
        if k != "trajectory" and k not in allowed:
            raise ScenarioError(
                f"{c.source}: unknown key 'leader.{k}' for trajectory {kind!r} (allowed: "
                f"{', '.join(sorted(allowed))})",
                key=f"leader.{k}",
            )
    if kind == "helix" and c.dim != 3:
        raise c.fail("leader.trajectory", kind, "a planar kind in a 2-D scenario ('helix' climbs "
                     "in z: give agents.positions as [x, y, z] points)")
    for k in _LEADER_REQUIRED[kind]:
        if k not in t:
            raise ScenarioError(
                f"{c.source}: missing key 'leader.{k}' (trajectory {kind!r} needs "
                f"{', '.join(sorted(_LEADER_REQUIRED[kind]))})",
                key=f"leader.{k}",
            )
    params: dict[str, Any] = {}
    for k, v in t.items():
        key = f"leader.{k}"
        if k == "trajectory":
            continue
        if k in ("start", "center", "velocity"):
            params[k] = c.point(key, v)
        elif k == "points":
            params[k] = c.points(key, v, min_len=2 if kind == "waypoints" else 1)
        elif k in ("amplitude", "phase", "climb"):
            params[k] = c.number(key, v)
        elif k in ("clockwise", "loop"):
            params[k] = c.boolean(key, v)
        else:  # radius, period, speed
            params[k] = c.number(key, v, low=0.0)
    if c.dim == 3:  # omitted points default to the 3-D origin (the classes default to 2-D)
        for k in ("start", "center"):
            if k in allowed and k not in params:
                params[k] = np.zeros(3)
    return LeaderSpec(trajectory=kind, params=params)


def _formation(c: _Checker, value: Any, n: int) -> FormationSpec:
    # Changes after the end are allowed (they never happen): `--duration` may shorten a run.
    f = c.table("formation", value, {"offsets", "changes", "assignment"})
    assignment = f.get("assignment", "fixed")
    if assignment not in ASSIGNMENT_MODES:
        raise c.fail("formation.assignment", assignment,
                     " or ".join(repr(m) for m in ASSIGNMENT_MODES))  # fmt: skip
    if "offsets" not in f:
        raise ScenarioError(f"{c.source}: missing required key 'formation.offsets'",
                            key="formation.offsets")  # fmt: skip
    offsets = c.points("formation.offsets", f["offsets"], n)
    changes_raw = f.get("changes", [])
    if not isinstance(changes_raw, list):
        raise c.fail("formation.changes", changes_raw, "an array of tables [[formation.changes]]")
    changes = []
    transitions: list[float] = []
    last = 0.0
    for k, ch in enumerate(changes_raw):
        key = f"formation.changes[{k}]"
        ch = c.table(key, ch, {"time", "offsets", "transition"})
        for req in ("time", "offsets"):
            if req not in ch:
                raise ScenarioError(f"{c.source}: missing key '{key}.{req}'", key=f"{key}.{req}")
        t = c.number(f"{key}.time", ch["time"], low=last)
        if transitions and t < last + transitions[-1]:
            raise c.fail(f"{key}.time", ch["time"], f">= {last + transitions[-1]:g} (the "
                         f"previous change's transition ends then)")
        changes.append((t, c.points(f"{key}.offsets", ch["offsets"], n)))
        transitions.append(c.number(f"{key}.transition", ch.get("transition", 0.0), low=0.0,
                                    strict=False))
        last = t
    return FormationSpec(offsets=offsets, changes=tuple(changes),
                         transitions=tuple(transitions), assignment=assignment)


def _obstacles(c: _Checker, value: Any) -> tuple[np.ndarray, ...]:
    if not isinstance(value, list):
        raise c.fail("obstacles", value, "an array of tables [[obstacles]] with vertices")
    out = []
    for k, ob in enumerate(value):
        key = f"obstacles[{k}]"
        if isinstance(ob, dict) and {"center", "min", "max"} & set(ob):
            raise ScenarioError(
                f"{c.source}: {key}: spheres (center, radius) and boxes (min, max) are 3-D "
                "obstacles; this scenario is 2-D (agents.positions are [x, y]): give polygon "
                "vertices", key=key,
            )
        ob = c.table(key, ob, {"vertices"})
        if "vertices" not in ob:
            raise ScenarioError(f"{c.source}: missing key '{key}.vertices'",
                                key=f"{key}.vertices")  # fmt: skip
        pts = c.points(f"{key}.vertices", ob["vertices"], min_len=2)
        _check_polygon(pts, f"{key}.vertices", c.source)
        out.append(pts)
    return tuple(out)


def _solids(c: _Checker, value: Any) -> tuple[Any, ...]:
    """3-D ``[[obstacles]]``: ``center`` + ``radius`` (a sphere) or ``min`` + ``max`` (a box)."""
    from .solids import Box, Sphere

    if not isinstance(value, list):
        raise c.fail("obstacles", value, "an array of tables [[obstacles]] with center and "
                     "radius (a sphere) or min and max (a box)")
    out: list[Any] = []
    for k, ob in enumerate(value):
        key = f"obstacles[{k}]"
        ob = c.table(key, ob, {"center", "radius", "min", "max", "vertices"})
        if "vertices" in ob:
            raise ScenarioError(
                f"{c.source}: {key}.vertices: polygons are 2-D obstacles; this scenario is 3-D "
                "(agents.positions are [x, y, z]): give center and radius (a sphere) or min "
                "and max (a box)", key=f"{key}.vertices",
            )
        sphere, box = {"center", "radius"} & set(ob), {"min", "max"} & set(ob)
        if sphere and box:
            raise ScenarioError(
                f"{c.source}: {key}: either center and radius (a sphere) or min and max (a "
                f"box), not both (got {', '.join(sorted(ob))})", key=key,
            )
        need = ("center", "radius") if sphere else ("min", "max")
        for req in need:
            if req not in ob:
                raise ScenarioError(
                    f"{c.source}: missing key '{key}.{req}' (a "
                    f"{'sphere needs center and radius' if sphere else 'box needs min and max'})",
                    key=f"{key}.{req}",
                )
        if sphere:
            out.append(Sphere(c.point(f"{key}.center", ob["center"]),
                              c.number(f"{key}.radius", ob["radius"], low=0.0)))  # fmt: skip
        else:
            lo, hi = c.point(f"{key}.min", ob["min"]), c.point(f"{key}.max", ob["max"])
            if not np.all(lo < hi):
                raise c.fail(f"{key}.max", ob["max"], f"a corner above {key}.min = "
                             f"{lo.tolist()} in every coordinate")  # fmt: skip
            out.append(Box(lo, hi))
    return tuple(out)


def _check_polygon(pts: np.ndarray, key: str, source: str) -> None:
    """Reject a polygon ``Obstacles`` would reject, at load time and naming the key."""
    from .orca.obstacles import Obstacles

    try:
        Obstacles([pts])
    except InputError as exc:
        detail = str(exc).removeprefix("polygons[0]").lstrip(" :")
        raise ScenarioError(f"{source}: {key}: {detail}", key=key) from None


# --------------------------------------------------------------------------- graph


@functools.lru_cache(maxsize=64)
def _build_topology(spec: GraphSpec, n: int) -> Any:
    """The ``orcaform.graph.Topology`` of ``spec`` (leader gains from ``leader_weights``).

    Cached per (frozen) spec: a Topology hands out copies only, so sharing one is safe, and
    a sweep's runs, which share their graph, then build it (scipy matrices, reachability)
    once per process instead of twice per run.  A spec the graph rejects raises every time.
    """
    from .graph import Topology

    b = np.zeros(n)
    for i, w in zip(spec.leader, spec.leader_weights):
        b[i - 1] = w
    edges = np.array(spec.edges, dtype=np.int64).reshape(-1, 2)
    return Topology(n, edges, b, weights=np.array(spec.weights), directed=spec.directed)


def _check_graph(
    spec: GraphSpec, n: int, source: str, *, require_spanning_tree: bool = True
) -> None:
    """Build the topology once (its own checks, e.g. duplicate edges) and (unless told
    otherwise) require a spanning tree rooted at the leader, naming the followers it cannot
    reach."""
    try:
        topo = _build_topology(spec, n)
    except GraphError as exc:
        raise GraphError(f"{source}: graph: {exc}") from None
    if not require_spanning_tree:
        return
    missing = list(topo.unreachable())
    if missing:
        ids = ", ".join(str(i) for i in missing)
        raise GraphError(
            f"{source}: graph: follower{'s' if len(missing) > 1 else ''} {ids} cannot be reached "
            "from the leader (no spanning tree rooted at the leader); add edges from reachable "
            "followers or list them in graph.leader",
            unreachable=missing,
        )
