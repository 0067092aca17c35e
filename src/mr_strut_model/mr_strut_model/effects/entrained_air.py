"""Entrained free air in the MR fluid: a pressure-dependent bulk modulus.

docs/effects.md, ``entrained_air``.  Undissolved air bubbles carried by the fluid
compress far more than the liquid, and more so at low pressure.  With phi the free-air volume
per unit liquid volume at atmospheric pressure Patm (the volume fraction, for small phi), the
bubbles compressing adiabatically (exponent 1.4) and the liquid at constant bulk modulus beta
(the baseline's law, docs/model.md section 1), the mixture's specific volume is

    vs(P) = (1/rho0) [exp(-(P - Patm)/beta) + phi (Patm/P)^(1/1.4)]                (A1)

(P absolute; the air's mass is neglected), rho = 1/vs.  Its bulk modulus beta_e = rho dP/drho
= -vs dP/dvs:

    1/beta_e = (1 - phi') / beta + phi' / (1.4 P),
    phi' = a / (e + a),  e = exp(-(P - Patm)/beta),  a = phi (Patm/P)^(1/1.4)         (A2)

phi' being the local air volume fraction at P.  The inverse P(rho) has no closed form; the
hook solves rho vs(P) - 1 = 0 by Newton's method.  That function of P is decreasing and
convex, so Newton started on its left (where it is >= 0) climbs monotonically to the root and
never overshoots; two starting points that are always on the left are taken, the larger used:
the liquid-only pressure Patm + beta ln(rho/rho0) (when positive) and the air-only pressure
Patm (phi rho/rho0)^1.4.  At phi = 0 the hooks return the baseline closed forms (fluid.py).

The mixture has no tension: P -> 0 makes vs -> infinity, so absolute pressures stay positive.
Pressures below 1 Pa are evaluated at 1 Pa to keep the power law finite (RK4 stages of the
constant-density form can probe them).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import fluid as _fluid
from ..layout import P_BETA, P_PATM, P_RHO0
from ..parameter import Parameter
from .base import Effect

I_PHI = 0
GAMMA_AIR = 1.4   # bubbles compress adiabatically (docs/effects.md: phi / (1.4 P))
P_MIN_PA = 1.0    # evaluation floor of the power law [Pa abs]


@njit(cache=True)
def specific_volume(pa: float, p: np.ndarray, o: int) -> float:
    """Mixture specific volume vs [m^3/kg] at absolute pressure pa [Pa] (A1)."""
    pa = max(pa, P_MIN_PA)
    e = math.exp(-(pa - p[P_PATM]) / p[P_BETA])
    a = p[o + I_PHI] * (p[P_PATM] / pa) ** (1.0 / GAMMA_AIR)
    return (e + a) / p[P_RHO0]


@njit(cache=True)
def eos_rho(pa: float, p: np.ndarray, o: int) -> float:
    """Mixture density [kg/m^3] at absolute pressure pa [Pa]: 1 / vs (A1)."""
    if p[o + I_PHI] == 0.0:
        return _fluid.rho_of_p(pa, p)
    return 1.0 / specific_volume(pa, p, o)


@njit(cache=True)
def eos_beta(pa: float, p: np.ndarray, o: int) -> float:
    """Mixture bulk modulus beta_e = rho dP/drho [Pa] at absolute pressure pa [Pa] (A2)."""
    if p[o + I_PHI] == 0.0:
        return _fluid.beta_of_p(pa, p)
    pa = max(pa, P_MIN_PA)
    e = math.exp(-(pa - p[P_PATM]) / p[P_BETA])
    a = p[o + I_PHI] * (p[P_PATM] / pa) ** (1.0 / GAMMA_AIR)
    # beta_e = (e + a) / (e/beta + a/(1.4 P)), the same as (A2) with phi' = a/(e + a)
    return (e + a) / (e / p[P_BETA] + a / (GAMMA_AIR * pa))


@njit(cache=True)
def eos_p(rho: float, p: np.ndarray, o: int) -> float:
    """Absolute pressure [Pa] of the mixture at density rho [kg/m^3]: root of rho vs(P) = 1 (A1)."""
    phi = p[o + I_PHI]
    if phi == 0.0:
        return _fluid.p_of_rho(rho, p)
    patm = p[P_PATM]
    beta = p[P_BETA]
    rho0 = p[P_RHO0]
    target = rho0 / rho  # rho0 vs(P) at the root
    # two pressures on the left of the root (F(P) = rho vs(P) - 1 >= 0 there):
    p_liq = patm + beta * math.log(rho / rho0)           # air term ignored: vs too small -> P too low
    p_air = patm * (phi * rho / rho0) ** GAMMA_AIR       # liquid term ignored: likewise
    pa = max(p_liq, p_air, P_MIN_PA)
    for _ in range(200):
        e = math.exp(-(pa - patm) / beta)
        a = phi * (patm / pa) ** (1.0 / GAMMA_AIR)
        f = e + a - target                                # rho0 vs(P) - rho0/rho, decreasing, convex
        if f <= 0.0:
            return pa                                     # at the root (to round-off)
        fp = -e / beta - a / (GAMMA_AIR * pa)             # d f / dP < 0
        step = -f / fp
        pa_new = pa + step
        if not (pa_new > pa):                             # safeguard: Newton from the left only climbs
            return pa
        if step <= 1e-15 * pa_new:
            return pa_new
        pa = pa_new
    return pa


EFFECT = Effect(
    name="entrained_air",
    physics=("Free air bubbles entrained in the MR fluid make it far more compliant than the liquid, and "
             "most at low pressure where the bubbles are large: the effective bulk modulus rises with "
             "pressure, so pressure transients are slower near the charge pressure than at high pressure."),
    equations=("vs(P) = (1/rho0)[exp(-(P - Patm)/beta) + phi (Patm/P)^(1/1.4)], rho = 1/vs; "
               "1/beta_e = (1 - phi')/beta + phi'/(1.4 P) with phi' the local air fraction "
               "(docs/effects.md, entrained_air)"),
    signature="transients slower at low pressure than at high pressure",
    shows_in=("step_velocity", "current_step", "stationary"),
    channels=("p_fluid", "p_gas", "force"),
    parameters=(
        Parameter("phi_air", "1", 5e-3, 0.0, 0.2, "assumed",
                  "free-air volume per unit liquid volume at atmospheric pressure (the free-air volume "
                  "fraction for small values); 0 switches the effect off", plausible=(0.0, 0.05)),
    ),
    hooks={"eos_p": eos_p, "eos_rho": eos_rho, "eos_beta": eos_beta},
    strength="phi_air",
    neutral=0.0,
    fit=("phi_air",),
    magnitude={"phi_air": 0.015},
    confused_with={
        "gas_heat_transfer": (
            "stationary holds after fast moves: heat transfer relaxes the gas pressure with tau_th at "
            "constant displacement, entrained air does not change the held pressure"
        ),
    },
    reference="docs/effects.md (entrained_air)",
)
