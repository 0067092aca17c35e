"""Constant offsets of the pressure transducers.

docs/effects.md, ``sensor_offset``.  A transducer's zero may be off (mounting, the
atmospheric reference, amplifier drift): the measured gauge pressure is the true one plus a
constant,

    p_fluid_meas = (P2 - Patm) + offset_fluid,   p_gas_meas = (P1 - Patm) + offset_gas   (O1)

The offsets are applied to the measurement channels only; the physics (and the force, from
the true pressures, Eq 1) is unchanged.  For scale: the transducers span 0-21 MPa gauge, so
0.1 % of full scale is 21 kPa.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..parameter import Parameter
from .base import Effect

I_OF = 0
I_OG = 1


@njit(cache=True)
def offset_fluid(p: np.ndarray, o: int) -> float:
    """Offset [Pa] added to the fluid (chamber 2) pressure channel (O1)."""
    return p[o + I_OF]


@njit(cache=True)
def offset_gas(p: np.ndarray, o: int) -> float:
    """Offset [Pa] added to the gas (chamber 1) pressure channel (O1)."""
    return p[o + I_OG]


EFFECT = Effect(
    name="sensor_offset",
    physics=("A pressure transducer reads the true gauge pressure plus a constant (zero error, reference "
             "or amplifier offset); the strut's physics is unaffected."),
    equations="p_meas = p_true + offset, one constant per channel (docs/effects.md, sensor_offset)",
    signature="residual constant in time, independent of motion",
    shows_in=("stationary", "quasi_steady", "step_velocity", "sinusoid", "half_sine", "current_step"),
    channels=("p_fluid", "p_gas"),
    parameters=(
        Parameter("offset_fluid_pa", "Pa", 20.0e3, -1.0e6, 1.0e6, "assumed",
                  "offset of the fluid-pressure transducer; default ~0.1 % of its 21 MPa span", linear=True,
                  plausible=(-1.5e5, 1.5e5)),
        Parameter("offset_gas_pa", "Pa", 0.0, -1.0e6, 1.0e6, "assumed",
                  "offset of the gas-pressure transducer; default 0 so that offset_fluid_pa = 0 is 'off'",
                  linear=True, plausible=(-1.5e5, 1.5e5)),
    ),
    hooks={"offset_fluid": offset_fluid, "offset_gas": offset_gas},
    strength="offset_fluid_pa",
    neutral=0.0,
    fit=("offset_fluid_pa", "offset_gas_pa"),
    magnitude={"offset_fluid_pa": 30000.0},
    reference="docs/effects.md (sensor_offset)",
)
