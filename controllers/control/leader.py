"""Leader tracking of a reference trajectory (paper Section III: "a developed technology").

The leader is nominal (δ_N = 0) and follows its reference with a PD law on the head point,
u_N = a_ref + k_v (v_ref − v) + k_p (p_ref − p), saturated like the followers' u.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

Vec = tuple[float, float]


@dataclass(frozen=True)
class ReferencePoint:
    pos: Vec
    vel: Vec
    acc: Vec


@dataclass(frozen=True)
class LineReference:
    """p(t) = start + velocity·t (the paper's straight line)."""

    start: Vec
    velocity: Vec

    KIND: ClassVar[str] = "line"

    def at(self, t: float) -> ReferencePoint:
        (x0, y0), (vx, vy) = self.start, self.velocity
        return ReferencePoint((x0 + vx * t, y0 + vy * t), (vx, vy), (0.0, 0.0))


@dataclass(frozen=True)
class CircleReference:
    """p(t) = center + radius·(cos φ, sin φ), φ = phase + ω t (ω > 0: counter-clockwise)."""

    center: Vec
    radius: float
    angular_speed: float
    phase: float = 0.0

    KIND: ClassVar[str] = "circle"

    def at(self, t: float) -> ReferencePoint:
        phi = self.phase + self.angular_speed * t
        c, s = math.cos(phi), math.sin(phi)
        r, w = self.radius, self.angular_speed
        cx, cy = self.center
        return ReferencePoint(
            (cx + r * c, cy + r * s), (-r * w * s, r * w * c), (-r * w * w * c, -r * w * w * s)
        )


@dataclass(frozen=True)
class WaypointReference:
    """A polyline through `points` at constant `speed`; it stops at the last point."""

    points: tuple[Vec, ...]
    speed: float

    KIND: ClassVar[str] = "waypoints"

    def __post_init__(self) -> None:
        if len(self.points) < 2:
            raise ValueError("a waypoint trajectory needs at least 2 points")
        if not self.speed > 0.0:
            raise ValueError(f"waypoint speed must be positive, got {self.speed}")
        for a, b in zip(self.points, self.points[1:], strict=False):
            if a == b:
                raise ValueError(f"waypoints must differ from their successor, got {a} twice")

    def at(self, t: float) -> ReferencePoint:
        travelled = self.speed * max(t, 0.0)
        for (x0, y0), (x1, y1) in zip(self.points, self.points[1:], strict=False):
            length = math.hypot(x1 - x0, y1 - y0)
            if travelled <= length:
                ux, uy = (x1 - x0) / length, (y1 - y0) / length
                pos = (x0 + ux * travelled, y0 + uy * travelled)
                return ReferencePoint(pos, (self.speed * ux, self.speed * uy), (0.0, 0.0))
            travelled -= length
        return ReferencePoint(self.points[-1], (0.0, 0.0), (0.0, 0.0))


Reference = LineReference | CircleReference | WaypointReference


def make_reference(spec: dict[str, Any]) -> Reference:
    """Build a reference from a table like the scenario's `[leader]` (key `trajectory`)."""
    kind = spec["trajectory"]
    if kind == "line":
        return LineReference(_vec(spec["start"]), _vec(spec["velocity"]))
    if kind == "circle":
        return CircleReference(
            _vec(spec["center"]),
            float(spec["radius"]),
            float(spec["angular_speed"]),
            float(spec.get("phase", 0.0)),
        )
    if kind == "waypoints":
        return WaypointReference(tuple(_vec(p) for p in spec["points"]), float(spec["speed"]))
    raise ValueError(f"unknown leader trajectory {kind!r}")


def reference_table(ref: Reference) -> dict[str, Any]:
    """The table `make_reference` builds `ref` from (JSON-able)."""
    return {"trajectory": ref.KIND, **asdict(ref)}


def _vec(v: Any) -> Vec:
    x, y = v
    return (float(x), float(y))


def tracking_accel(
    ref: ReferencePoint, pos: Sequence[float], vel: Sequence[float], kp: float, kv: float
) -> Vec:
    """PD tracking with acceleration feed-forward (before saturation)."""
    return tuple(  # type: ignore[return-value]
        ref.acc[a] + kv * (ref.vel[a] - vel[a]) + kp * (ref.pos[a] - pos[a]) for a in range(2)
    )
