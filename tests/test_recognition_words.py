"""A move's description says what its velocity did: the plateau's speed and length, and the ramp
measured at the campaign's own rate (not capped at a fixed search range)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from mr_strut_model.excitation import constant_velocity
from mr_strut_model.workbench.segment import classify


@pytest.mark.parametrize("ramp_s, fs_hz", ((0.010, 10000.0), (0.100, 2000.0), (0.200, 1000.0)))
def test_a_strokes_ramp_and_plateau_are_measured_and_said(ramp_s, fs_hz):
    run = constant_velocity(0.05, 0.0, stroke_m=0.04, ramp_s=ramp_s, fs_hz=fs_hz)
    run.displacement_m = run.displacement_m + np.random.default_rng(1).normal(0.0, 5e-6, run.n)
    kind, info = classify(run)
    assert kind == "quasi_steady"
    assert info["rise_s"] == pytest.approx(ramp_s, rel=0.2)
    ramp_ms = float(re.search(r"ramp ([0-9.]+) ms", info["why"]).group(1))
    assert ramp_ms == pytest.approx(1e3 * ramp_s, rel=0.2), info["why"]
    speed = float(re.search(r"at ([0-9.]+) m/s", info["why"]).group(1))
    assert speed == pytest.approx(0.05, rel=0.05) and "plateau" in info["why"]
    # the plateau: the stroke at speed, less its ramps
    assert info["plateau_s"] == pytest.approx(0.04 / 0.05 - ramp_s, rel=0.25), info
