"""A small MCAP file writer: chunked, zstd-compressed, and able to close a chunk on request.

Written here rather than taken from rosbags or the ``mcap`` package because a recorder needs
one thing neither offers publicly: closing the open chunk and handing it to the OS at any time,
so that a hard kill loses at most what arrived since.  The file follows the MCAP format
specification (https://mcap.dev/spec) with the records a ROS 2 bag needs:

    magic, Header("ros2", library)
    data:    Chunk (Schema, Channel, Message records; compressed) + its Message Index records, ...
             Metadata ..., Data End
    summary: Schema ..., Channel ..., Chunk Index ..., Metadata Index ..., Statistics
             Summary Offset per group, Footer, magic

Until :meth:`McapFileWriter.finish` the file has no summary or footer; every chunk already
closed is complete on disk and a streaming reader recovers it.  Times are ns since the epoch;
sizes and offsets are bytes.  Nothing here knows about rosbag2's metadata (:mod:`.bag_write`).
"""

from __future__ import annotations

import struct
import sys
import zlib
from bisect import bisect_right
from collections.abc import Mapping, Sequence
from itertools import accumulate
from pathlib import Path

import numpy as np

if sys.version_info >= (3, 14):  # pragma: no cover
    from compression import zstd
else:
    from backports import zstd

MAGIC = b"\x89MCAP0\r\n"
#: a chunk is closed once its records pass this size (what rosbag2 and rosbags use)
CHUNK_BYTES = 1 << 20

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_STATISTICS, _OP_METADATA = 0x07, 0x08, 0x0B, 0x0C
_OP_METADATA_INDEX, _OP_SUMMARY_OFFSET, _OP_DATA_END = 0x0D, 0x0E, 0x0F

# Message record up to its data: opcode, record length, channel id, sequence, log time,
# publish time.  The fixed fields after the opcode and length take 22 bytes.
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = 22
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


def _record(op: int, body: bytes) -> bytes:
    return bytes((op,)) + _U64.pack(len(body)) + body


def _string(text: str) -> bytes:
    raw = text.encode("utf-8")
    return _U32.pack(len(raw)) + raw


