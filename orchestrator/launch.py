"""Launching the agents of a run: the configuration server, local agent processes, and the
wait until every agent is alive on the bus."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from controllers.comm.bus import Bus
from controllers.comm.keys import Keys
from orchestrator.master import Master, RunFault


def serve_configs(session: Any, keys: Keys, configs: Mapping[int, bytes]) -> Any:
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
