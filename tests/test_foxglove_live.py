"""Live in Foxglove (issue 13): a WebSocket client written from the Foxglove protocol (the
`websockets` package, not the SDK) connects to a live run and to a replay on loopback,
subscribes, and receives the messages of that run, byte for byte those of its log; a client
that never reads does not hold the run up nor change its data."""

import contextlib
import json
import re
import socket
import struct
import subprocess
import threading
import time

import pytest
from mcap.reader import make_reader
from support import (
    FORMATION,
    PAPER,
    PROGRESS,
    ROOT,
    assert_identical,
    besides_progress,
    foxglove_url,
    protobuf_class,
    read_line,
    run_inprocess,
)
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from orchestrator.analysis.mcap_file import iter_messages
from orchestrator.launch.session import free_tcp_port
from orchestrator.scenario.model import load_scenario

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01  # binary opcode: subscription id (u32), log time (u64), payload


class Client:
    """A Foxglove WebSocket client: server info, advertised channels, subscriptions."""

    def __init__(self, ws, topics: tuple[str, ...]) -> None:
        """Reads the server's messages until `topics` are advertised."""
        self.ws = ws
        self.info: dict = {}
        self.channels: dict[str, dict] = {}
        while not (self.info and set(topics) <= set(self.channels)):
            message = json.loads(self.ws.recv(timeout=10))
            if message["op"] == "serverInfo":
                self.info = message
            elif message["op"] == "advertise":
                self.channels |= {c["topic"]: c for c in message["channels"]}
        self.topics: dict[int, str] = {}

    def subscribe(self, *topics: str) -> None:
        subscriptions = []
        for topic in topics:
            sub = len(self.topics) + 1
            self.topics[sub] = topic
            subscriptions.append({"id": sub, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def receive_until_closed(self, timeout: float) -> list[tuple[str, int, bytes]]:
        """(topic, log time, payload) of every message until the server goes away."""
        got, deadline = [], time.monotonic() + timeout
        try:
            while time.monotonic() < deadline:
                message = self.ws.recv(timeout=deadline - time.monotonic())
                if isinstance(message, bytes) and message[0] == MESSAGE_DATA:
                    sub, log_time = struct.unpack_from("<IQ", message, 1)
                    got.append((self.topics[sub], log_time, message[13:]))
        except (ConnectionClosed, TimeoutError):
            pass
        return got


def test_a_client_watches_a_live_lockstep_run(tmp_path, fmu_path):
    out = tmp_path / "live"
    command = [*FORMATION, "run", str(PAPER), "--out", str(out), "--run-id", "live-13"]
    proc = subprocess.Popen(
        [*command, "--quiet", "--set", "simulation.duration=1", "--foxglove", "127.0.0.1:0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        url = foxglove_url(proc)
        assert url.startswith("ws://127.0.0.1:")  # loopback
        with connect(url, subprotocols=SUBPROTOCOLS, open_timeout=10) as ws:
            client = Client(ws, ("/scene", "/robot_1/state"))
            assert ws.subprotocol in SUBPROTOCOLS
            assert client.info["name"] == "formation live-13"
            scene = client.channels["/scene"]
            assert scene["schemaName"] == "foxglove.SceneUpdate"
            state = client.channels["/robot_1/state"]
            assert (state["schemaName"], state["encoding"]) == ("formation_msgs/msg/State", "cdr")
            client.subscribe("/scene", "/robot_1/state")
            got = client.receive_until_closed(timeout=120)
        assert proc.wait(timeout=60) == 0, proc.stderr.read()
    finally:
        proc.kill()
    recorded = {(t, time, data) for t, time, data in iter_messages(out / "run.mcap")}
    scenes = [m for m in got if m[0] == "/scene"]
    states = [m for m in got if m[0] == "/robot_1/state"]
    # most of the run, in order, the step topics at 50 Hz too, each message one of this
    # run's log
    assert len(scenes) > 25 and len(states) > 25, (len(scenes), len(states))
    assert [t for _, t, _ in states] == sorted(t for _, t, _ in states)
    assert all(t % 20_000_000 == 0 for _, t, _ in states)
    assert all(m in recorded for m in scenes + states)
    update = protobuf_class(scene).FromString(scenes[-1][2])
    assert {e.id for e in update.entities} >= {"robot/1", "robot/4", "links", "reference"}


def test_a_client_watches_a_replay(tmp_path, fmu_path):
    sc = load_scenario(PAPER, ["simulation.duration=0.3"])
    log = run_inprocess(sc, tmp_path / "run").mcap
    proc = subprocess.Popen(
        [*FORMATION, "replay", str(log), "--foxglove", "127.0.0.1:0", "--wait", "30"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        with connect(foxglove_url(proc), subprotocols=SUBPROTOCOLS, open_timeout=10) as ws:
            client = Client(ws, ("/scene", "/tf", "/robot_2/cmd"))
            assert client.channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
            client.subscribe("/scene", "/robot_2/cmd")  # the replay starts once a client listens
            got = client.receive_until_closed(timeout=60)
        assert proc.wait(timeout=30) == 0, proc.stderr.read()
    finally:
        proc.kill()
    expected = [m for m in iter_messages(log) if m[0] in ("/scene", "/robot_2/cmd")]
    assert got == expected and len(expected) == 16 + 301


@pytest.mark.serial  # it times the run against a client that never reads
def test_a_client_that_never_reads_holds_nothing_up(tmp_path, fmu_path):
    sc = load_scenario(PAPER, ["simulation.duration=1"])
    port = free_tcp_port()
    subscribed = threading.Event()
    clients = []

    def stalled_client():
        ws = connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, legacy=True)
        client = Client(ws, ("/scene", "/robot_4/truth"))
        client.subscribe(*client.channels)  # everything, and then it never reads
        clients.append(client)
        subscribed.set()

    def on_notice(text):
        if text.startswith("Foxglove: "):
            threading.Thread(target=stalled_client, daemon=True).start()
            assert subscribed.wait(10)
            time.sleep(0.2)  # the subscription reached the server

    started = time.monotonic()
    live = run_inprocess(sc, tmp_path / "live", foxglove=("127.0.0.1", port), notice=on_notice)
    took = time.monotonic() - started
    plain = run_inprocess(sc, tmp_path / "plain")
    assert live.fault is None and took < 30
    assert_identical(live.mcap, plain.mcap)
    clients[0].ws.close()


def test_a_busy_port_is_a_clear_error(tmp_path, fmu_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        done = subprocess.run(
            [*FORMATION, "run", str(PAPER), "--mode", "inprocess", "--quiet",
             "--set", "simulation.duration=0.01", "--out", str(tmp_path),
             "--foxglove", f"127.0.0.1:{port}"],
            capture_output=True, text=True, cwd=ROOT, timeout=60,
        )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert f"cannot serve Foxglove on 127.0.0.1:{port}" in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "run.mcap").exists()  # refused before any file is written


@pytest.mark.parametrize(
    ("text", "endpoint"),
    [("127.0.0.1:9000", ("127.0.0.1", 9000)), ("9001", ("127.0.0.1", 9001)),
     ("0.0.0.0", ("0.0.0.0", 8765)), ("[::1]:0", ("::1", 0))],
)  # fmt: skip
def test_foxglove_endpoints(text, endpoint):
    from orchestrator.foxglove.live import parse_endpoint

    assert parse_endpoint(text) == endpoint


def test_a_slow_client_of_a_replay_is_told_what_it_lost_and_so_is_the_console(tmp_path, fmu_path):
    sc = load_scenario(PAPER, ["simulation.duration=2"])
    log = run_inprocess(sc, tmp_path / "run").mcap
    topics = [topic for topic, _, _ in iter_messages(log)]
    total = len(topics)
    proc = subprocess.Popen(
        [*FORMATION, "replay", str(log), "--foxglove", "127.0.0.1:0", "--speed", "max"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
    )  # fmt: skip
    try:
        host, port = foxglove_url(proc).removeprefix("ws://").split(":")
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a slow reader's backlog
        sock.connect((host, int(port)))
        ws = connect(f"ws://{host}:{port}", sock=sock, subprotocols=SUBPROTOCOLS, legacy=True)
        client = Client(ws, ())
        while len(client.channels) < len(set(topics)):  # every channel of the log
            message = json.loads(ws.recv(timeout=10))
            client.channels |= {c["topic"]: c for c in message.get("channels", [])}
        client.subscribe(*client.channels)  # everything, and then it does not read for a while
        open_bus = read_line(proc.stderr, 60, "the replay's warning about its open bus")
        assert open_bus.startswith("warning: the replay's bus session (tcp/127.0.0.1:")
        lost_so_far = read_line(proc.stderr, 60, "a line about the lost messages")
        while PROGRESS.search(lost_so_far.rstrip()):  # a slow replay shows its progress too
            lost_so_far = read_line(proc.stderr, 60, "a line about the lost messages")
        data, statuses = 0, []
        with contextlib.suppress(ConnectionClosed):
            while True:
                message = ws.recv(timeout=30)
                if isinstance(message, bytes):
                    data += 1
                else:
                    statuses.append(json.loads(message))
        assert proc.wait(timeout=30) == 0
        said = besides_progress(proc.stderr.read())
    finally:
        proc.kill()
    assert re.fullmatch(r"Foxglove: client 127.0.0.1:\d+ lost \d+ of \d+ messages so far \(it "
                        r"reads slower than they are sent\)\n", lost_so_far)  # fmt: skip
    (last,) = said  # at most one line every 10 s while it loses, and one at the end
    lost = int(re.fullmatch(rf"Foxglove: client 127.0.0.1:\d+ lost (\d+) of {total} messages "
                            r"\(it read slower than they were sent\)", last)[1])  # fmt: skip
    assert 0 < lost < total and data == total - lost  # every message is delivered or counted
    assert statuses[-1] == {
        "op": "status",
        "level": 1,
        "message": f"formation: lost {lost} of {total} messages (it read slower than they were "
        "sent)",
        "id": "formation/lost-messages",
    }


def test_a_strangers_failed_handshakes_do_not_flood_the_output():
    from orchestrator.foxglove.server import FoxgloveServer

    lines: list[str] = []
    server = FoxgloveServer("127.0.0.1", 0, "refusing", warn=lines.append)
    for n in range(60):
        offered = ["nonsense"] if n % 2 else None
        with contextlib.suppress(InvalidStatus):
            connect(server.url, subprotocols=offered, open_timeout=5).close()
    for subprotocol in SUBPROTOCOLS:  # either name of the protocol is accepted
        with connect(server.url, subprotocols=[subprotocol], open_timeout=5) as ws:
            assert ws.subprotocol == subprotocol
            assert json.loads(ws.recv(timeout=5))["op"] == "serverInfo"
    server.close()
    assert len(lines) == 2, lines  # the first refusal at once, the next 59 in one line at the end
    assert re.fullmatch(
        r"Foxglove: refused a connection from 127.0.0.1:\d+: missing subprotocol; further "
        r"refusals: one line per 10 s",
        lines[0],
    )
    assert lines[1].startswith("Foxglove: refused 59 more connections (the last from 127.0.0.1:")
    assert "invalid subprotocol; expected one of foxglove.sdk.v1, foxglove.websocket.v1" in lines[1]


def test_serving_beyond_loopback_is_said_and_recorded(tmp_path, fmu_path):
    done = subprocess.run(
        [*FORMATION, "run", str(PAPER), "--mode", "inprocess", "--quiet", "--out", str(tmp_path),
         "--set", "simulation.duration=0.05", "--foxglove", "0.0.0.0:0"],
        capture_output=True, text=True, cwd=ROOT, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    (line,) = done.stderr.splitlines()
    said = re.fullmatch(
        r"Foxglove: serving on (ws://0\.0\.0\.0:\d+), beyond loopback: anyone who reaches the port "
        r"can watch \(no authentication\); the secure way is an SSH tunnel to a loopback server "
        r"\(docs/security.md\)",
        line,
    )
    with (tmp_path / "run.mcap").open("rb") as f:
        metadata = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    expected = {"url": said[1], "beyond_loopback": True}
    assert json.loads(metadata["scenario"]["foxglove"]) == expected
