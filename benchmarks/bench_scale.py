"""`make bench-scale`: large formations, N = 4, 16, 64, 256 followers on a directed ring and
on a random graph (in-degree 2), each run in-process and in lockstep over Zenoh (agent hosts
by default), and in lockstep with the controllers and the network at a period of 10 ms
(plant step 1 ms), as a user runs them (`formation scenario new`, `formation run`).

    python benchmarks/bench_scale.py [--followers 4,16,64,256] [--repeats 1] [--out DIR]
                                     [--report-seconds 1,14]

Per run: ms/step, cost per robot-step, set-up (start of the run to its first step), peak
resident memory of the whole process tree (orchestrator and agent processes); and the raw
fmpy loop per robot in the same run, for the in-process ratio.  Then, at the largest size,
`formation report` of logs of 1 and 14 simulated seconds (about 72 MB and 1 GB at 256
followers): its wall time and peak resident memory.  Writes DIR/scale.md, DIR/scale.json and
DIR/fig_scale.png and prints the table with the issue's targets.  The machine is noisy:
compare the ratios of one run, not absolutes.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from references import raw_fmpy_loop

ROOT = Path(__file__).resolve().parents[1]
FORMATION = [sys.executable, "-m", "orchestrator.cli"]
GRAPHS = {"ring": ["--graph", "ring"], "random": ["--graph", "random", "--degree", "2"]}
DURATION = {4: 2.0, 16: 1.0, 64: 0.5, 256: 0.3}  # s simulated: a few seconds of wall each
# the rows at a 10 ms period run 3 times as long: a bus round only every 10th step, so that
# 0.3 s would be 30 rounds, its figure that of the start more than of the run
LONGER_AT_10MS = 3
SUMMARY = re.compile(r"(\d+) steps in ([\d.]+) s \(([\d.]+) ms/step\), set-up ([\d.]+) s")
REPORT_SECONDS = "1,14"  # simulated s of the logs reported: 72 MB and about 1 GB at 256
REPORT_PEAK_GB = 1.0  # the target of a 1 GB log's report
# mode → `formation run` arguments: the lockstep rows at a controller period of 10 ms
MODES = {
    "inprocess": ["--mode", "inprocess"],
    "lockstep": ["--mode", "lockstep"],
    "lockstep-10ms": [
        *("--mode", "lockstep", "--set", "controller.period=0.01"),
        *("--set", "network.period=0.01"),
    ],
}


def scenario(out: Path, followers: int, graph: str, duration: float | None = None) -> Path:
    path = out / (
        f"{graph}{followers}-{duration:g}s.toml" if duration else f"{graph}{followers}.toml"
    )
    duration = duration or DURATION.get(followers, 0.3)
    shape = ["--shape", "grid", "--seed", "1", "--duration", str(duration)]
    command = ["scenario", "new", "--followers", str(followers), *GRAPHS[graph], *shape]
    subprocess.run([*FORMATION, *command, "--out", str(path), "--force"], check=True, cwd=ROOT)
    return path


def _tree_rss_mb(pid: int) -> float:
    """Resident memory of `pid` and all its descendants [MB] (from /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            fields = dict(
                line.split(":", 1) for line in status.read_text().splitlines() if ":" in line
            )
        except OSError:
            continue
        p = int(status.parent.name)
        children.setdefault(int(fields["PPid"]), []).append(p)
        rss[p] = int(fields.get("VmRSS", "0 kB").split()[0])
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        total += rss.get(p, 0)
        todo += children.get(p, [])
    return total / 1024


def run(path: Path, mode: str, out: Path) -> dict[str, float]:
    """`formation run` as a user starts it; its figures and the tree's peak memory."""
    command = [*FORMATION, "run", str(path), *MODES[mode], "--quiet", "--overwrite"]
    proc = subprocess.Popen(
        [*command, "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    peak = [0.0]

    def sample() -> None:
        while proc.poll() is None:
            peak[0] = max(peak[0], _tree_rss_mb(proc.pid))
            time.sleep(0.2)

    sampler = threading.Thread(target=sample)
    sampler.start()
    stdout, _ = proc.communicate()
    sampler.join()
    found = SUMMARY.search(stdout)
    if proc.returncode != 0 or found is None:
        raise SystemExit(f"{' '.join(command)} failed ({proc.returncode}):\n{stdout}")
    steps, _wall, ms, setup = found.groups()
    return {
        "steps": int(steps),
        "ms_per_step": float(ms),
        "setup_s": float(setup),
        "rss_mb": peak[0],
    }


def measure(followers: list[int], repeats: int, out: Path) -> dict:
    """Every point; the raw fmpy loop over as many FMUs right before each in-process run."""
    rows = []
    for n in followers:
        robots = n + 1
        for graph in GRAPHS:
            paths = dict.fromkeys(MODES, scenario(out, n, graph))
            longer = LONGER_AT_10MS * DURATION.get(n, 0.3)
            paths["lockstep-10ms"] = scenario(out, n, graph, longer)
            for mode, path in paths.items():
                runs, raws = [], []
                for _ in range(repeats):
                    if mode == "inprocess":
                        raws.append(
                            1e6 * raw_fmpy_loop(max(200, 20_000 // robots), robots) / robots
                        )
                    runs.append(run(path, mode, out / f"{graph}{n}-{mode}"))
                row = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
                row.update(followers=n, graph=graph, mode=mode, robots=robots)
                row["us_per_robot_step"] = 1e3 * row["ms_per_step"] / robots
                if raws:
                    row["raw_fmpy_us_per_robot"] = statistics.median(raws)
                rows.append(row)
                print(_line(row), flush=True)
    return {"rows": rows}


def report_cost(out: Path, followers: int, seconds: float) -> dict[str, float]:
    """`formation report` of an in-process ring run of `seconds`: its wall time and the peak
    resident memory of its process (from the kernel's accounting of that child)."""
    path = scenario(out, followers, "ring", seconds)
    log_dir = out / f"report{followers}-{seconds:g}s"
    command = [*FORMATION, "run", str(path), "--mode", "inprocess", "--quiet", "--overwrite"]
    subprocess.run([*command, "--out", str(log_dir)], cwd=ROOT, check=True, capture_output=True)
    log = log_dir / "run.mcap"
    report = [*FORMATION, "report", str(log), "--out", str(log_dir / "report")]
    started = time.perf_counter()
    proc = subprocess.Popen(report, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - started
    if status != 0:
        raise SystemExit(f"{' '.join(report)} failed: {proc.stderr.read().decode()}")
    row = {
        "followers": followers,
        "seconds": seconds,
        "log_mb": log.stat().st_size / 1e6,
        "report_s": wall,
        "report_peak_mb": usage.ru_maxrss / 1024,
    }
    print(
        f"report {followers} followers, {seconds:g} s ({row['log_mb']:.0f} MB log): "
        f"{wall:.1f} s, peak {row['report_peak_mb']:.0f} MB",
        flush=True,
    )
    return row


def _line(row: dict) -> str:
    return (
        f"{row['graph']:>6} {row['followers']:>4} {row['mode']:>9}: {row['ms_per_step']:8.2f} "
        f"ms/step {row['us_per_robot_step']:6.1f} us/robot-step, set-up {row['setup_s']:5.2f} s, "
        f"{row['rss_mb']:6.0f} MB"
    )


def table(result: dict) -> list[str]:
    by = {(r["graph"], r["followers"], r["mode"]): r for r in result["rows"]}
    lines = [
        "| graph | followers | in-process ms/step | lockstep ms/step | lockstep steps/s | "
        "lockstep steps/s, controller period 10 ms | "
        "µs/robot-step in-process | lockstep / in-process | in-process / raw fmpy | "
        "lockstep set-up s | lockstep MB | in-process MB |",
        "|" + " --- |" * 12,
    ]
    for (graph, n, mode), local in by.items():
        if mode != "inprocess":
            continue
        zenoh, slow = by[(graph, n, "lockstep")], by[(graph, n, "lockstep-10ms")]
        lines.append(
            f"| {graph} | {n} | {local['ms_per_step']:.2f} | {zenoh['ms_per_step']:.2f} | "
            f"{1e3 / zenoh['ms_per_step']:.0f} | {1e3 / slow['ms_per_step']:.0f} | "
            f"{local['us_per_robot_step']:.0f} | "
            f"{zenoh['ms_per_step'] / local['ms_per_step']:.2f} | "
            f"{local['us_per_robot_step'] / local['raw_fmpy_us_per_robot']:.1f} | "
            f"{zenoh['setup_s']:.2f} | "
            f"{zenoh['rss_mb']:.0f} | {local['rss_mb']:.0f} |"
        )
    raws = [r["raw_fmpy_us_per_robot"] for r in result["rows"] if "raw_fmpy_us_per_robot" in r]
    lines.append(
        f"\nraw fmpy loop (as many FMUs, right before each in-process run): "
        f"{min(raws):.1f}–{max(raws):.1f} µs per robot-step"
    )
    for r in result.get("reports", []):
        lines.append(
            f"\n`formation report` of {r['followers']} followers, {r['seconds']:g} s "
            f"({r['log_mb']:.0f} MB log): {r['report_s']:.1f} s, peak {r['report_peak_mb']:.0f} MB"
        )
    return lines


def targets(result: dict) -> list[str]:
    """The issue's targets against this run (at the largest N measured)."""
    by = {(r["graph"], r["followers"], r["mode"]): r for r in result["rows"]}
    big = max(r["followers"] for r in result["rows"])
    lines = [f"\ntargets (at {big} followers unless said):"]
    for graph in GRAPHS:
        local, zenoh = by[(graph, big, "inprocess")], by[(graph, big, "lockstep")]
        slow = by[(graph, big, "lockstep-10ms")]
        checks = [
            ("lockstep steps/s", 1e3 / zenoh["ms_per_step"], ">=", 25),
            ("lockstep steps/s at a 10 ms period", 1e3 / slow["ms_per_step"], ">=", 150),
            ("lockstep / in-process", zenoh["ms_per_step"] / local["ms_per_step"], "<=", 1.5),
            (
                "in-process / raw fmpy per robot",
                local["us_per_robot_step"] / local["raw_fmpy_us_per_robot"],
                "<=",
                5,
            ),
            ("set-up s", zenoh["setup_s"], "<=", 5),
            ("resident memory GB", zenoh["rss_mb"] / 1024, "<=", 1.5),
        ]
        if (graph, 64, "lockstep") in by and big != 64:
            r64 = (
                by[(graph, 64, "lockstep")]["ms_per_step"]
                / by[(graph, 64, "inprocess")]["ms_per_step"]
            )
            checks.append(("lockstep / in-process at 64", r64, "<=", 1.5))
        if graph == "ring":
            for report in result.get("reports", []):
                what = f"report of a {report['log_mb'] / 1e3:.2g} GB log, peak GB"
                checks.append((what, report["report_peak_mb"] / 1024, "<=", REPORT_PEAK_GB))
        for name, value, op, goal in checks:
            met = value >= goal if op == ">=" else value <= goal
            lines.append(
                f"  {graph:>6} {name:<34} {value:8.2f} {op} {goal:<4} {'met' if met else 'MISSED'}"
            )
    return lines


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for graph, style in (("ring", "-"), ("random", "--")):
        colors = (
            ("inprocess", "tab:blue"),
            ("lockstep", "tab:orange"),
            ("lockstep-10ms", "tab:green"),
        )
        for mode, color in colors:
            rows = [r for r in result["rows"] if r["graph"] == graph and r["mode"] == mode]
            n = [r["followers"] for r in rows]
            label = f"{mode}, {graph}"
            ax1.plot(
                n, [r["ms_per_step"] for r in rows], style, color=color, marker="o", label=label
            )
            ax2.plot(n, [r["us_per_robot_step"] for r in rows], style, color=color, marker="o")
    raw = [r for r in result["rows"] if "raw_fmpy_us_per_robot" in r and r["graph"] == "ring"]
    ax2.plot(
        [r["followers"] for r in raw],
        [r["raw_fmpy_us_per_robot"] for r in raw],
        color="grey",
        marker=".",
        label="raw fmpy loop",
    )
    ax2.legend(fontsize=8)
    ax1.axhline(40, color="tab:red", lw=0.8, ls=":")
    ax1.text(4, 42, "25 steps/s", color="tab:red", fontsize=8)
    for ax, title in ((ax1, "wall time per step [ms]"), (ax2, "cost per robot-step [µs]")):
        ax.set_xscale("log", base=2)
        ax.set_xticks(sorted({r["followers"] for r in result["rows"]}))
        ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.set_yscale("log")
        ax.set_xlabel("followers")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.13, top=0.92, wspace=0.22)
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--followers", default="4,16,64,256", help="comma list (default 4,16,64,256)"
    )
    parser.add_argument("--repeats", type=int, default=1, help="runs per point, median (default 1)")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "bench-scale")
    parser.add_argument(
        "--report-seconds",
        default=REPORT_SECONDS,
        help=f"simulated seconds of the logs whose report is measured at the largest size, "
        f"comma list, empty for none (default {REPORT_SECONDS})",
    )
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    followers = [int(n) for n in args.followers.split(",")]
    result = measure(followers, args.repeats, args.out)
    seconds = [float(s) for s in args.report_seconds.split(",") if s.strip()]
    result["reports"] = [report_cost(args.out, max(followers), s) for s in seconds]
    lines = table(result) + targets(result)
    print("\n".join(lines))
    (args.out / "scale.md").write_text("\n".join(lines) + "\n")
    (args.out / "scale.json").write_text(json.dumps(result, indent=1))
    plot(result, args.out / "fig_scale.png")
    print(f"wrote {args.out / 'scale.md'}, scale.json, fig_scale.png")


if __name__ == "__main__":
    main()
