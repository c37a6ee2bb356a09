"""One run of a scenario: plants, agents (in-process or one process each), master, MCAP.

Modes:
- `inprocess`: every agent's AgentRuntime on one LocalBus in this process;
- `lockstep`: this process opens a Zenoh peer session (tcp on 127.0.0.1, a free port, no
  multicast scouting), serves each agent's configuration from a queryable, spawns one agent
  process per robot (or waits for `--external-agents`), waits for their liveliness tokens,
  and steps them in lockstep;
- `realtime`: as lockstep, paced by the wall clock with deadlines (master.RealTime).
`inprocess` and `lockstep` run the same agent and master code and record identical data.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
import zipfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any

from controllers.agent import make_agent
from controllers.bus import Bus, LocalBus, ZenohBus, zenoh_config
from controllers.protocol import Keys, encode_json
from controllers.runtime import AgentRuntime
from orchestrator.master import Master, RealTime, RunFault, RunSummary
from orchestrator.recorder import Recorder
from orchestrator.scenario import agent_config, plant_parameters, steps_of
from plant_fmu.build import build_fmu
from plant_fmu.plant import RobotPlant

MODES = ("lockstep", "realtime", "inprocess")


@contextmanager
def deferred_stop_signals() -> Iterator[Callable[[], bool]]:
    """SIGINT and SIGTERM become a flag that the run checks at safe points (between steps),
    so an interrupted run still finishes its log.  Outside the main thread: no change."""
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    handlers = {
        sig: signal.signal(sig, lambda signum, _frame: caught.append(signum))
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        yield lambda: bool(caught)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)


class SetupError(RuntimeError):
    """The run could not start: no compiler for the FMU, an endpoint that cannot be used."""


def plant_fmu() -> Path:
    """The plant FMU, built if needed; a build failure becomes a SetupError."""
    try:
        return build_fmu()
    except RuntimeError as exc:
        raise SetupError(f"cannot build the plant FMU: {exc}") from None


def open_session(mode: str, listen: Sequence[str], connect: Sequence[str]) -> Any:
    """A Zenoh session; an endpoint it cannot use becomes a SetupError."""
    import zenoh

    try:
        return zenoh.open(zenoh_config(mode, listen=listen, connect=connect))
    except zenoh.ZError as exc:
        raise SetupError(
            f"cannot open a Zenoh {mode} session (listen {list(listen)}, connect "
            f"{list(connect)}): {exc}"
        ) from None


@dataclass
class RunResult:
    mcap: Path
    run_id: str
    summary: RunSummary
    fault: RunFault | None = None


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def new_run_id(name: str) -> str:
    return f"{name}-{secrets.token_hex(3)}"


def versions() -> dict[str, str]:
    out = {"python": sys.version.split()[0]}
    for dist in ("formation-cosim", "fmpy", "eclipse-zenoh", "mcap", "numpy"):
        out[dist] = version(dist)
    return out


def _attachments(scenario_file: Path | None, fmu: Path) -> dict[str, tuple[str, bytes]]:
    with zipfile.ZipFile(fmu) as z:
        files = {"modelDescription.xml": ("application/xml", z.read("modelDescription.xml"))}
    if scenario_file is not None:
        files["scenario.toml"] = ("application/toml", scenario_file.read_bytes())
    return files


class AgentProcesses:
    """Agent processes spawned on this machine; `stop` leaves none behind."""

    def __init__(self, run_id: str, ids: Sequence[int], endpoint: str, log_dir: Path) -> None:
        self.procs: dict[int, subprocess.Popen] = {}
        self.logs = {i: log_dir / f"agent-{i}.log" for i in ids}
        for i in ids:
            with self.logs[i].open("wb") as log:
                self.procs[i] = subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "controllers.agent_process",
                        "--run",
                        run_id,
                        "--id",
                        str(i),
                        "--connect",
                        endpoint,
                        "--parent-pid",
                        str(os.getpid()),
                    ],
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                )

    def exited(self) -> dict[int, int]:
        return {i: p.returncode for i, p in self.procs.items() if p.poll() is not None}

    def stop(self, grace: float = 3.0) -> None:
        deadline = time.monotonic() + grace
        for p in self.procs.values():
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(1.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def wait_for_agents(master: Master, bus: Bus, timeout: float, procs: AgentProcesses | None) -> None:
    """Pump until every agent's liveliness token is seen; fail naming the missing ones."""
    deadline = time.monotonic() + timeout
    while missing := sorted(set(master.ids) - master.alive):
        master.check_stop()
        if procs is not None and (dead := procs.exited()):
            i, code = next(iter(dead.items()))
            log = procs.logs[i].read_text(errors="replace").strip()[-800:]
            raise RunFault(f"agent {i} exited with code {code} before the run: {log}", 0, (i,))
        if time.monotonic() > deadline:
            raise RunFault(
                f"agents {missing} did not come alive within {timeout:g} s", 0, tuple(missing)
            )
        bus.pump(0.1)


