"""Expanding a sweep into its runs: the random draws of every run and its stable id.

:func:`plan_sweep` turns a :class:`~orcaform.sweep_spec.SweepSpec` into :class:`RunCase`
objects in plan order (grid index, then seed).  Every random quantity has its own stream,
seeded from the run seed and a stable hash of its name, so the draws depend on neither worker
count nor order.  :func:`validate_against_base` checks the sweep's keys against the base
scenario with one draw of each.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, ScenarioError
from .sweep_spec import (
    _POSITIONS_COLUMN,
    _POSITIONS_KEY,
    SweepSpec,
    _canonical,
    _digest,
    _stream_key,
)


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
