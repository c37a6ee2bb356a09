"""The master algorithm: steps the plant FMUs in lockstep with the agents on the bus.

Step k (t_k = k·h):
  1. read every plant's outputs, publish `agent/<i>/state` {k, …};
  2. barrier: wait for `cmd` and `share` of step k from every agent;
  3. set each plant's torques, read the truth outputs (δ and head acceleration);
  4. record state, cmd, share, truth of step k, each group in agent order;
  5. fmi2DoStep(t_k, h) on every plant.
The recorded data depend only on the step-indexed messages, never on arrival order.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from controllers.bus import Bus
from controllers.protocol import (
    Command,
    Keys,
    ProtocolError,
    Share,
    State,
    Truth,
    decode_json,
    encode_json,
)
from orchestrator.recorder import Recorder, sim_time_ns
from orchestrator.scenario import steps_of


class Plant(Protocol):
    def outputs(self) -> dict[str, float]: ...
    def set_torques(self, tau_l: float, tau_r: float) -> None: ...
    def do_step(self, t: float, h: float) -> None: ...


class RunFault(RuntimeError):
    """The run cannot go on: a step timed out or an agent vanished.  Names agent and step."""

    def __init__(self, message: str, step: int, agents: tuple[int, ...]) -> None:
        super().__init__(message)
        self.step = step
        self.agents = agents


@dataclass
class RunSummary:
    steps: int = 0
    wall_time: float = 0.0
    max_abs_u: dict[int, float] = field(default_factory=dict)
    final_slot_error: dict[int, float] = field(default_factory=dict)
    dropped: int = 0
    wait_time: float = 0.0  # wall time the master spent blocked on the agents
    agent_reports: dict[int, dict[str, Any]] = field(default_factory=dict)

    @property
    def wall_per_step_ms(self) -> float:
        return 1e3 * self.wall_time / max(self.steps, 1)


class Master:
    """Lockstep master over any Bus; `step_timeout` bounds the wait for one step's inputs."""

    def __init__(
        self,
        scenario: Mapping[str, Any],
        keys: Keys,
        bus: Bus,
        plants: Mapping[int, Plant],
        recorder: Recorder | None,
        step_timeout: float = 5.0,
    ) -> None:
        self.scenario = scenario
        self.keys = keys
        self.bus = bus
        self.plants = plants
        self.recorder = recorder
        self.step_timeout = step_timeout
        self.ids = [a["id"] for a in scenario["agents"]]
        self.h = float(scenario["simulation"]["step"])
        self.last_step = steps_of(scenario)
        self.leader = scenario["topology"]["leader"]
        self.offsets = {a["id"]: a["offset"] for a in scenario["agents"]}
        self.summary = RunSummary(max_abs_u={i: 0.0 for i in self.ids})
        self.alive: set[int] = set()
        self.lost: set[int] = set()
        self._inbox: dict[tuple[type, int], dict[int, tuple[Any, bytes]]] = {
            (kind, i): {} for kind in (Command, Share) for i in self.ids
        }
        for i in self.ids:
            for kind in (Command, Share):
                bus.subscribe(keys.agent(i, kind.KIND), self._receiver(kind, i))
            bus.subscribe(keys.agent(i, "diagnostics"), self._on_agent_report)
        bus.watch_alive(keys.alive("agent/*"), self._on_alive)

    def _receiver(self, kind: type, agent: int) -> Callable[[str, bytes], None]:
        store = self._inbox[(kind, agent)]

        def receive(key: str, payload: bytes) -> None:
            try:
                msg = kind.decode(payload)
            except ProtocolError:
                self.summary.dropped += 1
                return
            if msg.k in store or msg.k > self.last_step:
                self.summary.dropped += 1
                return
            store[msg.k] = (msg, payload)

        return receive

    def _on_agent_report(self, key: str, payload: bytes) -> None:
        """An agent's own diagnostics (CPU time, dropped inputs), recorded as it came."""
        try:
            report = decode_json(payload)
            agent, k = int(key.split("/")[-2]), int(report["k"])
        except (ProtocolError, KeyError, TypeError, ValueError):
            self.summary.dropped += 1
            return
        self.summary.agent_reports[agent] = report
        if self.recorder is not None:
            self.recorder.write(key, sim_time_ns(k, self.h), payload)

    def collect_agent_reports(self, timeout: float) -> None:
        """Wait up to `timeout` s for every agent's end-of-run report (processes only)."""
        deadline = time.monotonic() + timeout
        while set(self.ids) - set(self.summary.agent_reports) and time.monotonic() < deadline:
            self.bus.pump(0.05)

    def _on_alive(self, key: str, alive: bool) -> None:
        try:
            agent = int(key.rsplit("/", 1)[-1])
        except ValueError:
            return
        (self.alive if alive else self.lost).add(agent)

    def _missing(self, k: int) -> list[int]:
        return sorted(
            {i for (kind, i), store in self._inbox.items() if k not in store and i in self.ids}
        )

    def _wait_step(self, k: int) -> None:
        started = time.monotonic()
        try:
            self._wait_inputs(k, started + self.step_timeout)
        finally:
            self.summary.wait_time += time.monotonic() - started

    def _wait_inputs(self, k: int, deadline: float) -> None:
        while missing := self._missing(k):
            if self.lost & set(missing):
                gone = tuple(sorted(self.lost & set(missing)))
                raise RunFault(
                    f"agent(s) {list(gone)} vanished (liveliness lost) at step {k}", k, gone
                )
            remaining = deadline - time.monotonic()
            if remaining <= 0.0 or (self.bus.pump(min(remaining, 0.2)) == 0 and self.bus.local):
                raise RunFault(
                    f"step {k} (t = {k * self.h:.6g} s): no command from agent(s) {missing} "
                    f"within {self.step_timeout:g} s",
                    k,
                    tuple(missing),
                )

    def _publish_states(self, k: int, t: float) -> dict[int, bytes]:
        states = {}
        self._last_outputs = {i: self.plants[i].outputs() for i in self.ids}
        for i, o in self._last_outputs.items():
            payload = State(
                k, t, o["x"], o["y"], o["theta"], o["v"], o["omega"], o["vx"], o["vy"]
            ).encode()
            self.bus.publish(self.keys.agent(i, State.KIND), payload)
            states[i] = payload
        return states

    def _apply(
        self, k: int, t: float
    ) -> tuple[dict[int, bytes], dict[int, bytes], dict[int, bytes]]:
        cmds, shares, truths = {}, {}, {}
        for i in self.ids:
            cmd, cmds[i] = self._inbox[(Command, i)].pop(k)
            shares[i] = self._inbox[(Share, i)].pop(k)[1]
            self.plants[i].set_torques(cmd.tau_l, cmd.tau_r)
            o = self.plants[i].outputs()
            truths[i] = Truth(k, t, o["delta_x"], o["delta_y"], o["ax"], o["ay"]).encode()
            u = max(abs(cmd.ux), abs(cmd.uy))
            self.summary.max_abs_u[i] = max(self.summary.max_abs_u[i], u)
        return cmds, shares, truths

    def _record(self, k: int, groups: list[tuple[str, dict[int, bytes]]]) -> None:
        if self.recorder is None:
            return
        log_time = sim_time_ns(k, self.h)
        for kind, payloads in groups:
            for i in self.ids:
                self.recorder.write(self.keys.agent(i, kind), log_time, payloads[i])

    def diagnostic(self, k: int, kind: str, **values: Any) -> None:
        """Publish and record a wall-clock or fault record on /diagnostics."""
        payload = encode_json({"k": k, "t": k * self.h, "kind": kind, **values})
        self.bus.publish(self.keys.diagnostics, payload)
        if self.recorder is not None:
            self.recorder.write(self.keys.diagnostics, sim_time_ns(k, self.h), payload)

    def run(self, progress: Callable[[int, int], None] | None = None) -> RunSummary:
        """Step to the end.  Step k is recorded while the agents compute step k+1, so the
        recorder's time overlaps theirs; a failing step still leaves k−1 recorded."""
        start = time.perf_counter()
        window_start, window_max = start, 0.0
        unrecorded: tuple[int, list[tuple[str, dict[int, bytes]]]] | None = None
        try:
            for k in range(self.last_step + 1):
                t = k * self.h
                step_start = time.perf_counter()
                states = self._publish_states(k, t)
                if unrecorded is not None:
                    self._record(*unrecorded)
                    unrecorded = None
                self._wait_step(k)
                cmds, shares, truths = self._apply(k, t)
                unrecorded = (
                    k,
                    [("state", states), ("cmd", cmds), ("share", shares), ("truth", truths)],
                )
                if k < self.last_step:
                    for i in self.ids:
                        self.plants[i].do_step(t, self.h)
                now = time.perf_counter()
                window_max = max(window_max, now - step_start)
                self.summary.steps = k + 1
                if (k + 1) % 1000 == 0 or k == self.last_step:
                    n = (k % 1000) + 1
                    self.diagnostic(
                        k,
                        "step_timing",
                        steps=n,
                        mean_step_ms=1e3 * (now - window_start) / n,
                        max_step_ms=1e3 * window_max,
                    )
                    window_start, window_max = now, 0.0
                if progress is not None:
                    progress(k, self.last_step)
        finally:
            if unrecorded is not None:
                self._record(*unrecorded)
        self.summary.wall_time = time.perf_counter() - start
        self.summary.final_slot_error = self._slot_errors()
        return self.summary

    def _slot_errors(self) -> dict[int, float]:
        """‖p_i − p_leader − (d_i − d_leader)‖ at the last recorded step."""
        o = self._last_outputs
        lead, dl = o[self.leader], self.offsets[self.leader]
        return {
            i: math.hypot(
                o[i]["x"] - lead["x"] - (self.offsets[i][0] - dl[0]),
                o[i]["y"] - lead["y"] - (self.offsets[i][1] - dl[1]),
            )
            for i in self.ids
            if i != self.leader
        }
