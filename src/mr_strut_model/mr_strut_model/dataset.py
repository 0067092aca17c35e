"""A test run (measured or planned) and a campaign of them.

A :class:`TestRun` holds one run of the rig at a uniform sample rate: the excitation
(displacement, velocity, coil current) and, when measured, the three output channels.
Pressures are gauge Pa as the transducers read; displacement is compression-positive
from full extension (docs/formats.md, CSV).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from .gaps import contiguous_slices

TEST_KINDS = ("stationary", "quasi_steady", "step_velocity", "sinusoid", "half_sine", "current_step")
CHANNELS = ("p_fluid", "p_gas", "force")
COLUMNS = {"p_fluid": "p_fluid_pa", "p_gas": "p_gas_pa", "force": "force_n"}  # channel -> CSV column / label


@dataclass
class TestRun:
    """One run: excitation and (optionally) measured outputs, SI units."""

    name: str
    time_s: np.ndarray
    displacement_m: np.ndarray
    velocity_m_s: np.ndarray
    current_a: np.ndarray
    p_fluid_pa: np.ndarray | None = None
    p_gas_pa: np.ndarray | None = None
    force_n: np.ndarray | None = None
    current_cmd_a: np.ndarray | None = None
    kind: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    # the displacement as measured [m] where ``displacement_m`` is a denoised estimate of it
    # (loading.denoise_input); None where ``displacement_m`` is the measurement itself
    displacement_raw_m: np.ndarray | None = None

    __test__ = False  # not a pytest class

    @property
    def n(self) -> int:
        return int(self.time_s.size)

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0]) if self.n > 1 else 0.0

    @property
    def rate_hz(self) -> float:
        return (self.n - 1) / self.duration_s if self.duration_s > 0 else 0.0

    def channel(self, name: str) -> np.ndarray | None:
        return {"p_fluid": self.p_fluid_pa, "p_gas": self.p_gas_pa, "force": self.force_n}[name]

    def measured_channels(self) -> list[str]:
        return [c for c in CHANNELS if self.channel(c) is not None]

    def slice(self, start: int, stop: int, name: str | None = None, kind: str | None = None) -> "TestRun":
        def cut(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[start:stop].copy()

        return TestRun(name or f"{self.name}[{start}:{stop}]", self.time_s[start:stop].copy(),
                       self.displacement_m[start:stop].copy(), self.velocity_m_s[start:stop].copy(),
                       self.current_a[start:stop].copy(), cut(self.p_fluid_pa), cut(self.p_gas_pa),
                       cut(self.force_n), cut(self.current_cmd_a), kind or self.kind, dict(self.meta),
                       cut(self.displacement_raw_m))


def estimate_velocity(time_s: np.ndarray, displacement_m: np.ndarray, window_s: float = 2e-3) -> np.ndarray:
    """Velocity [m/s] from sampled displacement: Savitzky-Golay derivative (cubic, ~2 ms window).

    A smoothing differentiator, because a measured LVDT signal differenced sample by sample
    amplifies its noise by fs; 2 ms keeps the 3 Hz half-sine and the step edges intact.
    """
    parts = contiguous_slices(time_s)
    if len(parts) > 1:  # a gap: each stretch on its own (the filter assumes uniform sampling)
        return np.concatenate([estimate_velocity(time_s[s], displacement_m[s], window_s) for s in parts])
    n = time_s.size
    if n < 5:
        return np.gradient(displacement_m, time_s) if n > 1 else np.zeros(n)
    dt = float(np.median(np.diff(time_s)))
    win = max(5, int(round(window_s / dt)) | 1)
    if win >= n:
        win = n if n % 2 else n - 1
    if win < 5:
        return np.gradient(displacement_m, time_s)
    return savgol_filter(displacement_m, win, 3, deriv=1, delta=dt)
