"""Example plug-in: a fluid-pressure transducer that lags (a sensor model with a state of its own).

A pressure transducer mounted at the end of a narrow line, or read through a low-pass filter in its
amplifier, reports a first-order lagged pressure rather than the chamber's:

    d p_meas / dt = (p_true - p_meas) / tau_pt,    reads p_meas                     (TL1)

(p gauge [Pa], tau_pt [s]).  The strut's physics is unchanged: only the measured p_fluid is.
tau_pt = 0 reads the chamber itself, the paper's measurement.  The signature: the measured
fluid pressure trails the model's by tau_pt on every fast change (steps, half-sine peaks), with no
error in steady strokes.

Load it with ``--effects-from examples/effects/transducer_lag.py`` (docs/new-effect.md).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from mr_strut_model.effects import Effect, StateDecl
from mr_strut_model.parameter import Parameter

if TYPE_CHECKING:
    from mr_strut_model.params import ParameterSet


@njit(cache=True)
def sensor_fluid(v: float, y: np.ndarray, k: int, p: np.ndarray, o: int, dy: np.ndarray) -> float:
    """The reading [Pa gauge] for the chamber's gauge pressure v [Pa]; writes d p_meas / dt (TL1)."""
    tau = p[o]
    if tau <= 0.0:
        dy[k] = 0.0
        return v
    dy[k] = (v - y[k]) / tau
    return y[k]


def _init_states(ps: ParameterSet) -> list[float]:
    """The reading starts at the charge pressure [Pa gauge] (a run starts from rest near x = 0)."""
    return [ps.pa0_abs_pa() - ps["p_atm_pa"]]


EFFECT = Effect(
    name="transducer_lag",
    physics="The fluid-pressure transducer reads a first-order lagged pressure (tau_pt) of its chamber.",
    equations="d p_meas/dt = (p_fluid - p_meas) / tau_pt; the measured p_fluid is p_meas (TL1)",
    signature="the measured fluid pressure trails the model by tau_pt on fast changes; steady strokes agree",
    shows_in=("step_velocity", "half_sine", "current_step", "sinusoid"),
    channels=("p_fluid",),
    parameters=(
        Parameter("tau_pt_s", "s", 2.0e-3, 0.0, 0.05, "assumed",
                  "time constant of the transducer's lag; 0 reads the chamber itself", plausible=(1e-4, 0.02)),
    ),
    hooks={"sensor_fluid": sensor_fluid},
    states=(StateDecl("p_fluid_measured_pa", "Pa"),),
    init_states=_init_states,
    strength="tau_pt_s",
    neutral=0.0,
    magnitude={"tau_pt_s": 1.0e-3},
    reference="examples/effects/transducer_lag.py (for the tutorial)",
)
