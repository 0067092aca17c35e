"""Current laws for a landing impact (ROS-free), on the drop model of ``mr_strut_model.drop``.

* :func:`passive_law`: one coil current throughout.
* :class:`DropAbsorber`: the controller's ``constant_force`` pipeline (the same
  :class:`~.control_law.CurrentController`: the inverted valve map at the observer's flow, the PI
  on the pressure drop, the 1.8 ms lag compensation, the current limits) with the drop's force
  target: the smallest constant force that absorbs the energy at hand within the stroke left.
  With the airframe's sink rate v (the upper mass's velocity, which a drop rig measures on its
  carriage and an aircraft from its inertial sensors: the strut's closing velocity overstates
  it while the tyre springs back), the absorber mass m, the net weight W (weight less lift) and the
  stroke s still to be used, a constant force F does F s = 1/2 m v^2 + W s, so
  F(s) = m v^2 / (2 s) + W falls with s; the gas spring's force F_gas(x + s) (the strut model's
  static force, :class:`StaticForce`) rises with it, and a semi-active valve can only add
  to it.  The target is F(s*) at the crossing F(s*) = F_gas(x + s*), or F(x_end - x) if the
  crossing lies beyond the stroke allowed: the flattest force history the strut can give.
  The force is then held: within a stroke the target never falls below the highest force the
  strut has carried so far (the target, or the measured force of Eq 1 while the valve is at
  its lowest current and still gives more, as its viscous drop does early in a fast stroke; a
  force the command itself raised is not held, or every overshoot would ratchet the hold up).  A lower force later
  could not lower the peak already reached; holding it uses less stroke and flattens the
  force-stroke loop, which is what the efficiency measures.
* :func:`drop_law`: a :class:`DropAbsorber` as a ``CurrentLaw`` of the drop simulation.

SI units throughout.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mr_strut_model.drop.simulate import CurrentLaw, DropSample, constant_current
from mr_strut_model.drop.struts import ModelStrut
from mr_strut_model.strut import StrutModel

from .control_law import ControllerConfig, ControlOutput, CurrentController, Measurement
from .model_inverse import valve_inverse_for
from .valve_inverse import ValveInverse


def passive_law(current_a: float) -> CurrentLaw:
    """The passive strut at a fixed current [A]."""
    return constant_current(current_a)


class StaticForce:
    """The strut's static force [N] against stroke x [m]: the model at rest (both chambers at the
    pressure the gas law gives there, fluid compressibility and the model's effects included:
    ``StrutModel.initial_state``), tabulated every 1 mm over the stroke and interpolated."""

    def __init__(self, model: StrutModel):
        strut = ModelStrut(model)
        self.x_m = np.linspace(0.0, strut.stroke_m, int(round(strut.stroke_m / 1e-3)) + 1)
        self.f_n = np.array([strut.force_at_rest_n(float(x)) for x in self.x_m])

    def __call__(self, x_m: float) -> float:
        return float(np.interp(x_m, self.x_m, self.f_n))


@dataclass
class DropMeasurement(Measurement):
    """The controller's measurement plus the airframe's sink rate [m/s]."""

    upper_velocity_m_s: float = 0.0


class DropAbsorber(CurrentController):
    """The constant-force absorber for a drop (module docstring); every other mode as the
    controller has it."""

    def __init__(self, cfg: ControllerConfig, valve: ValveInverse, gas: StaticForce, net_weight_n: float = 0.0):
        super().__init__(cfg, valve)
        self.gas = gas
        self.net_weight_n = float(net_weight_n)
        self.hold_n = 0.0  # the highest force of this stroke [N]
        self.floor_low = False  # the last update asked for less than the valve gives at i_min

    def target_force_n(self, x_m: float, v_m_s: float) -> float:
        """The constant force [N] for the sink rate v [m/s] at stroke x [m] (module docstring)."""
        cfg = self.cfg
        left = max(cfg.absorber_x_end_m - x_m, 1e-4)
        ke = 0.5 * cfg.absorber_mass_kg * v_m_s * v_m_s

        def excess(s: float) -> float:  # F(s) - F_gas(x + s): decreasing in s
            return ke / s + self.net_weight_n - self.gas(x_m + s)

        if excess(left) >= 0.0:
            return ke / left + self.net_weight_n
        lo, hi = 1e-6, left  # excess(lo) > 0 > excess(hi): bisect for the crossing
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if excess(mid) > 0.0:
                lo = mid
            else:
                hi = mid
        s = 0.5 * (lo + hi)
        return ke / s + self.net_weight_n

    def dp_reference(self, m: Measurement, t_rel_s: float) -> float:
        if self.cfg.mode != "constant_force":
            return super().dp_reference(m, t_rel_s)
        if m.velocity_m_s <= self.cfg.absorber_v_min_m_s:
            self.hold_n = 0.0  # the stroke has ended: the next one starts afresh
            return 0.0
        v = getattr(m, "upper_velocity_m_s", m.velocity_m_s)
        self.hold_n = max(self.hold_n, self.target_force_n(m.displacement_m, max(v, 0.0)))
        if self.floor_low:
            self.hold_n = max(self.hold_n, m.dp_pa * self.valve.a2i_m2 + m.p_gas_pa * self.valve.a1o_m2)  # Eq 1
        return max(self.valve.dp_for_force(self.hold_n, m.p_gas_pa), 0.0)


    def update(self, m: Measurement) -> ControlOutput:
        out = super().update(m)
        self.floor_low = out.saturation < 0 and out.current_a <= self.cfg.i_min_a
        return out


def drop_config(upper_mass_kg: float, *, lag_s: float = 1.8e-3, compensate: bool = True,
                base: ControllerConfig | None = None) -> ControllerConfig:
    """The controller's settings for a drop of upper mass [kg] with the yield-stress lag lag_s [s]
    (what the compensator inverts; 0: nothing to compensate)."""
    cfg = base or ControllerConfig()
    return replace(cfg, mode="constant_force", absorber_mass_kg=float(upper_mass_kg),
                   tau_m_s=lag_s if lag_s > 0.0 else cfg.tau_m_s,
                   lag_compensation=bool(compensate and lag_s > 0.0)).validate("drop controller")


def drop_law(model: StrutModel, cfg: ControllerConfig, net_weight_n: float,
             gas: StaticForce | None = None) -> tuple[CurrentLaw, DropAbsorber]:
    """(law, controller): the drop absorber on the controller's model of the strut, its valve
    inverse (effects included: model_inverse.valve_inverse_for) and its static force (``gas``:
    the model's :class:`StaticForce`, when already tabulated)."""
    ctl = DropAbsorber(cfg, valve_inverse_for(model.params, cfg.i_max_a), gas or StaticForce(model), net_weight_n)

    def law(s: DropSample) -> float:
        out = ctl.update(DropMeasurement(s.time_s, s.displacement_m, s.velocity_m_s, s.p_fluid_pa - s.p_gas_pa,
                                         s.p_gas_pa, s.q_m3_s, s.p1_abs_pa, upper_velocity_m_s=s.upper_velocity_m_s))
        return out.current_a

    return law, ctl
