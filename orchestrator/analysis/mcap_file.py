"""A fast, tolerant reader of MCAP files, for logs of hundreds of thousands of messages.

One linear pass over the data section: schemas, channels, metadata and chunks (zstd, lz4 or
none, CRC-checked).  Messages of channels with a flat ROS 2 schema (int64 and float64 fields
only, CDR encoded, as the recorder's step topics are) are decoded with numpy: the message
indexes that follow a chunk give each message's offset, so a channel's messages become one
structured array in a few vectorised operations.  Other messages (JSON) are kept as bytes.
A file cut short (a killed or crashed recorder, a full disk) yields everything before the
break, and says where it broke.  `iter_messages` gives every message in file order.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Metadata, Schema

from orchestrator.errors import LogError

MAGIC = b"\x89MCAP0\r\n"
_RECORD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log_time, publish
_ROS_TYPES = {"int64": "<i8", "float64": "<f8"}
_CDR_HEADER = np.array([0, 1, 0, 0], np.uint8)  # plain CDR, little-endian
PROGRESS_EVERY = 1 << 22  # bytes


class McapFileError(LogError):
    """Not an MCAP file, or a record in it that cannot be read."""


@dataclass
class ChannelData:
    """One channel and its messages: `rows` (flat CDR: blocks of raw messages, each a uint8
    array of shape (messages, dtype.itemsize), in file order) or `payloads` (anything else:
    the bytes of each message, in file order)."""

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    dtype: np.dtype | None  # the structured dtype of a flat CDR message, else None
    rows: list[np.ndarray] = field(default_factory=list)
    payloads: list[bytes] = field(default_factory=list)
    schema: bytes = b""  # the schema's data

    def columns(self) -> dict[str, np.ndarray]:
        """Field → array over every message (flat CDR channels)."""
        assert self.dtype is not None
        raw = np.concatenate(self.rows) if self.rows else np.empty((0, self.dtype.itemsize))
        rows = np.ascontiguousarray(raw, np.uint8).view(self.dtype)[:, 0]
        return {name: rows[name].copy() for name in self.dtype.names if name != "cdr"}


@dataclass
class McapContents:
    channels: dict[int, ChannelData]
    metadata: dict[str, dict[str, str]]
    error: Exception | None  # where the pass stopped early (None: the file is whole)


def flat_cdr_dtype(schema_encoding: str, data: bytes, message_encoding: str) -> np.dtype | None:
    """The numpy dtype of a flat ROS 2 message (int64/float64 fields only) in plain CDR, or
    None for any other channel."""
    if schema_encoding != "ros2msg" or message_encoding != "cdr":
        return None
    fields = [("cdr", "V4")]
    for line in data.decode(errors="replace").splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2 or parts[0] not in _ROS_TYPES or "=" in line:
            return None
        fields.append((parts[1], _ROS_TYPES[parts[0]]))
    return np.dtype(fields) if len(fields) > 1 else None


def read_mcap(path: Path, progress: Callable[[int, int], None] | None = None) -> McapContents:
    """Read every channel, message and metadata record of the file at `path`."""
    data = _load(path)
    reader = _Pass(data, progress)
    reader.run()
    return McapContents(reader.channels, reader.metadata, reader.error)


def iter_messages(path: Path) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time, payload) of every message in file order, up to a break."""
    reader = _Pass(_load(path), None)
    yield from reader.messages()


def _load(path: Path) -> bytes:
    data = path.read_bytes()
    if not data.startswith(MAGIC):
        raise McapFileError(f"{path}: not an MCAP file (bad magic bytes)")
    return data


