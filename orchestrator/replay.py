"""Replay a recorded run onto the bus, at its recorded sim-time pace scaled by a speed factor.

Every message of the MCAP is re-published as it was recorded (log format v1: JSON, v2: ROS 2
CDR), in file order (the recorder's fixed order), on `formation/<run>/<topic>` so that live
tools and tests can consume a recorded run.  A log cut short is replayed up to its break.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from controllers.comm.keys import Keys
from orchestrator.analysis.mcap_file import iter_messages, read_mcap


def recorded_messages(path: Path) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time [ns], payload) of every message, in file order."""
    return iter_messages(path)


def recorded_topics(path: Path) -> list[str]:
    """The topics that have messages, in name order."""
    contents = read_mcap(path)
    return sorted(c.topic for c in contents.channels.values() if c.rows or c.payloads)


def wait_for_subscribers(publishers: list[Any], timeout: float) -> bool:
    """True once any publisher has a matching subscriber (False after `timeout` s)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(p.matching_status.matching for p in publishers):
            return True
        time.sleep(0.02)
    return False


def replay(
    path: Path,
    session: Any,
    run_id: str,
    speed: float | None,
    wait: float = 10.0,
    progress: Callable[[int, int], None] | None = None,
) -> int:
    """Publish the log on `session` under `run_id`; speed None = as fast as possible.

    Waits up to `wait` s for a subscriber first.  Returns the number of messages sent.
    """
    import zenoh

    keys = Keys(run_id)
    topics = recorded_topics(path)
    publishers = {
        t: session.declare_publisher(
            keys.root + t, congestion_control=zenoh.CongestionControl.BLOCK
        )
        for t in topics
    }
    try:
        if wait > 0 and not wait_for_subscribers(list(publishers.values()), wait):
            raise TimeoutError(f"no subscriber for formation/{run_id}/** within {wait:g} s")
        total = sum(1 for _ in recorded_messages(path))
        sent = 0
        start, first = time.monotonic(), None
        for topic, log_time, data in recorded_messages(path):
            if first is None:
                first = log_time
            if speed is not None:
                delay = start + (log_time - first) * 1e-9 / speed - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            publishers[topic].put(data)
            sent += 1
            if progress is not None and sent % 1000 == 0:
                progress(sent, total)
        if progress is not None:
            progress(total, total)
        return sent
    finally:
        for p in publishers.values():
            p.undeclare()
