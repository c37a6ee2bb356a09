"""`formation launch` against a real OpenSSH server: an sshd started here on 127.0.0.1 (a free
port, host and user keys made for the test, its own known_hosts), the run's hosts reached
through it.  The launch of the paper scenario records the in-process data; a killed SSH
session ends the run at once, naming its host, and leaves no process behind; a host with
another version is refused before anything starts; --rehearse and --dry-run do what the
guide says."""

import json
import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from mcap.reader import make_reader
from support import (
    FORMATION,
    PAPER,
    ROOT,
    assert_identical,
    read_line,
    run_inprocess,
    stepping,
    wait_for,
)

from orchestrator.analysis.mcap_file import read_mcap
from orchestrator.cli import main as formation
from orchestrator.launch.session import free_tcp_port
from orchestrator.scenario.model import load_scenario

SSHD = shutil.which("sshd") or "/usr/sbin/sshd"
PYTHON = str(ROOT / ".venv" / "bin" / "python") if (ROOT / ".venv").exists() else None
EXAMPLE = ROOT / "deployments" / "example.toml"


@dataclass
class Sshd:
    port: int
    pid: int
    ssh: str  # the deployment's [ssh] table


def sh(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(list(args), capture_output=True, text=True, check=False)


@pytest.fixture
def sshd(tmp_path):
    """An OpenSSH server on 127.0.0.1 for this user, with keys made here."""
    if not Path(SSHD).exists():
        pytest.fail(f"no sshd at {SSHD}: install openssh-server (.ci/run does)")
    keys = tmp_path / "ssh"
    keys.mkdir()
    for name in ("host_key", "user_key"):
        made = sh("ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-f", str(keys / name))
        assert made.returncode == 0, made.stderr
    shutil.copy(keys / "user_key.pub", keys / "authorized_keys")
    port = free_tcp_port()
    config = keys / "sshd_config"
    config.write_text(
        f"Port {port}\nListenAddress 127.0.0.1\nHostKey {keys / 'host_key'}\n"
        f"PidFile {keys / 'sshd.pid'}\nAuthorizedKeysFile {keys / 'authorized_keys'}\n"
        "UsePAM no\nStrictModes no\nPasswordAuthentication no\n"
        "KbdInteractiveAuthentication no\nPermitRootLogin prohibit-password\n"
    )
    if os.geteuid() == 0:
        Path("/run/sshd").mkdir(mode=0o755, exist_ok=True)  # its privilege separation directory
    host_key = (keys / "host_key.pub").read_text().split()
    (keys / "known_hosts").write_text(f"[127.0.0.1]:{port} {host_key[0]} {host_key[1]}\n")
    (keys / "ssh_config").write_text("")  # not the user's own: the test's settings only
    server = subprocess.Popen(
        [SSHD, "-D", "-e", "-f", str(config)], stderr=subprocess.PIPE, text=True
    )
    line = read_line(server.stderr, 10, "sshd listening")
    if "listening" not in line:
        server.kill()
        pytest.fail(f"sshd did not start: {line}{server.stderr.read()}")
    ssh = (
        f'[ssh]\nconfig = "{keys / "ssh_config"}"\nidentity = "{keys / "user_key"}"\n'
        f'known_hosts = "{keys / "known_hosts"}"\n'
    )
    yield Sshd(port, server.pid, ssh)
    server.kill()
    server.wait()


def host(name: str, port: int, python: str | None = PYTHON, extra: str = "") -> str:
    return (
        f'[[hosts]]\nname = "{name}"\naddress = "127.0.0.1"\nport = {port}\n'
        f'python = "{python}"\n{extra}\n'
    )


def write_deployment(tmp_path: Path, sshd: Sshd, hosts: str, duration: float = 1.0) -> Path:
    path = tmp_path / "deployment.toml"
    path.write_text(
        f'scenario = "{PAPER}"\n[run]\nout = "{tmp_path / "launched"}"\n'
        f'set = ["simulation.duration={duration}"]\n'
        f'[orchestrator]\naddress = "127.0.0.1"\n[router]\nport = {free_tcp_port()}\n'
        f"{sshd.ssh}{hosts}"
    )
    return path


def launch(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*FORMATION, "launch", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        start_new_session=True,
    )


def children(pid: int) -> list[int]:
    """Every descendant of `pid` (from /proc)."""
    parents = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(stat.parent.name)] = int(fields[1])
    found, frontier = [], [pid]
    while frontier:
        here = frontier.pop()
        kids = [p for p, parent in parents.items() if parent == here]
        found += kids
        frontier += kids
    return found


