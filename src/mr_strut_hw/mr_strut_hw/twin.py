"""The sim twin's truth (ROS-free): the mr_strut_model physics with a hidden truth config.

A truth config (YAML, ``share/mr_strut_hw/config/truth_*.yaml``) names the base parameter set, the
effects switched on in the truth and their parameters, the integrator step, and the sensor model.
The model side never reads these files: what the twin hides there is what the workbench must find.

:class:`Twin` turns actuator demand + coil current demand into DAQ samples: the actuator is ideal
(displacement and velocity follow the demand), the current-controlled amplifier passes the demand
through (the 1.8 ms yield-stress lag, Eq 7, is the model's tau_m state), the strut is
``mr_strut_model.strut.Simulator`` and the readings go through :class:`~mr_strut_hw.sensor.SensorModel`.

A liquid carries no tension, so every truth the twin runs has the vapour-pressure floor (the
physics of the ``cavitation`` effect, ``P_abs = max(P_abs, p_vap)`` in both chambers) whatever
effects its config names: :attr:`TruthConfig.params` is the config as written (what a campaign
hides from the model), :attr:`TruthConfig.physics_params` what the twin integrates.  A config sets
the floor with ``truth.parameters.p_vap_pa`` (absolute Pa, above 0); the model side still
adds or leaves out ``cavitation`` like any other effect.  ``truth.effects_from`` (plug-in files or
folders, relative to the config) loads effects from outside mr_strut_model first, so a campaign can
hide physics the model side does not load by default.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mr_strut_model.effects import get_effect
from mr_strut_model.frames import DAQ_CHANNELS
from mr_strut_model.params import ConfigError, ParameterSet, load_parameter_set
from mr_strut_model.plugins import load_from
from mr_strut_model.strut import METHODS, Simulator, StrutModel

from .config import config_dirs, find_config, number, read_yaml, section, string
from .errors import HwConfigError
from .sensor import SensorModel

CH = {name: k for k, name in enumerate(DAQ_CHANNELS)}
FLOOR_EFFECT = "cavitation"        # the effect whose physics (the vapour-pressure floor) every truth has
FLOOR_PARAMETER = "p_vap_pa"


def default_vapour_pressure_pa() -> float:
    """The floor's absolute pressure [Pa] when a config does not set it: the effect's declared default."""
    eff = get_effect(FLOOR_EFFECT)
    return float(next(p.default for p in eff.parameters if p.name == FLOOR_PARAMETER))


def with_vapour_floor(params: ParameterSet, p_vap_pa: float) -> ParameterSet:
    """``params`` with the vapour-pressure floor at ``p_vap_pa`` (absolute) switched on."""
    ps = params.with_effects(list(params.effects) + [FLOOR_EFFECT])
    ps.set(FLOOR_PARAMETER, float(p_vap_pa))
    return ps


@dataclass
class TruthConfig:
    params: ParameterSet
    form: str
    max_step_s: float
    sensor: SensorModel
    source: str
    raw: dict[str, Any] = field(default_factory=dict)
    method: str = "rk4"  # the kernel's integrator (mr_strut_model.strut.METHODS)
    vapour_pressure_pa: float = field(default_factory=default_vapour_pressure_pa)  # absolute floor [Pa]

    @property
    def physics_params(self) -> ParameterSet:
        """What the twin integrates: :attr:`params` with the vapour-pressure floor, so the liquid
        never goes into tension (a config naming ``cavitation`` keeps its own p_vap_pa)."""
        if FLOOR_EFFECT in self.params.effects:
            return self.params
        return with_vapour_floor(self.params, self.vapour_pressure_pa)

    def provenance(self) -> str:
        """Where the truth came from, for a bag's custom_data: a packaged config by its file name
        (the same in every clone and install, so regenerated reference bags are identical), any
        other file by its path."""
        src = Path(self.source)
        packaged = any(src.resolve().parent == d.resolve() for d in config_dirs() if d.is_dir())
        return src.name if packaged else self.source

    def describe(self) -> dict[str, Any]:
        """What goes into a bag's custom_data: the file's content plus the resolved truth values."""
        return {"source": self.provenance(), "config": self.raw, "effects": list(self.params.effects),
                "values": dict(self.params.values), "form": self.form, "max_step_s": self.max_step_s,
                "method": self.method, "vapour_pressure_pa": self.vapour_pressure_pa,
                "physics_effects": list(self.physics_params.effects)}

    def describe_json(self) -> str:
        return json.dumps(self.describe(), sort_keys=True)


def _param_overrides(data: dict[str, Any], where: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in (data or {}).items():
        out[str(k)] = v["value"] if isinstance(v, dict) and "value" in v else v
    return out


def load_truth(spec: str | Path = "truth_default.yaml", ideal_sensor: bool = False) -> TruthConfig:
    """Read a truth config by name or path; ConfigError naming the file for any problem."""
    path = find_config(spec)
    where = str(path)
    data = read_yaml(path)
    truth = section(data, "truth", where)
    base = string(truth, "params", f"{where}: truth", default="identified")
    if base not in ("initial", "identified"):
        bp = Path(base)
        base = str(bp if bp.is_absolute() else (path.parent / bp))
    plugins = truth.get("effects_from") or []
    if not isinstance(plugins, list) or not all(isinstance(e, str) for e in plugins):
        raise HwConfigError(f"{where}: truth.effects_from must be a list of plug-in files or folders")
    if plugins:  # the twin can hide physics the model side does not load by default
        try:
            load_from([Path(e) if Path(e).is_absolute() else path.parent / e for e in plugins])
        except ConfigError as exc:
            raise HwConfigError(f"{where}: truth.effects_from: {exc}") from None
    effects = truth.get("effects") or []
    if not isinstance(effects, list) or not all(isinstance(e, str) for e in effects):
        raise HwConfigError(f"{where}: truth.effects must be a list of effect names")
    if not isinstance(truth.get("parameters") or {}, dict):
        raise HwConfigError(f"{where}: truth.parameters must be a mapping name: value")
    overrides = _param_overrides(truth.get("parameters") or {}, where)
    # the floor's pressure may be set without naming the effect: it is part of every truth
    p_vap = overrides.get(FLOOR_PARAMETER, default_vapour_pressure_pa())
    if FLOOR_EFFECT not in effects:
        overrides.pop(FLOOR_PARAMETER, None)
    try:
        params = load_parameter_set(base, effects=effects, overrides=overrides)
        p_vap = float(params.values.get(FLOOR_PARAMETER, p_vap))
        if not (math.isfinite(p_vap) and p_vap > 0.0):
            raise ConfigError(f"{FLOOR_PARAMETER} {p_vap:g} Pa: the vapour pressure is an absolute pressure "
                              "above 0 (a liquid carries no tension)")
        with_vapour_floor(params, p_vap)  # the bounds of p_vap_pa, checked here rather than at the first run
    except (ConfigError, TypeError, ValueError) as exc:
        raise HwConfigError(f"{where}: truth: {exc}") from None
    form = string(truth, "form", f"{where}: truth", default="mass")
    if form not in ("mass", "constant_density"):
        raise HwConfigError(f"{where}: truth.form '{form}' is not 'mass' or 'constant_density'")
    step = number(truth, "max_step_s", f"{where}: truth", default=25e-6, lower=1e-7, upper=1e-3)
    method = string(truth, "method", f"{where}: truth", default="rk4")
    if method not in METHODS:
        raise HwConfigError(f"{where}: truth.method '{method}' is not one of {', '.join(METHODS)}")
    sensor = SensorModel.ideal_model() if ideal_sensor else SensorModel.from_mapping(
        section(data, "sensor", where, required=False), f"{where}: sensor")
    return TruthConfig(params, form, step, sensor, where, json.loads(json.dumps(dict(data))), method, p_vap)


def make_model(truth: TruthConfig) -> StrutModel:
    """The truth's strut model, vapour-pressure floor included (compiles the kernel of its effect
    combination on first use)."""
    return StrutModel(truth.physics_params, form=truth.form, max_step_s=truth.max_step_s, method=truth.method)


class Twin:
    """Strut truth + sensors, advanced block by block from sample index 0."""

    def __init__(self, truth: TruthConfig, fs_hz: float = 10_000.0, t0_s: float = 0.0,
                 model: StrutModel | None = None):
        self.truth = truth
        self.fs_hz = float(fs_hz)
        self.t0_s = float(t0_s)  # absolute time of sample 0 [s since the epoch]
        self.model = model if model is not None else make_model(truth)
        self.sim: Simulator | None = None
        self.index = 0  # next sample index

    def step(self, x_demand_m: np.ndarray, v_demand_m_s: np.ndarray, current_cmd_a: np.ndarray) -> np.ndarray:
        """The next N samples as a (len(DAQ_CHANNELS), N) block, channel-major in DAQ_CHANNELS order."""
        x = np.asarray(x_demand_m, dtype=float)
        v = np.asarray(v_demand_m_s, dtype=float)
        i_cmd = np.asarray(current_cmd_a, dtype=float)
        n = x.size
        idx = self.index + np.arange(n)
        t_rel = idx / self.fs_hz
        current = i_cmd  # current-controlled amplifier: the current follows the demand (lag is in tau_y)
        if self.sim is None:
            first = self.model.simulate(t_rel[:1], x[:1], v[:1], current[:1])
            self.sim = Simulator(self.model, float(x[0]), float(current[0]), float(t_rel[0]), float(v[0]))
            rest = self.sim.step(t_rel[1:], x[1:], v[1:], current[1:]) if n > 1 else None
            p_f = np.concatenate([first.p_fluid_pa, rest.p_fluid_pa]) if rest is not None else first.p_fluid_pa
            p_g = np.concatenate([first.p_gas_pa, rest.p_gas_pa]) if rest is not None else first.p_gas_pa
            f = np.concatenate([first.force_n, rest.force_n]) if rest is not None else first.force_n
        else:
            pr = self.sim.step(t_rel, x, v, current)
            p_f, p_g, f = pr.p_fluid_pa, pr.p_gas_pa, pr.force_n
        sensed = self.truth.sensor.apply({"displacement_m": x, "current_a": current, "p_fluid_pa": p_f,
                                          "p_gas_pa": p_g, "force_n": f})
        block = np.empty((len(DAQ_CHANNELS), n))
        block[CH["time_s"]] = self.t0_s + t_rel
        block[CH["sample_index"]] = idx
        block[CH["displacement_m"]] = sensed["displacement_m"]
        block[CH["velocity_m_s"]] = v
        block[CH["current_a"]] = sensed["current_a"]
        block[CH["current_cmd_a"]] = i_cmd
        block[CH["p_fluid_pa"]] = sensed["p_fluid_pa"]
        block[CH["p_gas_pa"]] = sensed["p_gas_pa"]
        block[CH["force_n"]] = sensed["force_n"]
        block[CH["x_demand_m"]] = x
        self.index += n
        return block
