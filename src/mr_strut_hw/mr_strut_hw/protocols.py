"""The paper's campaign as runnable protocols: actuator displacement demand + coil current schedule.

A :class:`Protocol` is a sampled schedule at the DAQ rate: ``x_demand_m`` (what the actuator's
displacement demand AO receives), the matching demand velocity ``v_demand_m_s`` (exact derivative
of the piecewise-linear-velocity profiles of mr_strut_model.excitation) and the planned coil
current ``current_a``.  ``take(n)`` hands out the next n samples; after the end the demand holds
the final position at rest and the planned current falls to 0 A.  ROS-free.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mr_strut_model.dataset import TestRun
from mr_strut_model.excitation import FS_HZ, paper_campaign

from .errors import HwConfigError


@dataclass
class Protocol:
    name: str
    x_demand_m: np.ndarray
    v_demand_m_s: np.ndarray
    current_a: np.ndarray
    fs_hz: float = FS_HZ
    kind: str = "hold"
    meta: dict[str, Any] = field(default_factory=dict)
    loop: bool = False

    def __post_init__(self) -> None:
        if not (self.x_demand_m.shape == self.v_demand_m_s.shape == self.current_a.shape) or self.x_demand_m.ndim != 1:
            raise HwConfigError(f"protocol {self.name}: demand arrays must be 1-D of one length")
        self.position = 0

    @property
    def n(self) -> int:
        return int(self.x_demand_m.size)

    @property
    def duration_s(self) -> float:
        return self.n / self.fs_hz

    @property
    def done(self) -> bool:
        return not self.loop and self.position >= self.n

    def take(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x_demand_m, v_demand_m_s, current_a) for the next n samples."""
        if self.loop:
            k = (self.position + np.arange(n)) % self.n
        else:
            k = np.minimum(self.position + np.arange(n), self.n - 1)
        x, v, i = self.x_demand_m[k], self.v_demand_m_s[k], self.current_a[k]
        if not self.loop:
            past = self.position + np.arange(n) >= self.n
            if past.any():
                v = np.where(past, 0.0, v)
                i = np.where(past, 0.0, i)
        self.position += n
        return x, v, i

    def rest(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """n samples holding the schedule's present position at rest, 0 A; the schedule does not advance."""
        k = min(self.position, self.n - 1)
        return np.full(n, self.x_demand_m[k]), np.zeros(n), np.zeros(n)

    def hold_here(self) -> None:
        """Stop the schedule where it is (after a fault): hold the last demanded position at rest."""
        k = min(max(self.position - 1, 0), self.n - 1)
        self.x_demand_m = np.array([self.x_demand_m[k]])
        self.v_demand_m_s = np.zeros(1)
        self.current_a = np.zeros(1)
        self.position = 1
        self.loop = False


def from_run(run: TestRun, fs_hz: float = FS_HZ) -> Protocol:
    """A protocol from a planned test (mr_strut_model.excitation) sampled at fs_hz."""
    if run.n > 1 and abs(run.rate_hz - fs_hz) > 1e-6 * fs_hz:
        raise HwConfigError(f"protocol {run.name}: planned at {run.rate_hz:g} Hz, DAQ runs at {fs_hz:g} Hz")
    return Protocol(run.name, np.asarray(run.displacement_m, float).copy(), np.asarray(run.velocity_m_s, float).copy(),
                    np.asarray(run.current_a, float).copy(), fs_hz, run.kind or "custom", dict(run.meta))


def hold(x_m: float = 0.0, current_a: float = 0.0, fs_hz: float = FS_HZ) -> Protocol:
    """Actuator holding x_m at rest, indefinitely (the node's default)."""
    return Protocol(f"hold_x{x_m * 1e3:g}mm", np.array([x_m]), np.zeros(1), np.array([current_a]), fs_hz,
                    "hold", {"test_kind": "hold", "excitation": f"hold at {x_m * 1e3:g} mm"}, loop=True)


@functools.lru_cache(maxsize=4)
def _planned(fs_hz: float) -> tuple[TestRun, ...]:
    # built once per rate: a campaign asks for its tests one at a time (from_run copies the arrays)
    return tuple(paper_campaign(fs_hz=fs_hz))


def campaign_protocols(fs_hz: float = FS_HZ, names: list[str] | None = None) -> list[Protocol]:
    """The paper's campaign (docs/model.md section 3) as protocols; ``names`` selects a subset, in order."""
    runs = _planned(float(fs_hz))
    if names is None:
        return [from_run(r, fs_hz) for r in runs]
    by = {r.name: r for r in runs}
    missing = [n for n in names if n not in by]
    if missing:
        raise HwConfigError(f"unknown test(s) {', '.join(missing)}; known: {', '.join(by)}")
    return [from_run(by[n], fs_hz) for n in names]


def by_name(name: str, fs_hz: float = FS_HZ, hold_x_m: float = 0.0) -> Protocol:
    """'hold' or the name of a campaign test (e.g. 'quasi_steady_v0.1_i1')."""
    if name in ("", "hold"):
        return hold(hold_x_m, fs_hz=fs_hz)
    return campaign_protocols(fs_hz, [name])[0]
