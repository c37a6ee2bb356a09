"""The master algorithm: steps the plant FMUs with the agents on the bus, in named phases.

Step k (t_k = k·h), as in mosaik's scheduler a short list of phases:
  1. begin   — the schedule starts the step (real time: at its wall-clock instant), and the
               faults due act (orchestrator.engine.faults);
  2. publish — read every plant's state outputs and send each agent whose controller steps
               at k (every P_i-th step, controllers.rates) its input frame (`agent/<i>/in`:
               its state of step k and, in lockstep, the shares its in-neighbours sent since
               its last step: of step k−1 when everyone steps every step; only
               in-neighbours' data ever reach an agent); at a step where no controller
               steps there is no bus round;
  3. record  — record step k−1 (while the agents work on step k);
  4. wait    — gather step k's output frame (`agent/<i>/out`: command and share) of every
               agent, by the schedule's rule:
               lockstep: a barrier bounded by the step timeout; real time: until the step's
               deadline (a missing command is not waited for); agents that vanished meanwhile
               go to the loss policy (abort the run, or hold their robot);
  5. apply   — give each plant whose agent stepped its u, which the plant makes its inputs by
               its input profile (torque: the feedback linearisation;
               orchestrator.engine.plants), from the state the agent was sent (held: the
               neutral input; missed, or between two controller steps: the previous inputs,
               a zero-order hold), read the truth outputs (δ and head acceleration);
  6. step    — fmi2DoStep(t_k, h) on every plant.
Only frames of the step being gathered are accepted: a command for another step is never
applied (late, duplicate and foreign ones and garbage are dropped and counted in
/diagnostics).
In lockstep the recorded data depend only on the step-indexed messages, never on timing.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial

from controllers.comm.bus import Bus
from controllers.comm.keys import Keys
from controllers.comm.messages import (
    COMMAND,
    INPUT_BUNDLE,
    INPUT_CODEC,
    STATE,
    TRUTH,
    Command,
    Encoded,
    Input,
    Share,
    State,
    Truth,
    frames_for,
)
from controllers.control.formation import slot_error
from controllers.rates import sends_at, updates_at
from controllers.util.choices import parse_choice
from controllers.util.process import stepping
from orchestrator.engine.diagnostics import (
    AgentReports,
    Observe,
    RunDiagnostics,
    RunEvents,
    RunTiming,
)
from orchestrator.engine.faults import FaultRequests, FaultRunner
from orchestrator.engine.gate import OutputGate
from orchestrator.engine.loss import Explain, LossPolicy, Presence, stand_in_share
from orchestrator.engine.modes import OnAgentLoss
from orchestrator.engine.pacing import RealTime
from orchestrator.engine.plants import MappedPlant, Plants
from orchestrator.engine.schedule import Lockstep, RealTimeSchedule
from orchestrator.engine.summary import RunSummary
from orchestrator.engine.taps import Ages, StepTap
from orchestrator.errors import LossReason, RunFault
from orchestrator.recording.network_log import LinkLog
from orchestrator.recording.recorder import Recorder, sim_time_ns
from orchestrator.scenario.model import Scenario
from plant_fmu.plant import PlantError

__all__ = ["Master", "MasterOptions", "RunSummary"]


def _never_stop() -> str | None:
    return None


def _unexplained(_agent: int) -> LossReason:
    return LossReason("its liveliness token vanished", final=True)


@dataclass(frozen=True, kw_only=True)
class MasterOptions:
    """`step_timeout` bounds a lockstep wait [s]; `on_agent_loss`: abort (a RunFault) or hold
    (that robot gets the neutral input, zero torque, the run goes on;
    orchestrator.engine.loss); `realtime`: wall-clock pacing with deadlines instead of
    lockstep; `notice` prints what a user should know at once; `should_stop()` is polled
    between steps and while waiting: None to go on, or why to stop (e.g. "SIGTERM"; the run
    raises KeyboardInterrupt(why)); `explain_loss(agent)` says what became of a lost agent
    (exited, frozen, …) without waiting (orchestrator.engine.loss.LossReason); each of `taps`
    (the scene in the log, a live stream) is called with every step's recorded messages and
    the ages the agents reported (StepTap), right after the recorder; `fault_requests` are
    faults asked for while the run goes on (orchestrator.engine.faults), `observe(topic,
    record)` sees every published diagnostics record and every event as it is made;
    `control_token` is the run's, which its control messages carry."""

    step_timeout: float = 5.0
    on_agent_loss: OnAgentLoss = OnAgentLoss.ABORT  # its string is taken too
    realtime: RealTime | None = None
    notice: Callable[[str], None] = lambda _msg: None
    should_stop: Callable[[], str | None] = _never_stop
    explain_loss: Explain = _unexplained
    taps: Sequence[StepTap] = ()
    fault_requests: FaultRequests | None = None
    observe: Observe | None = None
    control_token: str = ""  # what the run's control messages carry (controllers.comm.control)

    def __post_init__(self) -> None:
        policy = parse_choice(OnAgentLoss, self.on_agent_loss, "on_agent_loss")
        object.__setattr__(self, "on_agent_loss", policy)


