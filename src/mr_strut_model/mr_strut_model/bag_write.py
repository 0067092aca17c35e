"""Writing crash-tolerant rosbag2 bags (ROS 2 Jazzy conventions, metadata version 9).

:class:`BagWriter` records MCAP storage with zstd chunk compression through
:class:`.mcap_write.McapFileWriter`, and writes ``metadata.yaml`` itself with PyYAML (libyaml
when present) once the MCAP file is finished.  Message definitions and type hashes come from
rosbags' public typestore (``generate_msgdef``, ``hash_rihs01``); the records are what rosbags'
own ``Writer`` gives for the same bag, so rosbags, the ``mcap`` tools and ``ros2 bag`` read it.
The bag is built in ``NAME.partial/NAME`` beside the target and renamed to ``NAME`` when it is
closed, so the target path only ever holds a complete bag.  Crash behaviour:

* ``close()`` (directly, from ``with``, at interpreter exit, or from the SIGTERM/SIGINT handler
  that :meth:`BagWriter.close_on_signals` installs) finishes the MCAP summary, writes
  ``metadata.yaml``, fsyncs and renames: a complete bag.
* A hard kill (SIGKILL, OOM, power cut) leaves ``NAME.partial``: an MCAP file without footer
  whose complete chunks are on disk, plus ``recording.json`` with the custom_data.  Chunks are
  closed and handed to the OS at least every ``flush_interval_s`` (default 1 s) and at 1 MiB, so
  at most that much data is lost.  ``read_bag(NAME.partial)`` reads what survived and
  :func:`.bag_recover.recover_bag` turns it into a complete bag.
"""

from __future__ import annotations

import atexit
import json
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import suppress
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
import yaml
from rosbags.interfaces import Qos
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from .bag_common import (
    MAX_INT64,
    METADATA_FILE,
    PARTIAL_SUFFIX,
    RECORDING_FILE,
    WORK_SUFFIXES,
    BagError,
    QosSpec,
    one_line,
    qos_profiles,
)
from .mcap_write import McapFileWriter

#: what metadata.yaml's ros_distro names: the message definitions written are ROS 2 Jazzy's
ROS_DISTRO = "jazzy"

# libyaml's emitter when PyYAML has it: ruamel's pure-Python one (rosbags' choice) took ~35 ms
# a bag for our custom_data (rig and truth configs as JSON text), half of what a campaign test
# costs beside its simulation.  Safe dumper: only plain data reaches the file.
_YAML_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def _yaml_text(data: Any, *, sort_keys: bool = False) -> str:
    """Block-style YAML of plain data, long strings kept on one line (rosbag2's layout)."""
    return yaml.dump(data, Dumper=_YAML_DUMPER, default_flow_style=False, sort_keys=sort_keys,
                     allow_unicode=True, width=1 << 30)


