"""Bag replay, ROS-free part: which messages, in which order, and when (for ``replay_node``).

A :class:`ReplayPlan` reads a bag (any layout :func:`bagio.read_bag` accepts), keeps the chosen
topics from ``start_offset_s`` after the first message on, and schedules each message at

    wall time = wall start + (t_bag - t_first) / rate        (rate = 0: as fast as possible)

Messages stay serialized (CDR as recorded) and are published as such, so any message type
replays without a decode/encode round trip.  ``/clock`` carries the bag time t_bag.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path

from .bagio import BagError, read_bag


@dataclass(frozen=True)
class ReplayMessage:
    t_ns: int          # bag (receive) time [ns since epoch]
    topic: str
    data: bytes


class ReplayPlan:
    """The messages of a bag to replay, in time order, with their types."""

    def __init__(self, path: str | Path, topics: list[str] | None = None, start_offset_s: float = 0.0):
        if start_offset_s < 0.0:
            raise BagError(f"{path}: start offset {start_offset_s} s must be >= 0")
        bag = read_bag(path)
        try:
            names = list(bag.topics) if not topics else topics
            missing = [t for t in names if t not in bag.topics]
            if missing:
                raise BagError(f"{path}: no topic {', '.join(missing)} (has {', '.join(bag.topics)})")
            self.types = {t: bag.topics[t].msgtype for t in names if bag.topics[t].count}
            start = bag.start_time_ns
            if start is None:
                raise BagError(f"{path}: the bag holds no messages")
            first = start + int(round(start_offset_s * 1e9))
            self.messages = [ReplayMessage(m.timestamp_ns, m.topic, bytes(m.data))
                             for m in bag.messages(list(self.types), start_ns=first)]
        finally:
            bag.close()
        if not self.messages:
            raise BagError(f"{path}: no messages on {', '.join(names)} after {start_offset_s} s")
        self.path = Path(path)
        self.t0_ns = self.messages[0].t_ns

    def __len__(self) -> int:
        return len(self.messages)

    @property
    def duration_s(self) -> float:
        return (self.messages[-1].t_ns - self.t0_ns) * 1e-9

    def due_s(self, msg: ReplayMessage, rate: float) -> float:
        """Wall-clock delay [s] after the start at which msg is due (0 when rate is 0)."""
        return 0.0 if rate <= 0.0 else (msg.t_ns - self.t0_ns) * 1e-9 / rate


def message_class(msgtype: str) -> type:
    """The rclpy message class for 'pkg/msg/Name' (ImportError/AttributeError when absent)."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
