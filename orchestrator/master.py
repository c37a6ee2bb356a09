"""The master algorithm: steps the plant FMUs with the agents on the bus.

Step k (t_k = k·h):
  1. read every plant's outputs, publish `agent/<i>/state` {k, …};
  2. gather `cmd` and `share` of step k from every agent:
     - lockstep: wait for all of them (a barrier, bounded by the step timeout);
     - real time: wait until the step's deadline on the wall clock; a command that is not
       there is not waited for: the plant keeps the previous one (zero-order hold);
  3. set each plant's torques, read the truth outputs (δ and head acceleration);
  4. record state, cmd, share, truth of step k, each group in agent order (while the agents
     already work on step k+1);
  5. fmi2DoStep(t_k, h) on every plant.
Only messages of the step being gathered are accepted: a command for another step is never
applied (late ones, foreign ones and garbage are dropped and counted in /diagnostics).
In lockstep the recorded data depend only on the step-indexed messages, never on timing.
"""

from __future__ import annotations

import math
import time
from collections import Counter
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

LOSS_POLICIES = ("abort", "hold")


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


@dataclass(frozen=True)
class RealTime:
    """Wall-clock pacing: `factor` sim seconds per wall second; a command is due `deadline`
    wall seconds after its step's scheduled start (None: one step, h / factor).  A step that
    starts more than a period late slips the schedule (an overrun) instead of starting every
    later step late too."""

    factor: float = 1.0
    deadline: float | None = None

    def period(self, h: float) -> float:
        return h / self.factor

    def due(self, h: float) -> float:
        return self.period(h) if self.deadline is None else self.deadline


class Pacer:
    """Waits for wall-clock instants: sleeps while far, spins the last `spin` seconds, so
    the pacing error stays small without burning a core."""

    def __init__(self, spin: float = 0.0002) -> None:
        self.spin = spin

    def wait_until(self, target: float) -> float:
        """Return how late (s, ≥ 0) it is on reaching `target` (a time.perf_counter value)."""
        while (remaining := target - time.perf_counter()) > 0:
            if remaining > self.spin:
                time.sleep(remaining - self.spin)
        return -remaining