def _qos_dicts(profiles: Sequence[Qos]) -> list[dict[str, Any]]:
    """Offered QoS as rosbag2 version 9 writes it: policy names in lower case, durations as
    sec/nsec (the channel metadata holds the same list as YAML text, keys sorted)."""
    def duration(t: Any) -> dict[str, int]:
        return {"sec": int(t.sec), "nsec": int(t.nsec)}

    return [{"history": q.history.name.lower(), "depth": int(q.depth),
             "reliability": q.reliability.name.lower(), "durability": q.durability.name.lower(),
             "deadline": duration(q.deadline), "lifespan": duration(q.lifespan),
             "liveliness": q.liveliness.name.lower(),
             "liveliness_lease_duration": duration(q.liveliness_lease_duration),
             "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions)}
            for q in profiles]


@lru_cache(maxsize=64)
def _qos_text(profiles: tuple[Qos, ...]) -> str:
    """The offered QoS as the MCAP channel metadata holds it: YAML text, keys sorted (what
    rosbag2 and rosbags write).  Cached: a campaign declares the same few profiles in every bag,
    and PyYAML's representer costs ~2 ms a dump."""
    return _yaml_text(_qos_dicts(profiles), sort_keys=True).strip()


@lru_cache(maxsize=1)
def _library() -> str:
    """The MCAP header's library field: this package and its version."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"mr_strut_model-{version('mr_strut_model')}"
    except PackageNotFoundError:  # run from a source tree
        return "mr_strut_model"


@dataclass
class _Topic:
    """A declared topic: MCAP channel id, type, offered QoS (rosbag2 v9 dicts), RIHS01 type
    hash, and the messages written so far."""

    cid: int
    name: str
    msgtype: str
    qos: list[dict[str, Any]]
    type_hash: str
    count: int = 0


def _fsync_path(path: Path, directory: bool = False) -> None:
    with suppress(OSError):
        fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if directory and hasattr(os, "O_DIRECTORY") else 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _atomic_text(path: Path, text: str) -> None:
    """Replace ``path`` by ``text`` in one step (a reader never sees half a file)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _atomic_json(path: Path, data: Mapping[str, Any]) -> None:
    _atomic_text(path, json.dumps(data, indent=1, sort_keys=True))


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
        self._conns: dict[str, _Topic] = {}
        self._types: dict[str, str] = {}
        self._schemas: dict[str, int] = {}  # message type -> MCAP schema id
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self.message_count = 0
        #: messages known to be in closed chunks handed to the OS (survive a hard kill)
        self.flushed_message_count = 0
        self._last_flush = time.monotonic()
        self._min_ns = MAX_INT64  # earliest / latest receive time written [ns since epoch]
        self._max_ns = 0
        try:
            self._write_recording_file()
            self._inner.mkdir(mode=0o755)
            self._mcap = McapFileWriter(self._inner / f"{self.path.name}.mcap", _library(),
                                        compression="zstd" if compression == "zstd" else "")
        except OSError as exc:
            raise BagError(f"{self.partial_path}: cannot start the bag: {one_line(exc)}") from None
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
                    raise BagError(f"{self.path}: message definition of {msgtype}: {one_line(exc)}") from None
            if msgtype not in self._typestore.fielddefs:
                raise BagError(f"{self.path}: unknown message type {msgtype} (not in ROS 2 Jazzy; pass msgdef)")
            try:
                if msgtype not in self._schemas:
                    text, _ = self._typestore.generate_msgdef(msgtype, ros_version=2)
                    # rosbag2's convention: a definition that starts with an IDL separator is IDL
                    fmt = "ros2idl" if text.startswith("=" * 80 + "\nIDL: ") else "ros2msg"
                    self._schemas[msgtype] = self._mcap.add_schema(msgtype, fmt, text.encode("utf-8"))
                cid = self._mcap.add_channel(name, "cdr", self._schemas[msgtype],
                                             {"offered_qos_profiles": _qos_text(tuple(profiles))})
                self._conns[name] = _Topic(cid, name, msgtype, _qos_dicts(profiles),
                                           self._typestore.hash_rihs01(msgtype))
            except OSError as exc:
                raise BagError(f"{self.path}: {one_line(exc)}") from None
            except Exception as exc:  # noqa: BLE001 - rosbags' definition generator on a broken type
                raise BagError(f"{self.path}: message definition of {msgtype}: {one_line(exc)}") from None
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
            if not isinstance(timestamp_ns, (int, np.integer)) or not 0 <= timestamp_ns <= MAX_INT64:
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
            if ts and (min(ts) < 0 or max(ts) > MAX_INT64):
                raise BagError(f"{self.path}: {topic}: timestamp_ns must be an int in [0, 2^63)")
            return ts

        self._write_locked_batch(topic, checked_stamps, payloads)

    def _cdr(self, topic: str, conn: _Topic, msg: bytes | bytearray | memoryview | Any) -> bytes:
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
        stamps (checked in that order), then the MCAP file, the counts and the flush bookkeeping."""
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
                    self._mcap.write_messages(conn.cid, ts, data)
                except OSError as exc:
                    raise BagError(f"{self.path}: write failed: {one_line(exc)}") from None
                self.message_count += len(ts)
                conn.count += len(ts)
                if ts:
                    self._min_ns = min(self._min_ns, min(ts))
                    self._max_ns = max(self._max_ns, max(ts))
                if time.monotonic() - self._last_flush >= self._flush_interval_s:
                    self._flush_locked()
                else:
                    # a chunk is closed once it passes 1 MiB: what is not pending is with the OS
                    self.flushed_message_count = self.message_count - self._mcap.pending_messages
        finally:
            self._busy.discard(ident)
        self._run_pending()

    def _flush_locked(self) -> None:
        try:
            self._mcap.flush()
        except OSError as exc:
            raise BagError(f"{self.path}: write failed: {one_line(exc)}") from None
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

    def _metadata(self) -> dict[str, Any]:
        """``rosbag2_bagfile_information`` of the bag as it stands (rosbag2 version 9 layout)."""
        count = self.message_count
        start = self._min_ns  # rosbag2 writes int64 max for an empty bag, and so does this
        duration = max(0, self._max_ns - self._min_ns)
        file_name = self._mcap.path.name
        return {
            "version": 9,
            "storage_identifier": "mcap",
            "relative_file_paths": [file_name],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.msgtype, "serialization_format": "cdr",
                                    "offered_qos_profiles": t.qos, "type_description_hash": t.type_hash},
                 "message_count": t.count}
                for t in self._conns.values()],
            # chunk compression is inside the MCAP file: rosbag2 records no bag-level compression
            "compression_format": "",
            "compression_mode": "",
            "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": count}],
            "custom_data": dict(self._custom) or None,
            "ros_distro": ROS_DISTRO,
        }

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
        info = self._metadata()
        try:
            # rosbag2's MCAP storage carries the same information as metadata.yaml, so that a
            # bare .mcap file still knows its custom_data and version
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": _yaml_text(info).strip()})
            self._mcap.finish()
            _atomic_text(self._inner / METADATA_FILE, _yaml_text({"rosbag2_bagfile_information": info}))
        except OSError as exc:
            raise BagError(f"{self._inner}: finishing the bag failed: {one_line(exc)}") from None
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
                self._mcap.abort()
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


__all__ = ["ROS_DISTRO", "BagWriter", "preload_writer"]
