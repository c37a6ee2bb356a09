"""Faults with real processes over real Zenoh: lost agents (abort/hold), a lost orchestrator,
Ctrl-C, a hung agent, and malformed or foreign messages on a run's keys."""

import json
import math
import os
import signal
import struct
import threading
import time
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader
from support import (
    PAPER,
    agent_credentials,
    alive,
    assert_identical,
    progress,
    read_line,
    run_inprocess,
    start_agent,
    start_run,
    stepping,
    wait_for,
)

from controllers.comm.bus import LocalBus
from controllers.comm.keys import Keys
from controllers.comm.messages import (
    COMMAND,
    INPUT_CODEC,
    OUTPUT_CODEC,
    SHARE,
    STATE,
    Command,
    Encoded,
    Input,
    Output,
    Share,
    State,
)
from controllers.comm.zenoh_bus import zenoh_config
from orchestrator.analysis.reader import load_run
from orchestrator.analysis.report import write_report
from orchestrator.launch.session import free_tcp_port
from orchestrator.scenario.model import load_scenario


def diagnostics(mcap: Path, kind: str) -> list[dict]:
    with mcap.open("rb") as f:
        records = [
            json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/diagnostics"])
        ]
    return [r for r in records if r["kind"] == kind]


@pytest.mark.serial  # it times how soon a fault is noticed
def test_hold_policy_keeps_the_run_going(tmp_path, fmu_path):
    run_id = f"hold-{os.getpid()}"
    proc = start_run(
        tmp_path, run_id, "--on-agent-loss", "hold", overrides=["simulation.duration=4"]
    )
    mcap = tmp_path / run_id / "run.mcap"
    victim = stepping(proc)[0][3]
    progress(proc, 1)  # some steps
    os.kill(victim, signal.SIGKILL)
    killed = time.monotonic()
    line = read_line(proc.stdout, 5, "notice of the lost agent")
    detected = time.monotonic() - killed
    assert "agent 3 lost at step" in line
    # told without waiting for the process: it was killed, so it is gone already
    assert f"its process (pid {victim}) exited with code -9" in line
    assert detected < 1.0, f"loss noticed after {detected:.2f} s"
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "agent 3 lost at step" in out and "held" in out
    log = load_run(mcap)
    (fault,) = diagnostics(mcap, "fault")
    lost_at = fault["k"]
    assert fault["agents"] == [3] and 0 < lost_at < 4000
    # the outcome and the report's first lines name the agent lost, though the run completed
    assert log.outcome["status"] == "completed" and list(json.loads(log.outcome["lost"])) == ["3"]
    write_report(mcap, tmp_path / "report")
    first = (tmp_path / "report" / "report.md").read_text().splitlines()[:3]
    assert first[2].startswith("**Ended: completed (4001 steps); lost: agent 3 at step ")
    assert log.field("/robot_1/state", "k")[-1] == 4000  # the run went to the end
    assert log.field("/robot_3/cmd", "k")[-1] < lost_at  # no command of agent 3 after
    # its stand-in share carries the robot's real state with u = 0
    k = log.field("/robot_3/share", "k")
    assert k[-1] == 4000
    after = k > lost_at
    assert not log.field("/robot_3/share", "ux")[after].any()
    assert (
        log.field("/robot_3/share", "x")[after] == log.field("/robot_3/state", "x")[after]
    ).all()


@pytest.mark.serial  # it times how soon a fault is noticed
def test_agents_exit_when_the_orchestrator_dies(tmp_path, fmu_path):
    run_id = f"orphans-{os.getpid()}"
    proc = start_run(tmp_path, run_id, overrides=["simulation.duration=60"])
    pids = set(stepping(proc)[0].values())
    assert len(pids) == 4 and all(alive(p) for p in pids)
    proc.kill()
    proc.wait()
    killed = time.monotonic()
    wait_for(lambda: not any(alive(p) for p in pids), 5, "every agent to exit")
    assert time.monotonic() - killed < 2.0


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_stops_every_process_and_finishes_the_log(signum, tmp_path, fmu_path):
    run_id = f"stop{signum}-{os.getpid()}"
    proc = start_run(tmp_path, run_id, overrides=["simulation.duration=60"])
    mcap = tmp_path / run_id / "run.mcap"
    pids, _ = stepping(proc)
    progress(proc, 1)  # some steps
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 130 and "interrupted" in err
    assert len(pids) == 4 and not any(alive(p) for p in pids.values())
    with mcap.open("rb") as f:
        assert make_reader(f).get_summary() is not None  # finished, indexed
    # every message intact (the signal takes effect between steps, not inside a write)
    assert len(load_run(mcap).field("/robot_1/state", "k")) > 100


def test_a_hung_agent_is_named_by_the_step_timeout(tmp_path, fmu_path):
    run_id = f"hang-{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    proc = start_run(
        tmp_path,
        run_id,
        "--external-agents",
        "--listen",
        endpoint,
        "--step-timeout",
        "1",
        overrides=["simulation.duration=5"],
    )
    agents = [
        start_agent(
            run_id,
            i,
            endpoint,
            "--credentials",
            str(agent_credentials(tmp_path / run_id, i)),
            *(["--silent-from-step", "300"] if i == 2 else []),
        )
        for i in (1, 2, 3, 4)
    ]
    try:
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 1
        assert "step 300" in err and "no command from agent(s) [2] within 1 s" in err
        for a in agents:  # the silent one too: it is alive, so it is told the run ended
            assert a.wait(timeout=5) == 0
    finally:
        for a in agents:
            a.kill()
            a.wait()
    (fault,) = diagnostics(tmp_path / run_id / "run.mcap", "fault")
    assert fault["k"] == 300 and fault["agents"] == [2]


