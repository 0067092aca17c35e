"""The strut as the gear's force element: its states, its force from (x, x', I), its readings.

:class:`ModelStrut` is the project's strut model (``StrutModel``: Eqs 1-7 and any effects or
plug-ins) evaluated through its compiled kernel's right-hand side, so that the drop integrator
advances the strut's states (fluid masses, yield stress, the effects' states) together with the
two masses: the displacement and velocity that drive the strut are the masses' own, and the
strut's force acts back on them.  :class:`SpringDamper` is a known linear spring-damper with an
analytic energy (the integrator's check).  SI units; pressures absolute inside, gauge in the
readings, as the transducers give them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import layout as L
from ..strut import StrutModel


@dataclass
class Readings:
    """What the rig's sensors and the observer would give at one instant (SI, pressures gauge
    unless named _abs; q from the model's own valve flow, as an ideal observer has it)."""

    p_fluid_pa: float
    p_gas_pa: float
    q_m3_s: float
    p1_abs_pa: float
    tau_y_pa: float


class ModelStrut:
    """The project's strut model as a force element.

    ``lag_s``: the yield-stress lag of Eq 7 [s] in place of the parameter set's tau_m (None:
    the set's); 0 makes the yield stress follow the current at once (tau_y = tau_ss(I) from the
    instant the current is applied: the lag-free bound)."""

    def __init__(self, model: StrutModel, lag_s: float | None = None):
        if model.form != "mass":
            raise ValueError("the drop integrates the mass-conserving form only")
        self.model = model
        self.kernel = k = model.kernel
        self.n_state = int(k.N_STATE)
        self.p = model.p.copy()  # private: the lag may differ, and gap / viscosity hooks write it
        self.lag_free = lag_s is not None and lag_s == 0.0
        if lag_s is not None:
            self.p[L.P_TAU_M] = math.inf if self.lag_free else float(lag_s)
        self.aux = np.zeros(k.N_AUX)
        self.kc = np.empty(k.N_KC)
        self.patm = float(model.params["p_atm_pa"])
        self.a2i = float(model.params["a2i_m2"])
        self.a1o = float(model.params["a1o_m2"])
        self.stroke_m = float(model.params["stroke_m"])
        self.inertia = bool(k.INERTIA)
        self._sensed = (bool(k.SENSOR_FLUID), bool(k.SENSOR_GAS))
        self._offsets = tuple(float(v) for v in k.offsets(self.p))

    def initial_state(self, x0_m: float, current_a: float) -> np.ndarray:
        """The strut at rest at x0_m [m] with current_a [A] applied long enough (model.initial_state)."""
        y, aux = self.model.initial_state(x0_m, current_a)
        self.aux[:] = aux
        self.kernel.constants(y, self.p, self.kc)
        self.kernel.invalidate(self.aux)
        return y

    def force_at_rest_n(self, x_m: float) -> float:
        """Static force [N] at x_m (equal chamber pressures: the gas force P1 a1o, Eq 1)."""
        y = self.initial_state(x_m, 0.0)
        dy = np.empty(self.n_state)
        return self.evaluate(y, x_m, 0.0, 0.0, dy)

    def evaluate(self, y: np.ndarray, x_m: float, xd_m_s: float, current_a: float, dy: np.ndarray) -> float:
        """dy/dt of the strut's states into dy; returns the strut's true force [N] (Eq 1 plus the
        effects' force)."""
        k = self.kernel
        k.rhs_cold(y, x_m, xd_m_s, current_a, self.p, dy, self.aux, self.kc)
        o = self.aux
        p2 = o[k.A_OUT + L.O_P2]
        p1 = o[k.A_OUT + L.O_P1]
        return (p2 - p1) * self.a2i + (p1 - self.patm) * self.a1o + k.extra_force(x_m, xd_m_s, self.p)

    def begin_step(self, y: np.ndarray, x_m: float, xd_m_s: float, current_a: float, dy: np.ndarray,
                   h_s: float) -> None:
        """Before an RK4 step from the state just evaluated: fluid inertia's flow half step
        (kernel_core.run does the same)."""
        if self.inertia and self.kernel.inertance(self.p) > 0.0:
            self.kernel.flow_half_step(y, x_m, xd_m_s, current_a, self.p, dy, self.aux, self.kc, h_s)

    def current_applied(self, y: np.ndarray, current_a: float) -> None:
        """A new current reaches the coil: lag-free, the yield stress takes its steady value now."""
        if self.lag_free:
            y[L.S_TAU] = self.kernel.tau_ss(current_a, self.p)

    def readings(self) -> Readings:
        """The last evaluation's sensor readings (sensor hooks and offsets included)."""
        k = self.kernel
        o = self.aux
        p2 = o[k.A_OUT + L.O_P2]
        p1 = o[k.A_OUT + L.O_P1]
        pf = o[k.A_SENS] if self._sensed[0] else p2 - self.patm
        pg = o[k.A_SENS + 1] if self._sensed[1] else p1 - self.patm
        return Readings(pf + self._offsets[0], pg + self._offsets[1], o[k.A_OUT + L.O_Q], p1,
                        o[k.A_OUT + L.O_TAU])


class SpringDamper:
    """A known linear strut, F = f0 + k x + c x' [N], with its dissipated energy as a state
    (dD/dt = c x'^2): the drop integrator's analytic check."""

    def __init__(self, k_n_m: float, c_n_s_m: float, f0_n: float = 0.0, stroke_m: float = 0.06):
        self.k = float(k_n_m)
        self.c = float(c_n_s_m)
        self.f0 = float(f0_n)
        self.stroke_m = float(stroke_m)
        self.n_state = 1
        self.lag_free = False

    def initial_state(self, x0_m: float, current_a: float) -> np.ndarray:
        return np.zeros(1)

    def force_at_rest_n(self, x_m: float) -> float:
        return self.f0 + self.k * x_m

    def evaluate(self, y: np.ndarray, x_m: float, xd_m_s: float, current_a: float, dy: np.ndarray) -> float:
        dy[0] = self.c * xd_m_s * xd_m_s
        return self.f0 + self.k * x_m + self.c * xd_m_s

    def begin_step(self, *args) -> None:
        return None

    def current_applied(self, y: np.ndarray, current_a: float) -> None:
        return None

    def stored_energy_j(self, y: np.ndarray, x_m: float) -> float:
        """Spring energy plus the energy dissipated so far [J] (f0 x + k x^2 / 2 + D)."""
        return self.f0 * x_m + 0.5 * self.k * x_m * x_m + float(y[0])

    def readings(self) -> Readings:
        return Readings(math.nan, math.nan, math.nan, math.nan, 0.0)
