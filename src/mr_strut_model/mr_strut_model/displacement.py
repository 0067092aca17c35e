"""The measured displacement as a model input: its noise, and an edge-preserving smoother.

The strut model is driven by the measured displacement x.  The fluid is stiff (beta ~ 1.7 GPa),
so the chamber pressure responds to a volume error a1 dx almost statically: 5 um of LVDT noise
(a plausible figure, and the twin's default) becomes ~15 kPa RMS of noise in the *predicted*
fluid pressure, five times the transducer noise, and through the valve's nonlinearity a bias of
up to -9 kPa that a diagnosis then reads as a missing effect (a null campaign with 5 um of
displacement noise named herschel_bulkley and minor_loss).  This is errors-in-variables: the
input must be denoised before it drives the model.

A fixed smoothing window cannot do it: a window long enough to bring 5 um down to a fraction of a
micrometre blurs the corners of the step-velocity tests (a 1 ms ramp) by tens of micrometres,
where beta is identified.  So the window is chosen per sample by the intersection of confidence
intervals rule (ICI; Katkovnik, "A new method for varying adaptive bandwidth selection", IEEE
Trans. Signal Processing 47(9), 1999): local cubic fits over windows of growing length give
estimates x_k with standard deviations sigma_k = sigma_x ||h_k|| (larger near the run's ends, where
the fit is evaluated off its centre); the longest window whose
interval x_k +- GAMMA sigma_k still intersects those of all shorter windows is kept.  Over a
constant-velocity stroke that is the longest window; at a corner the bias of the long windows
pushes their intervals apart and a short window is kept.  The shortest is 1 ms, not the raw
sample: a corner is a 1 ms ramp at most on this rig's actuator, and a lone raw sample would be a
one-sample volume spike of 4 sigma_x.

The noise is estimated from the data (robust scale of the third difference, which is blind to
constant acceleration); a run whose displacement is clean to round-off is returned unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.signal import savgol_coeffs, savgol_filter

from .dataset import estimate_velocity
from .gaps import contiguous_slices

WINDOWS_S = (0.5e-3, 1e-3, 2e-3, 4e-3, 8e-3, 16e-3, 32e-3, 64e-3)  # local-fit lengths [s]
POLYORDER = 3        # cubic: constant jerk is fitted without bias
GAMMA = 2.5          # ICI threshold (Katkovnik recommends ~2-3)
CLEAN_STD_M = 1e-8   # below this displacement noise [m] the run is left as it is


@dataclass(frozen=True)
class Denoised:
    """The smoothed displacement [m], its velocity [m/s], the noise estimate [m] and the mean
    window [s] that the rule chose (0 when the run was left as it is)."""

    displacement_m: np.ndarray
    velocity_m_s: np.ndarray
    noise_std_m: float
    mean_window_s: float


def noise_std_m(displacement_m: np.ndarray) -> float:
    """Displacement noise [m]: MAD of the third difference (variance 20 sigma^2 for white noise)."""
    x = np.asarray(displacement_m, dtype=float)
    if x.size < 8:
        return 0.0
    d3 = np.diff(x, 3)
    mad = float(np.median(np.abs(d3 - np.median(d3))))
    return mad / 0.6745 / np.sqrt(20.0)


def _windows(dt_s: float, n: int) -> list[int]:
    out: list[int] = []
    for w in WINDOWS_S:
        k = max(POLYORDER + 2, int(round(w / dt_s)) | 1)
        if k < n and (not out or k > out[-1]):
            out.append(k)
    return out


def denoise(time_s: np.ndarray, displacement_m: np.ndarray, velocity_m_s: np.ndarray | None = None) -> Denoised:
    """Edge-preserving estimate of the true displacement (and its velocity) from a measured one.

    ``velocity_m_s``: a measured velocity, kept as it is; when None the velocity is the local
    fit's derivative over the chosen window.  Uniform sampling is assumed (median interval)."""
    t = np.asarray(time_s, dtype=float)
    x = np.asarray(displacement_m, dtype=float)
    parts = contiguous_slices(t)
    if len(parts) > 1:  # a gap: each stretch on its own (the local fits assume uniform sampling)
        ds = [denoise(t[s], x[s], None if velocity_m_s is None else np.asarray(velocity_m_s)[s]) for s in parts]
        n_of = [d.displacement_m.size for d in ds]
        return Denoised(np.concatenate([d.displacement_m for d in ds]), np.concatenate([d.velocity_m_s for d in ds]),
                        float(np.average([d.noise_std_m for d in ds], weights=n_of)),
                        float(np.average([d.mean_window_s for d in ds], weights=n_of)))
    sigma = noise_std_m(x)
    n = x.size
    dt = float(np.median(np.diff(t))) if n > 1 else 0.0
    wins = _windows(dt, n) if dt > 0 else []
    if sigma < CLEAN_STD_M or not wins:
        v = velocity_m_s if velocity_m_s is not None else estimate_velocity(t, x)
        return Denoised(x, np.asarray(v, dtype=float), sigma, 0.0)
    est = [savgol_filter(x, w, POLYORDER, mode="interp") for w in wins]
    sd = [_fit_std(sigma, w, n) for w in wins]
    lo = np.maximum.accumulate(np.stack([e - GAMMA * s for e, s in zip(est, sd, strict=True)]), axis=0)
    hi = np.minimum.accumulate(np.stack([e + GAMMA * s for e, s in zip(est, sd, strict=True)]), axis=0)
    ok = lo <= hi                              # (K, n): the intervals up to k still intersect
    # the last k of the leading run of True (ok[0] always holds: an interval meets itself)
    k = np.argmin(np.vstack([ok, np.zeros((1, n), bool)]), axis=0) - 1
    stack = np.stack(est)
    xs = stack[k, np.arange(n)]
    if velocity_m_s is not None:
        v = np.asarray(velocity_m_s, dtype=float)
    else:
        dv = np.stack([savgol_filter(x, w, POLYORDER, deriv=1, delta=dt, mode="interp") for w in wins])
        v = dv[k, np.arange(n)]
    win_s = np.array([w * dt for w in wins])
    return Denoised(xs, v, sigma, float(np.mean(win_s[k])))


@lru_cache(maxsize=64)
def _fit_norms(w: int) -> tuple[float, np.ndarray]:
    """||h|| of the length-w local fit at its centre, and at its first w // 2 off-centre positions
    (the same for every run: computed once per window length)."""
    edge = np.array([np.linalg.norm(savgol_coeffs(w, POLYORDER, pos=j)) for j in range(w // 2)])
    edge.setflags(write=False)
    return float(np.linalg.norm(savgol_coeffs(w, POLYORDER))), edge


def _fit_std(sigma: float, w: int, n: int) -> np.ndarray:
    """Standard deviation of the local fit of length w at every sample: at the run's first and
    last w // 2 samples the fit is evaluated off its centre (savgol 'interp'), which is noisier."""
    h = w // 2
    centre, edge = _fit_norms(w)
    sd = np.full(n, sigma * centre)
    sd[:h] = sigma * edge
    sd[n - h:] = sigma * edge[::-1]
    return sd