def processes_with(text: str) -> list[int]:
    """Pids of the processes whose command line has `text`."""
    found = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if text.encode() in cmdline.read_bytes().replace(b"\0", b" "):
                found.append(int(cmdline.parent.name))
        except OSError:
            continue
    return [p for p in found if p != os.getpid()]


def placement(mcap: Path) -> dict:
    """Where each agent ran, as the log's metadata says (also of a log in progress)."""
    scenario = read_mcap(mcap, select=lambda _topic: False).metadata["scenario"]
    return json.loads(scenario["placement"])


def assert_nothing_left(sshd: Sshd, run_id: str) -> None:
    """No process of the run on either side: none under the sshd, no ssh client to it, none
    with the run id on its command line."""
    wait_for(lambda: not children(sshd.pid), 5, "the sshd's sessions to end")
    assert not processes_with(f"-p {sshd.port} 127.0.0.1")
    assert not processes_with(f"--run {run_id}")


def test_a_launch_over_ssh_records_the_in_process_data_and_where_each_agent_ran(
    tmp_path, sshd, fmu_path
):
    hosts = host("alpha", sshd.port, extra="router = true") + host(
        "beta", sshd.port, extra='agents = "1-4"\nagents_per_process = 2'
    )
    deployment = write_deployment(tmp_path, sshd, hosts)
    run_id = f"launch-{os.getpid()}"
    proc = launch(str(deployment), "--run-id", run_id)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 0, out + err
    assert "[alpha] zenoh router" in out and "listening on" in out
    assert "[beta] agents 1-2: run" in out and "[beta] agents 3-4: run" in out
    assert "host alpha: stopped: router exited with code 0" in out
    assert "host beta: agents-1-2 exited with code 0, agents-3-4 exited with code 0" in out
    mcap = tmp_path / "launched" / "run.mcap"
    reference = run_inprocess(load_scenario(PAPER, ["simulation.duration=1"]), tmp_path / "ref")
    assert_identical(reference.mcap, mcap)
    where = placement(mcap)
    assert {a["host"] for a in where["agents"].values()} == {"beta"}
    assert where["agents"]["3"]["process"] == "agents-3-4"
    assert where["agents"]["1"]["pid"] != where["agents"]["3"]["pid"]
    assert where["router"]["host"] == "alpha" and where["orchestrator"]["pid"] == proc.pid
    assert {a["version"] for a in where["agents"].values()} == {where["orchestrator"]["version"]}
    assert_nothing_left(sshd, run_id)
    assert not list(Path("/tmp").glob(f"formation-secrets-{proc.pid}-*"))


def session_of(pid: int, sshd: Sshd) -> list[int]:
    """The sshd processes between `pid` and the listening sshd: its SSH session."""
    chain = []
    while pid not in (sshd.pid, 0, 1):
        pid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        if Path(f"/proc/{pid}/comm").read_text().strip().startswith("sshd") and pid != sshd.pid:
            chain.append(pid)
    return chain


