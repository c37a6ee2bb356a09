"""Wire protocol: message types, codec and JSON Schemas (DESIGN.md).

Every message is a flat JSON object.  Python's json writes floats with repr(), so every
float round-trips exactly.  Decoding is strict: exactly the declared fields, an int step k,
finite numbers; anything else raises ProtocolError (the receiver drops and counts it).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar, TypeVar

_ENCODER = json.JSONEncoder(allow_nan=False, separators=(",", ":"))


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a finite number")


_DECODER = json.JSONDecoder(parse_constant=_reject_constant)
_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


class ProtocolError(ValueError):
    """A payload that is not a valid message of the expected type."""


M = TypeVar("M", bound="Message")


@dataclass(frozen=True, slots=True)
class Message:
    """Base of the step-stamped messages: k is the step, t = k·h the sim time [s]."""

    k: int
    t: float

    KIND: ClassVar[str] = ""
    DESCRIPTION: ClassVar[str] = ""

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        names = _FIELD_NAMES.get(cls)
        if names is None:
            names = _FIELD_NAMES[cls] = tuple(f.name for f in fields(cls))
        return names

    def encode(self) -> bytes:
        return _ENCODER.encode({name: getattr(self, name) for name in self.field_names()}).encode()

    @classmethod
    def decode(cls: type[M], payload: bytes) -> M:
        obj = _parse(payload, cls.__name__)
        names = cls.field_names()
        if len(obj) != len(names) or not all(name in obj for name in names):
            missing = sorted(set(names) - set(obj))
            extra = sorted(set(obj) - set(names))
            raise ProtocolError(f"{cls.__name__}: missing {missing}, unexpected {extra}")
        k = obj["k"]
        if type(k) is not int or k < 0:
            raise ProtocolError(f"{cls.__name__}: k must be a non-negative int, got {k!r}")
        values: dict[str, Any] = {"k": k}
        for name in names[1:]:
            v = obj[name]
            if type(v) not in (int, float) or not math.isfinite(v):
                raise ProtocolError(f"{cls.__name__}: {name} must be a finite number, got {v!r}")
            values[name] = float(v)
        return cls(**values)

    @classmethod
    def json_schema(cls) -> dict[str, Any]:
        props: dict[str, Any] = {"k": {"type": "integer", "minimum": 0, "description": "step"}}
        props["t"] = {"type": "number", "description": "simulation time [s]"}
        for name in cls.field_names()[2:]:
            props[name] = {"type": "number"}
        return {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": f"formation.{cls.__name__}",
            "description": cls.DESCRIPTION,
            "type": "object",
            "properties": props,
            "required": list(cls.field_names()),
            "additionalProperties": False,
        }


def _parse(payload: bytes, what: str) -> dict[str, Any]:
    try:
        obj = _DECODER.decode(payload.decode())
    except (ValueError, UnicodeDecodeError) as exc:
        raise ProtocolError(f"{what}: not JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"{what}: expected a JSON object")
    return obj


@dataclass(frozen=True, slots=True)
class State(Message):
    """Plant output of robot i at t_k: head position, heading, speeds, head velocity."""

    x: float
    y: float
    theta: float
    v: float
    omega: float
    vx: float
    vy: float

    KIND: ClassVar[str] = "state"
    DESCRIPTION: ClassVar[str] = "plant output at t_k (head point x, y; head velocity vx, vy)"


@dataclass(frozen=True, slots=True)
class Command(Message):
    """Agent i's command for [t_k, t_k + h): torques, applied u, surface s, estimate δ̂."""

    tau_l: float
    tau_r: float
    ux: float
    uy: float
    sx: float
    sy: float
    dhat_x: float
    dhat_y: float

    KIND: ClassVar[str] = "cmd"
    DESCRIPTION: ClassVar[str] = "wheel torques and the applied (saturated) u for [t_k, t_k+h)"


@dataclass(frozen=True, slots=True)
class Share(Message):
    """What agent i sends its out-neighbours after step k (used by them at step k+1)."""

    x: float
    y: float
    vx: float
    vy: float
    ux: float
    uy: float
    dux: float
    duy: float
    dhat_x: float
    dhat_y: float

    KIND: ClassVar[str] = "share"
    DESCRIPTION: ClassVar[str] = "neighbour information of step k, used at step k+1"


@dataclass(frozen=True, slots=True)
class Truth(Message):
    """From the plant, never sent to controllers: disturbance and head acceleration at t_k."""

    delta_x: float
    delta_y: float
    ax: float
    ay: float

    KIND: ClassVar[str] = "truth"
    DESCRIPTION: ClassVar[str] = "applied disturbance and head acceleration at t_k (plant truth)"


STEP_MESSAGES: tuple[type[Message], ...] = (State, Command, Share, Truth)


def diagnostics_schema() -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "formation.Diagnostics",
        "description": "wall-clock figures and faults; never part of the deterministic data",
        "type": "object",
        "properties": {
            "k": {"type": "integer"},
            "t": {"type": "number"},
            "kind": {"type": "string"},
        },
        "required": ["k", "t", "kind"],
    }


def encode_json(obj: dict[str, Any]) -> bytes:
    """Encode a free-form control-plane object (config, control, diagnostics)."""
    return _ENCODER.encode(obj).encode()


def decode_json(payload: bytes) -> dict[str, Any]:
    """Decode a control-plane object; raises ProtocolError when it is not a JSON object."""
    return _parse(payload, "message")
