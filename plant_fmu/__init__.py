"""The robot plant as an FMI 2.0 Co-Simulation FMU (C source in src/, built by build.py).

``build_fmu(force=False) -> Path`` compiles (or reuses) ``build/DiffDriveRobot-<hash12>.fmu``;
``model_description_path(fmu_path=None) -> Path`` gives its modelDescription.xml.
"""

from __future__ import annotations

from typing import Any

__all__ = ["MODEL_IDENTIFIER", "build_fmu", "model_description_path"]


def __getattr__(name: str) -> Any:
    # Lazy, so that `python -m plant_fmu.build` does not import the module twice.
    if name in __all__:
        from plant_fmu import build

        return getattr(build, name)
    raise AttributeError(f"module 'plant_fmu' has no attribute {name!r}")