def percentile(values: list[float], q: float) -> float:
    """The q-th percentile (0–100) by linear interpolation; nan for no values."""
    if not values:
        return math.nan
    ordered = sorted(values)
    pos = (len(ordered) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


@dataclass
class RunSummary:
    steps: int = 0
    wall_time: float = 0.0
    cpu_time: float = 0.0  # the master process's CPU time during the run
    max_abs_u: dict[int, float] = field(default_factory=dict)
    final_slot_error: dict[int, float] = field(default_factory=dict)
    dropped: Counter[str] = field(default_factory=Counter)  # master's drops, by reason
    wait_time: float = 0.0  # wall time the master spent blocked on the agents
    agent_reports: dict[int, dict[str, Any]] = field(default_factory=dict)
    held: dict[int, int] = field(default_factory=dict)  # agent -> step it was lost at (hold)
    latencies: list[float] = field(default_factory=list)  # real time: state -> cmd [s]
    misses: int = 0  # real time: commands not there by their deadline
    overruns: int = 0  # real time: steps that started over a period late (schedule slipped)
    pacing_errors: list[float] = field(default_factory=list)  # real time: late start [s]
    sim_time: float = 0.0

    @property
    def wall_per_step_ms(self) -> float:
        return 1e3 * self.wall_time / max(self.steps, 1)

    @property
    def realtime_factor(self) -> float:
        """Achieved sim seconds per wall second."""
        return self.sim_time / self.wall_time if self.wall_time > 0 else math.nan

    def latency_ms(self) -> dict[str, float]:
        ms = [1e3 * x for x in self.latencies]
        return {
            "p50": percentile(ms, 50),
            "p99": percentile(ms, 99),
            "max": max(ms, default=math.nan),
        }


class Master:
    """The master over any Bus.  `step_timeout` bounds a lockstep wait; `on_agent_loss`:
    "abort" (a RunFault) or "hold" (that robot gets zero torque, the run goes on);
    `realtime` switches from lockstep to wall-clock pacing with deadlines."""

    def __init__(
        self,
        scenario: Mapping[str, Any],
        keys: Keys,
        bus: Bus,
        plants: Mapping[int, Plant],
        recorder: Recorder | None,
        step_timeout: float = 5.0,
        on_agent_loss: str = "abort",
        realtime: RealTime | None = None,
        notice: Callable[[str], None] = lambda _msg: None,
        should_stop: Callable[[], bool] = lambda: False,
    ) -> None:
        if on_agent_loss not in LOSS_POLICIES:
            raise ValueError(f"on_agent_loss must be one of {LOSS_POLICIES}")
        self.scenario = scenario
        self.keys = keys
        self.bus = bus
        self.plants = plants
        self.recorder = recorder
        self.step_timeout = step_timeout
        self.on_agent_loss = on_agent_loss
        self.realtime = realtime
        self.notice = notice
        self.should_stop = should_stop  # checked between steps and while waiting
        self.ids = [a["id"] for a in scenario["agents"]]
        self.h = float(scenario["simulation"]["step"])
        self.last_step = steps_of(scenario)
        self.leader = scenario["topology"]["leader"]
        self.offsets = {a["id"]: a["offset"] for a in scenario["agents"]}
        self.summary = RunSummary(max_abs_u={i: 0.0 for i in self.ids})
        self.alive: set[int] = set()
        self.lost: set[int] = set()
        self._current = -1  # the step whose commands are being gathered (none before k = 0)
        self._published_at = 0.0
        self._torques = {i: (0.0, 0.0) for i in self.ids}  # last applied, for the hold
        self._inbox: dict[tuple[type, int], dict[int, tuple[Any, bytes, float]]] = {
            (kind, i): {} for kind in (Command, Share) for i in self.ids
        }
        for i in self.ids:
            for kind in (Command, Share):
                bus.subscribe(keys.agent(i, kind.KIND), self._receiver(kind, i))
            bus.subscribe(keys.agent(i, "diagnostics"), self._on_agent_report)
        bus.watch_alive(keys.alive("agent/*"), self._on_alive)

    # ---- receiving ---------------------------------------------------------------------

    def _receiver(self, kind: type, agent: int) -> Callable[[str, bytes], None]:
        store = self._inbox[(kind, agent)]

        def receive(key: str, payload: bytes) -> None:
            if agent in self.summary.held:
                return  # a held agent's share is the master's own stand-in
            try:
                msg = kind.decode(payload)
            except ProtocolError:
                self.summary.dropped[f"malformed_{kind.KIND}"] += 1
                return
            if msg.k != self._current or msg.k in store:
                reason = "late" if msg.k < self._current else "wrong_step"
                self.summary.dropped[f"{reason}_{kind.KIND}"] += 1
                return
            store[msg.k] = (msg, payload, time.perf_counter())

        return receive

    def _on_agent_report(self, key: str, payload: bytes) -> None:
        """An agent's own diagnostics (CPU time, dropped inputs), recorded as it came."""
        try:
            report = decode_json(payload)
            agent, k = int(key.split("/")[-2]), int(report["k"])
        except (ProtocolError, KeyError, TypeError, ValueError):
            self.summary.dropped["malformed_diagnostics"] += 1
            return
        self.summary.agent_reports[agent] = report
        if self.recorder is not None:
            self.recorder.write(key, sim_time_ns(k, self.h), payload)

    def collect_agent_reports(self, timeout: float) -> None:
        """Wait up to `timeout` s for every agent's end-of-run report (processes only)."""
        deadline = time.monotonic() + timeout
        expected = set(self.ids) - set(self.summary.held)
        while expected - set(self.summary.agent_reports) and time.monotonic() < deadline:
            self.bus.pump(0.05)

    def _on_alive(self, key: str, alive: bool) -> None:
        try:
            agent = int(key.rsplit("/", 1)[-1])
        except ValueError:
            return
        (self.alive if alive else self.lost).add(agent)

    # ---- gathering one step ------------------------------------------------------------

    def _missing(self, k: int) -> list[int]:
        return sorted(
            {
                i
                for (_, i), store in self._inbox.items()
                if k not in store and i not in self.summary.held
            }
        )

    def _handle_losses(self, k: int, missing: list[int]) -> None:
        """Agents that vanished while step k needs them: abort, or hold them from now on."""
        gone = sorted(self.lost & set(missing))
        if not gone:
            return
        if self.on_agent_loss == "abort":
            raise RunFault(
                f"agent(s) {gone} vanished (liveliness lost) at step {k}", k, tuple(gone)
            )
        for i in gone:
            self.summary.held[i] = k
            message = f"agent {i} lost at step {k}: its robot gets zero torque from now on"
            self.diagnostic(k, "fault", message=message, agents=[i])
            self.notice(message)

    def _wait_lockstep(self, k: int) -> None:
        started = time.monotonic()
        deadline = started + self.step_timeout
        try:
            while missing := self._missing(k):
                self._handle_losses(k, missing)
                self.check_stop()
                remaining = deadline - time.monotonic()
                # an in-process bus with nothing left to deliver will never complete the step
                if remaining <= 0.0 or (self.bus.pump(min(remaining, 0.2)) == 0 and self.bus.local):
                    raise RunFault(
                        f"step {k} (t = {k * self.h:.6g} s): no command from agent(s) "
                        f"{missing} within {self.step_timeout:g} s",
                        k,
                        tuple(missing),
                    )
        finally:
            self.summary.wait_time += time.monotonic() - started

    def check_stop(self) -> None:
        """Ctrl-C (or SIGTERM) takes effect here, never in the middle of writing the log."""
        if self.should_stop():
            raise KeyboardInterrupt

    def _wait_realtime(self, k: int, due: float) -> None:
        started = time.perf_counter()
        while (missing := self._missing(k)) and (remaining := due - time.perf_counter()) > 0:
            self._handle_losses(k, missing)
            self.bus.pump(remaining)
        self.bus.pump(0)  # whatever has arrived by now still counts
        self.summary.wait_time += time.perf_counter() - started

    # ---- one step ----------------------------------------------------------------------

    def _publish_states(self, k: int, t: float) -> dict[int, bytes]:
        states = {}
        self._last_outputs = {i: self.plants[i].outputs() for i in self.ids}
        self._current = k
        self._published_at = time.perf_counter()
        for i, o in self._last_outputs.items():
            payload = State(
                k, t, o["x"], o["y"], o["theta"], o["v"], o["omega"], o["vx"], o["vy"]
            ).encode()
            self.bus.publish(self.keys.agent(i, State.KIND), payload)
            states[i] = payload
        return states

    def _stand_in_share(self, i: int, k: int, t: float) -> bytes:
        """For a held agent: its robot's state with u = 0, so its neighbours are not blocked."""
        o = self._last_outputs[i]
        payload = Share(k, t, o["x"], o["y"], o["vx"], o["vy"], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        encoded = payload.encode()
        self.bus.publish(self.keys.agent(i, Share.KIND), encoded)
        return encoded

    def _apply(self, k: int, t: float) -> tuple[dict[int, bytes], ...]:
        """Apply step k's commands (held: zero torque; missed: the previous torques)."""
        cmds, shares, truths = {}, {}, {}
        misses, latencies = [], []
        for i in self.ids:
            got = self._inbox[(Command, i)].pop(k, None)
            share = self._inbox[(Share, i)].pop(k, None)
            if share is not None:
                shares[i] = share[1]
            if i in self.summary.held:
                self._torques[i] = (0.0, 0.0)
                shares[i] = self._stand_in_share(i, k, t)
            elif got is None:
                misses.append(i)  # real time: zero-order hold of the last command
            else:
                cmd, cmds[i], arrived = got
                self._torques[i] = (cmd.tau_l, cmd.tau_r)
                latencies.append(arrived - self._published_at)
                u = max(abs(cmd.ux), abs(cmd.uy))
                self.summary.max_abs_u[i] = max(self.summary.max_abs_u[i], u)
            self.plants[i].set_torques(*self._torques[i])
            o = self.plants[i].outputs()
            truths[i] = Truth(k, t, o["delta_x"], o["delta_y"], o["ax"], o["ay"]).encode()
        self.summary.latencies += latencies
        if self.realtime is not None:
            self.summary.misses += len(misses)
            self.diagnostic(
                k,
                "step",
                latency_ms=1e3 * max(latencies) if latencies else None,
                misses=misses,
                start_late_ms=1e3 * self.summary.pacing_errors[-1],
            )
        return cmds, shares, truths

    def _record(self, k: int, groups: list[tuple[str, dict[int, bytes]]]) -> None:
        if self.recorder is None:
            return
        log_time = sim_time_ns(k, self.h)
        for kind, payloads in groups:
            for i in self.ids:
                if i in payloads:
                    self.recorder.write(self.keys.agent(i, kind), log_time, payloads[i])

    def diagnostic(self, k: int, kind: str, **values: Any) -> None:
        """Publish and record a wall-clock or fault record on /diagnostics."""
        payload = encode_json({"k": k, "t": k * self.h, "kind": kind, **values})
        self.bus.publish(self.keys.diagnostics, payload)
        if self.recorder is not None:
            self.recorder.write(self.keys.diagnostics, sim_time_ns(k, self.h), payload)

    def report_drops(self) -> None:
        """One /diagnostics record with every dropped message counted, master and agents."""
        agents = {str(i): r.get("dropped", {}) for i, r in self.summary.agent_reports.items()}
        self.diagnostic(
            max(self.summary.steps - 1, 0),
            "drops",
            master=dict(self.summary.dropped),
            agents=agents,
        )

    # ---- the run -----------------------------------------------------------------------

    def run(self, progress: Callable[[int, int], None] | None = None) -> RunSummary:
        """Step to the end.  Step k is recorded while the agents compute step k+1, so the
        recorder's time overlaps theirs; a failing step still leaves k−1 recorded."""
        pacer = Pacer()
        start, cpu_start = time.perf_counter(), time.process_time()
        anchor, anchor_step = start, 0  # real time: step anchor_step is due at anchor
        period = self.realtime.period(self.h) if self.realtime else 0.0
        window_start, window_max = start, 0.0
        unrecorded: tuple[int, list[tuple[str, dict[int, bytes]]]] | None = None
        try:
            for k in range(self.last_step + 1):
                self.check_stop()
                t = k * self.h
                if self.realtime is not None:
                    late = pacer.wait_until(anchor + (k - anchor_step) * period)
                    self.summary.pacing_errors.append(late)
                    scheduled = time.perf_counter() - late
                    if late > period:  # overrun: slip the schedule rather than cascade
                        self.summary.overruns += 1
                        anchor, anchor_step, scheduled = time.perf_counter(), k, time.perf_counter()
                step_start = time.perf_counter()
                states = self._publish_states(k, t)
                if unrecorded is not None:
                    self._record(*unrecorded)
                    unrecorded = None
                if self.realtime is None:
                    self._wait_lockstep(k)
                else:
                    self._wait_realtime(k, scheduled + self.realtime.due(self.h))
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
                self.summary.sim_time = t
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
            self.summary.cpu_time = time.process_time() - cpu_start
            self._report_run_end()
        self.summary.final_slot_error = self._slot_errors()
        return self.summary

    def _report_run_end(self) -> None:
        """Wall-clock figures of the whole run on /diagnostics."""
        s = self.summary
        figures: dict[str, Any] = {
            "steps": s.steps,
            "wall_s": s.wall_time,
            "cpu_s": s.cpu_time,
            "wait_s": s.wait_time,
            "realtime_factor": s.realtime_factor,
        }
        if self.realtime is not None:
            pacing = [1e3 * x for x in s.pacing_errors]
            figures.update(
                latency_ms=s.latency_ms(),
                misses=s.misses,
                overruns=s.overruns,
                start_late_ms={"p50": percentile(pacing, 50), "p99": percentile(pacing, 99)},
            )
        self.diagnostic(max(s.steps - 1, 0), "run_end", **figures)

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
