"""The tests' constants and helpers: real `formation` processes, in-process runs, and
comparing recorded runs."""

import base64
import fcntl
import hashlib
import os
import re
import selectors
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

import numpy as np
from mcap.reader import make_reader

from controllers.comm.keys import agent_of_topic
from controllers.methods import PAPER_METHODS
from controllers.util.ranges import parse_ranges
from orchestrator.analysis.reader import load_run
from orchestrator.run import RunOptions, RunResult, run_scenario
from orchestrator.scenario.model import Scenario

ROOT = Path(__file__).parents[1]
PAPER = ROOT / "scenarios" / "paper.toml"
RING = ROOT / "scenarios" / "ring6.toml"
FORMATION = [sys.executable, "-m", "orchestrator.cli"]
METHODS = PAPER_METHODS  # the tests import it from here
# the npm packages of the tests that run node: Foxglove's official WebSocket client, the MCAP
# library's TypeScript reader and a zstd decoder for it; installed once into build/node
NODE_PACKAGES = ("@foxglove/ws-protocol@0.8.0", "ws@8.23.3", "@mcap/core@2.2.2", "fzstd@0.1.1")
NODE_DIR = ROOT / "build" / "node"
NODE_SCRIPTS = ROOT / "tests" / "node"


def run_inprocess(scenario: Scenario, out: Path, **options) -> RunResult:
    """`scenario` run in this process (the reference every transport must equal)."""
    return run_scenario(scenario, out, RunOptions(mode="inprocess", **options))


def read_line(stream: IO[str], timeout: float, what: str) -> str:
    """The next line of a child's text pipe; fail if none comes within `timeout` s."""
    with selectors.DefaultSelector() as sel:
        sel.register(stream, selectors.EVENT_READ)
        if not sel.select(timeout):
            raise AssertionError(f"no {what} within {timeout:g} s")
    return stream.readline()


def read_until(stream: IO[str], found: Callable[[str], bool], timeout: float, what: str) -> str:
    """What a child writes to a text pipe up to the end of the first line that `found`
    accepts (that line last); fail if none comes within `timeout` s.  Read byte by byte from
    the descriptor: nothing after that line is taken from whoever reads on (communicate)."""
    deadline = time.monotonic() + timeout
    said, line = "", b""
    with selectors.DefaultSelector() as sel:
        sel.register(stream.fileno(), selectors.EVENT_READ)
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not sel.select(left):
                raise AssertionError(f"no {what} within {timeout:g} s; said: {said!r}")
            byte = os.read(stream.fileno(), 1)
            if not byte:
                raise AssertionError(f"no {what}: the output ended; said: {said!r}")
            line += byte
            if byte == b"\n":
                said += line.decode(errors="replace")
                if found(line.decode(errors="replace")):
                    return said
                line = b""


STEPPING = re.compile(r"run \S+: stepping \d+ agents")
PROGRESS = re.compile(r": (\d+)% \([\d.]+ s\)$")  # the progress on a pipe: a line every 10 %


def pids_of(said: str) -> dict[int, int]:
    """The pid of each agent process a run spawned (agent → pid), as the stepping line in
    `said` (its stderr) names them."""
    (line,) = [line for line in said.splitlines() if STEPPING.match(line)]
    pids = {}
    for agents, pid in re.findall(r"agents? ([\d,-]+): pid (\d+)", line):
        pids |= dict.fromkeys(parse_ranges(agents), int(pid))
    return pids


def besides_progress(said: str) -> list[str]:
    """The lines of a run's stderr but its stepping line and its progress."""
    return [
        line
        for line in said.splitlines()
        if not STEPPING.match(line) and not PROGRESS.search(line.rstrip())
    ]


def stepping(proc: subprocess.Popen, timeout: float = 60) -> tuple[dict[int, int], str]:
    """Wait until `formation run|launch` (not --quiet) says on stderr that its stepping
    starts; the pid of each agent process it spawned (`pids_of`) and what it said on stderr
    until then."""
    said = read_until(proc.stderr, STEPPING.match, timeout, "stepping line")
    return pids_of(said), said


def progress(proc: subprocess.Popen, percent: int, timeout: float = 120) -> str:
    """Wait until the progress of `formation run` (not --quiet) has reached `percent` %;
    what it said on stderr until then."""

    def reached(line: str) -> bool:
        done = PROGRESS.search(line.rstrip())
        return done is not None and int(done.group(1)) >= percent

    return read_until(proc.stderr, reached, timeout, f"progress of {percent} %")


