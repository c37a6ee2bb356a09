"""Shared fixtures."""

from pathlib import Path

import pytest

from plant_fmu import build_fmu


@pytest.fixture(scope="session")
def fmu_path() -> Path:
    """The plant FMU, built once per session (cached on disk across sessions)."""
    return build_fmu()
