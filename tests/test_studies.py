"""Studies: `formation sweep` and `formation paper --seeds` with real worker processes, a real
Dask scheduler and workers on loopback, interruption, a killed worker and a resumed sweep."""

import csv
import errno
import math
import os
import pickle
import signal
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import mcap_factory as factory
import pyarrow.parquet as pq
import pytest
from support import FORMATION, PAPER, RING, ROOT, wait_for

from controllers.comm.keys import link_topic
from controllers.comm.links import DELIVERED, LOST
from orchestrator.analysis.metrics import run_metrics
from orchestrator.analysis.reader import load_run
from orchestrator.errors import LogError, UsageError
from orchestrator.scenario.model import load_scenario
from orchestrator.studies import worker
from orchestrator.studies.executors import DaskCluster, LocalPool, WorkerLost
from orchestrator.studies.figures import (
    BOUND,
    FIGURE_METRICS,
    axis_label,
    key_name,
    sweep_figure,
)
from orchestrator.studies.paper import aggregate_rows
from orchestrator.studies.plan import Axis, Plan, RunSpec, parse_seeds, split_values
from orchestrator.studies.stats import describe
from orchestrator.studies.sweep import run_sweep
from orchestrator.studies.table import ResultsTable, format_cell, parse_cell
from orchestrator.studies.worker import (
    BOUND_SUFFICIENT,
    BOUND_THEOREM1,
    flatten,
    metric_columns,
    metrics_of,
    unflatten,
)

# two κ × a disturbance that overflows (a run that raises) × two seeds: 8 short runs
GRID = [
    "--grid",
    "controller.smc_ndo.kappa=0.2,0.4",
    "--grid",
    "agents.0.speed=0.0,1e5",  # a robot started at 100 km/s: its controller overflows
]
SHORT = ["--set", "simulation.duration=0.3"]


def formation(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*FORMATION, *args], capture_output=True, text=True, cwd=ROOT, timeout=timeout
    )


