"""The options of an agent process and its command line (light: imports nothing heavy, so
`formation --help` stays fast)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class AgentOptions:
    """How to run one agent process: the run and agent id, the Zenoh endpoints (a client
    session: everything goes through the hub, where the access control applies), its
    credentials (a file, "-" for standard input, or None with `insecure`), the parent process
    to follow (when spawned locally), how long to wait for the orchestrator, and an optional
    injected fault (alive but silent from a step on)."""

    run: str
    agent_id: int
    connect: Sequence[str]
    credentials: str | None = None
    insecure: bool = False
    parent_pid: int | None = None
    config_timeout: float = 30.0
    silent_from_step: int | None = None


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
    trust = parser.add_mutually_exclusive_group()
    trust.add_argument(
        "--credentials",
        metavar="FILE",
        help="this agent's credentials: the file `formation run --external-agents` or "
        "`formation secure init` wrote, or - to read them from standard input",
    )
    trust.add_argument(
        "--insecure", action="store_true", help="no authentication (a run started --insecure)"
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


def options_from_args(args: argparse.Namespace) -> AgentOptions:
    """The options of parsed `build_parser` arguments."""
    return AgentOptions(
        run=args.run,
        agent_id=args.id,
        connect=args.connect,
        credentials=args.credentials,
        insecure=args.insecure,
        parent_pid=args.parent_pid,
        config_timeout=args.config_timeout,
        silent_from_step=args.silent_from_step,
    )
