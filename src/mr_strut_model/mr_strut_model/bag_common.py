"""What the bag modules share: the error, the names of files, suffixes and message types, the
QoS presets, and the records describing a bag's topics and messages.

The bag code is split by job: :mod:`.cdr` decodes CDR payloads into numpy arrays,
:mod:`.bag_storage` indexes and walks one storage file, :mod:`.bag_read` opens whole bags,
:mod:`.mcap_write` and :mod:`.bag_write` record them, :mod:`.bag_recover` rescues an
interrupted recording; :mod:`.bagio` re-exports the public names of all of them.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from .io_csv import DataError

FLOAT64_MULTIARRAY = "std_msgs/msg/Float64MultiArray"
FLOAT64 = "std_msgs/msg/Float64"
JOINT_STATE = "sensor_msgs/msg/JointState"
FLUID_PRESSURE = "sensor_msgs/msg/FluidPressure"

PARTIAL_SUFFIX = ".partial"
RECOVERING_SUFFIX = ".recovering"
#: suffixes of the working directories BagWriter records into (then renames from)
WORK_SUFFIXES = (PARTIAL_SUFFIX, RECOVERING_SUFFIX)
#: what a BagWriter keeps beside the bag it is recording: target, custom_data, topics (JSON)
RECORDING_FILE = "recording.json"
METADATA_FILE = "metadata.yaml"
STORAGE_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}
SUPPORTED_VERSIONS = range(1, 10)
NS_PER_S = 1_000_000_000
MAX_INT64 = 2**63 - 1


class BagError(DataError):
    """A bag that cannot be read or written; the message is one line naming the file and the problem."""


def one_line(text: object) -> str:
    """Collapse an exception text (YAML and sqlite errors span lines) to one line."""
    return " ".join(str(text).split())


def read_recording_file(work_dir: Path) -> dict[str, Any]:
    """The ``recording.json`` a BagWriter keeps in its work directory; ``{}`` if it is missing
    or unreadable (a recorder killed while replacing it)."""
    try:
        data = json.loads((work_dir / RECORDING_FILE).read_text(encoding="utf-8"))
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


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


def qos_diff(a: Sequence[Qos], b: Sequence[Qos]) -> list[str]:
    """Names of the QoS fields in which two profile lists differ."""
    if len(a) != len(b):
        return ["number of profiles"]
    return sorted({name for qa, qb in zip(a, b) for name in Qos._fields
                   if getattr(qa, name) != getattr(qb, name)})


# --------------------------------------------------------------------------------------------
# Topics, messages and storage files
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
class Connection:
    """One channel (MCAP) or topic row (sqlite3) of a storage file, and its message count."""

    cid: int
    topic: str
    msgtype: str
    serialization_format: str
    qos: tuple[Qos, ...]
    msgdef_format: str
    msgdef: str
    digest: str
    count: int


class Chunk(NamedTuple):
    """One entry of a finished MCAP file's chunk index (offsets and lengths in bytes, times in
    ns since epoch)."""

    offset: int  # of the chunk record (opcode) in the file
    length: int  # of the whole record
    start_ns: int
    end_ns: int


@dataclass
class StorageFile:
    """One storage file and what its own index (or a scan) says it holds."""

    path: Path  # the file read (a decompressed temporary copy for file-compressed bags)
    origin: Path  # the file in the bag
    storage: str
    complete: bool  # False: MCAP without footer/summary, read by streaming
    connections: list[Connection]
    count: int
    start_ns: int | None
    last_ns: int | None
    rosbag2_metadata: dict[str, Any] | None = None
    chunks: tuple[Chunk, ...] = ()  # MCAP chunk index (empty: read through rosbags)
