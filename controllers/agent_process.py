"""Robots' controllers as an OS process on the Zenoh bus (`formation agent`): an agent host.

A host runs one agent (`--id I`) or several (`--ids 1-16`), each with its own keys, its own
deterministic runtime and its own liveliness token, over one Zenoh session.  It needs only
an endpoint, the run id and the agent ids: it opens its session, fetches every hosted
agent's configuration from the orchestrator's queryable (all the queries at once),
subscribes to each agent's inputs (and in real time its in-neighbours' shares), declares
the agents' liveliness tokens and then answers every step.  It exits at the end of the run,
when told to, or within about a second of losing the orchestrator (liveliness, or the
parent process gone when it was spawned locally).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from controllers.agent import make_agent
from controllers.agent_args import AgentOptions, build_parser, options_from_args
from controllers.comm.bus import Bus
from controllers.comm.control import FOREIGN_CONTROL, from_orchestrator
from controllers.comm.credentials import Credentials
from controllers.comm.host_bus import HostBus
from controllers.comm.keys import Keys
from controllers.comm.messages import JSON, ProtocolError, frames_for
from controllers.comm.zenoh_bus import ZenohBus, zenoh_config
from controllers.config import AgentConfig, ConfigError
from controllers.link_changes import follow_link_changes
from controllers.report import AGENT_REPORT, AgentReport
from controllers.runtime import AgentRuntime, ControllerError
from controllers.util.console import say
from controllers.util.exits import ExitCode
from controllers.util.process import stepping
from controllers.util.ranges import agents_label, format_ranges, host_name

# The orchestrator answered the configuration query, so its liveliness token is on its way;
# one not heard within this many seconds left before this process subscribed.  Seconds, not
# less: through a router on a loaded machine the token took over 2 s (agents left mid-run).
ORCHESTRATOR_GRACE_S = 10.0


def fetch_configs(
    session: Any, keys: Keys, agents: Sequence[int], timeout: float
) -> dict[int, AgentConfig]:
    """Ask the orchestrator for the configuration of every agent in `agents`, all the queries
    in flight at once; retry the unanswered ones until `timeout`."""
    deadline = time.monotonic() + timeout
    asking = str(session.zid())  # which process asks: a second one for the same id is refused
    configs: dict[int, AgentConfig] = {}
    while True:
        missing = [i for i in agents if i not in configs]
        pending = {
            i: session.get(keys.config(i), payload=asking, timeout=min(2.0, timeout))
            for i in missing
        }
        for i, replies in pending.items():
            for reply in replies:
                if reply.ok is None:
                    raise ProtocolError(f"agent {i}: {_error_text(reply.err.payload.to_bytes())}")
                try:
                    configs[i] = AgentConfig.from_json(reply.ok.payload.to_bytes())
                except ConfigError as exc:
                    raise ProtocolError(f"agent {i}: unusable configuration ({exc})") from None
        missing = [i for i in agents if i not in configs]
        if not missing:
            return configs
        if time.monotonic() >= deadline:
            raise TimeoutError(
                f"no orchestrator answered {keys.config(format_ranges(missing))} within "
                f"{timeout:g} s (wrong --run, --connect or --ids, or credentials that do not "
                "cover these agents?)"
            )
        time.sleep(0.1)


def _credentials(options: AgentOptions) -> Credentials | None:
    """The agent's credentials: from its standard input ("-"), a file, or none (insecure)."""
    if options.insecure:
        return None
    if options.credentials is None:
        raise ValueError(
            "needs --credentials FILE (written by `formation run --external-agents` or "
            "`formation secure init`), or --insecure for a run started --insecure"
        )
    if options.credentials == "-":
        return Credentials.load(sys.stdin)
    return Credentials.load(Path(options.credentials))


def _error_text(payload: bytes) -> str:
    """The message of an error reply ({"error": …} JSON, or plain text)."""
    try:
        return str(JSON.decode(payload)["error"])
    except (ProtocolError, KeyError):
        return payload.decode(errors="replace")


def run_agent(options: AgentOptions) -> int:
    """Run the hosted agents until the run ends; returns the process exit code."""
    import zenoh

    run, connect, ids = options.run, options.connect, options.agent_ids
    who = agents_label(ids)
    keys = Keys(run)
    try:
        credentials = _credentials(options)
    except (OSError, ValueError) as exc:
        say(f"{who}: {exc}", sys.stderr)
        return ExitCode.USAGE
    config_of_session = zenoh_config("client", connect=connect, credentials=credentials)
    deadline = time.monotonic() + options.config_timeout
    while True:  # the orchestrator may not be up yet: an agent started by hand waits for it
        try:
            session = zenoh.open(config_of_session)
            break
        except zenoh.ZError as exc:
            if time.monotonic() > deadline:
                hint = " (wrong credentials?)" if credentials else ""
                say(f"{who}: cannot reach {list(connect)}{hint}: {exc}", sys.stderr)
                return ExitCode.USAGE
            time.sleep(0.2)
    bus = ZenohBus(session)
    try:
        try:
            configs = fetch_configs(session, keys, ids, max(deadline - time.monotonic(), 1.0))
        except (TimeoutError, ProtocolError) as exc:
            say(f"{who}: {exc}", sys.stderr)
            return ExitCode.USAGE
        return _host(options, keys, bus, configs, who)
    finally:
        bus.close()


