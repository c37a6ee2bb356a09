"""`formation paper` end to end on a short scenario, and `formation replay` onto real Zenoh."""

import contextlib
import queue
import subprocess
import sys
import time
from pathlib import Path

import zenoh

from controllers.comm.zenoh_bus import zenoh_config
from orchestrator.replay import recorded_messages
from orchestrator.run import RunOptions, free_tcp_port, run_scenario
from orchestrator.scenario import load_scenario

ROOT = Path(__file__).parents[1]
PAPER = ROOT / "scenarios" / "paper.toml"
FORMATION = [sys.executable, "-m", "orchestrator.cli"]


def test_paper_command_writes_the_claims_report(tmp_path, fmu_path):
    out = tmp_path / "paper"
    done = subprocess.run(
        [*FORMATION, "paper", "--set", "simulation.duration=0.6", "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    for method in ("smc_ndo", "smc", "afsmc"):
        assert (out / method / "run.mcap").stat().st_size > 10_000
        assert (out / method / "agent-1.log").exists()  # it ran distributed
    report = (out / "report.md").read_text()
    for title in ("converge", "chatters less", "smaller control action"):
        assert title in report
    assert "holds" in report  # a verdict per claim, with numbers
    assert (out / "comparison.md").exists() and list(out.glob("*.png"))
    assert done.stdout.count("claim: ") == 3


def subscribe_all(run_id: str, endpoint: str):
    session = zenoh.open(zenoh_config("peer", listen=[endpoint]))
    got: queue.SimpleQueue = queue.SimpleQueue()
    sub = session.declare_subscriber(
        f"formation/{run_id}/**", lambda s: got.put((str(s.key_expr), s.payload.to_bytes()))
    )
    return session, sub, got


def test_replay_delivers_every_message_in_order(tmp_path, fmu_path):
    sc = load_scenario(PAPER, ["simulation.duration=0.3"])
    log = run_scenario(sc, tmp_path / "run", RunOptions(mode="inprocess")).mcap
    expected = [(f"formation/again{t}", data) for t, _, data in recorded_messages(log)]
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    session, sub, got = subscribe_all("again", endpoint)
    try:
        started = time.monotonic()
        done = subprocess.run(
            [
                *FORMATION,
                "replay",
                str(log),
                "--run",
                "again",
                "--speed",
                "1",
                "--connect",
                endpoint,
            ],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=60,
        )
        assert done.returncode == 0, done.stderr
        elapsed = time.monotonic() - started
        received = []
        deadline = time.monotonic() + 5
        while len(received) < len(expected) and time.monotonic() < deadline:
            with contextlib.suppress(queue.Empty):
                received.append(got.get(timeout=0.2))
    finally:
        sub.undeclare()
        session.close()
    assert len(received) == len(expected) > 300 * 16
    assert sum(len(p) for _, p in received) == sum(len(p) for _, p in expected)
    assert received == expected
    assert elapsed >= 0.3  # paced by sim time at speed 1
    assert f"sent {len(expected)} messages" in done.stdout


def test_replay_rejects_a_file_that_is_not_mcap(tmp_path):
    bogus = tmp_path / "bogus.mcap"
    bogus.write_bytes(b"definitely not an mcap file")
    done = subprocess.run(
        [*FORMATION, "replay", str(bogus), "--wait", "0"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert done.returncode == 2
    assert "bogus.mcap: not a readable MCAP log" in done.stderr
