"""One drop: the two masses (gear.py, Eqs G1-G3) and the strut's states integrated together.

The combined state is the strut's (fluid masses, yield stress, effects' states) followed by
z1, z1', z2, z2' and three work integrals (strut, end stops, tyre: the integral of each force
times its rate), integrated by classical RK4 at a fixed step no longer than the strut model's
(``strut.MAX_STEP_S``, stable at beta = 1.7 GPa): the strut is driven by the masses' own x and
x', and its force acts back on them within every stage, so the coupling is exact to the
method's order, not a co-simulation.  The current is a zero-order hold: a law is asked every
``control_period_s`` on the state of that instant (readings with the transducers' noise if
asked), and its command reaches the coil ``delay_s`` later (transport: DAQ frame -> controller
-> amplifier), where Eq 7's lag takes over.

Energy (docs/drop.md): with E0 = 1/2 (m1 + m2) v0^2 and W_g the work of gravity less lift,

    E0 + W_g = 1/2 m1 z1'^2 + 1/2 m2 z2'^2 + W_strut + W_stops + W_tyre

holds for the exact solution at every instant; ``DropRun.energy_residual`` is its error, which
the tests bound to 1e-6 of E0.  SI units.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..params import ConfigError
from ..strut import MAX_STEP_S
from .gear import COIL_RESISTANCE_OHM, GearConfig
from .struts import Readings


@dataclass(frozen=True)
class DropSample:
    """What a current law sees at one control instant (SI; pressures gauge unless _abs)."""

    time_s: float
    displacement_m: float
    velocity_m_s: float
    p_fluid_pa: float
    p_gas_pa: float
    q_m3_s: float
    p1_abs_pa: float
    upper_velocity_m_s: float  # the airframe's (carriage's) sink rate, as a drop rig measures it


#: a current law: sample -> commanded coil current [A]
CurrentLaw = Callable[[DropSample], float]


def constant_current(current_a: float) -> CurrentLaw:
    """The passive strut: one current throughout [A]."""
    return lambda s: current_a


@dataclass(frozen=True)
class DropSettings:
    """How a drop is run (SI)."""

    control_period_s: float = 1.0e-3    # one law update per DAQ frame (10 samples at 10 kHz)
    delay_s: float = 1.0e-4             # sample -> current at the coil: the next sample, as the lockstep rig has it
    max_step_s: float = MAX_STEP_S      # RK4 step limit
    record_period_s: float = 1.0e-4     # output sample period (10 kHz, the DAQ's)
    max_duration_s: float = 0.4         # give up after this long
    after_peak_s: float = 0.01          # run on this long after the maximum stroke
    noise_p_fluid_pa: float = 0.0       # transducer noise (std) on the law's readings
    noise_p_gas_pa: float = 0.0
    seed: int = 0
    initial_current_a: float = 0.0      # applied (and settled) before touch-down


@dataclass
class DropRun:
    """One drop's record at ``record_period_s`` (SI; forces push the masses apart when positive)."""

    gear: GearConfig
    time_s: np.ndarray
    stroke_m: np.ndarray
    stroke_rate_m_s: np.ndarray
    upper_z_m: np.ndarray
    upper_v_m_s: np.ndarray
    upper_a_m_s2: np.ndarray
    lower_z_m: np.ndarray
    lower_v_m_s: np.ndarray
    strut_force_n: np.ndarray     # the strut model's force
    stop_force_n: np.ndarray      # the end stops' (top-out < 0, bottoming > 0)
    tyre_force_n: np.ndarray
    current_cmd_a: np.ndarray     # the law's last command
    current_a: np.ndarray         # the current at the coil
    tau_y_pa: np.ndarray
    strut_work_j: np.ndarray
    stop_work_j: np.ndarray
    tyre_work_j: np.ndarray
    gravity_work_j: np.ndarray
    stroke_limit_m: float
    coil_energy_j: float
    steps: int
    meta: dict = field(default_factory=dict)

    @property
    def impact_energy_j(self) -> float:
        return self.gear.impact_energy_j

    @property
    def kinetic_energy_j(self) -> np.ndarray:
        return 0.5 * (self.gear.upper_mass_kg * self.upper_v_m_s ** 2 + self.gear.lower_mass_kg * self.lower_v_m_s ** 2)

    @property
    def energy_residual_j(self) -> np.ndarray:
        """E(t) - E0 [J] (module docstring): zero for the exact solution."""
        return (self.kinetic_energy_j + self.strut_work_j + self.stop_work_j + self.tyre_work_j
                - self.gravity_work_j - self.impact_energy_j)

    @property
    def total_force_n(self) -> np.ndarray:
        """The force through the strut: the model's plus the end stops' [N]."""
        return self.strut_force_n + self.stop_force_n


