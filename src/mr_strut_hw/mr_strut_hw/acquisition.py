"""One acquisition loop for every user (ROS-free): the node's thread and the campaign's fast path.

Each :meth:`Acquisition.step` takes the next block of the protocol (actuator demand + planned
current), lets the :class:`~mr_strut_hw.safety.SafetySupervisor` decide the coil current (0 A
unless active, fault-free and commanded), exchanges the block with the backend, and checks the
acquired samples for faults.  A new fault drives 0 A at once and freezes the actuator demand.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mr_strut_model.frames import DAQ_CHANNELS

from .backends.base import Backend
from .protocols import Protocol
from .safety import Fault, SafetySupervisor

CURRENT_SOURCES = ("topic", "protocol")
CH = {name: k for k, name in enumerate(DAQ_CHANNELS)}


@dataclass
class AcquisitionStats:
    samples: int = 0
    blocks: int = 0
    started_mono_s: float = 0.0
    window: list[tuple[float, int]] = field(default_factory=list)  # (mono time, samples) per second

    def rate_hz(self, now_s: float, span_s: float = 1.0) -> float:
        """Samples per second achieved over the last span_s."""
        old = [(t, n) for t, n in self.window if now_s - t <= span_s + 1e-9]
        self.window = old
        if len(old) < 2:
            return 0.0
        return (old[-1][1] - old[0][1]) / max(old[-1][0] - old[0][0], 1e-9)


class Acquisition:
    def __init__(self, backend: Backend, supervisor: SafetySupervisor, protocol: Protocol,
                 current_source: str = "topic", clock: Callable[[], float] = time.monotonic,
                 hold_until_active: bool = False):
        if current_source not in CURRENT_SOURCES:
            raise ValueError(f"current_source '{current_source}' is not one of {', '.join(CURRENT_SOURCES)}")
        self.backend = backend
        self.supervisor = supervisor
        self.protocol = protocol
        self.current_source = current_source
        # the protocol's clock starts at activation (as for a test that schedules its own current)
        self.hold_until_active = hold_until_active or current_source == "protocol"
        self.clock = clock
        self.stats = AcquisitionStats()
        self.opened = False

    def open(self) -> None:
        self.backend.open()
        self.opened = True
        self.stats = AcquisitionStats(started_mono_s=self.clock())

    def step(self, n: int | None = None) -> tuple[np.ndarray, list[Fault]]:
        """Exchange one block of n samples (default: the backend's frame); returns (block, new faults)."""
        n = self.backend.frame_samples if n is None else int(n)
        now = self.clock()
        if self.hold_until_active and self.protocol.position == 0 and not self.supervisor.enabled:
            # a test that schedules its own current (or any test in lockstep, whose time runs
            # with the controller's answers) starts when the node is activated; until then
            # (inactive: acquiring, coil at 0 A) the actuator holds the test's start at rest
            x, v, i_plan = self.protocol.rest(n)
        else:
            x, v, i_plan = self.protocol.take(n)
        faults: list[Fault] = []
        if self.supervisor.faulted:
            self.protocol.hold_here()
        else:
            faults += self._check_demand(x)
        if faults:
            self.protocol.hold_here()
            self.backend.safe()
            x, v, i_plan = self.protocol.take(n)
        schedule = i_plan if self.current_source == "protocol" else None
        demand = self.supervisor.output(now, n, schedule)
        block = self.backend.exchange(demand, x, v)
        new = self.supervisor.check({name: block[k] for name, k in CH.items()})
        if new:
            self.backend.safe()
            self.protocol.hold_here()
            faults += new
        self.stats.samples += n
        self.stats.blocks += 1
        t = self.clock()
        if not self.stats.window or t - self.stats.window[-1][0] >= 0.05:
            self.stats.window.append((t, self.stats.samples))
        return block, faults

    def _check_demand(self, x_demand_m: np.ndarray) -> list[Fault]:
        lim = self.supervisor.limits
        bad = (x_demand_m < lim.x_min_m) | (x_demand_m > lim.x_max_m) | np.isnan(x_demand_m)
        if not bad.any():
            return []
        k = int(np.argmax(bad))
        f = Fault("actuator_limit", f"actuator_limit: displacement demand {x_demand_m[k]:.6g} m outside "
                  f"[{lim.x_min_m:g}, {lim.x_max_m:g}] m; demand frozen", float("nan"), -1)
        self.supervisor.latch(f)
        return [f]

    def close(self) -> None:
        self.backend.safe()
        self.backend.close()
        self.opened = False
