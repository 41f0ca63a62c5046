"""An MCAP writer on the standard library (and numpy, a core dependency, for batches), so
the robot's real-time install needs no extra package to keep its log in the format
Foxglove and the ``mcap`` tools read.

MCAP (https://mcap.dev/spec) is a sequence of records, each ``opcode:u8, length:u64,
content``, between two magic strings. This writer produces the indexed layout the spec
recommends and the readers seek with:

    magic, Header, Schema*, Channel*, (Chunk, MessageIndex*)*, Metadata*, DataEnd,
    summary (Schema*, Channel*, Statistics, ChunkIndex*, MetadataIndex*),
    SummaryOffset*, Footer, magic

Chunks are uncompressed (``compression = ""``): the standard library has neither zstd nor
lz4, and a chunk's CRC-32 (``zlib.crc32``, the spec's CRC) still guards it. Schemas and
channels are written in the data section as they are registered, before any message that
uses them, so a file cut short (power lost, process killed) still reads record by record
up to its last whole chunk; the summary only makes it fast to seek.

Not thread-safe: one writer thread owns it (see :class:`firmware_py.telemetry.TelemetryWriter`).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Mapping
from typing import Any, BinaryIO

MAGIC = b"\x89MCAP0\r\n"
PROFILE = ""                 # no ROS profile: the channels are Foxglove's and ours

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

_RECORD = struct.Struct("<BQ")
# a Message record's head: opcode, length, channel id, sequence, log time, publish time
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = _MESSAGE.size - _RECORD.size        # 22 content bytes before the data


def _string(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _map(entries: Mapping[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in entries.items())
    return struct.pack("<I", len(body)) + body


def _record(opcode: int, content: bytes) -> bytes:
    return _RECORD.pack(opcode, len(content)) + content


class McapWriter:
    """Writes one MCAP file to ``stream`` (a binary file opened for writing).

    ``chunk_bytes``, ``chunk_span_ns``: a chunk is closed once its records reach this size
    or its messages span this much log time (and on :meth:`flush_chunk`, which the
    telemetry writer also calls once a second of wall time), so a file cut short loses at
    most about a second."""

    def __init__(self, stream: BinaryIO, library: str = "casterbrake",
                 chunk_bytes: int = 1 << 20, chunk_span_ns: int = 1_000_000_000) -> None:
        self.stream = stream
        self.library = library
        self.chunk_bytes = chunk_bytes
        self.chunk_span_ns = chunk_span_ns
        self.position = 0                           # bytes written to stream
        self._schemas: list[bytes] = []             # their records, for the summary
        self._channels: list[bytes] = []
        self._schema_ids: dict[tuple[str, str, bytes], int] = {}
        self._channel_count = 0
        self._chunk = bytearray()
        self._chunk_start = 0                       # message time range of the open chunk
        self._chunk_end = 0
        self._index: dict[int, list[tuple[int, int]]] = {}   # channel -> (time, offset)
        self._batches: dict[int, list[Any]] = {}    # channel -> (times, offsets) arrays
        self._layouts: dict[tuple[int, int], Any] = {}
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._message_count = 0
        self._per_channel: dict[int, int] = {}
        self._start_ns: int | None = None
        self._end_ns = 0
        self._metadata_count = 0
        self.finished = False

    # ------------------------------------------------------------------ output
    def _write(self, data: bytes | bytearray | memoryview) -> None:
        self.stream.write(data)
        self.position += len(data)

    def start(self) -> None:
        self._write(MAGIC)
        self._write(_record(OP_HEADER, _string(PROFILE) + _string(self.library)))

    # ------------------------------------------------------------ definitions
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """The id of a schema (``encoding`` e.g. ``jsonschema``, ``ros2msg``); the same
        schema registered twice has one id."""
        key = (name, encoding, data)
        if key in self._schema_ids:
            return self._schema_ids[key]
        schema_id = len(self._schema_ids) + 1                 # 0 means "no schema"
        record = _record(OP_SCHEMA, struct.pack("<H", schema_id) + _string(name)
                         + _string(encoding) + struct.pack("<I", len(data)) + data)
        self._write(record)
        self._schemas.append(record)
        self._schema_ids[key] = schema_id
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str] | None = None) -> int:
        channel_id = self._channel_count
        self._channel_count += 1
        record = _record(OP_CHANNEL, struct.pack("<HH", channel_id, schema_id)
                         + _string(topic) + _string(message_encoding)
                         + _map(metadata or {}))
        self._write(record)
        self._channels.append(record)
        self._per_channel[channel_id] = 0
        return channel_id

    # ---------------------------------------------------------------- messages
    def add_message(self, channel_id: int, log_time_ns: int,
                    data: bytes | bytearray | memoryview, prefix: bytes = b"",
                    publish_time_ns: int | None = None) -> None:
        """One message; its data is ``prefix`` + ``data`` (a CDR header before a row taken
        straight from the telemetry ring, without joining them first)."""
        chunk = self._chunk
        if chunk and log_time_ns - self._chunk_start >= self.chunk_span_ns:
            self.flush_chunk()                  # a chunk spans at most a second of log
            chunk = self._chunk
        if not chunk:
            self._chunk_start = log_time_ns
            self._chunk_end = log_time_ns
        offset = len(chunk)
        sequence = self._per_channel[channel_id]
        chunk += _MESSAGE.pack(OP_MESSAGE, _MESSAGE_FIXED + len(prefix) + len(data),
                               channel_id, sequence & 0xFFFFFFFF, log_time_ns,
                               log_time_ns if publish_time_ns is None else publish_time_ns)
        if prefix:
            chunk += prefix
        chunk += data
        self._index.setdefault(channel_id, []).append((log_time_ns, offset))
        self._added(channel_id, 1, log_time_ns, log_time_ns)

    def _added(self, channel_id: int, count: int, first_ns: int, last_ns: int) -> None:
        """The counts and time ranges after ``count`` messages went into the open chunk;
        the chunk closes when full."""
        self._per_channel[channel_id] += count
        self._message_count += count
        self._chunk_start = min(self._chunk_start, first_ns)
        self._chunk_end = max(self._chunk_end, last_ns)
        if self._start_ns is None or first_ns < self._start_ns:
            self._start_ns = first_ns
        self._end_ns = max(self._end_ns, last_ns)
        if len(self._chunk) >= self.chunk_bytes:
            self.flush_chunk()

    def add_batch(self, channel_id: int, log_times_ns: Any, rows: bytes | memoryview,
                  row_bytes: int, prefix: bytes = b"") -> None:
        """Many messages of one size at once — a batch of cycle records, each ``prefix`` +
        one ``row_bytes`` row of ``rows`` — built as one numpy record array: the writer
        thread's cost per record is a few array element stores, not a Python call (it
        shares the interpreter with the real-time loop). ``log_times_ns``: an int64 array,
        one per row."""
        import numpy as np

        n = len(log_times_ns)
        if n == 0:
            return
        times = np.asarray(log_times_ns, dtype=np.int64)
        if self._chunk and int(times[-1]) - self._chunk_start >= self.chunk_span_ns:
            self.flush_chunk()
        layout = self._layouts.get((len(prefix), row_bytes))
        if layout is None:
            layout = np.dtype([("op", "u1"), ("length", "<u8"), ("channel", "<u2"),
                               ("sequence", "<u4"), ("log_time", "<u8"),
                               ("publish_time", "<u8"), ("prefix", f"V{len(prefix)}"),
                               ("row", f"V{row_bytes}")])
            self._layouts[(len(prefix), row_bytes)] = layout
        records = np.empty(n, dtype=layout)
        records["op"] = OP_MESSAGE
        records["length"] = _MESSAGE_FIXED + len(prefix) + row_bytes
        records["channel"] = channel_id
        sequence = self._per_channel[channel_id]
        records["sequence"] = np.arange(sequence, sequence + n, dtype=np.uint64) & 0xFFFFFFFF
        records["log_time"] = times
        records["publish_time"] = times
        if prefix:
            records["prefix"] = np.void(prefix)
        records["row"] = np.frombuffer(rows, dtype=f"V{row_bytes}", count=n)
        chunk = self._chunk
        if not chunk:
            self._chunk_start = int(times.min())
            self._chunk_end = int(times.max())
        offsets = len(chunk) + np.arange(n, dtype=np.uint64) * np.uint64(layout.itemsize)
        chunk += records.tobytes()
        self._batches.setdefault(channel_id, []).append((times, offsets))
        self._added(channel_id, n, int(times.min()), int(times.max()))

    def _index_body(self, channel_id: int) -> bytes:
        """A channel's message index entries in the open chunk, by log time (spec)."""
        singles = self._index.get(channel_id, [])
        batches = self._batches.get(channel_id, [])
        if not batches:
            return b"".join(struct.pack("<QQ", t, o) for t, o in sorted(singles))
        import numpy as np
        times = [b[0].astype(np.uint64) for b in batches]
        offsets = [b[1] for b in batches]
        if singles:
            times.append(np.array([t for t, _ in singles], dtype=np.uint64))
            offsets.append(np.array([o for _, o in singles], dtype=np.uint64))
        t = np.concatenate(times)
        o = np.concatenate(offsets)
        order = np.lexsort((o, t))
        pairs = np.empty((len(t), 2), dtype="<u8")
        pairs[:, 0] = t[order]
        pairs[:, 1] = o[order]
        return pairs.tobytes()

    def flush_chunk(self) -> None:
        """Write the open chunk and its message indexes (nothing if it is empty)."""
        records = self._chunk
        if not records:
            return
        chunk_offset = self.position
        content = (struct.pack("<QQQI", self._chunk_start, self._chunk_end, len(records),
                               zlib.crc32(records)) + _string("")
                   + struct.pack("<Q", len(records)))
        self._write(_RECORD.pack(OP_CHUNK, len(content) + len(records)))
        self._write(content)
        self._write(records)
        chunk_length = self.position - chunk_offset
        index_start = self.position
        offsets = bytearray()
        for channel_id in sorted(set(self._index) | set(self._batches)):
            body = self._index_body(channel_id)
            offsets += struct.pack("<HQ", channel_id, self.position)
            self._write(_record(OP_MESSAGE_INDEX, struct.pack("<HI", channel_id, len(body))
                                + body))
        index_length = self.position - index_start
        self._chunk_indexes.append(_record(OP_CHUNK_INDEX, struct.pack(
            "<QQQQ", self._chunk_start, self._chunk_end, chunk_offset, chunk_length)
            + struct.pack("<I", len(offsets)) + bytes(offsets)
            + struct.pack("<Q", index_length) + _string("")
            + struct.pack("<QQ", len(records), len(records))))
        self._chunk = bytearray()
        self._index = {}
        self._batches = {}

    def add_metadata(self, name: str, entries: Mapping[str, str]) -> None:
        """A Metadata record (the run's configuration, its summary): written after the open
        chunk, indexed in the summary."""
        self.flush_chunk()
        offset = self.position
        record = _record(OP_METADATA, _string(name) + _map(entries))
        self._write(record)
        self._metadata_count += 1
        self._metadata_indexes.append(_record(OP_METADATA_INDEX, struct.pack(
            "<QQ", offset, len(record)) + _string(name)))

    # ------------------------------------------------------------------ finish
    def finish(self) -> None:
        """Close the data section and write the summary, its offsets and the footer."""
        if self.finished:
            return
        self.flush_chunk()
        self._write(_record(OP_DATA_END, struct.pack("<I", 0)))     # data CRC not kept
        summary_start = self.position
        crc = 0
        groups: list[tuple[int, int, int]] = []

        def group(opcode: int, records: list[bytes]) -> None:
            nonlocal crc
            if not records:
                return
            start = self.position
            for r in records:
                self._write(r)
                crc = zlib.crc32(r, crc)
            groups.append((opcode, start, self.position - start))

        counts = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(self._per_channel.items()))
        statistics = _record(OP_STATISTICS, struct.pack(
            "<QHIIIIQQ", self._message_count, len(self._schemas), self._channel_count, 0,
            self._metadata_count, len(self._chunk_indexes), self._start_ns or 0, self._end_ns)
            + struct.pack("<I", len(counts)) + counts)
        group(OP_SCHEMA, self._schemas)
        group(OP_CHANNEL, self._channels)
        group(OP_STATISTICS, [statistics])
        group(OP_CHUNK_INDEX, self._chunk_indexes)
        group(OP_METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = self.position
        group(-1, [_record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, start, length))
                   for op, start, length in groups])
        footer_head = _RECORD.pack(OP_FOOTER, 20) + struct.pack("<QQ", summary_start,
                                                               summary_offset_start)
        crc = zlib.crc32(footer_head, crc)
        self._write(footer_head + struct.pack("<I", crc))
        self._write(MAGIC)
        self.finished = True

    @property
    def pending_bytes(self) -> int:
        """Bytes in the open chunk (not yet in the file)."""
        return len(self._chunk)
