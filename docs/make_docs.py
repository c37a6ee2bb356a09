"""Regenerate docs/ and the README's tables from real runs (`make docs`).

    python docs/make_docs.py [--runs runs/docs] [--reuse] [--no-bench]

Runs `formation paper` into RUNS (unless --reuse and RUNS has its report), then copies the
figures and the claims report into docs/, animates the SMC-NDO run into docs/formation.gif,
draws its /scene at 6 s into docs/foxglove/scene.png, writes the paper's Foxglove layout
(docs/foxglove/formation-layout.json) and rewrites the README block between
`<!-- results:begin -->` and `<!-- results:end -->` from RUNS/comparison.json, so the numbers
the README shows are always those of the figures next to them; then (unless --no-bench) runs
`make bench`'s benchmark and puts its table between `<!-- bench:begin -->` and
`<!-- bench:end -->`.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README = ROOT / "README.md"
RESULTS = ("<!-- results:begin -->", "<!-- results:end -->")
BENCH = ("<!-- bench:begin -->", "<!-- bench:end -->")
METHODS = ("smc_ndo", "smc", "afsmc")
# README row label → (path in the formation-level metrics, format)
ROWS = [
    ("settling time into 5 mm [s]", ("slot_error", "settling_time"), ".2f"),
    ("final slot error [m]", ("slot_error", "final"), ".1e"),
    ("steady RMS slot error [m]", ("slot_error", "steady_rms"), ".1e"),
    ("max \\|u\\| [m/s²]", ("control", "max_abs_u"), ".3f"),
    ("RMS u [m/s²]", ("control", "rms_u"), ".3f"),
    ("effort ∫u² dt", ("control", "effort"), ".3f"),
    ("chattering: TV of u per second (steady)", ("chattering", "tv_per_s", "sum"), ".3g"),
    ("share of u's energy above 10 Hz", ("chattering", "hf_share", "both"), ".2g"),
    ("observer RMS(δ − δ̂)", ("observer", "rms_x"), ".4f"),
]


def results_table(comparison: dict) -> str:
    """The README's comparison table: the worst follower of each metric, per method."""
    runs = comparison["runs"]

    def header(method: str) -> str:
        controller = runs[method]["run"]["controller"]
        kappa = controller.get(method, {}).get("kappa")
        return f"{method} (κ={kappa:g})" if kappa is not None else method

    lines = [
        "| metric | " + " | ".join(header(m) for m in METHODS) + " |",
        "| --- |" + " --- |" * len(METHODS),
    ]
    for label, path, fmt in ROWS:
        cells = []
        for method in METHODS:
            value = runs[method]["formation"]
            for part in path:
                value = value[part]
            cell = format(float(value), fmt)
            if path[0] == "observer" and method != "smc_ndo":
                cell += " (no NDO)"
            cells.append(cell)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def replace_block(text: str, block: str, markers: tuple[str, str]) -> str:
    begin, end = markers
    if begin not in text or end not in text:
        raise SystemExit(f"README.md lacks the {begin} … {end} markers")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{begin}\n{block}\n{end}{tail}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path, default=ROOT / "runs" / "docs")
    parser.add_argument("--reuse", action="store_true", help="use RUNS if it has a report")
    parser.add_argument("--no-bench", action="store_true", help="leave the bench table as it is")
    args = parser.parse_args()
    if not (args.reuse and (args.runs / "comparison.json").is_file()):
        command = [sys.executable, "-m", "orchestrator.cli", "paper", "--out", str(args.runs)]
        subprocess.run(command, check=True, cwd=ROOT)
    for method in METHODS:
        shutil.copyfile(args.runs / method / "fig_run.png", DOCS / f"fig_{method}.png")
    shutil.copyfile(args.runs / "fig_comparison.png", DOCS / "fig_comparison.png")
    smc_ndo = args.runs / "smc_ndo" / "run.mcap"
    formation = [sys.executable, "-m", "orchestrator.cli"]
    gif = ["animate", str(smc_ndo), "--out", str(DOCS / "formation.gif")]
    subprocess.run([*formation, *gif, "--size", "480x360", "--fps", "10"], check=True, cwd=ROOT)
    scene = [str(DOCS / "foxglove" / "render_scene.py"), str(smc_ndo)]
    subprocess.run(
        [sys.executable, *scene, "--out", str(DOCS / "foxglove" / "scene.png")], check=True
    )
    layout = [
        "layout",
        "scenarios/paper.toml",
        "--out",
        str(DOCS / "foxglove" / "formation-layout.json"),
    ]
    subprocess.run([*formation, *layout], check=True, cwd=ROOT)
    report = (args.runs / "report.md").read_text()
    (DOCS / "paper_report.md").write_text(report.replace(str(args.runs) + "/", "runs/paper/"))
    comparison = json.loads((args.runs / "comparison.json").read_text())
    README.write_text(replace_block(README.read_text(), results_table(comparison), RESULTS))
    print(f"docs/ and the README's results table regenerated from {args.runs}")
    if not args.no_bench:
        table = args.runs / "bench.md"
        bench = [sys.executable, str(ROOT / "benchmarks" / "bench.py"), "--markdown", str(table)]
        subprocess.run(bench, check=True, cwd=ROOT)
        README.write_text(replace_block(README.read_text(), table.read_text().strip(), BENCH))
        print("the README's performance table regenerated")


if __name__ == "__main__":
    main()
