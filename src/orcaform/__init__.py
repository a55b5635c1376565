"""orcaform: multi-agent formation control with ORCA collision avoidance.

The main names are importable from the package root; they are loaded on first use, so
``import orcaform`` stays light (no numba, matplotlib or scipy until needed)::

    from orcaform import Simulation, load_scenario, compute_metrics
    result = Simulation(load_scenario("paper-1")).run()
    print(compute_metrics(result)["min_clearance"])
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

from .errors import GraphError, InputError, OrcaformError, ScenarioError, StabilityError

#: public name -> module that defines it (imported lazily by ``__getattr__``)
_LAZY = {
    "Simulation": "simulation",
    "SimulationResult": "simulation",
    "run_scenario": "simulation",
    "Scenario": "scenario",
    "load_scenario": "scenario",
    "list_scenarios": "scenario",
    "compute_metrics": "metrics",
    "Topology": "graph",
    "paper_fig2": "graph",
    "ConsensusController": "formation",
    "FormationSchedule": "formation",
    "make_leader": "leader",
    "stability_report": "stability",
    "compute_velocities": "orca",
    "Obstacles": "orca",
    "write_viewer": "viewer",
}

__all__ = [
    "GraphError",
    "InputError",
    "OrcaformError",
    "ScenarioError",
    "StabilityError",
    "__version__",
    *sorted(_LAZY),
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'orcaform' has no attribute {name!r}")
    value = getattr(import_module(f".{module}", __name__), name)
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
