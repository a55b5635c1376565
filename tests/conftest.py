"""Shared test configuration."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

# Deterministic property tests in CI: the same examples every run, no flaky deadlines
# (numba compiles on first call).
settings.register_profile(
    "ci",
    derandomize=True,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

REPO_ROOT = Path(__file__).resolve().parents[1]


def _find_reference_dir() -> Path:
    env = os.environ.get("ORCAFORM_RVO2_REFERENCE")
    candidates = [Path(env)] if env else []
    candidates += [
        REPO_ROOT.parent / "shared" / "reference" / "rvo2",
        REPO_ROOT / "shared" / "reference" / "rvo2",
    ]
    for c in candidates:
        if (c / "README.md").is_file():
            return c
    raise FileNotFoundError(
        "RVO2 reference data not found; looked in "
        + ", ".join(str(c) for c in candidates)
        + " (set ORCAFORM_RVO2_REFERENCE to the folder holding NAME.json / NAME.csv.gz)"
    )


@pytest.fixture(scope="session")
def rvo2_reference_dir() -> Path:
    return _find_reference_dir()
