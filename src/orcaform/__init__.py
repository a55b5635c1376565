"""orcaform: multi-agent formation control with ORCA collision avoidance."""

from __future__ import annotations

__version__ = "0.1.0"

from .errors import GraphError, InputError, OrcaformError, ScenarioError, StabilityError

__all__ = [
    "GraphError",
    "InputError",
    "OrcaformError",
    "ScenarioError",
    "StabilityError",
    "__version__",
]
