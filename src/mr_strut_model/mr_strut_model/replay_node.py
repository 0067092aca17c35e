"""``replay_node``: a recorded bag back onto its topics, with ``/clock`` for ``use_sim_time``.

The node is ``/strut/mr_strut_replay``.  Parameters (PARAMETERS): ``bag`` (path, required),
``rate`` (1.0 = real time, 2.0 twice as fast, 0 = as fast as possible), ``start_offset_s`` (skip
that much of the bag), ``loop`` (start over at the end), ``topics`` (comma-separated; default all),
``clock_hz`` (``/clock`` rate in bag time, default 200 Hz), ``wait_for_subscribers`` (wait, up
to 30 s, until every replayed topic has that many subscribers before starting; default 0).
Messages are republished serialized, as recorded, on their recorded (absolute) topic names
(remap with ``--ros-args -r``), with a reliable QoS of depth 1000, except the coil current
commands: a recorded ``.../current/command`` topic goes out on ``command_topic`` (default
``replay/current/command``, i.e. ``/strut/replay/current/command``), which no hw node listens
to, unless ``publish_real_commands`` is true.  So a replay never drives an amplifier unless
asked to.  ``/diagnostics`` at 1 Hz.  Without ``loop`` the node exits 0 when the bag has been played.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.exceptions import NameValidationException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from .bagio import BagError
from .node_common import DEEP_QOS, DIAGNOSTICS_DEPTH, NAMESPACE, Param, declare_parameters, diagnostic, run_node
from .params import ConfigError
from .replay import ReplayPlan, message_class

COMMAND_SUFFIX = "current/command"  # recorded topics ending so carry coil current demands

PARAMETERS: dict[str, Param] = {
    "bag": Param("", "bag directory to replay (required)"),
    "rate": Param(1.0, "replay speed: 1 real time, 2 twice as fast, 0 as fast as possible", (0.0, 1000.0)),
    "start_offset_s": Param(0.0, "skip this much of the bag's start [s]", (0.0, 1e7)),
    "loop": Param(False, "start over at the end (else the node exits 0 when the bag is played)"),
    "topics": Param("", "comma-separated recorded topics to replay ('' = all)"),
    "clock_hz": Param(200.0, "/clock messages per second of bag time [Hz]", (1e-3, 1e6)),
    "wait_for_subscribers": Param(0, "wait (up to 30 s) until every replayed topic has this many subscribers",
                                  (0, 1000)),
    "command_topic": Param("replay/current/command", "where recorded current/command messages go (relative "
                                                     "names are under /strut); no hw node listens here"),
    "publish_real_commands": Param(False, "true: recorded current commands go out on their recorded topic, "
                                          "where an active hw node takes them and drives the coil"),
}


class ReplayNode(Node):
    def __init__(self) -> None:
        super().__init__("mr_strut_replay", namespace=NAMESPACE)
        p = declare_parameters(self, PARAMETERS)
        bag = p["bag"]
        self.rate = float(p["rate"])
        self.loop = bool(p["loop"])
        self.clock_dt_ns = int(1e9 / float(p["clock_hz"]))
        self.wait_subs = int(p["wait_for_subscribers"])
        if not bag:
            raise ConfigError("parameter bag: give the bag to replay (-p bag:=PATH)")
        if not str(p["command_topic"]).strip():
            raise ConfigError("parameter command_topic: give the topic recorded commands are published on")
        self.bag = str(bag)
        topics = str(p["topics"])
        self.plan = ReplayPlan(bag, [t.strip() for t in topics.split(",") if t.strip()] or None,
                               float(p["start_offset_s"]))
        self.pubs = {}
        self.remapped: dict[str, str] = {}  # recorded command topic -> where it goes
        for topic, msgtype in self.plan.types.items():
            out = topic
            if topic.rstrip("/").endswith(COMMAND_SUFFIX) and not p["publish_real_commands"]:
                out = str(p["command_topic"])
            try:
                self.pubs[topic] = self.create_publisher(message_class(msgtype), out, DEEP_QOS)
            except NameValidationException as exc:
                raise ConfigError(f"parameter command_topic: {' '.join(str(exc).split())}") from None
            except (ImportError, AttributeError, ValueError):
                self.get_logger().warn(f"{bag}: topic {topic}: message type {msgtype} not available; skipped")
                continue
            if out != topic:
                self.remapped[topic] = self.pubs[topic].topic_name
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_DEPTH)
        self.create_timer(1.0, self._diagnostics)
        self.done = False
        self.exit_code = 0
        self.played = 0
        self.loops = 0
        self.state = "waiting"
        self._stop = threading.Event()
        for topic, out in self.remapped.items():
            self.get_logger().info(f"recorded commands {topic} -> {out} (no hw node listens there; "
                                   "publish_real_commands:=true to drive the coil from the bag)")
        if p["publish_real_commands"]:
            commands = [t for t in self.pubs if t.rstrip("/").endswith(COMMAND_SUFFIX)]
            self.get_logger().warn("publish_real_commands: recorded commands go out on "
                                   + (", ".join(commands) or "(none in this bag)")
                                   + ": an active hw node will drive the coil from the bag")
        self._thread = threading.Thread(target=self._play_safely, daemon=True)
        self._thread.start()
        self.get_logger().info(f"replaying {bag}: {len(self.plan)} messages, {self.plan.duration_s:.3f} s, "
                               f"rate {'max' if self.rate == 0 else self.rate}, loop {self.loop}")

    def _diagnostics(self) -> None:
        values = {"bag": self.bag, "state": self.state, "messages_played": self.played,
                  "messages_per_loop": len(self.plan), "loops": self.loops, "rate": self.rate,
                  "commands_to": ", ".join(self.remapped.values()) or "recorded topics"}
        level = DiagnosticStatus.ERROR if self.exit_code else DiagnosticStatus.OK
        self.diag_pub.publish(diagnostic(self, f"{NAMESPACE}/mr_strut_replay: replay", level,
                                         f"{self.state}: {self.played} messages", values, "mr_strut_model/replay"))

    def _publish_clock(self, t_ns: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self.clock_pub.publish(msg)

    def _play_safely(self) -> None:
        try:
            self._play()
        except Exception as exc:  # report, and leave with exit code 1
            self.get_logger().error(f"replay failed: {type(exc).__name__}: {exc}")
            self.state = "failed"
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
        self.state = "playing"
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
        self.state = "done"
        self._diagnostics()  # the last status: a bag shorter than a second gets one too
        time.sleep(0.05)
        self.done = True

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def main(argv: Sequence[str] | None = None) -> int:
    return run_node(ReplayNode, "replay_node", argv, (ConfigError, BagError))


if __name__ == "__main__":
    sys.exit(main())
