"""Figures of merit of one drop (docs/drop.md).

Over the compression stroke (touch-down to the maximum stroke):

* peak force [N]: the largest force through the strut (model plus end stops);
* peak deceleration of the upper mass [m/s^2] (and in g);
* stroke used [m]; bottoming (the stroke reached its end, x >= stroke): a failure;
* shock-absorber efficiency, the work the strut absorbed over peak force times the stroke
  used, eta = int F dx / (F_max x_max) (Milwitzky and Cook's and Currey's definition: 1 for the
  ideal constant-force absorber);
* the current's effort: the coil's Joule energy int R I^2 dt [J] and the RMS current [A].
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .gear import G_M_S2
from .simulate import DropRun


@dataclass(frozen=True)
class Merit:
    peak_force_n: float
    peak_decel_m_s2: float
    peak_decel_g: float
    stroke_used_m: float
    bottomed: bool
    efficiency: float
    work_j: float
    coil_energy_j: float
    current_rms_a: float
    energy_residual_rel: float   # max |E(t) - E0| / E0 over the run (the integrator's error)

    def as_dict(self) -> dict:
        return {k: (bool(v) if isinstance(v, (bool, np.bool_)) else float(v)) for k, v in asdict(self).items()}


def merit(run: DropRun) -> Merit:
    """The figures of merit of ``run`` (module docstring)."""
    i_peak = int(np.argmax(run.stroke_m))
    comp = slice(0, i_peak + 1)
    f = run.total_force_n[comp]
    x_max = float(run.stroke_m[i_peak])
    f_max = float(np.max(f))
    work = float(run.strut_work_j[i_peak] + run.stop_work_j[i_peak])
    eff = work / (f_max * x_max) if f_max > 0.0 and x_max > 0.0 else math.nan
    decel = float(np.max(-run.upper_a_m_s2[comp]))
    t = run.time_s
    i2 = run.current_a ** 2
    rms = math.sqrt(float(np.trapezoid(i2, t)) / (t[-1] - t[0])) if t.size > 1 else float(run.current_a[0])
    resid = float(np.max(np.abs(run.energy_residual_j))) / run.impact_energy_j
    return Merit(peak_force_n=f_max, peak_decel_m_s2=decel, peak_decel_g=decel / G_M_S2, stroke_used_m=x_max,
                 bottomed=x_max >= run.stroke_limit_m, efficiency=eff, work_j=work, coil_energy_j=run.coil_energy_j,
                 current_rms_a=rms, energy_residual_rel=resid)