def _string_map(items: Mapping[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in items.items())
    return _U32.pack(len(body)) + body


class McapFileWriter:
    """Write one MCAP file (profile ``ros2``), creating ``path`` (which must not exist).

    Args:
        path: the file to create.
        library: what wrote the file (Header record).
        compression: ``"zstd"`` or ``""`` (chunks stored as they are).
        chunk_bytes: size [bytes] past which the open chunk is closed after a write.
    """

    def __init__(self, path: Path, library: str, *, compression: str = "zstd",
                 chunk_bytes: int = CHUNK_BYTES) -> None:
        if compression not in ("zstd", ""):
            raise ValueError(f"MCAP chunk compression must be 'zstd' or '', not {compression!r}")
        self.path = path
        self._compression = compression
        self._chunk_bytes = chunk_bytes
        self._fh = path.open("xb")
        self._fh.write(MAGIC + _record(_OP_HEADER, _string("ros2") + _string(library)))
        self._pos = self._fh.tell()  # bytes written to the file so far
        self._schemas: list[bytes] = []  # Schema records, for the summary
        self._channels: list[bytes] = []  # Channel records, for the summary
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._channel_counts: dict[int, int] = {}
        self.message_count = 0
        self.start_ns: int | None = None  # earliest / latest log time written
        self.end_ns: int | None = None
        self._new_chunk()

    # -- the open chunk --------------------------------------------------------------------
    def _new_chunk(self) -> None:
        self._parts: list[bytes] = []
        self._chunk_len = 0
        self._chunk_start: int | None = None
        self._chunk_end: int | None = None
        # channel id -> (log times, offsets in the chunk) of its messages, in write order
        self._index: dict[int, tuple[list[int], list[int]]] = {}
        self._pending = 0

    def _append(self, rec: bytes) -> None:
        self._parts.append(rec)
        self._chunk_len += len(rec)

    @property
    def pending_messages(self) -> int:
        """Messages in the open chunk (not yet in the file)."""
        return self._pending

    def _close_chunk(self) -> None:
        """Write the open chunk and its message indexes, and hand them to the OS."""
        records = b"".join(self._parts)
        body = zstd.compress(records) if self._compression == "zstd" else records
        start, end = self._chunk_start or 0, self._chunk_end or 0  # 0: a chunk without messages
        chunk = _record(_OP_CHUNK, struct.pack("<QQQI", start, end, len(records), zlib.crc32(records))
                        + _string(self._compression) + _U64.pack(len(body)) + body)
        chunk_offset = self._pos
        out = [chunk]
        index_offsets: list[bytes] = []
        pos = chunk_offset + len(chunk)
        for cid, (times, offsets) in self._index.items():
            pairs = np.empty((len(times), 2), dtype="<u8")
            pairs[:, 0] = times
            pairs[:, 1] = offsets
            entries = pairs.tobytes()
            rec = _record(_OP_MESSAGE_INDEX, _U16.pack(cid) + _U32.pack(len(entries)) + entries)
            index_offsets.append(_U16.pack(cid) + _U64.pack(pos))
            out.append(rec)
            pos += len(rec)
        offsets_map = b"".join(index_offsets)
        self._chunk_indexes.append(_record(_OP_CHUNK_INDEX, struct.pack("<QQQQ", start, end, chunk_offset, len(chunk))
                                           + _U32.pack(len(offsets_map)) + offsets_map
                                           + _U64.pack(pos - chunk_offset - len(chunk))
                                           + _string(self._compression)
                                           + struct.pack("<QQ", len(body), len(records))))
        self._fh.write(b"".join(out))
        self._fh.flush()
        self._pos = pos
        self._new_chunk()

    def flush(self) -> None:
        """Close the open chunk if it holds messages, and hand everything written to the OS."""
        if self._pending:
            self._close_chunk()
        else:
            self._fh.flush()

    # -- content ---------------------------------------------------------------------------
    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a message type (``encoding`` e.g. ``ros2msg``); returns its schema id."""
        sid = len(self._schemas) + 1
        rec = _record(_OP_SCHEMA, _U16.pack(sid) + _string(name) + _string(encoding) + _U32.pack(len(data)) + data)
        self._schemas.append(rec)
        self._append(rec)  # in the data too, so a file cut short still describes its messages
        return sid

    def add_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: Mapping[str, str]) -> int:
        """Register a topic; returns its channel id."""
        cid = len(self._channels) + 1
        rec = _record(_OP_CHANNEL, _U16.pack(cid) + _U16.pack(schema_id) + _string(topic)
                      + _string(message_encoding) + _string_map(metadata))
        self._channels.append(rec)
        self._channel_counts[cid] = 0
        self._append(rec)
        return cid

    def write_messages(self, channel_id: int, timestamps_ns: Sequence[int], payloads: Sequence[bytes]) -> None:
        """Append messages of one channel (log time = publish time = ``timestamps_ns``,
        sequence 0); a chunk is closed as soon as it passes ``chunk_bytes``, exactly as if the
        messages had been written one by one."""
        n = len(timestamps_ns)
        if n == 0:
            return
        head = _MESSAGE_HEAD.pack
        # cum[j]: bytes of the first j message records of this call
        cum = list(accumulate((_MESSAGE_FIXED + 9 + len(d) for d in payloads), initial=0))
        k = 0
        while k < n:
            # the first message after which the chunk exceeds the limit ends this chunk
            stop = min(bisect_right(cum, self._chunk_bytes - self._chunk_len + cum[k], lo=k + 1), n)
            base = self._chunk_len - cum[k]
            times, offsets = self._index.setdefault(channel_id, ([], []))
            seg = timestamps_ns[k:stop]
            times.extend(seg)
            offsets.extend(base + c for c in cum[k:stop])
            parts = self._parts
            for j in range(k, stop):
                data = payloads[j]
                ts = timestamps_ns[j]
                parts.append(head(_OP_MESSAGE, _MESSAGE_FIXED + len(data), channel_id, 0, ts, ts))
                parts.append(data)
            self._chunk_len = base + cum[stop]
            lo, hi = min(seg), max(seg)
            self._chunk_start = lo if self._chunk_start is None else min(lo, self._chunk_start)
            self._chunk_end = hi if self._chunk_end is None else max(hi, self._chunk_end)
            self.start_ns = lo if self.start_ns is None else min(lo, self.start_ns)
            self.end_ns = hi if self.end_ns is None else max(hi, self.end_ns)
            self._pending += stop - k
            self._channel_counts[channel_id] += stop - k
            self.message_count += stop - k
            k = stop
            if self._chunk_len > self._chunk_bytes:
                self._close_chunk()

    def add_metadata(self, name: str, metadata: Mapping[str, str]) -> None:
        """Write a Metadata record (after closing the open chunk: records sit between chunks)."""
        if self._parts:
            self._close_chunk()
        rec = _record(_OP_METADATA, _string(name) + _string_map(metadata))
        self._metadata_indexes.append(_record(_OP_METADATA_INDEX, _U64.pack(self._pos) + _U64.pack(len(rec))
                                              + _string(name)))
        self._fh.write(rec)
        self._pos += len(rec)

    # -- end -------------------------------------------------------------------------------
    def finish(self) -> None:
        """Close the open chunk, write the summary and footer, and close the file."""
        if self._parts:
            self._close_chunk()
        out = [_record(_OP_DATA_END, _U32.pack(0))]  # 0: no CRC of the data section
        pos = self._pos + len(out[0])
        summary_start = pos
        offsets: list[bytes] = []
        counts = b"".join(_U16.pack(c) + _U64.pack(n) for c, n in sorted(self._channel_counts.items()))
        statistics = _record(_OP_STATISTICS, _U64.pack(self.message_count)
                             + struct.pack("<HIIII", len(self._schemas), len(self._channels), 0,
                                           len(self._metadata_indexes), len(self._chunk_indexes))
                             + struct.pack("<QQ", self.start_ns or 0, self.end_ns or 0)
                             + _U32.pack(len(counts)) + counts)
        for op, group in ((_OP_SCHEMA, self._schemas), (_OP_CHANNEL, self._channels),
                          (_OP_CHUNK_INDEX, self._chunk_indexes), (_OP_METADATA_INDEX, self._metadata_indexes),
                          (_OP_STATISTICS, [statistics])):
            if not group:
                continue
            size = sum(len(r) for r in group)
            offsets.append(_record(_OP_SUMMARY_OFFSET, bytes((op,)) + _U64.pack(pos) + _U64.pack(size)))
            out.extend(group)
            pos += size
        out.extend(offsets)
        out.append(_record(_OP_FOOTER, _U64.pack(summary_start) + _U64.pack(pos) + _U32.pack(0)))
        out.append(MAGIC)
        self._fh.write(b"".join(out))
        self._fh.close()

    def abort(self) -> None:
        """Close the file as it is (no summary): what was flushed stays readable by streaming."""
        self._fh.close()


__all__ = ["CHUNK_BYTES", "MAGIC", "McapFileWriter"]
