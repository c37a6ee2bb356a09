"""Co-simulation overhead: wall time per lockstep step in-process and over Zenoh, and a bare
Zenoh ping-pong round trip between two processes, measured in one run on this machine.

    python benchmarks/cosim_overhead.py [--duration 3] [--pings 3000]

Prints the figures and the ratios (Zenoh step / in-process step, Zenoh step / round trip).
"""

from __future__ import annotations

import argparse
import os
import queue
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

from controllers.comm.zenoh_bus import zenoh_config
from orchestrator.master import RunSummary
from orchestrator.run import RunOptions, free_tcp_port, run_scenario
from orchestrator.scenario import load_scenario

PAPER = Path(__file__).parents[1] / "scenarios" / "paper.toml"


def echo_process(endpoint: str) -> None:
    """The far end of the ping-pong: a client session that answers every ping."""
    session = zenoh.open(zenoh_config("client", connect=[endpoint]))
    inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    pub = session.declare_publisher("bench/pong", express=True)
    sub = session.declare_subscriber("bench/ping", lambda s: inbox.put(s.payload.to_bytes()))
    ready = session.liveliness().declare_token("bench/echo")
    while (msg := inbox.get()) != b"stop":
        pub.put(msg)
    del sub, ready
    session.close()


def ping_pong(pings: int) -> list[float]:
    """Round-trip times [s] of `pings` messages between this process and an echo process."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = zenoh.open(zenoh_config("peer", listen=[endpoint]))
    inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    echo_up: queue.SimpleQueue[bool] = queue.SimpleQueue()
    sub = session.declare_subscriber("bench/pong", lambda s: inbox.put(s.payload.to_bytes()))
    watch = session.liveliness().declare_subscriber(
        "bench/echo", lambda s: echo_up.put(True), history=True
    )
    child = subprocess.Popen([sys.executable, __file__, "--echo", endpoint])
    echo_up.get(timeout=30)
    pub = session.declare_publisher("bench/ping", express=True)
    times = []
    payload = b'{"k":1,"t":0.001,"x":0.1,"y":0.2,"theta":0.3,"v":0.4,"omega":0.5,"vx":0.6}'
    for n in range(pings + 200):
        start = time.perf_counter()
        pub.put(payload)
        inbox.get(timeout=5)
        if n >= 200:  # warm-up
            times.append(time.perf_counter() - start)
    pub.put(b"stop")
    child.wait(10)
    del sub, watch
    session.close()
    return times


def timed_run(mode: str, duration: float) -> RunSummary:
    """The paper scenario run once in `mode`; its summary holds the timings."""
    sc = load_scenario(PAPER, [f"simulation.duration={duration}"])
    with tempfile.TemporaryDirectory() as out:
        result = run_scenario(sc, Path(out), RunOptions(mode=mode))
    if result.fault is not None:
        raise SystemExit(f"{mode} run failed: {result.fault}")
    return result.summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=3.0, help="simulated s per run")
    parser.add_argument("--pings", type=int, default=3000, help="ping-pong round trips")
    parser.add_argument("--echo", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo:
        echo_process(args.echo)
        return
    local = timed_run("inprocess", args.duration)
    remote = timed_run("lockstep", args.duration)
    inprocess = local.wall_time / local.steps
    lockstep = remote.wall_time / remote.steps
    rtts = ping_pong(args.pings)
    rtt = statistics.median(rtts)
    print(f"paper scenario, {args.duration:g} s simulated ({round(args.duration / 0.001)} steps)")
    print(f"  in-process step         {1e3 * inprocess:8.3f} ms")
    print(f"  Zenoh lockstep step     {1e3 * lockstep:8.3f} ms")
    print(
        f"  Zenoh round trip        {1e3 * rtt:8.3f} ms (median of {len(rtts)}, "
        f"p90 {1e3 * statistics.quantiles(rtts, n=10)[-1]:.3f} ms)"
    )
    print(f"  Zenoh step / in-process step  {lockstep / inprocess:6.2f}")
    print(f"  Zenoh step / round trip       {lockstep / rtt:6.2f}   (target <= 1.5)")
    print(f"  (Zenoh step - in-process step) / round trip  {(lockstep - inprocess) / rtt:6.2f}")
    steps = remote.steps
    busy = (remote.wall_time - remote.wait_time) / steps
    agent_cpu = {i: r["cpu_s"] / steps for i, r in sorted(remote.agent_reports.items())}
    print("where a Zenoh step goes (per step):")
    print(f"  master busy (FMUs, codec, MCAP)  {1e3 * busy:8.3f} ms")
    print(f"  master waiting for the agents    {1e3 * remote.wait_time / steps:8.3f} ms")
    for i, cpu in agent_cpu.items():
        print(f"  agent {i} CPU                      {1e3 * cpu:8.3f} ms")
    total_cpu = busy + sum(agent_cpu.values())
    print(
        f"  CPU of all processes {1e3 * total_cpu:.3f} ms on {os.cpu_count()} cores: "
        f"a lower bound of {1e3 * total_cpu / (os.cpu_count() or 1):.3f} ms per step"
    )


if __name__ == "__main__":
    main()
