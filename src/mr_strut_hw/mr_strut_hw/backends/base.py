"""The backend interface: one hardware-timed exchange per block of samples.

``exchange(current_a, x_demand_m, v_demand_m_s)`` applies the coil current demand [A] and the
actuator displacement demand [m] for the next block and returns the block acquired meanwhile, a
(len(DAQ_CHANNELS), N) array in :data:`mr_strut_model.frames.DAQ_CHANNELS` order (absolute time
and running sample index included).  It blocks until the samples exist: the DAQ clock on the
rig, the wall clock for the sim twin in real-time mode, not at all in as-fast-as-possible mode.
``safe()`` drives 0 A at once; ``close()`` drives 0 A and releases the hardware.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np


class Backend(ABC):
    name: str = "base"

    def __init__(self, sample_rate_hz: float = 10_000.0, frame_samples: int = 10):
        self.sample_rate_hz = float(sample_rate_hz)
        self.frame_samples = int(frame_samples)
        self.samples_lost = 0  # samples the backend could not deliver (DAQ overruns)
        self.frames_late = 0   # blocks delivered more than one frame after their last sample

    @abstractmethod
    def open(self) -> None:
        """Start acquisition (sample 0 is taken now); the coil is at 0 A."""

    @abstractmethod
    def exchange(self, current_a: np.ndarray, x_demand_m: np.ndarray, v_demand_m_s: np.ndarray) -> np.ndarray:
        """Apply the demands for the next block and return that block (see module doc)."""

    @abstractmethod
    def safe(self) -> None:
        """Drive the coil current demand to 0 A immediately."""

    @abstractmethod
    def close(self) -> None:
        """0 A, stop acquisition, release resources (idempotent)."""

    def describe(self) -> dict[str, object]:
        return {"backend": self.name, "sample_rate_hz": self.sample_rate_hz, "frame_samples": self.frame_samples}
