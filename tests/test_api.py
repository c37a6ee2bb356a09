"""The Python API through its public entry points: faults on a schedule (at exactly their
step, the same in every run, in-process and over Zenoh), the live handle, logs as data
frames, the assertions' messages, the pytest plugin and the notebook example."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from mcap_factory import converging_log
from support import PAPER, ROOT, assert_identical

from formation import RunEnded, load_scenario, open_log, run, start
from formation.testing import assert_formation, assert_no_misses, assert_recovered
from orchestrator.errors import SetupError, UsageError
from orchestrator.scenario.schema import ScenarioError

EVERY_FAULT = [
    {"kind": "silence", "agent": 2, "at": 0.5, "duration": 0.3},
    {"kind": "partition", "links": ["4->1"], "at": 0.6, "duration": 0.5},
    {"kind": "network", "step": 1200, "network": {"loss": 0.2}},
    {"kind": "freeze", "agent": 3, "at": 0.8},
    {"kind": "resume", "agent": 3, "at": 1.0},
    {"kind": "kill", "agent": 1, "at": 1.3},
]


def faulty(duration: float = 1.5):
    return load_scenario("paper", {"simulation.duration": duration, "faults": EVERY_FAULT})


# alone: under the load of a parallel suite its lockstep run once recorded other messages than
# in-process (a freeze, resume or kill racing the agent's process; not yet explained)
@pytest.mark.serial
def test_faults_act_at_their_step_and_every_run_records_the_same(tmp_path, fmu_path):
    sc = faulty()
    local = run(sc, tmp_path / "inprocess", mode="inprocess", on_agent_loss="hold")
    first = run(sc, tmp_path / "lockstep-1", on_agent_loss="hold")
    second = run(sc, tmp_path / "lockstep-2", on_agent_loss="hold")
    assert_identical(local.log_path, first.log_path)  # /events and /network included
    assert_identical(first.log_path, second.log_path)
    outcome = first.outcome
    assert outcome.completed and outcome.lost == {2: 500, 3: 800, 1: 1300}
    kinds = [(e.k, e.event, e.agents) for e in outcome.events if e.event != "partition"]
    assert kinds[:3] == [(500, "silence", (2,)), (500, "lost", (2,)), (500, "held", (2,))]
    assert (800, "back", (2,)) in kinds and (1000, "back", (3,)) in kinds
    assert (1300, "held", (1,)) in kinds
    log = first.log
    # the partition: 4->1 carries nothing from step 600 to 1100 (the link's record)
    fates = log.frame("/network/robot_4_to_robot_1")
    assert (fates.loc[0.6:1.099, "fate"] == 3).all() and (fates.loc[0.4:0.599, "fate"] == 0).all()
    assert (fates.loc[1.2:, "fate"] == 1).any()  # the network fault: loss from step 1200
    # a silenced or frozen agent's robot got no command of it in its window; a killed one none
    commands = log.command(2)["k"]
    assert not commands[(commands >= 500) & (commands < 800)].any() and commands.iloc[-1] == 1500
    assert log.command(1)["k"].iloc[-1] == 1299
    assert "lost: agent 2 at step 500" in log.ending
    assert log.events()["event"].tolist() == [e.event for e in outcome.events]


def test_a_fault_that_cannot_signal_its_agent_alone_is_refused(tmp_path, fmu_path):
    sc = load_scenario(PAPER, {"faults": [{"kind": "kill", "agent": 2, "at": 1.0}]})
    with pytest.raises(SetupError, match=r"the kill of agent 2 at step 1000: it shares its proc"):
        run(sc, tmp_path / "run", agents_per_process=4)


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ({"kind": "kill", "at": 1.0}, "faults.0: a kill names its agent"),
        ({"kind": "kill", "agent": 9, "at": 1.0}, "faults.0.agent: no agent 9"),
        ({"kind": "silence", "agent": 2, "at": 1.0}, "a silence needs a duration"),
        ({"kind": "resume", "agent": 2, "at": 1.0}, "agent 2 is not frozen at step 1000"),
        ({"kind": "partition", "links": ["3->1"], "at": 1, "duration": 1}, 'no link "3->1"'),
        ({"kind": "kill", "agent": 2, "at": 1.0, "step": 5}, "either at \\(s\\) or step"),
        ({"kind": "kill", "agent": 2, "at": 99.0}, "after the run's last step"),
        ({"kind": "network", "at": 1.0, "network": {"loss": 2}}, "faults.0.network: "),
    ],
)
def test_a_bad_fault_is_one_line_naming_it(fault, message):
    with pytest.raises(ScenarioError, match=message):
        load_scenario(PAPER, {"faults": [fault]})


def test_the_live_handle_watches_injects_and_stops(tmp_path, fmu_path):
    sc = load_scenario("paper", {"simulation.duration": 30.0})
    with start(sc, tmp_path / "live", on_agent_loss="hold") as live:
        live.wait_until(time=0.5)
        assert live.step >= 500 and live.state(4).x > 0.09  # the leader moves at 0.2 m/s
        assert live.command(1) is not None and live.command(1).k <= live.step
        live.kill_agent(3)
        live.partition(["4->1"], for_s=0.2)
        held = live.wait_until(predicate=lambda r: any(e.event == "held" for e in r.events()))
        kill = next(e for e in held.events() if e.event == "kill")
        assert kill.source == "handle" and kill.agents == (3,)
        with pytest.raises(ValueError, match="no link '3->1'"):
            live.partition(["3->1"], for_s=1.0)
        with pytest.raises(ValueError, match="no agent 7"):
            live.kill_agent(7)
    result = live.result()
    assert result.outcome.status == "interrupted" and result.outcome.reason == "stop()"
    assert result.outcome.lost == {3: kill.k}
    assert [e.event for e in result.log.event_list()][:2] == ["kill", "lost"]
    with pytest.raises(RunEnded):
        live.wait_until(step=10**6)


def test_the_live_handle_names_the_pid_of_each_agent_process_it_spawned(tmp_path, fmu_path):
    sc = load_scenario("paper", {"simulation.duration": 5.0})
    told = []

    def stepping(run_id, pids):
        told.append((run_id, dict(pids)))

    with start(sc, tmp_path / "hosts", agents_per_process=2, stepping=stepping) as live:
        pids = live.wait_until(step=1).agent_pids
        assert pids[1] == pids[2] != pids[3] == pids[4]
        for ids, pid in (("1-2", pids[1]), ("3-4", pids[3])):  # the hosts, as they were started
            args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            assert b"controllers.agent_process" in args
            assert args[args.index(b"--run") + 1] == live.run_id.encode()
            assert args[args.index(b"--ids") + 1] == ids.encode()
    assert told == [(live.run_id, pids)]  # the caller's `stepping` is called too
    with start(sc, tmp_path / "inprocess", mode="inprocess") as local:
        assert local.wait_until(step=1).agent_pids == {}


def test_leaving_the_block_on_an_error_stops_the_run_and_finishes_its_log(tmp_path, fmu_path):
    sc = load_scenario("paper", {"simulation.duration": 60.0})
    with pytest.raises(ZeroDivisionError), start(sc, tmp_path / "live") as live:
        live.wait_until(step=100)
        _ = 1 / 0
    assert not live.running
    assert open_log(tmp_path / "live" / "run.mcap").ending.startswith("interrupted")
    assert all("exiting" not in p.read_text() for p in live.result().agent_logs)


def test_open_log_reads_v1_and_v2_logs_alike(tmp_path, fmu_path):
    v2 = run(
        load_scenario("paper", {"simulation.duration": 0.5}), tmp_path / "v2", mode="inprocess"
    )
    v1 = open_log(converging_log(tmp_path / "v1.mcap"))  # JSON messages: format v1
    for log in (v2.log, v1):
        state = log.state(1)
        assert state.index.name == "t" and {"k", "x", "y", "vx", "vy"} <= set(state.columns)
        errors = log.slot_errors()
        assert list(errors.columns) == log.scenario.followers and len(errors) == len(state)
        assert log.events().empty
    table = v2.log.metrics_table()
    assert list(table.index) == [1, 2, 3]
    metrics = v2.metrics.followers[2].slot_error
    assert metrics.max == pytest.approx(v2.log.slot_errors()[2].max())
    assert table.loc[2, "max_t_s"] == metrics.max_t


def test_the_assertions_say_which_follower_when_and_by_how_much(tmp_path, fmu_path):
    result = run(
        load_scenario("paper", {"simulation.duration": 1.0}), tmp_path / "r", mode="inprocess"
    )
    said = r"follower 2 is [\d.]+ mm from its slot at t = 0\.000 s, [\d.]+ mm over the 5 mm"
    with pytest.raises(AssertionError, match=said):
        assert_formation(result, within=0.005)
    assert_formation(result, within=0.5)
    with pytest.raises(AssertionError, match="no event 'partition_end'"):
        assert_recovered(result, after_event="partition_end", within_s=1.0)
    with pytest.raises(AssertionError, match="not a real-time run"):
        assert_no_misses(result)


def test_the_plugin_names_the_kept_logs_of_a_failing_test(tmp_path, fmu_path):
    (tmp_path / "test_it.py").write_text(
        "def test_fails(formation_scenario, formation_run):\n"
        "    sc = formation_scenario.with_overrides({'simulation.duration': 0.2})\n"
        "    formation_run(sc, mode='inprocess')\n"
        "    assert False\n"
    )
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
        capture_output=True, text=True, cwd=tmp_path, timeout=120,
    )  # fmt: skip
    assert done.returncode == 1
    section = done.stdout.split("formation runs: the logs, kept")[1]
    log = section.split()[1]
    assert log.endswith("run-1/run.mcap") and open_log(log).ending.startswith("completed")


def test_a_real_time_test_is_skipped_saying_so_on_a_machine_whose_cores_are_taken(tmp_path):
    (tmp_path / "test_rt.py").write_text(
        "import pytest\n"
        "@pytest.mark.formation_realtime(deadline_ms=5.0)\n"
        "def test_rt():\n"
        "    raise AssertionError('not skipped')\n"
    )
    spin = [
        sys.executable,
        "-c",
        "import time\nend = time.time() + 20\nwhile time.time() < end: pass",
    ]
    busy = [subprocess.Popen(spin) for _ in range((os.cpu_count() or 1) + 2)]
    try:
        done = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", str(tmp_path)],
            capture_output=True, text=True, cwd=tmp_path, timeout=120,
        )  # fmt: skip
    finally:
        for proc in busy:
            proc.kill()
            proc.wait()
    assert done.returncode == 0, done.stdout
    assert "1 skipped" in done.stdout and "of a core (load average" in done.stdout


def test_the_notebook_example_plots_a_follower_and_prints_the_metrics(tmp_path, fmu_path):
    log = run(
        load_scenario("paper", {"simulation.duration": 2.0}), tmp_path / "r", mode="inprocess"
    )
    figure = tmp_path / "follower.png"
    done = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "notebook.py"), str(log.log_path),
         "--out", str(figure)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "completed (2001 steps)" in done.stdout and "steady_rms_m" in done.stdout
    assert figure.is_file()


def test_load_scenario_takes_an_example_a_file_and_overrides(tmp_path):
    assert load_scenario("paper").to_dict() == load_scenario(PAPER).to_dict()
    assert load_scenario("ring6", ["simulation.duration=2"]).simulation.duration == 2.0
    with pytest.raises(UsageError, match="no such scenario file"):
        load_scenario("nothing-of-the-kind")
