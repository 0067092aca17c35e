"""Seal and bearing friction on the strut force channel.

docs/effects.md, ``seal_friction``.  Eq 1 neglects friction: the force follows from the
pressures alone.  Rod seals, piston seals and bearings add a Coulomb force, smoothed over a
small velocity band v_eps so that the model stays a smooth ODE, and a viscous part:

    F = (P2 - P1) a2i + P1 a1o + F_c tanh(xdot / v_eps) + c xdot                   (S1)

It acts on the force channel only: the friction is taken by the strut's structure, not by the
fluid, so the pressures are unchanged.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..parameter import Parameter
from .base import Effect

I_FC = 0      # Coulomb force [N]
I_C = 1       # viscous coefficient [N s/m]
I_VEPS = 2    # smoothing velocity [m/s]


@njit(cache=True)
def force(x: float, xdot: float, p: np.ndarray, o: int) -> float:
    """Friction force [N] at displacement x [m], velocity xdot [m/s] (S1), positive resisting compression."""
    return p[o + I_FC] * math.tanh(xdot / p[o + I_VEPS]) + p[o + I_C] * xdot


EFFECT = Effect(
    name="seal_friction",
    physics=("Seals and bearings add a friction force, Coulomb (smoothed) plus viscous, that the strut "
             "structure carries: the measured force differs from Eq 1 while the pressures agree."),
    equations="F += F_c tanh(xdot/v_eps) + c xdot (docs/effects.md, seal_friction; added to Eq 1)",
    signature="force disagrees with Eq 1 while the pressures agree",
    shows_in=("sinusoid", "quasi_steady", "half_sine"),
    channels=("force",),
    parameters=(
        Parameter("f_coulomb_n", "N", 100.0, 0.0, 5.0e3, "assumed",
                  "Coulomb (breakaway-free) seal friction; 0 switches the Coulomb part off", linear=True,
                  plausible=(0.0, 2.0e3)),
        Parameter("c_visc_n_s_m", "N s/m", 0.0, 0.0, 1.0e5, "assumed",
                  "viscous seal friction coefficient; default 0 so that f_coulomb_n = 0 is 'off'", linear=True,
                  plausible=(0.0, 2.0e4)),
        Parameter("v_eps_m_s", "m/s", 1.0e-3, 1.0e-5, 0.1, "assumed",
                  "velocity over which the Coulomb force changes sign (tanh smoothing)"),
    ),
    hooks={"force": force},
    strength="f_coulomb_n",
    neutral=0.0,
    fit=("f_coulomb_n", "c_visc_n_s_m"),
    magnitude={"f_coulomb_n": 200.0},
    confused_with={
        "sensor_offset": (
            "a stroke reversal at constant pressure: friction flips sign with velocity, an offset stays"
        ),
    },
    reference="docs/effects.md (seal_friction)",
)
