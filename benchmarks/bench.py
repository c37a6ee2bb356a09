"""`make bench`: the figures of the data-plane issue, each as a ratio against a reference
measured in the same run (benchmarks/references.py), repeated and reported as medians.

    python benchmarks/bench.py [--duration 5] [--repeats 3] [--markdown FILE]

- in-process step / raw fmpy loop over the same FMUs;
- Zenoh lockstep step / minimal Zenoh lockstep (orchestrator + one process per robot,
  fixed-size binary messages, the same FMUs), and / the Zenoh round trip;
- real time, every agent in its own process: misses, p99 latency and the CPU time of every
  process per step at --rt-factor 1, and the highest factor of 1, 0.75, 0.5, 0.25 with
  under 1 % misses; then 64 followers on hosts (one per core) the same at --rt-factor 1, and
  the highest of 1, 0.5, 0.2, 0.1, 0.05, 0.02 with under 1 % misses (runs of about 5 s of
  wall clock each); both again at rt-factor 1 with a controller period of 10 ms (plant step
  1 ms); a probe of the machine's clock stalls just before, in the same run;
- `formation report` on a 20 s paper log; log size per simulated second;
- `formation --help`;
- the plants, their per-step calls alone (state, u → inputs, truth, doStep of every robot):
  the FMI 3.0 robot / the FMI 2.0 robot, the pythonfmu robot with motor lag / the C robot.
- an entry-point plugin law with the same math as the built-in SMC-NDO / the built-in.
Everything runs on this machine; it is noisy, so compare ratios of one run, not absolutes.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

sys.path.insert(0, str(Path(__file__).parent))

from references import (
    machine_stalls,
    minimal_lockstep,
    raw_fmpy_loop,
    round_trip,
)

from controllers.comm.messages import State
from orchestrator.engine.pacing import RealTime
from orchestrator.engine.plants import Plants
from orchestrator.run import RunOptions, RunSummary, open_plant, plant_files, run_scenario
from orchestrator.scenario.model import load_scenario

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.toml"
FORMATION = [sys.executable, "-m", "orchestrator.cli"]
FACTORS = (1.0, 0.75, 0.5, 0.25)


SWARM_FACTORS = (1.0, 0.5, 0.2, 0.1, 0.05, 0.02)
SWARM_WALL = 5.0  # s of wall clock per real-time run of the 64 followers


PERIOD_10MS = ("controller.period=0.01", "network.period=0.01")


def run(
    mode: str,
    duration: float,
    out: Path,
    factor: float = 1.0,
    scenario: Path = PAPER,
    overrides: tuple[str, ...] = (),
) -> RunSummary:
    sc = load_scenario(scenario, [f"simulation.duration={duration}", *overrides])
    options = RunOptions(mode=mode, realtime=RealTime(factor), overwrite=True)
    result = run_scenario(sc, out, options)
    if result.fault is not None:
        raise SystemExit(f"{mode} run failed: {result.fault}")
    return result.summary


def swarm_scenario(out: Path) -> Path:
    """The 64-follower random graph of the tests (`formation scenario new`)."""
    path = out / "swarm64.toml"
    graph = ["--followers", "64", "--graph", "random", "--degree", "2", "--shape", "grid"]
    command = [*FORMATION, "scenario", "new", *graph, "--seed", "5", "--out", str(path)]
    subprocess.run(command, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return path


class RealTimeFigures(NamedTuple):
    """A real-time run's share of commands missed, p99 latency [ms] and the CPU time of the
    orchestrator and of the agent processes per step [ms]."""

    misses: float
    p99_ms: float
    orchestrator_ms: float
    agents_ms: float

    @classmethod
    def of(cls, s: RunSummary, agents: int, period: int = 1) -> RealTimeFigures:
        """Of a run of `agents` whose controllers update every `period` steps."""
        hosts: dict[str, float] = {}  # a host's agents all report its process's CPU time
        for report in s.agent_reports.values():
            hosts[report.host] = max(hosts.get(report.host, 0.0), report.cpu_s)
        ms = 1e3 / s.steps
        updates = -(-s.steps // period)
        return cls(
            s.misses / (agents * updates),
            s.latency_ms()["p99"],
            ms * s.cpu_time,
            ms * sum(hosts.values()),
        )

    def cpu(self) -> str:
        total, own = self.orchestrator_ms + self.agents_ms, self.orchestrator_ms
        return f"CPU {total:.2f} ms/step (orchestrator {own:.2f}, agents {self.agents_ms:.2f})"


def realtime_sweep(
    factors: tuple[float, ...], duration: Callable[[float], float], out: Path, scenario: Path
) -> dict[float, RealTimeFigures]:
    """Real-time runs from the fastest factor down, until one misses under 1 %."""
    agents = len(load_scenario(scenario).ids)
    figures = {}
    for factor in factors:
        s = run("realtime", duration(factor), out / "rt", factor, scenario)
        figures[factor] = RealTimeFigures.of(s, agents)
        print(f"  factor {factor:g}: {100 * figures[factor].misses:.1f} % misses")
        if figures[factor].misses < 0.01:
            break
    return figures


def realtime_at_period(duration: float, out: Path, scenario: Path) -> RealTimeFigures:
    """A real-time run at rt-factor 1 with the controllers and the network at 10 ms."""
    sc = load_scenario(scenario, list(PERIOD_10MS))
    s = run("realtime", duration, out / "rt10", 1.0, scenario, PERIOD_10MS)
    figures = RealTimeFigures.of(s, len(sc.ids), max(sc.periods.values()))
    print(f"  controller period 10 ms: {100 * figures.misses:.2f} % misses")
    return figures


def period_row(what: str, figures: RealTimeFigures, target_p99_ms: float | None) -> tuple:
    """The row of a run at a 10 ms controller period (target: < 1 % misses, and the p99)."""
    target = "< 1 %" + (f" / p99 < {target_p99_ms:g} ms" if target_p99_ms else "")
    met = figures.misses < 0.01 and (target_p99_ms is None or figures.p99_ms < target_p99_ms)
    return (
        f"{what}, controller period 10 ms, rt-factor 1: misses / p99 latency",
        f"{100 * figures.misses:.2f} % / {figures.p99_ms:.2f} ms; {figures.cpu()}",
        target,
        met,
    )


def realtime_rows(what: str, figures: dict[float, RealTimeFigures]) -> list[tuple]:
    """The rows of a sweep: rt-factor 1 (target: the issue's for 1 ms steps) and the highest
    factor that held."""
    first = figures[1.0]
    ok = [f for f, x in figures.items() if x.misses < 0.01]
    best = max(ok) if ok else None
    held = (
        f"{best:g}: {figures[best].p99_ms:.2f} ms, {figures[best].cpu()}"
        if best
        else f"none of {', '.join(f'{f:g}' for f in figures)}"
    )
    return [
        (
            f"{what}, rt-factor 1: misses / p99 latency",
            f"{100 * first.misses:.1f} % / {first.p99_ms:.2f} ms; {first.cpu()}",
            "< 5 % / < 1 ms",
            first.misses < 0.05 and first.p99_ms < 1.0,
        ),
        (f"{what}: highest rt-factor with < 1 % misses: its p99 latency", held, "—", None),
    ]


LAGGED = ROOT / "examples" / "pythonfmu_robot"


def plant_step_s(overrides: list[str], steps: int, scenario: Path = PAPER) -> float:
    """CPU seconds per step of the paper's robots alone (CPU time: the machine is shared):
    each step every robot's state, its u (a constant) made its inputs, its truth and a
    doStep, as the master calls them."""
    sc = load_scenario(scenario, overrides)
    files = plant_files(sc)
    plants = Plants({i: open_plant(sc, i, files[i].path) for i in sc.ids})
    h = sc.simulation.step
    try:
        start = time.process_time()
        for k in range(steps):
            for i, values in plants.states():
                plants[i].command(0.1, 0.05, State(k, k * h, *values), h)
            list(plants.truths())
            plants.do_step(k * h, h)
        return (time.process_time() - start) / steps
    finally:
        for plant in plants.values():
            plant.close()


def pythonfmu_robot(out: Path) -> Path | None:
    """The pythonfmu robot of examples/, built into `out` (None without pythonfmu)."""
    script = LAGGED / "lagged_robot.py"
    command = [sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d", str(out)]
    if subprocess.run(command, capture_output=True, cwd=ROOT).returncode != 0:
        return None
    return out / "LaggedRobot.fmu"


PLUGIN_LAW = "bench_smc_ndo"


def plugin_law_row(duration: float, repeats: int, out: Path) -> tuple[str, str, str, bool]:
    """In-process ms/step of an entry-point plugin law with the built-in SMC-NDO's math (a
    subclass of it, in a distribution made here: its dist-info and entry point on sys.path)
    / the built-in's, the two runs interleaved, medians of `repeats`."""
    per_step: dict[str, list[float]] = {"smc_ndo": [], PLUGIN_LAW: []}
    with tempfile.TemporaryDirectory() as site:
        info = Path(site) / "bench_laws-0.1.0.dist-info"
        info.mkdir()
        (info / "METADATA").write_text("Metadata-Version: 2.1\nName: bench-laws\nVersion: 0.1.0\n")
        (info / "entry_points.txt").write_text(
            f"[formation.controllers]\n{PLUGIN_LAW} = bench_laws:BenchSmcNdo\n"
        )
        (Path(site) / "bench_laws.py").write_text(
            "from controllers.laws.sliding import SmcNdo\n\n\n"
            'class BenchSmcNdo(SmcNdo):\n    """SMC-NDO from a distribution of its own."""\n'
        )
        sys.path.insert(0, site)
        try:
            for _ in range(repeats):
                for method, times in per_step.items():
                    sc = load_scenario(
                        PAPER, [f"simulation.duration={duration}", f"controller.method={method}"]
                    )
                    options = RunOptions(mode="inprocess", overwrite=True)
                    s = run_scenario(sc, out / method, options).summary
                    times.append(s.wall_time / s.steps)
        finally:
            sys.path.remove(site)
    plugin, builtin = (statistics.median(per_step[m]) for m in (PLUGIN_LAW, "smc_ndo"))
    return (
        "in-process step: entry-point plugin law (SMC-NDO's math) / the built-in",
        f"{plugin / builtin:.2f} × ({1e3 * plugin:.3f} / {1e3 * builtin:.3f} ms)",
        "≤ 1.1 ×",
        plugin / builtin <= 1.1,
    )


