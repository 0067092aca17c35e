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
to, unless ``publish_real_commands`` is true; so does a topic the bag's hw-node diagnostics name
as its ``command_topic``.  Whatever the names, no replayed topic is published where a hw node
subscribes: before each message the node checks who is matched on its topic
(:func:`node_common.command_takers`: a hw node is known by its ``~/reset_fault`` service), for 1.5 s
before playing and whenever the topic's subscribers change, and refuses (one line, exit 2)
rather than publish to one, unless ``publish_real_commands`` is true.  Replayed ``/diagnostics``
statuses are renamed ``replayed <name>`` (and carry ``replayed_from``), so they are never taken
for a live node's.  ``/diagnostics`` at 1 Hz.  Without ``loop`` the node exits 0 when the bag has
been played.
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
from .node_common import (
    DEEP_QOS,
    DIAGNOSTICS_DEPTH,
    NAMESPACE,
    Param,
    command_takers,
    declare_parameters,
    diagnostic,
    run_node,
)
from .params import ConfigError
from .replay import ReplayMessage, ReplayPlan, message_class

COMMAND_SUFFIX = "current/command"  # recorded topics ending so carry coil current demands
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
REPLAYED_PREFIX = "replayed "       # the name of a replayed diagnostic status starts so
LOOK_S = 1.5      # before playing, look this long for hw nodes on the replayed topics (discovery)
RECHECK_S = 0.25  # and look again this often while playing, whatever the subscriber counts
UNKNOWN_WAIT_S = 2.0  # a subscriber whose node the graph does not know yet: hold this long, then refuse


def recorded_command_topics(plan: ReplayPlan) -> set[str]:
    """The topics the bag's hw-node statuses on /diagnostics name as their ``command_topic``."""
    from diagnostic_msgs.msg import DiagnosticArray as Diag
    from rclpy.serialization import deserialize_message

    diag = {t for t, mt in plan.types.items() if mt == DIAGNOSTICS_TYPE}
    out: set[str] = set()
    for m in plan.messages:
        if m.topic in diag:
            for st in deserialize_message(m.data, Diag).status:
                out |= {kv.value for kv in st.values if kv.key == "command_topic" and kv.value.startswith("/")}
    return out


def tag_replayed(data: bytes, bag: str) -> bytes:
    """A serialized DiagnosticArray with each status renamed ``replayed <name>``, its message
    prefixed and a ``replayed_from`` value: a replay's statuses beside a live node's never look live."""
    from diagnostic_msgs.msg import DiagnosticArray as Diag
    from diagnostic_msgs.msg import KeyValue
    from rclpy.serialization import deserialize_message, serialize_message

    arr = deserialize_message(data, Diag)
    for st in arr.status:
        if not st.name.startswith(REPLAYED_PREFIX):
            st.name = REPLAYED_PREFIX + st.name
            st.message = f"replayed: {st.message}"
            st.hardware_id = f"replay:{st.hardware_id}"
            st.values = [*st.values, KeyValue(key="replayed_from", value=bag)]
    return serialize_message(arr)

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
                                                     "names are under /strut); refused where a hw node subscribes"),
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
        self.real_commands = bool(p["publish_real_commands"])
        commands = recorded_command_topics(self.plan)
        self.pubs = {}
        self.remapped: dict[str, str] = {}  # recorded command topic -> where it goes
        for topic, msgtype in self.plan.types.items():
            out = topic
            if (topic.rstrip("/").endswith(COMMAND_SUFFIX) or topic in commands) and not self.real_commands:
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
        self._verified: dict[str, int] = {}  # topic -> subscriber count last found free of hw nodes
        self._checked_s = 0.0
        diag_topics = [t for t, mt in self.plan.types.items() if mt == DIAGNOSTICS_TYPE]
        if diag_topics:
            self.plan.messages = [ReplayMessage(m.t_ns, m.topic, tag_replayed(m.data, self.bag))
                                  if m.topic in diag_topics else m for m in self.plan.messages]
        for topic, out in self.remapped.items():
            self.get_logger().info(f"recorded commands {topic} -> {out} (never published where a hw node "
                                   "subscribes; publish_real_commands:=true to drive the coil from the bag)")
        if self.real_commands:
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

    # -- never where a hw node takes commands -------------------------------------------------
    def _free(self, topic: str, force: bool = False) -> bool:
        """True when no hw node subscribes to where ``topic`` is replayed.  Asks the graph only when
        the matched count changed since the last answer (or ``force``): a new subscriber is looked
        at before the next message goes out.  A hw node found: refused (one line, exit 2)."""
        if self.real_commands:
            return True
        pub = self.pubs[topic]
        n = pub.get_subscription_count()
        if not force and self._verified.get(topic) == n:
            return True
        t_end = time.monotonic() + UNKNOWN_WAIT_S
        while True:
            hw, unknown = command_takers(self, pub.topic_name)
            if hw:
                return self._refuse(f"{pub.topic_name} is where hw node {', '.join(hw)} takes coil commands")
            if not unknown:
                break
            if self._stop.is_set():
                return False
            if time.monotonic() > t_end:
                return self._refuse(f"{pub.topic_name}: {unknown} subscriber(s) whose node is not known "
                                    f"after {UNKNOWN_WAIT_S:g} s (a hw node?)")
            self._stop.wait(0.02)
        self._verified[topic] = n
        return True

    def _all_free(self) -> bool:
        self._checked_s = time.monotonic()
        return all(self._free(t, force=True) for t in self.pubs)

    def _refuse(self, why: str) -> bool:
        self.get_logger().error(f"refused: {why}; nothing replayed there (publish_real_commands:=true "
                                "to drive the coil from the bag)")
        self.state = "refused"
        self.exit_code = 2
        self._stop.set()
        return False

    def _play(self) -> None:
        look_end = time.monotonic() + LOOK_S  # discovery: hw nodes already running are seen first
        while time.monotonic() < look_end:
            if not self._all_free():
                self.done = True
                return
            self._stop.wait(0.05)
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
                if time.monotonic() - self._checked_s > RECHECK_S:
                    ok = self._all_free()
                else:
                    ok = self._free(m.topic)
                if not ok:
                    self.done = True
                    return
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
