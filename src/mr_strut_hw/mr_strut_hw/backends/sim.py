"""The sim twin backend: :class:`~mr_strut_hw.twin.Twin` paced by the wall clock or as fast as possible."""

from __future__ import annotations

import time

import numpy as np

from mr_strut_model.strut import StrutModel

from ..twin import TruthConfig, Twin, load_truth, make_model
from .base import Backend


class SimBackend(Backend):
    name = "sim"

    def __init__(self, truth: TruthConfig | str = "truth_default.yaml", sample_rate_hz: float = 10_000.0,
                 frame_samples: int = 10, realtime: bool = True, t0_s: float | None = None,
                 ideal_sensor: bool = False, model: StrutModel | None = None):
        super().__init__(sample_rate_hz, frame_samples)
        self.truth = truth if isinstance(truth, TruthConfig) else load_truth(truth, ideal_sensor=ideal_sensor)
        self.model = model if model is not None else make_model(self.truth)
        self.realtime = bool(realtime)
        self.t0_fixed = t0_s
        self.twin: Twin | None = None
        self.current_a = 0.0  # the amplifier's present demand
        self._mono0 = 0.0
        self.max_latency_s = 0.0

    def open(self) -> None:
        self.model.warm_up()  # before the clock starts: the first block must not be born late
        t0 = time.time() if self.t0_fixed is None else float(self.t0_fixed)
        self._mono0 = time.monotonic()
        self.twin = Twin(self.truth, self.sample_rate_hz, t0, self.model)
        self.current_a = 0.0

    def exchange(self, current_a: np.ndarray, x_demand_m: np.ndarray, v_demand_m_s: np.ndarray) -> np.ndarray:
        if self.twin is None:
            raise RuntimeError("sim backend: exchange() before open()")
        cur = np.asarray(current_a, dtype=float)
        self.current_a = float(cur[-1]) if cur.size else 0.0
        block = self.twin.step(x_demand_m, v_demand_m_s, cur)
        if self.realtime:
            due = self._mono0 + (self.twin.index - 1) / self.sample_rate_hz  # time of the block's last sample
            now = time.monotonic()
            if now < due:
                time.sleep(due - now)
                now = time.monotonic()
            late = now - due
            self.max_latency_s = max(self.max_latency_s, late)
            if late > self.frame_samples / self.sample_rate_hz:
                self.frames_late += 1
        return block

    def safe(self) -> None:
        self.current_a = 0.0

    def close(self) -> None:
        self.current_a = 0.0
        self.twin = None

    def describe(self) -> dict[str, object]:
        d = super().describe()
        d.update({"realtime": self.realtime, "truth": self.truth.source, "effects": list(self.truth.params.effects)})
        return d
