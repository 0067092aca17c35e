"""One storage file of a bag: index it, then walk its messages, whatever state it is in.

* finished MCAP: indexed by rosbags, messages walked straight from the chunk index (same order
  and bytes as rosbags' McapReader, about twice as fast);
* MCAP without footer (a recorder killed hard): rosbags cannot open it; it is streamed with the
  ``mcap`` library, which recovers every complete chunk;
* sqlite3: rosbags' reader; it opens the database immutable, which ignores a write-ahead log,
  so a non-empty ``-wal`` (recorder died) is first merged into a temporary copy.

Whole bags (metadata, several files, layouts) are :mod:`.bag_read`'s job.
"""

from __future__ import annotations

import struct
import sys
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import ExitStack
from pathlib import Path, PurePath
from typing import Any

import yaml
from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.rosbag2.metadata import parse_qos

from .bag_common import STORAGE_SUFFIXES, BagError, BagMessage, Chunk, Connection, StorageFile, one_line

if sys.version_info >= (3, 14):  # pragma: no cover
    from compression import zstd
else:
    from backports import zstd


def _msgdef_format(fmt: MessageDefinitionFormat) -> str:
    return {MessageDefinitionFormat.MSG: "ros2msg", MessageDefinitionFormat.IDL: "ros2idl"}.get(fmt, "")


def _open_rosbags_file(path: Path, origin: Path, storage: str) -> StorageFile:
    """Index a storage file with rosbags' storage reader (raises ReaderError on a torn MCAP)."""
    with Reader(path) as reader:
        conns = [
            Connection(c.id, c.topic, c.msgtype, c.ext.serialization_format,
                        tuple(c.ext.offered_qos_profiles), _msgdef_format(c.msgdef.format),
                        c.msgdef.data, c.digest or "", int(c.msgcount))
            for c in reader.connections
        ]
        count = int(reader.message_count)
        start = int(reader.start_time) if count else None
        last = int(reader.end_time) - 1 if count else None
    meta = None
    chunks: tuple[Chunk, ...] = ()
    if storage == "mcap":
        meta, chunks = _mcap_summary_extras(path)
        if chunks and count:  # chunk indexes: the statistics record can be wrong (convert_a)
            start = min(c.start_ns for c in chunks)
            last = max(c.end_ns for c in chunks)
    return StorageFile(path, origin, storage, True, conns, count, start, last, meta, chunks)


