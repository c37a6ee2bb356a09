"""One robot's controller as its own OS process on the Zenoh bus (`formation agent`).

It needs only an endpoint, the run id and its agent id: it opens its own session, fetches its
configuration from the orchestrator's queryable, subscribes to its own state and its
in-neighbours' shares, declares its liveliness token and then answers every step.  It exits
at the end of the run, when told to, or within about a second of losing the orchestrator
(liveliness, or the parent process gone when it was spawned locally).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

from controllers.agent import make_agent
from controllers.bus import ZenohBus, zenoh_config
from controllers.protocol import Keys, ProtocolError, decode_json, encode_json
from controllers.runtime import AgentRuntime

EXIT_OK, EXIT_CONFIG, EXIT_ORPHANED = 0, 2, 3


def fetch_config(session: Any, keys: Keys, agent: int, timeout: float) -> dict:
    """Ask the orchestrator for this agent's configuration; retry until `timeout`."""
    deadline = time.monotonic() + timeout
    while True:
        for reply in session.get(keys.config(agent), timeout=min(2.0, timeout)):
            if reply.ok is not None:
                return decode_json(reply.ok.payload.to_bytes())
            raise ProtocolError(reply.err.payload.to_bytes().decode(errors="replace"))
        if time.monotonic() >= deadline:
            raise TimeoutError(
                f"no orchestrator answered {keys.config(agent)} within {timeout:g} s "
                "(wrong --run, --connect or --id?)"
            )
        time.sleep(0.1)


def run_agent(
    run: str,
    agent_id: int,
    connect: Sequence[str],
    mode: str = "client",
    listen: Sequence[str] = (),
    parent_pid: int | None = None,
    config_timeout: float = 30.0,
    silent_from_step: int | None = None,
) -> int:
    keys = Keys(run)
    import zenoh

    deadline = time.monotonic() + config_timeout
    while True:  # the orchestrator may not be up yet: an agent started by hand waits for it
        try:
            session = zenoh.open(zenoh_config(mode, listen=listen, connect=connect))
            break
        except zenoh.ZError as exc:
            if time.monotonic() > deadline:
                print(f"agent {agent_id}: cannot reach {list(connect)}: {exc}", file=sys.stderr)
                return EXIT_CONFIG
            time.sleep(0.2)
    bus = ZenohBus(session)
    try:
        try:
            config = fetch_config(session, keys, agent_id, max(deadline - time.monotonic(), 1.0))
        except (TimeoutError, ProtocolError) as exc:
            print(f"agent {agent_id}: {exc}", file=sys.stderr)
            return EXIT_CONFIG
        runtime = AgentRuntime(
            make_agent(config),
            keys,
            bus,
            last_step=int(config["steps"]),
            realtime=bool(config["realtime"]),
            mute_from=silent_from_step,
        )
        status = {"orchestrator": False, "lost": False, "ended": False}

        def on_orchestrator(key: str, alive: bool) -> None:
            status["orchestrator"] |= alive
            status["lost"] |= not alive

        def on_control(key: str, payload: bytes) -> None:
            try:
                command = decode_json(payload).get("command")
            except ProtocolError:
                runtime.dropped["malformed"] += 1
                return
            status["ended"] |= command in ("end", "abort")

        bus.watch_alive(keys.alive("orchestrator"), on_orchestrator)
        bus.subscribe(keys.control, on_control)
        bus.declare_alive(keys.alive(f"agent/{agent_id}"))  # after every subscription
        print(f"agent {agent_id}: run {run}, subscribed to {runtime.subscriptions}", flush=True)
        started, cpu_start = time.monotonic(), time.process_time()
        reported = False
        while not status["ended"]:
            bus.pump(0.1)
            if runtime.done and not reported:
                reported = True
                report = _report(runtime, config, time.process_time() - cpu_start)
                bus.publish(keys.agent(agent_id, "diagnostics"), report)
            if status["ended"] or (status["lost"] and runtime.done):
                break  # told so, or the orchestrator left after the last step: a normal end
            if status["lost"] or (not status["orchestrator"] and time.monotonic() - started > 2):
                print(f"agent {agent_id}: lost the orchestrator, exiting", file=sys.stderr)
                return EXIT_ORPHANED
            if parent_pid is not None and os.getppid() != parent_pid:
                print(f"agent {agent_id}: parent process gone, exiting", file=sys.stderr)
                return EXIT_ORPHANED
        return EXIT_OK
    finally:
        bus.close()


def _report(runtime: AgentRuntime, config: dict, cpu_s: float) -> bytes:
    """End-of-run diagnostics of this process: CPU time of the run and dropped inputs."""
    last = runtime.last_step
    return encode_json(
        {
            "k": last,
            "t": last * float(config["step"]),
            "kind": "agent_report",
            "cpu_s": cpu_s,
            "steps": last + 1,
            "dropped": dict(runtime.dropped),
        }
    )


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    parser = parser or argparse.ArgumentParser(prog="formation agent")
    parser.description = (
        "Run one robot's controller as a process on the Zenoh bus. It fetches its "
        "configuration from the orchestrator of run RUN, so it needs nothing else."
    )
    parser.add_argument("--run", required=True, help="run id printed by `formation run`")
    parser.add_argument("--id", type=int, required=True, help="agent id as in the scenario")
    parser.add_argument(
        "--connect",
        action="append",
        required=True,
        metavar="ENDPOINT",
        help="Zenoh endpoint of the orchestrator or a router, e.g. tcp/127.0.0.1:7447",
    )
    parser.add_argument(
        "--mode", choices=("client", "peer"), default="client", help="Zenoh session mode"
    )
    parser.add_argument(
        "--listen", action="append", default=[], metavar="ENDPOINT", help="(peer mode) listen"
    )
    parser.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    parser.add_argument(
        "--config-timeout",
        type=float,
        default=30.0,
        help="s to wait for the orchestrator to be reachable and serve the configuration",
    )
    parser.add_argument(
        "--silent-from-step",
        type=int,
        metavar="K",
        help="fault injection: stay alive but stop answering from step K on",
    )
    return parser


def run_from_args(args: argparse.Namespace) -> int:
    """Run the agent described by parsed `build_parser` arguments."""
    return run_agent(
        args.run,
        args.id,
        args.connect,
        args.mode,
        args.listen,
        args.parent_pid,
        args.config_timeout,
        args.silent_from_step,
    )


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return run_from_args(build_parser().parse_args(argv))
    except KeyboardInterrupt:  # Ctrl-C in the terminal reaches the whole process group
        return 130


if __name__ == "__main__":
    sys.exit(main())
