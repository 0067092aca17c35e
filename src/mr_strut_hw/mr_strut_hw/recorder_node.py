"""``recorder_node``: chosen topics into a rosbag2 (version 9, MCAP, zstd chunks) bag.

Lossless at 10 kHz: subscriptions take the serialized CDR bytes (``raw=True``) straight into a
queue that a writer thread drains into :class:`mr_strut_model.bagio.BagWriter`; daq/frames
subscriptions keep 10 s of history.  The bag is finalised on SIGINT and SIGTERM.  The running
``sample_index`` of every frames topic is checked: gaps are counted, logged, shown in
``/diagnostics`` and written into the bag's custom_data (``sample_index_gaps``).  An existing bag
path is refused (exit 2), never overwritten.

Parameters: ``bag_path`` (required), ``topics`` (list; default the rig's topics),
``custom_data_json`` (JSON object of str -> str for custom_data), ``frames_topics``.
"""

from __future__ import annotations

import difflib
import json
import queue
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray

from mr_strut_model.bagio import BagError, BagWriter
from mr_strut_model.frames import FrameError, unpack
from mr_strut_model.node_common import (
    DEEP_QOS,
    DIAGNOSTICS_DEPTH,
    FRAMES_DEEP_QOS,
    NAMESPACE,
    SENSOR_QOS,
    Param,
    declare_parameters,
)

from .errors import HwConfigError
from .gaps import GapCounter
from .hw_node import run_node

DEFAULT_TOPICS = ["/strut/daq/frames", "/strut/joint_states", "/strut/pressure/fluid", "/strut/pressure/gas",
                  "/strut/current/command", "/strut/model/frames", "/strut/model/state", "/diagnostics"]
KNOWN_TYPES = {
    "daq/frames": "std_msgs/msg/Float64MultiArray", "model/frames": "std_msgs/msg/Float64MultiArray",
    "model/state": "std_msgs/msg/Float64MultiArray", "joint_states": "sensor_msgs/msg/JointState",
    "pressure/fluid": "sensor_msgs/msg/FluidPressure", "pressure/gas": "sensor_msgs/msg/FluidPressure",
    "current/command": "std_msgs/msg/Float64", "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "controller/status": "std_msgs/msg/Float64MultiArray",
    "/clock": "rosgraph_msgs/msg/Clock",
}
SENSOR_TOPICS = ("joint_states", "pressure/fluid", "pressure/gas")
PUBLISHERS_CHECK_S = 0.9  # a requested topic no one publishes is warned about within a second

PARAMETERS: dict[str, Param] = {
    "bag_path": Param("", "bag directory to create (must not exist; required)"),
    "topics": Param(list(DEFAULT_TOPICS), "topics to record (relative names are under /strut)"),
    "custom_data_json": Param("{}", "JSON object (str -> str) for the bag's custom_data"),
    "frames_topics": Param(["/strut/daq/frames"], "Float64MultiArray frame topics whose sample_index is checked "
                                                  "for gaps"),
}


def get_message(msgtype: str) -> Any:
    """The rclpy message class of 'pkg/msg/Type' (rosidl_runtime_py is not in the PyPI wheels)."""
    import importlib

    parts = msgtype.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise HwConfigError(f"message type '{msgtype}' is not of the form pkg/msg/Type")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError):
        raise HwConfigError(f"message type '{msgtype}' is not installed") from None


def valid_topic(name: str, param: str) -> str:
    """The full name of a requested topic (relative names under /strut); HwConfigError (one line)
    for a name that is no valid ROS topic name ('/strut/daq frames' would record nothing)."""
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_full_topic_name import validate_full_topic_name

    full = name if str(name).startswith("/") else f"{NAMESPACE}/{name}"
    try:
        validate_full_topic_name(full)
    except InvalidTopicNameException as exc:
        why = str(exc).splitlines()[0].split(":", 1)[-1].strip().rstrip(":")
        raise HwConfigError(f"parameter {param}: '{name}' is not a valid topic name ({why})") from None
    return full


def topic_type(topic: str) -> str | None:
    for suffix, t in KNOWN_TYPES.items():
        if topic == suffix or topic.endswith("/" + suffix.lstrip("/")):
            return t
    return None


