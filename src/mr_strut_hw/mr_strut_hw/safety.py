"""Safety logic of the hardware node, whatever the backend (ROS-free, unit-testable).

* Command filter: the coil current demand is clamped to [0, i_max_a]; NaN, negative and
  above-limit commands are clamped *and counted*, never passed to the amplifier.
* Watchdog: when no command has arrived for longer than ``watchdog_timeout_s`` the demand is 0 A.
* Faults (latched until :meth:`SafetySupervisor.reset`): over-pressure on either transducer
  (>= p_max_gauge_pa, 21 MPa gauge = the transducers' full scale, so a saturated reading trips),
  over-travel of the strut, and actuator limits (force, velocity, demanded travel).  While a fault
  is latched the output is 0 A.

All times are monotonic seconds supplied by the caller, so tests drive the clock.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np

FAULT_KINDS = ("over_pressure", "over_travel", "actuator_limit", "backend")


@dataclass(frozen=True)
class SafetyLimits:
    """Limits (SI).  Defaults: docs/model.md section 2 (rig limits and the paper's Table 1)."""

    i_max_a: float = 2.39                  # paper Table 1: current for the maximum yield stress
    watchdog_timeout_s: float = 0.1        # assumed
    p_max_gauge_pa: float = 21e6           # paper: transducers 0-21 MPa gauge
    x_min_m: float = -0.002                # assumed: 2 mm margin beyond full extension
    x_max_m: float = 0.058                 # assumed: 2 mm short of the 60 mm stroke
    force_max_n: float = 25e3              # paper section 4: actuator +-25 kN
    velocity_max_m_s: float = 1.0          # paper section 4: actuator +-1 m/s
    debounce_samples: int = 3              # consecutive samples beyond a limit before a fault

    def __post_init__(self) -> None:
        # i_max_a 0 is a coil locked at 0 A (every command clamped to 0 and counted above the limit)
        if not (math.isfinite(self.i_max_a) and self.i_max_a >= 0):
            raise ValueError(f"safety limit 'i_max_a' = {self.i_max_a} must be finite and >= 0")
        for name in ("watchdog_timeout_s", "p_max_gauge_pa", "force_max_n", "velocity_max_m_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"safety limit '{name}' = {v} must be finite and > 0")
        if not self.x_min_m < self.x_max_m:
            raise ValueError("safety limits: x_min_m must be below x_max_m")
        if self.debounce_samples < 1:
            raise ValueError("safety limits: debounce_samples must be >= 1")


@dataclass(frozen=True)
class Fault:
    kind: str
    message: str
    time_s: float
    sample_index: int


@dataclass
class CommandCounters:
    received: int = 0
    nan: int = 0
    negative: int = 0
    above_limit: int = 0

    @property
    def clamped(self) -> int:
        return self.nan + self.negative + self.above_limit


def clamp_current(value: float, i_max_a: float) -> tuple[float, str | None]:
    """(clamped current [A], reason or None).  NaN -> 0 A, negative -> 0 A, > i_max -> i_max."""
    v = float(value)
    if math.isnan(v):
        return 0.0, "nan"
    if v < 0.0:
        return 0.0, "negative"
    if v > i_max_a:
        return i_max_a, "above_limit"
    return v, None


@dataclass
class SafetySupervisor:
    """Command filter + watchdog + latched faults.  Thread-safe (command callbacks vs acquisition)."""

    limits: SafetyLimits = field(default_factory=SafetyLimits)
    counters: CommandCounters = field(default_factory=CommandCounters)
    faults: list[Fault] = field(default_factory=list)
    watchdog_trips: int = 0
    enabled: bool = False  # True only in the lifecycle's active state

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._command_a = 0.0
        self._last_command_s: float | None = None
        self._stale = True
        self._over = {"p_fluid_pa": 0, "p_gas_pa": 0, "displacement_m": 0, "force_n": 0, "velocity_m_s": 0}
        self._table: tuple[SafetyLimits, tuple] | None = None  # (limits, _limit_table of them)

    # -- commands ----------------------------------------------------------------------------
    def command(self, value: float, now_s: float) -> float:
        """Accept a current command [A] at monotonic time now_s; returns the clamped value."""
        v, reason = clamp_current(value, self.limits.i_max_a)
        with self._lock:
            self.counters.received += 1
            if reason is not None:
                setattr(self.counters, reason, getattr(self.counters, reason) + 1)
            self._command_a = v
            self._last_command_s = now_s
        return v

    def set_enabled(self, enabled: bool) -> None:
        with self._lock:
            self.enabled = enabled
            # a command from before (de)activation never applies afterwards
            self._command_a = 0.0
            self._last_command_s = None
            self._stale = True

    @property
    def faulted(self) -> bool:
        return bool(self.faults)

    def watchdog_ok(self, now_s: float) -> bool:
        with self._lock:
            return self._fresh(now_s)

    def _fresh(self, now_s: float) -> bool:
        return self._last_command_s is not None and now_s - self._last_command_s <= self.limits.watchdog_timeout_s

    def output(self, now_s: float, n: int, schedule_a: np.ndarray | None = None) -> np.ndarray:
        """The current demand [A] for the next n samples, decided at monotonic time now_s.

        0 A unless enabled, fault-free and (for topic commands) the watchdog is fresh.  A protocol
        schedule (campaign, no command topic) is clamped sample by sample (counted like commands).
        """
        with self._lock:
            if not self.enabled or self.faults:
                return np.zeros(n)
            if schedule_a is not None:
                s = np.asarray(schedule_a, dtype=float)
                bad_nan = np.isnan(s)
                self.counters.nan += int(bad_nan.sum())
                self.counters.negative += int((s < 0).sum())
                self.counters.above_limit += int((s > self.limits.i_max_a).sum())
                return np.clip(np.where(bad_nan, 0.0, s), 0.0, self.limits.i_max_a)
            fresh = self._fresh(now_s)
            if not fresh:
                if not self._stale and self._last_command_s is not None:
                    self.watchdog_trips += 1
                self._stale = True
                return np.zeros(n)
            self._stale = False
            return np.full(n, self._command_a)

    # -- faults ------------------------------------------------------------------------------
    def _limit_table(self) -> tuple[tuple[str, str, float, float, bool, str], ...]:
        """Per checked channel: (channel, fault kind, low, high, high inclusive, text).  A sample
        is over if below low, above high, or at high when inclusive (over-pressure is "at or
        above"), or NaN.  Built once per limits object: the check runs on every frame."""
        lim = self.limits
        if self._table is not None and self._table[0] is lim:
            return self._table[1]
        table = (
            ("p_fluid_pa", "over_pressure", -np.inf, lim.p_max_gauge_pa, True,
             f"fluid pressure at or above {lim.p_max_gauge_pa / 1e6:g} MPa gauge"),
            ("p_gas_pa", "over_pressure", -np.inf, lim.p_max_gauge_pa, True,
             f"gas pressure at or above {lim.p_max_gauge_pa / 1e6:g} MPa gauge"),
            ("displacement_m", "over_travel", lim.x_min_m, lim.x_max_m, False,
             f"displacement outside [{lim.x_min_m * 1e3:g}, {lim.x_max_m * 1e3:g}] mm"),
            ("force_n", "actuator_limit", -lim.force_max_n, lim.force_max_n, False,
             f"force beyond +-{lim.force_max_n / 1e3:g} kN"),
            ("velocity_m_s", "actuator_limit", -lim.velocity_max_m_s, lim.velocity_max_m_s, False,
             f"velocity beyond +-{lim.velocity_max_m_s:g} m/s"),
        )
        self._table = (lim, table)
        return table

    def check(self, block: dict[str, np.ndarray]) -> list[Fault]:
        """Check one acquired block (channel -> samples); returns the faults newly latched."""
        table = self._limit_table()
        if self._all_clear(block, table):
            return []
        t = block["time_s"]
        idx = block["sample_index"]
        new: list[Fault] = []
        for ch, kind, lo, hi, hi_inclusive, text in table:
            if ch not in block:
                continue
            vals = np.asarray(block[ch], dtype=float)
            over = (vals < lo) | ((vals >= hi) if hi_inclusive else (vals > hi)) | np.isnan(vals)
            k = self._debounced(ch, over)
            if k is not None:
                new.append(Fault(kind, f"{kind}: {text} ({ch} = {vals[k]:.6g})", float(t[k]), int(idx[k])))
        if new:
            with self._lock:
                self.faults.extend(new)
        return new

    def _all_clear(self, block: dict[str, np.ndarray], table: tuple) -> bool:
        """True if no sample of the block is over a limit of ``table`` (the common case, decided
        from each channel's min and max: a NaN makes them NaN, which fails every comparison, so
        such a block takes the full check); then every debounce run is reset, as the full check
        would."""
        for ch, _kind, lo, hi, hi_inclusive, _text in table:
            a = block.get(ch)
            if a is None or a.size == 0:
                continue
            a_min, a_max = a.min(), a.max()
            if not ((a_max < hi if hi_inclusive else a_max <= hi) and a_min >= lo):
                return False
        for ch in self._over:
            self._over[ch] = 0
        return True

    def _debounced(self, ch: str, over: np.ndarray) -> int | None:
        """Index of the sample completing `debounce_samples` consecutive violations, or None."""
        need = self.limits.debounce_samples
        run0 = self._over[ch]
        if not over.any():
            self._over[ch] = 0
            return None
        # run length ending at each sample, carrying the run from the previous block
        o = over.astype(np.int64)
        idx = np.arange(o.size)
        last_false = np.maximum.accumulate(np.where(o == 0, idx, -1))
        run = np.where(last_false >= 0, idx - last_false, idx + 1 + run0)
        self._over[ch] = int(run[-1])
        hit = np.flatnonzero(run == need) if run0 < need else np.empty(0, int)
        return int(hit[0]) if hit.size else None

    def latch(self, fault: Fault) -> None:
        with self._lock:
            self.faults.append(fault)

    def reset(self) -> list[Fault]:
        """Clear latched faults (operator reset); returns what was cleared."""
        with self._lock:
            old, self.faults = self.faults, []
            for k in self._over:
                self._over[k] = 0
        return old
