"""Inertia of the fluid column in the valve: the valve flow becomes a state.

docs/effects.md, ``fluid_inertia``.  The fluid in the annular gap (length l, section
b h) must be accelerated by the pressure difference, so the valve law holds only for the part
of P2 - P1 not spent on accelerating it:

    I_h dQ/dt = (P2 - P1) - dP_valve(Q)                                          (F1)

with the inertance of a uniform duct I_h = rho l / A, A = b h.  The entry and exit regions
(vena contracta, the fluid pushed ahead of the gap) add to it; docs/effects.md takes
I_h ~ 1.2 rho l / (b h):

    I_h = 1.2 * 2370 kg/m^3 * 14e-3 m / (64.15e-3 m * 0.6e-3 m) = 1.03e6 kg/m^4    (F2)

Together with the chamber compliances C2 = v2/beta and C1 = va/(m P1) + v1/beta (in series
for the loop Q runs round) this is an LC circuit; linearised about a steady flow the pressure
rings at omega0 = sqrt((1/C1 + 1/C2) / I_h), damping ratio zeta = (R/2) sqrt(1/(I_h (1/C1 + 1/C2)))
with R the valve's incremental resistance: about 250 Hz at beta = 0.3 GPa, v2 = 120 cm^3.

The kernel integrates Q (state ``q_m3_s``) at half steps, staggered with the chambers, and
takes the valve term of (F1) by an L-stable implicit step (``kernel.inertial_flow_step``):
just after break-away the plug valve's incremental resistance is unbounded, which no explicit
step survives, and the implicit solve gives Q = 0 exactly while the drive is below the yield
pressure 2 tau_y la / h (the plug holds).  I_h = 0 switches the effect off: the kernel then uses
the algebraic valve law, exactly the baseline.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from ..parameter import Parameter

if TYPE_CHECKING:
    from ..params import ParameterSet
from .base import Effect, StateDecl

I_IH = 0


@njit(cache=True)
def inertance(p: np.ndarray, o: int) -> float:
    """Valve inertance I_h [kg/m^4] (F1); 0 = no fluid inertia."""
    return p[o + I_IH]


def _init_states(ps: ParameterSet) -> list[float]:
    """The strut starts at rest: valve flow 0 m^3/s."""
    return [0.0]


EFFECT = Effect(
    name="fluid_inertia",
    physics=("The fluid column in the valve gap has mass: the pressure difference must accelerate it, so "
             "the valve flow lags the pressure and, with the chamber compliances, forms an LC circuit "
             "that rings after fast changes of velocity or current."),
    equations=("I_h dQ/dt = (P2 - P1) - dP_valve(Q); I_h ~ 1.2 rho l/(b h) = 1.03e6 kg/m^4; "
               "ringing at f = (1/2 pi) sqrt((1/C1 + 1/C2)/I_h), C2 = v2/beta, C1 = va/(m P1) + v1/beta "
               "(docs/effects.md, fluid_inertia)"),
    signature="underdamped pressure transients after velocity steps (about 300 Hz at 0.3 GPa)",
    shows_in=("step_velocity", "current_step", "half_sine"),
    channels=("p_fluid", "force"),
    parameters=(
        Parameter("inertance_kg_m4", "kg/m^4", 1.03e6, 0.0, 1.0e8, "derived",
                  "valve fluid inertance I_h = 1.2 rho0 l/(b h) = 1.2*2370*0.014/(0.06415*0.0006); "
                  "0 switches the effect off", plausible=(1.0e5, 1.0e7)),
    ),
    hooks={"inertance": inertance},
    states=(StateDecl("q_m3_s", "m^3/s"),),
    init_states=_init_states,
    strength="inertance_kg_m4",
    neutral=0.0,
    fit=("inertance_kg_m4",),
    magnitude={"inertance_kg_m4": 1000000.0},
    confused_with={
        "entrained_air": (
            "velocity steps (0 -> 0.1 m/s, 1 ms ramp) at two gas pre-charges or displacements: inertia "
            "rings at sqrt(beta / (I_h v2)) independent of pressure, entrained air slows the rise at low "
            "pressure only"
        ),
    },
    reference="docs/effects.md (fluid_inertia)",
)