# (k, [states, cmds, shares, truths], the ages each agent reported of its neighbours' shares)
StepRecord = tuple[int, list[dict[int, Encoded]], dict[int, tuple[int, ...]]]


class Master:
    """The master over any Bus (see the module docstring for its phases).  Its parts: the
    output `gate` (where inputs go, which outputs are let in, the drops), the `presence` of
    the agents, the `loss` policy, the `faults`, the `schedule` (lockstep or real time), the
    `diagnostics` with the run's `timing`, the `events`, and the agents' `reports`."""

    def __init__(
        self,
        scenario: Scenario,
        keys: Keys,
        bus: Bus,
        plants: Mapping[int, MappedPlant],
        recorder: Recorder | None,
        options: MasterOptions,
    ) -> None:
        self.scenario = scenario
        self.bus = bus
        self.plants = Plants(plants)
        self.ids = scenario.ids
        self.h = h = scenario.simulation.step
        self.last_step = scenario.simulation.last_step
        observed = {"observe": options.observe} if options.observe else {}
        self.diagnostics = RunDiagnostics(keys, bus, recorder, h, **observed)
        self.events = RunEvents(recorder, h, **observed)
        self.timing = RunTiming(self.diagnostics, self.last_step)
        self.loss = LossPolicy(
            options.on_agent_loss,
            options.explain_loss,
            options.notice,
            self.diagnostics,
            events=self.events,
        )
        self._share_codecs = scenario.share_codecs
        self._periods, self._network_period = scenario.periods, scenario.network_period
        pacing = options.realtime
        deadlines = (
            None
            if pacing is None
            else {i: pacing.due(self._periods[i] * h) for i in self.ids}  # one period each
        )
        self.gate = OutputGate(
            keys, bus, self.ids, self.loss.held, frames_for(self._share_codecs), deadlines
        )
        self.reports = AgentReports(keys, bus, recorder, h, self.gate.malformed)
        self.presence = Presence(keys, bus)
        self.schedule: Lockstep | RealTimeSchedule = (
            Lockstep(options.step_timeout, h, bus, self.check_stop, self._timed_out)
            if options.realtime is None
            else RealTimeSchedule(options.realtime, h, bus)
        )
        self.link_log = LinkLog(scenario, recorder) if recorder and scenario.impaired else None
        self.faults = FaultRunner(
            scenario,
            keys,
            bus,
            self.loss,
            self.events,
            options.fault_requests,
            self.link_log.change if self.link_log else lambda _k, _models: None,
            options.control_token,
        )
        self.steps = 0  # done
        self.final_slot_error: dict[int, float] = {}  # once the run has completed
        self._should_stop = options.should_stop
        self._taps = [*_recording_taps(scenario, recorder, self.link_log), *options.taps]
        self._in_neighbours = {i: scenario.graph.in_neighbours(i) for i in self.ids}
        self._listeners = {
            j: [i for i in self.ids if j in self._in_neighbours[i]] for j in self.ids
        }
        self._states: dict[int, Encoded[State]] = {}  # of the current step
        # per agent: the shares its in-neighbours sent since its last step, for its next input
        self._unheard: dict[int, list[tuple[int, Encoded[Share]]]] = {i: [] for i in self.ids}
        self._superseded: list[int] = []  # real time: outputs missed as the step began
        self._commands = _CommandFigures(self.ids)

    def check_stop(self) -> None:
        """Ctrl-C (or SIGTERM) takes effect here, never in the middle of writing the log."""
        if why := self._should_stop():
            raise KeyboardInterrupt(why)

    def _timed_out(self, fault: RunFault) -> None:
        """Lockstep: agents silent past the step timeout are lost (abort: the fault)."""
        if self.loss.policy == OnAgentLoss.ABORT:
            raise fault
        self.loss.lose(fault.step, fault.agents, "silent past the step timeout", for_good=True)

    def summary(self) -> RunSummary:
        """The run's figures so far (all of them once `run` has returned)."""
        return RunSummary(
            steps=self.steps,
            wall_time=self.timing.wall_time,
            cpu_time=self.timing.cpu_time,
            max_abs_u=dict(self._commands.max_abs_u),
            final_slot_error=dict(self.final_slot_error),
            dropped=Counter(self.gate.dropped),
            wait_time=self.schedule.wait_time,
            agent_reports=dict(self.reports.by_agent),
            held=dict(self.loss.held),
            latencies=list(self._commands.latencies),
            misses=self._commands.misses,
            overruns=self.schedule.overruns,
            pacing_errors=list(self.schedule.pacing_errors),
            sim_time=max(self.steps - 1, 0) * self.h,
            setup_time=self.timing.setup_time,
        )

    def collect_agent_reports(self, timeout: float) -> None:
        """Wait up to `timeout` s for every agent's end-of-run report (processes only)."""
        self.reports.collect(set(self.ids) - set(self.loss.held), timeout)

    # ---- the phases of one step --------------------------------------------------------

    def stepping_at(self, k: int) -> list[int]:
        """The agents whose controllers step at k."""
        return [i for i in self.ids if updates_at(k, self._periods[i])]

    def publish(self, k: int, t: float) -> dict[int, Encoded[State]]:
        """Phase publish: every plant's state of step k, each agent that steps at k its input
        frame: its state and, in lockstep, the shares its in-neighbours sent since its last
        step (in real time the neighbours send those themselves; only a held neighbour's
        stand-in comes from here)."""
        self._states = states = {
            i: Encoded(STATE, State(k, t, *state)) for i, state in self.plants.states()
        }
        realtime = self.schedule.realtime
        stepping = self.stepping_at(k)

        def input_of(i: int) -> Input:
            unheard, self._unheard[i] = self._unheard[i], []
            return Input(i, states[i], tuple(unheard))

        start = self.schedule.scheduled if realtime else 0.0
        self._superseded = self.gate.gather(k, stepping, start)
        if len(stepping) < len(self.ids):
            now = set(stepping)
            destinations = [(key, [i for i in g if i in now]) for key, g in self.gate.destinations]
        else:
            destinations = self.gate.destinations
        for key, group in destinations:
            frames = [frame for i in group if not self.faults.keep(frame := input_of(i))]
            if not frames:
                continue
            if len(frames) == 1:
                self.bus.publish(key, frames[0], INPUT_CODEC)
            else:
                self.bus.publish(key, frames, INPUT_BUNDLE)
        return states

    def outstanding(self, k: int, owed: bool = False) -> list[int]:
        """Phase wait's question: the agents whose commands of step k (`owed`: of any step)
        have not come (held ones excepted); those that vanished go to the loss policy
        first."""
        self.loss.settle(k)
        missing = self.gate.missing(owed)
        if gone := [i for i in missing if i in self.presence.lost]:
            self.loss.handle(k, gone)
            missing = self.gate.missing(owed)
        return missing

    def apply(self, k: int, t: float) -> tuple[list[dict[int, Encoded]], Ages]:
        """Phase apply: the commands come by step k to the plants (held: the neutral input;
        none: the previous inputs, a zero-order hold), then the truth outputs under them.  In
        lockstep a command is that of step k of an agent that steps at k; in real time it
        may be of an update before, come late but by its deadline (a computation delay).
        Returns the commands (their torques those the plant applied), the shares sent
        (controllers.rates) and the truths of the step and the ages the agents reported."""
        cmds: dict[int, Encoded] = {}
        shares: dict[int, Encoded] = {}
        ages: dict[int, tuple[int, ...]] = {}
        misses: list[int] = []  # real time: the commands not come by their deadline
        latencies: dict[int, float] = {}
        for i in self.ids:
            plant = self.plants[i]
            period = self._periods[i]
            if i in self.loss.held:
                plant.hold()
                if sends_at(k, period, self._network_period):
                    shares[i] = stand_in_share(self._states[i].message, self._share_codecs[i])
            elif (got := self.gate.take(i)) is not None:
                frame, latencies[i] = got
                ages[i] = frame.ages
                if sends_at(frame.cmd.message.k, period, self._network_period):
                    shares[i] = frame.share
                cmd = frame.cmd.message
                torques = self._command(k, i, cmd)
                cmds[i] = _applied(frame.cmd, torques)
                self._commands.add(i, cmd, latencies[i])
        truths = {i: Encoded(TRUTH, Truth(k, t, *truth)) for i, truth in self.plants.truths()}
        for j, share in shares.items():  # in real time only a held agent's stand-in
            if not self.schedule.realtime or j in self.loss.held:
                for i in self._listeners[j]:
                    self._unheard[i].append((j, share))
        if self.schedule.realtime:
            misses = [*self._superseded, *self.gate.expire()]
            self._commands.missed(len(misses))
            if latencies or misses:
                self.diagnostics.record(
                    k,
                    "step",
                    publish=False,
                    latency_ms={str(i): 1e3 * x for i, x in latencies.items()},
                    misses=misses,
                    start_late_ms=1e3 * self.schedule.pacing_errors[-1],
                )
        return [cmds, shares, truths], ages

    def _command(self, k: int, agent: int, cmd: Command) -> tuple[float, float]:
        """Agent `agent`'s u to its plant (the torques applied); a RunFault naming the robot
        when its input profile cannot make inputs of it (its state diverged)."""
        try:
            state, over = self._states[agent].message, self._periods[agent] * self.h
            return self.plants[agent].command(cmd.ux, cmd.uy, state, over)
        except (ArithmeticError, ValueError) as exc:
            raise RunFault(
                f"step {k}: robot {agent}'s inputs failed to compute from its u and state "
                f"({type(exc).__name__}: {exc}): its state diverged",
                k,
                (agent,),
            ) from None

    def record(self, step: StepRecord) -> None:
        """Phase record: step k's states, commands, shares and truths, each in agent order,
        to the recorder and the other taps."""
        k, groups, ages = step
        log_time = sim_time_ns(k, self.h)
        for tap in self._taps:
            tap(k, log_time, groups, ages)

    def step_plants(self, k: int, t: float) -> None:
        """Phase step: fmi2DoStep(t_k, h) on every plant (not after the last step)."""
        if k < self.last_step:
            self.plants.do_step(t, self.h)

    # ---- the run -----------------------------------------------------------------------

    def run(
        self, progress: Callable[[int, int], None] | None = None, setup_start: float | None = None
    ) -> RunSummary:
        """Step to the end (`setup_start`: when the run's set-up began, time.perf_counter).
        Step k is recorded while the agents compute step k+1, so the recorder's time
        overlaps theirs; a failing step still leaves k−1 recorded.  A plant that fails (its
        FMU reports an error) ends the run with a RunFault naming it."""
        with stepping():
            try:
                self._step_all(progress, setup_start)
            except PlantError as exc:
                k = self.steps
                robots = tuple(i for i, p in self.plants.items() if p.instance_name == exc.plant)
                raise RunFault(f"step {k}: a plant failed: {exc}", k, robots) from None
        self.final_slot_error = self._slot_errors()
        return self.summary()

    def _step_all(
        self, progress: Callable[[int, int], None] | None, setup_start: float | None
    ) -> None:
        self.schedule.start()
        self.timing.start(setup_start)
        pending: StepRecord | None = None
        try:
            for k in range(self.last_step + 1):
                self.check_stop()
                t = k * self.h
                self.schedule.begin(k)
                self.faults.begin(k)
                self.timing.begin()
                states = self.publish(k, t)
                if pending is not None:
                    self.record(pending)
                    pending = None
                if k == self.last_step and self.schedule.realtime:  # what is owed, till due
                    until = self.gate.latest_due()
                    self.schedule.wait(k, partial(self.outstanding, k, owed=True), until)
                else:
                    self.schedule.wait(k, partial(self.outstanding, k))
                (cmds, shares, truths), ages = self.apply(k, t)
                pending = (k, [states, cmds, shares, truths], ages)
                self.step_plants(k, t)
                self.timing.end(k)
                self.steps = k + 1
                if progress is not None:
                    progress(k, self.last_step)
        finally:
            if pending is not None:
                self.record(pending)
            if self.schedule.realtime:  # the commands still owed at the end are misses too
                self._commands.missed(len(self.gate.expire(last=True)))
            self.loss.settle(max(self.steps - 1, 0), last=True)
            self.timing.stop()
            self.diagnostics.report_run_end(self.summary(), self.schedule.realtime)

    def _slot_errors(self) -> dict[int, float]:
        """Each follower's distance from its slot at the last recorded step."""
        lead = self.scenario.leader_id
        pos = {i: (s.message.x, s.message.y) for i, s in self._states.items()}
        offset = {a.id: a.offset for a in self.scenario.agents}
        return {
            i: float(slot_error(pos[i], pos[lead], offset[i], offset[lead]))
            for i in self.ids
            if i != lead
        }