def _mcap_summary_extras(path: Path) -> tuple[dict[str, Any] | None, tuple[Chunk, ...]]:
    """From a finished MCAP file: the ``rosbag2`` metadata record (rosbag2 and rosbags write
    one) and its chunk index, sorted by time."""
    from mcap.reader import make_reader

    meta: dict[str, Any] | None = None
    chunks: tuple[Chunk, ...] = ()
    try:
        with path.open("rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is not None and summary.chunk_indexes:
                chunks = tuple(sorted((Chunk(c.chunk_start_offset, c.chunk_length, c.message_start_time,
                                              c.message_end_time) for c in summary.chunk_indexes),
                                      key=lambda c: (c.start_ns, c.offset)))
            for rec in reader.iter_metadata():
                if rec.name == "rosbag2" and "serialized_metadata" in rec.metadata:
                    data = yaml.safe_load(rec.metadata["serialized_metadata"])
                    if isinstance(data, dict):
                        meta = data.get("rosbag2_bagfile_information", data)
    except Exception:  # noqa: BLE001 - optional information only
        pass
    return meta, chunks


def _decompress_chunk(body: bytes, compression: str, where: str) -> bytes:
    if compression == "":
        return body
    if compression == "zstd":
        return zstd.decompress(body)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(body)
    raise BagError(f"{where}: MCAP chunk compression '{compression}' is not supported (zstd, lz4)")


def _iter_mcap_chunks(path: Path, chunks: Sequence[Chunk], wanted: set[int], start_ns: int | None,
                      stop_ns: int | None, where: str) -> Iterator[tuple[int, int, bytes]]:
    """(log time, channel id, data) of a finished MCAP file, straight from its chunk index.

    Same result as rosbags' McapReader (messages sorted by log time within each chunk, chunks
    in time order) at about twice its speed: records are walked with ``struct.unpack_from`` on
    the decompressed chunk instead of through BytesIO.  Chunks must not overlap in time (the
    caller checks); the chunk CRC is verified when the writer recorded one."""
    import zlib
    from operator import itemgetter

    unpack = struct.unpack_from
    by_time = itemgetter(0)
    lo = -(2**63) if start_ns is None else start_ns
    hi = 2**64 if stop_ns is None else stop_ns
    with path.open("rb") as fh:
        for ch in chunks:
            if ch.end_ns < lo or ch.start_ns >= hi:
                continue
            fh.seek(ch.offset)
            rec = fh.read(ch.length)
            if len(rec) != ch.length or rec[0] != 0x06:
                raise BagError(f"{where}: MCAP chunk index points at no chunk (offset {ch.offset})")
            usize, crc, n = unpack("<QII", rec, 25)
            compression = rec[41:41 + n].decode("ascii", "replace")
            (rlen,) = unpack("<Q", rec, 41 + n)
            body = _decompress_chunk(rec[49 + n:49 + n + rlen], compression, where)
            if len(body) != usize or (crc and zlib.crc32(body) != crc):
                raise BagError(f"{where}: MCAP chunk at offset {ch.offset} is corrupt (size or CRC mismatch)")
            msgs: list[tuple[int, int, bytes]] = []
            pos, end = 0, len(body)
            while pos < end:
                if pos + 9 > end:
                    raise BagError(f"{where}: MCAP chunk at offset {ch.offset} ends inside a record")
                op = body[pos]
                (ln,) = unpack("<Q", body, pos + 1)
                if pos + 9 + ln > end:
                    raise BagError(f"{where}: MCAP chunk at offset {ch.offset} ends inside a record")
                if op == 0x05:
                    cid, _, log_time = unpack("<HIQ", body, pos + 9)
                    if cid in wanted and lo <= log_time < hi:
                        msgs.append((log_time, cid, body[pos + 31:pos + 9 + ln]))
                pos += 9 + ln
            msgs.sort(key=by_time)
            yield from msgs


def _scan_torn_mcap(path: Path, origin: Path) -> tuple[StorageFile, bool]:
    """Stream an MCAP file record by record; returns (index, reached the end cleanly)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Schema] = {}
    conns: dict[int, Connection] = {}
    count = 0
    start: int | None = None
    last: int | None = None
    clean = True
    with path.open("rb") as fh:
        try:
            for rec in StreamReader(fh, emit_chunks=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    if rec.id not in conns:
                        sch = schemas.get(rec.schema_id)
                        qos_text = rec.metadata.get("offered_qos_profiles", "")
                        try:
                            qos = tuple(parse_qos(qos_text))
                        except Exception:  # noqa: BLE001 - QoS is informational here
                            qos = ()
                        conns[rec.id] = Connection(
                            rec.id, rec.topic, sch.name if sch else "", rec.message_encoding, qos,
                            sch.encoding if sch else "",
                            sch.data.decode("utf-8", "replace") if sch else "", "", 0)
                elif isinstance(rec, Message):
                    conn = conns.get(rec.channel_id)
                    if conn is None:
                        continue
                    conn.count += 1
                    count += 1
                    start = rec.log_time if start is None else min(start, rec.log_time)
                    last = rec.log_time if last is None else max(last, rec.log_time)
        except (McapError, EOFError, struct.error, ValueError, zstd.ZstdError):
            clean = False
    return StorageFile(path, origin, "mcap", False, list(conns.values()), count, start, last), clean


def _iter_torn_mcap(path: Path, wanted: set[int]) -> Iterator[tuple[int, int, bytes]]:
    """(channel id, log time, data) of every message in the complete chunks of an MCAP file."""
    from mcap.exceptions import McapError
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    with path.open("rb") as fh:
        try:
            for rec in StreamReader(fh, emit_chunks=False).records:
                if isinstance(rec, Message) and rec.channel_id in wanted:
                    yield rec.channel_id, rec.log_time, bytes(rec.data)
        except (McapError, EOFError, struct.error, ValueError, zstd.ZstdError):
            return


def _checkpointed_copy(db: Path, stack: ExitStack) -> Path:
    """A temporary copy of an sqlite3 storage file with its write-ahead log merged in."""
    import shutil
    import sqlite3

    tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="mr_strut_wal_")))
    copy = tmp / db.name
    shutil.copyfile(db, copy)
    shutil.copyfile(db.with_name(db.name + "-wal"), copy.with_name(copy.name + "-wal"))
    con = sqlite3.connect(copy)
    try:
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    finally:
        con.close()
    return copy


def index_storage_file(path: Path, origin: Path, notes: list[str], stack: ExitStack) -> StorageFile:
    """Index one storage file: ``path`` is read, ``origin`` (the file in the bag) named in
    errors and ``notes`` (what had to be worked around is appended there); temporary copies
    live until ``stack`` closes.  Raises BagError for what cannot be read at all."""
    storage = STORAGE_SUFFIXES.get(origin.suffix if origin.suffix in STORAGE_SUFFIXES
                                   else PurePath(origin.stem).suffix)
    if storage is None:
        raise BagError(f"{origin}: not a storage file (expected .mcap or .db3)")
    try:
        if path.stat().st_size == 0:
            raise BagError(f"{origin}: storage file is empty (0 bytes)")
    except OSError as exc:
        raise BagError(f"{origin}: cannot read storage file: {exc.strerror}") from None
    wal = path.with_name(path.name + "-wal")
    if storage == "sqlite3" and wal.exists() and wal.stat().st_size > 0:
        # rosbags opens sqlite3 immutable, which ignores the log: merge it into a copy first
        try:
            path = _checkpointed_copy(path, stack)
        except Exception as exc:  # noqa: BLE001 - sqlite3/OS errors: fall back to the file as is
            notes.append(f"{origin.name}: its write-ahead log {wal.name} is not empty and could not be "
                         f"merged ({one_line(exc)}); messages still in the log are missing")
        else:
            notes.append(f"{origin.name}: its write-ahead log {wal.name} was not checkpointed (the recorder "
                         "did not close the database); read a temporary copy with the log merged in")
    try:
        return _open_rosbags_file(path, origin, storage)
    except ReaderError as exc:
        if storage != "mcap":
            raise BagError(f"{origin}: cannot read sqlite3 storage: {one_line(exc)}") from None
        reason = one_line(exc)
    except PermissionError as exc:
        raise BagError(f"{origin}: permission denied: {exc.strerror}") from None
    except Exception as exc:  # noqa: BLE001 - apsw/struct errors from damaged files
        if storage != "mcap":
            raise BagError(f"{origin}: cannot read sqlite3 storage: {one_line(exc)}") from None
        reason = one_line(exc)
    with path.open("rb") as fh:
        if fh.read(8) != b"\x89MCAP0\r\n":
            raise BagError(f"{origin}: not an MCAP file (bad magic)")
    sf, clean = _scan_torn_mcap(path, origin)
    if clean:
        notes.append(f"{origin.name}: rosbags could not use the MCAP index ({reason}); "
                     f"streamed the file instead ({sf.count} messages)")
    else:
        notes.append(f"{origin.name}: MCAP file is cut short ({reason}): an interrupted recording; "
                     f"{sf.count} messages recovered from its complete chunks, anything after "
                     "the last complete chunk is lost")
    return sf



def iter_storage_file(sf: StorageFile, wanted: set[str] | None, start_ns: int | None, stop_ns: int | None,
                      decompress: bool) -> Iterator[BagMessage]:
    """The messages of one indexed storage file in receive-time order, only the topics in
    ``wanted`` (all with ``None``) and ``start_ns <= t < stop_ns`` [ns since epoch];
    ``decompress``: the bag is message-compressed (zstd per payload)."""
    by_id = {c.cid: c for c in sf.connections if wanted is None or c.topic in wanted}
    if not by_id:
        return
    if sf.complete and sf.chunks and all(a.end_ns <= b.start_ns for a, b in zip(sf.chunks, sf.chunks[1:])):
        for ts, cid, data in _iter_mcap_chunks(sf.path, sf.chunks, set(by_id), start_ns, stop_ns,
                                               str(sf.origin)):
            c = by_id[cid]
            yield BagMessage(ts, c.topic, c.msgtype, zstd.decompress(data) if decompress else data)
    elif sf.complete:
        with Reader(sf.path) as reader:
            conns = [c for c in reader.connections if c.id in by_id]
            for conn, ts, data in reader.messages(conns, start_ns, stop_ns):
                c = by_id[conn.id]
                yield BagMessage(ts, c.topic, c.msgtype, zstd.decompress(data) if decompress else data)
    else:
        for cid, ts, data in _iter_torn_mcap(sf.path, set(by_id)):
            if (start_ns is not None and ts < start_ns) or (stop_ns is not None and ts >= stop_ns):
                continue
            c = by_id[cid]
            yield BagMessage(ts, c.topic, c.msgtype, zstd.decompress(data) if decompress else data)


__all__ = ["index_storage_file", "iter_storage_file"]
