"""The kernel against an independent SciPy/LSODA implementation of the same equations."""

import sys
from pathlib import Path

import numpy as np
import pytest

from mr_strut_model.excitation import constant_velocity, half_sine
from mr_strut_model.params import load_parameter_set
from mr_strut_model.strut import StrutModel

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from reference_lsoda import simulate_lsoda  # noqa: E402


def nrmse(y, yhat):
    return float(np.linalg.norm(y - yhat) / np.linalg.norm(y - y.mean()))


@pytest.mark.parametrize("make", [
    lambda: constant_velocity(0.1, 1.0, stroke_m=0.02, ramp_s=1e-3, kind="step_velocity"),
    lambda: constant_velocity(0.1, 0.5, stroke_m=0.03, kind="current_step", current_step=(0.2, 2.0)),
    lambda: half_sine(0.025, 3.0, 1.0),
])
@pytest.mark.parametrize("spec", ["identified", "initial"])
def test_kernel_agrees_with_lsoda(make, spec):
    run = make()
    ps = load_parameter_set(spec)
    pred = StrutModel(ps).simulate(run.time_s, run.displacement_m, run.velocity_m_s, run.current_a)
    ref = simulate_lsoda(ps, run.time_s, run.displacement_m, run.velocity_m_s, run.current_a, rtol=1e-8)
    for ch in ("p_fluid", "p_gas", "force"):
        assert nrmse(ref[ch], pred.channel(ch)) < 2e-3, (ch, nrmse(ref[ch], pred.channel(ch)))
