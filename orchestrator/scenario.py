"""Scenario files (TOML): load, apply `--set` overrides, validate, resolve defaults.

Every error names the file and the key (ScenarioError).  The resolved scenario is a plain
JSON-able dict; it is what the MCAP's `scenario` metadata records and what `agent_config` and
`plant_parameters` turn into each agent's and each plant's configuration.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controllers.agent import METHODS
from controllers.leader import make_reference
from controllers.robot import RobotParams
from controllers.topology import Topology, TopologyError

DISTURBANCE_KINDS = {"none": 0, "uniform": 1, "constant": 2, "sine": 3}
TRAJECTORIES = ("line", "circle", "waypoints")


class ScenarioError(ValueError):
    """A scenario file or override that cannot be used; the message names file and key."""


# ---- value checks: each returns the normalised value or raises ValueError with a reason ----


def _number(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"must be a finite number, got {v!r}")
    return float(v)


def positive(v: Any) -> float:
    x = _number(v)
    if x <= 0.0:
        raise ValueError(f"must be > 0, got {v!r}")
    return x


def non_negative(v: Any) -> float:
    x = _number(v)
    if x < 0.0:
        raise ValueError(f"must be >= 0, got {v!r}")
    return x


def number(v: Any) -> float:
    return _number(v)


def integer(minimum: int) -> Callable[[Any], int]:
    def check(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            raise ValueError(f"must be an integer >= {minimum}, got {v!r}")
        return v

    return check


def one_of(options: Iterable[str]) -> Callable[[Any], str]:
    options = tuple(options)

    def check(v: Any) -> str:
        if v not in options:
            raise ValueError(f"must be one of {', '.join(options)}; got {v!r}")
        return v

    return check


def boolean(v: Any) -> bool:
    if not isinstance(v, bool):
        raise ValueError(f"must be true or false, got {v!r}")
    return v


def text(v: Any) -> str:
    if not isinstance(v, str) or not v:
        raise ValueError(f"must be a non-empty string, got {v!r}")
    return v


def vector(length: int | None, item: Callable[[Any], float] = number) -> Callable[[Any], list]:
    def check(v: Any) -> list:
        if not isinstance(v, list) or (length is not None and len(v) != length):
            shape = f"{length} numbers" if length else "a list of numbers"
            raise ValueError(f"must be {shape}, got {v!r}")
        return [item(x) for x in v]

    return check


def point_list(v: Any) -> list:
    if not isinstance(v, list) or len(v) < 2:
        raise ValueError(f"must be a list of at least 2 [x, y] points, got {v!r}")
    return [vector(2)(p) for p in v]


def matrix(v: Any) -> list:
    if not isinstance(v, list) or not all(isinstance(row, list) for row in v):
        raise ValueError(f"must be a list of rows, got {v!r}")
    return [[_number(x) for x in row] for row in v]


@dataclass(frozen=True)
class Key:
    """A leaf of the scenario schema: its check and default (REQUIRED: no default)."""

    check: Callable[[Any], Any]
    default: Any = None
    required: bool = False


def _robot_table(required: bool) -> dict[str, Key]:
    defaults = RobotParams()
    return {
        name: Key(positive, None if not required else getattr(defaults, name))
        for name in ("l", "h", "r", "m_b", "m_w", "I_b", "I_w")
    }


SCHEMA: dict[str, Any] = {
    "name": Key(text),
    "simulation": {
        "step": Key(positive, 0.001),
        "duration": Key(positive, 20.0),
        "seed": Key(integer(0), 1),
        "substeps": Key(integer(1), 4),
    },
    "robot": _robot_table(required=True),
    "disturbance": {
        "kind": Key(one_of(DISTURBANCE_KINDS), "none"),
        "amplitude": Key(vector(2, non_negative), [0.0, 0.0]),
        "period": Key(positive),  # default: the step
        "phase": Key(number, 0.0),
        "on_leader": Key(boolean, False),
    },
    "topology": {
        "leader": Key(integer(0), required=True),
        "adjacency": Key(matrix, required=True),
    },
    "controller": {
        "method": Key(one_of(METHODS), "smc_ndo"),
        "c": Key(positive, 9.0),
        "rho": Key(positive, 1.0),
        "u_max": Key(positive, 0.5),
        "ndo_gain": Key(vector(2), [0.0, 6.0]),
        "smc_ndo": {
            "kappa": Key(positive, 0.4),
            # true: the paper's surface (21) s = ė + c e + δ̂, which holds e at −δ̂/c;
            # false: s = ė + c e (our variant), which takes e to 0 under a constant δ
            "dhat_in_surface": Key(boolean, True),
        },
        "smc": {"kappa": Key(positive, 1.1)},
        "afsmc": {
            "centers": Key(vector(None), [-1.0, -0.5, 0.0, 0.5, 1.0]),
            "width": Key(positive, 0.3),
            "gamma": Key(positive, 50.0),
            "theta_max": Key(positive, 2.0),
        },
    },
    "leader": {
        "trajectory": Key(one_of(TRAJECTORIES), "line"),
        "start": Key(vector(2)),
        "velocity": Key(vector(2)),
        "center": Key(vector(2)),
        "radius": Key(positive),
        "angular_speed": Key(number),
        "phase": Key(number, 0.0),
        "points": Key(point_list),
        "speed": Key(positive),
        "kp": Key(positive, 4.0),
        "kv": Key(positive, 4.0),
    },
}

AGENT_SCHEMA: dict[str, Any] = {
    "id": Key(integer(0), required=True),
    "position": Key(vector(2), required=True),
    "offset": Key(vector(2), [0.0, 0.0]),
    "heading": Key(number),  # default: 0, the leader: its reference's direction
    "speed": Key(number),  # default: 0, the leader: its reference's speed
    "plant": _robot_table(required=False),  # plant parameters that differ from [robot]
}

TRAJECTORY_KEYS = {
    "line": ("start", "velocity"),
    "circle": ("center", "radius", "angular_speed"),
    "waypoints": ("points", "speed"),
}


def _resolve_table(
    raw: Mapping[str, Any], schema: Mapping[str, Any], source: str, prefix: str = ""
) -> dict:
    """Check `raw` against `schema` (keys dotted from `prefix`) and fill defaults."""
    if not isinstance(raw, Mapping):
        raise ScenarioError(f"{source}: {prefix or 'scenario'}: must be a table, got {raw!r}")
    unknown = sorted(set(raw) - set(schema))
    if unknown:
        raise ScenarioError(
            f"{source}: {prefix}{unknown[0]}: unknown key (known here: {', '.join(sorted(schema))})"
        )
    out: dict[str, Any] = {}
    for name, spec in schema.items():
        key = f"{prefix}{name}"
        if isinstance(spec, dict):
            out[name] = _resolve_table(raw.get(name, {}), spec, source, f"{key}.")
        elif name in raw:
            try:
                out[name] = spec.check(raw[name])
            except ValueError as exc:
                raise ScenarioError(f"{source}: {key}: {exc}") from None
        elif spec.required:
            raise ScenarioError(f"{source}: {key}: missing (required)")
        elif spec.default is not None:
            out[name] = copy.deepcopy(spec.default)
    return out


def parse_override(item: str) -> tuple[list[str], Any]:
    """`a.b.c=value` → (["a", "b", "c"], value); the value is read as TOML, else as a string."""
    if "=" not in item:
        raise ScenarioError(f"--set {item!r}: expected key=value")
    key, text_value = item.split("=", 1)
    path = key.strip().split(".")
    if not all(path):
        raise ScenarioError(f"--set {item!r}: empty part in key {key!r}")
    try:
        value = tomllib.loads(f"v = {text_value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text_value.strip()
    return path, value


def apply_override(raw: dict, path: list[str], value: Any, source: str) -> None:
    """Set raw[path] = value; list items are addressed by index (agents.0.position)."""
    node: Any = raw
    for i, part in enumerate(path[:-1]):
        if isinstance(node, list):
            node = node[_index(part, node, path, source)]
        else:
            node = node.setdefault(part, {})
        if not isinstance(node, dict | list):
            raise ScenarioError(f"{source}: {'.'.join(path[: i + 1])} is not a table")
    last = path[-1]
    if isinstance(node, list):
        node[_index(last, node, path, source)] = value
    else:
        node[last] = value


def _index(part: str, node: list, path: list[str], source: str) -> int:
    if not part.isdigit() or int(part) >= len(node):
        raise ScenarioError(
            f"{source}: {'.'.join(path)}: {part!r} is not an index below {len(node)}"
        )
    return int(part)


def load_scenario(path: str | Path, overrides: Iterable[str] = ()) -> dict[str, Any]:
    """Read, override, validate and resolve a scenario file."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    for item in overrides:
        keys, value = parse_override(item)
        apply_override(raw, keys, value, f"{path} (--set {item})")
    raw.setdefault("name", path.stem)
    return resolve(raw, str(path))


