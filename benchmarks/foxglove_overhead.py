"""What the Foxglove scene and live stream cost a Zenoh lockstep run (issue 13).

    python benchmarks/foxglove_overhead.py [--duration 5] [--repeats 3]

The paper scenario over Zenoh in lockstep, each configuration in turn, `--repeats` rounds.
Per configuration: the wall time of the stepping loop as a ratio against the plain run (the
scene in the log, no server) of the same round, median over the rounds (the machine is
shared: pairing within a round cancels its slow swings); the CPU time of the orchestrator, of
the agents and of the client process (medians):
- no scene in the log (`scene.rate = 0`): what the scene costs;
- `--foxglove`, no client;
- `--foxglove`, one client subscribed to every topic and reading everything, with the step
  topics at the default 50 Hz, and at every step (`--foxglove-rate 0`);
- `--foxglove`, one client subscribed to every topic that never reads (a slow client).
Each client is a process of its own (as the Foxglove app is), written from the protocol with
the `websockets` package; the run starts stepping once it has subscribed.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from orchestrator.run import RunOptions, free_tcp_port, run_scenario
from orchestrator.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.toml"
CLIENT = """
import json, sys, time
from websockets.sync.client import connect
url, reads = sys.argv[1], sys.argv[2] == "read"
for _ in range(200):
    try:
        ws = connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], legacy=True)
        break
    except OSError:
        time.sleep(0.05)
channels = {}
while len(channels) < 21:  # /scene, /tf, 3 errors, 4 x 4 step topics
    message = json.loads(ws.recv(timeout=10))
    if message["op"] == "advertise":
        channels |= {c["topic"]: c["id"] for c in message["channels"]}
subs = [{"id": n, "channelId": c} for n, c in enumerate(channels.values())]
ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
print("subscribed", len(subs), flush=True)
count = 0
try:
    while True:
        if reads:
            ws.recv(timeout=120)
            count += 1
        else:
            time.sleep(1)
except Exception:
    pass
print("received", count, time.process_time(), flush=True)
"""
CONFIGS = (
    "plain",
    "no scene",
    "server, no client",
    "reading client",
    "reading client, every step",
    "slow client",
)


@dataclass
class Figures:
    wall: float  # s, the stepping loop
    orchestrator_cpu: float  # s
    agents_cpu: float  # s, all agent processes
    client_cpu: float  # s
    received: int  # messages the client read


def one_run(config: str, duration: float, out: Path) -> Figures:
    rate = 0 if config == "no scene" else 50
    sc = load_scenario(PAPER, [f"simulation.duration={duration}", f"scene.rate={rate}"])
    client: subprocess.Popen | None = None
    foxglove = None
    if config not in ("plain", "no scene"):
        foxglove = ("127.0.0.1", free_tcp_port())

    def on_notice(text: str) -> None:
        nonlocal client
        if text.startswith("Foxglove: ") and "client" in config and "no client" not in config:
            reads = "read" if config.startswith("reading") else "stall"
            url = f"ws://127.0.0.1:{foxglove[1]}"
            client = subprocess.Popen(
                [sys.executable, "-c", CLIENT, url, reads], stdout=subprocess.PIPE, text=True
            )
            assert client.stdout is not None
            line = client.stdout.readline()
            assert line.startswith("subscribed"), line

    live_rate = 0.0 if config.endswith("every step") else 50.0
    options = RunOptions(
        mode="lockstep", foxglove=foxglove, foxglove_rate=live_rate, notice=on_notice
    )
    result = run_scenario(sc, out, options)
    if result.fault is not None:
        raise SystemExit(f"{config}: {result.fault}")
    received, client_cpu = 0, 0.0
    if client is not None:
        try:
            tail, _ = client.communicate(timeout=30)
            if "received" in tail:
                received, client_cpu = int(tail.split()[-2]), float(tail.split()[-1])
        except subprocess.TimeoutExpired:
            client.kill()
    summary = result.summary
    agents = sum(float(r.get("cpu_s", 0.0)) for r in summary.agent_reports.values())
    return Figures(summary.wall_time, summary.cpu_time, agents, client_cpu, received)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    runs: dict[str, list[Figures]] = {c: [] for c in CONFIGS}
    ratios: dict[str, list[float]] = {c: [] for c in CONFIGS}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for n, config in enumerate(CONFIGS):
                figures = one_run(config, args.duration, Path(tmp) / f"{rep}-{n}")
                runs[config].append(figures)
                ratios[config].append(figures.wall / runs["plain"][-1].wall)
                print(f"round {rep + 1}: {config}: {figures}", flush=True)
    median = statistics.median
    print(f"\npaper scenario, lockstep over Zenoh, {args.duration:g} s, {args.repeats} rounds")
    print(
        "| configuration | wall / plain (median of rounds) | ms/step | CPU [s]: orchestrator, "
        "agents, client | client read |"
    )
    print("| --- | --- | --- | --- | --- |")
    steps = round(args.duration * 1000) + 1
    for config in CONFIGS:
        f = runs[config]
        cpu = [median(getattr(x, name) for x in f) for name in Figures.__annotations__][1:4]
        print(
            f"| {config} | {median(ratios[config]):.3f} | "
            f"{1e3 * median(x.wall for x in f) / steps:.3f} | "
            f"{cpu[0]:.2f}, {cpu[1]:.2f}, {cpu[2]:.2f} | {median(x.received for x in f):.0f} |"
        )


if __name__ == "__main__":
    main()
