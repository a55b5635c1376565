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


DATA_DIR = REPO_ROOT / "tests" / "data"
"""Reference outputs of the C++ libraries, copied into the repository (``rvo2/``, ``avo2/``,
``rvo2-3d/``, each with the README that describes its format and tolerances), so that the
suite needs nothing outside the clone."""


def _find_reference_dir(name: str = "rvo2") -> Path:
    path = DATA_DIR / name
    if not (path / "README.md").is_file():
        raise FileNotFoundError(f"reference data {name!r} missing: expected {path}/README.md")
    return path


@pytest.fixture(scope="session")
def rvo2_reference_dir() -> Path:
    return _find_reference_dir()


@pytest.fixture(scope="session")
def avo2_reference_dir() -> Path:
    return _find_reference_dir("avo2")


@pytest.fixture(scope="session")
def rvo2_3d_reference_dir() -> Path:
    return _find_reference_dir("rvo2-3d")
