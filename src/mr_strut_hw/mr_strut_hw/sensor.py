"""Sensor model of the sim twin (ROS-free): what the rig's transducers and DAQ make of the truth.

Per channel: additive Gaussian noise (std in the channel's unit), an ADC of ``bits`` bits over the
transducer range [low, high] (LSB = (high - low) / (2^bits - 1)), saturation at the range ends.
The pressure transducers are 0-21 MPa gauge (docs/model.md section 2, paper section 4); a channel
with ``bits: 0`` and ``noise_std: 0`` passes the truth through untouched.  Seedable: the same seed
gives the same noise sample for sample, however the samples are chunked.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import integer, number, pair, section
from .errors import HwConfigError

SENSED_CHANNELS = ("displacement_m", "current_a", "p_fluid_pa", "p_gas_pa", "force_n")


@dataclass(frozen=True)
class ChannelSensor:
    """One transducer + ADC channel (SI units of the channel)."""

    name: str
    noise_std: float = 0.0
    low: float = -np.inf
    high: float = np.inf
    bits: int = 0

    @property
    def lsb(self) -> float:
        return (self.high - self.low) / (2 ** self.bits - 1) if self.bits else 0.0

    @property
    def ideal(self) -> bool:
        return self.noise_std == 0.0 and self.bits == 0 and not np.isfinite(self.low) and not np.isfinite(self.high)

    def apply(self, truth: np.ndarray, noise: np.ndarray | None) -> np.ndarray:
        # np.maximum / np.minimum in place rather than np.clip: the same values, and the twin
        # applies this to five channels of every 10-sample frame, where np.clip's Python-side
        # dispatch was a third of the sensor model's cost
        y = np.asarray(truth, dtype=float)
        if noise is not None and self.noise_std > 0:
            y = y + self.noise_std * noise
        if self.bits:
            lsb = self.lsb
            code = np.rint((y - self.low) / lsb)
            np.maximum(code, 0.0, out=code)
            np.minimum(code, float(2 ** self.bits - 1), out=code)
            return self.low + code * lsb
        return np.minimum(np.maximum(y, self.low), self.high)


class SensorModel:
    """All sensed channels; ``apply(channels)`` maps truth to readings, drawing noise from one stream."""

    def __init__(self, channels: Mapping[str, ChannelSensor], seed: int | None = 0):
        self.channels = dict(channels)
        self.seed = seed
        self.restart()

    def restart(self, stream: str = "") -> None:
        """Start the noise afresh for one recording: the noise then depends on (seed, stream) only,
        not on which recordings this model served before (a campaign run in parallel processes
        gives the same bags whatever test each process happens to take).  One generator per
        channel: the noise does not depend on how the samples are chunked either."""
        entropy = None if self.seed is None else [int(self.seed), zlib.crc32(stream.encode("utf-8"))]
        seqs = np.random.SeedSequence(entropy).spawn(len(SENSED_CHANNELS))
        self._rng = {name: np.random.default_rng(sq) for name, sq in zip(SENSED_CHANNELS, seqs)}

    @property
    def ideal(self) -> bool:
        return all(c.ideal for c in self.channels.values())

    def apply(self, truth: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = dict(truth)
        n = next(iter(truth.values())).size
        for name in SENSED_CHANNELS:
            c = self.channels.get(name)
            if c is None or name not in truth:
                continue
            noise = self._rng[name].standard_normal(n) if c.noise_std > 0 else None
            out[name] = c.apply(truth[name], noise)
        return out

    @classmethod
    def ideal_model(cls) -> "SensorModel":
        return cls({}, seed=None)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str) -> "SensorModel":
        """From the ``sensor`` section of a truth config: ``seed`` and ``channels: {name: {...}}``."""
        seed = integer(data, "seed", where, default=0, lower=0)
        chans = section(data, "channels", where, required=False)
        out: dict[str, ChannelSensor] = {}
        for name, spec in chans.items():
            w = f"{where}: sensor channel '{name}'"
            if name not in SENSED_CHANNELS:
                raise HwConfigError(f"{where}: unknown sensor channel '{name}' (known: {', '.join(SENSED_CHANNELS)})")
            if not isinstance(spec, Mapping):
                raise HwConfigError(f"{w} must be a mapping")
            lo, hi = pair(spec, "range", w) if "range" in spec else (-np.inf, np.inf)
            bits = integer(spec, "bits", w, default=0, lower=0, upper=32)
            if bits and not np.isfinite(lo):
                raise HwConfigError(f"{w}: 'bits' needs a finite 'range'")
            out[name] = ChannelSensor(name, number(spec, "noise_std", w, default=0.0, lower=0.0), lo, hi, bits)
        return cls(out, seed)
