"""Example plug-in: a plastic viscosity that rises with the field (none of the shipped effects).

Above yield an MR fluid's particle chains keep re-forming, so its post-yield (plastic) viscosity
grows with the applied field; the paper's Bingham law (Eq 6) takes one mu at every current.  An
assumed linear law in the field's yield stress tau_y [Pa] (the lagged state of Eq 7), in the
active (magnetised) section of the gap only:

    mu_a = mu (1 + c_mu tau_y / TAU_REF),   TAU_REF = 50 kPa                       (FV1)

and Eq 6 with mu_a in the active section.  c_mu = 0 is the paper's model.  The signature: at a
given speed, the extra pressure drop grows with both the flow and the current (a viscous term
gated by current), while at 0 A nothing changes.

Load it with ``--effects-from examples/effects/field_viscosity.py`` (docs/new-effect.md).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mr_strut_model import valve
from mr_strut_model.effects import Effect
from mr_strut_model.layout import P_B, P_H, P_LA, P_MU
from mr_strut_model.parameter import Parameter

TAU_REF_PA = 50.0e3  # field scale of (FV1) [Pa]: about the yield stress at 1-2 A
I_C = 0              # parameter offset of c_mu in this effect's block


@njit(cache=True)
def _mu_active(tau: float, p: np.ndarray, o: int) -> float:
    """(FV1) [Pa s]."""
    return p[P_MU] * (1.0 + p[o + I_C] * abs(tau) / TAU_REF_PA)


@njit(cache=True)
def active_q(dpa: float, tau: float, p: np.ndarray, o: int) -> float:
    """Flow [m^3/s] through the active section for its pressure drop dpa [Pa] (Eq 6, mu_a)."""
    la, h = p[P_LA], p[P_H]
    y0 = tau * la / h                       # half the yield pressure drop [Pa]
    w = abs(dpa) - 2.0 * y0
    if la <= 0.0 or w <= 0.0:
        return 0.0
    ca = p[P_B] * h * h * h / (12.0 * _mu_active(tau, p, o) * la)
    return math.copysign(ca * w * w * (w + 3.0 * y0) / ((w + 2.0 * y0) ** 2), dpa)


@njit(cache=True)
def active_dpa(q: float, tau: float, p: np.ndarray, o: int) -> float:
    """Its inverse: the active section's pressure drop [Pa] for flow q [m^3/s]."""
    return valve.dpa_of_q(q, tau, _mu_active(tau, p, o), p[P_LA], p[P_B], p[P_H])


EFFECT = Effect(
    name="field_viscosity",
    physics="The plastic viscosity of the magnetised fluid rises with the field: mu_a = mu (1 + c_mu tau_y / 50 kPa).",
    equations="Eq 6 in the active section with mu_a = mu (1 + c_mu tau_y / TAU_REF) (FV1)",
    signature="extra pressure drop growing with flow, more at higher current, none at 0 A",
    shows_in=("quasi_steady", "sinusoid", "half_sine"),
    channels=("p_fluid", "force"),
    parameters=(
        Parameter("c_mu", "1", 1.0, 0.0, 20.0, "assumed",
                  "rise of the active section's plastic viscosity per TAU_REF of yield stress; 0 switches "
                  "the effect off", plausible=(0.05, 5.0)),
    ),
    hooks={"active_q": active_q, "active_dpa": active_dpa},
    strength="c_mu",
    neutral=0.0,
    magnitude={"c_mu": 0.8},
    reference="examples/effects/field_viscosity.py (assumed law, for the tutorial)",
)
