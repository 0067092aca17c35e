"""Cavitation: the fluid's absolute pressure cannot fall below its vapour pressure.

docs/effects.md, ``cavitation``.  In fast extension at high current the plug holds the
fluid back and chamber 2 expands faster than fluid can refill it; the baseline's liquid then
goes into tension (negative absolute pressure), which a real fluid cannot sustain: it releases
vapour and dissolved gas and the pressure stays at the vapour pressure p_vap while a cavity
grows.  The pressure floor

    P = max(P_model, p_vap)                                                       (C1)

is applied to both chambers' absolute pressures.  In the mass-conserving form the fluid mass
of chamber 2 keeps its value, so the deficit m2/rho(p_vap) < v2 is the cavity volume: on
re-compression the pressure stays at p_vap until the cavity has collapsed.

Switch: p_vap_pa at its lower bound -1e9 Pa (the neutral value) disables the floor exactly.
A floor at -1e9 Pa would never act anyway (reaching it needs a 27-fold expansion of the liquid
at beta = 0.3 GPa), but the hook does not even compare there.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..parameter import Parameter
from .base import Effect

I_PV = 0
P_VAP_OFF_PA = -1.0e9   # neutral value: no floor


@njit(cache=True)
def pressure_floor(pa: float, p: np.ndarray, o: int) -> float:
    """Absolute pressure [Pa] after the vapour-pressure floor (C1)."""
    pv = p[o + I_PV]
    if pv <= P_VAP_OFF_PA:
        return pa
    return max(pa, pv)


EFFECT = Effect(
    name="cavitation",
    physics=("A liquid cannot sustain tension: when the model's absolute pressure would fall below the "
             "vapour (gas-release) pressure, vapour forms and the pressure stays at p_vap until the "
             "cavity collapses again."),
    equations="P_abs = max(P_abs, p_vap) in both chambers (docs/effects.md, cavitation)",
    signature="pressure floors during fast extension",
    shows_in=("sinusoid", "half_sine"),
    channels=("p_fluid", "force"),
    parameters=(
        Parameter("p_vap_pa", "Pa", 2.0e3, P_VAP_OFF_PA, 1.0e5, "assumed",
                  "absolute vapour / gas-release pressure of the MR fluid; -1e9 Pa (lower bound) "
                  "switches the floor off", plausible=(5.0e2, 3.0e4)),
    ),
    hooks={"pressure_floor": pressure_floor},
    strength="p_vap_pa",
    neutral=P_VAP_OFF_PA,
    fit=("p_vap_pa",),
    magnitude={"p_vap_pa": 2000.0},
    confused_with={
        "entrained_air": (
            "fast extensions at 1-2 A from two gas pre-charges: cavitation floors chamber 2 at the vapour "
            "pressure regardless of charge, entrained air softens the fluid at low pressure"
        ),
    },
    reference="docs/effects.md (cavitation)",
)
