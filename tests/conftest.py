"""Shared fixtures, and which tests run alone (`make test`: the rest in parallel first)."""

from pathlib import Path

import pytest

from plant_fmu import build_fmu


@pytest.fixture(scope="session")
def fmu_path() -> Path:
    """The plant FMU, built once per session (cached on disk across sessions)."""
    return build_fmu()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """A real-time test (the plugin's formation_realtime marker) runs alone, as the tests
    marked serial do: in parallel with others it would be skipped for the cores they take."""
    for item in items:
        if item.get_closest_marker("formation_realtime"):
            item.add_marker(pytest.mark.serial)
