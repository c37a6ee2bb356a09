"""Nothing lost, nothing mislabelled: output directories held by one run, logs never
destroyed, the outcome recorded and reported, closed pipes and a full disk survived, a frozen
agent named, replay waiting for a listener."""

import contextlib
import json
import os
import re
import resource
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from support import (
    FORMATION,
    PAPER,
    ROOT,
    alive,
    besides_progress,
    pids_of,
    progress,
    read_line,
    run_inprocess,
    start_run,
    stepping,
    wait_for,
)

from orchestrator.analysis.reader import load_run
from orchestrator.analysis.report import write_paper_report, write_report
from orchestrator.recording.outdir import LOCK_NAME
from orchestrator.scenario.model import load_scenario


def formation(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*FORMATION, *args], capture_output=True, text=True, cwd=ROOT, timeout=120, **kw
    )


def holder(out: Path) -> int | None:
    """The pid of the run that holds the output directory `out`, as its lock file says."""
    try:
        return json.loads((out / LOCK_NAME).read_text())["pid"]
    except (OSError, ValueError, KeyError):
        return None


def outcome_of(mcap: Path) -> dict:
    with mcap.open("rb") as f:
        return {m.name: m.metadata for m in make_reader(f).iter_metadata()}["outcome"]


def test_an_output_directory_in_use_is_refused_at_once_naming_the_run(tmp_path, fmu_path):
    run_id = f"holder-{os.getpid()}"
    first = start_run(tmp_path, run_id, overrides=["simulation.duration=60"])
    out = tmp_path / run_id
    try:
        stepping(first)
        started = time.monotonic()
        second = formation("run", str(PAPER), "--out", str(out), "--overwrite", "--quiet")
        assert time.monotonic() - started < 10
        assert second.returncode == 2
        assert f"{out} is in use by another run: run {run_id} (pid {first.pid}" in second.stderr
        assert "Traceback" not in second.stderr
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=30)
    assert first.returncode == 130
    assert outcome_of(out / "run.mcap")["status"] == "interrupted"  # the first log is whole


