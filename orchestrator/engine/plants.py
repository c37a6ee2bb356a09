"""The plants as the master sees them: an FMU instance behind its roles and its input profile.

`MappedPlant` turns the agent's command u (the head-point acceleration) into the FMU's two
inputs by the plant's input profile (docs/plants.md), each a function of u, the state the
agent was sent and the nominal robot (controllers.control.robot):
- `torque`: τ = (H M̃⁻¹ B̃)⁻¹ (u − ρ) (eqs. 6–9), the feedback linearisation;
- `acceleration`: u itself;
- `velocity`: v_cmd = v + Δt v̇, ω_cmd = ω + Δt ω̇ with ξ̇ = H⁻¹ (u − ρ).
It reads the state in role order (vx, vy derived from θ, v, ω when the FMU lacks them) and
the truth: δ when the FMU gives it, else a − u from its head acceleration (the lumped
disturbance of eq. 9 as the observer sees it), else NaN; a and u likewise NaN when unknown.
`PlantRecord` records the outputs a [plant] `record` lists, one channel per robot.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence

from controllers.comm.keys import agent_topic
from controllers.comm.messages import CDR_LE, State
from controllers.control.robot import (
    RobotParams,
    head_velocity,
    torques_from_accel,
    velocity_command,
)
from orchestrator.engine.taps import Ages
from orchestrator.recording.recorder import Recorder
from orchestrator.scenario.plant import TRUTH_PAIRS, PlantBinding
from plant_fmu.batch import PlantBatch
from plant_fmu.plant import Ports, RobotPlant

NAN = math.nan
NO_TORQUE = (0.0, 0.0)
RECORD_KIND = "plant"  # the topic of the recorded outputs: agent_topic(i, RECORD_KIND)


def ports_of(binding: PlantBinding) -> Ports:
    """The FMU variables of the per-step calls: the state, the profile's inputs, then the
    truth and the recorded outputs read in one call."""
    truth = tuple(binding.roles[r] for r in binding.truth_roles)
    return Ports(binding.state, binding.inputs, truth + binding.record)


class MappedPlant:
    """One robot's FMU in roles (the master's Plant)."""

    def __init__(self, fmu: RobotPlant, binding: PlantBinding, nominal: RobotParams) -> None:
        self.fmu = fmu
        self.instance_name = fmu.instance_name
        self.profile = binding.profile
        self.nominal = nominal
        self.derive_velocity = len(binding.state) == 5
        self.has_delta = binding.has(*TRUTH_PAIRS[0])
        self.has_accel = binding.has(*TRUTH_PAIRS[1])
        self.n_truth = len(binding.truth_roles)
        self.recorded: deque[list[float]] = deque()  # per step, read with the truth
        self.records = bool(binding.record)
        # the truth ports' values are delta_x, delta_y, ax, ay as they are (none to map)
        self.raw_truth = self.has_delta and self.has_accel and self.n_truth == 4
        self.raw_truth = self.raw_truth and not self.records
        self._u: tuple[float, float] | None = None  # the u the inputs come from (None: held)
        self.fmu.set_inputs(*NO_TORQUE)  # the neutral input until the first command

    def state_of(self, out: list[float]) -> list[float]:
        """x, y, theta, v, omega, vx, vy of the `state` ports' values `out`."""
        if self.derive_velocity:
            out += head_velocity(out[2], out[3], out[4], self.nominal.h)
        return out

    def command(self, ux: float, uy: float, state: State, over: float) -> tuple[float, float]:
        """Set the inputs that make the head acceleration u from `state` (the one the agent
        was sent), held for `over` seconds (the controller's period); the wheel torques
        applied (0, 0 for a profile that has none)."""
        self._u = (ux, uy)
        if self.profile == "torque":
            tau = torques_from_accel(ux, uy, state.theta, state.v, state.omega, self.nominal)
            self.fmu.set_inputs(*tau)
            return tau
        if self.profile == "acceleration":
            self.fmu.set_inputs(ux, uy)
        else:
            theta, v, omega, h = state.theta, state.v, state.omega, self.nominal.h
            self.fmu.set_inputs(*velocity_command(ux, uy, theta, v, omega, h, over))
        return NO_TORQUE

    def hold(self) -> None:
        """The neutral input (zero torque, acceleration or speed) for a lost agent."""
        self._u = None
        self.fmu.set_inputs(*NO_TORQUE)

    def truth_of(self, values: list[float]) -> list[float]:
        """delta_x, delta_y, ax, ay of the `truth` ports' values under the inputs set now
        (see the module docstring); the recorded outputs kept for PlantRecord."""
        if self.records:
            self.recorded.append(values[self.n_truth :])
        if self.has_delta and self.has_accel:
            return values[:4]
        n = self.n_truth  # the truth roles: delta_x, delta_y first, then ax, ay
        a = values[n - 2 : n] if self.has_accel else [NAN, NAN]
        if self.has_delta:
            return values[:2] + a
        u = self._u
        if self.has_accel and u is not None:
            return [a[0] - u[0], a[1] - u[1], *a]
        return [NAN, NAN, *a]

    def close(self) -> None:
        self.fmu.close()


