"""`formation robustness`: the delay × loss grid through the command line, its breaking
points and figures."""

import subprocess

from support import FORMATION, PAPER, ROOT


def test_robustness_finds_where_the_formation_stops_forming(tmp_path, fmu_path):
    out = tmp_path / "rob"
    # AFSMC forms in about 5 s; with every share lost (loss 1) or every share older than
    # max_age (a delay of 400 steps > 200) its followers only coast: it cannot form
    done = subprocess.run(
        [*FORMATION, "robustness", str(PAPER), "--delay", "0,400", "--loss", "0,1.0",
         "--methods", "afsmc", "--set", "simulation.duration=7", "--jobs", "2",
         "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "4 runs in" in done.stdout and "0 failed" in done.stdout
    report = (out / "report.md").read_text()
    assert "| afsmc | 400 steps | 1.0 |" in report
    settling = report.split("## settling time into the band [s]")[1].split("##")[0]
    rows = {line.split("|")[1].strip(): line for line in settling.splitlines() if "|" in line}
    formed, broken = rows["0"].split("|")[2].strip(), rows["0"].split("|")[3].strip()
    assert 4.0 < float(formed) < 6.0 and broken == "**inf**"
    assert rows["400"].split("|")[2].strip() == "**inf**"
    for name in ("slot_error_settling_time", "slot_error_steady_rms", "chattering_tv_per_s_sum"):
        assert (out / f"fig_robustness_{name}.png").stat().st_size > 10_000
    again = subprocess.run(  # resumable, like every sweep: nothing left to run
        [*FORMATION, "robustness", str(PAPER), "--delay", "0,400", "--loss", "0,1.0",
         "--methods", "afsmc", "--set", "simulation.duration=7", "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )  # fmt: skip
    assert again.returncode == 0 and "4 were done before" in again.stdout
