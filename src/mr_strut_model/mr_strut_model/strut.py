"""The strut model: parameters + effects -> predicted pressures and force.

``StrutModel(params).simulate(t, x, xdot, current)`` returns gauge pressures and force at the
sample times; :class:`Simulator` does the same chunk by chunk with the state carried over
(the sim twin and the live observer use it).  Physics: Eqs 1-7 of the paper
(docs/model.md section 1) plus the enabled effects.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from . import layout as L
from .effects import get_effect
from .gaps import fill_gaps
from .kernel import load_kernel
from .params import ConfigError, ParameterSet

MAX_STEP_S = 25e-6  # internal RK4 step limit: stable at beta = 1.7 GPa (docs/model.md section 1)
# integrators of the kernel: classical RK4 (four evaluations per step, the default) and the
# two-step Adams-Bashforth method (one evaluation per step, ~3x faster at the same step)
METHODS = ("rk4", "ab2")


def smallest_v2_m3(ps: ParameterSet, x_max_m: float | None = None) -> float:
    """Chamber-2 volume [m^3] at x_max_m (default: full stroke), never below 0.2 v20: where its
    stiffness beta / v2 is highest."""
    v = ps.values
    x_max = v["stroke_m"] if x_max_m is None else x_max_m
    return max(v["v20_m3"] - v["a2i_m2"] * x_max, 0.2 * v["v20_m3"])


def chamber_pole_s(ps: ParameterSet, x_max_m: float | None = None) -> float:
    """The fastest pole tau_c = v2 R_N / beta [s] (docs/model.md section 1), R_N = 12 mu l / (b h^3),
    at the smallest chamber-2 volume (:func:`smallest_v2_m3`)."""
    v = ps.values
    r_n = 12.0 * v["mu_pa_s"] * v["l_m"] / (v["b_m"] * v["h_m"] ** 3)
    return float(smallest_v2_m3(ps, x_max_m) * r_n / v["beta_pa"])


def lc_period_s(ps: ParameterSet) -> float:
    """1 / omega [s] of fluid inertia's valve-flow / compressibility oscillation,
    omega = sqrt(beta / (I_h v2)) at full stroke (inf without the effect)."""
    v = ps.values
    inertance = v.get("inertance_kg_m4", 0.0) if "fluid_inertia" in ps.effects else 0.0
    if inertance <= 0.0:
        return math.inf
    return math.sqrt(inertance * smallest_v2_m3(ps) / v["beta_pa"])


def half_pole_step_s(ps: ParameterSet) -> float:
    """A step [s] that resolves the model's fastest dynamics: half the fastest chamber pole, half
    the yield-stress lag (Eq 7) and 0.3 / omega of fluid inertia's ringing.  The fits' step
    (``sensitivity.stable_step_s``) and the AB2 integrator's step bound (AB2 is stable for
    h lambda in (-1, 0) and does not damp a lightly damped ringing) are both this."""
    return min(0.5 * chamber_pole_s(ps), 0.5 * ps["tau_m_s"], 0.3 * lc_period_s(ps))


@dataclass
class Prediction:
    """Model outputs at the sample times (SI; pressures gauge as the transducers read)."""

    time_s: np.ndarray
    p_fluid_pa: np.ndarray
    p_gas_pa: np.ndarray
    force_n: np.ndarray
    tau_y_pa: np.ndarray
    q_m3_s: np.ndarray
    va_m3: np.ndarray
    mass_kg: np.ndarray

    def channel(self, name: str) -> np.ndarray:
        return {"p_fluid": self.p_fluid_pa, "p_gas": self.p_gas_pa, "force": self.force_n}[name]


STROKE_MARGIN = 0.05  # displacement accepted to 5 % of the stroke beyond either end


def outside_stroke(x_m: np.ndarray, ps: ParameterSet) -> int | None:
    """Index of the first displacement sample [m] outside the stroke, 0 .. stroke_m, by more than
    STROKE_MARGIN of it, or None.  The model's geometry holds only there: past the end chamber 2
    empties (v2 = v20 - a2i x < 0) and the prediction goes NaN."""
    stroke = ps["stroke_m"]
    bad = np.flatnonzero((x_m < -STROKE_MARGIN * stroke) | (x_m > (1.0 + STROKE_MARGIN) * stroke))
    return int(bad[0]) if bad.size else None


def stroke_hint(x_m: np.ndarray, i: int) -> str:
    """What a displacement outside the stroke most likely is (for the one-line error)."""
    if np.max(np.abs(x_m)) > 1.0:
        return " (in mm?)"
    return " (extension-positive?)" if x_m[i] < 0 else ""


def _check_increasing(t: np.ndarray, where: str) -> None:
    """Sample times must increase strictly (the kernel divides by each interval)."""
    if t.size > 1 and not bool(np.all(np.diff(t) > 0.0)):
        raise ConfigError(f"{where}: sample times must be strictly increasing")


def parameter_vector(ps: ParameterSet) -> np.ndarray:
    """Flat float64 vector in the kernel's layout (layout.py), effects appended in order."""
    v = ps.values
    base = np.zeros(L.N_BASE)
    base[L.P_MU] = v["mu_pa_s"]
    base[L.P_TAU_SAT] = ps.tau_sat_pa()
    base[L.P_I_SAT] = v["i_sat_a"]
    base[L.P_BETA] = v["beta_pa"]
    base[L.P_VA0] = v["va0_m3"]
    base[L.P_M] = v["m_poly"]
    base[L.P_TAU_M] = v["tau_m_s"]
    base[L.P_LA] = v["la_m"]
    base[L.P_LI] = v["li_m"]
    base[L.P_H] = v["h_m"]
    base[L.P_B] = v["b_m"]
    base[L.P_A2I] = v["a2i_m2"]
    base[L.P_A1O] = v["a1o_m2"]
    base[L.P_V10] = v["v10_m3"]
    base[L.P_V20] = v["v20_m3"]
    base[L.P_RHO0] = v["rho0_kg_m3"]
    base[L.P_PA0] = ps.pa0_abs_pa()
    base[L.P_PATM] = v["p_atm_pa"]
    extra = [v[p.name] for e in ps.effects for p in get_effect(e).parameters]
    return np.concatenate([base, np.asarray(extra, dtype=float)])


