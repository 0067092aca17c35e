"""ROS-free closed-loop simulation: the control law on the strut model, lag and delay included.

The plant is the full strut model (``mr_strut_model.strut.Simulator``, whose yield stress
follows the current through Eq 7's lag, tau_m = 1.8 ms) sampled at ``fs_hz``.  The controller
runs every ``control_period_s`` on the last sample of the period, and its command reaches the
coil ``delay_s`` later (transport: DAQ frame -> controller -> amplifier), held until the next
command arrives.  Measured pressures carry Gaussian noise; the "observer" flow is the model's
own valve flow (an ideal observer), or a2i * xdot with ``flow_source: velocity``.

Used by the tests to show what lag compensation buys, and by anyone tuning the gains.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mr_strut_model.params import ParameterSet
from mr_strut_model.strut import Simulator, StrutModel

from .control_law import ControllerConfig, CurrentController, Measurement
from .model_inverse import valve_inverse_for
from .valve_inverse import ValveInverse


@dataclass
class LoopResult:
    time_s: np.ndarray          # control update times [s]
    dp_ref_pa: np.ndarray       # reference at those times [Pa]
    dp_pa: np.ndarray           # true pressure drop at those times [Pa]
    current_a: np.ndarray       # commanded current [A]
    saturation: np.ndarray      # -1/0/+1 per update

    def rms_error_pa(self, t_from_s: float, t_to_s: float) -> float:
        sel = (self.time_s >= t_from_s) & (self.time_s <= t_to_s) & np.isfinite(self.dp_ref_pa)
        return float(np.sqrt(np.mean((self.dp_ref_pa[sel] - self.dp_pa[sel]) ** 2)))


def constant_velocity_profile(speed_m_s: float = 0.1, x0_m: float = 0.005, stroke_m: float = 0.04,
                              hold_s: float = 0.05, ramp_s: float = 0.01, fs_hz: float = 10_000.0
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, x, xdot) of a hold, a ramp to speed, a constant-velocity compression, a ramp down."""
    dt = 1.0 / fs_hz
    cruise = stroke_m / speed_m_s - ramp_s
    pts = [(0.0, 0.0), (hold_s, 0.0), (hold_s + ramp_s, speed_m_s), (hold_s + ramp_s + cruise, speed_m_s),
           (hold_s + 2 * ramp_s + cruise, 0.0), (hold_s + 2 * ramp_s + cruise + 0.05, 0.0)]
    t = np.arange(0.0, pts[-1][0] + 0.5 * dt, dt)
    v = np.interp(t, [p[0] for p in pts], [p[1] for p in pts])
    x = x0_m + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    return t, x, v


def run_loop(ps: ParameterSet, cfg: ControllerConfig, t: np.ndarray, x: np.ndarray, xd: np.ndarray,
             control_period_s: float = 1e-3, delay_s: float = 1e-3, noise_pa: float = 0.0,
             seed: int = 0, lag_compensation: bool | None = None,
             controller_params: ParameterSet | None = None) -> LoopResult:
    """Simulate the closed loop over the excitation (t, x, xd) at its sample rate.  ``ps`` is the
    plant's truth; ``controller_params`` (default: the plant's baseline valve) is the model the
    controller inverts, effects included (model_inverse.valve_inverse_for)."""
    if lag_compensation is not None:
        cfg = replace(cfg, lag_compensation=lag_compensation)
    rng = np.random.default_rng(seed)
    model = StrutModel(ps)
    valve = (ValveInverse.from_params(ps, cfg.i_max_a) if controller_params is None
             else valve_inverse_for(controller_params, cfg.i_max_a))
    ctl = CurrentController(cfg, valve)
    fs = 1.0 / (t[1] - t[0])
    per = max(1, round(control_period_s * fs))
    lag_n = round(delay_s * fs)
    i_applied = np.zeros(t.size)
    pending: list[tuple[int, float]] = []
    sim = Simulator(model, float(x[0]), 0.0, float(t[0]), float(xd[0]))
    patm = ps["p_atm_pa"]
    times, refs, dps, curs, sats = [], [], [], [], []
    i_now = 0.0
    k = 1
    while k < t.size:
        stop = min(k + per, t.size)
        for j in range(k, stop):  # commands arriving in this period take effect at their sample
            while pending and pending[0][0] <= j:
                i_now = pending.pop(0)[1]
            i_applied[j] = i_now
        sl = slice(k, stop)
        pr = sim.step(t[sl], x[sl], xd[sl], i_applied[sl])
        j = stop - 1
        dp_true = float(pr.p_fluid_pa[-1] - pr.p_gas_pa[-1])
        noisy = dp_true + (noise_pa * np.sqrt(2.0) * rng.standard_normal() if noise_pa else 0.0)
        pg = float(pr.p_gas_pa[-1]) + (noise_pa * rng.standard_normal() if noise_pa else 0.0)
        m = Measurement(float(t[j]), float(x[j]), float(xd[j]), noisy, pg, float(pr.q_m3_s[-1]),
                        float(pr.p_gas_pa[-1]) + patm)
        out = ctl.update(m)
        pending.append((j + lag_n, out.current_a))
        times.append(t[j])
        refs.append(out.dp_ref_pa)
        dps.append(dp_true)
        curs.append(out.current_a)
        sats.append(out.saturation)
        k = stop
    return LoopResult(np.asarray(times), np.asarray(refs), np.asarray(dps), np.asarray(curs), np.asarray(sats))
