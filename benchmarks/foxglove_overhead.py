"""What the Foxglove scene and live stream cost a Zenoh lockstep run (issue 13).

    python benchmarks/foxglove_overhead.py [--duration 5] [--repeats 3]

The paper scenario over Zenoh in lockstep, each configuration in turn, `--repeats` rounds;
the wall time of the stepping loop, medians, as ratios against the plain run (the scene in
the log, no server):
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
print("received", count, flush=True)
"""
CONFIGS = (
    "plain",
    "no scene",
    "server, no client",
    "reading client",
    "reading client, every step",
    "slow client",
)


def one_run(config: str, duration: float, out: Path) -> tuple[float, float, int]:
    """(wall time of the stepping loop [s], the orchestrator's CPU time in it [s], messages
    the client received)."""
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
    received = 0
    if client is not None:
        try:
            tail, _ = client.communicate(timeout=30)
            received = int(tail.split()[-1]) if "received" in tail else 0
        except subprocess.TimeoutExpired:
            client.kill()
    return result.summary.wall_time, result.summary.cpu_time, received


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    walls: dict[str, list[float]] = {c: [] for c in CONFIGS}
    cpus: dict[str, list[float]] = {c: [] for c in CONFIGS}
    received: dict[str, list[int]] = {c: [] for c in CONFIGS}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for n, config in enumerate(CONFIGS):
                wall, cpu, got = one_run(config, args.duration, Path(tmp) / f"{rep}-{n}")
                walls[config].append(wall)
                cpus[config].append(cpu)
                received[config].append(got)
                print(f"round {rep + 1}: {config}: {wall:.2f} s, client got {got}", flush=True)
    base = statistics.median(walls["plain"])
    steps = round(args.duration * 1000) + 1
    print(f"\npaper scenario, lockstep over Zenoh, {args.duration:g} s, medians of {args.repeats}")
    print("| configuration | wall [s] | ms/step | / plain | client received |")
    print("| --- | --- | --- | --- | --- |")
    for config in CONFIGS:
        wall = statistics.median(walls[config])
        got = statistics.median(received[config]) if received[config] else 0
        print(
            f"| {config} | {wall:.2f} | {1e3 * wall / steps:.3f} | {wall / base:.3f} | {got:.0f} |"
        )


if __name__ == "__main__":
    main()
