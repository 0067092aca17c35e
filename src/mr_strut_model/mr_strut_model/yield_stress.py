"""Yield stress versus coil current and its first-order lag (Eq 7).

tau_ss(I) = tau_sat tanh(|I| / i_sat): an assumed shape through the paper's identified
43 kPa at 1 A and its "18 % above 55 kPa" maximum (docs/model.md section 2).  The field, hence
the yield stress, follows the current demand through G(s) = 1 / (tau_m s + 1), tau_m = 1.8 ms.
"""

import math

from numba import njit

from .layout import P_I_SAT, P_TAU_M, P_TAU_SAT


@njit(cache=True)
def tau_ss(current_a: float, p) -> float:
    """Steady yield stress [Pa] at coil current [A]."""
    return p[P_TAU_SAT] * math.tanh(abs(current_a) / p[P_I_SAT])


@njit(cache=True)
def dtau_dt(tau_pa: float, current_a: float, p) -> float:
    """Eq 7 as an ODE: d tau / dt = (tau_ss(I) - tau) / tau_m  [Pa/s]."""
    return (tau_ss(current_a, p) - tau_pa) / p[P_TAU_M]


def current_for_tau(tau_pa: float, tau_sat_pa: float, i_sat_a: float) -> float:
    """Inverse of tau_ss: the current [A] that gives yield stress tau_pa (saturates below tau_sat)."""
    ratio = min(max(tau_pa / tau_sat_pa, 0.0), 1.0 - 1e-12)
    return i_sat_a * math.atanh(ratio)
