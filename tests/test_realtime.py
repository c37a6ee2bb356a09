"""A real-time run of the paper scenario over Zenoh: latencies, misses and pacing recorded."""

import json
import re
import subprocess

import numpy as np
from mcap.reader import make_reader
from support import FORMATION, PAPER, ROOT

from orchestrator.analysis.reader import load_run


def test_realtime_run_records_latency_misses_and_pacing(tmp_path, fmu_path):
    out = tmp_path / "rt"
    done = subprocess.run(
        [
            *FORMATION,
            "run",
            str(PAPER),
            "--mode",
            "realtime",
            "--out",
            str(out),
            "--quiet",
            "--set",
            "simulation.duration=5",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    line = re.search(
        r"latency p50 ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms; (\d+) deadline misses; "
        r"(\d+) overruns; achieved real-time factor ([\d.]+)",
        done.stdout,
    )
    assert line, done.stdout
    p50, p99, worst = (float(line[i]) for i in (1, 2, 3))
    misses, factor = int(line[4]), float(line[6])
    assert 0 < p50 <= p99 <= worst < 1000  # ms: plausible, whatever this machine's speed
    assert 0.3 < factor <= 1.01  # paced by the wall clock: never faster than asked

    with (out / "run.mcap").open("rb") as f:
        records = [
            json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/diagnostics"])
        ]
    steps = [r for r in records if r["kind"] == "step"]
    (end,) = [r for r in records if r["kind"] == "run_end"]
    assert [r["k"] for r in steps] == list(range(5001))
    assert sum(len(r["misses"]) for r in steps) == misses == end["misses"]
    assert abs(end["latency_ms"]["p99"] - p99) < 1e-3  # printed with 3 decimals
    assert all(r["latency_ms"] is None or 0 < r["latency_ms"] < 1000 for r in steps)
    # the pacer sleeps: the orchestrator does not burn a core while it waits
    assert end["cpu_s"] < 0.95 * end["wall_s"]
    assert end["wall_s"] >= 5.0  # 5 s of sim time at factor 1 take at least 5 s

    log = load_run(out / "run.mcap")
    # a missed command is not in the log, the plant held the previous one; every state is
    commands = sum(len(log.field(f"/agent/{i}/cmd", "k")) for i in (1, 2, 3, 4))
    assert commands + misses == 4 * 5001
    assert np.array_equal(log.field("/agent/1/state", "k"), np.arange(5001))
