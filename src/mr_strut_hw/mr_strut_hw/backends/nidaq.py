"""The real rig through NI-DAQmx (the ``nidaqmx`` package), imported only when this backend opens.

Hardware-timed analog inputs at 10 kHz (displacement LVDT, fluid and gas pressure transducers,
load cell, amplifier current monitor) and two analog outputs (the Kepco BOP current demand, the
actuator's displacement demand).  Physical channel names, voltage ranges and the linear scaling
volts <-> SI come from YAML (``share/mr_strut_hw/config/nidaq.yaml``).  The configuration and the
scaling are plain Python and unit-tested; only :meth:`NidaqBackend.open` and the exchange touch
the driver.  Velocity is not measured: it is a backward difference of the displacement.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mr_strut_model.frames import DAQ_CHANNELS

from ..config import find_config, number, pair, read_yaml, section, string
from ..errors import BackendError, HwConfigError
from .base import Backend

AI_CHANNELS = ("displacement_m", "p_fluid_pa", "p_gas_pa", "force_n", "current_a")
AO_CHANNELS = ("current_cmd_a", "x_demand_m")
CH = {name: k for k, name in enumerate(DAQ_CHANNELS)}


@dataclass(frozen=True)
class ScaledChannel:
    """SI value = offset + slope * volts (AI); volts = (SI - offset) / slope (AO)."""

    name: str
    physical: str
    slope: float          # SI unit per volt
    offset: float         # SI value at 0 V
    volts: tuple[float, float]

    def to_si(self, volts: np.ndarray) -> np.ndarray:
        return self.offset + self.slope * np.asarray(volts, dtype=float)

    def to_volts(self, si: np.ndarray) -> np.ndarray:
        """Demand in volts, clipped to the channel's output range (never beyond the DAQ's limits)."""
        v = (np.asarray(si, dtype=float) - self.offset) / self.slope
        return np.clip(v, self.volts[0], self.volts[1])


@dataclass(frozen=True)
class NidaqConfig:
    device: str
    sample_rate_hz: float
    ai: dict[str, ScaledChannel]
    ao: dict[str, ScaledChannel]
    terminal: str
    source: str

    def scale_inputs(self, raw_volts: np.ndarray) -> dict[str, np.ndarray]:
        """(5, N) volts in AI_CHANNELS order -> SI per channel."""
        raw = np.asarray(raw_volts, dtype=float)
        if raw.ndim != 2 or raw.shape[0] != len(AI_CHANNELS):
            raise BackendError(f"nidaq: read {raw.shape}, expected ({len(AI_CHANNELS)}, N)")
        return {name: self.ai[name].to_si(raw[k]) for k, name in enumerate(AI_CHANNELS)}

    def output_volts(self, current_a: np.ndarray, x_demand_m: np.ndarray) -> np.ndarray:
        """(2, N) volts for the AO task: amplifier current demand, actuator displacement demand."""
        return np.vstack([self.ao["current_cmd_a"].to_volts(current_a), self.ao["x_demand_m"].to_volts(x_demand_m)])


def _channel(spec: Any, name: str, where: str) -> ScaledChannel:
    w = f"{where}: channel '{name}'"
    if not isinstance(spec, dict):
        raise HwConfigError(f"{w} must be a mapping with physical, slope, offset, volts")
    slope = number(spec, "slope", w)
    if slope == 0:
        raise HwConfigError(f"{w}: 'slope' must not be 0")
    return ScaledChannel(name, string(spec, "physical", w), slope, number(spec, "offset", w, default=0.0),
                         pair(spec, "volts", w))


def load_nidaq_config(spec: str | Path = "nidaq.yaml") -> NidaqConfig:
    path = find_config(spec)
    where = str(path)
    data = read_yaml(path)
    dev = string(data, "device", where)
    rate = number(data, "sample_rate_hz", where, default=10_000.0, lower=1.0, upper=1e6)
    ai_sec = section(data, "ai", where)
    ao_sec = section(data, "ao", where)
    for needed, sec, kind in ((AI_CHANNELS, ai_sec, "ai"), (AO_CHANNELS, ao_sec, "ao")):
        missing = [c for c in needed if c not in sec]
        if missing:
            raise HwConfigError(f"{where}: {kind} is missing channel(s) {', '.join(missing)}")
        extra = [c for c in sec if c not in needed]
        if extra:
            raise HwConfigError(f"{where}: {kind} has unknown channel(s) {', '.join(map(str, extra))}")
    ai = {c: _channel(ai_sec[c], c, f"{where}: ai") for c in AI_CHANNELS}
    ao = {c: _channel(ao_sec[c], c, f"{where}: ao") for c in AO_CHANNELS}
    term = string(data, "terminal", where, default="DIFF")
    if term not in ("DIFF", "RSE", "NRSE", "PSEUDO_DIFF"):
        raise HwConfigError(f"{where}: terminal '{term}' is not DIFF, RSE, NRSE or PSEUDO_DIFF")
    return NidaqConfig(dev, rate, ai, ao, term, where)


class NidaqBackend(Backend):
    """AI task (hardware clock, continuous) + AO task (on-demand writes of the present demand)."""

    name = "nidaq"

    def __init__(self, nidaq_config: str | Path | NidaqConfig = "nidaq.yaml", sample_rate_hz: float = 10_000.0,
                 frame_samples: int = 10, **_ignored: Any):
        super().__init__(sample_rate_hz, frame_samples)
        self.config = nidaq_config if isinstance(nidaq_config, NidaqConfig) else load_nidaq_config(nidaq_config)
        if abs(self.config.sample_rate_hz - self.sample_rate_hz) > 1e-9:
            raise HwConfigError(f"{self.config.source}: sample_rate_hz {self.config.sample_rate_hz:g} differs from the "
                                f"node's {self.sample_rate_hz:g}")
        self._ai = self._ao = None
        self._index = 0
        self._t0 = 0.0
        self._last_x: float | None = None

    def open(self) -> None:
        try:
            import nidaqmx  # noqa: PLC0415 - only when this backend is selected
            from nidaqmx.constants import AcquisitionType, TerminalConfiguration
        except ImportError:
            raise BackendError("nidaq backend: the 'nidaqmx' package is not installed (pip install nidaqmx, "
                               "plus NI-DAQmx drivers)") from None
        cfg = self.config
        term = getattr(TerminalConfiguration, cfg.terminal, TerminalConfiguration.DEFAULT)
        ai = nidaqmx.Task("mr_strut_ai")
        for name in AI_CHANNELS:
            ch = cfg.ai[name]
            ai.ai_channels.add_ai_voltage_chan(ch.physical, terminal_config=term, min_val=ch.volts[0],
                                               max_val=ch.volts[1])
        ai.timing.cfg_samp_clk_timing(cfg.sample_rate_hz, sample_mode=AcquisitionType.CONTINUOUS,
                                      samps_per_chan=max(10 * self.frame_samples, int(cfg.sample_rate_hz)))
        ao = nidaqmx.Task("mr_strut_ao")
        for name in AO_CHANNELS:
            ch = cfg.ao[name]
            ao.ao_channels.add_ao_voltage_chan(ch.physical, min_val=ch.volts[0], max_val=ch.volts[1])
        self._ai, self._ao = ai, ao
        self.safe()
        self._index = 0
        self._t0 = time.time()
        ai.start()

    def exchange(self, current_a: np.ndarray, x_demand_m: np.ndarray, v_demand_m_s: np.ndarray) -> np.ndarray:
        if self._ai is None or self._ao is None:
            raise BackendError("nidaq backend: exchange() before open()")
        volts = self.config.output_volts(np.asarray(current_a)[-1:], np.asarray(x_demand_m)[-1:])
        self._ao.write([float(volts[0, 0]), float(volts[1, 0])], auto_start=True)
        try:
            raw = np.asarray(self._ai.read(number_of_samples_per_channel=self.frame_samples, timeout=1.0))
        except Exception as exc:  # driver errors: buffer overrun, timeout, device removed
            self.safe()
            first = str(exc).splitlines()[0] if str(exc) else ""
            raise BackendError(f"nidaq backend: read failed ({type(exc).__name__}: {first})") from None
        return self.assemble(raw, np.asarray(current_a, float), np.asarray(x_demand_m, float))

    def assemble(self, raw_volts: np.ndarray, current_cmd_a: np.ndarray, x_demand_m: np.ndarray) -> np.ndarray:
        """DAQ block from one AI read (volts) and the demands sent; pure, so tests run it without hardware."""
        si = self.config.scale_inputs(raw_volts)
        n = si["displacement_m"].size
        idx = self._index + np.arange(n)
        x = si["displacement_m"]
        prev = x[0] if self._last_x is None else self._last_x
        vel = np.diff(np.concatenate([[prev], x])) * self.sample_rate_hz
        self._last_x = float(x[-1])
        block = np.empty((len(DAQ_CHANNELS), n))
        block[CH["time_s"]] = self._t0 + idx / self.sample_rate_hz
        block[CH["sample_index"]] = idx
        block[CH["displacement_m"]] = x
        block[CH["velocity_m_s"]] = vel
        block[CH["current_a"]] = si["current_a"]
        block[CH["current_cmd_a"]] = current_cmd_a if current_cmd_a.size in (1, n) else current_cmd_a[-1]
        block[CH["p_fluid_pa"]] = si["p_fluid_pa"]
        block[CH["p_gas_pa"]] = si["p_gas_pa"]
        block[CH["force_n"]] = si["force_n"]
        block[CH["x_demand_m"]] = x_demand_m if x_demand_m.size in (1, n) else x_demand_m[-1]
        self._index += n
        return block

    def safe(self) -> None:
        if self._ao is not None:
            v0 = float(self.config.ao["current_cmd_a"].to_volts(np.zeros(1))[0])
            x_hold = self._last_x if self._last_x is not None else 0.0
            vx = float(self.config.ao["x_demand_m"].to_volts(np.array([x_hold]))[0])
            try:
                self._ao.write([v0, vx], auto_start=True)
            except Exception:  # nothing else can be done from here; close() retries
                pass

    def close(self) -> None:
        self.safe()
        for task in (self._ai, self._ao):
            if task is not None:
                try:
                    task.stop()
                    task.close()
                except Exception:
                    pass
        self._ai = self._ao = None

    def describe(self) -> dict[str, object]:
        d = super().describe()
        d.update({"device": self.config.device, "config": self.config.source})
        return d