@pytest.mark.serial  # it times how soon a fault is noticed
def test_a_lost_ssh_connection_ends_the_run_at_once_naming_the_host(tmp_path, sshd, fmu_path):
    hosts = host("alpha", sshd.port, extra='router = true\nagents = "1-2"') + host(
        "beta", sshd.port, extra='agents = "3-4"'
    )
    deployment = write_deployment(tmp_path, sshd, hosts, duration=60)
    run_id = f"lost-{os.getpid()}"
    proc = launch(str(deployment), "--run-id", run_id)
    try:
        stepping(proc)  # its log's metadata, written before, says where each agent runs
        agent = placement(tmp_path / "launched" / "run.mcap.part")["agents"]["3"]["pid"]
        session = session_of(agent, sshd)
        assert session, "agent 3 is not under an sshd session"
        killed = time.monotonic()
        for pid in session:
            os.kill(pid, signal.SIGKILL)
        out, err = proc.communicate(timeout=30)
        took = time.monotonic() - killed
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 1, out + err
    assert "host beta: SSH connection lost" in out + err
    assert took < 2.0, f"the run took {took:.2f} s to end"
    assert "host alpha: stopped: router exited with code 0, agent-1 " in out  # in turn
    assert_nothing_left(sshd, run_id)


def test_a_host_with_another_version_is_refused_before_anything_starts(tmp_path, sshd):
    fake = tmp_path / "fake"
    (fake / "formation_cosim-0.0.1.dist-info").mkdir(parents=True)
    (fake / "formation_cosim-0.0.1.dist-info" / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: formation-cosim\nVersion: 0.0.1\n"
    )
    wrapper = tmp_path / "old-python"
    wrapper.write_text(f'#!/bin/sh\nPYTHONPATH={fake} exec {PYTHON} "$@"\n')
    wrapper.chmod(0o755)
    hosts = host("alpha", sshd.port, extra="router = true") + host(
        "beta", sshd.port, python=str(wrapper), extra='agents = "1-4"'
    )
    deployment = write_deployment(tmp_path, sshd, hosts)
    proc = launch(str(deployment))
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, out + err
    assert f"error: host beta (127.0.0.1:{sshd.port}): formation-cosim 0.0.1 there, " in err
    assert "Traceback" not in err
    assert "[alpha]" not in out and "listening" not in out  # nothing was started
    assert not (tmp_path / "launched" / "run.mcap").exists()
    wait_for(lambda: not children(sshd.pid), 5, "the sshd's sessions to end")


def test_an_unreachable_or_unknown_host_is_named_with_ssh_s_reason(tmp_path, sshd, capsys):
    closed = free_tcp_port()
    deployment = write_deployment(tmp_path, sshd, host("far", closed, extra='agents = "1-4"'))
    assert formation(["launch", str(deployment)]) == 2
    err = capsys.readouterr().err
    assert f"error: host far (127.0.0.1:{closed}): unreachable over ssh: " in err
    assert "Connection refused" in err
    # a host whose key is not in known_hosts is refused: no host-key bypass
    text = deployment.read_text().replace("known_hosts = ", "# known_hosts = ")
    deployment.write_text(text.replace(f"port = {closed}", f"port = {sshd.port}"))
    assert formation(["launch", str(deployment)]) == 2
    assert "Host key verification failed" in capsys.readouterr().err


def test_rehearse_runs_the_example_deployment_on_this_machine(tmp_path, fmu_path):
    out = tmp_path / "rehearsed"
    proc = launch(
        str(EXAMPLE), "--rehearse", "--set", "simulation.duration=1", "--out", str(out), "--quiet"
    )
    stdout, err = proc.communicate(timeout=180)
    assert proc.returncode == 0, stdout + err
    assert "[beta] agent 1: run" in stdout and "[gamma] agent 4: run" in stdout
    assert "host alpha: stopped: router exited with code 0" in stdout
    reference = run_inprocess(load_scenario(PAPER, ["simulation.duration=1"]), tmp_path / "ref")
    assert_identical(reference.mcap, out / "run.mcap")
    where = placement(out / "run.mcap")
    assert {i: a["host"] for i, a in where["agents"].items()} == {
        "1": "beta", "2": "beta", "3": "gamma", "4": "gamma"
    }  # fmt: skip