def seconds(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def realtime_section(duration: float, out: Path) -> list[tuple]:
    """The real-time rows: a probe of the machine's clock stalls, then the paper with a
    process per agent (runs of `duration` simulated s) and 64 followers on hosts; the stalls'
    row last."""
    stalls = machine_stalls()
    print("real time, every agent in its own process, from the fastest factor down")
    realtime = realtime_sweep(FACTORS, lambda _f: duration, out, PAPER)
    print("real time, 64 followers on hosts, from the fastest factor down")
    swarm_path = swarm_scenario(out)
    swarm = realtime_sweep(SWARM_FACTORS, lambda f: SWARM_WALL * f, out / "swarm", swarm_path)
    print("real time at a controller period of 10 ms (plant step 1 ms), rt-factor 1")
    paper10 = realtime_at_period(duration, out, PAPER)
    swarm10 = realtime_at_period(SWARM_WALL, out / "swarm", swarm_path)
    return [
        *realtime_rows("real time, a process per agent", realtime),
        period_row("real time, a process per agent", paper10, 2.0),
        *realtime_rows("real time, 64 followers on hosts", swarm),
        period_row("real time, 64 followers on hosts", swarm10, None),
        (
            "reference: a thread that only reads the clock is stopped",
            f"{stalls['over_1ms_per_s']:.0f}/s over 1 ms, {stalls['over_4ms_per_s']:.0f}/s over "
            f"4 ms (longest {1e3 * stalls['max_s']:.0f} ms)",
            "—",
            None,
        ),
    ]


def table(duration: float, repeats: int, rows: list[tuple]) -> str:
    """The markdown table of `rows` (figure, measured, target, met)."""
    lines = [
        f"paper scenario, {duration:g} s runs, medians of {repeats}, this machine:",
        "",
        "| figure | measured | target | met |",
        "| --- | --- | --- | --- |",
    ]
    for name, value, target, met in rows:
        verdict = "" if met is None else ("yes" if met else "**no**")
        lines.append(f"| {name} | {value} | {target} | {verdict} |")
    return "\n".join(lines)


def all_rows(args: argparse.Namespace, out: Path) -> list[tuple]:
    """Every figure of the module docstring, measured in `out`."""
    steps = round(args.duration / 0.001) + 1
    inproc, lockstep = [], []
    for n in range(args.repeats):
        print(f"round {n + 1}/{args.repeats}: in-process, raw fmpy, lockstep, minimal lockstep")
        raw = raw_fmpy_loop(steps)
        local = run("inprocess", args.duration, out / "inprocess")
        inproc.append((local.wall_time / local.steps, raw))
        ref = minimal_lockstep(steps)["step_s"]
        remote = run("lockstep", args.duration, out / "lockstep")
        lockstep.append((remote.wall_time / remote.steps, ref))
    rtt = round_trip()
    realtime = realtime_section(args.duration, out)
    print("a 20 s paper log: report, size")
    log_dir = out / "paper20"
    run("inprocess", 20.0, log_dir)
    log = log_dir / "run.mcap"
    report = statistics.median(
        seconds([*FORMATION, "report", str(log), "--out", str(out / "report")])
        for _ in range(args.repeats)
    )
    size = log.stat().st_size / 20.0
    help_s = statistics.median(seconds([*FORMATION, "--help"]) for _ in range(args.repeats))
    print("the plants alone: FMI 2.0, FMI 3.0, pythonfmu")
    lagged = pythonfmu_robot(out / "pythonfmu")
    fmi3, python = [], []
    plant_steps = min(steps, 2001)
    for _ in range(args.repeats):
        c2 = plant_step_s([], plant_steps)
        fmi3.append((plant_step_s(["plant.fmi=3"], plant_steps), c2))
        if lagged is not None:
            lag = plant_step_s([f"plant.fmu={lagged}"], plant_steps, LAGGED / "paper.toml")
            python.append((lag, c2))
    print("a plugin law against the built-in")
    plugin_row = plugin_law_row(args.duration, args.repeats, out / "plugin")

    def median_ratio(pairs: list[tuple[float, float]]) -> float:
        return statistics.median(a / b for a, b in pairs)

    in_ratio, lock_ratio = median_ratio(inproc), median_ratio(lockstep)
    fmi3_ratio = median_ratio(fmi3)
    c_ms = 1e3 * statistics.median(b for _, b in fmi3)
    lock_ms = statistics.median(a for a, _ in lockstep)
    rows = [
        (
            "in-process step / raw fmpy loop",
            f"{in_ratio:.2f} × ({1e3 * statistics.median(a for a, _ in inproc):.3f} / "
            f"{1e3 * statistics.median(b for _, b in inproc):.3f} ms)",
            "≤ 6 ×",
            in_ratio <= 6,
        ),
        (
            "Zenoh lockstep step / minimal Zenoh lockstep",
            f"{lock_ratio:.2f} × ({1e3 * lock_ms:.3f} / "
            f"{1e3 * statistics.median(b for _, b in lockstep):.3f} ms)",
            "≤ 1.5 ×",
            lock_ratio <= 1.5,
        ),
        (
            "Zenoh lockstep step / round trip",
            f"{lock_ms / rtt:.2f} × (rtt {1e3 * rtt:.3f} ms)",
            "—",
            None,
        ),
        *realtime[:-1],
        ("`formation report` on the 20 s paper log", f"{report:.2f} s", "≤ 2 s", report <= 2),
        ("log size per simulated second", f"{size / 1e6:.2f} MB", "≤ 0.6 MB", size <= 0.6e6),
        ("`formation --help`", f"{help_s:.2f} s", "≤ 0.3 s", help_s <= 0.3),
        plugin_row,
        (
            "plants alone, CPU ms/step: the FMI 3.0 robot / the FMI 2.0 robot",
            f"{fmi3_ratio:.2f} × ({1e3 * statistics.median(a for a, _ in fmi3):.3f} / "
            f"{c_ms:.3f} ms)",
            "≤ 1.1 ×",
            fmi3_ratio <= 1.1,
        ),
        (
            "plants alone, CPU ms/step: the pythonfmu robot (motor lag) / the C robot",
            f"{median_ratio(python):.1f} × ({1e3 * statistics.median(a for a, _ in python):.3f}"
            f" / {c_ms:.3f} ms)"
            if python
            else "pythonfmu not installed",
            "—",
            None,
        ),
        realtime[-1],
    ]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=5.0, help="simulated s per run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--markdown", type=Path, help="also write the table to this file")
    parser.add_argument(
        "--realtime-only", action="store_true", help="only the real-time rows and the stall probe"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        rows = realtime_section(args.duration, out) if args.realtime_only else all_rows(args, out)
    text = table(args.duration, args.repeats, rows)
    print()
    print(text)
    if args.markdown is not None:
        args.markdown.write_text(text + "\n")


if __name__ == "__main__":
    main()