def resolve(raw: Mapping[str, Any], source: str) -> dict[str, Any]:
    """Validate a raw scenario mapping and fill in every default."""
    raw = dict(raw)
    agents_raw = raw.pop("agents", None)
    out = _resolve_table(raw, SCHEMA, source)
    if not isinstance(agents_raw, list) or len(agents_raw) < 2:
        raise ScenarioError(f"{source}: agents: need a list of at least 2 [[agents]] tables")
    out["agents"] = [
        _resolve_table(a, AGENT_SCHEMA, source, f"agents.{n}.") for n, a in enumerate(agents_raw)
    ]
    _check_consistency(out, source)
    return out


def _check_consistency(sc: dict[str, Any], source: str) -> None:
    try:
        topology_of(sc)
    except TopologyError as exc:
        raise ScenarioError(f"{source}: topology: {exc}") from None
    step = sc["simulation"]["step"]
    if sc["simulation"]["duration"] < step:
        raise ScenarioError(f"{source}: simulation.duration: shorter than one step ({step} s)")
    sc["disturbance"].setdefault("period", step)
    leader = sc["leader"]
    for key in TRAJECTORY_KEYS[leader["trajectory"]]:
        if key not in leader:
            raise ScenarioError(
                f"{source}: leader.{key}: missing (required by trajectory = "
                f"{leader['trajectory']!r})"
            )
    try:
        RobotParams(**sc["robot"]).validate()
        for a in sc["agents"]:
            RobotParams(**{**sc["robot"], **a["plant"]}).validate()
    except ValueError as exc:
        raise ScenarioError(f"{source}: robot: {exc}") from None
    if not sc["controller"]["ndo_gain"][1] > 0.0:
        raise ScenarioError(f"{source}: controller.ndo_gain: λ = 𝕃[1] must be > 0 (eq. 16)")
    if len(sc["controller"]["afsmc"]["centers"]) < 2:
        raise ScenarioError(f"{source}: controller.afsmc.centers: need at least 2 centres")


