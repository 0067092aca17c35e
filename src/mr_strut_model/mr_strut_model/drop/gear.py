"""The landing gear around the strut: two masses after Milwitzky and Cook (NACA Report 1154).

An upper mass m1 (the airframe's share on this gear) rides on the strut; a lower, unsprung mass
m2 (wheel, axle, the strut's lower part) rides on the tyre.  Downward is positive; the strut
stroke is x = z1 - z2 (compression from full extension), the tyre deflection z2 (the tyre
touches the ground at t = 0, both masses sinking at the sink speed v0):

    m1 z1'' = m1 g - L (m1 + m2) g - F_strut                                         (G1)
    m2 z2'' = m2 g + F_strut - F_tyre                                               (G2)

with L the lift factor (wing lift as a fraction of the weight, carried by the upper mass) and
F_strut the strut's force plus its end stops.  The tyre is a nonlinear spring with damping,
F_tyre = k_t z2^n_t + c_t z2' for z2 > 0, never pulling (F_tyre >= 0)                 (G3)
(NACA 1154 takes the tyre's measured force-deflection curve; a power law with n_t ~ 1.3-1.5 is
the usual fit).  The end stops are stiff elastic buffers with a little damping beyond x = 0
(top-out) and beyond the stroke (bottoming, a failure of the absorber).

Scaling to the lab strut (docs/drop.md): the strut takes up to ~21 MPa and 60 mm; a full-scale
gear's ~3 m/s sink speed and tonnes are scaled so that the kinetic energy at the top of the
sweep fills about 80 % of the energy the strut can absorb at its maximum current over 55 mm,
and so that the closing speed stays within the model's validated velocity range (<= ~1 m/s).
SI units throughout.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

G_M_S2 = 9.80665  # standard gravity [m/s^2]
# coil resistance [ohm]: derived R = P / I^2 = 5.27 W / (2.39 A)^2 (paper Table 1), for the
# current's effort (coil energy)
COIL_RESISTANCE_OHM = 5.27 / 2.39 ** 2


@dataclass(frozen=True)
class GearConfig:
    """One drop: gear, tyre, stops and the sink speed (SI; docs/drop.md gives the provenance)."""

    upper_mass_kg: float = 50.0          # m1: the sprung mass on this strut (assumed, scaled)
    lower_mass_kg: float = 5.0           # m2: unsprung mass (assumed: ~10 % of m1)
    sink_speed_m_s: float = 0.8          # v0 at touch-down (scaled)
    lift_factor: float = 2.0 / 3.0       # L: wing lift / weight (drop-test allowance, assumed)
    tyre_k_n_m_pow: float = 1.2e6        # k_t [N / m^n_t] (assumed: ~3 kN at 19 mm)
    tyre_exponent: float = 1.4           # n_t [1] (assumed, NACA 1154's tyres are ~1.3-1.5)
    tyre_c_n_s_m: float = 100.0          # c_t [N s/m] (assumed: ~5 % of critical at peak load)
    stop_k_n_m: float = 2.0e7            # end-stop buffer stiffness [N/m] (assumed)
    stop_c_n_s_m: float = 2.0e3          # end-stop buffer damping [N s/m] (assumed)
    gravity_m_s2: float = G_M_S2

    def validate(self, where: str = "drop") -> GearConfig:
        from ..params import ConfigError

        for k, v in asdict(self).items():
            if not math.isfinite(v):
                raise ConfigError(f"{where}: {k} = {v} is not finite")
        for k in ("upper_mass_kg", "lower_mass_kg", "tyre_k_n_m_pow", "tyre_exponent", "stop_k_n_m"):
            if getattr(self, k) <= 0.0:
                raise ConfigError(f"{where}: {k} = {getattr(self, k)} must be > 0")
        for k in ("sink_speed_m_s", "tyre_c_n_s_m", "stop_c_n_s_m", "gravity_m_s2", "lift_factor"):
            if getattr(self, k) < 0.0:
                raise ConfigError(f"{where}: {k} = {getattr(self, k)} must be >= 0")
        return self

    @property
    def total_mass_kg(self) -> float:
        return self.upper_mass_kg + self.lower_mass_kg

    @property
    def impact_energy_j(self) -> float:
        """Kinetic energy at touch-down, 1/2 (m1 + m2) v0^2 [J]."""
        return 0.5 * self.total_mass_kg * self.sink_speed_m_s ** 2

    @property
    def net_weight_n(self) -> float:
        """What the strut carries of the upper mass's weight after lift, (m1 - L (m1 + m2)) g [N]
        (zero or negative: the wing carries it all)."""
        return (self.upper_mass_kg - self.lift_factor * self.total_mass_kg) * self.gravity_m_s2

    def tyre_force_n(self, defl_m: float, rate_m_s: float) -> float:
        """Eq G3: the ground's push on the lower mass [N] at deflection defl_m and its rate."""
        if defl_m < 0.0:  # in the air; at contact (0) the damper already acts on the sink rate
            return 0.0
        return max(self.tyre_k_n_m_pow * defl_m ** self.tyre_exponent + self.tyre_c_n_s_m * rate_m_s, 0.0)

    def tyre_spring_energy_j(self, defl_m: float) -> float:
        """Elastic energy of the tyre at deflection defl_m [J]: k_t d^(n+1) / (n + 1)."""
        if defl_m <= 0.0:
            return 0.0
        n = self.tyre_exponent
        return self.tyre_k_n_m_pow * defl_m ** (n + 1.0) / (n + 1.0)

    def at(self, **changes: float) -> GearConfig:
        return replace(self, **changes).validate()


def lab_gear(upper_mass_kg: float, sink_speed_m_s: float, **changes: float) -> GearConfig:
    """The lab-scale gear of docs/drop.md for upper mass m1 [kg] at sink speed v0 [m/s]: the
    unsprung mass is 10 % of m1 (a light gear's ratio in NACA 1154 is ~0.1-0.15)."""
    return GearConfig(upper_mass_kg=upper_mass_kg, lower_mass_kg=0.1 * upper_mass_kg,
                      sink_speed_m_s=sink_speed_m_s).at(**changes)
