"""The command line: clear errors (exit 2, no traceback) on bad input, help everywhere."""

import socket
import subprocess

import pytest
from support import FORMATION, PAPER, ROOT


def formation(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*FORMATION, *args], capture_output=True, text=True, cwd=ROOT, timeout=60)


@pytest.mark.parametrize(
    "command",
    [
        "run",
        "agent",
        "paper",
        "report",
        "compare",
        "replay",
        "router",
        "secure",
        "build-fmu",
        "sweep",
        "robustness",
        "animate",
        "layout",
        "scenario",
    ],
)
def test_every_command_has_help(command):
    done = formation(command, "--help")
    assert done.returncode == 0 and "usage: formation" in done.stdout
    assert len(done.stdout) > 200


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "missing.toml"], "missing.toml: no such scenario file"),
        (["run", str(PAPER), "--set", "controller.c=-1"], "controller.c: must be > 0"),
        (["run", str(PAPER), "--mode", "realtime", "--rt-factor", "0"], "must be > 0"),
        (["report", str(PAPER)], "not an MCAP file"),
        (["run", str(PAPER), "--agents-per-process", "0"], "--agents-per-process must be >= 1"),
        (["run", str(PAPER), "--join-timeout", "-1"], "--join-timeout must be > 0"),
        (["agent", "--run", "r", "--ids", "3-1", "--connect", "tcp/x:1"], "'3-1' is not a range"),
    ],
)
def test_bad_input_is_one_clear_line(args, message):
    done = formation(*args)
    assert done.returncode == 2
    assert message in done.stderr and "Traceback" not in done.stderr


def test_an_endpoint_in_use_is_a_clear_error(fmu_path, tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out = tmp_path / "run"
        done = formation("run", str(PAPER), "--listen", f"tcp/127.0.0.1:{port}", "--out", str(out))
    assert done.returncode == 2
    assert "cannot open the Zenoh session" in done.stderr and "Traceback" not in done.stderr
    assert not list(out.glob("*.mcap*")), "a run that never started leaves no log behind"


def test_build_fmu_prints_the_path_of_the_fmu(fmu_path):
    done = formation("build-fmu")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(fmu_path)


def test_a_run_of_many_followers_names_the_worst_median_and_best(fmu_path, tmp_path):
    scenario = tmp_path / "twelve.toml"
    made = formation("scenario", "new", "--followers", "12", "--graph", "ring", "--shape", "line")
    assert made.returncode == 0
    scenario.write_text(made.stdout)
    done = formation(
        "run", str(scenario), "--mode", "inprocess", "--quiet", "--out", str(tmp_path / "run"),
        "--set", "simulation.duration=0.05",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = [line for line in done.stdout.splitlines() if "final formation error" in line]
    assert [line.split()[0] for line in lines] == ["worst", "median", "best"]
    errors = [float(line.split("error")[1].split()[0]) for line in lines]
    assert errors == sorted(errors, reverse=True)
    assert "12 followers" in done.stdout
