"""What a test run is simulated with, wherever it is simulated (the fit, the diagnosis, the metrics):
its model inputs (:func:`model_inputs`).  Every run is simulated with the campaign's one parameter
set, whatever kind it was recognised as: the physics does not depend on a label (the gas follows
its own thermal time scale, :mod:`.gas_relaxation`).

A leaf module (no other workbench module), so that ``identify`` and ``sensitivity`` share one
definition without importing one another.
"""

from __future__ import annotations

import numpy as np

from ..dataset import TestRun
from ..inputs import fuse

_INPUT_CACHE: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def model_inputs(run: TestRun) -> tuple[np.ndarray, np.ndarray]:
    """(x [m], xdot [m/s]) to drive the model with: a displacement consistent with the velocity channel.

    With a velocity channel, x is the complementary fusion of :mod:`mr_strut_model.inputs`
    (fast motion from the velocity's integral, level and slow drift from x's centred mean): the same
    filter the live observer runs frame by frame, so a replayed bag gives this prediction.

    A run without a velocity channel (``meta["velocity_estimated"]``) is driven by its
    displacement as it is: the loader has already denoised it (``loading.denoise_input``), and
    the integral of a velocity estimated from that same displacement would only add the
    estimate's errors (at the 3 Hz half-sine's corners a 1.7 kPa bias in the predicted pressure,
    against 0.3 kPa for the denoised displacement itself).  ``meta["raw_displacement"]``
    (``--raw-displacement``) also leaves x as it is, and a run already fused
    (``meta["displacement_fused"]``) is not fused twice.
    """
    m = run.meta
    if m.get("velocity_estimated") or m.get("raw_displacement") or m.get("displacement_fused") or run.n < 2:
        return run.displacement_m, run.velocity_m_s
    key = id(run.displacement_m)
    hit = _INPUT_CACHE.get(key)
    if hit is not None and hit[0] is run.displacement_m and hit[1] is run.velocity_m_s:
        return hit[2], run.velocity_m_s
    xm = fuse(run.time_s, run.displacement_m, run.velocity_m_s)
    if len(_INPUT_CACHE) > 256:
        _INPUT_CACHE.clear()
    _INPUT_CACHE[key] = (run.displacement_m, run.velocity_m_s, xm)
    return xm, run.velocity_m_s