def test_dry_run_prints_every_command_with_credentials_redacted_and_starts_nothing(
    tmp_path, capsys
):
    out = tmp_path / "never"
    assert (
        formation(["launch", str(EXAMPLE), "--dry-run", "--run-id", "lab1", "--out", str(out)]) == 0
    )
    printed = capsys.readouterr().out
    lines = printed.splitlines()
    ssh = "ssh -T -o BatchMode=yes -o ConnectTimeout=10"
    assert any(
        line.startswith(f"check gamma: {ssh}") and "-p 2222 192.168.1.13" in line for line in lines
    )
    assert sum(line.startswith(("check ", "start ")) for line in lines) == 6  # 3 hosts, twice
    assert (
        "  router: /opt/formation-cosim/.venv/bin/python -m orchestrator.cli router --secure - "
        "--listen tcp/192.168.1.11:7447 < (its configuration and passwords: redacted)"
    ) in lines
    assert (
        "  agent-3: /opt/formation-cosim/.venv/bin/python -m orchestrator.cli agent --run lab1 "
        "--id 3 --connect tcp/192.168.1.11:7447 --credentials - < (its credentials: redacted)"
    ) in lines
    assert '"password"' not in printed and "passwords.txt" not in printed
    assert not out.exists()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (('agents = "3-4"', 'agents = "2-4"'), "hosts.2.agents: agent 2 is on host beta too"),
        (('agents = "3-4"', 'agents = "3"'), "hosts: agents 4 of the scenario are on no host"),
        (('agents = "3-4"', 'agents = "3-9"'), "hosts.2.agents: agent 5 is not in the scenario"),
        (("port = 2222", "port = 0"), "hosts.2.port: must be an integer from 1 to 65535"),
        (('mode = "lockstep"', 'mode = "fast"'), "run.mode: must be one of lockstep"),
        (('mode = "lockstep"', "modes = 1"), "run.modes: unknown key (known here: "),
        (('name = "gamma"', 'name = "beta"'), "hosts.2.name: 'beta' is given twice"),
        (('name = "gamma"', 'nmae = "gamma"'), "hosts.2.nmae: unknown key"),
    ],
)
def test_a_bad_deployment_is_one_line_naming_the_file_and_key(tmp_path, capsys, edit, message):
    path = tmp_path / "bad.toml"
    text = EXAMPLE.read_text().replace('"../scenarios/paper.toml"', f'"{PAPER}"')
    path.write_text(text.replace(*edit))
    assert formation(["launch", str(path), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: {message}") and err.count("\n") == 1, err


def test_ctrl_c_stops_every_host_and_says_how_each_ended(tmp_path, fmu_path):
    out = tmp_path / "interrupted"
    run_id = f"ctrl-c-{os.getpid()}"
    args = ["--rehearse", "--set", "simulation.duration=60", "--out", str(out)]
    proc = launch(str(EXAMPLE), *args, "--run-id", run_id)
    try:
        stepping(proc)
        os.kill(proc.pid, signal.SIGINT)
        stdout, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, stdout + err
    assert "interrupted (SIGINT)" in err
    assert "host alpha: stopped: router exited with code 0\n" in stdout
    # told by the orchestrator that the run is over, the agents left by themselves
    assert "host beta: agent-1 exited with code 0, agent-2 exited with code 0\n" in stdout
    assert "host gamma: agent-3 exited with code 0, agent-4 exited with code 0\n" in stdout
    assert not processes_with(f"--run {run_id}")
    assert not processes_with("orchestrator.launch.remote serve")
    with (out / "run.mcap").open("rb") as f:
        outcome = next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "outcome")
    assert outcome["status"] == "interrupted" and outcome["reason"] == "SIGINT"