def run_scenario(
    scenario: Mapping[str, Any],
    out_dir: Path,
    mode: str = "lockstep",
    scenario_file: Path | None = None,
    run_id: str | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    external_agents: bool = False,
    step_timeout: float = 5.0,
    join_timeout: float = 30.0,
    on_agent_loss: str = "abort",
    realtime: RealTime | None = None,
    progress: Callable[[int, int], None] | None = None,
    notice: Callable[[str], None] = lambda _msg: None,
) -> RunResult:
    """Run `scenario`, write `out_dir/run.mcap`; a RunFault is returned in the result.

    `realtime` sets the pacing of mode "realtime" (default RealTime(): factor 1, deadline one
    step).  `on_agent_loss`: "abort" or "hold" (see Master).
    """
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; choose from {MODES}")
    pacing = (realtime or RealTime()) if mode == "realtime" else None
    out_dir.mkdir(parents=True, exist_ok=True)
    run_id = run_id or new_run_id(scenario["name"])
    keys = Keys(run_id)
    fmu = plant_fmu()
    ids = [a["id"] for a in scenario["agents"]]
    mcap = out_dir / "run.mcap"
    with ExitStack() as stack:
        should_stop = stack.enter_context(deferred_stop_signals())
        plants = {}
        for i in ids:
            plants[i] = RobotPlant(fmu, f"robot{i}", plant_parameters(scenario, i))
            stack.callback(plants[i].close)
        recorder = Recorder(
            mcap,
            keys,
            dict(scenario),
            {**versions(), "mode": mode},
            _attachments(scenario_file, fmu),
        )
        stack.callback(recorder.close)
        procs: AgentProcesses | None = None
        local = mode == "inprocess"
        if local:
            bus: Bus = LocalBus()
            for i in ids:
                config = agent_config(scenario, i)
                AgentRuntime(make_agent(config), keys, bus, last_step=steps_of(scenario))
        else:
            listen = list(listen) or [f"tcp/127.0.0.1:{free_tcp_port()}"]
            session = open_session("peer", listen, connect)
            bus = ZenohBus(session)
            stack.callback(bus.close)
            configs = {
                i: encode_json({**agent_config(scenario, i), "realtime": pacing is not None})
                for i in ids
            }
            stack.callback(_serve_configs(session, keys, configs).undeclare)
        master = Master(
            scenario,
            keys,
            bus,
            plants,
            recorder,
            step_timeout,
            on_agent_loss,
            pacing,
            notice,
            should_stop,
        )
        if local:
            master.alive = set(ids)
        else:
            bus.declare_alive(keys.alive("orchestrator"))
            endpoint = (list(connect) or listen)[0]
            if external_agents:
                notice(
                    f"waiting for agents {ids} of run {run_id}: start each with\n"
                    f"  formation agent --run {run_id} --connect {endpoint} --id I"
                )
            else:
                procs = AgentProcesses(run_id, ids, endpoint, out_dir)
                stack.callback(procs.stop)
            stack.callback(bus.publish, keys.control, encode_json({"command": "end"}))
        fault = None
        try:
            if not local:
                wait_for_agents(master, bus, join_timeout, procs)
            summary = master.run(progress)
            if not local:
                master.collect_agent_reports(timeout=2.0)
        except RunFault as exc:
            fault = exc
            master.diagnostic(exc.step, "fault", message=str(exc), agents=list(exc.agents))
            summary = master.summary
        master.report_drops()
        return RunResult(mcap, run_id, summary, fault)


def _serve_configs(session: Any, keys: Keys, configs: Mapping[int, bytes]) -> Any:
    """Queryable `formation/<run>/config/*` answering each agent's configuration."""

    def on_query(query: Any) -> None:
        key = str(query.key_expr)
        try:
            payload = configs[int(key.rsplit("/", 1)[-1])]
        except (KeyError, ValueError):
            query.reply_err(json.dumps({"error": f"no agent {key} in this run"}).encode())
            return
        query.reply(key, payload)

    return session.declare_queryable(keys.config("*"), on_query)
