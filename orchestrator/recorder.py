"""MCAP recorder of a run (DESIGN.md "Log format").

JSON messages with a JSON Schema per channel, log_time = publish_time = simulation time in ns,
zstd chunks, a metadata record `scenario` and attachments.  The file is always finished
(summary written) by `close`, which the run calls in a `finally`, so a run that fails
part-way still leaves a complete, indexed MCAP of everything up to the failure.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from controllers.comm.keys import Keys
from controllers.comm.protocol import STEP_MESSAGES, diagnostics_schema

SCHEMAS: dict[str, dict[str, Any]] = {m.KIND: m.json_schema() for m in STEP_MESSAGES}
SCHEMAS["diagnostics"] = diagnostics_schema()


def sim_time_ns(k: int, step: float) -> int:
    """log_time of step k: t_k = k·h in integer nanoseconds."""
    return round(k * step * 1e9)


class Recorder:
    """Writes bus messages of one run into an MCAP file."""

    def __init__(
        self,
        path: Path,
        keys: Keys,
        scenario: dict[str, Any],
        versions: dict[str, str],
        attachments: dict[str, tuple[str, bytes]],
    ) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.keys = keys
        self._stream = path.open("wb")
        self._writer = Writer(self._stream, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="formation-cosim")
        self._schema_ids = {
            kind: self._writer.register_schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            for kind, schema in SCHEMAS.items()
        }
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self.messages = 0
        self._writer.add_metadata(
            "scenario",
            {"scenario": json.dumps(scenario), "versions": json.dumps(versions), "run": keys.run},
        )
        for name, (media_type, data) in attachments.items():
            self._writer.add_attachment(
                create_time=0, log_time=0, name=name, media_type=media_type, data=data
            )
        self._closed = False

    def _channel(self, topic: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            kind = topic.rsplit("/", 1)[-1]  # state, cmd, share, truth or diagnostics
            channel = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=self._schema_ids[kind]
            )
            self._channels[topic] = channel
        return channel

    def write(self, key: str, log_time: int, payload: bytes) -> None:
        """Record one bus message (`key` is the full bus key) at sim time `log_time` [ns]."""
        self._sequence += 1
        self._writer.add_message(
            channel_id=self._channel(self.keys.topic(key)),
            log_time=log_time,
            data=payload,
            publish_time=log_time,
            sequence=self._sequence,
        )
        self.messages += 1

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._writer.finish()
            self._stream.close()