def rows_of(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def without_wall_time(rows: list[dict]) -> list[dict]:
    """The rows without wall_s, the one column that is not a result of the run."""
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.fixture(scope="module")
def swept(tmp_path_factory, fmu_path) -> Path:
    """The 8-run sweep on the local pool, through the command line."""
    out = tmp_path_factory.mktemp("sweep")
    done = formation("sweep", str(PAPER), *GRID, "--seeds", "1-2", *SHORT, "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert "8 runs in" in done.stdout and "4 failed" in done.stdout
    return out


def test_the_values_split_at_top_level_commas_and_seeds_are_ranges():
    assert split_values("0.1, 0.2,[1,2],{a = 1, b = 2},'x,y'") == [
        "0.1",
        "0.2",
        "[1,2]",
        "{a = 1, b = 2}",
        "'x,y'",
    ]
    axis = Axis.parse("agents.0.position=[0.1,1.0],[0.2,1.0]")
    assert axis.values == ("[0.1,1.0]", "[0.2,1.0]")
    assert parse_seeds("1-3,7,2,9-10") == (1, 2, 3, 7, 9, 10)
    for bad in ("controller.method=smc", "simulation.seed=1,2", "controller.c=", "c=1,1"):
        with pytest.raises(UsageError):
            Axis.parse(bad)
    with pytest.raises(UsageError, match="seeds"):
        parse_seeds("3-1")


def test_a_scenario_travels_to_a_worker_as_its_resolved_data():
    for path in (PAPER, RING):
        scenario = load_scenario(path, ["agents.0.plant={m_b = 0.02}", "simulation.seed=7"])
        again = pickle.loads(pickle.dumps(scenario))
        assert again == scenario and again.to_dict() == scenario.to_dict()


def test_a_typo_fails_at_once_with_the_loaders_message(tmp_path):
    start = time.monotonic()
    out = tmp_path / "out"
    done = formation(
        "sweep", str(PAPER), "--grid", "controller.smc_ndo.kapa=0.1", "--out", str(out)
    )
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines() == [
        "error: " + done.stderr.split("error: ", 1)[1].strip()
    ]
    assert "controller.smc_ndo.kapa: unknown key" in done.stderr
    done = formation("sweep", str(PAPER), "--grid", "controller.c=9,-1", "--out", str(out))
    assert done.returncode == 2 and "controller.c: must be > 0" in done.stderr
    assert not out.exists() and time.monotonic() - start < 20


def test_the_table_round_trips_its_cells_and_drops_a_cut_line(tmp_path):
    for value in (0.1 + 0.2, math.inf, -1e-300, 3, True, "smc_ndo", None):
        assert parse_cell("x", format_cell(value)) == value
    assert math.isnan(parse_cell("x", format_cell(math.nan)))
    metrics = {"followers": {"1": {"a": {"b": 0.5}, "pair": [1, 4]}}, "formation": {"t": "inf"}}
    flat = flatten(metrics)
    assert flat == {"followers.1.a.b": 0.5, "followers.1.pair[0]": 1, "followers.1.pair[1]": 4,
                    "formation.t": math.inf}  # fmt: skip
    assert unflatten(flat, "followers") == metrics["followers"]
    path = tmp_path / "results.csv"
    table = ResultsTable(path, ["k", "method", "seed"])
    for seed in (1, 2):
        table.add({"k": 0.5, "method": "smc", "seed": seed, "error": None, "wall_s": 1.0, "m": 2.5})
    with path.open("a") as f:
        f.write("0.5,smc,3,,1.0")  # a run cut off by a crash
    again = ResultsTable(path, ["k", "method", "seed"])
    assert sorted(r["seed"] for r in again.rows.values()) == [1, 2]
    assert again.rows == table.rows
    with pytest.raises(UsageError, match="other keys"):
        ResultsTable(path, ["other", "method", "seed"])


def test_a_results_row_gives_back_the_metrics_of_its_run(tmp_path):
    """metric_columns → results.csv → metrics_of: the run's metrics but its log's path, the
    links among the row's network.* columns told from the plan's network.delay."""
    scenario = factory.paper_scenario(duration=0.5)
    links = [
        (link_topic(j, i), {"k": k, "t": k * 0.01, "fate": LOST if k % 3 else DELIVERED,
                            "delay": 0, "age": k % 3})
        for k in range(51)
        for j, i in ((4, 1), (1, 2))
    ]  # fmt: skip
    messages = sorted([*factory.converging_messages(scenario), *links], key=lambda m: m[1]["k"])
    metrics = run_metrics(load_run(factory.write_log(tmp_path / "run.mcap", scenario, messages)))
    assert set(metrics.network) == {(4, 1), (1, 2)} and metrics.followers[1].topology.d_bar == 1
    keys = ["network.delay", "method", "seed"]
    columns = metric_columns(metrics)
    assert columns[BOUND_THEOREM1] > 0 and columns[BOUND_SUFFICIENT] > columns[BOUND_THEOREM1]
    table = ResultsTable(tmp_path / "results.csv", keys)
    table.add({"network.delay": 5, "method": "smc_ndo", "seed": 1, "error": None, **columns})
    (row,) = ResultsTable(tmp_path / "results.csv", keys).rows.values()
    assert metrics_of(row) == replace(metrics, run=replace(metrics.run, file=""))


def test_statistics_are_the_student_t_interval():
    s = describe([1.0, 2.0, 3.0, math.inf])
    assert (s.runs, s.n, s.mean, s.std) == (4, 3, 2.0, 1.0)
    half = 4.302652729911275 / math.sqrt(3)  # t(0.975, 2)
    assert s.low == pytest.approx(2 - half) and s.high == pytest.approx(2 + half)
    assert aggregate_rows([[["smc", 1.0, "yes"]], [["smc", 3.0, "no"]]]) == [
        ["smc", "2 ± 1.4", "1/2 yes"]
    ]


def test_a_sweep_writes_one_row_per_run_in_plan_order(swept):
    rows = rows_of(swept / "results.csv")
    keys = [(r["controller.smc_ndo.kappa"], r["agents.0.speed"], r["seed"]) for r in rows]
    big = "100000.0"
    assert keys == [
        (kappa, amp, seed)
        for kappa in ("0.2", "0.4")
        for amp in ("0.0", big)
        for seed in ("1", "2")
    ]
    for r in rows:
        assert r["method"] == "smc_ndo"
        if r["agents.0.speed"] == big:
            assert "robot 1's inputs failed" in r["error"] and "OverflowError" in r["error"]
            assert r["formation.control.rms_u"] == ""
        else:
            assert r["error"] == "" and float(r["formation.control.rms_u"]) > 0
            assert float(r["run.controller.smc_ndo.kappa"]) == float(r["controller.smc_ndo.kappa"])
    parquet = pq.read_table(swept / "results.parquet").to_pylist()
    assert [p["seed"] for p in parquet] == [int(r["seed"]) for r in rows]
    assert [p["formation.control.rms_u"] for p in parquet] == [
        float(r["formation.control.rms_u"]) if r["error"] == "" else None for r in rows
    ]
    summary = (swept / "summary.md").read_text()
    assert "Student t interval" in summary and "## Failed runs" in summary
    assert (swept / "fig_controller.smc_ndo.kappa.png").stat().st_size > 10_000
    assert (swept / "fig_agents.0.speed.png").stat().st_size > 10_000
    assert not list(swept.glob("logs"))


def test_dask_workers_on_loopback_give_the_local_pools_results(swept, tmp_path):
    from distributed import LocalCluster

    plan = Plan(
        PAPER,
        ("simulation.duration=0.3",),
        (Axis.parse(GRID[1]), Axis.parse(GRID[3])),
        None,
        parse_seeds("1-2"),
    )
    with LocalCluster(
        processes=True, n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        result = run_sweep(
            plan, tmp_path, DaskCluster(cluster.scheduler_address), 0.005, 10.0, figures=False
        )
    assert (result.ran, result.failed) == (8, 4)
    assert without_wall_time(rows_of(tmp_path / "results.csv")) == without_wall_time(
        rows_of(swept / "results.csv")
    )


def test_an_unreachable_scheduler_is_a_clear_error(tmp_path):
    plan = Plan(PAPER, ("simulation.duration=0.3",), (), None, None)
    with pytest.raises(UsageError, match="cannot reach the Dask scheduler"):
        run_sweep(plan, tmp_path, DaskCluster("tcp://127.0.0.1:9", timeout=1), 0.005, 10.0)


def test_a_run_that_cannot_write_its_log_stops_the_sweep_and_is_no_row(tmp_path, fmu_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "logs").write_text("a file where the logs' directory goes")
    args = ["sweep", str(PAPER), "--seeds", "1-3", "--jobs", "2", "--keep-logs", *SHORT]
    done = formation(*args, "--out", str(out))
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "cannot write to" in done.stderr and "Not a directory" in done.stderr
    assert _data_rows(out / "results.csv") == 0  # not done: the next invocation runs them


def test_a_dask_run_that_cannot_write_its_log_stops_the_sweep(tmp_path, fmu_path):
    from distributed import LocalCluster

    (tmp_path / "logs").write_text("a file where the logs' directory goes")
    plan = Plan(PAPER, ("simulation.duration=0.3",), (), None, parse_seeds("1-2"))
    with LocalCluster(
        processes=True, n_workers=1, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        executor = DaskCluster(cluster.scheduler_address)
        with pytest.raises(UsageError, match=r"cannot write to .*Not a directory") as raised:
            run_sweep(plan, tmp_path, executor, 0.005, 10.0, keep_logs=True, figures=False)
    assert any("in the run method=smc_ndo, seed=" in note for note in raised.value.__notes__)
    assert _data_rows(tmp_path / "results.csv") == 0


def test_a_dask_runs_own_os_error_is_not_a_lost_scheduler(tmp_path, monkeypatch, fmu_path):
    from distributed import LocalCluster

    def full_disk(*_, **__):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(worker, "run_metrics", full_disk)  # the workers are threads of this test
    plan = Plan(PAPER, ("simulation.duration=0.05",), (), None, parse_seeds("1-2"))
    with LocalCluster(
        processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None
    ) as cluster:
        executor = DaskCluster(cluster.scheduler_address)
        with pytest.raises(OSError, match="No space left") as raised:
            run_sweep(plan, tmp_path, executor, 0.005, 10.0, figures=False)
    assert not isinstance(raised.value, WorkerLost)
    assert _data_rows(tmp_path / "results.csv") == 0


@pytest.fixture
def one_run() -> RunSpec:
    plan = Plan(PAPER, ("simulation.duration=0.05",), (), None, parse_seeds("3"))
    return plan.specs(0.005, 10.0)[0]


def test_a_log_that_cannot_be_analysed_is_a_row_with_its_error(one_run, monkeypatch, fmu_path):
    def unreadable(path, **_):
        raise LogError(f"{path}: cut short")

    monkeypatch.setattr(worker, "load_run", unreadable)
    row = worker.execute(one_run)
    assert row["seed"] == 3 and row["error"].startswith("LogError: ")
    assert row["error"].endswith("run.mcap: cut short") and row["wall_s"] > 0


def test_a_bug_in_a_run_goes_on_up_naming_the_run(one_run, monkeypatch, fmu_path):
    def broken(*_, **__):
        raise KeyError("followers")

    monkeypatch.setattr(worker, "run_metrics", broken)
    with pytest.raises(KeyError, match="followers") as raised:
        worker.execute(one_run)
    assert raised.value.__notes__ == ["in the run method=smc_ndo, seed=3 of the study"]


def _workers_of(pid: int) -> list[int]:
    """The pool's worker processes among the children of `pid`."""
    found = []
    for child in Path(f"/proc/{pid}/task/{pid}/children").read_text().split():
        cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        if b"spawn_main" in cmdline:
            found.append(int(child))
    return found


def _data_rows(path: Path) -> int:
    return max(0, len(path.read_text().splitlines()) - 1) if path.exists() else 0


def test_a_killed_worker_is_replaced_and_every_run_done(tmp_path, fmu_path):
    out = tmp_path / "out"
    args = [*FORMATION, "sweep", str(PAPER), "--seeds", "1-8", "--jobs", "2", "--out", str(out)]
    proc = subprocess.Popen(
        [*args, "--set", "simulation.duration=1"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for(lambda: _data_rows(out / "results.csv") >= 1, 60, "a first finished run")
        victim = _workers_of(proc.pid)[0]
        os.kill(victim, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    assert "a worker process died: a new pool runs the" in stderr
    assert "8 runs in" in stdout and "0 failed" in stdout
    rows = rows_of(out / "results.csv")
    assert [r["seed"] for r in rows] == [str(s) for s in range(1, 9)]
    assert all(r["error"] == "" for r in rows)


def test_an_interrupted_sweep_resumes_with_only_the_missing_runs(tmp_path, fmu_path):
    out = tmp_path / "out"
    # one worker: after the first row, nine runs (seconds) remain to interrupt
    args = ["sweep", str(PAPER), "--seeds", "1-10", "--set", "simulation.duration=1"]
    args += ["--jobs", "1", "--out", str(out), "--keep-logs"]
    proc = subprocess.Popen(
        [*FORMATION, *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        wait_for(lambda: _data_rows(out / "results.csv") >= 1, 60, "a first finished run")
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert "run the same command again" in stderr and "Traceback" not in stderr
    first = rows_of(out / "results.csv")
    assert 1 <= len(first) < 10
    done = formation(*args)
    assert done.returncode == 0, done.stderr
    assert f"{10 - len(first)} to run" in done.stderr and f"{len(first)} already" in done.stderr
    rows = rows_of(out / "results.csv")
    assert [r["seed"] for r in rows] == [str(s) for s in range(1, 11)]
    by_seed = {r["seed"]: r for r in rows}
    assert without_wall_time(first) == without_wall_time([by_seed[r["seed"]] for r in first])
    assert all((out / r["log"]).is_file() or Path(r["log"]).is_file() for r in rows)
    other = formation("sweep", str(PAPER), "--seeds", "1", "--out", str(out))
    assert other.returncode == 2 and "holds another sweep" in other.stderr


def test_paper_over_seeds_counts_the_seeds_each_claim_holds_in(tmp_path, fmu_path):
    out = tmp_path / "paper"
    done = formation("paper", "--seeds", "1-2", "--set", "simulation.duration=1", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("seeds") >= 3 and "claim: SMC-NDO chatters less" in done.stdout
    assert f"wrote {out / 'report.md'}" in done.stdout
    report = (out / "report.md").read_text()
    assert "| claim | holds in | seeds where it does not hold |" in report
    assert report.count("of 2 seeds") >= 3 and " ± " in report
    assert "## Gain check" in report
    rows = rows_of(out / "results.csv")
    assert [(r["method"], r["seed"]) for r in rows] == [
        (m, s) for m in ("smc_ndo", "smc", "afsmc") for s in ("1", "2")
    ]


def test_the_local_pool_needs_a_worker():
    with pytest.raises(UsageError):
        LocalPool(-1)


def test_sweep_figures_name_methods_and_keys_as_a_reader_does():
    kappa, c = "controller.smc_ndo.kappa", "controller.c"
    rows = [
        {kappa: k, c: gain, "method": "smc_ndo", "seed": seed,
         **{m: k * gain + seed for m, _ in FIGURE_METRICS}, BOUND: 0.3}
        for k in (0.2, 0.4) for gain in (3, 9) for seed in (1, 2)
    ]  # fmt: skip
    fig = sweep_figure(rows, kappa, (0.2, 0.4), [c])
    settling = fig.axes[0]
    assert settling.get_xlabel() == "κ (controller.smc_ndo.kappa)"
    assert settling.get_legend_handles_labels()[1] == ["SMC-NDO, c = 3", "SMC-NDO, c = 9"]
    means = settling.lines[0].get_ydata()  # c = 3: κ·3 + the mean seed 1.5
    assert list(means) == pytest.approx([0.2 * 3 + 1.5, 0.4 * 3 + 1.5])
    assert "against κ (controller.smc_ndo.kappa)" in fig.get_suptitle()
    assert [key_name(k) for k in (kappa, c, "network.delay")] == ["κ", "c", "delay"]
    assert axis_label(c) == "c (controller.c)"