def test_an_existing_log_is_never_destroyed(tmp_path, fmu_path):
    out = tmp_path / "run"
    short = ["--set", "simulation.duration=0.2", "--mode", "inprocess", "--quiet"]
    assert formation("run", str(PAPER), "--out", str(out), *short).returncode == 0
    good = (out / "run.mcap").read_bytes()
    again = formation("run", str(PAPER), "--out", str(out), *short)
    assert again.returncode == 2
    assert "run.mcap exists: give another --out, or --overwrite" in again.stderr
    assert (out / "run.mcap").read_bytes() == good
    # a run killed outright, even with --overwrite, leaves the earlier log as it was
    killed = subprocess.Popen(
        [*FORMATION, "run", str(PAPER), "--out", str(out), "--overwrite"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    progress(killed, 10)  # some chunks of its log written
    killed.kill()
    killed.wait()
    assert (out / "run.mcap").read_bytes() == good
    # the next run keeps what the killed one wrote, beside it, readable up to the kill
    assert formation("run", str(PAPER), "--out", str(out), "--overwrite", *short).returncode == 0
    (crashed,) = out.glob("run-*.crashed.mcap")
    with pytest.warns(UserWarning, match="truncated"):
        log = load_run(crashed)
    assert not log.complete and "cut short" in log.ending
    assert len(log.field("/robot_1/state", "k")) > 100
    assert (out / "run.mcap").read_bytes() != good  # replaced by a finished log only


def test_overwrite_replaces_a_log_only_with_a_completed_one(tmp_path, fmu_path):
    out = tmp_path / "run"
    short = ["--set", "simulation.duration=0.2", "--mode", "inprocess", "--quiet"]
    assert formation("run", str(PAPER), "--out", str(out), *short).returncode == 0
    good = (out / "run.mcap").read_bytes()
    # a run that fails: its log is kept beside the good one, which stays run.mcap
    diverging = ["--set", "agents.0.speed=1e5", "--overwrite"]
    failed = formation("run", str(PAPER), "--out", str(out), *short, *diverging)
    assert failed.returncode == 1
    (kept,) = out.glob("run-*.crashed.mcap")
    assert (
        f"{out / 'run.mcap'} is kept: this run did not complete (its log: {kept})" in failed.stdout
    )
    assert f"log: {kept}" in failed.stdout
    assert outcome_of(kept)["status"] == "failed"
    assert (out / "run.mcap").read_bytes() == good
    # a run interrupted (Ctrl-C): the same
    proc = start_run(tmp_path, "run", "--overwrite", overrides=["simulation.duration=60"])
    stepping(proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert (out / "run.mcap").read_bytes() == good
    interrupted = set(out.glob("run-*.crashed.mcap")) - {kept}
    assert [outcome_of(p)["status"] for p in interrupted] == ["interrupted"]
    # a run that completes replaces it
    assert formation("run", str(PAPER), "--out", str(out), *short, "--overwrite").returncode == 0
    assert outcome_of(out / "run.mcap")["status"] == "completed"
    assert (out / "run.mcap").read_bytes() != good and len(list(out.glob("*.crashed.mcap"))) == 2


@pytest.mark.parametrize("hard_links", [True, False])
def test_logs_kept_beside_never_replace_one_another(hard_links, tmp_path, monkeypatch):
    from orchestrator.recording import outdir

    monkeypatch.setattr(outdir.time, "strftime", lambda _format: "20250101-000000")  # one second
    if not hard_links:  # a file system without them (vfat, some network file systems)

        def no_link(*_args):
            raise PermissionError(1, "Operation not permitted")

        monkeypatch.setattr(outdir.os, "link", no_link)
    (tmp_path / "run-20250101-000000.crashed.mcap").write_bytes(b"there before")
    for n in range(3):  # three runs killed outright, each found by the next one
        (tmp_path / "run.mcap.part").write_bytes(b"cut %d" % n)
        with outdir.claim(tmp_path, f"run-{n}"):
            pass
    kept = {p.name: p.read_bytes() for p in tmp_path.glob("*.crashed.mcap")}
    assert kept == {
        "run-20250101-000000.crashed.mcap": b"there before",
        "run-20250101-000000-2.crashed.mcap": b"cut 0",
        "run-20250101-000000-3.crashed.mcap": b"cut 1",
        "run-20250101-000000-4.crashed.mcap": b"cut 2",
    }


def test_the_log_says_how_the_run_ended_and_the_reports_show_it(tmp_path, fmu_path):
    run_id = f"ending-{os.getpid()}"
    proc = start_run(tmp_path, run_id, overrides=["simulation.duration=60"])
    progress(proc, 1)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=30)
    mcap = tmp_path / run_id / "run.mcap"
    outcome = outcome_of(mcap)
    steps = int(outcome["steps"])
    assert outcome == {"status": "interrupted", "reason": "SIGINT", "steps": str(steps)}
    ending = f"interrupted at step {steps - 1} by SIGINT"
    assert load_run(mcap).ending == ending
    write_report(mcap, tmp_path / "report")
    head = (tmp_path / "report" / "report.md").read_text().splitlines()[:4]
    assert f"**Ended: {ending}.**" in head
    runs = {"smc_ndo": mcap}
    for method in ("smc", "afsmc"):
        sc = load_scenario(PAPER, ["simulation.duration=0.5", f"controller.method={method}"])
        runs[method] = run_inprocess(sc, tmp_path / method).mcap
    write_paper_report(runs, tmp_path / "paper")
    claims = (tmp_path / "paper" / "report.md").read_text().split("## Claim")[1:]
    assert len(claims) == 3
    for claim in claims:
        assert f"Runs: smc_ndo {ending}; smc completed (501 steps)" in claim


def test_closed_stdout_and_stderr_never_stop_a_run(tmp_path, fmu_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [*FORMATION, "run", str(PAPER), "--out", str(out), "--set", "simulation.duration=2"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # as `formation run … 2>&1 | head -1` does once it has its line
    proc.stderr.close()
    assert proc.wait(timeout=120) == 0
    assert outcome_of(out / "run.mcap") == {"status": "completed", "steps": "2001"}


@pytest.mark.parametrize("closed", [(1,), (2,), (0, 1, 2)], ids=[">&-", "2>&-", "all three"])
def test_a_run_started_with_closed_descriptors_runs_to_its_end(closed, tmp_path, fmu_path):
    out = tmp_path / "run"
    done = subprocess.run(
        [*FORMATION, "run", str(PAPER), "--out", str(out), "--set", "simulation.duration=0.5"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        preexec_fn=lambda: [os.close(fd) for fd in closed],  # as `formation run … >&-` does
    )
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    assert outcome_of(out / "run.mcap") == {"status": "completed", "steps": "501"}
    assert load_run(out / "run.mcap").field("/robot_1/state", "k").tolist() == list(range(501))
    if 1 not in closed:
        assert f"log: {out / 'run.mcap'}" in done.stdout


def test_closed_standard_descriptors_are_held_on_dev_null(tmp_path, fmu_path):
    """No file of the run takes their numbers (a message a library or a panic writes to
    descriptor 1 or 2 would land in it: the lock file, the log)."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [*FORMATION, "run", str(PAPER), "--out", str(out), "--set", "simulation.duration=5"],
        cwd=ROOT,
        preexec_fn=lambda: [os.close(fd) for fd in (0, 1, 2)],
    )
    try:
        wait_for(lambda: holder(out) == proc.pid, 60, "the run to hold its directory")
        held = [os.readlink(f"/proc/{proc.pid}/fd/{fd}") for fd in (0, 1, 2)]
    finally:
        assert proc.wait(timeout=120) == 0
    assert held == [os.devnull] * 3


def test_a_full_disk_under_standard_output_is_said_not_silenced(tmp_path):
    with open("/dev/full", "w") as full:
        done = subprocess.run(
            [*FORMATION, "scenario", "check", str(PAPER)],
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            timeout=60,
        )
    assert done.returncode == 1
    assert done.stderr == "error: No space left on device\n"


@pytest.mark.parametrize(
    ("limit", "code", "said"),
    [
        (0, 2, r"error: cannot write to \S+/run/\.formation\.lock: File too large"),
        (20_000, 1, r"error: File too large: \S*/DiffDriveRobot-\S*-fmu-\S+"),  # unpacking the FMU
    ],
)
def test_a_full_disk_at_the_start_names_the_file(limit, code, said, tmp_path, fmu_path):
    def small_disk() -> None:  # no file of this process tree may grow beyond `limit` bytes
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    done = subprocess.run(
        [*FORMATION, "run", str(PAPER), "--out", str(tmp_path / "run"), "--mode", "inprocess"],
        capture_output=True, text=True, cwd=ROOT, timeout=60, preexec_fn=small_disk,
    )  # fmt: skip
    assert done.returncode == code
    (line,) = done.stderr.splitlines()
    assert re.fullmatch(said, line), line


def test_a_full_disk_stops_the_run_with_a_message_and_a_readable_log(tmp_path, fmu_path):
    out, run_id = tmp_path / "run", f"full-{os.getpid()}"

    def small_disk() -> None:  # files of this process tree stop at 2 MB (EFBIG, as ENOSPC)
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (2_000_000, 2_000_000))

    done = subprocess.run(
        [*FORMATION, "run", str(PAPER), "--out", str(out), "--run-id", run_id],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        preexec_fn=small_disk,
    )
    assert done.returncode == 1
    lines = besides_progress(done.stderr)
    assert len(lines) == 1 and "Traceback" not in done.stderr
    assert f"cannot write the log {out / 'run.mcap'} (File too large)" in lines[0]
    pids = pids_of(done.stderr).values()
    assert len(pids) == 4 and not any(alive(p) for p in pids)  # and no agent is left behind
    with pytest.warns(UserWarning, match="truncated"):
        log = load_run(out / "run.mcap")
    k = log.field("/robot_1/state", "k")
    assert len(k) > 1000 and (k == range(len(k))).all()  # every step up to the failure
    assert "cut short" in log.ending


FROZEN_NAMED_WITHIN = 1.5  # s from a SIGSTOP to the line naming the agent: its 1 s lease


@pytest.mark.serial  # it times how soon a frozen agent is named
@pytest.mark.parametrize(("mode", "policy"), [("lockstep", "abort"), ("realtime", "hold")])
def test_a_frozen_agent_is_named_frozen_with_its_pid_within_its_lease(
    tmp_path, fmu_path, mode, policy
):
    """A real SIGSTOP: the agent's Zenoh lease (1 s) expires, its token vanishes, and the
    run names it at once (abort: the fault, once every process has stopped: the frozen one
    is killed, not waited for; hold: the notice, and the run goes on)."""
    run_id = f"frozen-{mode}-{os.getpid()}"
    args = ("--mode", mode, "--on-agent-loss", policy)
    proc = start_run(tmp_path, run_id, *args, overrides=["simulation.duration=60"])
    pids, _ = stepping(proc)
    progress(proc, 1)
    victim = pids[3]
    os.kill(victim, signal.SIGSTOP)
    frozen = time.monotonic()
    named = f"frozen: its process (pid {victim}) is alive but stopped"
    stream = proc.stderr if policy == "abort" else proc.stdout
    try:
        while named not in (line := read_line(stream, 30, f"a line naming agent 3 ({policy})")):
            assert line, proc.stderr.read()
        after = time.monotonic() - frozen
        if policy == "hold":
            proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
    finally:
        with contextlib.suppress(ProcessLookupError):  # the orchestrator may have killed it
            os.kill(victim, signal.SIGCONT)
        proc.kill()
    assert after < FROZEN_NAMED_WITHIN, f"named {after:.2f} s after its freeze"
    assert proc.returncode == 1 if policy == "abort" else "zero torque from then on" in line
    wait_for(lambda: not any(alive(p) for p in pids.values()), 10, "every agent to exit")


def test_replay_waits_for_a_subscriber_or_says_none_came(tmp_path, fmu_path):
    log = run_inprocess(load_scenario(PAPER, ["simulation.duration=2"]), tmp_path / "r").mcap
    started = time.monotonic()
    lonely = formation("replay", str(log), "--wait", "1.5", "--speed", "max")
    waited = time.monotonic() - started
    assert lonely.returncode == 1
    assert "no subscriber for formation/" in lonely.stderr and "within 1.5 s" in lonely.stderr
    assert waited >= 1.5
    # a log cut short (a crash) is replayed up to its break, like `report` reads it
    cut = tmp_path / "cut.mcap"
    data = log.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    quick = formation("replay", str(cut), "--wait", "0", "--speed", "max")
    assert quick.returncode == 0, quick.stderr
    sent = int(quick.stdout.split("sent ")[1].split()[0])
    with pytest.warns(UserWarning, match="truncated"):
        readable = load_run(cut)
    with log.open("rb") as f:
        total = make_reader(f).get_summary().statistics.message_count
    assert 0 < sent < total
    assert len(readable.field("/robot_1/state", "k")) > 0
    open_bus, broke = quick.stderr.splitlines(keepends=True)
    assert open_bus.startswith("warning: the replay's bus session (tcp/127.0.0.1:")
    assert broke == (
        f"warning: {cut} breaks off (EOFError: a record is cut off at byte "
        f"{quick.stderr.split('at byte ')[1].split(')')[0]}): replayed its {sent} messages "
        f"before the break (formation recover {cut} rewrites it whole)\n"
    )
    # a log cut before its first message, or corrupt: nothing to replay, one line, exit 2
    for bad, head in [("cut", data[:2000]), ("corrupt", data[:8] + bytes(range(256)) * 8)]:
        path = tmp_path / f"{bad}.mcap"
        path.write_bytes(head)
        nothing = formation("replay", str(path), "--wait", "0")
        assert nothing.returncode == 2 and "sent" not in nothing.stdout
        assert nothing.stderr.startswith(f"error: {path}: no message to replay: it breaks off ")
        assert len(nothing.stderr.splitlines()) == 1
    # a --connect endpoint where nothing listens: one line, exit 1
    with socket.socket() as closed:
        closed.bind(("127.0.0.1", 0))  # a port of no one
        port = closed.getsockname()[1]
        unreachable = formation("replay", str(log), "--connect", f"tcp/127.0.0.1:{port}")
    assert unreachable.returncode == 1
    assert unreachable.stderr == f"error: cannot reach tcp/127.0.0.1:{port}: nothing answered " \
        "within 5 s\n"  # fmt: skip


@pytest.mark.parametrize("mode", ["inprocess", "lockstep"])
def test_a_diverging_controller_is_a_fault_named_in_one_line(mode, tmp_path, fmu_path):
    out = tmp_path / mode
    diverging = ["--set", "agents.0.speed=1e5", "--set", "simulation.duration=0.3"]
    done = formation("run", str(PAPER), "--mode", mode, "--out", str(out), "--quiet", *diverging)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert "robot 1's inputs failed to compute" in line and "OverflowError" in line
    assert line.endswith("its state diverged")
    outcome = outcome_of(out / "run.mcap")
    assert outcome["status"] == "failed" and "robot 1's inputs failed" in outcome["reason"]
