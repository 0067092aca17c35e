"""Semi-active current control laws for the MR strut (ROS-free).

One control update (:meth:`CurrentController.update`) takes the latest measured sample and the
observer state and returns the coil current to command.  Modes:

* ``passive``: a constant current.
* ``dp_tracking``: track a valve pressure-drop reference dP_ref(t) = P2 - P1 [Pa].
* ``force_tracking``: track a strut-force reference F_ref(t) [N]; Eq 1 turns it into
  dP_ref = (F_ref - P1 a1o) / a2i with the measured gas pressure P1 (gauge).
* ``constant_force``: the "ideal absorber" for a landing impact: the force that absorbs the
  kinetic energy 1/2 m v^2 over the stroke that is left, F = m v^2 / (2 (x_end - x)), held
  constant as long as the prediction holds, on compression; 0 A (min current) on extension.

Tracking modes share one pipeline:

1. feed-forward: the yield stress that gives dP_ref at the current valve flow Q (the observer's
   estimate) from the inverted valve map (Eq 6, :mod:`valve_inverse`), with the reference
   looked up ``preview_s`` ahead to cover the transport delay (sample -> command applied);
2. feedback: PI on the pressure-drop error, scaled into yield-stress units by the valve's
   sensitivity d dP / d tau_y, integrator frozen while saturated or without flow, and held
   (no new error fed back) for samples that arrive later than ``max_frame_age_s``: with a
   transport delay far beyond the design's ~2 ms the PI loop would go unstable;
3. cavitation guard: on extension the pressure drop may not pull chamber 2 below
   ``p_min_abs_pa`` (absolute), P2 = P1 - |dP| >= p_min, so tau is capped accordingly;
4. lag compensation (:mod:`lag`): the model-based inverse of G(s) = 1/(tau_m s + 1);
5. the inverse tau_ss(I) curve, then current clamp [i_min, i_max] and rate limit.

Every update reports whether the reference was out of reach (saturated, never commanded past
the limit), whether the guard acted, and whether the rate limit or clamp acted.

SI units throughout.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from mr_strut_model.params import read_yaml_mapping

from .lag import LagCompensator
from .valve_inverse import ValveInverse

MODES = ("passive", "dp_tracking", "force_tracking", "constant_force")
REFERENCE_KINDS = ("constant", "sine", "square")


class ControllerConfigError(ValueError):
    """Bad controller configuration; one line naming the key and the problem."""


@dataclass
class Reference:
    """A reference signal r(t) = offset + amplitude * wave(2 pi f (t - start)), r = offset before start.

    Units are the tracked quantity's (Pa for dP, N for force).
    """

    kind: str = "constant"
    offset: float = 0.0
    amplitude: float = 0.0
    frequency_hz: float = 0.0
    start_s: float = 0.0

    def value(self, t_s: float) -> float:
        """Reference at time t_s [s] since the mode was entered."""
        tt = t_s - self.start_s
        if self.kind == "constant" or tt < 0.0 or self.frequency_hz <= 0.0:
            return self.offset
        ph = 2.0 * math.pi * self.frequency_hz * tt
        if self.kind == "sine":
            return self.offset + self.amplitude * math.sin(ph)
        return self.offset + self.amplitude * (1.0 if math.sin(ph) >= 0.0 else -1.0)


@dataclass
class ControllerConfig:
    """Everything the control law needs; loaded from YAML (see config/controller.yaml)."""

    mode: str = "passive"
    model_params: str = "identified"
    passive_current_a: float = 0.5
    safe_current_a: float = 0.0
    i_min_a: float = 0.0
    i_max_a: float = 2.39
    rate_limit_a_per_s: float = 2000.0
    stale_timeout_s: float = 0.05
    max_frame_age_s: float = 0.01
    wait_for_state: bool = False
    lag_compensation: bool = True
    tau_m_s: float = 1.8e-3
    lag_horizon_s: float = 1.0e-3
    preview_s: float = 1.5e-3
    flow_source: str = "observer"
    kp: float = 0.3
    ki_per_s: float = 150.0
    q_min_m3_s: float = 2e-6
    cavitation_guard: bool = True
    p_min_abs_pa: float = 50e3
    dp_reference: Reference = field(default_factory=lambda: Reference("constant", 0.8e6))
    force_reference: Reference = field(default_factory=lambda: Reference("constant", 1500.0))
    absorber_mass_kg: float = 50.0
    absorber_x_end_m: float = 0.055
    absorber_v_min_m_s: float = 0.01

    def validate(self, where: str = "controller config") -> ControllerConfig:
        def bad(key: str, why: str) -> ControllerConfigError:
            return ControllerConfigError(f"{where}: '{key}' {why}")

        if self.mode not in MODES:
            raise bad("mode", f"= '{self.mode}' is not one of {', '.join(MODES)}")
        if self.flow_source not in ("observer", "velocity"):
            raise bad("flow_source", f"= '{self.flow_source}' is not 'observer' or 'velocity'")
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise bad(f.name, f"= {v} is not finite")
        if not 0.0 <= self.i_min_a <= self.i_max_a <= 10.0:
            raise bad("i_max_a", f"limits [{self.i_min_a}, {self.i_max_a}] A must satisfy 0 <= i_min <= i_max <= 10")
        for key in ("passive_current_a", "safe_current_a"):
            v = getattr(self, key)
            if not self.i_min_a <= v <= self.i_max_a:
                raise bad(key, f"= {v} A is outside [{self.i_min_a}, {self.i_max_a}] A")
        for key in ("rate_limit_a_per_s", "stale_timeout_s", "max_frame_age_s", "tau_m_s", "lag_horizon_s",
                    "absorber_mass_kg", "absorber_x_end_m"):
            if getattr(self, key) <= 0.0:
                raise bad(key, f"= {getattr(self, key)} must be > 0")
        for key in ("preview_s", "kp", "ki_per_s", "q_min_m3_s", "p_min_abs_pa", "absorber_v_min_m_s"):
            if getattr(self, key) < 0.0:
                raise bad(key, f"= {getattr(self, key)} must be >= 0")
        for key in ("dp_reference", "force_reference"):
            r = getattr(self, key)
            if r.kind not in REFERENCE_KINDS:
                raise bad(f"{key}.kind", f"= '{r.kind}' is not one of {', '.join(REFERENCE_KINDS)}")
            if r.frequency_hz < 0.0 or not all(math.isfinite(v) for v in (r.offset, r.amplitude, r.frequency_hz,
                                                                          r.start_s)):
                raise bad(key, "needs finite offset/amplitude/start and frequency_hz >= 0")
        return self

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "controller config") -> ControllerConfig:
        cfg = cls()
        known = {f.name: f for f in fields(cls)}
        for key, val in data.items():
            if key not in known:
                raise ControllerConfigError(f"{where}: unknown key '{key}' (known: {', '.join(known)})")
            if key in ("dp_reference", "force_reference"):
                if not isinstance(val, Mapping):
                    raise ControllerConfigError(f"{where}: '{key}' must be a mapping")
                unit = "pa" if key == "dp_reference" else "n"
                ref = Reference()
                for k2, v2 in val.items():
                    name = {f"offset_{unit}": "offset", f"amplitude_{unit}": "amplitude"}.get(k2, k2)
                    if name not in ("kind", "offset", "amplitude", "frequency_hz", "start_s"):
                        raise ControllerConfigError(f"{where}: unknown key '{key}.{k2}'")
                    setattr(ref, name, str(v2) if name == "kind" else _num(v2, f"{key}.{k2}", where))
                setattr(cfg, key, ref)
                continue
            default = getattr(cfg, key)
            if isinstance(default, bool):
                if not isinstance(val, bool):
                    raise ControllerConfigError(f"{where}: '{key}' = {val!r} must be true or false")
                setattr(cfg, key, val)
            elif isinstance(default, float):
                setattr(cfg, key, _num(val, key, where))
            else:
                setattr(cfg, key, str(val))
        return cfg.validate(where)

    @classmethod
    def from_yaml(cls, path: str | Path) -> ControllerConfig:
        """A flat settings mapping, or a ROS parameter file (``NODE: ros__parameters: {...}``,
        as config/controller.yaml is): its sections' parameters, merged in file order."""
        p = Path(path)
        data = read_yaml_mapping(p, ControllerConfigError)
        if data and all(isinstance(v, Mapping) and "ros__parameters" in v for v in data.values()):
            merged: dict[str, Any] = {}
            for section in data.values():
                merged.update(section["ros__parameters"] or {})
            data = merged
        return cls.from_mapping(data, str(p))