class _Pass:
    """The records of the data section, one after the other."""

    def __init__(self, data: bytes, progress: Callable[[int, int], None] | None) -> None:
        self.data = data
        self.view = memoryview(data)
        self.progress = progress
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, ChannelData] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.error: Exception | None = None

    def _records(self) -> Iterator[tuple[int, int, int]]:
        """(opcode, start of body, end of body) of each record up to the data end."""
        at, size = len(MAGIC), len(self.data)
        reported = 0
        while at < size:
            if at + _RECORD.size > size:
                self.error = EOFError(f"a record header is cut off at byte {at}")
                return
            opcode, length = _RECORD.unpack_from(self.data, at)
            body, end = at + _RECORD.size, at + _RECORD.size + length
            if end > size:
                self.error = EOFError(f"a record is cut off at byte {at}")
                return
            if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                return
            yield opcode, body, end
            at = end
            if self.progress is not None and at - reported > PROGRESS_EVERY:
                reported = at
                self.progress(at, size)
        self.error = EOFError(f"the log ends at byte {size} without its data end record")

    def _parse(self, cls: Any, body: int, end: int, buf: bytes | None = None) -> Any:
        view = self.view if buf is None else memoryview(buf)
        return cls.read(ReadDataStream(io.BytesIO(view[body:end])))

    def _declare(self, opcode: int, body: int, end: int, buf: bytes | None = None) -> bool:
        """Handle a schema, channel or metadata record (of the file, or of `buf`: a chunk's
        records); False for any other record."""
        if opcode == Opcode.SCHEMA:
            schema = self._parse(Schema, body, end, buf)
            self.schemas[schema.id] = schema
        elif opcode == Opcode.CHANNEL:
            channel = self._parse(Channel, body, end, buf)
            if channel.id not in self.channels:
                schema = self.schemas.get(channel.schema_id)
                name, encoding, text = (
                    (schema.name, schema.encoding, schema.data) if schema else ("", "", b"")
                )
                self.channels[channel.id] = ChannelData(
                    channel.topic,
                    channel.message_encoding,
                    name,
                    encoding,
                    flat_cdr_dtype(encoding, text, channel.message_encoding),
                    schema=text,
                )
        elif opcode == Opcode.METADATA:
            record = self._parse(Metadata, body, end, buf)
            self.metadata[record.name] = dict(record.metadata)
        else:
            return False
        return True

    def _chunk(self, body: int, end: int) -> bytes:
        chunk = self._parse(Chunk, body, end)
        if chunk.compression == "zstd":
            records = zstandard.ZstdDecompressor().decompress(
                chunk.data, max_output_size=chunk.uncompressed_size
            )
        elif chunk.compression == "":
            records = chunk.data
        elif chunk.compression == "lz4":
            import lz4.frame  # only where a log was written with lz4

            records = lz4.frame.decompress(chunk.data)
        else:
            raise McapFileError(f"unknown chunk compression {chunk.compression!r}")
        if chunk.uncompressed_crc and zlib.crc32(records) != chunk.uncompressed_crc:
            raise McapFileError("a chunk's CRC does not match its contents")
        return records

    # ---- reading everything, by channel ------------------------------------------------

    def run(self) -> None:
        pending: tuple[bytes, dict[int, np.ndarray]] | None = None
        try:
            for opcode, body, end in self._records():
                if opcode == Opcode.MESSAGE_INDEX and pending is not None:
                    (channel,) = struct.unpack_from("<H", self.data, body)
                    entries = np.frombuffer(self.data, "<u8", (end - body - 6) // 8, body + 6)
                    pending[1][channel] = entries.reshape(-1, 2)[:, 1]
                    continue
                if pending is not None:
                    self._take_chunk(*pending, indexed=True)
                    pending = None
                if opcode == Opcode.CHUNK:
                    pending = (self._chunk(body, end), {})
                elif opcode == Opcode.MESSAGE:
                    self._take_message(self.data, body - _RECORD.size)
                else:
                    self._declare(opcode, body, end)
            if pending is not None:  # indexes cut off or none: walk the chunk instead
                self._take_chunk(*pending, indexed=self.error is None)
        except (McapFileError, zstandard.ZstdError, struct.error, ValueError) as exc:
            self.error = exc
        if self.progress is not None:
            self.progress(len(self.data), len(self.data))

    def _take_chunk(self, records: bytes, index: dict[int, np.ndarray], indexed: bool) -> None:
        """The messages of a chunk: by its message indexes where they are whole and every
        indexed message is where they say, else record by record."""
        if indexed and index and self._take_indexed(records, index):
            return
        at = 0
        while at < len(records):
            opcode, length = _RECORD.unpack_from(records, at)
            if opcode == Opcode.MESSAGE:
                self._take_message(records, at)
            else:  # a schema or channel; nothing else in a chunk matters here
                self._declare(opcode, at + _RECORD.size, at + _RECORD.size + length, records)
            at += _RECORD.size + length

    def _take_indexed(self, records: bytes, index: dict[int, np.ndarray]) -> bool:
        """The messages of a chunk through its message indexes, all channels at once (a
        chunk of a large formation's log holds a thousand channels); False, taking nothing,
        when the indexes do not account for the chunk's records exactly."""
        entries = _index_entries(records, index, self.channels)
        if entries is None:
            return False
        if not entries.ids:
            return True
        channels = [self.channels[c] for c in entries.ids]
        itemsize = np.array([-1 if c.dtype is None else c.dtype.itemsize for c in channels])
        first = np.r_[0, np.cumsum(entries.counts)]
        owner = np.repeat(np.arange(len(channels)), entries.counts)
        fits = np.logical_and.reduceat(entries.sizes == itemsize[owner], first[:-1])
        flat = fits & (itemsize >= 0)  # every message of the channel is one flat CDR row
        buf = np.frombuffer(records, np.uint8)
        blocks: dict[int, np.ndarray] = {}
        for size in np.unique(itemsize[flat]).tolist():  # one gather per message size
            members = flat & (itemsize == size)
            taken = members[owner]
            rows = buf[entries.starts[taken][:, None] + np.arange(size)]
            bad = np.flatnonzero((rows[:, :4] != _CDR_HEADER).any(axis=1))
            if bad.size:
                topic = channels[owner[taken][bad[0]]].topic
                raise McapFileError(f"{topic}: a message is not plain little-endian CDR")
            pieces = np.split(rows, np.cumsum(entries.counts[members])[:-1])
            blocks |= zip(np.flatnonzero(members).tolist(), pieces, strict=True)
        starts, ends = entries.starts.tolist(), (entries.starts + entries.sizes).tolist()
        for n, channel in enumerate(channels):
            if flat[n]:
                channel.rows.append(blocks[n])
            else:
                span = range(first[n], first[n + 1])
                channel.payloads += [records[starts[m] : ends[m]] for m in span]
        return True

    def _take_message(self, records: bytes, at: int) -> None:
        _, length, channel_id, _, _, _ = _MESSAGE.unpack_from(records, at)
        channel = self.channels.get(channel_id)
        if channel is None:
            raise McapFileError(f"a message of channel {channel_id}, which was never declared")
        payload = records[at + _MESSAGE.size : at + _RECORD.size + length]
        if channel.dtype is not None and len(payload) == channel.dtype.itemsize:
            row = np.frombuffer(payload, np.uint8)[None, :]
            if (row[0, :4] != _CDR_HEADER).any():
                raise McapFileError(f"{channel.topic}: a message is not plain little-endian CDR")
            channel.rows.append(row)
        else:
            channel.payloads.append(payload)

    # ---- every message in file order ---------------------------------------------------

    def messages(self) -> Iterator[tuple[str, int, bytes]]:
        try:
            for opcode, body, end in self._records():
                if opcode == Opcode.CHUNK:
                    records = self._chunk(body, end)
                    at = 0
                    while at < len(records):
                        op, length = _RECORD.unpack_from(records, at)
                        if op == Opcode.MESSAGE:
                            yield self._message(records, at)
                        else:
                            body_at = at + _RECORD.size
                            self._declare(op, body_at, body_at + length, records)
                        at += _RECORD.size + length
                elif opcode == Opcode.MESSAGE:
                    yield self._message(self.data, body - _RECORD.size)
                else:
                    self._declare(opcode, body, end)
        except (McapFileError, zstandard.ZstdError, struct.error, ValueError) as exc:
            self.error = exc

    def _message(self, records: bytes, at: int) -> tuple[str, int, bytes]:
        _, length, channel_id, _, log_time, _ = _MESSAGE.unpack_from(records, at)
        channel = self.channels.get(channel_id)
        if channel is None:
            raise McapFileError(f"a message of channel {channel_id}, which was never declared")
        return channel.topic, log_time, records[at + _MESSAGE.size : at + _RECORD.size + length]


@dataclass
class _Entries:
    """The messages a chunk's indexes point to, grouped by channel in index order: channel
    ids, messages per channel, and each message's payload start and size in the chunk."""

    ids: list[int]
    counts: np.ndarray
    starts: np.ndarray
    sizes: np.ndarray


def _index_entries(
    records: bytes, index: dict[int, np.ndarray], channels: dict[int, ChannelData]
) -> _Entries | None:
    """The entries of a chunk's message indexes, checked in one pass over all of them: each
    points to a whole message record of its channel and together they cover the chunk's
    records exactly; None otherwise (a channel never declared, an index that lies)."""
    ids = [c for c, offsets in index.items() if offsets.size]
    if any(c not in channels for c in ids):
        return None
    counts = np.array([index[c].size for c in ids], dtype=np.int64)
    offsets = np.concatenate([index[c] for c in ids]).astype(np.int64) if ids else counts
    if offsets.size and offsets.max() + _MESSAGE.size > len(records):
        return None
    buf = np.frombuffer(records, np.uint8)
    heads = buf[offsets[:, None] + np.arange(_MESSAGE.size)]
    length = heads[:, 1:9].copy().view("<u8")[:, 0].astype(np.int64)
    cid = heads[:, 9:11].copy().view("<u2")[:, 0]
    expected = np.repeat(np.array(ids, dtype=np.uint16), counts)
    if not ((heads[:, 0] == Opcode.MESSAGE).all() and (cid == expected).all()):
        return None
    sizes = length - (_MESSAGE.size - _RECORD.size)
    starts = offsets + _MESSAGE.size
    if offsets.size and (starts + sizes).max() > len(records):
        return None
    if int(length.sum()) + _RECORD.size * offsets.size != len(records):
        return None  # records no index points to: the chunk is walked instead
    return _Entries(ids, counts, starts, sizes)
