"""Real agent processes over real Zenoh sessions on loopback (issue: distributed co-simulation)."""

import json
import os
import signal
import threading
import time
from collections import defaultdict

import pytest
import zenoh
from mcap.reader import make_reader
from support import (
    METHODS,
    PAPER,
    RING,
    alive,
    assert_identical,
    progress,
    run_inprocess,
    start_run,
    step_messages,
    stepping,
    wait_for,
)

from controllers.comm.keys import Keys
from controllers.comm.messages import INPUT_BUNDLE, INPUT_CODEC
from controllers.comm.zenoh_bus import zenoh_config
from controllers.util.ranges import host_name
from orchestrator.analysis.reader import load_run
from orchestrator.launch.session import free_tcp_port
from orchestrator.run import RunOptions, run_scenario
from orchestrator.scenario.model import load_scenario


def run_both(scenario_path, overrides, tmp_path):
    sc = load_scenario(scenario_path, overrides)
    local = run_inprocess(sc, tmp_path / "inprocess")
    remote = run_scenario(sc, tmp_path / "lockstep", RunOptions(mode="lockstep"))
    assert local.fault is None and remote.fault is None, remote.fault
    return local, remote


@pytest.mark.parametrize("method", METHODS)
def test_zenoh_lockstep_equals_inprocess(method, tmp_path, fmu_path):
    local, remote = run_both(
        PAPER, [f"controller.method={method}", "simulation.duration=1.5"], tmp_path
    )
    assert_identical(local.mcap, remote.mcap)
    assert remote.summary.final_slot_error == local.summary.final_slot_error
    # the Foxglove scene (built in the recorder's writer thread) is part of the comparison
    assert {"/scene", "/tf", "/robot_1/errors"} <= {t for t, *_ in step_messages(remote.mcap)}


def test_zenoh_lockstep_equals_inprocess_on_an_impaired_network(tmp_path, fmu_path):
    faults = [
        "simulation.duration=1.5",
        "network.loss=0.3",
        "network.delay=[0, 6]",
        "network.burst.p_gb=0.02",
        "network.burst.p_bg=0.2",
        "network.max_age=20",
        "network.dropouts.4=[[0.5, 0.9]]",
    ]
    local, remote = run_both(PAPER, faults, tmp_path)
    assert_identical(local.mcap, remote.mcap)  # the /network topics too
    ages = load_run(remote.mcap).field("/network/robot_4_to_robot_1", "age")
    assert (ages == -1).any() and ages.max() > 6  # the faults did act
    # every agent's end-of-run report, typed in the summary and as it came in the log
    reports = remote.summary.agent_reports
    assert sorted(reports) == [1, 2, 3, 4]
    with remote.mcap.open("rb") as f:
        logged = {
            c.topic: json.loads(m.data)
            for _, c, m in make_reader(f).iter_messages()
            if c.topic.endswith("/diagnostics") and c.topic.startswith("/robot_")
        }
    last = load_scenario(PAPER, faults).simulation.last_step
    for i, report in reports.items():
        assert logged[f"/robot_{i}/diagnostics"] == report.to_dict()
        assert (report.k, report.steps, report.host) == (last, last + 1, str(i))
        if i != 4:  # the followers hear their in-neighbours over impaired links
            assert sum(report.links.values()) > 0 and report.links.get("lost", 0) > 0


