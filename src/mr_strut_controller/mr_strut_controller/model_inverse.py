"""The valve inverse on the strut model's own valve law, effects and plug-ins included.

:class:`~.valve_inverse.ValveInverse` inverts the paper's Bingham valve (Eq 6) in closed form.
A model the workbench identified may have more in the valve: a minor loss in series
(``series_dp``), another active-section law (``active_q``), a leak in parallel (``parallel_q``),
another yield-stress curve (``yield_stress``).  :class:`ModelValveInverse` answers the same
questions from the compiled kernel of that model, the one the twin, the observer and the fits
run.  The forward map is the kernel's valve flow at a pressure drop and yield stress, plus the
parallel paths; the inverses solve it by bracketed root-finding:

* which drop a flow needs at a yield stress: the flow rises with the drop;
* which yield stress gives a drop at a flow: at a fixed drop the flow falls with the yield
  stress;
* which current gives a yield stress: tau_ss rises with the current.

When the effects only add drops in series with the Bingham active section (a minor loss) or
change the yield-stress curve, the inverse stays the closed form: the active section must take
the drop less the series drops at that flow (``series_dp_pa``), which do not depend on the
yield stress.

:func:`valve_inverse_for` picks the closed form when the model's effects leave the valve alone,
so a parameter file from ``validate`` or ``diagnose`` with its effect list is all the
controller needs.  The density in the minor-loss-like terms is the fluid's at atmospheric
pressure: at the strut's few MPa and beta = 0.3 GPa it differs by about 1 %.  SI units.
"""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
from scipy.optimize import brentq

from mr_strut_model import valve
from mr_strut_model.effects import get_effect
from mr_strut_model.params import ParameterSet
from mr_strut_model.strut import StrutModel

from .valve_inverse import ValveInverse

#: effect hooks that change the valve map or the yield-stress curve (the rest leave the inverse alone)
VALVE_HOOKS = frozenset({"series_dp", "active_q", "parallel_q", "yield_stress", "gap", "viscosity"})
#: of those, the ones the closed form takes (series drops do not depend on the yield stress)
SERIES_HOOKS = frozenset({"series_dp", "series_ddp_dq", "yield_stress"})


def changes_the_valve(ps: ParameterSet) -> list[str]:
    """The effects of ``ps`` with a hook in the valve map or the yield-stress curve."""
    return [e for e in ps.effects if VALVE_HOOKS & set(get_effect(e).hooks)]


class ModelValveInverse(ValveInverse):
    """:class:`ValveInverse` answered by the strut model's kernel (module docstring)."""

    @classmethod
    def from_params(cls, ps: ParameterSet, i_max_a: float | None = None) -> ModelValveInverse:
        base = ValveInverse.from_params(ps, i_max_a)
        obj = cls(**{f.name: getattr(base, f.name) for f in fields(ValveInverse)})
        model = StrutModel(ps)
        # frozen dataclass: the kernel and its scratch arrays are set past __setattr__
        object.__setattr__(obj, "_k", model.kernel)
        object.__setattr__(obj, "_p", model.p.copy())
        object.__setattr__(obj, "_aux", np.zeros(model.kernel.N_AUX))
        object.__setattr__(obj, "_rho", float(ps["rho0_kg_m3"]))
        object.__setattr__(obj, "effects", tuple(ps.effects))
        hooks = {h for e in changes_the_valve(ps) for h in get_effect(e).hooks} & VALVE_HOOKS
        object.__setattr__(obj, "closed_form", hooks <= SERIES_HOOKS)
        # compile (or load) the kernel's valve functions now, not on a control loop's first update
        obj.tau_for_dp(1e6, 1e-4)
        obj.dp_sensitivity(1e-4, 1e4)
        obj.current_for_tau_a(1e4)
        return obj

    def series_dp_pa(self, q_m3_s: float) -> float:
        """The inactive length's drop plus the effects' series drops [Pa] at flow q_m3_s (kernel)."""
        return float(self._k.series_dp(q_m3_s, self._rho, self._p))

    # -- the model's forward map ----------------------------------------------------------
    def flow_m3_s(self, dp_pa: float, tau_pa: float) -> float:
        """Valve flow plus the parallel paths [m^3/s] at drop dp_pa [Pa] and yield stress tau_pa."""
        k = self._k
        self._aux[:] = 0.0  # no warm start: a root-finder's calls jump about, and a stale root misleads
        return float(k.q_of_dp(dp_pa, tau_pa, self._rho, self._p, self._aux) + k.parallel_q(dp_pa, self._p))

    def tau_ss_pa(self, current_a: float) -> float:
        return float(self._k.tau_ss(abs(current_a), self._p))

    def current_for_tau_a(self, tau_pa: float) -> float:
        if tau_pa >= self.tau_max_pa:
            return self.i_max_a
        if tau_pa <= 0.0:
            return 0.0
        return float(brentq(lambda i: self.tau_ss_pa(i) - tau_pa, 0.0, self.i_max_a, xtol=1e-9))

    def dp_of_q_pa(self, q_m3_s: float, tau_pa: float) -> float:
        """The drop [Pa] that drives flow q_m3_s through the valve at yield stress tau_pa."""
        if q_m3_s == 0.0:
            return 0.0
        q = abs(q_m3_s)
        if self.closed_form:
            dpa = valve.dpa_of_q(q, tau_pa, self.mu_pa_s, self.la_m, self.b_m, self.h_m)
            return math.copysign(dpa + self.series_dp_pa(q), q_m3_s)
        hi = max(abs(super().dp_of_q_pa(q, tau_pa)), 1.0)
        while self.flow_m3_s(hi, tau_pa) < q:
            hi *= 2.0
        dp = brentq(lambda d: self.flow_m3_s(d, tau_pa) - q, 0.0, hi, xtol=1e-6, rtol=1e-12)
        return math.copysign(dp, q_m3_s)

    def tau_for_dp(self, dp_pa: float, q_m3_s: float) -> tuple[float, int]:
        """As :meth:`ValveInverse.tau_for_dp`, on the model's valve."""
        if self.closed_form:
            return super().tau_for_dp(dp_pa, q_m3_s)
        tau_max = self.tau_max_pa
        if not math.isfinite(dp_pa) or not math.isfinite(q_m3_s):
            return 0.0, -1
        if q_m3_s != 0.0 and dp_pa * q_m3_s < 0.0:
            return 0.0, -1  # a dissipative valve cannot drive flow against its pressure drop
        q = abs(q_m3_s)
        dp = abs(dp_pa)
        if q < 1e-12:
            return super().tau_for_dp(dp_pa, q_m3_s)  # no flow: the plug's yield condition
        if self.flow_m3_s(dp, 0.0) <= q:
            return 0.0, -1  # even the 0 A valve needs more than dp for this flow
        if self.flow_m3_s(dp, tau_max) >= q:
            return tau_max, 1  # even the strongest field lets more than q through at dp
        tau = brentq(lambda t: self.flow_m3_s(dp, t) - q, 0.0, tau_max, xtol=1e-3, rtol=1e-10)
        return float(tau), 0


def valve_inverse_for(ps: ParameterSet, i_max_a: float | None = None) -> ValveInverse:
    """The inverse for a parameter set with its effects: the closed form when no effect touches
    the valve or the yield-stress curve, else :class:`ModelValveInverse`."""
    if changes_the_valve(ps):
        return ModelValveInverse.from_params(ps, i_max_a)
    return ValveInverse.from_params(ps, i_max_a)