def _applied(cmd: Encoded[Command], torques: tuple[float, float]) -> Encoded[Command]:
    """The command as recorded: its torques are those applied to the plant (the agent's own
    ones, bytes and all, when they are the same)."""
    message = cmd.message
    if torques == (message.tau_l, message.tau_r):
        return cmd
    return Encoded(COMMAND, message._replace(tau_l=torques[0], tau_r=torques[1]))


def _recording_taps(
    scenario: Scenario, recorder: Recorder | None, links: LinkLog | None
) -> list[StepTap]:
    """What records every step first: the recorder, and on an impaired network the links'
    record (orchestrator.recording.network_log)."""
    if recorder is None:
        return []
    taps: list[StepTap] = [lambda k, at, groups, _ages: recorder.write_step(k, at, groups)]
    if links is not None:
        h = scenario.simulation.step
        taps.append(lambda k, at, _groups, ages: links.record(k, k * h, at, ages))
    return taps


class _CommandFigures:
    """The figures of the commands applied: each agent's max |u| and each command's latency
    (from its step's inputs going out to its coming in); in real time the misses."""

    def __init__(self, ids: Sequence[int]) -> None:
        self.max_abs_u = {i: 0.0 for i in ids}
        self.latencies: list[float] = []
        self.misses = 0

    def add(self, agent: int, cmd: Command, latency: float) -> None:
        u = max(abs(cmd.ux), abs(cmd.uy))
        if u > self.max_abs_u[agent]:
            self.max_abs_u[agent] = u
        self.latencies.append(latency)

    def missed(self, n: int) -> None:
        self.misses += n
