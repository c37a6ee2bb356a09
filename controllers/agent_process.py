"""One robot's controller as its own OS process on the Zenoh bus (`formation agent`).

It needs only an endpoint, the run id and its agent id: it opens its own session, fetches its
configuration from the orchestrator's queryable, subscribes to its own state and its
in-neighbours' shares, declares its liveliness token and then answers every step.  It exits
at the end of the run, when told to, or within about a second of losing the orchestrator
(liveliness, or the parent process gone when it was spawned locally).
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
from controllers.comm.credentials import Credentials
from controllers.comm.keys import Keys
from controllers.comm.messages import JSON, ProtocolError
from controllers.comm.zenoh_bus import ZenohBus, zenoh_config
from controllers.config import AgentConfig
from controllers.console import say
from controllers.process import stepping
from controllers.runtime import AgentRuntime, ControllerError

EXIT_OK, EXIT_CONFIG, EXIT_ORPHANED, EXIT_CONTROLLER = 0, 2, 3, 4


def fetch_config(session: Any, keys: Keys, agent: int, timeout: float) -> AgentConfig:
    """Ask the orchestrator for this agent's configuration; retry until `timeout`."""
    deadline = time.monotonic() + timeout
    while True:
        # the session id says which process asks: a second process for the same id is refused
        asking = str(session.zid())
        for reply in session.get(keys.config(agent), payload=asking, timeout=min(2.0, timeout)):
            if reply.ok is not None:
                try:
                    return AgentConfig.from_json(reply.ok.payload.to_bytes())
                except (ValueError, KeyError, TypeError) as exc:
                    raise ProtocolError(f"unusable configuration ({exc!r})") from None
            raise ProtocolError(_error_text(reply.err.payload.to_bytes()))
        if time.monotonic() >= deadline:
            raise TimeoutError(
                f"no orchestrator answered {keys.config(agent)} within {timeout:g} s "
                "(wrong --run, --connect or --id?)"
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
    """Run one agent until the run ends; returns the process exit code."""
    import zenoh

    run, agent_id, connect = options.run, options.agent_id, options.connect
    keys = Keys(run)
    try:
        credentials = _credentials(options)
    except (OSError, ValueError) as exc:
        say(f"agent {agent_id}: {exc}", sys.stderr)
        return EXIT_CONFIG
    config_of_session = zenoh_config("client", connect=connect, credentials=credentials)
    deadline = time.monotonic() + options.config_timeout
    while True:  # the orchestrator may not be up yet: an agent started by hand waits for it
        try:
            session = zenoh.open(config_of_session)
            break
        except zenoh.ZError as exc:
            if time.monotonic() > deadline:
                hint = " (wrong credentials?)" if credentials else ""
                say(f"agent {agent_id}: cannot reach {list(connect)}{hint}: {exc}", sys.stderr)
                return EXIT_CONFIG
            time.sleep(0.2)
    bus = ZenohBus(session)
    try:
        try:
            config = fetch_config(session, keys, agent_id, max(deadline - time.monotonic(), 1.0))
        except (TimeoutError, ProtocolError) as exc:
            say(f"agent {agent_id}: {exc}", sys.stderr)
            return EXIT_CONFIG
        runtime = AgentRuntime(
            make_agent(config),
            keys,
            bus,
            last_step=config.last_step,
            realtime=config.realtime,
            mute_from=options.silent_from_step,
            network=config.network,
        )
        status = {"orchestrator": False, "lost": False, "ended": False}

        def on_orchestrator(key: str, alive: bool) -> None:
            status["orchestrator"] |= alive
            status["lost"] |= not alive

        def on_control(key: str, message: dict) -> None:
            status["ended"] |= message.get("command") in ("end", "abort")

        def on_malformed(key: str, error: ProtocolError) -> None:
            runtime.dropped["malformed"] += 1

        bus.watch_alive(keys.alive("orchestrator"), on_orchestrator)
        bus.subscribe(keys.control, on_control, JSON, on_malformed)
        bus.declare_alive(keys.alive(f"agent/{agent_id}"))  # after every subscription
        say(f"agent {agent_id}: run {run}, subscribed to {runtime.subscriptions}")
        started, cpu_start = time.monotonic(), time.process_time()
        reported = False
        with stepping():
            while not status["ended"]:
                try:
                    bus.pump(0.1)
                    runtime.advance()
                except ControllerError as exc:  # said in one line; the orchestrator reports it
                    say(str(exc), sys.stderr)
                    return EXIT_CONTROLLER
                if runtime.done and not reported:
                    reported = True
                    report = _report(runtime, config, time.process_time() - cpu_start)
                    bus.publish(keys.agent(agent_id, "diagnostics"), report, JSON)
                if status["ended"] or (status["lost"] and runtime.done):
                    break  # told so, or the orchestrator left after the last step: a normal end
                if status["lost"] or (
                    not status["orchestrator"] and time.monotonic() - started > 2
                ):
                    say(f"agent {agent_id}: lost the orchestrator, exiting", sys.stderr)
                    return EXIT_ORPHANED
                if options.parent_pid is not None and os.getppid() != options.parent_pid:
                    say(f"agent {agent_id}: parent process gone, exiting", sys.stderr)
                    return EXIT_ORPHANED
        return EXIT_OK
    finally:
        bus.close()


def _report(runtime: AgentRuntime, config: AgentConfig, cpu_s: float) -> dict:
    """End-of-run diagnostics of this process: CPU time of the run, dropped inputs and (on an
    impaired network) the fates of the shares it received, by fate."""
    last = runtime.last_step
    return {
        "k": last,
        "t": last * config.step,
        "kind": "agent_report",
        "cpu_s": cpu_s,
        "steps": last + 1,
        "dropped": dict(runtime.dropped),
        "links": dict(runtime.inbox.fates) if config.network else {},
    }


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return run_agent(options_from_args(build_parser().parse_args(argv)))
    except KeyboardInterrupt:  # Ctrl-C in the terminal reaches the whole process group
        return 130


if __name__ == "__main__":
    sys.exit(main())
