"""ROS-free rosbag2 I/O for the strut rig: read any rosbag2 bag, write crash-tolerant bags.

Reading (:func:`read_bag`) accepts

* a bag directory with ``metadata.yaml`` (rosbag2 metadata versions 4-9, storage ``sqlite3`` or
  ``mcap``, split over several files, ``file`` or ``message`` zstd compression),
* a directory of storage files without ``metadata.yaml`` (e.g. rosbag2's reindex test bags, or
  the ``NAME.partial`` directory a killed recorder leaves behind): topics and counts are rebuilt
  from the storage files,
* a bare ``.mcap`` or ``.db3`` file.

Messages are always read from the storage files themselves, file by file, and merged by
timestamp.  rosbags' ``DirectoryReader`` is not used: it pairs the topics of ``metadata.yaml``
with the storage's connections by comparing the full offered QoS, and for real bags whose
metadata QoS differs from the storage's (the fixtures ``talker``, ``convert_a``, sqlite3
``convert_b``, ``empty_bag``) it silently yields no messages.  :func:`read_bag` reports such a
mismatch in :attr:`BagContents.notes` and reads the messages regardless.  Per storage file:

* finished MCAP: indexed by rosbags, messages walked straight from the chunk index (same order
  and bytes as rosbags' McapReader, about twice as fast);
* MCAP without footer (a recorder killed hard): rosbags cannot open it; it is streamed with the
  ``mcap`` library, which recovers every complete chunk;
* sqlite3: rosbags' reader; it opens the database immutable, which ignores a write-ahead log,
  so a non-empty ``-wal`` (recorder died) is first merged into a temporary copy.

Types for deserialization: ROS 2 Jazzy plus the definitions the bag carries (service events are
rebuilt from their stored ``.srv`` text); a bag definition that does not fit its data (rosbag2's
sqlite3 ``talker`` stores ``uint8 level`` for Log) falls back to Jazzy's.

Only CDR serialization is accepted: any other ``serialization_format`` raises :class:`BagError`.

Writing (:class:`BagWriter`) produces rosbag2 metadata version 9 with MCAP storage and zstd chunk
compression through ``rosbags.rosbag2.Writer``, with test metadata in ``custom_data``.  The bag
is built in ``NAME.partial/NAME`` beside the target and renamed to ``NAME`` when it is closed,
so the target path only ever holds a complete bag.  Crash behaviour:

* ``close()`` (directly, from ``with``, at interpreter exit, or from the SIGTERM/SIGINT handler
  that :meth:`BagWriter.close_on_signals` installs) finishes the MCAP summary, writes
  ``metadata.yaml``, fsyncs and renames: a complete bag.
* A hard kill (SIGKILL, OOM, power cut) leaves ``NAME.partial``: an MCAP file without footer
  whose complete chunks are on disk, plus ``recording.json`` with the custom_data.  Chunks are
  closed and handed to the OS at least every ``flush_interval_s`` (default 1 s) and at 1 MiB, so
  at most that much data is lost.  ``read_bag(NAME.partial)`` reads what survived and
  :func:`recover_bag` turns it into a complete bag.

Array helpers decode the project's topics into numpy arrays directly from the CDR bytes after
validating each payload's layout against a parsed template (a 60 s, 10 kHz campaign bag loads in
about a second); the first message of every layout is cross-checked against rosbags'
deserializer.  Frames on ``daq/frames`` / ``model/frames`` keep the raw Float64MultiArray layout
(:class:`MultiArrayBatch`); :meth:`BagContents.frames` applies :mod:`.frames` to label the
channels.  This module imports no rclpy.
"""

from __future__ import annotations

import atexit
import heapq
import json
import os
import re
import signal
import struct
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path, PurePath
from types import FrameType
from typing import Any, NamedTuple

import numpy as np
import yaml
from rosbags.interfaces import (
    MessageDefinitionFormat,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import (
    CompressionFormat,
    CompressionMode,
    Reader,
    ReaderError,
    StoragePlugin,
    Writer,
    WriterError,
)
from rosbags.rosbag2.metadata import parse_qos
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

from . import frames as frames_layout
from .io_csv import DataError

if sys.version_info >= (3, 14):  # pragma: no cover
    from compression import zstd
else:
    from backports import zstd

FLOAT64_MULTIARRAY = "std_msgs/msg/Float64MultiArray"
FLOAT64 = "std_msgs/msg/Float64"
JOINT_STATE = "sensor_msgs/msg/JointState"
FLUID_PRESSURE = "sensor_msgs/msg/FluidPressure"

PARTIAL_SUFFIX = ".partial"
RECOVERING_SUFFIX = ".recovering"
#: suffixes of the working directories BagWriter records into (then renames from)
WORK_SUFFIXES = (PARTIAL_SUFFIX, RECOVERING_SUFFIX)
RECORDING_FILE = "recording.json"
METADATA_FILE = "metadata.yaml"
STORAGE_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}
SUPPORTED_VERSIONS = range(1, 10)
_NS_PER_S = 1_000_000_000
_MAX_INT64 = 2**63 - 1


class BagError(DataError):
    """A bag that cannot be read or written; the message is one line naming the file and the problem."""


def _one_line(text: object) -> str:
    """Collapse an exception text (YAML and sqlite errors span lines) to one line."""
    return " ".join(str(text).split())


# --------------------------------------------------------------------------------------------
# QoS
# --------------------------------------------------------------------------------------------

# rmw's "infinite" duration as rosbag2 (Jazzy) records it for deadline, lifespan and lease.
_QOS_INFINITE = QosTime(9223372036, 854775807)
_QOS_PRESETS: dict[str, tuple[QosHistory, int, QosReliability, QosDurability]] = {
    # rclpy's qos_profile_system_default / default: keep last 10, reliable, volatile.
    "reliable": (QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability.VOLATILE),
    "default": (QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability.VOLATILE),
    # rclpy's qos_profile_sensor_data: keep last 5, best effort, volatile.
    "sensor_data": (QosHistory.KEEP_LAST, 5, QosReliability.BEST_EFFORT, QosDurability.VOLATILE),
    "best_effort": (QosHistory.KEEP_LAST, 10, QosReliability.BEST_EFFORT, QosDurability.VOLATILE),
    # latched topics (e.g. configuration): keep last 1, reliable, transient local.
    "latched": (QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL),
}

QosSpec = str | Qos | Sequence[Qos] | None


def qos_profiles(spec: QosSpec) -> list[Qos]:
    """Offered QoS profiles for :meth:`BagWriter.add_topic`.

    ``spec`` is a preset name (``reliable``/``default``, ``sensor_data``, ``best_effort``,
    ``latched``), one rosbags :class:`~rosbags.interfaces.Qos`, a sequence of them, or ``None``
    (no QoS recorded; ``ros2 bag play`` then uses its defaults).
    """
    if spec is None:
        return []
    if isinstance(spec, Qos):
        return [spec]
    if isinstance(spec, str):
        try:
            history, depth, reliability, durability = _QOS_PRESETS[spec]
        except KeyError:
            raise BagError(f"unknown QoS preset {spec!r} (known: {', '.join(_QOS_PRESETS)})") from None
        return [Qos(history, depth, reliability, durability, _QOS_INFINITE, _QOS_INFINITE,
                    QosLiveliness.AUTOMATIC, _QOS_INFINITE, False)]
    profiles = list(spec)
    if not all(isinstance(q, Qos) for q in profiles):
        raise BagError("qos must be a preset name, a rosbags Qos or a sequence of Qos")
    return profiles