@pytest.mark.parametrize("per_process", [1, 4])
def test_ring_of_six_followers_matches_and_agents_receive_only_their_in_neighbours(
    per_process, tmp_path, fmu_path
):
    """One process per agent, or hosts of 4 (agents 0-3 and 4-6, their frames bundled)."""
    sc = load_scenario(RING, ["simulation.duration=0.5"])
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    keys = Keys(f"ring-{os.getpid()}")
    # an open bus (secure=False) for the spy below; on a secured bus an outsider hears
    # nothing and an agent only its own inputs (test_security)
    options = RunOptions(
        mode="lockstep",
        listen=[endpoint],
        run_id=keys.run,
        secure=False,
        agents_per_process=per_process,
    )
    results = []
    run = threading.Thread(
        target=lambda: results.append(run_scenario(sc, tmp_path / "lockstep", options))
    )
    run.start()
    received: dict[int, set[int]] = defaultdict(set)
    delivered_to: dict[int, set[str]] = defaultdict(set)  # agent -> keys its frames came on

    def on_input(sample) -> None:  # a spy on every agent's (or host's) input frames
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        frames = INPUT_BUNDLE.decode(data) if "/host/" in key else [INPUT_CODEC.decode(data)]
        for frame in frames:
            received[frame.agent] |= {j for j, _ in frame.shares}
            delivered_to[frame.agent].add(key)

    spy = wait_for(lambda: _open_client(endpoint), 30, "the orchestrator to listen")
    try:
        subscribers = [
            spy.declare_subscriber(keys.agent_in("*"), on_input),
            spy.declare_subscriber(keys.host_in("*"), on_input),
        ]
        run.join(120)
        for subscriber in subscribers:
            subscriber.undeclare()
    finally:
        spy.close()
    (remote,) = results
    assert remote.fault is None
    assert_identical(run_inprocess(sc, tmp_path / "inprocess").mcap, remote.mcap)
    # every agent got the shares of its in-neighbours, and of no one else
    assert received == {i: set(sc.graph.in_neighbours(i)) for i in sc.ids}
    hosts = [sc.ids[n : n + per_process] for n in range(0, len(sc.ids), per_process)]
    for group in hosts:  # each host listens to its own input frames only, and gets them
        name = host_name(group)
        key = keys.agent_in(group[0]) if len(group) == 1 else keys.host_in(name)
        log = (tmp_path / "lockstep" / f"{name}.log").read_text()
        assert f"subscribed to ['{key}']" in log
        assert all(delivered_to[i] == {key} for i in group)
    assert len(list((tmp_path / "lockstep").glob("*.log"))) == len(hosts)


def _open_client(endpoint: str):
    try:
        return zenoh.open(zenoh_config("client", connect=[endpoint]))
    except zenoh.ZError:
        return None


@pytest.mark.serial  # it times how soon a fault is noticed
def test_killed_agent_is_reported_and_everything_stops(tmp_path, fmu_path):
    run_id = f"kill-{os.getpid()}"
    proc = start_run(tmp_path, run_id, overrides=["simulation.duration=60"])
    mcap = tmp_path / run_id / "run.mcap"
    pids, _ = stepping(proc)
    assert len(set(pids.values())) == 4
    # let the run get going, then kill agent 2 the hard way
    progress(proc, 1)
    os.kill(pids[2], signal.SIGKILL)
    killed = time.monotonic()
    _, err = proc.communicate(timeout=10)
    stopped = time.monotonic() - killed
    print(f"orchestrator exited {stopped:.2f} s after the kill")
    assert stopped < 2.0
    assert proc.returncode == 1
    assert "agent(s) [2]" in err and "step" in err
    wait_for(lambda: not any(alive(p) for p in pids.values()), 3, "no agent left")
    log = load_run(mcap)  # finished, readable up to the fault
    ks = log.field("/robot_1/state", "k")
    assert ks[0] == 0 and len(ks) > 100
    with mcap.open("rb") as f:
        faults = [
            json.loads(m.data)
            for _, _, m in make_reader(f).iter_messages(topics=["/diagnostics"])
            if json.loads(m.data)["kind"] == "fault"
        ]
    assert faults and faults[0]["agents"] == [2]
    detection = faults[0]
    assert detection["k"] <= ks[-1] + 1


def test_two_runs_at_once_do_not_interfere(tmp_path, fmu_path):
    runs = {"a": "smc", "b": "afsmc"}
    procs = {
        name: start_run(
            tmp_path,
            f"twin-{name}-{os.getpid()}",
            overrides=[f"controller.method={m}", "simulation.duration=1"],
        )
        for name, m in runs.items()
    }
    for proc in procs.values():
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
    for name, method in runs.items():
        sc = load_scenario(PAPER, [f"controller.method={method}", "simulation.duration=1"])
        local = run_inprocess(sc, tmp_path / f"local-{name}")
        assert_identical(local.mcap, tmp_path / f"twin-{name}-{os.getpid()}" / "run.mcap")