def topology_of(sc: Mapping[str, Any]) -> Topology:
    ids = [a["id"] for a in sc["agents"]]
    return Topology.from_adjacency(sc["topology"]["adjacency"], sc["topology"]["leader"], ids)


def steps_of(sc: Mapping[str, Any]) -> int:
    """Number of plant steps: the log holds k = 0 … steps."""
    return round(sc["simulation"]["duration"] / sc["simulation"]["step"])


def _agent(sc: Mapping[str, Any], agent: int) -> Mapping[str, Any]:
    for a in sc["agents"]:
        if a["id"] == agent:
            return a
    raise KeyError(f"no agent {agent} in the scenario")


def agent_config(sc: Mapping[str, Any], agent: int) -> dict[str, Any]:
    """The JSON-able configuration controllers.agent.make_agent builds agent `agent` from."""
    topo = topology_of(sc)
    ctl = sc["controller"]
    me = _agent(sc, agent)
    config: dict[str, Any] = {
        "id": agent,
        "role": "leader" if agent == topo.leader else "follower",
        "step": sc["simulation"]["step"],
        "steps": steps_of(sc),
        "robot": dict(sc["robot"]),
        "u_max": ctl["u_max"],
    }
    if agent == topo.leader:
        config["leader"] = dict(sc["leader"])
        return config
    config.update(
        method=ctl["method"],
        c=ctl["c"],
        rho=ctl["rho"],
        ndo_gain=list(ctl["ndo_gain"]),
        afsmc=dict(ctl["afsmc"]),
        kappa=ctl[ctl["method"]].get("kappa", 0.0),
        dhat_in_surface=ctl["smc_ndo"]["dhat_in_surface"],
        neighbours=[
            {
                "id": j,
                "offset": [me["offset"][a] - _agent(sc, j)["offset"][a] for a in range(2)],
            }
            for j in topo.in_neighbours(agent)
        ],
    )
    return config


def initial_motion(sc: Mapping[str, Any], agent: int) -> tuple[float, float]:
    """(heading, speed) at t = 0; the leader defaults to its reference's direction and speed."""
    me = _agent(sc, agent)
    heading, speed = 0.0, 0.0
    if agent == sc["topology"]["leader"]:
        vx, vy = make_reference(sc["leader"]).at(0.0).vel
        if vx or vy:
            heading, speed = math.atan2(vy, vx), math.hypot(vx, vy)
    return me.get("heading", heading), me.get("speed", speed)


def plant_parameters(sc: Mapping[str, Any], agent: int) -> dict[str, float | int]:
    """FMU start values of agent `agent`'s plant."""
    me = _agent(sc, agent)
    dist = sc["disturbance"]
    disturbed = agent != sc["topology"]["leader"] or dist["on_leader"]
    heading, speed = initial_motion(sc, agent)
    params: dict[str, float | int] = {**sc["robot"], **me["plant"]}
    params.update(
        x0=me["position"][0],
        y0=me["position"][1],
        theta0=heading,
        v0=speed,
        omega0=0.0,
        dist_kind=DISTURBANCE_KINDS[dist["kind"]] if disturbed else 0,
        amp_x=dist["amplitude"][0],
        amp_y=dist["amplitude"][1],
        dist_period=dist["period"],
        dist_phase=dist["phase"],
        dist_seed=(sc["simulation"]["seed"] * 1009 + agent) % 2**31,
        substeps=sc["simulation"]["substeps"],
    )
    return params
