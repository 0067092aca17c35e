"""``replay_node``: a recorded bag back onto its topics, with ``/clock`` for ``use_sim_time``.

Parameters: ``bag`` (path, required), ``rate`` (1.0 = real time, 2.0 twice as fast, 0 = as fast
as possible), ``start_offset_s`` (skip that much of the bag), ``loop`` (start over at the end),
``topics`` (comma-separated; default all), ``clock_hz`` (``/clock`` rate in bag time, default
200 Hz), ``wait_for_subscribers`` (wait, up to 30 s, until every replayed topic has that many
subscribers before starting; default 0).  Messages are republished serialized, as recorded, on
their recorded (absolute) topic names (remap with ``--ros-args -r``), with a reliable QoS of
depth 1000.  Without ``loop`` the node exits 0 when the bag has been played.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Sequence

from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from .bagio import BagError
from .observer_node import run_node
from .params import ConfigError
from .replay import ReplayPlan, message_class

QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


class ReplayNode(Node):
    def __init__(self) -> None:
        super().__init__("mr_strut_replay")
        bag = self.declare_parameter("bag", "").value
        self.rate = float(self.declare_parameter("rate", 1.0).value)
        offset = float(self.declare_parameter("start_offset_s", 0.0).value)
        self.loop = bool(self.declare_parameter("loop", False).value)
        topics = str(self.declare_parameter("topics", "").value)
        self.clock_dt_ns = int(1e9 / max(float(self.declare_parameter("clock_hz", 200.0).value), 1e-3))
        self.wait_subs = int(self.declare_parameter("wait_for_subscribers", 0).value)
        if not bag:
            raise ConfigError("parameter bag: give the bag to replay (-p bag:=PATH)")
        if self.rate < 0.0:
            raise ConfigError(f"parameter rate = {self.rate}: must be >= 0 (0 = as fast as possible)")
        self.plan = ReplayPlan(bag, [t.strip() for t in topics.split(",") if t.strip()] or None, offset)
        self.pubs = {}
        for topic, msgtype in self.plan.types.items():
            try:
                self.pubs[topic] = self.create_publisher(message_class(msgtype), topic, QOS)
            except (ImportError, AttributeError, ValueError):
                self.get_logger().warn(f"{bag}: topic {topic}: message type {msgtype} not available; skipped")
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.done = False
        self.exit_code = 0
        self.played = 0
        self.loops = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._play_safely, daemon=True)
        self._thread.start()
        self.get_logger().info(f"replaying {bag}: {len(self.plan)} messages, {self.plan.duration_s:.3f} s, "
                               f"rate {'max' if self.rate == 0 else self.rate}, loop {self.loop}")

    def _publish_clock(self, t_ns: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self.clock_pub.publish(msg)

    def _play_safely(self) -> None:
        try:
            self._play()
        except Exception as exc:  # report, and leave with exit code 1
            self.get_logger().error(f"replay failed: {type(exc).__name__}: {exc}")
            self.exit_code = 1
            self.done = True

    def _play(self) -> None:
        deadline = time.monotonic() + 30.0
        while self.wait_subs and not self._stop.is_set() and time.monotonic() < deadline:
            if all(p.get_subscription_count() >= self.wait_subs for p in self.pubs.values()):
                break
            time.sleep(0.02)
        clock_deadline = time.monotonic() + 1.0   # and briefly for a use_sim_time subscriber of /clock
        while self.wait_subs and self.clock_pub.get_subscription_count() < 1 and time.monotonic() < clock_deadline:
            time.sleep(0.02)
        while not self._stop.is_set():
            start = time.monotonic()
            last_clock = None
            for m in self.plan.messages:
                if self._stop.is_set():
                    return
                pub = self.pubs.get(m.topic)
                if pub is None:
                    continue
                due = start + self.plan.due_s(m, self.rate)
                wait = due - time.monotonic()
                if wait > 0:
                    self._stop.wait(wait)
                if last_clock is None or m.t_ns - last_clock >= self.clock_dt_ns:
                    self._publish_clock(m.t_ns)
                    last_clock = m.t_ns
                pub.publish(m.data)
                self.played += 1
            self.loops += 1
            if not self.loop:
                break
        time.sleep(0.2)  # let reliable deliveries finish before the process exits
        self.done = True

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def main(argv: Sequence[str] | None = None) -> int:
    return run_node(ReplayNode, "replay_node", argv, (ConfigError, BagError))


if __name__ == "__main__":
    sys.exit(main())