def alive(pid: int) -> bool:
    """The process `pid` goes on (a process that has ended is a zombie until it is reaped)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def wait_for(predicate, timeout: float, what: str):
    """Poll `predicate` until it returns something truthy; fail after `timeout` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := predicate():
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def start_run(tmp_path: Path, run_id: str, *args: str, overrides=()) -> subprocess.Popen:
    """`formation run scenarios/paper.toml` in the background, output in tmp_path/run_id
    (with its stepping line and its progress on stderr: `stepping`, `progress`)."""
    sets = [a for o in overrides for a in ("--set", o)]
    command = [*FORMATION, "run", str(PAPER), "--out", str(tmp_path / run_id)]
    return subprocess.Popen(
        [*command, "--run-id", run_id, *sets, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )


def start_formation(*args: str) -> subprocess.Popen:
    """`formation ARGS` in the background, its output in text pipes."""
    return subprocess.Popen(
        [*FORMATION, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT
    )


def foxglove_url(proc: subprocess.Popen) -> str:
    """The address a `formation run|replay --foxglove` serves on, as it prints it."""
    while True:
        line = read_line(proc.stdout, 60, "the Foxglove address")
        assert line, proc.stderr.read()
        if line.startswith("Foxglove: "):
            return line.split()[1]


def agent_credentials(out_dir: Path, agent: int, timeout: float = 30) -> Path:
    """The credentials file that `formation run --external-agents --out out_dir` writes for
    `agent` (waiting until it is there)."""
    path = out_dir / "credentials" / f"agent-{agent}.json"
    return wait_for(path.exists, timeout, f"{path}") and path


def secure_init(out: Path) -> Path:
    """`formation secure init` for the paper scenario into `out` (returned)."""
    command = [*FORMATION, "secure", "init", "--scenario", str(PAPER), "--out", str(out)]
    done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    return out


def start_agent(run_id: str, agent: int, endpoint: str, *args: str) -> subprocess.Popen:
    """`formation agent` in the background (`args` give its credentials or --insecure)."""
    return subprocess.Popen(
        [*FORMATION, "agent", "--run", run_id, "--id", str(agent), "--connect", endpoint, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=ROOT,
    )


def step_messages(mcap: Path) -> list[tuple[str, int, bytes]]:
    """Every recorded message but the wall-clock diagnostics (of the master and of each
    agent process), in file order: the step messages and the scene topics."""
    with mcap.open("rb") as f:
        return [
            (c.topic, m.log_time, m.data)
            for _, c, m in make_reader(f).iter_messages(log_time_order=False)
            if not c.topic.endswith("diagnostics")
        ]


def assert_identical(a: Path, b: Path) -> None:
    ma, mb = step_messages(a), step_messages(b)
    assert len(ma) == len(mb) > 0
    assert [m[:2] for m in ma] == [m[:2] for m in mb]
    la, lb = load_run(a), load_run(b)
    for topic, fields in la.topics.items():
        if topic.endswith("diagnostics"):
            continue
        for name, values in fields.items():
            other = lb.topics[topic][name]
            if values.dtype.kind == "O":  # JSON values (the events')
                assert values.tolist() == other.tolist(), (topic, name)
            else:  # NaN: a JSON field a record lacks
                assert np.array_equal(values, other, equal_nan=True), (topic, name)
    assert ma == mb  # byte for byte


STEP_FIELDS = {
    "state": ("k", "t", "x", "y", "theta", "v", "omega", "vx", "vy"),
    "cmd": ("k", "t", "tau_l", "tau_r", "ux", "uy", "sx", "sy", "dhat_x", "dhat_y"),
    "share": ("k", "t", "x", "y", "vx", "vy", "ux", "uy", "dux", "duy", "dhat_x", "dhat_y"),
    "truth": ("k", "t", "delta_x", "delta_y", "ax", "ay"),
}


def step_data_digest(mcap: Path) -> str:
    """sha256 of every step message's values (not of their encoding, nor of the topic's name
    in the log's format): each step topic by its role, /agent/<i>/<kind> (the names the
    digests of tests/golden.json were taken with), in the order of those names, each field
    of the log format in its order, as little-endian int64/float64."""
    log = load_run(mcap)
    by_role = {}
    for topic in log.topics:
        agent, kind = agent_of_topic(topic) or (None, "")
        if kind in STEP_FIELDS:
            by_role[f"/agent/{agent}/{kind}"] = (topic, kind)
    digest = hashlib.sha256()
    for role, (topic, kind) in sorted(by_role.items()):
        digest.update(role.encode())
        for name in STEP_FIELDS[kind]:
            dtype = "<i8" if name == "k" else "<f8"
            digest.update(np.ascontiguousarray(log.field(topic, name), dtype=dtype).tobytes())
    return digest.hexdigest()


def node_env() -> dict[str, str]:
    """The environment for `node tests/node/SCRIPT.cjs`: NODE_PATH to NODE_PACKAGES, which are
    installed into build/node by npm the first time (.ci/run installs node and npm)."""
    for tool in ("node", "npm"):
        assert shutil.which(tool), f"no {tool}: .ci/run installs it (Debian's nodejs and npm)"
    stamp = NODE_DIR / "installed.txt"
    NODE_DIR.mkdir(parents=True, exist_ok=True)
    with (NODE_DIR / ".lock").open("w") as lock:  # one install for every test worker
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not stamp.exists() or stamp.read_text() != "\n".join(NODE_PACKAGES):
            _npm_install(stamp)
    return {**os.environ, "NODE_PATH": str(NODE_DIR / "node_modules")}


def _npm_install(stamp: Path) -> None:
    """NODE_PACKAGES into NODE_DIR; a registry that does not answer fails here, not by
    hanging the suite."""
    command = ["npm", "install", "--no-audit", "--no-fund", "--prefix", str(NODE_DIR)]
    try:
        done = subprocess.run(
            [*command, *NODE_PACKAGES], capture_output=True, text=True, timeout=300
        )
    except subprocess.TimeoutExpired as exc:
        raise AssertionError(f"npm install took over 300 s: {exc.stderr!r}") from None
    assert done.returncode == 0, done.stderr
    stamp.write_text("\n".join(NODE_PACKAGES))


def protobuf_class(channel: dict):
    """The message class of a protobuf channel, from the schema a Foxglove server advertised."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    assert channel["encoding"] == "protobuf" and channel["schemaEncoding"] == "protobuf"
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