def _host(
    options: AgentOptions,
    keys: Keys,
    session_bus: ZenohBus,
    configs: dict[int, AgentConfig],
    who: str,
) -> int:
    """Step the hosted agents' runtimes until the run ends (see run_agent); several agents
    share a HostBus (their frames bundled, controllers.comm.host_bus).  In real time the
    agents must be hosted as the run planned (`hosts` of their configurations): their
    shares are addressed to their processes."""
    name = host_name(configs)
    planned = {i: c.hosts.get(i, host_name((i,))) for i, c in configs.items() if c.realtime}
    if elsewhere := sorted(i for i, host in planned.items() if host != name):
        hosts = sorted({planned[i] for i in elsewhere})
        say(
            f"{who}: in real time agents {format_ranges(elsewhere)} are hosted as "
            f"{', '.join(hosts)} (their neighbours' shares are addressed so): start "
            "`formation agent` with the ids the run printed",
            sys.stderr,
        )
        return ExitCode.USAGE
    layouts = {j: layout.codec for c in configs.values() for j, layout in c.shares.items()}
    frames = frames_for(layouts)
    listeners = {i: c.listeners for i, c in configs.items()}
    bus: Bus = (
        HostBus(session_bus, keys, name, list(configs), frames, listeners)
        if len(configs) > 1
        else session_bus
    )
    try:
        agents = {i: make_agent(config) for i, config in configs.items()}
    except ValueError as exc:  # a law that refuses its set-up
        say(f"{who}: {exc}", sys.stderr)
        return ExitCode.USAGE
    runtimes = {
        i: AgentRuntime(
            agents[i],
            keys,
            bus,
            last_step=config.last_step,
            realtime=config.realtime,
            mute_from=options.silent_from_step,
            network=config.network,
            frames=frames,
            hosts=config.hosts,
        )
        for i, config in configs.items()
    }
    status = {"orchestrator": False, "lost": False, "ended": False, "foreign": False}

    def on_orchestrator(key: str, alive: bool) -> None:
        status["orchestrator"] |= alive
        status["lost"] |= not alive

    token = next(iter(configs.values())).control_token

    def on_control(key: str, message: dict) -> None:
        if not from_orchestrator(message, token):  # another process on an open bus
            for runtime in runtimes.values():
                runtime.dropped[FOREIGN_CONTROL] += 1
            if not status["foreign"]:  # said once; the report counts them all
                say(f"{who}: ignored a control message without the run's token: {message}")
            status["foreign"] = True
            return
        status["ended"] |= message.get("command") in ("end", "abort")

    def on_malformed(key: str, error: ProtocolError) -> None:
        for runtime in runtimes.values():  # the control key is every hosted agent's input
            runtime.dropped["malformed"] += 1

    bus.watch_alive(keys.alive("orchestrator"), on_orchestrator)
    bus.subscribe(keys.control, on_control, JSON, on_malformed)
    follow_link_changes(bus, keys, list(runtimes.values()), token)
    for i in runtimes:
        bus.declare_alive(keys.agent_alive(i))  # after every subscription
    heard = [key for key in session_bus.subscribed if key != keys.control]
    say(f"{who}: run {keys.run}, subscribed to {heard}")
    started, cpu_start = time.monotonic(), time.process_time()
    reported: set[int] = set()
    host = format_ranges(sorted(runtimes))
    with stepping():
        while not status["ended"]:
            try:
                bus.pump(0.1)
                for runtime in runtimes.values():
                    runtime.advance()
                bus.flush()
            except ControllerError as exc:  # said in one line; the orchestrator reports it
                say(str(exc), sys.stderr)
                return ExitCode.CONTROLLER
            for i, runtime in runtimes.items():
                if runtime.done and i not in reported:
                    reported.add(i)
                    cpu = time.process_time() - cpu_start
                    report = _report(runtime, configs[i], cpu, host)
                    bus.publish(keys.agent(i, "diagnostics"), report, AGENT_REPORT)
            done = len(reported) == len(runtimes)
            if status["ended"] or (status["lost"] and done):
                break  # told so, or the orchestrator left after the last step: a normal end
            if status["lost"]:
                say(f"{who}: lost the orchestrator, exiting", sys.stderr)
                return ExitCode.ORPHANED
            if not status["orchestrator"] and time.monotonic() - started > ORCHESTRATOR_GRACE_S:
                say(
                    f"{who}: the orchestrator's liveliness token was not heard within "
                    f"{ORCHESTRATOR_GRACE_S:g} s: it left, exiting",
                    sys.stderr,
                )
                return ExitCode.ORPHANED
            if options.parent_pid is not None and os.getppid() != options.parent_pid:
                say(f"{who}: parent process gone, exiting", sys.stderr)
                return ExitCode.ORPHANED
    return ExitCode.OK


def _report(runtime: AgentRuntime, config: AgentConfig, cpu_s: float, host: str) -> AgentReport:
    """End-of-run diagnostics of one hosted agent: the CPU time of its host process so far
    (shared by the agents `host` names), dropped inputs and (on an impaired network) the
    fates of the shares it received, by fate."""
    last = runtime.last_step
    return AgentReport(
        k=last,
        t=last * config.step,
        cpu_s=cpu_s,
        host=host,
        steps=runtime.steps_run,
        dropped=dict(runtime.dropped),
        links=dict(runtime.inbox.fates) if config.network else {},
    )


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return run_agent(options_from_args(build_parser().parse_args(argv)))
    except KeyboardInterrupt:  # Ctrl-C in the terminal reaches the whole process group
        return ExitCode.INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