def _num(v: Any, key: str, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ControllerConfigError(f"{where}: '{key}' = {v!r} is not a number")
    return float(v)


@dataclass
class Measurement:
    """What one control update sees (SI; pressures gauge unless named _abs)."""

    time_s: float
    displacement_m: float
    velocity_m_s: float
    dp_pa: float              # measured P2 - P1
    p_gas_pa: float           # measured P1, gauge
    q_m3_s: float             # observer's valve flow estimate (2 -> 1 positive)
    p1_abs_pa: float          # observer's (or measured) absolute gas pressure
    late: bool = False        # the sample arrived later than max_frame_age_s: feed-forward only


@dataclass
class ControlOutput:
    """Result of one update."""

    current_a: float
    dp_ref_pa: float = math.nan
    tau_target_pa: float = 0.0
    tau_cmd_pa: float = 0.0
    saturation: int = 0        # -1 below / +1 above what the valve can produce, 0 reachable
    cavitation_guard: bool = False
    rate_limited: bool = False
    clamped: bool = False
    safe: bool = False


class CurrentController:
    """The control law; call :meth:`update` once per control period, :meth:`safe` when stale."""

    def __init__(self, cfg: ControllerConfig, valve: ValveInverse):
        self.cfg = cfg.validate()
        self.valve = valve
        self.lag = LagCompensator(cfg.tau_m_s, cfg.lag_horizon_s, cfg.lag_compensation)
        self.i_last_a = 0.0
        self.t_last_s: float | None = None
        self.t0_s: float | None = None
        self.integ_pa = 0.0
        self.counts = {"updates": 0, "saturated_high": 0, "saturated_low": 0, "cavitation_guard": 0,
                       "rate_limited": 0, "clamped": 0, "safe": 0, "late": 0}

    # -- mode ---------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self.cfg.mode

    def set_mode(self, mode: str) -> None:
        """Switch mode; unknown modes raise ControllerConfigError and change nothing."""
        if mode not in MODES:
            raise ControllerConfigError(f"unknown mode '{mode}'; known: {', '.join(MODES)}")
        self.cfg.mode = mode
        self.t0_s = None
        self.integ_pa = 0.0

    # -- limits -------------------------------------------------------------------------
    def _limit(self, i_a: float, dt_s: float, out: ControlOutput) -> float:
        cfg = self.cfg
        if not math.isfinite(i_a):
            i_a = cfg.safe_current_a
        if i_a > cfg.i_max_a or i_a < cfg.i_min_a:
            out.clamped = True
            i_a = min(max(i_a, cfg.i_min_a), cfg.i_max_a)
        step = cfg.rate_limit_a_per_s * max(dt_s, 0.0)
        if abs(i_a - self.i_last_a) > step:
            out.rate_limited = True
            i_a = self.i_last_a + math.copysign(step, i_a - self.i_last_a)
        return min(max(i_a, cfg.i_min_a), cfg.i_max_a)

    def _dt(self, t_s: float) -> float:
        dt = 0.0 if self.t_last_s is None else t_s - self.t_last_s
        self.t_last_s = t_s
        return max(dt, 0.0)

    def _send(self, i_a: float, dt_s: float, out: ControlOutput) -> ControlOutput:
        i_a = self._limit(i_a, dt_s, out)
        self.i_last_a = i_a
        self.lag.sent(self.valve.tau_ss_pa(i_a))
        out.current_a = i_a
        for key, flag in (("rate_limited", out.rate_limited), ("clamped", out.clamped), ("safe", out.safe),
                          ("cavitation_guard", out.cavitation_guard), ("saturated_high", out.saturation > 0),
                          ("saturated_low", out.saturation < 0)):
            self.counts[key] += int(bool(flag))
        self.counts["updates"] += 1
        return out

    def safe(self, t_s: float) -> ControlOutput:
        """Fallback when the observer or the DAQ is stale: the safe current (rate limited)."""
        dt = self._dt(t_s)
        self.lag.advance(dt)
        self.integ_pa = 0.0
        self.t0_s = None
        return self._send(self.cfg.safe_current_a, dt, ControlOutput(self.cfg.safe_current_a, safe=True))

    # -- the law ------------------------------------------------------------------------
    def dp_reference(self, m: Measurement, t_rel_s: float) -> float:
        """The pressure-drop reference [Pa] at time t_rel_s since the mode started."""
        cfg = self.cfg
        if cfg.mode == "dp_tracking":
            return cfg.dp_reference.value(t_rel_s)
        if cfg.mode == "force_tracking":
            return self.valve.dp_for_force(cfg.force_reference.value(t_rel_s), m.p_gas_pa)
        if cfg.mode == "constant_force":
            v = m.velocity_m_s
            if v <= cfg.absorber_v_min_m_s:
                return 0.0
            left = max(cfg.absorber_x_end_m - m.displacement_m, 1e-4)
            force = cfg.absorber_mass_kg * v * v / (2.0 * left)
            return max(self.valve.dp_for_force(force, m.p_gas_pa), 0.0)
        return math.nan

    def update(self, m: Measurement) -> ControlOutput:
        """One control period on a fresh measurement; returns the current to command."""
        cfg = self.cfg
        dt = self._dt(m.time_s)
        self.lag.advance(dt)
        valve = self.valve
        q = m.q_m3_s if cfg.flow_source == "observer" else valve.a2i_m2 * m.velocity_m_s
        if not all(math.isfinite(v) for v in (q, m.dp_pa, m.p_gas_pa, m.p1_abs_pa, m.velocity_m_s,
                                               m.displacement_m)):
            return self.safe(m.time_s)
        out = ControlOutput(0.0)
        tau_cap = valve.tau_max_pa
        if cfg.cavitation_guard and q < 0.0:
            # extension: P2 = P1 - |dP| must stay above p_min (absolute)
            dp_cav = max(m.p1_abs_pa - cfg.p_min_abs_pa, 0.0)
            tau_cav, flag = valve.tau_for_dp(-dp_cav, q)
            tau_cap = min(tau_cap, tau_cav if flag >= 0 else 0.0)
        if cfg.mode == "passive":
            tau_target = valve.tau_ss_pa(cfg.passive_current_a)
            if tau_target > tau_cap:
                out.cavitation_guard = True
                tau_target = tau_cap
            out.tau_target_pa = tau_target
            out.tau_cmd_pa = tau_target
            i_cmd = cfg.passive_current_a if not out.cavitation_guard else valve.current_for_tau_a(tau_target)
            return self._send(i_cmd, dt, out)
        if self.t0_s is None:
            self.t0_s = m.time_s
            self.integ_pa = 0.0
        t_rel = m.time_s - self.t0_s
        dp_now = self.dp_reference(m, t_rel)
        dp_ahead = self.dp_reference(m, t_rel + cfg.preview_s)
        out.dp_ref_pa = dp_now
        flowing = abs(q) >= cfg.q_min_m3_s
        s = 1.0 if q >= 0.0 else -1.0
        # 1. feed-forward (inverted Eq 6); the reference acts in the flow direction
        tau_ff, sat = valve.tau_for_dp(s * abs(dp_ahead), q if flowing else 0.0)
        out.saturation = sat
        # 2. feedback: PI on the pressure-drop error in yield-stress units
        fb = 0.0
        if m.late:
            self.counts["late"] += 1
            fb = self.integ_pa  # a late sample would feed back stale error: hold the integrator
        elif flowing:
            sens = max(valve.dp_sensitivity(q, max(tau_ff, 0.0)), 1e-3)
            e_tau = (abs(dp_now) - s * m.dp_pa) / sens
            pushing_past = (sat > 0 and e_tau > 0.0) or (sat < 0 and e_tau < 0.0)
            if not pushing_past:
                self.integ_pa += cfg.ki_per_s * e_tau * dt
            self.integ_pa = min(max(self.integ_pa, -valve.tau_max_pa), valve.tau_max_pa)
            fb = cfg.kp * e_tau + self.integ_pa
        tau_target = tau_ff + fb
        # 3. limits in yield-stress units, then the cavitation guard
        if tau_target > valve.tau_max_pa:
            tau_target = valve.tau_max_pa
            out.saturation = max(out.saturation, 1)
        if tau_target > tau_cap:
            out.cavitation_guard = True
            tau_target = tau_cap
            if self.integ_pa > 0.0:
                self.integ_pa = min(self.integ_pa, max(tau_cap - tau_ff, 0.0))
        tau_target = max(tau_target, 0.0)
        out.tau_target_pa = tau_target
        # 4. lag compensation, 5. inverse tau_ss(I) and the current limits
        tau_cmd = self.lag.command(tau_target)
        tau_cmd = min(max(tau_cmd, 0.0), tau_cap if out.cavitation_guard else valve.tau_max_pa)
        out.tau_cmd_pa = tau_cmd
        return self._send(valve.current_for_tau_a(tau_cmd), dt, out)
