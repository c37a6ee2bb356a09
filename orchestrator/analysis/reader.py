"""Read one run's MCAP log (the "Log format" contract of DESIGN.md) into numpy arrays.

The file is read in one linear pass, so a log cut off mid-way (a crashed or killed recorder)
still yields every message before the break; a warning says so and `RunLog.complete` is False.
For that to work the recorder must write the `scenario` metadata record before the messages.
"""

from __future__ import annotations

import itertools
import json
import os
import struct
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from controllers.comm.keys import agent_topic
from orchestrator.errors import LogError

__all__ = ["LogError", "RunLog", "load_run"]

MAGIC = b"\x89MCAP0\r\n"
PROGRESS_EVERY = 10_000
# Fields the analysis reads (the contract has more).
STATE_FIELDS = ("t", "x", "y", "vx", "vy")
CMD_FIELDS = ("ux", "uy", "dhat_x", "dhat_y")
TRUTH_FIELDS = ("delta_x", "delta_y")
# Errors the mcap stream reader raises on a truncated or corrupted data section.
_BREAK_ERRORS = (McapError, ValueError, struct.error, zstandard.ZstdError)


def state_topic(agent: int) -> str:
    """Topic of agent `agent`'s plant output."""
    return agent_topic(agent, "state")


def cmd_topic(agent: int) -> str:
    """Topic of agent `agent`'s applied command."""
    return agent_topic(agent, "cmd")


def truth_topic(agent: int) -> str:
    """Topic of agent `agent`'s true disturbance and head acceleration."""
    return agent_topic(agent, "truth")


@dataclass
class RunLog:
    """One run: the resolved scenario and every JSON topic as field → array, sorted by k."""

    path: Path
    scenario: dict[str, Any]
    versions: dict[str, Any]
    topics: dict[str, dict[str, np.ndarray]]
    complete: bool = True

    @property
    def agent_ids(self) -> list[int]:
        """Agent ids in scenario order (the order of the adjacency matrix)."""
        return [int(a["id"]) for a in self.scenario["agents"]]

    @property
    def leader(self) -> int:
        """Id of the leader."""
        return int(self.scenario["topology"]["leader"])

    @property
    def followers(self) -> list[int]:
        """Follower ids in scenario order."""
        return [i for i in self.agent_ids if i != self.leader]

    @property
    def adjacency(self) -> np.ndarray:
        """a_ij = 1 when agent i receives from agent j (rows/cols in scenario order)."""
        return np.asarray(self.scenario["topology"]["adjacency"], dtype=float)

    @property
    def offsets(self) -> np.ndarray:
        """Desired offsets, shape (n_agents, 2), in scenario order."""
        return np.asarray([a["offset"] for a in self.scenario["agents"]], dtype=float)

    @property
    def step(self) -> float:
        """Simulation step h [s]."""
        return float(self.scenario["simulation"]["step"])

    @property
    def method(self) -> str:
        """Controller method of the run (controller.method), or "unknown"."""
        return str(self.scenario.get("controller", {}).get("method", "unknown"))

    def analysis_topics(self) -> dict[str, tuple[str, ...]]:
        """Topic → fields the analysis reads: every agent's state, each follower's cmd, truth."""
        topics = {state_topic(i): STATE_FIELDS for i in self.agent_ids}
        for i in self.followers:
            topics |= {cmd_topic(i): CMD_FIELDS, truth_topic(i): TRUTH_FIELDS}
        return topics

    def field(self, topic: str, name: str) -> np.ndarray:
        """Array of field `name` of `topic`; LogError if either is absent."""
        if topic not in self.topics:
            raise LogError(f"{self.path}: no messages on topic {topic}")
        columns = self.topics[topic]
        if name not in columns:
            raise LogError(f"{self.path}: topic {topic} has no field {name!r}")
        return columns[name]

    def aligned(self, topics: Iterable[str]) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
        """Restrict `topics` to the steps k present in all of them.

        Meant for topics with one message per step; with repeated k the first one is taken.
        """
        names = list(topics)
        common = self.field(names[0], "k")
        for name in names[1:]:
            common = np.intersect1d(common, self.field(name, "k"))
        common = np.unique(common)
        out: dict[str, dict[str, np.ndarray]] = {}
        for name in names:
            columns = self.topics[name]
            idx = np.searchsorted(columns["k"], common)
            out[name] = {key: values[idx] for key, values in columns.items()}
        return common, out


def load_run(path: str | Path, progress: Callable[[int, int], None] | None = None) -> RunLog:
    """Read the MCAP at `path`.

    `progress`, if given, is called with (bytes read, file size) every PROGRESS_EVERY
    messages and once at the end (an orchestrator.progress.ProgressBar fits). Raises
    LogError for a file that is not an MCAP, lacks the scenario metadata or lacks topics the
    analysis needs.
    """
    path = Path(path)
    try:
        stream = path.open("rb")
    except OSError as exc:
        raise LogError(f"{path}: cannot open ({exc.strerror or exc})") from exc
    with stream:
        if stream.read(len(MAGIC)) != MAGIC:
            raise LogError(f"{path}: not an MCAP file (bad magic bytes)")
        stream.seek(0)
        channels, rows, metadata, error = _read_records(stream, progress)
    if error is not None:
        n = sum(len(r) for r in rows.values())
        detail = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
        warnings.warn(
            f"{path}: log is truncated or corrupt ({detail}); "
            f"read the {n} messages before the break",
            stacklevel=2,
        )
    if "scenario" not in metadata:
        raise LogError(f"{path}: no 'scenario' metadata record")
    scenario = _parse_json(path, metadata["scenario"], "scenario")
    versions = _parse_json(path, metadata.get("versions", "{}"), "versions")
    _check_scenario(path, scenario)
    topics = {channels[cid]: _columns(path, channels[cid], msgs) for cid, msgs in rows.items()}
    log = RunLog(path, scenario, versions, topics, error is None)
    _check_topics(log)
    return log


