"""Replay a recorded run onto the bus, at its recorded sim-time pace scaled by a speed factor.

Every message of the MCAP is re-published, in file order (the recorder's fixed order), on
`formation/<run>/<topic>` so that live tools and tests can consume a recorded run.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from controllers.comm.keys import Keys


def recorded_messages(path: Path) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time [ns], payload) of every message, in file order."""
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            yield channel.topic, message.log_time, message.data


def recorded_topics(path: Path) -> list[str]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None:
        raise ValueError(f"{path}: MCAP without a summary (unfinished log?)")
    return sorted(c.topic for c in summary.channels.values())


def wait_for_subscribers(publishers: list[Any], timeout: float) -> bool:
    """True once any publisher has a matching subscriber (False after `timeout` s)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(p.matching_status for p in publishers):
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
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        total = summary.statistics.message_count if summary and summary.statistics else 0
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
