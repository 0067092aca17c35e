"""Heat exchange between the nitrogen charge and the strut wall (a gas temperature state).

docs/effects.md, ``gas_heat_transfer``.  The baseline's polytropic law (Eq 2) with one
exponent m cannot be both adiabatic for fast motion and isothermal for long holds.  Here the
gas is ideal with ratio of specific heats gamma and exchanges heat with the wall (temperature
Tw, that of the charge at x = 0) by Newton cooling, h A (T - Tw).

Derivation.  Gas law P va = N R T, so at the charge state Pa0 va0 = N R Tw and

    T / Tw = P va / (Pa0 va0)                                                    (G1)

Write the state as C = P va^gamma (constant for an adiabatic change).  Then
d ln C = dP/P + gamma dva/va and, from (G1), dP/P + dva/va = dT/T, so
d ln C = dT/T + (gamma - 1) dva/va.  The energy balance of the closed gas,
N cv dT = -P dva - h A (T - Tw) dt with N cv = N R/(gamma - 1) = P va/((gamma - 1) T), gives
dT/T = -(gamma - 1) dva/va - (T - Tw)/(tau_th T) dt with the thermal time constant
tau_th = N cv/(h A) (the e-folding time of T at constant volume).  Hence

    d ln C / dt = (Tw/T - 1) / tau_th = (Pa0 va0 / (P va) - 1) / tau_th           (G2)

and P = C va^(-gamma).  Fast motion (t << tau_th): adiabatic, exponent gamma; long holds:
P va -> Pa0 va0, isothermal.  Linearised at frequency omega the apparent exponent is
n_eff = gamma - (gamma - 1)/(1 + j omega tau_th): Re n_eff between 1 and gamma, and a loop
in P(va) of area pi |dva|^2 (P/va) Im n_eff, Im n_eff = (gamma - 1) omega tau_th/(1 + (omega tau_th)^2).

The exponent gamma is the base parameter m_poly: with this effect on, m_poly means the gas's
ratio of specific heats (set it to 1.4 for nitrogen, or let the fit find it).  This keeps the
effect nested in the baseline: tau_th at its upper bound (the neutral value) switches the heat
exchange off exactly and the model *is* the baseline's Eq 2 with exponent m_poly, and m_poly
stays an identifiable parameter of the model with the effect on.  (A separate gamma = 1.4
would make the neutral model differ from a baseline fitted with m = 1.33, and leave m_poly
without any influence on the outputs.)

The strut starts at x = 0 at wall temperature, ln C = ln(Pa0 va0^m); a start away from x = 0
begins on the adiabat through the charge state (``StrutModel.initial_state`` takes the effect's
initial states before it knows x0).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from ..layout import P_M, P_PA0, P_VA0
from ..parameter import Parameter

if TYPE_CHECKING:
    from ..params import ParameterSet
from .base import Effect, StateDecl

I_TAU = 0     # thermal time constant [s]
TAU_OFF_S = 1.0e6   # tau_th at (or above) this value: no heat exchange (neutral)


@njit(cache=True)
def gas_exponent(p: np.ndarray, o: int) -> float:
    """Exponent gamma of the gas law P va^gamma = C [1]: the base parameter m_poly (see above)."""
    return p[P_M]


@njit(cache=True)
def gas_constant(y: np.ndarray, k: int, p: np.ndarray, o: int) -> float:
    """C = P va^gamma [Pa m^(3 gamma)] from the state ln C."""
    return math.exp(y[k])


@njit(cache=True)
def gas_deriv(p1_abs: float, va: float, y: np.ndarray, k: int, p: np.ndarray, o: int, dy: np.ndarray) -> None:
    """d ln C / dt [1/s] from Newton cooling to the wall temperature (G2)."""
    tau = p[o + I_TAU]
    if tau >= TAU_OFF_S:
        dy[k] = 0.0
        return
    dy[k] = (p[P_PA0] * p[P_VA0] / (p1_abs * va) - 1.0) / tau


def _init_states(ps: ParameterSet) -> list[float]:
    """ln C at the charge state, gas at wall temperature: ln(Pa0 va0^gamma), Pa0 absolute."""
    return [math.log(ps.pa0_abs_pa()) + ps["m_poly"] * math.log(ps["va0_m3"])]


EFFECT = Effect(
    name="gas_heat_transfer",
    physics=("The nitrogen exchanges heat with the wall: compressed quickly it heats up (adiabatic, "
             "gamma = 1.4) and then cools back towards the wall temperature with time constant tau_th, "
             "so the gas pressure depends on the history of the motion, not on the displacement alone."),
    equations=("P va^gamma = C, d ln C/dt = (Pa0 va0/(P va) - 1)/tau_th, T/Tw = P va/(Pa0 va0), "
               "gamma = m_poly (1.4 for nitrogen); apparent exponent n_eff = gamma - (gamma - 1)/"
               "(1 + j omega tau_th) (docs/effects.md, gas_heat_transfer; replaces Eq 2)"),
    signature="hysteresis in gas pressure vs displacement; m appears to change with frequency",
    shows_in=("sinusoid", "stationary", "half_sine"),
    channels=("p_gas", "p_fluid", "force"),
    parameters=(
        Parameter("tau_th_s", "s", 0.7, 1e-3, TAU_OFF_S, "assumed",
                  "thermal time constant of the gas N cv/(h A); default: for nitrogen (gamma = 1.4) the "
                  "value for which Re n_eff = 1.4 - 0.4/(1 + (omega tau)^2) at the paper's 0.5 Hz "
                  "sinusoids equals the identified m = 1.33; the upper bound 1e6 s switches heat "
                  "exchange off (adiabatic, the baseline)", plausible=(0.05, 60.0)),
    ),
    hooks={"gas_exponent": gas_exponent, "gas_constant": gas_constant, "gas_deriv": gas_deriv},
    states=(StateDecl("ln_c_gas", "ln(Pa m^(3 gamma))"),),
    init_states=_init_states,
    strength="tau_th_s",
    neutral=TAU_OFF_S,
    fit=("tau_th_s",),
    magnitude={"tau_th_s": 1.0},
    confused_with={
        "sensor_offset": (
            "long stationary holds at several displacements: heat transfer decays with tau_th, an offset "
            "is constant in time"
        ),
    },
    reference="docs/effects.md (gas_heat_transfer)",
)
