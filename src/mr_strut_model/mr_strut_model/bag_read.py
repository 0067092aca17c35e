"""Reading rosbag2 bags, without ROS: the bag layouts, ``metadata.yaml`` and the topic table.

:func:`read_bag` accepts

* a bag directory with ``metadata.yaml`` (rosbag2 metadata versions 4-9, storage ``sqlite3`` or
  ``mcap``, split over several files, ``file`` or ``message`` zstd compression),
* a directory of storage files without ``metadata.yaml`` (e.g. rosbag2's reindex test bags, or
  the ``NAME.partial`` directory a killed recorder leaves behind): topics and counts are rebuilt
  from the storage files,
* a bare ``.mcap`` or ``.db3`` file.

Messages are always read from the storage files themselves (:mod:`.bag_storage`), file by file,
and merged by timestamp.  rosbags' ``DirectoryReader`` is not used: it pairs the topics of
``metadata.yaml`` with the storage's connections by comparing the full offered QoS, and for real
bags whose metadata QoS differs from the storage's (the fixtures ``talker``, ``convert_a``,
sqlite3 ``convert_b``, ``empty_bag``) it silently yields no messages.  :func:`read_bag` reports
such a mismatch in :attr:`BagContents.notes` and reads the messages regardless.

Types for deserialization come from :mod:`.bag_typestore`; the numpy decoders from :mod:`.cdr`.
Only CDR serialization is accepted: any other ``serialization_format`` raises :class:`BagError`.
"""

from __future__ import annotations

import heapq
import os
import re
import sys
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import ExitStack, suppress
from pathlib import Path, PurePath
from typing import Any, NamedTuple

import numpy as np
import yaml
from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from .bag_common import (
    FLOAT64,
    FLOAT64_MULTIARRAY,
    FLUID_PRESSURE,
    JOINT_STATE,
    METADATA_FILE,
    NS_PER_S,
    RECORDING_FILE,
    STORAGE_SUFFIXES,
    SUPPORTED_VERSIONS,
    WORK_SUFFIXES,
    BagError,
    BagMessage,
    Connection,
    StorageFile,
    TopicInfo,
    one_line,
    qos_diff,
    read_recording_file,
)
from .bag_storage import index_storage_file, iter_storage_file
from .bag_typestore import build_typestore
from .cdr import (
    DECODERS,
    Float64Batch,
    FluidPressureBatch,
    FrameSeries,
    JointStateBatch,
    MultiArrayBatch,
    frame_series,
)

if sys.version_info >= (3, 14):  # pragma: no cover
    from compression import zstd
else:
    from backports import zstd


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
        raise BagError(f"{meta_path}: cannot read metadata: {one_line(exc)}") from None
    if not text.strip():
        raise BagError(f"{meta_path}: metadata file is empty")
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or one_line(exc)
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
        raise BagError(f"{meta_path}: malformed metadata: {one_line(exc)}") from None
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
                 files: list[StorageFile], topics: dict[str, TopicInfo], custom_data: dict[str, str],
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
        return self.duration_ns / NS_PER_S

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

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[BagMessage]:
        """Serialized messages in receive-time order, optionally only ``topics`` and
        ``start_ns <= t < stop_ns``."""
        wanted = None
        if topics is not None:
            wanted = {topics} if isinstance(topics, str) else set(topics)
            for t in wanted:
                self._topic(t)
        decompress = self.compression_mode == "message"
        iters = [iter_storage_file(sf, wanted, start_ns, stop_ns, decompress) for sf in self._files]
        try:
            if len(iters) == 1:
                yield from iters[0]
            else:
                yield from heapq.merge(*iters, key=lambda m: m.timestamp_ns)
        except (ReaderError, OSError) as exc:
            raise BagError(f"{self.path}: reading messages failed: {one_line(exc)}") from None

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
            self._typestore = build_typestore(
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
        raise BagError(f"{self.path}: cannot deserialize a {msgtype}: {one_line(error)}") from None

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
            wanted = [t.name for t in self.topics.values() if t.msgtype in DECODERS and t.count]
        else:
            wanted = [topics] if isinstance(topics, str) else list(topics)
            for t in wanted:
                if self._topic(t).msgtype not in DECODERS:
                    raise BagError(f"{self.path}: no array decoder for {t} ({self.topics[t].msgtype}); "
                                   "use decoded()")
        raw = self.raw_many(wanted)
        return {t: self._decode(t, *raw[t]) for t in wanted}

    def _decode(self, topic: str, stamps: np.ndarray, payloads: list[bytes]) -> Any:
        decoder = DECODERS[self.topics[topic].msgtype]
        return decoder(payloads, stamps, where=f"{self.path} {topic}", typestore=self.typestore)



def _storage_of(files: Sequence[StorageFile]) -> str:
    kinds = sorted({f.storage for f in files})
    return kinds[0] if len(kinds) == 1 else "+".join(kinds)


def _merge_topics(files: Sequence[StorageFile], meta_topics: list[dict[str, Any]] | None,
                  notes: list[str]) -> dict[str, TopicInfo]:
    """Topic table: the storage's connections, reconciled with metadata.yaml where present."""
    stored: dict[str, list[Connection]] = {}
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
                qos_mismatch[name] = (qos_diff(qos, first.qos) if first.qos and qos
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
    sf = index_storage_file(p, p, notes, stack)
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
    files: list[StorageFile] = []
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
                raise BagError(f"{fp}: cannot decompress (zstd): {one_line(exc)}") from None
        files.append(index_storage_file(read_path, fp, notes, stack))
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
        rec = read_recording_file(p)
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
    files = [index_storage_file(fp, fp, notes, stack) for fp in storage_paths]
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


def _natural_key(path: Path) -> list[Any]:
    """Sort key putting ``bag_2.mcap`` before ``bag_10.mcap`` (rosbag2 numbers split files)."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


__all__ = ["BagContents", "read_bag"]