def _read_records(
    stream: Any, progress: Callable[[int, int], None] | None
) -> tuple[dict[int, str], dict[int, list[bytes]], dict[str, str], Exception | None]:
    """One pass over the records: JSON channels' topics, their raw messages, the scenario
    metadata, and the error at which the pass stopped (None when it reached the end)."""
    channels: dict[int, str] = {}
    rows: dict[int, list[bytes]] = {}
    metadata: dict[str, str] = {}
    records = StreamReader(stream, validate_crcs=True).records
    size = os.fstat(stream.fileno()).st_size
    count = 0
    while True:
        try:
            record = next(records)
        except StopIteration:
            error = None
            break
        except _BREAK_ERRORS as exc:
            error = exc
            break
        if isinstance(record, Message):
            if record.channel_id in rows:
                rows[record.channel_id].append(record.data)
                count += 1
                if progress is not None and count % PROGRESS_EVERY == 0:
                    progress(stream.tell(), size)
        elif (
            isinstance(record, Channel)
            and record.message_encoding == "json"
            and record.id not in channels
        ):
            channels[record.id] = record.topic
            rows[record.id] = []
        elif isinstance(record, Metadata) and record.name == "scenario":
            metadata = dict(record.metadata)
    if progress is not None:
        progress(size, size)
    return channels, {cid: r for cid, r in rows.items() if r}, metadata, error


def _decode(path: Path, topic: str, raw: list[bytes]) -> list[dict]:
    """The JSON objects of one topic's messages (parsed in one call: much faster)."""
    try:
        messages = json.loads(b"[" + b",".join(raw) + b"]")
    except ValueError:
        messages = []
    if len(messages) != len(raw):  # find the culprit
        for data in raw:
            try:
                json.loads(data)
            except ValueError as exc:
                raise LogError(f"{path}: a message on {topic} is not valid JSON ({exc})") from exc
        raise LogError(f"{path}: a message on {topic} holds several JSON values")
    if not all(isinstance(m, dict) and "k" in m for m in messages):
        raise LogError(f"{path}: a message on {topic} is not a JSON object with a 'k' field")
    return messages


def _columns(path: Path, topic: str, raw: list[bytes]) -> dict[str, np.ndarray]:
    """Field → array, sorted by k (stable). k is int64; numeric fields are float64 (NaN where
    a message lacks the field), anything else an object array (None where absent)."""
    messages = _decode(path, topic, raw)
    k = np.asarray([m["k"] for m in messages])
    if k.dtype.kind not in "iu":
        raise LogError(f"{path}: topic {topic} has a non-integer step k")
    order = np.argsort(k, kind="stable")
    columns = {"k": k.astype(np.int64)[order]}
    for name in dict.fromkeys(itertools.chain.from_iterable(messages)):
        if name != "k":
            columns[name] = _array([m.get(name) for m in messages])[order]
    return columns


def _array(values: list[Any]) -> np.ndarray:
    """float64 array of numbers (None → NaN), else an object array."""
    try:
        array = np.asarray(values)
    except ValueError:  # ragged nested lists
        array = np.empty(0, dtype=object)
    if array.dtype.kind in "biuf":
        return array.astype(float)
    if all(v is None or isinstance(v, int | float) for v in values):
        return np.asarray(values, dtype=float)
    array = np.empty(len(values), dtype=object)
    array[:] = values
    return array


def _parse_json(path: Path, text: str, what: str) -> dict:
    """A JSON object from a metadata value."""
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise LogError(f"{path}: metadata '{what}' is not valid JSON ({exc})") from exc
    if not isinstance(value, dict):
        raise LogError(f"{path}: metadata '{what}' is not a JSON object")
    return value


def _check_scenario(path: Path, scenario: dict) -> None:
    """The scenario keys the analysis relies on are present and consistent."""
    try:
        ids = [int(a["id"]) for a in scenario["agents"]]
        offsets = np.asarray([a["offset"] for a in scenario["agents"]], dtype=float)
        leader = int(scenario["topology"]["leader"])
        adjacency = np.asarray(scenario["topology"]["adjacency"], dtype=float)
        float(scenario["simulation"]["step"])
    except (KeyError, TypeError, ValueError) as exc:
        raise LogError(f"{path}: scenario metadata lacks or mangles {exc}") from exc
    if offsets.shape != (len(ids), 2) or adjacency.shape != (len(ids), len(ids)):
        raise LogError(f"{path}: scenario agents, offsets and adjacency sizes disagree")
    if leader not in ids:
        raise LogError(f"{path}: scenario leader {leader} is not among the agents {ids}")


def _check_topics(log: RunLog) -> None:
    """The topics and fields of `RunLog.analysis_topics` are all there."""
    needed = log.analysis_topics()
    missing = [t for t in needed if t not in log.topics]
    if missing:
        raise LogError(f"{log.path}: missing topics (no messages): {', '.join(missing)}")
    absent = [
        f"{t}.{name}" for t, names in needed.items() for name in names if name not in log.topics[t]
    ]
    if absent:
        raise LogError(f"{log.path}: missing fields: {', '.join(absent)}")
