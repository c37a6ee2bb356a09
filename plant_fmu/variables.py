"""Placeholder until the variable table moves here (helper branch fmu-split)."""

from plant_fmu.build import VARIABLES

ROBOT_PARAMETERS = ("l", "h", "r", "m_b", "m_w", "I_b", "I_w")


def robot_defaults() -> dict[str, float]:
    return {v.name: float(v.start) for v in VARIABLES if v.name in ROBOT_PARAMETERS}
