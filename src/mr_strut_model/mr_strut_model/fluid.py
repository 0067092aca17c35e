"""MR fluid equation of state: constant bulk modulus (docs/model.md section 5).

rho = rho0 exp((P - Patm) / beta), so that d rho / rho = dP / beta exactly; pressures absolute.
"""

import math

from numba import njit

from .layout import P_BETA, P_PATM, P_RHO0


@njit(cache=True)
def rho_of_p(p_abs: float, p) -> float:
    """Density [kg/m^3] at absolute pressure p_abs [Pa]."""
    return p[P_RHO0] * math.exp((p_abs - p[P_PATM]) / p[P_BETA])


@njit(cache=True)
def p_of_rho(rho: float, p) -> float:
    """Absolute pressure [Pa] at density rho [kg/m^3]."""
    return p[P_PATM] + p[P_BETA] * math.log(rho / p[P_RHO0])


@njit(cache=True)
def beta_of_p(p_abs: float, p) -> float:
    """Bulk modulus [Pa] at absolute pressure p_abs [Pa] (constant here)."""
    return p[P_BETA]