def frame_indices(raw: bytes, where: str) -> Any:
    """sample_index of one serialized daq/frames message."""
    msg = deserialize_message(raw, Float64MultiArray)
    import numpy as np

    dims = [(d.label, int(d.size), int(d.stride)) for d in msg.layout.dim]
    return unpack(dims, np.frombuffer(msg.data, dtype=np.float64), ("sample_index",), where)["sample_index"]


class RecorderNode(Node):
    def __init__(self, **kwargs: Any):
        super().__init__("mr_strut_recorder", namespace=NAMESPACE, **kwargs)
        p = declare_parameters(self, PARAMETERS)
        self.bag_path = p["bag_path"]
        topics, custom, frames = p["topics"], p["custom_data_json"], p["frames_topics"]
        if not self.bag_path:
            raise HwConfigError("parameter bag_path: required (the bag directory to create)")
        try:
            custom_data = json.loads(custom)
        except json.JSONDecodeError as exc:
            raise HwConfigError(f"parameter custom_data_json: not JSON ({exc.msg})") from None
        if not isinstance(custom_data, dict) or not all(isinstance(v, str) for v in custom_data.values()):
            raise HwConfigError("parameter custom_data_json: must be a JSON object of string values")
        self.topics = [valid_topic(t, "topics") for t in topics]
        self.frames_topics = {valid_topic(t, "frames_topics") for t in frames}
        custom_data.setdefault("recorder", "mr_strut_hw.recorder_node")
        custom_data["recorded_topics"] = json.dumps(self.topics)
        self.writer = BagWriter(self.bag_path, custom_data)  # BagError if the path exists
        self.gaps = {t: GapCounter() for t in self.frames_topics if t in self.topics}
        self.counts = {t: 0 for t in self.topics}
        self._q: queue.SimpleQueue[tuple[str, int, bytes] | None] = queue.SimpleQueue()
        self._pending: dict[str, str] = {}
        self._subs: dict[str, Any] = {}
        for t in self.topics:
            mt = topic_type(t)
            if mt is None:
                self._pending[t] = ""
            else:
                self._subscribe(t, mt)
        self._writer_thread = threading.Thread(target=self._write_loop, name="bag-writer", daemon=True)
        self._writer_thread.start()
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_DEPTH)
        self.create_timer(1.0, self._diagnostics)
        if self._pending:
            self.create_timer(0.5, self._discover)
        self._unpublished: set[str] = set()   # warned: no one publishes it
        self._silent_warned = False
        self._published: set[str] = set()     # topics that have had a publisher
        self._publishers_timer = self.create_timer(PUBLISHERS_CHECK_S, self._check_publishers)
        self.write_errors = 0
        self.get_logger().info(f"running with: bag {self.writer.path}, topics {', '.join(self.topics)}; "
                               f"sample-index gaps counted on {', '.join(sorted(self.gaps)) or 'none'}")
        self.get_logger().info(f"recording {len(self.topics)} topics to {self.writer.path}")

    def _subscribe(self, topic: str, msgtype: str) -> None:
        cls = get_message(msgtype)
        name = topic.rsplit("/", 1)[-1]
        if topic in self.frames_topics:
            qos = FRAMES_DEEP_QOS  # 10 s of frames: a slow disk write never drops a sample
        elif any(topic.endswith(s) for s in SENSOR_TOPICS) or name in SENSOR_TOPICS:
            qos = SENSOR_QOS
        else:
            qos = DEEP_QOS
        preset = "sensor_data" if qos is SENSOR_QOS else "reliable"
        self.writer.add_topic(topic, msgtype, preset)

        def cb(raw: bytes, topic: str = topic) -> None:
            self._q.put((topic, time.time_ns(), raw))

        self._subs[topic] = self.create_subscription(cls, topic, cb, qos, raw=True)

    def _discover(self) -> None:
        if not self._pending:
            return
        known = dict(self.get_topic_names_and_types())
        for t in list(self._pending):
            if t in known and known[t]:
                self._pending.pop(t)
                self._subscribe(t, known[t][0])
                self.get_logger().info(f"recording {t} ({known[t][0]})")

    def _check_publishers(self) -> None:
        """Every PUBLISHERS_CHECK_S (the first within a second of the start): a requested topic
        no one publishes is warned about once (with the similar topics the graph has: a typo) as
        soon as other nodes are seen; one that gets a publisher later says so."""
        have = {t: self.count_publishers(t) for t in self.topics}
        self._published |= {t for t, n in have.items() if n}
        # a topic once published is not warned about (the rig stopping is not a typo)
        missing = [t for t, n in have.items() if n == 0 and t not in self._published]
        for t in sorted(self._unpublished - set(missing)):
            self._unpublished.discard(t)
            self.get_logger().info(f"{t}: now published ({have[t]} publisher(s)), recording")
        if not missing:
            return
        me = (self.get_name(), self.get_namespace())
        if not any(n != me for n in self.get_node_names_and_namespaces()):  # no other node seen yet
            if not self._silent_warned:
                self._silent_warned = True
                self.get_logger().warn(f"no publisher yet on any of the {len(self.topics)} requested topics; "
                                       "recording each once it is published")
            return
        graph = [name for name, _ in self.get_topic_names_and_types()]
        for t in missing:
            if t in self._unpublished:
                continue
            self._unpublished.add(t)
            # a published topic near the name (requested too or not) is the likely intent
            near = difflib.get_close_matches(t, [g for g in graph if g not in missing], n=2, cutoff=0.8)
            self.get_logger().warn(f"{t}: no one publishes it; nothing is recorded from it until a node does"
                                   + (f" (published: {', '.join(near)} - a typo?)" if near else ""))

    def _write_loop(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            topic, stamp, raw = item
            try:
                self.writer.write(topic, stamp, raw)
                self.counts[topic] += 1
            except BagError as exc:
                self.write_errors += 1
                if self.write_errors <= 3:
                    self.get_logger().error(str(exc))
                continue
            g = self.gaps.get(topic)
            if g is not None:
                try:
                    missing = g.add(frame_indices(raw, topic))
                except (FrameError, ValueError) as exc:
                    g.bad_frames += 1
                    if g.bad_frames <= 3:
                        self.get_logger().error(f"{topic}: {exc}")
                    continue
                if missing:
                    self.get_logger().warn(f"{topic}: {missing} samples missing before index "
                                           f"{g.last_index}", throttle_duration_sec=1.0)

    def _diagnostics(self) -> None:
        st = DiagnosticStatus(name="/strut/mr_strut_recorder: bag", hardware_id="mr_strut_hw/recorder")
        lost = sum(g.samples_missing for g in self.gaps.values())
        st.level = DiagnosticStatus.WARN if lost or self.write_errors else DiagnosticStatus.OK
        st.message = f"{sum(self.counts.values())} messages, {lost} samples missing"
        vals = {"bag_path": str(self.writer.path), "messages": str(sum(self.counts.values())),
                "queue": str(self._q.qsize()), "write_errors": str(self.write_errors)}
        for t, g in self.gaps.items():
            vals[f"{t}: gaps"] = str(g.gaps)
            vals[f"{t}: samples_missing"] = str(g.samples_missing)
            vals[f"{t}: samples"] = str(g.samples)
        st.values = [KeyValue(key=k, value=v) for k, v in vals.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)

    def finish(self) -> None:
        """Drain the queue and finalise the bag (custom_data gets the gap counts)."""
        for sub in list(self._subs.values()):
            self.destroy_subscription(sub)
        self._subs.clear()
        self._q.put(None)
        self._writer_thread.join(timeout=30.0)
        self.writer.set_custom_data("sample_index_gaps", json.dumps({t: g.summary() for t, g in self.gaps.items()},
                                                                    sort_keys=True))
        self.writer.set_custom_data("message_counts", json.dumps(self.counts, sort_keys=True))
        path = self.writer.close()
        for t, g in self.gaps.items():
            text = (f"{t}: {g.frames} frames, {g.samples} samples, {g.gaps} gaps, {g.samples_missing} samples "
                    f"missing, indices {g.first_index}..{g.last_index}")
            if g.missing_at_start:
                text += (f"; the first {g.missing_at_start} samples of the acquisition (from index 0) are not in "
                         "the bag: it started late")
            (self.get_logger().warn if g.samples_missing or g.missing_at_start else self.get_logger().info)(text)
        self.get_logger().info(f"bag closed: {path} ({sum(self.counts.values())} messages)")


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv if argv is None else argv)
    # refuse an existing bag before any ROS set-up (also checked by BagWriter itself)
    for a in args:
        if a.startswith("bag_path:="):
            p = Path(a.split(":=", 1)[1])
            if p.exists():
                print(f"recorder_node: error: {p}: exists already; a bag is never overwritten", file=sys.stderr)
                return 2
    return run_node(RecorderNode, "recorder_node", args)


if __name__ == "__main__":
    sys.exit(main())
