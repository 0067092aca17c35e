"""The inverted MR valve map: which yield stress gives a wanted pressure drop at a given flow.

Forward map (the paper's Eq 6, Buckingham, parallel plates), active length la in series with a
Newtonian inactive length li:

    dP = dPa + R_i Q,       Q = c_a dPa (1 - 3X + 4X^3),   X = tau_y la / (h dPa)

with c_a = b h^3 / (12 mu la) and R_i = 12 mu li / (b h^3).  For a wanted dP at flow Q the
active drop is dPa = dP - R_i Q, and X solves 4X^3 - 3X + 1 = r with r = Q / (c_a dPa) in (0, 1].
With X = cos(theta) the cubic is cos(3 theta) = r - 1, and the root in [0, 1/2] (the physical
branch: X = 1/2 is the plug at yield, X = 0 the Newtonian limit) is

    X = cos((arccos(r - 1) + 4 pi) / 3)                                            (Eq 6 inverted)

so tau_y = X h dPa / la in closed form.  The result is checked against the forward map
``mr_strut_model.valve.dp_of_q`` in the tests.  Then the steady yield-stress curve is inverted,
I = yield_stress.current_for_tau(tau_y), to get the coil current.

ROS-free; SI units throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mr_strut_model import valve
from mr_strut_model.params import ParameterSet
from mr_strut_model.yield_stress import current_for_tau


@dataclass(frozen=True)
class ValveInverse:
    """Valve geometry, fluid and tau_ss(I) curve needed to invert the valve map (SI)."""

    mu_pa_s: float
    la_m: float
    li_m: float
    b_m: float
    h_m: float
    tau_sat_pa: float
    i_sat_a: float
    i_max_a: float
    a2i_m2: float
    a1o_m2: float

    @classmethod
    def from_params(cls, ps: ParameterSet, i_max_a: float | None = None) -> ValveInverse:
        v = ps.values
        return cls(mu_pa_s=v["mu_pa_s"], la_m=v["la_m"], li_m=v["li_m"], b_m=v["b_m"], h_m=v["h_m"],
                   tau_sat_pa=ps.tau_sat_pa(), i_sat_a=v["i_sat_a"],
                   i_max_a=float(v["i_max_a"] if i_max_a is None else i_max_a),
                   a2i_m2=v["a2i_m2"], a1o_m2=v["a1o_m2"])

    # -- the two halves of the inverse ---------------------------------------------------
    def tau_ss_pa(self, current_a: float) -> float:
        """Steady yield stress [Pa] at coil current [A] (the model's tanh curve)."""
        return self.tau_sat_pa * math.tanh(abs(current_a) / self.i_sat_a)

    @property
    def tau_max_pa(self) -> float:
        """Yield stress at the current limit [Pa]."""
        return self.tau_ss_pa(self.i_max_a)

    def current_for_tau_a(self, tau_pa: float) -> float:
        """Coil current [A] whose steady yield stress is tau_pa, clamped to [0, i_max]."""
        if tau_pa >= self.tau_max_pa:
            return self.i_max_a
        return min(current_for_tau(max(tau_pa, 0.0), self.tau_sat_pa, self.i_sat_a), self.i_max_a)

    def dp_of_q_pa(self, q_m3_s: float, tau_pa: float) -> float:
        """Forward map: total valve pressure drop [Pa] at flow q and yield stress tau."""
        return valve.dp_of_q(q_m3_s, tau_pa, self.mu_pa_s, self.la_m, self.li_m, self.b_m, self.h_m)

    def series_dp_pa(self, q_m3_s: float) -> float:
        """Pressure drop [Pa] in series with the active section at flow q_m3_s >= 0: the inactive
        length's Newtonian R_i Q (a model with series effects adds theirs: model_inverse)."""
        return 12.0 * self.mu_pa_s * self.li_m / (self.b_m * self.h_m ** 3) * q_m3_s

    def dp_range_pa(self, q_m3_s: float) -> tuple[float, float]:
        """(smallest, largest) |dP| [Pa] the valve can produce at flow q (0 A .. i_max)."""
        lo = abs(self.dp_of_q_pa(q_m3_s, 0.0))
        hi = abs(self.dp_of_q_pa(q_m3_s, self.tau_max_pa))
        if q_m3_s == 0.0:
            hi = valve.yield_dp(self.tau_max_pa, self.la_m, self.h_m)
        return lo, hi

    def tau_for_dp(self, dp_pa: float, q_m3_s: float) -> tuple[float, int]:
        """Yield stress [Pa] giving pressure drop dp_pa at flow q_m3_s, and a saturation flag.

        Flag: 0 reachable, -1 below what the valve gives at 0 A (or of the wrong sign: a
        semi-active valve cannot push), +1 above what it gives at the current limit.  The
        returned tau is always within [0, tau_max].
        """
        tau_max = self.tau_max_pa
        if not math.isfinite(dp_pa) or not math.isfinite(q_m3_s):
            return 0.0, -1
        h, la = self.h_m, self.la_m
        ca = self.b_m * h ** 3 / (12.0 * self.mu_pa_s * la)
        q = abs(q_m3_s)
        if q_m3_s != 0.0 and dp_pa * q_m3_s < 0.0:
            return 0.0, -1  # a dissipative valve cannot drive flow against its pressure drop
        dp = abs(dp_pa)
        if q < 1e-12:
            tau = dp * h / (2.0 * la)  # no flow: the plug must hold dp (yield condition)
        else:
            dpa = dp - self.series_dp_pa(q)
            if dpa <= 0.0:
                return 0.0, -1
            r = q / (ca * dpa)
            if r >= 1.0:
                return 0.0, -1  # even the Newtonian (0 A) valve needs more than dp for this flow
            x = math.cos((math.acos(r - 1.0) + 4.0 * math.pi) / 3.0)
            tau = x * h * dpa / la
        if tau > tau_max:
            return tau_max, 1
        return max(tau, 0.0), 0

    def dp_sensitivity(self, q_m3_s: float, tau_pa: float) -> float:
        """d|dP|/d tau_y at flow q [Pa/Pa]; the plug's 2 la / h when there is no flow."""
        if abs(q_m3_s) < 1e-12:
            return 2.0 * self.la_m / self.h_m
        d = max(1.0, 1e-4 * tau_pa)
        return abs(self.dp_of_q_pa(q_m3_s, tau_pa + d) - self.dp_of_q_pa(q_m3_s, tau_pa)) / d

    # -- Eq 1 -----------------------------------------------------------------------------
    def dp_for_force(self, force_n: float, p_gas_gauge_pa: float) -> float:
        """Valve pressure drop [Pa] that gives strut force force_n at gas pressure P1 (Eq 1)."""
        return (force_n - p_gas_gauge_pa * self.a1o_m2) / self.a2i_m2
