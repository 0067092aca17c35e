"""A Newtonian leak path in parallel with the MR valve (piston seal, bypass clearance).

docs/effects.md, ``bypass_leakage``.  Fluid that bypasses the magnetised gap (past the
piston ring, through a clearance around the valve) is not held by the plug.  Laminar, it carries
a flow proportional to the pressure difference:

    Q_leak = g_leak (P2 - P1),   g_leak = 1 / R_leak                               (L1)

parameterised as a conductance so that g_leak = 0 is exactly "no leak".  Below the yield
pressure the valve holds and the leak is the only path: with the piston moving slowly at v the
leak must carry Q = a2i v (less the chamber compression), so P2 - P1 settles at
a2i v / g_leak; with the piston stationary a pressure difference decays with time constant
1 / (g_leak (1/C1 + 1/C2)), C2 = v2/beta, C1 = va/(m P1) + v1/beta.  For scale: the
open-valve conductance at 0 A is b h^3/(12 mu l) = 5.9e-10 m^3/(s Pa).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..parameter import Parameter
from .base import Effect

I_G = 0


@njit(cache=True)
def parallel_q(dp: float, p: np.ndarray, o: int) -> float:
    """Leak flow 2 -> 1 [m^3/s] at pressure difference dp = P2 - P1 [Pa] (L1)."""
    return p[o + I_G] * dp


EFFECT = Effect(
    name="bypass_leakage",
    physics=("A Newtonian leak path in parallel with the MR valve (piston seal, clearances) is not held "
             "by the plug, so some flow passes even below the yield pressure: the strut creeps under a "
             "held load and pressure differences decay while the piston stands still."),
    equations=("Q_total = Q_valve(dP) + g_leak dP, g_leak = 1/R_leak (docs/effects.md, "
               "bypass_leakage); steady creep dP = a2i v / g_leak below yield; hold decay time "
               "constant 1/(g_leak (1/C1 + 1/C2))"),
    signature="flow, hence creep and pressure decay, below the yield pressure",
    shows_in=("stationary", "step_velocity", "current_step", "quasi_steady"),
    channels=("p_fluid", "force"),
    parameters=(
        Parameter("g_leak_m3_s_pa", "m^3/(s Pa)", 1.0e-11, 0.0, 1.0e-8, "assumed",
                  "leak conductance (1/R_leak); default about 1.7 % of the open valve's 5.9e-10; "
                  "0 switches the effect off", plausible=(0.0, 1.0e-9)),
    ),
    hooks={"parallel_q": parallel_q},
    strength="g_leak_m3_s_pa",
    neutral=0.0,
    fit=("g_leak_m3_s_pa",),
    magnitude={"g_leak_m3_s_pa": 3e-11},
    confused_with={
        "herschel_bulkley": (
            "holds under load at high current (below the yield pressure): a bypass leak lets the pressure "
            "decay with time, a non-Newtonian index does not act without flow through the gap"
        ),
        "minor_loss": (
            "slow constant-velocity strokes (0.005-0.01 m/s) at 2 A: a leak carries flow below the yield "
            "pressure, a minor loss vanishes at low flow"
        ),
    },
    reference="docs/effects.md (bypass_leakage)",
)