class Plants(Mapping[int, MappedPlant]):
    """Every robot's plant (agent id → MappedPlant, in agent order) and their per-step calls
    made together (plant_fmu.batch): the master's phases read and step them all at once."""

    def __init__(self, plants: Mapping[int, MappedPlant]) -> None:
        self._plants = dict(plants)
        self._batch = PlantBatch([p.fmu for p in self._plants.values()])
        # per plant: what maps its ports' values (None: they are the roles' already)
        self._state_of = [p.state_of if p.derive_velocity else None for p in plants.values()]
        self._truth_of = [None if p.raw_truth else p.truth_of for p in plants.values()]

    def __getitem__(self, agent: int) -> MappedPlant:
        return self._plants[agent]

    def __iter__(self) -> Iterator[int]:
        return iter(self._plants)

    def __len__(self) -> int:
        return len(self._plants)

    def states(self) -> Iterator[tuple[int, list[float]]]:
        """(agent, x, y, theta, v, omega, vx, vy now) of every plant."""
        return self._mapped(self._batch.state_outputs(), self._state_of)

    def truths(self) -> Iterator[tuple[int, list[float]]]:
        """(agent, delta_x, delta_y, ax, ay under the inputs set now) of every plant."""
        return self._mapped(self._batch.truth_outputs(), self._truth_of)

    def _mapped(
        self, outputs: list[list[float]], maps: list[Callable[[list[float]], list[float]] | None]
    ) -> Iterator[tuple[int, list[float]]]:
        together = zip(self._plants, maps, outputs, strict=True)
        return ((i, values if f is None else f(values)) for i, f, values in together)

    def do_step(self, t: float, h: float) -> None:
        """doStep from t by h on every plant."""
        self._batch.do_step(t, h)


def record_schema(model: str, fields: Sequence[str], names: Sequence[str]) -> str:
    """The ros2msg definition of a robot's recorded outputs: k, t, then one float64 each."""
    lines = [f"# outputs of the plant FMU {model}, recorded at t_k under the step's inputs"]
    lines += ["int64 k  # step", "float64 t  # simulation time [s]"]
    lines += [f"float64 {f}  # FMU variable {n}" for f, n in zip(fields, names, strict=True)]
    return "\n".join(lines) + "\n"


class PlantRecord:
    """Records, at every step, the outputs that each robot's plant table lists in `record`
    (a step tap, after the recorder): one channel per robot, agent_topic(i, "plant"), with a
    schema per model and list of outputs."""

    def __init__(
        self,
        recorder: Recorder,
        plants: Mapping[int, MappedPlant],
        schemas: Mapping[int, tuple[str, str, int]],
        step: float,
    ) -> None:
        """`schemas`: agent → (schema name, ros2msg definition, number of outputs), for the
        agents whose outputs are recorded; `step`: h [s]."""
        self.recorder = recorder
        self.h = step
        self.channels: list[tuple[int, deque[list[float]], struct.Struct]] = []
        for i, (name, definition, n) in schemas.items():
            channel = recorder.add_channel(
                agent_topic(i, RECORD_KIND), name, "ros2msg", definition.encode(), "cdr"
            )
            self.channels.append((channel, plants[i].recorded, struct.Struct(f"<4sqd{n}d")))

    def step(self, k: int, log_time: int, groups: object, ages: Ages) -> None:
        t = k * self.h
        for channel, values, layout in self.channels:
            data = layout.pack(CDR_LE, k, t, *values.popleft())
            self.recorder.write_message(channel, log_time, data, k)
