"""Minor (entry, exit and spider) losses of the MR valve: a dynamic-pressure series drop.

docs/effects.md, ``minor_loss``.  The Buckingham valve law (Eq 6) is purely viscous
and plastic, so its pressure drop grows at most linearly with flow at 0 A.  The sudden
contraction into the annular gap, the sudden expansion out of it and the spiders that carry
the core lose a fraction K of the gap's dynamic pressure rho u^2 / 2 with u = Q / (b h):

    dP_minor = K rho Q |Q| / (2 (b h)^2)                                         (M1)

in series with the valve (it adds to P2 - P1 at a given flow), odd in Q so that extension
mirrors compression.  rho is the density of the fluid leaving chamber 2 (the kernel passes
rho(P2)).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..layout import P_B, P_H
from ..parameter import Parameter
from .base import Effect

# parameter offsets inside this effect's block of the parameter vector
I_K = 0


@njit(cache=True)
def series_dp(q: float, rho: float, p: np.ndarray, o: int) -> float:
    """Extra series pressure drop [Pa] at valve flow q [m^3/s] and fluid density rho [kg/m^3] (M1)."""
    area = p[P_B] * p[P_H]  # gap cross-section b h [m^2]
    return p[o + I_K] * rho * q * abs(q) / (2.0 * area * area)


@njit(cache=True)
def series_ddp_dq(q: float, rho: float, p: np.ndarray, o: int) -> float:
    """d(dP_minor)/dQ [Pa s/m^3]: K rho |Q| / (b h)^2 (M1), for the valve's Newton step."""
    area = p[P_B] * p[P_H]
    return p[o + I_K] * rho * abs(q) / (area * area)


EFFECT = Effect(
    name="minor_loss",
    physics=("Entry, exit and spider losses of the annular gap: a fraction K of the dynamic pressure "
             "rho u^2/2 of the gap velocity u = Q/(b h) is lost in series with the Bingham valve, so the "
             "pressure drop grows quadratically with velocity even at 0 A."),
    equations=("dP = dPa(Q) + dPi(Q) + K rho Q|Q| / (2 (b h)^2)  (docs/effects.md, minor_loss; "
               "Eq 6 for dPa, dPi)"),
    signature="dP grows faster than linearly with velocity, even at 0 A",
    shows_in=("quasi_steady", "half_sine", "sinusoid"),
    channels=("p_fluid", "force"),
    parameters=(
        Parameter("k_minor", "1", 1.5, 0.0, 10.0, "assumed",
                  "minor-loss coefficient on the gap dynamic pressure; docs/effects.md gives K ~ 1-3; "
                  "default = sharp entry (0.5) + full exit loss (1.0); 0 switches the effect off",
                  plausible=(0.1, 6.0)),
    ),
    hooks={"series_dp": series_dp, "series_ddp_dq": series_ddp_dq},
    strength="k_minor",
    neutral=0.0,
    fit=("k_minor",),
    magnitude={"k_minor": 2.5},
    confused_with={
        "herschel_bulkley": (
            "constant-velocity compressions at several currents (0, 0.5, 1, 2 A) at the same velocities "
            "(0.05-0.4 m/s): a minor loss K rho Q|Q|/(2 (b h)^2) is the same at every current, shear "
            "thickening scales with the shear rate in the active gap and shrinks as the plug grows"
        ),
    },
    reference="docs/effects.md (minor_loss)",
)