def bad_payloads(agent: int) -> dict[str, list[bytes]]:
    """Garbage, foreign frames, frames of steps no one waits for and NaNs, by key kind."""
    state = Encoded(STATE, State(10**7, 0.5, *[0.5] * 7))
    cmd = Command(0, 0.5, *[0.5] * 8)
    share = Share(0, 0.5, *[0.5] * 10)

    def output(k, who=agent):
        out = Output(who, Encoded(COMMAND, cmd._replace(k=k)), Encoded(SHARE, share._replace(k=k)))
        return OUTPUT_CODEC.encode(out)

    nan = OUTPUT_CODEC.encode(
        Output(agent, Encoded(COMMAND, cmd._replace(k=3)), Encoded(SHARE, share._replace(k=3)))
    )
    nan = nan[:32] + struct.pack("<d", math.nan) + nan[40:]
    garbage = [b"\x00\xff garbage", b"[1,2,3]", json.dumps({"k": 5, "hello": "world"}).encode()]
    return {
        "in": [
            *garbage,
            INPUT_CODEC.encode(Input(agent, state, ())),
            INPUT_CODEC.encode(Input(agent + 10, state, ())),
        ],
        "out": [*garbage, output(10**7), output(0), output(5, who=agent + 10), nan],
        "state": garbage,
    }


def flood(run_id: str, endpoint: str, stop: threading.Event, sent: list[int]) -> None:
    """Bad payloads on every key of the run's agents."""
    keys = Keys(run_id)
    session = zenoh.open(zenoh_config("client", connect=[endpoint]))
    targets = []
    for agent in (1, 2, 3, 4):
        payloads = bad_payloads(agent)
        targets += [
            (keys.agent_in(agent), payloads["in"]),
            (keys.agent_out(agent), payloads["out"]),
            (keys.agent(agent, "state"), payloads["state"]),
        ]
    try:
        while not stop.is_set():
            for key, payloads in targets:
                for payload in payloads:
                    session.put(key, payload)
                    sent[0] += 1
            time.sleep(0.01)
    finally:
        session.close()


def test_malformed_and_foreign_messages_are_dropped_counted_and_never_applied(tmp_path, fmu_path):
    run_id = f"flood-{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    overrides = ["simulation.duration=1.5"]
    proc = start_run(tmp_path, run_id, "--listen", endpoint, "--insecure", overrides=overrides)
    # an open bus (--insecure), so that the garbage reaches every agent too (a secured run
    # keeps the flooder out: test_security); foreign messages of steps already past, never
    # of the step in progress: without authentication those cannot be told from the agent's
    # own (README, Security)
    progress(proc, 10)  # past the steps of the frames it sends
    stop, sent = threading.Event(), [0]
    flooder = threading.Thread(target=flood, args=(run_id, endpoint, stop, sent))
    flooder.start()
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        stop.set()
        flooder.join()
    assert proc.returncode == 0, err
    assert sent[0] > 1000
    mcap = tmp_path / run_id / "run.mcap"
    (drops,) = diagnostics(mcap, "drops")
    assert sum(drops["master"].values()) > 100
    for reason in ("malformed", "wrong_step", "late", "foreign"):
        assert drops["master"].get(reason, 0) > 0, reason
    for agent in ("1", "2", "3", "4"):
        for reason in ("malformed", "wrong_step", "foreign"):
            assert drops["agents"][agent].get(reason, 0) > 0, (agent, reason)
    # nothing of it reached a plant: the data equal those of a clean in-process run
    local = run_inprocess(load_scenario(PAPER, overrides), tmp_path / "clean").mcap
    assert_identical(local, mcap)


def test_agents_that_never_join_are_named(tmp_path, fmu_path):
    run_id = f"nojoin-{os.getpid()}"
    proc = start_run(
        tmp_path,
        run_id,
        "--external-agents",
        "--join-timeout",
        "1",
        overrides=["simulation.duration=1"],
    )
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 1
    assert "agents 1-4 did not come alive within 1 s" in err


class EchoingBus(LocalBus):
    """An in-process bus that delivers every output frame of agent 1 twice."""

    def publish(self, key, message, codec):
        super().publish(key, message, codec)
        if key.endswith("/agent/1/out"):
            super().publish(key, message, codec)


def test_a_second_frame_of_the_step_in_progress_is_counted_as_a_duplicate(
    tmp_path, fmu_path, monkeypatch
):
    sc = load_scenario(PAPER, ["simulation.duration=0.2"])
    clean = run_inprocess(sc, tmp_path / "clean")
    monkeypatch.setattr("orchestrator.run.LocalBus", EchoingBus)
    echoed = run_inprocess(sc, tmp_path / "echoed")
    assert echoed.summary.dropped == {"duplicate": echoed.summary.steps}  # the README's word
    assert_identical(clean.mcap, echoed.mcap)