def qos_summary(qos: Qos) -> dict[str, Any]:
    """A QoS profile as a plain dict with lower-case policy names (for display and JSON)."""
    return {
        "reliability": qos.reliability.name.lower(),
        "durability": qos.durability.name.lower(),
        "history": qos.history.name.lower(),
        "depth": int(qos.depth),
        "deadline": [qos.deadline.sec, qos.deadline.nsec],
        "lifespan": [qos.lifespan.sec, qos.lifespan.nsec],
        "liveliness": qos.liveliness.name.lower(),
        "liveliness_lease_duration": [qos.liveliness_lease_duration.sec,
                                      qos.liveliness_lease_duration.nsec],
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def _qos_diff(a: Sequence[Qos], b: Sequence[Qos]) -> list[str]:
    """Names of the QoS fields in which two profile lists differ."""
    if len(a) != len(b):
        return ["number of profiles"]
    return sorted({name for qa, qb in zip(a, b) for name in Qos._fields
                   if getattr(qa, name) != getattr(qb, name)})


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag.

    ``count`` is what the storage files hold (what :meth:`BagContents.messages` yields);
    ``metadata_count`` is what ``metadata.yaml`` declares (``None`` without metadata).
    """

    name: str
    msgtype: str
    count: int
    metadata_count: int | None
    serialization_format: str
    offered_qos: tuple[Qos, ...]
    msgdef_format: str  # "ros2msg", "ros2idl" or "" when the bag carries no definition
    msgdef: str
    type_hash: str

    def qos_summary(self) -> list[dict[str, Any]]:
        """The offered QoS profiles as plain dicts."""
        return [qos_summary(q) for q in self.offered_qos]


class BagMessage(NamedTuple):
    """One serialized message: receive timestamp [ns since epoch], topic, type, CDR bytes."""

    timestamp_ns: int
    topic: str
    msgtype: str
    data: bytes


@dataclass
class _Connection:
    cid: int
    topic: str
    msgtype: str
    serialization_format: str
    qos: tuple[Qos, ...]
    msgdef_format: str
    msgdef: str
    digest: str
    count: int


@dataclass
class _StorageFile:
    """One storage file and what its own index (or a scan) says it holds."""

    path: Path  # the file read (a decompressed temporary copy for file-compressed bags)
    origin: Path  # the file in the bag
    storage: str
    complete: bool  # False: MCAP without footer/summary, read by streaming
    connections: list[_Connection]
    count: int
    start_ns: int | None
    last_ns: int | None
    rosbag2_metadata: dict[str, Any] | None = None
    chunks: tuple[_Chunk, ...] = ()  # MCAP chunk index (empty: read through rosbags)


class _Chunk(NamedTuple):
    offset: int  # of the chunk record (opcode) in the file
    length: int  # of the whole record
    start_ns: int
    end_ns: int


def _natural_key(path: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def _msgdef_format(fmt: MessageDefinitionFormat) -> str:
    return {MessageDefinitionFormat.MSG: "ros2msg", MessageDefinitionFormat.IDL: "ros2idl"}.get(fmt, "")


def _open_rosbags_file(path: Path, origin: Path, storage: str) -> _StorageFile:
    """Index a storage file with rosbags' storage reader (raises ReaderError on a torn MCAP)."""
    with Reader(path) as reader:
        conns = [
            _Connection(c.id, c.topic, c.msgtype, c.ext.serialization_format,
                        tuple(c.ext.offered_qos_profiles), _msgdef_format(c.msgdef.format),
                        c.msgdef.data, c.digest or "", int(c.msgcount))
            for c in reader.connections
        ]
        count = int(reader.message_count)
        start = int(reader.start_time) if count else None
        last = int(reader.end_time) - 1 if count else None
    meta = None
    chunks: tuple[_Chunk, ...] = ()
    if storage == "mcap":
        meta, chunks = _mcap_summary_extras(path)
        if chunks and count:  # chunk indexes: the statistics record can be wrong (convert_a)
            start = min(c.start_ns for c in chunks)
            last = max(c.end_ns for c in chunks)
    return _StorageFile(path, origin, storage, True, conns, count, start, last, meta, chunks)


def _mcap_summary_extras(path: Path) -> tuple[dict[str, Any] | None, tuple[_Chunk, ...]]:
    """From a finished MCAP file: the ``rosbag2`` metadata record (rosbag2 and rosbags write
    one) and its chunk index, sorted by time."""
    from mcap.reader import make_reader

    meta: dict[str, Any] | None = None
    chunks: tuple[_Chunk, ...] = ()
    try:
        with path.open("rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is not None and summary.chunk_indexes:
                chunks = tuple(sorted((_Chunk(c.chunk_start_offset, c.chunk_length, c.message_start_time,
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


def _iter_mcap_chunks(path: Path, chunks: Sequence[_Chunk], wanted: set[int], start_ns: int | None,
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


def _scan_torn_mcap(path: Path, origin: Path) -> tuple[_StorageFile, bool]:
    """Stream an MCAP file record by record; returns (index, reached the end cleanly)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Schema] = {}
    conns: dict[int, _Connection] = {}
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
                        conns[rec.id] = _Connection(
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
    return _StorageFile(path, origin, "mcap", False, list(conns.values()), count, start, last), clean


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


def _index_storage_file(path: Path, origin: Path, notes: list[str], stack: ExitStack) -> _StorageFile:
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
                         f"merged ({_one_line(exc)}); messages still in the log are missing")
        else:
            notes.append(f"{origin.name}: its write-ahead log {wal.name} was not checkpointed (the recorder "
                         "did not close the database); read a temporary copy with the log merged in")
    try:
        return _open_rosbags_file(path, origin, storage)
    except ReaderError as exc:
        if storage != "mcap":
            raise BagError(f"{origin}: cannot read sqlite3 storage: {_one_line(exc)}") from None
        reason = _one_line(exc)
    except PermissionError as exc:
        raise BagError(f"{origin}: permission denied: {exc.strerror}") from None
    except Exception as exc:  # noqa: BLE001 - apsw/struct errors from damaged files
        if storage != "mcap":
            raise BagError(f"{origin}: cannot read sqlite3 storage: {_one_line(exc)}") from None
        reason = _one_line(exc)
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


class _Metadata(NamedTuple):
    version: int | None
    storage: str | None
    files: list[str]
    topics: list[dict[str, Any]]
    message_count: int | None
    start_ns: int | None
    duration_ns: int | None
    compression_format: str
    compression_mode: str
    custom_data: dict[str, str]
    ros_distro: str | None
    raw: dict[str, Any]


def _load_metadata(meta_path: Path) -> _Metadata:
    """Parse and sanity-check ``metadata.yaml``; every problem is a one-line BagError."""
    try:
        text = meta_path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f"{meta_path}: cannot read metadata: {_one_line(exc)}") from None
    if not text.strip():
        raise BagError(f"{meta_path}: metadata file is empty")
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or _one_line(exc)
        raise BagError(f"{meta_path}: invalid YAML{where}: {problem}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("rosbag2_bagfile_information"), dict):
        raise BagError(f"{meta_path}: not rosbag2 metadata (no 'rosbag2_bagfile_information' mapping)")
    info = doc["rosbag2_bagfile_information"]
    try:
        version = int(info["version"])
        storage = str(info["storage_identifier"])
        files = [str(x) for x in (info.get("relative_file_paths") or [])]
        topics = list(info.get("topics_with_message_count") or [])
        for entry in topics:
            tm = entry["topic_metadata"]
            tm["name"], tm["type"], tm["serialization_format"]  # noqa: B018 - presence check
        message_count = int(info["message_count"]) if "message_count" in info else None
        start = info.get("starting_time", {}).get("nanoseconds_since_epoch")
        duration = info.get("duration", {}).get("nanoseconds")
        custom = info.get("custom_data") or {}
        if not isinstance(custom, dict):
            raise TypeError("custom_data is not a mapping")
    except KeyError as exc:
        raise BagError(f"{meta_path}: metadata lacks key {exc}") from None
    except (TypeError, ValueError, AttributeError) as exc:
        raise BagError(f"{meta_path}: malformed metadata: {_one_line(exc)}") from None
    if version not in SUPPORTED_VERSIONS:
        raise BagError(f"{meta_path}: rosbag2 metadata version {version} is not supported (1-9)")
    if not files:
        raise BagError(f"{meta_path}: metadata lists no storage files (relative_file_paths)")
    return _Metadata(version, storage, files, topics, message_count,
                     None if start is None else int(start), None if duration is None else int(duration),
                     str(info.get("compression_format") or ""), str(info.get("compression_mode") or ""),
                     {str(k): str(v) for k, v in custom.items()}, info.get("ros_distro"), info)


def _check_serialization(where: Path, formats: Mapping[str, str]) -> None:
    """Refuse anything but CDR, naming the file, the format and the topics."""
    bad: dict[str, list[str]] = {}
    for topic, fmt in formats.items():
        if fmt != "cdr":
            bad.setdefault(fmt, []).append(topic)
    if bad:
        parts = "; ".join(f"'{fmt}' on {', '.join(sorted(topics))}" for fmt, topics in sorted(bad.items()))
        raise BagError(f"{where}: unsupported serialization format {parts}: only 'cdr' (ROS 2) can be read")


class BagContents:
    """What a bag holds, and lazy access to its messages.

    Attributes are filled by :func:`read_bag`; messages are read from the storage files each
    time :meth:`messages` (or a helper built on it) is called, so the object holds no open file.
    Call :meth:`close` (or use ``with``) to remove the temporary copies a file-compressed bag needs.
    """

    def __init__(self, path: Path, layout: str, storage: str, version: int | None,
                 files: list[_StorageFile], topics: dict[str, TopicInfo], custom_data: dict[str, str],
                 ros_distro: str | None, compression_format: str, compression_mode: str,
                 notes: list[str], metadata: dict[str, Any] | None, stack: ExitStack | None) -> None:
        self.path = path
        #: ``directory`` (metadata.yaml), ``reindexed`` (storage files, no metadata),
        #: ``partial`` (an interrupted BagWriter recording) or ``storage_file`` (bare file).
        self.layout = layout
        self.storage = storage
        self.version = version
        self._files = files
        self.files: tuple[Path, ...] = tuple(f.origin for f in files)
        self.topics = topics
        self.custom_data = custom_data
        self.ros_distro = ros_distro
        self.compression_format = compression_format
        self.compression_mode = compression_mode
        self.notes = notes
        self.metadata = metadata
        self._stack = stack
        self._typestore: Any = None
        self._alt_typestore: Any = None
        self._use_jazzy: set[str] = set()
        self.message_count = sum(t.count for t in topics.values())
        starts = [f.start_ns for f in files if f.start_ns is not None and f.count]
        lasts = [f.last_ns for f in files if f.last_ns is not None and f.count]
        #: receive time of the first / last message [ns since epoch]; None for an empty bag
        self.start_time_ns: int | None = min(starts) if starts else None
        self.end_time_ns: int | None = max(lasts) if lasts else None

    # -- summary ---------------------------------------------------------------------------
    @property
    def duration_ns(self) -> int:
        """Time from the first to the last message [ns] (rosbag2's definition); 0 when empty."""
        if self.start_time_ns is None or self.end_time_ns is None:
            return 0
        return self.end_time_ns - self.start_time_ns

    @property
    def duration_s(self) -> float:
        """:attr:`duration_ns` in seconds."""
        return self.duration_ns / _NS_PER_S

    def __repr__(self) -> str:
        return (f"BagContents({str(self.path)!r}, {self.storage}, v{self.version}, "
                f"{len(self.topics)} topics, {self.message_count} messages)")

    # -- life cycle ------------------------------------------------------------------------
    def close(self) -> None:
        """Remove temporary decompressed copies (only file-compressed bags have any)."""
        stack, self._stack = self._stack, None
        if stack is not None:
            stack.close()

    def __enter__(self) -> BagContents:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- messages --------------------------------------------------------------------------
    def _topic(self, topic: str) -> TopicInfo:
        try:
            return self.topics[topic]
        except KeyError:
            raise BagError(f"{self.path}: no topic {topic!r} (has {', '.join(sorted(self.topics)) or 'none'})"
                           ) from None

    def _iter_file(self, sf: _StorageFile, wanted: set[str] | None, start_ns: int | None,
                   stop_ns: int | None) -> Iterator[BagMessage]:
        by_id = {c.cid: c for c in sf.connections if wanted is None or c.topic in wanted}
        if not by_id:
            return
        decompress = self.compression_mode == "message"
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

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[BagMessage]:
        """Serialized messages in receive-time order, optionally only ``topics`` and
        ``start_ns <= t < stop_ns``."""
        wanted = None
        if topics is not None:
            wanted = {topics} if isinstance(topics, str) else set(topics)
            for t in wanted:
                self._topic(t)
        iters = [self._iter_file(sf, wanted, start_ns, stop_ns) for sf in self._files]
        try:
            if len(iters) == 1:
                yield from iters[0]
            else:
                yield from heapq.merge(*iters, key=lambda m: m.timestamp_ns)
        except (ReaderError, OSError) as exc:
            raise BagError(f"{self.path}: reading messages failed: {_one_line(exc)}") from None

    def raw_many(self, topics: Iterable[str]) -> dict[str, tuple[np.ndarray, list[bytes]]]:
        """(receive timestamps [ns] as int64, CDR payloads) of several topics, in one pass."""
        wanted = [topics] if isinstance(topics, str) else list(topics)
        stamps: dict[str, list[int]] = {t: [] for t in wanted}
        payloads: dict[str, list[bytes]] = {t: [] for t in wanted}
        for m in self.messages(wanted):
            stamps[m.topic].append(m.timestamp_ns)
            payloads[m.topic].append(m.data)
        return {t: (np.asarray(stamps[t], dtype=np.int64), payloads[t]) for t in wanted}

    def raw(self, topic: str) -> tuple[np.ndarray, list[bytes]]:
        """(receive timestamps [ns] as int64, CDR payloads) of one topic."""
        return self.raw_many([topic])[topic]

    def timestamps_ns(self, topic: str) -> np.ndarray:
        """Receive timestamps [ns since epoch] of one topic, int64."""
        return self.raw(topic)[0]

    # -- deserialization -------------------------------------------------------------------
    @property
    def typestore(self) -> Any:
        """rosbags typestore: ROS 2 Jazzy types plus (taking precedence) the definitions the
        bag carries, so custom and older message types deserialize as recorded."""
        if self._typestore is None:
            self._typestore = _build_typestore(
                {c.msgtype: (c.msgdef_format, c.msgdef) for sf in self._files for c in sf.connections
                 if c.msgdef_format and c.msgdef}, self.notes)
        return self._typestore

    def _jazzy_first(self) -> Any:
        """Typestore preferring ROS 2 Jazzy's definitions (the bag's only for other types)."""
        if self._alt_typestore is None:
            store = get_typestore(Stores.ROS2_JAZZY)
            extra = {k: v for k, v in self.typestore.fielddefs.items() if k not in store.fielddefs}
            with suppress(Exception):
                store.register(extra)
            self._alt_typestore = store
        return self._alt_typestore

    def deserialize(self, data: bytes, msgtype: str) -> Any:
        """One CDR payload as a rosbags message object.

        The bag's own definition is used first; if the payload does not fit it and ROS 2 Jazzy
        defines the type differently, Jazzy's is tried (real bags carry placeholder
        definitions, e.g. rosbag2's sqlite3 ``talker`` stores ``uint8 level`` for Log)."""
        store = self.typestore
        if msgtype not in store.fielddefs:
            raise BagError(f"{self.path}: no message definition for {msgtype}: the bag carries none "
                           "and it is not a ROS 2 Jazzy type")
        if msgtype in self._use_jazzy:
            store = self._jazzy_first()
        try:
            return store.deserialize_cdr(data, msgtype)
        except Exception as exc:  # noqa: BLE001 - rosbags raises assorted errors on bad bytes
            error = exc
        alt = self._jazzy_first()
        if msgtype not in self._use_jazzy and msgtype in alt.fielddefs and (
                alt.fielddefs[msgtype] != store.fielddefs[msgtype]):
            try:
                msg = alt.deserialize_cdr(data, msgtype)
            except Exception:  # noqa: BLE001
                pass
            else:
                self._use_jazzy.add(msgtype)
                self.notes.append(f"the bag's definition of {msgtype} does not fit its data; "
                                  "ROS 2 Jazzy's definition used")
                return msg
        raise BagError(f"{self.path}: cannot deserialize a {msgtype}: {_one_line(error)}") from None

    def decoded(self, topic: str) -> Iterator[tuple[int, Any]]:
        """(receive timestamp [ns], message object) for every message of ``topic``."""
        info = self._topic(topic)
        for m in self.messages([topic]):
            yield m.timestamp_ns, self.deserialize(m.data, info.msgtype)

    # -- numpy arrays ----------------------------------------------------------------------
    def _checked(self, topic: str, msgtype: str) -> tuple[np.ndarray, list[bytes]]:
        info = self._topic(topic)
        if info.msgtype != msgtype:
            raise BagError(f"{self.path}: topic {topic} is {info.msgtype}, not {msgtype}")
        return self.raw(topic)

    def float64_multiarray(self, topic: str) -> MultiArrayBatch:
        """All messages of a std_msgs/Float64MultiArray topic (one layout throughout)."""
        return self._decode(topic, *self._checked(topic, FLOAT64_MULTIARRAY))

    def frames(self, topic: str, expected: Sequence[str] | None = None) -> FrameSeries:
        """A ``daq/frames``-style topic as labelled channels (layout of :mod:`.frames`)."""
        return frame_series(self.float64_multiarray(topic), expected=expected, where=f"{self.path} {topic}")

    def joint_states(self, topic: str) -> JointStateBatch:
        """All messages of a sensor_msgs/JointState topic (same joint names throughout)."""
        return self._decode(topic, *self._checked(topic, JOINT_STATE))

    def fluid_pressure(self, topic: str) -> FluidPressureBatch:
        """All messages of a sensor_msgs/FluidPressure topic."""
        return self._decode(topic, *self._checked(topic, FLUID_PRESSURE))

    def float64(self, topic: str) -> Float64Batch:
        """All messages of a std_msgs/Float64 topic."""
        return self._decode(topic, *self._checked(topic, FLOAT64))

    def arrays(self, topic: str) -> MultiArrayBatch | JointStateBatch | FluidPressureBatch | Float64Batch:
        """The fast numpy decoder for a topic's type (Float64MultiArray, JointState,
        FluidPressure, Float64)."""
        return self.load_arrays([topic])[topic]

    def load_arrays(self, topics: Iterable[str] | None = None
                    ) -> dict[str, MultiArrayBatch | JointStateBatch | FluidPressureBatch | Float64Batch]:
        """Decode several topics into numpy batches reading the storage once.

        ``topics`` defaults to every non-empty topic with an array decoder (Float64MultiArray,
        JointState, FluidPressure, Float64)."""
        if topics is None:
            wanted = [t.name for t in self.topics.values() if t.msgtype in _DECODERS and t.count]
        else:
            wanted = [topics] if isinstance(topics, str) else list(topics)
            for t in wanted:
                if self._topic(t).msgtype not in _DECODERS:
                    raise BagError(f"{self.path}: no array decoder for {t} ({self.topics[t].msgtype}); "
                                   "use decoded()")
        raw = self.raw_many(wanted)
        return {t: self._decode(t, *raw[t]) for t in wanted}

    def _decode(self, topic: str, stamps: np.ndarray, payloads: list[bytes]) -> Any:
        decoder = _DECODERS[self.topics[topic].msgtype]
        return decoder(payloads, stamps, where=f"{self.path} {topic}", typestore=self.typestore)


_MSG_SEPARATOR = "=" * 80 + "\n"


def _renamed(obj: Any, names: Mapping[str, str]) -> Any:
    """A rosbags field-definition tree with the type names in ``names`` replaced."""
    if isinstance(obj, str):
        return names.get(obj, obj)
    if isinstance(obj, tuple):
        return tuple(_renamed(x, names) for x in obj)
    if isinstance(obj, list):
        return [_renamed(x, names) for x in obj]
    return obj


def _service_event_types(text: str, msgtype: str) -> dict[str, Any]:
    """Types for a service-event topic (``pkg/srv/Name_Event``), whose stored definition is the
    ``.srv`` text (request ``---`` response), as rosbag2 records service introspection."""
    pkg, _, name = msgtype.split("/")
    base = name[: -len("_Event")]
    main, *deps = text.split("\n" + _MSG_SEPARATOR)
    parts = re.split(r"^---[ \t]*$", main, maxsplit=1, flags=re.MULTILINE)
    if len(parts) != 2:
        raise ValueError("service definition has no '---' between request and response")
    tail = "".join("\n" + _MSG_SEPARATOR + d for d in deps)
    tmp = {kind: f"{pkg}/msg/{base}_{kind}" for kind in ("Request", "Response", "Event")}
    typs: dict[str, Any] = {}
    typs.update(get_types_from_msg(parts[0].strip("\n") + "\n" + tail, tmp["Request"]))
    typs.update(get_types_from_msg(parts[1].strip("\n") + "\n" + tail, tmp["Response"]))
    typs.update(get_types_from_msg(
        f"service_msgs/msg/ServiceEventInfo info\n{tmp['Request']}[<=1] request\n"
        f"{tmp['Response']}[<=1] response\n", tmp["Event"]))
    rename = {v: f"{pkg}/srv/{base}_{k}" for k, v in tmp.items()}
    return {rename.get(k, k): _renamed(v, rename) for k, v in typs.items()}


def _build_typestore(defs: Mapping[str, tuple[str, str]], notes: list[str]) -> Any:
    """Jazzy typestore with the bag's own definitions registered first (they win on conflict)."""
    bag_types: dict[str, Any] = {}
    for msgtype, (fmt, text) in sorted(defs.items()):
        try:
            if fmt == "ros2msg" and "/srv/" in msgtype and msgtype.endswith("_Event"):
                typs = _service_event_types(text, msgtype)
            elif fmt == "ros2msg":
                typs = get_types_from_msg(text, msgtype)
            else:
                typs = {}
                sep = "=" * 80 + "\n"
                chunks = text.split(sep)[1:] if text.startswith(sep + "IDL: ") else [text]
                for chunk in chunks:
                    typs.update(get_types_from_idl(chunk.split("\n", 1)[1] if chunk.startswith("IDL: ")
                                                   else chunk))
        except Exception as exc:  # noqa: BLE001 - a bad definition only costs that type
            notes.append(f"message definition of {msgtype} could not be parsed: {_one_line(exc)[:160]}")
            continue
        for name, value in typs.items():
            bag_types.setdefault(name, value)
    store = get_typestore(Stores.EMPTY)
    if bag_types:
        try:
            store.register(bag_types)
        except Exception:  # noqa: BLE001 - fall back to type by type
            for name, value in bag_types.items():
                with suppress(Exception):
                    store.register({name: value})
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    store.register({k: v for k, v in jazzy.fielddefs.items() if k not in store.fielddefs})
    return store


def _storage_of(files: Sequence[_StorageFile]) -> str:
    kinds = sorted({f.storage for f in files})
    return kinds[0] if len(kinds) == 1 else "+".join(kinds)


def _merge_topics(files: Sequence[_StorageFile], meta_topics: list[dict[str, Any]] | None,
                  notes: list[str]) -> dict[str, TopicInfo]:
    """Topic table: the storage's connections, reconciled with metadata.yaml where present."""
    stored: dict[str, list[_Connection]] = {}
    for sf in files:
        for c in sf.connections:
            stored.setdefault(c.topic, []).append(c)
    topics: dict[str, TopicInfo] = {}
    declared: dict[str, dict[str, Any]] = {}
    for entry in meta_topics or []:
        tm = entry["topic_metadata"]
        name = str(tm["name"])
        if name in declared:  # the same topic listed twice: add counts
            declared[name]["message_count"] = int(declared[name]["message_count"]) + int(
                entry.get("message_count", 0))
            continue
        declared[name] = {"tm": tm, "message_count": int(entry.get("message_count", 0))}
    qos_mismatch: dict[str, list[str]] = {}
    count_mismatch: list[str] = []
    for name in list(declared) + [t for t in stored if t not in declared]:
        conns = stored.get(name, [])
        first = next((c for c in conns if c.msgdef), conns[0] if conns else None)
        count = sum(c.count for c in conns)
        if name in declared:
            tm = declared[name]["tm"]
            msgtype = str(tm["type"])
            fmt = str(tm["serialization_format"])
            try:
                qos = tuple(parse_qos(tm.get("offered_qos_profiles") or []))
            except Exception:  # noqa: BLE001 - incomplete QoS in metadata
                qos = first.qos if first else ()
                notes.append(f"metadata.yaml QoS of {name} is incomplete; showing the storage's")
            meta_count: int | None = declared[name]["message_count"]
            if conns and first is not None and first.msgtype != msgtype:
                notes.append(f"{name}: metadata.yaml says {msgtype}, storage says {first.msgtype}")
            if conns and first is not None and tuple(qos) != first.qos:
                qos_mismatch[name] = (_qos_diff(qos, first.qos) if first.qos and qos
                                      else ["storage records none" if qos else "metadata records none"])
            if meta_count != count:
                count_mismatch.append(f"{name} {meta_count} vs {count}")
            type_hash = str(tm.get("type_description_hash") or (first.digest if first else ""))
        else:
            assert first is not None
            msgtype, fmt, qos, meta_count, type_hash = (first.msgtype, first.serialization_format,
                                                        first.qos, None, first.digest)
            if meta_topics is not None:
                notes.append(f"{name}: in the storage but not in metadata.yaml")
        topics[name] = TopicInfo(name, msgtype, count, meta_count, fmt, tuple(qos),
                                 first.msgdef_format if first else "", first.msgdef if first else "",
                                 type_hash)
    if qos_mismatch:
        fields_ = sorted({f for d in qos_mismatch.values() for f in d})
        notes.append(
            f"metadata.yaml offered QoS of {', '.join(sorted(qos_mismatch))} differs from the storage's "
            f"({', '.join(fields_)}): rosbags' DirectoryReader pairs topics by QoS and would yield no "
            "messages for them; read from the storage files directly")
    if count_mismatch:
        notes.append("message counts in metadata.yaml differ from the storage (metadata vs storage): "
                     + "; ".join(count_mismatch))
    return topics


def _read_recording_file(partial: Path) -> dict[str, Any]:
    try:
        data = json.loads((partial / RECORDING_FILE).read_text(encoding="utf-8"))
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def read_bag(path: str | os.PathLike[str]) -> BagContents:
    """Open a rosbag2 bag (directory, storage-file directory, ``.partial`` or bare file).

    Raises:
        BagError: missing path, unreadable/empty/invalid metadata, missing storage files,
            a serialization format other than CDR, or damaged storage; one line naming the file.
    """
    p = Path(path)
    if p.name == METADATA_FILE and p.is_file():
        p = p.parent
    if not p.exists():
        raise BagError(f"{p}: no such bag (path does not exist)")
    notes: list[str] = []
    stack = ExitStack()
    try:
        if p.is_file():
            return _read_storage_file_bag(p, notes, stack)
        if (p / METADATA_FILE).exists():
            return _read_directory_bag(p, notes, stack)
        return _read_reindexed_bag(p, notes, stack)
    except BaseException:
        stack.close()
        raise


def _read_storage_file_bag(p: Path, notes: list[str], stack: ExitStack) -> BagContents:
    if p.suffix not in STORAGE_SUFFIXES:
        raise BagError(f"{p}: not a rosbag2 bag (expected a directory with {METADATA_FILE}, "
                       "a .mcap or a .db3 file)")
    sf = _index_storage_file(p, p, notes, stack)
    _check_serialization(p, {c.topic: c.serialization_format for c in sf.connections})
    meta = sf.rosbag2_metadata or {}
    custom = meta.get("custom_data") or {}
    version = meta.get("version")
    topics = _merge_topics([sf], None, notes)
    return BagContents(p, "storage_file", sf.storage, int(version) if version is not None else None, [sf],
                       topics, {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {},
                       meta.get("ros_distro"), "", "", notes, meta or None, stack)


def _read_directory_bag(p: Path, notes: list[str], stack: ExitStack) -> BagContents:
    meta_path = p / METADATA_FILE
    md = _load_metadata(meta_path)
    _check_serialization(meta_path, {str(e["topic_metadata"]["name"]): str(e["topic_metadata"]
                                                                          ["serialization_format"])
                                     for e in md.topics})
    if md.storage not in ("sqlite3", "mcap"):
        raise BagError(f"{meta_path}: storage '{md.storage}' is not supported (sqlite3, mcap)")
    if md.compression_mode.lower() in ("file", "message") and md.compression_format != "zstd":
        raise BagError(f"{meta_path}: compression format '{md.compression_format}' is not supported (zstd)")
    if md.version is not None and md.version < 4:
        notes.append(f"metadata version {md.version} predates QoS recording (version 4)")
    paths = [p / PurePath(x).name for x in md.files]
    missing = [x.name for x in paths if not x.exists()]
    if missing:
        raise BagError(f"{meta_path}: storage file(s) {', '.join(missing)} listed in the metadata are missing")
    listed = {x.name for x in paths}
    extra = sorted(x.name for x in p.iterdir() if x.suffix in STORAGE_SUFFIXES and x.name not in listed)
    if extra:
        notes.append(f"storage files not listed in metadata.yaml are ignored: {', '.join(extra)}")
    files: list[_StorageFile] = []
    tmpdir: Path | None = None
    for fp in paths:
        read_path = fp
        if md.compression_mode.lower() == "file":
            if tmpdir is None:
                tmpdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="mr_strut_bag_")))
            read_path = tmpdir / fp.stem  # 'x.mcap.zstd' -> 'x.mcap'
            try:
                with fp.open("rb") as src, zstd.open(src, "rb") as zin, read_path.open("wb") as dst:
                    while chunk := zin.read(1 << 20):
                        dst.write(chunk)
            except (OSError, zstd.ZstdError) as exc:
                raise BagError(f"{fp}: cannot decompress (zstd): {_one_line(exc)}") from None
        files.append(_index_storage_file(read_path, fp, notes, stack))
    _check_serialization(meta_path, {c.topic: c.serialization_format for sf in files for c in sf.connections})
    topics = _merge_topics(files, md.topics, notes)
    return BagContents(p, "directory", md.storage or _storage_of(files), md.version, files, topics,
                       md.custom_data, md.ros_distro, md.compression_format, md.compression_mode, notes,
                       md.raw, stack)


def _read_reindexed_bag(p: Path, notes: list[str], stack: ExitStack) -> BagContents:
    layout = "reindexed"
    custom: dict[str, str] = {}
    bag_dir = p
    suffix = next((x for x in WORK_SUFFIXES if p.name.endswith(x)), None)
    if (p / RECORDING_FILE).exists() or suffix:
        rec = _read_recording_file(p)
        inner = p / p.name[: -len(suffix)] if suffix else None
        if inner is None or not inner.is_dir():
            subdirs = [d for d in p.iterdir() if d.is_dir()]
            inner = subdirs[0] if len(subdirs) == 1 else None
        if inner is None:
            raise BagError(f"{p}: interrupted recording directory holds no bag directory")
        if (inner / METADATA_FILE).exists():
            notes.append(f"{p.name}: the recorder finished this bag but did not rename it")
            bag = _read_directory_bag(inner, notes, stack)
            bag.layout = "partial"
            bag.path = p
            return bag
        layout = "partial"
        bag_dir = inner
        custom = {str(k): str(v) for k, v in (rec.get("custom_data") or {}).items()}
        notes.append(f"interrupted recording (no {METADATA_FILE}); recover it into a complete bag "
                     "with mr_strut_model.bagio.recover_bag()")
    elif (p.parent / RECORDING_FILE).exists() and p.parent.name.endswith(WORK_SUFFIXES):
        return _read_reindexed_bag(p.parent, notes, stack)
    storage_paths = sorted((x for x in bag_dir.iterdir() if x.is_file() and x.suffix in STORAGE_SUFFIXES),
                           key=_natural_key)
    if not storage_paths:
        raise BagError(f"{p}: not a rosbag2 bag: no {METADATA_FILE} and no .mcap/.db3 storage files")
    if layout == "reindexed":
        notes.append(f"no {METADATA_FILE}: topics and counts rebuilt from {len(storage_paths)} storage file(s)")
    files = [_index_storage_file(fp, fp, notes, stack) for fp in storage_paths]
    _check_serialization(storage_paths[0], {c.topic: c.serialization_format for sf in files
                                            for c in sf.connections})
    topics = _merge_topics(files, None, notes)
    version = None
    meta = next((sf.rosbag2_metadata for sf in files if sf.rosbag2_metadata), None)
    if meta:
        version = meta.get("version")
        custom = custom or {str(k): str(v) for k, v in (meta.get("custom_data") or {}).items()}
    return BagContents(p, layout, _storage_of(files), int(version) if version is not None else None, files,
                       topics, custom, meta.get("ros_distro") if meta else None, "", "", notes, meta, stack)


# --------------------------------------------------------------------------------------------
# Fast CDR decoding into numpy arrays
# --------------------------------------------------------------------------------------------

# Templates tried per payload length before the remaining messages are parsed one at a time.
_MAX_TEMPLATES = 16


class _Cursor:
    """Walks one plain-CDR (XCDR1) payload: alignment is relative to the end of the 4-byte
    encapsulation header.  Records which byte ranges carry structure (counts, strings), which
    must be identical in every message sharing the template, and where the values live."""

    __slots__ = ("buf", "pos", "order", "struct", "fields", "where")

    def __init__(self, buf: bytes, where: str) -> None:
        if len(buf) < 4 or buf[0] != 0 or buf[1] not in (0, 1):
            raise BagError(f"{where}: not a plain CDR payload (header {bytes(buf[:4]).hex() or 'missing'})")
        self.buf = buf
        self.pos = 4
        self.order = "<" if buf[1] == 1 else ">"
        self.struct: list[tuple[int, int]] = [(0, 2)]
        self.fields: dict[str, tuple[int, int, str]] = {}
        self.where = where

    def _take(self, size: int, align: int) -> int:
        if size == 0:  # an empty sequence's elements are not aligned (Fast CDR, rosbags)
            return self.pos
        self.pos += (-(self.pos - 4)) % align
        start = self.pos
        if start + size > len(self.buf):
            raise BagError(f"{self.where}: CDR payload truncated at byte {start} of {len(self.buf)}")
        self.pos = start + size
        return start

    def u32(self) -> int:
        off = self._take(4, 4)
        self.struct.append((off, off + 4))
        return int(struct.unpack_from(self.order + "I", self.buf, off)[0])

    def string(self) -> str:
        n = self.u32()
        if n == 0:  # tolerated: some writers emit a zero length for ""
            return ""
        off = self._take(n, 1)
        raw = bytes(self.buf[off:off + n])
        if raw[-1:] != b"\x00":
            raise BagError(f"{self.where}: CDR string at byte {off} is not NUL-terminated")
        self.struct.append((off, off + n))
        return raw[:-1].decode("utf-8", "replace")

    def value(self, name: str, code: str, count: int = 1) -> None:
        size = struct.calcsize(code)
        off = self._take(size * count, size)
        self.fields[name] = (off, count, self.order + code)

    def f64_seq(self, name: str) -> int:
        n = self.u32()
        if n > (len(self.buf) - self.pos) // 8 + 1:
            raise BagError(f"{self.where}: sequence length {n} exceeds the payload")
        self.value(name, "d", n)
        return n

    def header(self) -> str:
        self.value("stamp_sec", "i")
        self.value("stamp_nanosec", "I")
        return self.string()

    def finish(self) -> None:
        if len(self.buf) - self.pos >= 4:  # up to 3 bytes of end padding, as rosbags accepts
            raise BagError(f"{self.where}: {len(self.buf) - self.pos} unexpected bytes after the message")


def _parse_multiarray(c: _Cursor) -> Any:
    ndim = c.u32()
    if ndim > len(c.buf):
        raise BagError(f"{c.where}: layout claims {ndim} dims")
    dims = tuple((c.string(), c.u32(), c.u32()) for _ in range(ndim))
    data_offset = c.u32()
    n = c.f64_seq("data")
    return dims, data_offset, n


def _parse_joint_state(c: _Cursor) -> Any:
    c.header()
    n_names = c.u32()
    if n_names > len(c.buf):
        raise BagError(f"{c.where}: JointState claims {n_names} names")
    names = tuple(c.string() for _ in range(n_names))
    return names, c.f64_seq("position"), c.f64_seq("velocity"), c.f64_seq("effort")


def _parse_fluid_pressure(c: _Cursor) -> Any:
    c.header()
    c.value("fluid_pressure", "d")
    c.value("variance", "d")
    return ()


def _parse_float64(c: _Cursor) -> Any:
    c.value("data", "d")
    return ()


def _decode_batch(payloads: Sequence[bytes], parse: Callable[[_Cursor], Any], where: str
                  ) -> tuple[Any, dict[str, np.ndarray], list[int]]:
    """Decode many payloads of one type: returns (signature, field -> (n, count) array, indices
    of the first message of each template).

    Messages are grouped by length; within a group the first unassigned payload is parsed into
    a template (signature, value fields, structural byte ranges) and every payload whose
    structural bytes equal the template's is decoded by slicing the stacked bytes with numpy.
    All payloads must share one signature (e.g. the same array layout); a change raises.
    """
    n = len(payloads)
    lengths = np.fromiter((len(x) for x in payloads), dtype=np.int64, count=n)
    out: dict[str, np.ndarray] = {}
    signature: Any = None
    first_of_template: list[int] = []
    uniform = n > 0 and bool((lengths == lengths[0]).all())
    for length in np.unique(lengths):
        idx = np.arange(n) if uniform else np.flatnonzero(lengths == length)
        joined = b"".join(payloads if uniform else [payloads[i] for i in idx])
        block = np.frombuffer(joined, dtype=np.uint8).reshape(idx.size, int(length))
        remaining = np.arange(idx.size)
        templates = 0
        while remaining.size:
            r0 = int(remaining[0])
            cur = _Cursor(block[r0].tobytes(), f"{where} message {int(idx[r0])}")
            sig = parse(cur)
            cur.finish()
            if signature is None:
                signature = sig
                for name, (_, count, code) in cur.fields.items():
                    out[name] = np.empty((n, count), dtype=np.dtype(code).newbyteorder("="))
            elif sig != signature:
                raise BagError(f"{where}: message {int(idx[r0])} has a different layout ({_sig_text(sig)}) "
                               f"than message {first_of_template[0]} ({_sig_text(signature)})")
            first_of_template.append(int(idx[r0]))
            # all rows still unassigned: plain slices instead of fancy-index copies
            whole = remaining.size == idx.size
            view = block if whole else block[remaining]
            if templates < _MAX_TEMPLATES:
                ok = np.ones(remaining.size, dtype=bool)
                for a, b in _merged(cur.struct):
                    ok &= (view[:, a:b] == block[r0, a:b]).all(axis=1)
            else:
                ok = np.zeros(remaining.size, dtype=bool)
                ok[0] = True
            templates += 1
            everything = bool(ok.all())
            sub = view if everything else view[ok]
            target = idx[remaining] if not everything else (idx if whole else idx[remaining])
            for name, (off, count, code) in cur.fields.items():
                size = np.dtype(code).itemsize
                vals = np.ascontiguousarray(sub[:, off:off + size * count]).view(code)
                out[name][target if everything else idx[remaining[ok]]] = vals.reshape(sub.shape[0], count)
            remaining = remaining[~ok]
    return signature, out, sorted(first_of_template)


def _merged(ranges: Iterable[tuple[int, int]]) -> list[tuple[int, int]]:
    """Sorted byte ranges with touching neighbours joined (fewer numpy comparisons)."""
    out: list[tuple[int, int]] = []
    for a, b in sorted(ranges):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(b, out[-1][1]))
        else:
            out.append((a, b))
    return out


def _reference(typestore: Any, payload: bytes, msgtype: str, where: str, index: int) -> Any:
    """rosbags' reading of one payload, for the cross-check of the fast decoders."""
    try:
        return typestore.deserialize_cdr(payload, msgtype)
    except Exception as exc:  # noqa: BLE001 - SerdeError and friends
        raise BagError(f"{where}: message {index}: rosbags cannot deserialize it: {_one_line(exc)}") from None


def _sig_text(sig: Any) -> str:
    text = repr(sig)
    return text if len(text) <= 120 else text[:117] + "..."


def _same(a: Any, b: Any) -> bool:
    return bool(np.array_equal(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64),
                               equal_nan=True))


def _stamps_ns(sec: np.ndarray, nanosec: np.ndarray) -> np.ndarray:
    return sec.astype(np.int64).reshape(-1) * _NS_PER_S + nanosec.astype(np.int64).reshape(-1)


def _receive_times(timestamps_ns: np.ndarray | Sequence[int] | None, n: int) -> np.ndarray:
    if timestamps_ns is None:
        return np.zeros(n, dtype=np.int64)
    ts = np.asarray(timestamps_ns, dtype=np.int64)
    if ts.shape != (n,):
        raise BagError(f"{n} payloads but {ts.size} timestamps")
    return ts


@dataclass(frozen=True)
class MultiArrayBatch:
    """Float64MultiArray messages of one topic with a common layout.

    ``data[i]`` is message i's flat data [SI units of its channels]; ``dims`` are the layout's
    (label, size, stride) tuples.  :func:`frame_series` labels the channels of frames."""

    timestamps_ns: np.ndarray  # receive time per message [ns since epoch]
    dims: tuple[tuple[str, int, int], ...]
    data_offset: int
    data: np.ndarray  # (n_messages, n_values) float64

    def __len__(self) -> int:
        return int(self.data.shape[0])

    def reshaped(self) -> np.ndarray:
        """``data`` as (n_messages, *dim sizes) when the layout is dense and starts at 0."""
        sizes = tuple(int(s) for _, s, _ in self.dims)
        if self.data_offset != 0 or int(np.prod(sizes)) != self.data.shape[1]:
            raise BagError(f"layout {self.dims} (offset {self.data_offset}) does not cover "
                           f"{self.data.shape[1]} values")
        return self.data.reshape((self.data.shape[0], *sizes))


@dataclass(frozen=True)
class FrameSeries:
    """Frames (blocks of N samples of C labelled channels) concatenated along time.

    ``data[c]`` is channel ``labels[c]`` over all samples of all frames, in message order."""

    timestamps_ns: np.ndarray  # receive time per frame [ns since epoch]
    labels: tuple[str, ...]
    samples_per_frame: int
    data: np.ndarray  # (C, n_frames * N) float64

    def __getitem__(self, label: str) -> np.ndarray:
        try:
            return self.data[self.labels.index(label)]
        except ValueError:
            raise BagError(f"frames have no channel '{label}' (have {', '.join(self.labels)})") from None

    @property
    def n_frames(self) -> int:
        """Number of frames (messages)."""
        return int(self.timestamps_ns.size)

    @property
    def n_samples(self) -> int:
        """Number of samples over all frames."""
        return int(self.data.shape[1])

    def sample_index_gaps(self) -> dict[str, int | None]:
        """Check the running ``sample_index``: missing samples (forward jumps), the number of
        jumps, and samples that repeat or go backwards; ``not_counts``: values that are no sample
        count at all (not finite, not whole, beyond 2^53: corrupt frames), left out of the rest."""
        if "sample_index" not in self.labels:
            raise BagError("frames carry no 'sample_index' channel")
        raw = np.asarray(self["sample_index"], dtype=float)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(raw) & (np.abs(raw) < 2.0**53) & (raw == np.rint(raw))
        idx = raw[ok].astype(np.int64)
        if idx.size == 0:
            return {"first_index": None, "last_index": None, "missing_samples": 0, "gaps": 0,
                    "repeated_or_backwards": 0, "not_counts": int(raw.size)}
        d = np.diff(idx)
        jumps = d[d > 1]
        return {"first_index": int(idx[0]), "last_index": int(idx[-1]),
                "missing_samples": int((jumps - 1).sum()), "gaps": int(jumps.size),
                "repeated_or_backwards": int((d <= 0).sum()), "not_counts": int(raw.size - idx.size)}


@dataclass(frozen=True)
class JointStateBatch:
    """sensor_msgs/JointState messages; arrays are (n_messages, n_joints).

    For the strut's prismatic joint the units are m, m/s and N (ROS convention: SI)."""

    timestamps_ns: np.ndarray  # receive time [ns since epoch]
    stamp_ns: np.ndarray  # header.stamp [ns since epoch]
    names: tuple[str, ...]
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    effort_n: np.ndarray

    def __len__(self) -> int:
        return int(self.stamp_ns.size)

    def joint(self, name: str) -> dict[str, np.ndarray]:
        """One joint's columns (empty arrays for fields the publisher left empty)."""
        try:
            j = self.names.index(name)
        except ValueError:
            raise BagError(f"JointState has no joint '{name}' (has {', '.join(self.names)})") from None

        def col(a: np.ndarray) -> np.ndarray:
            return a[:, j] if a.shape[1] == len(self.names) else np.empty(0)

        return {"position_m": col(self.position_m), "velocity_m_s": col(self.velocity_m_s),
                "effort_n": col(self.effort_n)}


@dataclass(frozen=True)
class FluidPressureBatch:
    """sensor_msgs/FluidPressure messages (absolute pressure, as the message defines)."""

    timestamps_ns: np.ndarray
    stamp_ns: np.ndarray
    fluid_pressure_pa: np.ndarray
    variance_pa2: np.ndarray

    def __len__(self) -> int:
        return int(self.stamp_ns.size)


@dataclass(frozen=True)
class Float64Batch:
    """std_msgs/Float64 messages (e.g. ``current/command`` [A])."""

    timestamps_ns: np.ndarray
    value: np.ndarray

    def __len__(self) -> int:
        return int(self.value.size)


def decode_float64_multiarray(payloads: Sequence[bytes], timestamps_ns: Sequence[int] | np.ndarray | None = None,
                              *, where: str = "Float64MultiArray", typestore: Any = None) -> MultiArrayBatch:
    """Decode std_msgs/Float64MultiArray CDR payloads with one layout into a 2-D array.

    With ``typestore`` the first message of every template is also deserialized by rosbags and
    compared (values and layout); a disagreement raises BagError.
    """
    ts = _receive_times(timestamps_ns, len(payloads))
    if not payloads:
        return MultiArrayBatch(ts, (), 0, np.empty((0, 0)))
    sig, out, firsts = _decode_batch(payloads, _parse_multiarray, where)
    dims, data_offset, _ = sig
    batch = MultiArrayBatch(ts, dims, int(data_offset), out["data"])
    if typestore is not None:
        for i in firsts:
            ref = _reference(typestore, payloads[i], FLOAT64_MULTIARRAY, where, i)
            ref_dims = tuple((d.label, int(d.size), int(d.stride)) for d in ref.layout.dim)
            if (ref_dims != dims or int(ref.layout.data_offset) != batch.data_offset
                    or not _same(ref.data, batch.data[i])):
                raise BagError(f"{where}: message {i}: fast decoder disagrees with rosbags")
    return batch


def decode_joint_state(payloads: Sequence[bytes], timestamps_ns: Sequence[int] | np.ndarray | None = None,
                       *, where: str = "JointState", typestore: Any = None) -> JointStateBatch:
    """Decode sensor_msgs/JointState CDR payloads (same joint names in every message)."""
    ts = _receive_times(timestamps_ns, len(payloads))
    if not payloads:
        e = np.empty((0, 0))
        return JointStateBatch(ts, np.empty(0, dtype=np.int64), (), e, e, e)
    sig, out, firsts = _decode_batch(payloads, _parse_joint_state, where)
    batch = JointStateBatch(ts, _stamps_ns(out["stamp_sec"], out["stamp_nanosec"]), sig[0],
                            out["position"], out["velocity"], out["effort"])
    if typestore is not None:
        for i in firsts:
            ref = _reference(typestore, payloads[i], JOINT_STATE, where, i)
            ok = (tuple(ref.name) == batch.names
                  and ref.header.stamp.sec * _NS_PER_S + ref.header.stamp.nanosec == batch.stamp_ns[i]
                  and _same(ref.position, batch.position_m[i]) and _same(ref.velocity, batch.velocity_m_s[i])
                  and _same(ref.effort, batch.effort_n[i]))
            if not ok:
                raise BagError(f"{where}: message {i}: fast decoder disagrees with rosbags")
    return batch


def decode_fluid_pressure(payloads: Sequence[bytes], timestamps_ns: Sequence[int] | np.ndarray | None = None,
                          *, where: str = "FluidPressure", typestore: Any = None) -> FluidPressureBatch:
    """Decode sensor_msgs/FluidPressure CDR payloads."""
    ts = _receive_times(timestamps_ns, len(payloads))
    if not payloads:
        return FluidPressureBatch(ts, np.empty(0, dtype=np.int64), np.empty(0), np.empty(0))
    _, out, firsts = _decode_batch(payloads, _parse_fluid_pressure, where)
    batch = FluidPressureBatch(ts, _stamps_ns(out["stamp_sec"], out["stamp_nanosec"]),
                               out["fluid_pressure"][:, 0], out["variance"][:, 0])
    if typestore is not None:
        for i in firsts:
            ref = _reference(typestore, payloads[i], FLUID_PRESSURE, where, i)
            ok = (ref.header.stamp.sec * _NS_PER_S + ref.header.stamp.nanosec == batch.stamp_ns[i]
                  and _same(ref.fluid_pressure, batch.fluid_pressure_pa[i])
                  and _same(ref.variance, batch.variance_pa2[i]))
            if not ok:
                raise BagError(f"{where}: message {i}: fast decoder disagrees with rosbags")
    return batch


def decode_float64(payloads: Sequence[bytes], timestamps_ns: Sequence[int] | np.ndarray | None = None,
                   *, where: str = "Float64", typestore: Any = None) -> Float64Batch:
    """Decode std_msgs/Float64 CDR payloads."""
    ts = _receive_times(timestamps_ns, len(payloads))
    if not payloads:
        return Float64Batch(ts, np.empty(0))
    _, out, firsts = _decode_batch(payloads, _parse_float64, where)
    batch = Float64Batch(ts, out["data"][:, 0])
    if typestore is not None:
        for i in firsts:
            if not _same(_reference(typestore, payloads[i], FLOAT64, where, i).data, batch.value[i]):
                raise BagError(f"{where}: message {i}: fast decoder disagrees with rosbags")
    return batch


def frame_series(batch: MultiArrayBatch, expected: Sequence[str] | None = None,
                 where: str = "frames") -> FrameSeries:
    """Label a :class:`MultiArrayBatch` of frames with :func:`.frames.unpack`'s layout rules."""
    if len(batch) == 0:
        return FrameSeries(batch.timestamps_ns, (), 0, np.empty((0, 0)))
    off = batch.data_offset  # values before the block (MultiArrayLayout.data_offset): skipped
    try:
        block = frames_layout.unpack([tuple(d) for d in batch.dims], batch.data[0, off:],
                                     tuple(expected) if expected else None, where=where)
    except frames_layout.FrameError as exc:
        raise BagError(str(exc)) from None
    c, n = block.data.shape
    vals = batch.data[:, off:]
    if block.sample_major:
        data = vals.reshape(len(batch), n, c).transpose(2, 0, 1).reshape(c, len(batch) * n)
    else:
        data = vals.reshape(len(batch), c, n).transpose(1, 0, 2).reshape(c, len(batch) * n)
    return FrameSeries(batch.timestamps_ns, block.labels, n, data)


def encode_float64_multiarray(dims: Sequence[tuple[str, int, int]], data: np.ndarray | Sequence[float],
                              data_offset: int = 0) -> bytes:
    """CDR (little endian) of a std_msgs/Float64MultiArray, e.g. from :func:`.frames.pack`.

    Equivalent to rosbags' serializer, but a few microseconds per frame."""
    parts = [b"\x00\x01\x00\x00", struct.pack("<I", len(dims))]
    pos = 4
    for label, size, stride in dims:
        raw = str(label).encode("utf-8") + b"\x00"
        pad = (-(pos + 4 + len(raw))) % 4
        parts.append(struct.pack("<I", len(raw)) + raw + b"\x00" * pad + struct.pack("<II", size, stride))
        pos += 4 + len(raw) + pad + 8
    arr = np.ascontiguousarray(data, dtype="<f8").reshape(-1)
    head = struct.pack("<II", int(data_offset), arr.size)
    pos += 8
    parts.append(head + b"\x00" * ((-pos) % 8 if arr.size else 0))
    parts.append(arr.tobytes())
    return b"".join(parts)


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


class _ChunkFlushingMcapWriter(McapWriter):
    """rosbags' MCAP storage writer, handing every closed chunk to the OS at once, and able to
    close the pending chunk on request (so a hard kill loses at most the open chunk)."""

    def close_chunk(self) -> None:
        super().close_chunk()
        self.bio.flush()

    def flush_pending(self) -> bool:
        """Close the open chunk if it holds messages; True if a chunk was written."""
        if self.chunk.msgs:
            self.close_chunk()
            return True
        self.bio.flush()
        return False


    def write_many(self, connection: Any, timestamps: Sequence[int], payloads: Sequence[bytes]) -> None:
        """Write many messages of one channel: the same bytes as one :meth:`write` per message
        (same records, same 1 MiB chunk boundaries, same message index), without the ~40 us of
        per-message overhead (a BytesIO and five small writes per record).

        MCAP message record: opcode 0x05, uint64 length, then channel id (uint16), sequence
        (uint32, 0 as rosbags writes it), log time and publish time (uint64 ns), the data."""
        cid = connection.id
        limit = 2 ** 20  # rosbags closes a chunk once it is larger than this after a write
        head = _MCAP_MESSAGE_HEAD
        k, n = 0, len(timestamps)
        while k < n:
            chunk = self.chunk
            bio = chunk.bio
            index = chunk.msgs[cid]
            pos = bio.tell()
            parts: list[bytes] = []
            k0 = k
            while k < n:
                ts = timestamps[k]
                data = payloads[k]
                index.append((ts, pos))
                parts.append(head.pack(0x05, 22 + len(data), cid, 0, ts, ts))
                parts.append(data)
                pos += 31 + len(data)
                k += 1
                if pos > limit:
                    break
            bio.write(b"".join(parts))
            seg = timestamps[k0:k]
            lo, hi = min(seg), max(seg)
            self.message_start_time = min(lo, self.message_start_time)
            self.message_end_time = max(hi, self.message_end_time)
            chunk.message_start_time = min(lo, chunk.message_start_time)
            chunk.message_end_time = max(hi, chunk.message_end_time)
            self.channel_stats[cid] += k - k0
            if pos > limit:
                self.close_chunk()

    def pending_messages(self) -> int:
        """Messages in the open chunk (not yet handed to the OS)."""
        return sum(len(v) for v in self.chunk.msgs.values())


_MCAP_MESSAGE_HEAD = struct.Struct("<BQHIQQ")


class _LibyamlSafeDump:
    """Stands in for ruamel's ``YAML(typ="safe")`` while rosbags' ``Writer.close`` writes the
    metadata: the same mapping, emitted by PyYAML's libyaml emitter.  ruamel's pure-Python
    emitter took ~35 ms a bag for our custom_data (rig and truth configs as JSON text) -- half
    of what a campaign test costs beside its simulation."""

    sort_keys = False

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.default_flow_style = False

    def dump(self, data: Any, stream: Any) -> None:
        stream.write(yaml.dump(data, Dumper=_YAML_DUMPER, default_flow_style=False, sort_keys=self.sort_keys,
                               allow_unicode=True, width=1 << 30))


class _LibyamlSortedDump(_LibyamlSafeDump):
    """The same for a topic's offered QoS profiles, which rosbags' ``add_connection`` dumps with
    ruamel (~4 ms a bag, more than the bag's other set-up): keys sorted, as ruamel writes them,
    so the MCAP channel records and metadata are byte for byte what ruamel gives."""

    sort_keys = True


_YAML_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


@contextmanager
def _rosbags_yaml(stand_in: type) -> Iterator[None]:
    """Let rosbags' writer emit its YAML through ``stand_in`` (a libyaml emitter) meanwhile."""
    import rosbags.rosbag2.writer as rosbags_writer

    saved = rosbags_writer.YAML
    rosbags_writer.YAML = stand_in  # type: ignore[misc,assignment]
    try:
        yield
    finally:
        rosbags_writer.YAML = saved


class _RosbagsWriter(Writer):
    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _ChunkFlushingMcapWriter}

    def add_connection(self, *args: Any, **kwargs: Any) -> Any:
        with _rosbags_yaml(_LibyamlSortedDump):
            return super().add_connection(*args, **kwargs)

    def close(self) -> None:
        with _rosbags_yaml(_LibyamlSafeDump):
            super().close()

    def write_many(self, connection: Any, timestamps: Sequence[int], payloads: Sequence[bytes]) -> None:
        """rosbags' ``Writer.write`` for many messages of one connection (storage compression only)."""
        if not self.storage:
            raise WriterError("Bag was not opened.")
        if connection not in self.connections:
            raise WriterError(f"Tried to write to unknown connection {connection!r}.")
        if not timestamps:
            return
        if self.compression_mode == CompressionMode.MESSAGE or not isinstance(self.storage, _ChunkFlushingMcapWriter):
            for ts, data in zip(timestamps, payloads, strict=True):
                self.write(connection, ts, data)
            return
        self.storage.write_many(connection, timestamps, payloads)
        self.counts[connection.id] += len(timestamps)
        self.min_timestamp = min(min(timestamps), self.min_timestamp)
        self.max_timestamp = max(max(timestamps), self.max_timestamp)


def _fsync_path(path: Path, directory: bool = False) -> None:
    with suppress(OSError):
        fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if directory and hasattr(os, "O_DIRECTORY") else 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _atomic_json(path: Path, data: Mapping[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True), encoding="utf-8")
    os.replace(tmp, path)


def preload_writer() -> None:
    """Import what :class:`BagWriter` needs now: rosbags' Jazzy typestore generates ~190 message
    dataclasses on first use (~0.4 s), which forked campaign workers then inherit instead of each
    paying for it."""
    get_typestore(Stores.ROS2_JAZZY)


class BagWriter:
    """Write a rosbag2 bag: metadata version 9, MCAP storage, zstd chunk compression.

    ``BagWriter(path, custom_data)`` creates ``path.partial/`` at once (failing if ``path`` or
    ``path.partial`` exists: never overwrites, never joins another recording) and the bag inside
    it; :meth:`close` renames the finished bag to ``path``.  Usable as a context manager (the
    bag is closed, i.e. kept, also when the block raises).  ``close`` is also registered to run
    at interpreter exit.  Thread-safe: topics may be written from several threads.

    Args:
        path: target bag directory (must not exist).
        custom_data: test metadata for the bag's ``custom_data`` (str -> str, e.g. YAML/JSON text
            of the rig and truth configuration).
        compression: ``"zstd"`` (MCAP chunk compression) or ``"none"``/``None``.
        flush_interval_s: longest time [s] a written message waits in the open chunk before the
            chunk is closed and handed to the OS (bounds the loss on a hard kill).
        fsync_on_close: fsync the files and directories before and after the rename.
        work_suffix: ``.partial`` (recordings) or ``.recovering`` (what :func:`recover_bag` uses,
            so that it can write to the target of the ``.partial`` it reads).
    """

    def __init__(self, path: str | os.PathLike[str], custom_data: Mapping[str, str] | None = None,
                 compression: str | None = "zstd", *, flush_interval_s: float = 1.0,
                 fsync_on_close: bool = True, work_suffix: str = PARTIAL_SUFFIX) -> None:
        self.path = Path(path).absolute()
        if work_suffix not in WORK_SUFFIXES:
            raise BagError(f"{self.path}: work_suffix must be one of {', '.join(WORK_SUFFIXES)}")
        self.partial_path = self.path.with_name(self.path.name + work_suffix)
        if compression not in ("zstd", "none", None):
            raise BagError(f"{self.path}: compression must be 'zstd' or 'none', not {compression!r}")
        if flush_interval_s <= 0:
            raise BagError(f"{self.path}: flush_interval_s must be > 0")
        self._custom: dict[str, str] = {}
        for key, value in (custom_data or {}).items():
            self._check_custom(key, value)
            self._custom[key] = value
        if self.path.exists() or self.path.is_symlink():
            raise BagError(f"{self.path}: exists already; a bag is never overwritten")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            os.mkdir(self.partial_path)
        except FileExistsError:
            raise BagError(f"{self.partial_path}: exists: another recording is running or one was "
                           "interrupted (read it with read_bag, recover_bag, or remove it)") from None
        except OSError as exc:
            raise BagError(f"{self.partial_path}: cannot create: {exc.strerror}") from None
        self._inner = self.partial_path / self.path.name
        self._flush_interval_s = float(flush_interval_s)
        self._fsync = fsync_on_close
        self._lock = threading.Lock()
        self._busy: set[int] = set()
        self._close_pending = False
        self._pending_signal: tuple[int, FrameType | None] | None = None
        self._prev_handlers: dict[int, Any] = {}
        self._closed = False
        self._conns: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self.message_count = 0
        #: messages known to be in closed chunks handed to the OS (survive a hard kill)
        self.flushed_message_count = 0
        self._last_flush = time.monotonic()
        try:
            self._write_recording_file()
            self._writer = _RosbagsWriter(self._inner, version=9, storage_plugin=StoragePlugin.MCAP)
            if compression == "zstd":
                self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            self._writer.open()
        except (OSError, WriterError) as exc:
            raise BagError(f"{self.partial_path}: cannot start the bag: {_one_line(exc)}") from None
        atexit.register(self._close_at_exit)

    # -- metadata --------------------------------------------------------------------------
    @staticmethod
    def _check_custom(key: object, value: object) -> None:
        if not isinstance(key, str) or not isinstance(value, str):
            raise BagError(f"custom_data needs str keys and str values (YAML/JSON text), got "
                           f"{type(key).__name__} -> {type(value).__name__} for {key!r}")

    def _write_recording_file(self) -> None:
        _atomic_json(self.partial_path / RECORDING_FILE, {
            "target": str(self.path), "custom_data": self._custom, "pid": os.getpid(),
            "started_unix_s": time.time(), "topics": self._types})

    def set_custom_data(self, key: str, value: str) -> None:
        """Add or replace one custom_data entry (written at close; also kept for recovery)."""
        self._check_custom(key, value)
        with self._lock:
            self._ensure_open()
            self._custom[key] = value
            with suppress(OSError):
                self._write_recording_file()

    @property
    def custom_data(self) -> dict[str, str]:
        """A copy of the custom_data the bag will carry."""
        return dict(self._custom)

    @property
    def closed(self) -> bool:
        """True once the bag is complete at :attr:`path`."""
        return self._closed

    def _ensure_open(self) -> None:
        if self._closed:
            raise BagError(f"{self.path}: bag writer is closed")

    # -- topics and messages ---------------------------------------------------------------
    def add_topic(self, name: str, msgtype: str, qos: QosSpec = "reliable", *,
                  msgdef: str | None = None) -> None:
        """Declare a topic.  ``qos`` as for :func:`qos_profiles`; ``msgdef`` (ros2msg text)
        registers a type that is not in ROS 2 Jazzy."""
        profiles = qos_profiles(qos)
        with self._lock:
            self._ensure_open()
            if name in self._conns:
                raise BagError(f"{self.path}: topic {name} added twice")
            if msgdef is not None and msgtype not in self._typestore.fielddefs:
                try:
                    self._typestore.register(get_types_from_msg(msgdef, msgtype))
                except Exception as exc:  # noqa: BLE001
                    raise BagError(f"{self.path}: message definition of {msgtype}: {_one_line(exc)}") from None
            if msgtype not in self._typestore.fielddefs:
                raise BagError(f"{self.path}: unknown message type {msgtype} (not in ROS 2 Jazzy; pass msgdef)")
            try:
                self._conns[name] = self._writer.add_connection(
                    name, msgtype, typestore=self._typestore, offered_qos_profiles=profiles)
            except WriterError as exc:
                raise BagError(f"{self.path}: {_one_line(exc)}") from None
            self._types[name] = msgtype
            with suppress(OSError):
                self._write_recording_file()

    @property
    def topics(self) -> dict[str, str]:
        """Declared topics and their types."""
        return dict(self._types)

    def write(self, topic: str, timestamp_ns: int, msg: bytes | bytearray | memoryview | Any) -> None:
        """Write one message: CDR bytes (e.g. from :func:`encode_float64_multiarray` or
        rclpy's ``serialize_message``) or a rosbags message object of the topic's type.
        ``timestamp_ns`` is the receive time [ns since epoch]."""
        def checked_stamps() -> list[int]:
            if not isinstance(timestamp_ns, (int, np.integer)) or not 0 <= timestamp_ns <= _MAX_INT64:
                raise BagError(f"{self.path}: {topic}: timestamp_ns must be an int in [0, 2^63), "
                               f"got {timestamp_ns!r}")
            return [int(timestamp_ns)]

        self._write_locked_batch(topic, checked_stamps, [msg])

    def write_many(self, topic: str, timestamps_ns: Sequence[int], payloads: Sequence[bytes]) -> None:
        """Write many CDR messages of one topic at once (a campaign writes its frames this way):
        the bag is byte for byte what one :meth:`write` per message gives, at a fraction of the
        cost.  ``timestamps_ns`` [ns since epoch] and ``payloads`` (CDR bytes) pair up."""
        ts = [int(t) for t in timestamps_ns]
        if len(ts) != len(payloads):
            raise BagError(f"{self.path}: {topic}: {len(ts)} timestamps for {len(payloads)} payloads")

        def checked_stamps() -> list[int]:
            if ts and (min(ts) < 0 or max(ts) > _MAX_INT64):
                raise BagError(f"{self.path}: {topic}: timestamp_ns must be an int in [0, 2^63)")
            return ts

        self._write_locked_batch(topic, checked_stamps, payloads)

    def _cdr(self, topic: str, conn: Any, msg: bytes | bytearray | memoryview | Any) -> bytes:
        """A message's CDR bytes: checked as given, or serialised from a rosbags message object."""
        if isinstance(msg, (bytes, bytearray, memoryview)):
            data = bytes(msg)
            if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
                raise BagError(f"{self.path}: {topic}: payload is not CDR (bad encapsulation header)")
            return data
        msgtype = getattr(msg, "__msgtype__", None)
        if msgtype != conn.msgtype:
            raise BagError(f"{self.path}: {topic} takes {conn.msgtype}, got {msgtype or type(msg).__name__}")
        return bytes(self._typestore.serialize_cdr(msg, conn.msgtype))

    def _write_locked_batch(self, topic: str, stamps: Callable[[], list[int]], msgs: Sequence[Any]) -> None:
        """The one write path: under the lock, the topic's connection, the payloads, the time
        stamps (checked in that order), then rosbags, the count and the flush bookkeeping."""
        ident = threading.get_ident()
        self._busy.add(ident)
        try:
            with self._lock:
                self._ensure_open()
                conn = self._conns.get(topic)
                if conn is None:
                    raise BagError(f"{self.path}: topic {topic} was not added (add_topic first)")
                data = [self._cdr(topic, conn, m) for m in msgs]
                ts = stamps()
                try:
                    self._writer.write_many(conn, ts, data)
                except (OSError, WriterError) as exc:
                    raise BagError(f"{self.path}: write failed: {_one_line(exc)}") from None
                self.message_count += len(ts)
                storage = self._writer.storage
                if time.monotonic() - self._last_flush >= self._flush_interval_s:
                    self._flush_locked()
                elif isinstance(storage, _ChunkFlushingMcapWriter):
                    # rosbags closes a chunk once it passes 1 MiB: what is not pending is with the OS
                    self.flushed_message_count = self.message_count - storage.pending_messages()
        finally:
            self._busy.discard(ident)
        self._run_pending()

    def _flush_locked(self) -> None:
        storage = self._writer.storage
        if isinstance(storage, _ChunkFlushingMcapWriter):
            storage.flush_pending()
            self.flushed_message_count = self.message_count
        self._last_flush = time.monotonic()

    def flush(self) -> None:
        """Close the open MCAP chunk and hand it to the OS (it then survives a hard kill)."""
        ident = threading.get_ident()
        if ident in self._busy:
            return
        self._busy.add(ident)
        try:
            with self._lock:
                if not self._closed:
                    self._flush_locked()
        finally:
            self._busy.discard(ident)
        self._run_pending()

    # -- closing ---------------------------------------------------------------------------
    def close(self) -> Path | None:
        """Finish the bag and rename it to :attr:`path`; returns the path.

        Idempotent.  Safe from a signal handler: if the signal interrupted a :meth:`write` (or
        ``close``) of this thread, closing is deferred until that call returns, and ``None`` is
        returned meanwhile.  Raises BagError if the target appeared in the meantime (the
        finished bag then stays in :attr:`partial_path`)."""
        if self._closed:
            return self.path
        ident = threading.get_ident()
        if ident in self._busy:
            self._close_pending = True
            return None
        self._busy.add(ident)
        try:
            with self._lock:
                if not self._closed:
                    self._finish()
        finally:
            self._busy.discard(ident)
        self._run_pending()
        return self.path

    def _finish(self) -> None:
        try:
            self._writer.custom_data = {}
            for key, value in self._custom.items():
                self._writer.set_custom_data(key, value)
            self._writer.close()
        except (OSError, WriterError, AssertionError) as exc:
            raise BagError(f"{self._inner}: finishing the bag failed: {_one_line(exc)}") from None
        self.flushed_message_count = self.message_count
        if self._fsync:
            for f in self._inner.iterdir():
                _fsync_path(f)
            _fsync_path(self._inner, directory=True)
        if self.path.exists():
            raise BagError(f"{self.path}: appeared while recording; the finished bag is kept in {self._inner}")
        try:
            os.rename(self._inner, self.path)
        except OSError as exc:
            raise BagError(f"{self.path}: cannot move the finished bag from {self._inner}: {exc.strerror}") from None
        self._closed = True
        with suppress(OSError):
            (self.partial_path / RECORDING_FILE).unlink()
            self.partial_path.rmdir()
        if self._fsync:
            _fsync_path(self.path.parent, directory=True)
        with suppress(Exception):
            atexit.unregister(self._close_at_exit)

    def abort(self) -> None:
        """Discard the recording: stop writing and delete :attr:`partial_path`."""
        import shutil

        with self._lock:
            if self._closed:
                return
            self._closed = True
            with suppress(Exception):
                self._writer.abort()
            shutil.rmtree(self.partial_path, ignore_errors=True)
        with suppress(Exception):
            atexit.unregister(self._close_at_exit)

    def _close_at_exit(self) -> None:
        with suppress(Exception):
            self.close()

    def _run_pending(self) -> None:
        """After a write/close returns: perform a close (and signal exit) deferred by a handler."""
        if self._close_pending and threading.get_ident() not in self._busy:
            self._close_pending = False
            self.close()
        if self._pending_signal is not None and self._closed and threading.get_ident() not in self._busy:
            signum, frame = self._pending_signal
            self._pending_signal = None
            self._chain_signal(signum, frame)

    def close_on_signals(self, signals: Iterable[int] = (signal.SIGTERM, signal.SIGINT)) -> None:
        """Install handlers that close the bag on these signals, then behave as before: call
        the previous Python handler, or exit with status 128 + signal number when it was the
        default.  Must be called from the main thread (Python's rule for signal handlers)."""
        for signum in signals:
            try:
                self._prev_handlers[signum] = signal.signal(signum, self._on_signal)
            except ValueError as exc:  # not the main thread
                raise BagError(f"{self.path}: close_on_signals: {exc}") from None

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        closed = self.close()
        if closed is None:  # interrupted our own write/close: finish there, then exit
            self._pending_signal = (signum, frame)
            return
        self._chain_signal(signum, frame)

    def _chain_signal(self, signum: int, frame: FrameType | None) -> None:
        prev = self._prev_handlers.get(signum, signal.SIG_DFL)
        if callable(prev):
            prev(signum, frame)
        elif prev == signal.SIG_IGN:
            return
        else:
            raise SystemExit(128 + signum)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"BagWriter({str(self.path)!r}, {state}, {self.message_count} messages)"


def recover_bag(source: str | os.PathLike[str], target: str | os.PathLike[str] | None = None, *,
                remove_partial: bool = False) -> Path:
    """Turn an interrupted recording (``NAME.partial``) into a complete bag.

    Every message in the complete MCAP chunks is copied, with its topics, QoS and the
    recording's custom_data (plus ``recovered_from``), into ``target`` (default: the path the
    recorder was writing to).  The partial directory is removed only with ``remove_partial``.
    """
    src = Path(source)
    contents = read_bag(src)
    if target is None:
        rec = _read_recording_file(src if src.name.endswith(WORK_SUFFIXES) else src.parent)
        if not rec.get("target"):
            raise BagError(f"{src}: no recorded target path; pass target=")
        target = rec["target"]
    custom = dict(contents.custom_data)
    custom["recovered_from"] = str(src)
    with contents:
        out = BagWriter(target, custom, work_suffix=RECOVERING_SUFFIX)
        try:
            for info in contents.topics.values():
                msgdef = info.msgdef if info.msgdef_format == "ros2msg" else None
                out.add_topic(info.name, info.msgtype, qos=list(info.offered_qos) or None, msgdef=msgdef)
            for m in contents.messages():
                out.write(m.topic, m.timestamp_ns, m.data)
        except BaseException:
            out.abort()
            raise
        out.close()
    if remove_partial and src.name.endswith(WORK_SUFFIXES):
        import shutil

        shutil.rmtree(src)
    return out.path


_DECODERS: dict[str, Callable[..., Any]] = {
    FLOAT64_MULTIARRAY: decode_float64_multiarray, JOINT_STATE: decode_joint_state,
    FLUID_PRESSURE: decode_fluid_pressure, FLOAT64: decode_float64,
}

__all__ = [
    "FLOAT64", "FLOAT64_MULTIARRAY", "FLUID_PRESSURE", "JOINT_STATE", "BagContents", "BagError",
    "BagMessage", "BagWriter", "Float64Batch", "FluidPressureBatch", "FrameSeries", "JointStateBatch",
    "MultiArrayBatch", "TopicInfo", "decode_float64", "decode_float64_multiarray", "decode_fluid_pressure",
    "decode_joint_state", "encode_float64_multiarray", "frame_series", "qos_profiles", "qos_summary",
    "read_bag", "recover_bag",
]