class StrutModel:
    """The MR strut (baseline + effects) for one parameter set."""

    def __init__(self, params: ParameterSet, form: str = "mass", max_step_s: float = MAX_STEP_S,
                 method: str = "rk4"):
        """``max_step_s``: the internal step limit [s]; ``method``: the integrator, ``rk4`` or
        ``ab2`` (then also at most :func:`half_pole_step_s`, its stability limit)."""
        if method not in METHODS:
            raise ConfigError(f"unknown integrator '{method}'; use one of {', '.join(METHODS)}")
        if method == "ab2" and form == "constant_density" and "fluid_inertia" in params.effects:
            raise ConfigError("integrator 'ab2' does not take fluid_inertia in the constant-density form; use 'rk4'")
        self.params = params
        self.form = form
        self.method = method
        self.max_step_s = float(max_step_s) if method == "rk4" else min(float(max_step_s), half_pole_step_s(params))
        self.kernel = load_kernel(tuple(params.effects), form)
        self._run = self.kernel.run if method == "rk4" else self.kernel.run_ab2
        self.p = parameter_vector(params)

    # -- initial state -----------------------------------------------------------------
    def initial_state(self, x0_m: float = 0.0, current_a: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """State at rest at displacement x0 (docs/model.md section 1: x = 0, both chambers at Pa0).

        Away from x = 0 the strut is taken at rest with the same fluid mass and gas charge, both
        chambers at the equal pressure the gas law gives there.
        """
        ps = self.params
        v = ps.values
        k = self.kernel
        p = self.p
        y = np.zeros(k.N_STATE)
        aux = np.zeros(k.N_AUX)
        pa0 = ps.pa0_abs_pa()
        y[L.S_TAU] = k.tau_ss(current_a, p)  # the baseline curve or an effect's yield_stress hook
        # effect states first: the gas law may depend on them
        kk = L.N_STATE_BASE
        for name in ps.effects:
            eff = get_effect(name)
            if eff.states:
                vals = eff.init_states(ps) if eff.init_states else [0.0] * len(eff.states)
                y[kk:kk + len(eff.states)] = vals
                kk += len(eff.states)
        a2i, a1o = v["a2i_m2"], v["a1o_m2"]
        v10, v20, va0 = v["v10_m3"], v["v20_m3"], v["va0_m3"]
        rho_a = k.eos_rho(pa0, p)
        total_mass = rho_a * (v10 + v20)
        c = k.gas_c(y, p)
        n = k.gas_n(p)
        # compliant chamber walls (compliance hooks): their extra volumes, 0 at the charge pressure
        def wall_dv(pr: float) -> float:
            return k.compliance(1, pr, p)[0] + k.compliance(2, pr, p)[0]

        if x0_m == 0.0:
            p_eq, va = pa0, va0
        else:
            def resid(pr: float) -> float:
                va_ = (c / pr) ** (1.0 / n)
                return total_mass / k.eos_rho(pr, p) - (v10 + v20 + va0 - a1o * x0_m - va_ + wall_dv(pr))
            p_eq = brentq(resid, 1e3, 1e9, xtol=1e-9, rtol=1e-15)
            va = (c / p_eq) ** (1.0 / n)
        rho = k.eos_rho(p_eq, p)
        if self.form == "constant_density":
            y[L.S_VA] = va
            y[L.S_P2] = p_eq
        else:
            v2 = v20 - a2i * x0_m + k.compliance(2, p_eq, p)[0]
            y[L.S_M2] = rho * v2
            y[L.S_M1] = total_mass - y[L.S_M2]
        aux[0] = va
        return y, aux

    # -- simulation ----------------------------------------------------------------------
    def n_sub(self, t: np.ndarray) -> int:
        if t.size < 2:
            return 1
        dt = float(np.max(np.diff(t)))
        return max(1, math.ceil(dt / self.max_step_s - 1e-9))

    def warm_up(self) -> None:
        """Compile (or load from the cache) this effect set's kernel now, not on the first real call:
        a real-time user (the twin, the observer) must not start a second behind the clock."""
        t = np.array([0.0, 1e-4])
        z = np.zeros(2)
        self.simulate(t, z, z, z)

    def simulate(self, t: np.ndarray, x: np.ndarray, xdot: np.ndarray, current: np.ndarray,
                 state: tuple[np.ndarray, np.ndarray] | None = None) -> Prediction:
        """Predict the outputs at the sample times t [s] for x [m], xdot [m/s], current [A]."""
        t = np.ascontiguousarray(t, dtype=float)
        x = np.ascontiguousarray(x, dtype=float)
        xdot = np.ascontiguousarray(xdot, dtype=float)
        current = np.ascontiguousarray(current, dtype=float)
        if not (t.shape == x.shape == xdot.shape == current.shape) or t.ndim != 1:
            raise ConfigError("simulate: t, x, xdot and current must be 1-D arrays of one length")
        _check_increasing(t, "simulate")
        y, aux = state if state is not None else self.initial_state(float(x[0]), float(current[0]))
        filled = fill_gaps(t, x, xdot, current)  # a gap must not set the step of the whole run
        tk, xk, vk, ck = filled[:4] if filled is not None else (t, x, xdot, current)
        out = np.empty((tk.size, L.N_OUT))
        self._run(self.p, tk, xk, vk, ck, self.n_sub(tk), y, aux, out)
        return self._prediction(t, out if filled is None else out[filled[4]])

    def simulate_many(self, runs: list, workers: int | None = None) -> list[Prediction]:
        """Simulate several runs (objects with time_s, displacement_m, velocity_m_s, current_a)
        in parallel threads: the compiled kernel releases the GIL, so this uses every core."""
        from concurrent.futures import ThreadPoolExecutor

        def one(r) -> Prediction:
            return self.simulate(r.time_s, r.displacement_m, r.velocity_m_s, r.current_a)

        if not runs:
            return []
        n = workers or min(len(runs), os.cpu_count() or 1)
        if n <= 1:
            return [one(r) for r in runs]
        self.warm_up()  # compile (or load) once before the threads start
        with ThreadPoolExecutor(max_workers=n) as pool:
            return list(pool.map(one, runs))

    def _prediction(self, t: np.ndarray, out: np.ndarray) -> Prediction:
        patm = self.params["p_atm_pa"]
        off_f, off_g = self.kernel.offsets(self.p)
        return Prediction(
            time_s=t,
            p_fluid_pa=out[:, L.O_P2] - patm + off_f,
            p_gas_pa=out[:, L.O_P1] - patm + off_g,
            force_n=out[:, L.O_FORCE],
            tau_y_pa=out[:, L.O_TAU],
            q_m3_s=out[:, L.O_Q],
            va_m3=out[:, L.O_VA],
            mass_kg=out[:, L.O_MASS],
        )


class Simulator:
    """Chunk-by-chunk simulation with the state carried over (sim twin, observer).

    ``step(t, x, xdot, current)`` takes the next samples (strictly after the last one) and
    returns the predictions at those samples; the result equals one long ``simulate`` call.
    """

    def __init__(self, model: StrutModel, x0_m: float = 0.0, current0_a: float = 0.0, t0_s: float = 0.0,
                 xdot0_m_s: float = 0.0):
        self.model = model
        self.y, self.aux = model.initial_state(x0_m, current0_a)
        self.last = (t0_s, x0_m, xdot0_m_s, current0_a)
        self.first = True

    def step(self, t: np.ndarray, x: np.ndarray, xdot: np.ndarray, current: np.ndarray) -> Prediction:
        t0, x0, v0, c0 = self.last
        tt = np.concatenate([[t0], np.asarray(t, float)])
        xx = np.concatenate([[x0], np.asarray(x, float)])
        vv = np.concatenate([[v0], np.asarray(xdot, float)])
        cc = np.concatenate([[c0], np.asarray(current, float)])
        _check_increasing(tt, "Simulator.step")
        out = np.empty((tt.size, L.N_OUT))
        self.model._run(self.model.p, tt, xx, vv, cc, self.model.n_sub(tt), self.y, self.aux, out)
        self.last = (tt[-1], xx[-1], vv[-1], cc[-1])
        return self.model._prediction(tt[1:], out[1:])
