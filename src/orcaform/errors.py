"""Domain exceptions.  Every user mistake raises one of these, with a message that names the
argument or key, the value given and what was expected."""

from __future__ import annotations


class OrcaformError(Exception):
    """Base class of every error orcaform raises on purpose."""


class InputError(OrcaformError, ValueError):
    """A function argument has the wrong shape, type or value."""


class ScenarioError(InputError):
    """A scenario or sweep file is malformed; ``key`` names the offending key (dotted)."""

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.key = key


class GraphError(InputError):
    """The communication graph is unusable, e.g. no spanning tree rooted at the leader.

    ``unreachable`` lists the follower ids (1-based) the leader cannot reach."""

    def __init__(self, message: str, unreachable: list[int] | None = None):
        super().__init__(message)
        self.unreachable = list(unreachable or [])


class StabilityError(InputError):
    """Gains or time step for which the formation law is not stable."""
