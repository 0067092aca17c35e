"""The live observer, ROS-free: model prediction in step with the data, and a state estimate.

Two parts, fed with the same ``daq/frames`` blocks:

* **Prediction** (``model/frames``): the strut model (``strut.StrutModel`` with the configured
  parameters and effects) driven by the measured displacement (fused with the velocity
  channel's integral by :mod:`mr_strut_model.inputs`, which needs 25 ms of look-ahead at
  10 kHz, 50 ms at a record's start: the prediction comes that much after the data, and the
  rest at ``finish_record``), velocity and coil current, through ``strut.Simulator`` chunk by
  chunk.  That is the same code path as the offline prediction (``identify.model_inputs``
  then ``StrutModel.simulate`` over the whole record, which ``mr-strut validate`` uses): a bag
  replayed through the observer gives the offline prediction to round-off.
  The residual is measured minus model, sample for sample.
* **State estimate** (``model/state``): an extended Kalman filter on a reduced model with the
  states P2, P1 (absolute) and tau_y, corrected with both measured pressures at every sample:

      dP2/dt  = beta (a2i xdot - Q) / v2,          v2 = v20 - a2i x                    (Eq 5)
      dva/dt  = [(a2i - a1o) xdot - Q] / (1 + m P1 v1 / (beta va)),  dP1/dt = -m P1 dva/dt / va   (Eqs 2-4)
      dtau/dt = (tau_ss(I) - tau) / tau_m                                              (Eq 7)
      Q       = Q_valve(P2 - P1, tau)  (Buckingham, Eq 6, closed form)

  with va = va0 (Pa0 / P1)^(1/m) (Eq 2) and v1 = v10 + va0 + (a2i - a1o) x - va.  The mean is
  integrated by RK4 at <= 25 us sub-steps, the covariance with the Jacobian (finite
  differences) of the same right-hand side; process noise lets the estimate absorb what the
  reduced model leaves out.  The estimate gives the controller Q and tau_y, which no sensor
  measures.

Frames are checked (layout and labels, NaN samples, stamps that do not increase, gaps in the
sample index); bad frames are counted and reported, never fed to the model.  SI units.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from . import frames
from . import valve as _valve
from .inputs import CentredFusion
from .params import ConfigError, ParameterSet, load_parameter_set, read_yaml_mapping
from .strut import Simulator, StrutModel

CONFIG_DIR = Path(__file__).resolve().parent / "config"
INPUTS = ("time_s", "sample_index", "displacement_m", "velocity_m_s", "current_a")
MEASURED = {"p_fluid": "p_fluid_pa", "p_gas": "p_gas_pa", "force": "force_n"}

# EKF parameter vector layout (SI)
(E_BETA, E_A2I, E_A1O, E_V10, E_V20, E_VA0, E_PA0, E_M, E_MU, E_LA, E_LI, E_B, E_H, E_TAU_SAT, E_I_SAT,
 E_TAU_M) = range(16)
N_E = 16


@dataclass
class ObserverConfig:
    """Observer settings (config/observer.yaml)."""

    params: str = "identified"
    effects: list[str] = field(default_factory=list)
    # effect plug-ins from outside the package (.py files or folders; relative to the config file)
    effects_from: list[str] = field(default_factory=list)
    overrides: dict[str, float] = field(default_factory=dict)
    current_source: str = "measured"          # measured (frame current_a) | command (current/command)
    sigma_p_fluid_pa: float = 5e3             # measurement noise std, fluid pressure
    sigma_p_gas_pa: float = 5e3               # measurement noise std, gas pressure
    q_p2_pa2_per_s: float = 4e12              # process noise spectral densities
    q_p1_pa2_per_s: float = 4e10
    q_tau_pa2_per_s: float = 4e10
    fit_window_s: float = 10.0                # live fit % over this window

    @classmethod
    def from_yaml(cls, path: str | Path) -> ObserverConfig:
        p = Path(path)
        return cls.from_mapping(dict(read_yaml_mapping(p, ConfigError, empty_ok=True)), str(p))

    @classmethod
    def from_mapping(cls, data: dict[str, Any], where: str = "observer config") -> ObserverConfig:
        cfg = cls()
        for key, val in data.items():
            if not hasattr(cfg, key):
                raise ConfigError(f"{where}: unknown key '{key}'")
            default = getattr(cfg, key)
            if isinstance(default, float):
                if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) or val <= 0:
                    raise ConfigError(f"{where}: '{key}' = {val!r} must be a positive number")
                val = float(val)
            elif key == "effects":
                if not isinstance(val, list):
                    raise ConfigError(f"{where}: 'effects' must be a list of effect names")
                val = [str(v) for v in val]
            elif key == "effects_from":
                if isinstance(val, str):
                    val = [v.strip() for v in val.split(",") if v.strip()]
                if not isinstance(val, list):
                    raise ConfigError(f"{where}: 'effects_from' must be a list of plug-in paths")
                base_dir = Path(where).parent if Path(where).suffix in (".yaml", ".yml") else Path.cwd()
                val = [str(v if Path(str(v)).is_absolute() else base_dir / str(v)) for v in val]
            elif key == "overrides":
                if not isinstance(val, dict):
                    raise ConfigError(f"{where}: 'overrides' must be a mapping NAME: VALUE")
            else:
                val = str(val)
            setattr(cfg, key, val)
        if cfg.current_source not in ("measured", "command"):
            raise ConfigError(f"{where}: 'current_source' = '{cfg.current_source}' is not 'measured' or 'command'")
        return cfg

    def parameter_set(self) -> ParameterSet:
        if self.effects_from:
            from .plugins import load_from

            load_from(self.effects_from)  # a broken plug-in: one-line ConfigError naming the file
        return load_parameter_set(self.params, effects=self.effects, overrides=self.overrides)


def ekf_vector(ps: ParameterSet) -> np.ndarray:
    v = ps.values
    e = np.zeros(N_E)
    e[E_BETA], e[E_A2I], e[E_A1O] = v["beta_pa"], v["a2i_m2"], v["a1o_m2"]
    e[E_V10], e[E_V20], e[E_VA0] = v["v10_m3"], v["v20_m3"], v["va0_m3"]
    e[E_PA0], e[E_M], e[E_MU] = ps.pa0_abs_pa(), v["m_poly"], v["mu_pa_s"]
    e[E_LA], e[E_LI], e[E_B], e[E_H] = v["la_m"], v["li_m"], v["b_m"], v["h_m"]
    e[E_TAU_SAT], e[E_I_SAT], e[E_TAU_M] = ps.tau_sat_pa(), v["i_sat_a"], v["tau_m_s"]
    return e


@njit(cache=True)
def _ekf_q(z, e):
    return _valve.q_of_dp(z[0] - z[1], max(z[2], 0.0), e[E_MU], e[E_LA], e[E_LI], e[E_B], e[E_H])


@njit(cache=True)
def _ekf_rhs(z, x, xd, cur, e, dz):
    p1, tau = z[1], z[2]
    p1 = max(p1, 1e3)
    q = _ekf_q(z, e)
    v2 = e[E_V20] - e[E_A2I] * x
    va = e[E_VA0] * (e[E_PA0] / p1) ** (1.0 / e[E_M])
    v1 = e[E_V10] + e[E_VA0] + (e[E_A2I] - e[E_A1O]) * x - va
    dz[0] = e[E_BETA] * (e[E_A2I] * xd - q) / v2
    dva = ((e[E_A2I] - e[E_A1O]) * xd - q) / (1.0 + e[E_M] * p1 * v1 / (e[E_BETA] * va))
    dz[1] = -e[E_M] * p1 * dva / va
    tss = e[E_TAU_SAT] * math.tanh(abs(cur) / e[E_I_SAT])
    dz[2] = (tss - tau) / e[E_TAU_M]


@njit(cache=True)
def _ekf_run(z, P, e, qn, rn, t0, x0, xd0, c0, t, x, xd, cur, meas, out):
    """EKF over samples t (after t0); meas (N, 2) absolute P2, P1 (NaN: no update).

    out (N, 4): tau, Q, P1, P2 posterior.  z (3,) and P (3, 3) are updated in place.
    """
    n = t.shape[0]
    k1 = np.empty(3)
    k2 = np.empty(3)
    k3 = np.empty(3)
    k4 = np.empty(3)
    zs = np.empty(3)
    d0 = np.empty(3)
    d1 = np.empty(3)
    A = np.zeros((3, 3))
    eye = np.eye(3)
    tp, xp, vp, cp = t0, x0, xd0, c0
    for i in range(n):
        dt = t[i] - tp
        if dt > 0.0:
            nsub = max(1, int(math.ceil(dt / 25e-6 - 1e-9)))
            h = dt / nsub
            # Jacobian at the start of the interval (finite differences of the same rhs)
            _ekf_rhs(z, xp, vp, cp, e, d0)
            for j in range(3):
                dj = max(1.0, 1e-6 * abs(z[j]))
                zs[:] = z
                zs[j] += dj
                _ekf_rhs(zs, xp, vp, cp, e, d1)
                for r in range(3):
                    A[r, j] = (d1[r] - d0[r]) / dj
            Ah = A * h
            step = eye + Ah + 0.5 * (Ah @ Ah)
            Phi = eye.copy()
            for s in range(nsub):
                u0 = s / nsub
                u1 = (s + 0.5) / nsub
                u2 = (s + 1.0) / nsub
                xa, xb, xc = xp + (x[i] - xp) * u0, xp + (x[i] - xp) * u1, xp + (x[i] - xp) * u2
                va, vb, vc = vp + (xd[i] - vp) * u0, vp + (xd[i] - vp) * u1, vp + (xd[i] - vp) * u2
                ca, cb, cc = cp + (cur[i] - cp) * u0, cp + (cur[i] - cp) * u1, cp + (cur[i] - cp) * u2
                _ekf_rhs(z, xa, va, ca, e, k1)
                zs[:] = z + 0.5 * h * k1
                _ekf_rhs(zs, xb, vb, cb, e, k2)
                zs[:] = z + 0.5 * h * k2
                _ekf_rhs(zs, xb, vb, cb, e, k3)
                zs[:] = z + h * k3
                _ekf_rhs(zs, xc, vc, cc, e, k4)
                z[:] = z + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                Phi = step @ Phi
            z[2] = max(z[2], 0.0)
            P[:, :] = Phi @ P @ Phi.T
            for j in range(3):
                P[j, j] += qn[j] * dt
        # measurement update, H = [[1, 0, 0], [0, 1, 0]]
        m2 = meas[i, 0]
        m1 = meas[i, 1]
        if math.isfinite(m2) and math.isfinite(m1):
            S = P[0:2, 0:2].copy()
            S[0, 0] += rn[0]
            S[1, 1] += rn[1]
            det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
            Si = np.empty((2, 2))
            Si[0, 0] = S[1, 1] / det
            Si[1, 1] = S[0, 0] / det
            Si[0, 1] = -S[0, 1] / det
            Si[1, 0] = -S[1, 0] / det
            K = np.ascontiguousarray(P[:, 0:2]) @ Si
            r0 = m2 - z[0]
            r1 = m1 - z[1]
            for j in range(3):
                z[j] += K[j, 0] * r0 + K[j, 1] * r1
            z[2] = max(z[2], 0.0)
            KH = np.zeros((3, 3))
            KH[:, 0:2] = K
            IKH = eye - KH
            R = np.zeros((2, 2))
            R[0, 0] = rn[0]
            R[1, 1] = rn[1]
            P[:, :] = IKH @ P @ IKH.T + K @ R @ K.T    # Joseph form, stays symmetric PSD
        out[i, 0] = z[2]
        out[i, 1] = _ekf_q(z, e)
        out[i, 2] = z[1]
        out[i, 3] = z[0]
        tp, xp, vp, cp = t[i], x[i], xd[i], cur[i]


class FitWindow:
    """Running fit % = 100 (1 - ||y - yhat|| / ||y - mean(y)||) per channel over a time window.

    Keeps per-frame sums (sum r^2, sum y, sum y^2, n) per channel and running totals.
    """

    def __init__(self, window_s: float, channels: tuple[str, ...] = tuple(MEASURED)):
        self.window_s = window_s
        self.channels = channels
        self._chunks: deque[tuple[float, np.ndarray]] = deque()
        self._total = np.zeros((len(channels), 4))

    def add(self, t_end_s: float, y: np.ndarray, r: np.ndarray) -> None:
        """y, r: (channels, N) measured values and residuals (NaN ignored)."""
        ok = np.isfinite(y) & np.isfinite(r)
        yy = np.where(ok, y, 0.0)
        rr = np.where(ok, r, 0.0)
        sums = np.column_stack([(rr * rr).sum(1), yy.sum(1), (yy * yy).sum(1), ok.sum(1)])
        self._chunks.append((t_end_s, sums))
        self._total += sums
        while self._chunks and self._chunks[0][0] < t_end_s - self.window_s:
            self._total -= self._chunks.popleft()[1]

    def fit_percent(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for k, ch in enumerate(self.channels):
            rr, sy, syy, n = self._total[k]
            if n < 2:
                continue
            var = syy - sy * sy / n
            out[ch] = 100.0 * (1.0 - math.sqrt(max(rr, 0.0) / var)) if var > 0 else math.nan
        return out


@dataclass
class ObserverOutput:
    """What one frame produced: (C, N) arrays in frames.MODEL_CHANNELS / STATE_CHANNELS order."""

    model: np.ndarray
    state: np.ndarray


class Observer:
    """Prediction + EKF for one parameter set; feed it unpacked ``daq/frames`` blocks in order."""

    def __init__(self, ps: ParameterSet, cfg: ObserverConfig | None = None):
        self.cfg = cfg or ObserverConfig()
        self.ps = ps
        self.model = StrutModel(ps)
        self.e = ekf_vector(ps)
        c = self.cfg
        self.qn = np.array([c.q_p2_pa2_per_s, c.q_p1_pa2_per_s, c.q_tau_pa2_per_s])
        self.rn = np.array([c.sigma_p_fluid_pa ** 2, c.sigma_p_gas_pa ** 2])
        self.patm = ps["p_atm_pa"]
        self.fit = FitWindow(c.fit_window_s)
        self.sim: Simulator | None = None
        self.fusion = CentredFusion()  # the workbench's model input (identify.model_inputs)
        self._pending: list[np.ndarray] = []  # (t, idx, xd, I, measured...) waiting for it
        self.z = np.zeros(3)
        self.P = np.zeros((3, 3))
        self.last: tuple[float, float, float, float] | None = None
        self.last_index: float | None = None
        self.t_checked: float | None = None  # newest time stamp accepted [s]
        self.command_a: float | None = None
        self.counts = {"frames": 0, "samples": 0, "bad_frames": 0, "nan_samples": 0, "out_of_order": 0,
                       "lost_samples": 0}
        self.last_error = ""

    @classmethod
    def from_config(cls, cfg: ObserverConfig) -> Observer:
        return cls(cfg.parameter_set(), cfg)

    def set_command(self, current_a: float) -> None:
        """Latest current command [A] (used when current_source = command)."""
        if math.isfinite(current_a):
            self.command_a = float(current_a)

    def warm_up(self) -> None:
        """Compile the kernels now (first call of an effect combination takes seconds)."""
        t = np.array([0.0, 1e-4])
        z = np.zeros(2)
        self.model.warm_up()
        z0 = np.array([self.ps.pa0_abs_pa(), self.ps.pa0_abs_pa(), 0.0])
        out = np.empty((1, 4))
        _ekf_run(z0, np.eye(3), self.e, self.qn, self.rn, 0.0, 0.0, 0.0, 0.0, t[1:], z[1:], z[1:], z[1:],
                 np.full((1, 2), np.nan), out)
        f = CentredFusion(1e-4)  # compiled on a throw-away filter: this one's state is untouched
        f.push(np.arange(12) * 1e-4, np.zeros(12), np.zeros(12))
        f.finish()

    # -- frames ---------------------------------------------------------------------------
    def reject(self, why: str) -> None:
        self.counts["bad_frames"] += 1
        self.last_error = why

    def process_message(self, dims: list[tuple[str, int, int]], data: np.ndarray,
                        where: str = "daq/frames") -> ObserverOutput | None:
        """Unpack and process one message; bad frames are counted and give None."""
        return self.process_messages([(dims, data)], where)

    def process_messages(self, messages: list[tuple[list[tuple[str, int, int]], np.ndarray]],
                         where: str = "daq/frames") -> ObserverOutput | None:
        """Process a backlog of messages in one model/EKF run (a node that fell behind catches up
        at the cost of one call, not one per frame).  Each frame is checked on its own; the good
        ones are run back to back, so the result equals processing them one by one."""
        clean = []
        for dims, data in messages:
            try:
                block = frames.unpack(dims, data, INPUTS + tuple(MEASURED.values()), where)
            except frames.FrameError as exc:
                self.reject(str(exc))
                continue
            c = self._check(block, where)
            if c is not None:
                clean.append(c)
        if not clean:
            return None
        return self._run(*(np.concatenate(parts, axis=-1) for parts in zip(*clean, strict=True)))

    def _check(self, block: frames.Block, where: str) -> tuple[np.ndarray, ...] | None:
        """A frame's finite samples (t, idx, x, xdot, I, measured (3, n)), or None if it is rejected."""
        t = block["time_s"]
        idx = block["sample_index"]
        x, xd = block["displacement_m"], block["velocity_m_s"]
        cur = block["current_a"].copy()
        if self.cfg.current_source == "command" and self.command_a is not None:
            cur[:] = self.command_a
        good = np.isfinite(t) & np.isfinite(x) & np.isfinite(xd) & np.isfinite(cur) & np.isfinite(idx)
        nbad = int(block.n_samples - np.count_nonzero(good))
        if nbad:
            self.counts["nan_samples"] += nbad
            self.last_error = f"{where}: {nbad} samples with NaN inputs dropped"
        if not np.any(good):
            self.reject(f"{where}: frame has no finite samples")
            return None
        sel = np.flatnonzero(good)
        t, idx, x, xd, cur = t[sel], idx[sel], x[sel], xd[sel], cur[sel]
        if np.any(np.diff(t) <= 0.0) or (self.t_checked is not None and t[0] <= self.t_checked):
            self.counts["out_of_order"] += 1
            self.reject(f"{where}: time stamps do not increase (frame at t = {t[0]:.6f} s dropped)")
            return None
        if self.last_index is not None and idx[0] > self.last_index + 1:
            self.counts["lost_samples"] += int(idx[0] - self.last_index - 1)
        self.last_index = float(idx[-1])
        self.t_checked = float(t[-1])
        self.counts["frames"] += 1
        y = block.data[[block.labels.index(lab) for lab in MEASURED.values()]][:, sel]
        return t, idx, x, xd, cur, y

    def _run(self, t: np.ndarray, idx: np.ndarray, x: np.ndarray, xd: np.ndarray, cur: np.ndarray,
             y: np.ndarray) -> ObserverOutput:
        # the state estimate now, for the controller (the EKF's volumes are insensitive to um of
        # x noise; its flow comes from xdot); the prediction once the model input is known
        state = self._estimate(t, x, xd, cur, y)
        self._pending.append(np.vstack([t, idx, xd, cur, y]))
        model = self._predict_ready(self.fusion.push(t, x, xd))
        self.counts["samples"] += int(t.size)
        sdata = np.vstack([t, idx, state[:, 0], state[:, 1], state[:, 2], state[:, 3], x, xd,
                           state[:, 3] - state[:, 2]])
        return ObserverOutput(model, sdata)

    def finish_record(self) -> np.ndarray:
        """The record ended (or paused): predict the samples still waiting for the model input's
        look-ahead (inputs.CentredFusion.finish, the end padding offline uses too) and return
        them as model/frames columns; the next frame starts the input filter afresh."""
        return self._predict_ready(self.fusion.finish())

    @property
    def waiting_samples(self) -> int:
        """Samples whose prediction waits for the model input's look-ahead."""
        return sum(p.shape[1] for p in self._pending)

    def _predict_ready(self, xm: np.ndarray) -> np.ndarray:
        """model/frames columns for the oldest len(xm) pending samples, driven by model input xm."""
        n = xm.size
        if n == 0:
            return np.empty((len(frames.MODEL_CHANNELS), 0))
        rows = np.hstack(self._pending)
        now, rest = rows[:, :n], rows[:, n:]
        self._pending = [rest] if rest.shape[1] else []
        t, idx, xd, cur, y = now[0], now[1], now[2], now[3], now[4:]
        pred = self._predict(t, xm, xd, cur)
        model = np.vstack([pred.p_fluid_pa, pred.p_gas_pa, pred.force_n])
        resid = y - model
        self.fit.add(float(t[-1]), y, resid)
        return np.vstack([t, idx, model, resid])

    def _predict(self, t, x, xd, cur):
        if self.sim is None:
            first = self.model.simulate(t[:1], x[:1], xd[:1], cur[:1])
            self.sim = Simulator(self.model, float(x[0]), float(cur[0]), float(t[0]), float(xd[0]))
            if t.size == 1:
                return first
            rest = self.sim.step(t[1:], x[1:], xd[1:], cur[1:])
            return type(first)(*(np.concatenate([a, b]) for a, b in zip(vars(first).values(), vars(rest).values(),
                                                                        strict=True)))
        return self.sim.step(t, x, xd, cur)

    def _estimate(self, t, x, xd, cur, meas) -> np.ndarray:
        """meas: (3, N) measured p_fluid, p_gas (gauge), force."""
        y = np.ascontiguousarray((meas[:2] + self.patm).T)
        out = np.empty((t.size, 4))
        if self.last is None:
            p1 = y[0, 1] if math.isfinite(y[0, 1]) else self.ps.pa0_abs_pa()
            p2 = y[0, 0] if math.isfinite(y[0, 0]) else p1
            self.z[:] = (p2, p1, self.ps.tau_ss_pa(float(cur[0])))
            self.P[:, :] = np.diag([self.rn[0], self.rn[1], (0.2 * self.ps.tau_sat_pa()) ** 2])
            self.last = (float(t[0]) - 1e-12, float(x[0]), float(xd[0]), float(cur[0]))
        t0, x0, v0, c0 = self.last
        _ekf_run(self.z, self.P, self.e, self.qn, self.rn, t0, x0, v0, c0, t, x, xd, cur, y, out)
        self.last = (float(t[-1]), float(x[-1]), float(xd[-1]), float(cur[-1]))
        return out