def _stop_force_n(gear: GearConfig, x: float, xd: float, stroke: float) -> float:
    """The end stops' buffer force [N]: pulling the masses together past full extension,
    pushing them apart past the stroke; a buffer never sticks."""
    if x < 0.0:
        return min(gear.stop_k_n_m * x + gear.stop_c_n_s_m * xd, 0.0)
    if x > stroke:
        return max(gear.stop_k_n_m * (x - stroke) + gear.stop_c_n_s_m * xd, 0.0)
    return 0.0


def simulate_drop(strut, gear: GearConfig, law: CurrentLaw, settings: DropSettings | None = None) -> DropRun:
    """Drop the gear at its sink speed onto the ground with ``strut`` (a ``ModelStrut`` or a
    ``SpringDamper``) and ``law`` choosing the current; returns the record (module docstring)."""
    st = settings or DropSettings()
    gear = gear.validate()
    if st.control_period_s <= 0.0 or st.max_step_s <= 0.0 or st.delay_s < 0.0 or st.record_period_s <= 0.0:
        raise ConfigError("drop settings: control_period_s, max_step_s and record_period_s must be > 0, "
                          "delay_s >= 0")
    n_sub = max(1, math.ceil(st.control_period_s / st.max_step_s - 1e-9))
    h = st.control_period_s / n_sub
    rec = max(1, round(st.record_period_s / h))
    delay_steps = round(st.delay_s / h)
    max_steps = math.ceil(st.max_duration_s / h)
    rng = np.random.default_rng(st.seed)
    m1, m2, g = gear.upper_mass_kg, gear.lower_mass_kg, gear.gravity_m_s2
    lift_n = gear.lift_factor * gear.total_mass_kg * g
    stroke = strut.stroke_m
    ns = strut.n_state
    # at rest on the top-out stop before touch-down: the stop holds the strut's static force
    x0 = 0.0
    for _ in range(3):
        x0 = -max(strut.force_at_rest_n(x0), 0.0) / gear.stop_k_n_m
    cur = st.initial_current_a
    Y = np.zeros(ns + 7)
    Y[:ns] = strut.initial_state(x0, cur)
    Y[ns:ns + 4] = (x0, gear.sink_speed_m_s, 0.0, gear.sink_speed_m_s)
    I_Z1, I_W1, I_Z2, I_W2, I_WS, I_WE, I_WT = range(ns, ns + 7)
    z1_0 = x0
    strut.current_applied(Y[:ns], cur)

    def deriv(Yv: np.ndarray, c: float, dY: np.ndarray) -> tuple[float, float, float, float, float]:
        z1, w1, z2, w2 = Yv[I_Z1], Yv[I_W1], Yv[I_Z2], Yv[I_W2]
        x = z1 - z2
        xd = w1 - w2
        fs = strut.evaluate(Yv[:ns], x, xd, c, dY[:ns])
        fe = _stop_force_n(gear, x, xd, stroke)
        ft = gear.tyre_force_n(z2, w2)
        f = fs + fe
        a1 = g - (lift_n + f) / m1      # Eq G1
        dY[I_Z1] = w1
        dY[I_W1] = a1
        dY[I_Z2] = w2
        dY[I_W2] = g + (f - ft) / m2    # Eq G2
        dY[I_WS] = fs * xd
        dY[I_WE] = fe * xd
        dY[I_WT] = ft * w2
        return x, xd, fs, fe, ft

    cols: dict[str, list[float]] = {k: [] for k in (
        "t", "x", "xd", "z1", "w1", "a1", "z2", "w2", "fs", "fe", "ft", "icmd", "i", "tau", "ws", "we", "wt", "wg")}
    pending: list[tuple[int, float]] = []
    i_cmd = cur
    coil = 0.0
    k1 = np.empty_like(Y)
    k2 = np.empty_like(Y)
    k3 = np.empty_like(Y)
    k4 = np.empty_like(Y)
    ys = np.empty_like(Y)
    x_max = -math.inf
    step_peak = 0
    n = 0
    while n <= max_steps:
        t = n * h
        while pending and pending[0][0] <= n:
            c_new = pending.pop(0)[1]
            if c_new != cur:
                cur = c_new
                strut.current_applied(Y[:ns], cur)
        x, xd, fs, fe, ft = deriv(Y, cur, k1)
        if not (math.isfinite(fs) and np.all(np.isfinite(k1))):
            raise ConfigError(f"drop: the state is not finite at t = {t:.6g} s (x = {x:.6g} m): the strut "
                              "left its model's range")
        if n % n_sub == 0:
            r: Readings = strut.readings()
            pf = r.p_fluid_pa + (st.noise_p_fluid_pa * rng.standard_normal() if st.noise_p_fluid_pa else 0.0)
            pg = r.p_gas_pa + (st.noise_p_gas_pa * rng.standard_normal() if st.noise_p_gas_pa else 0.0)
            i_cmd = float(law(DropSample(t, x, xd, pf, pg, r.q_m3_s, pg + (r.p1_abs_pa - r.p_gas_pa), Y[I_W1])))
            if not math.isfinite(i_cmd):
                raise ConfigError(f"drop: the current law returned {i_cmd} A at t = {t:.6g} s")
            if delay_steps == 0:
                if i_cmd != cur:
                    cur = i_cmd
                    strut.current_applied(Y[:ns], cur)
                    x, xd, fs, fe, ft = deriv(Y, cur, k1)
            else:
                pending.append((n + delay_steps, i_cmd))
        if x > x_max:
            x_max, step_peak = x, n
        done = n == max_steps or (xd < 0.0 and n - step_peak >= st.after_peak_s / h and x_max > 0.0)
        if n % rec == 0 or done:
            r = strut.readings()
            vals = (t, x, xd, Y[I_Z1], Y[I_W1], k1[I_W1], Y[I_Z2], Y[I_W2], fs, fe, ft, i_cmd, cur, r.tau_y_pa,
                    Y[I_WS], Y[I_WE], Y[I_WT],
                    (m1 * g - lift_n) * (Y[I_Z1] - z1_0) + m2 * g * Y[I_Z2])
            for key, v in zip(cols, vals, strict=True):
                cols[key].append(float(v))
        if done:
            break
        # classical RK4 over the combined state, the current held over the step
        strut.begin_step(Y[:ns], x, xd, cur, k1[:ns], h)
        np.multiply(k1, 0.5 * h, out=ys)
        ys += Y
        deriv(ys, cur, k2)
        np.multiply(k2, 0.5 * h, out=ys)
        ys += Y
        deriv(ys, cur, k3)
        np.multiply(k3, h, out=ys)
        ys += Y
        deriv(ys, cur, k4)
        k2 += k3
        k2 *= 2.0
        k2 += k1
        k2 += k4
        Y += (h / 6.0) * k2
        coil += COIL_RESISTANCE_OHM * cur * cur * h
        n += 1
    a = {k: np.asarray(v) for k, v in cols.items()}
    return DropRun(gear=gear, time_s=a["t"], stroke_m=a["x"], stroke_rate_m_s=a["xd"], upper_z_m=a["z1"],
                   upper_v_m_s=a["w1"], upper_a_m_s2=a["a1"], lower_z_m=a["z2"], lower_v_m_s=a["w2"],
                   strut_force_n=a["fs"], stop_force_n=a["fe"], tyre_force_n=a["ft"], current_cmd_a=a["icmd"],
                   current_a=a["i"], tau_y_pa=a["tau"], strut_work_j=a["ws"], stop_work_j=a["we"],
                   tyre_work_j=a["wt"], gravity_work_j=a["wg"], stroke_limit_m=stroke, coil_energy_j=coil,
                   steps=n, meta={"step_s": h, "control_period_s": st.control_period_s, "delay_s": st.delay_s})
