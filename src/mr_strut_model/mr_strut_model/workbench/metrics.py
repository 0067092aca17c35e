"""Goodness of fit and where it fails: NRMSE / fit %, error breakdowns, residual analysis.

Conventions (MATLAB ``compare`` / ``resid``):

* ``nrmse(y, yhat) = ||y - yhat|| / ||y - mean(y)||`` and ``fit_percent = 100 (1 - nrmse)``
  (100 % is a perfect fit, 0 % is no better than the mean, negative is worse).  Samples where
  a transducer sat at the end of its range are censored (``residual``).
* Residual whiteness: the normalised autocorrelation r_ee(k) / r_ee(0), k = 0..25, with the 99 %
  band +-2.576 / sqrt(N) of a white sequence.  Residual-input cross-correlation r_eu(k), k = -25..25,
  normalised by sqrt(r_ee(0) r_uu(0)), with the 99 % band +-2.576 sqrt(sum_|j|<=25 r_ee(j) r_uu(j) / N)
  (the variance of the estimate for e independent of u; 2.576 / sqrt(N) when e is white).  Both are
  computed at most at ``RESID_RATE_HZ`` (1 kHz: 25 lags then span 25 ms, ten pressure time constants).
* Breakdowns pool the residuals of all tests per channel and give the RMS error [SI unit of the
  channel] and the RMS relative to the channel's campaign standard deviation in each class:
  velocity band (|xdot|, 10 ms derivative of x), coil current, compression (xdot > 5 mm/s) vs extension (xdot < -5 mm/s)
  vs rest, transient (within 20 ms after |xddot| > 2 m/s^2 or |dI/dt| > 20 A/s) vs steady state.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.signal import savgol_filter

from ..dataset import CHANNELS, TestRun
from .segment import smoothed_velocity
from .signals import clipped, noise_sigma

Z99 = 2.5758293035489  # two-sided 99 % normal quantile
VELOCITY_BANDS_M_S = (0.0, 0.005, 0.02, 0.05, 0.15, 0.3, math.inf)
REST_SPEED_M_S = 0.005
TRANSIENT_ACCEL_M_S2 = 2.0
TRANSIENT_DIDT_A_S = 20.0
TRANSIENT_WINDOW_S = 0.02
RESID_RATE_HZ = 1000.0
MAX_LAG = 25


def _relative_norm(e: np.ndarray, y: np.ndarray) -> float:
    """||e|| / ||y - mean(y)|| (nan when y is constant)."""
    den = float(np.linalg.norm(y - y.mean()))
    if den == 0.0 or not math.isfinite(den):
        return math.nan
    return float(np.linalg.norm(e)) / den


def nrmse(y: np.ndarray, yhat: np.ndarray) -> float:
    """||y - yhat|| / ||y - mean(y)|| (nan when y is constant)."""
    y = np.asarray(y, dtype=float)
    return _relative_norm(y - np.asarray(yhat, dtype=float), y)


def fit_percent(y: np.ndarray, yhat: np.ndarray) -> float:
    """MATLAB ``compare`` fit: 100 (1 - NRMSE) [%]."""
    return 100.0 * (1.0 - nrmse(y, yhat))


def residual(y: np.ndarray, yhat: np.ndarray) -> np.ndarray:
    """Measured minus model [unit of the channel], censored where the transducer sat at the end
    of its range (``signals.clipped``): there the reading only says "at or beyond the
    limit", so a model beyond it agrees (0) and a model short of it is off by its distance to the
    limit.  A twin's fluid transducer floored at 0 Pa gauge through half of a 3 Hz half-sine's
    extension would otherwise count the model's sub-atmospheric prediction as its error."""
    y = np.asarray(y, dtype=float)
    yhat = np.asarray(yhat, dtype=float)
    e = y - yhat
    clip = clipped(y)
    if clip.any():
        lo = clip & (y == y.min())
        hi = clip & (y == y.max())
        e[lo] = np.minimum(0.0, e[lo])
        e[hi] = np.maximum(0.0, e[hi])
    return e


def censored_nrmse(y: np.ndarray, yhat: np.ndarray) -> float:
    """||residual(y, yhat)|| / ||y - mean(y)||: ``nrmse`` with saturated samples censored."""
    y = np.asarray(y, dtype=float)
    return _relative_norm(residual(y, yhat), y)


def run_metrics(run: TestRun, pred: object) -> dict[str, dict[str, float]]:
    """{"nrmse": {ch: ...}, "fit_percent": {ch: ...}} for the channels the run measured (saturated
    samples censored, see ``residual``)."""
    out: dict[str, dict[str, float]] = {"nrmse": {}, "fit_percent": {}}
    for ch in run.measured_channels():
        y = run.channel(ch)
        e = censored_nrmse(y, pred.channel(ch))  # type: ignore[attr-defined]
        out["nrmse"][ch] = e
        out["fit_percent"][ch] = 100.0 * (1.0 - e)
    return out


def noise_referenced(run: TestRun, pred: object) -> dict[str, dict[str, float]]:
    """Errors on the scale of the noise, which mean something on every piece of data.

    On a hold the pressures barely move, so ||y - mean(y)|| is the noise itself and the NRMSE of
    even a perfect model is about 1 (fit % near 0).  Per channel: ``noise`` (its white-noise
    standard deviation estimated from the data, ``signals.noise_sigma``, SI unit of the
    channel), ``rms_over_noise`` (residual RMS over that: 1 is at the noise floor) and
    ``spread_over_noise`` (the channel's standard deviation over it: below ``HOLD_SPREAD`` its
    NRMSE / fit % carry no information and the printout shows ``rms_over_noise`` instead)."""
    out: dict[str, dict[str, float]] = {"noise": {}, "rms_over_noise": {}, "spread_over_noise": {}}
    for ch in run.measured_channels():
        y = run.channel(ch)
        sig = noise_sigma(y)
        if not sig > 0:
            continue
        e = residual(y, pred.channel(ch))  # type: ignore[attr-defined]
        out["noise"][ch] = sig
        out["rms_over_noise"][ch] = float(np.sqrt(np.mean(e * e))) / sig
        out["spread_over_noise"][ch] = float(np.std(y)) / sig
    return out


HOLD_SPREAD = 10.0


# -- classes of samples ----------------------------------------------------------------------
def _current_level(current_a: np.ndarray) -> np.ndarray:
    return np.round(np.abs(current_a) / 0.05) * 0.05


def transient_mask(run: TestRun) -> np.ndarray:
    """True within TRANSIENT_WINDOW_S after a fast change of velocity or current.

    Acceleration: a 20 ms Savitzky-Golay second derivative of the displacement; dI/dt: the
    derivative of the current smoothed over 5 ms (both robust to sensor noise).
    """
    t = run.time_s
    if run.n < 7:
        return np.zeros(run.n, bool)
    dt = float(np.median(np.diff(t)))
    win = min(max(7, int(round(0.02 / dt)) | 1), run.n - (1 - run.n % 2))
    acc = savgol_filter(run.displacement_m, win, 3, deriv=2, delta=dt) if win >= 5 else np.gradient(
        np.gradient(run.displacement_m, t), t)
    k = max(1, int(round(0.005 / dt)))
    cur = np.convolve(run.current_a, np.ones(k) / k, mode="same") if k > 1 else run.current_a
    didt = np.gradient(cur, t)
    hit = (np.abs(acc) > TRANSIENT_ACCEL_M_S2) | (np.abs(didt) > TRANSIENT_DIDT_A_S)
    if not hit.any():
        return hit
    dt = float(np.median(np.diff(t)))
    w = max(1, int(round(TRANSIENT_WINDOW_S / dt)))
    # dilate forward in time: sample i is transient if any hit in [i - w, i]
    c = np.concatenate([[0], np.cumsum(hit.astype(np.int64))])
    idx = np.arange(run.n)
    lo = np.maximum(idx - w, 0)
    return (c[idx + 1] - c[lo]) > 0


def sample_classes(run: TestRun) -> dict[str, dict[str, np.ndarray]]:
    """Boolean masks of the run's samples per breakdown class."""
    v = smoothed_velocity(run)
    sp = np.abs(v)
    bands: dict[str, np.ndarray] = {}
    for lo, hi in zip(VELOCITY_BANDS_M_S[:-1], VELOCITY_BANDS_M_S[1:]):
        label = f"{lo:g}-{hi:g}" if math.isfinite(hi) else f">{lo:g}"
        bands[label] = (sp >= lo) & (sp < hi)
    lev = _current_level(run.current_a)
    currents = {f"{c:g}": lev == c for c in np.unique(lev)}
    direction = {"compression": v > REST_SPEED_M_S, "extension": v < -REST_SPEED_M_S,
                 "rest": np.abs(v) <= REST_SPEED_M_S}
    tr = transient_mask(run)
    regime = {"transient": tr, "steady": ~tr}
    return {"velocity_band_m_s": bands, "current_a": currents, "direction": direction, "regime": regime}


def breakdown(runs: Sequence[TestRun], preds: Mapping[str, object]) -> dict[str, dict[str, dict[str, object]]]:
    """Pooled residuals per class: {group: {class: {ch: {"rms": SI, "rel_rms": rms/std, "n": N}}}}.

    ``rel_rms`` divides by the standard deviation of the measured channel over the whole campaign,
    so classes and channels compare on one scale.  Also per kind of test ("kind").
    """
    sums: dict[str, dict[str, dict[str, list[float]]]] = {}
    chan_all: dict[str, list[np.ndarray]] = {}
    for r in runs:
        if r.name not in preds:
            continue
        pred = preds[r.name]
        classes = sample_classes(r)
        classes["kind"] = {str(r.kind or "unknown"): np.ones(r.n, bool)}
        for ch in r.measured_channels():
            y = r.channel(ch)
            e = residual(y, pred.channel(ch))  # type: ignore[attr-defined]
            chan_all.setdefault(ch, []).append(y)
            for group, masks in classes.items():
                for label, m in masks.items():
                    if not m.any():
                        continue
                    cell = sums.setdefault(group, {}).setdefault(label, {}).setdefault(ch, [0.0, 0])
                    cell[0] += float(np.sum(e[m] ** 2))
                    cell[1] += int(m.sum())
    std = {ch: float(np.std(np.concatenate(v))) for ch, v in chan_all.items()}
    out: dict[str, dict[str, dict[str, object]]] = {}
    for group, labels in sums.items():
        out[group] = {}
        for label, chans in labels.items():
            out[group][label] = {}
            for ch, (s2, n) in chans.items():
                rms = math.sqrt(s2 / n) if n else math.nan
                out[group][label][ch] = {"rms": rms, "rel_rms": rms / std[ch] if std.get(ch) else math.nan,
                                         "n": int(n)}
    return out


def worst_classes(bd: Mapping[str, Mapping[str, Mapping[str, Mapping[str, float]]]], top: int = 5
                  ) -> list[tuple[str, str, str, float]]:
    """The (group, class, channel, rel_rms) cells with the largest relative error."""
    cells = [(g, lab, ch, float(v["rel_rms"])) for g, labs in bd.items() if g != "kind"
             for lab, chans in labs.items() for ch, v in chans.items() if math.isfinite(float(v["rel_rms"]))]
    return sorted(cells, key=lambda c: -c[3])[:top]


# -- residual analysis (MATLAB resid) ---------------------------------------------------------
def xcorr_normalised(e: np.ndarray, u: np.ndarray, max_lag: int) -> np.ndarray:
    """r_eu(k) = sum_t e(t + k) u(t) / (N sqrt(r_ee(0) r_uu(0))) for k = -max_lag..max_lag (means removed)."""
    e = np.asarray(e, float) - np.mean(e)
    u = np.asarray(u, float) - np.mean(u)
    n = e.size
    den = n * math.sqrt(float(np.mean(e * e)) * float(np.mean(u * u)))
    out = np.full(2 * max_lag + 1, np.nan)
    if den == 0.0 or n < 2:
        return out
    for i, k in enumerate(range(-max_lag, max_lag + 1)):
        if abs(k) >= n:
            continue
        if k >= 0:
            out[i] = float(np.dot(e[k:], u[:n - k])) / den
        else:
            out[i] = float(np.dot(e[:n + k], u[-k:])) / den
    return out


def acf(e: np.ndarray, max_lag: int = MAX_LAG) -> np.ndarray:
    """Normalised residual autocorrelation r_ee(k) / r_ee(0), k = 0..max_lag."""
    return xcorr_normalised(e, e, max_lag)[max_lag:]


def decimate_for_resid(run: TestRun, rate_hz: float = RESID_RATE_HZ) -> int:
    """Stride that brings the run to at most ``rate_hz`` for the residual analysis."""
    return max(1, int(round(run.rate_hz / rate_hz))) if run.rate_hz > rate_hz else 1


def resid_analysis(e: np.ndarray, inputs: Mapping[str, np.ndarray], max_lag: int = MAX_LAG) -> dict[str, object]:
    """Whiteness and input cross-correlation of one residual sequence, with 99 % bands.

    Returns {"n", "band", "acf": list (k = 0..max_lag), "acf_outside": fraction of k >= 1 outside
    the band, "white": bool, "xcf": {input: list (k = -max_lag..max_lag)}, "xcf_outside":
    {input: fraction}, "xcf_band": {input: band}, "independent": bool}.
    """
    n = int(np.asarray(e).size)
    band = Z99 / math.sqrt(n) if n else math.nan
    r = acf(e, max_lag)
    outside = float(np.mean(np.abs(r[1:]) > band)) if r.size > 1 else math.nan
    res: dict[str, object] = {"n": n, "band": band, "acf": r.tolist(), "acf_outside": outside,
                              "white": bool(outside <= 0.05)}
    xcf: dict[str, list[float]] = {}
    xout: dict[str, float] = {}
    xband: dict[str, float] = {}
    for name, u in inputs.items():
        ru = xcorr_normalised(e, u, max_lag)
        # band: var r_eu = (1/N) sum_j r_ee(j) r_uu(j) for independent e and u (Ljung 1999, 16.6)
        ruu = acf(u, max_lag)
        s = 1.0 + 2.0 * float(np.nansum(r[1:] * ruu[1:]))
        b = Z99 * math.sqrt(max(s, 1e-12) / n) if n else math.nan
        xcf[name] = ru.tolist()
        xband[name] = b
        xout[name] = float(np.nanmean(np.abs(ru) > b)) if ru.size else math.nan
    res["xcf"] = xcf
    res["xcf_band"] = xband
    res["xcf_outside"] = xout
    res["independent"] = bool(all(v <= 0.05 for v in xout.values()))
    return res


def run_resid(run: TestRun, pred: object, max_lag: int = MAX_LAG) -> dict[str, dict[str, object]]:
    """resid_analysis per measured channel of one run, at <= RESID_RATE_HZ, inputs xdot and I."""
    k = decimate_for_resid(run)
    inputs = {"velocity_m_s": run.velocity_m_s[::k], "current_a": run.current_a[::k]}
    inputs = {n: u for n, u in inputs.items() if np.std(u) > 0}
    out: dict[str, dict[str, object]] = {}
    for ch in run.measured_channels():
        e = residual(run.channel(ch), pred.channel(ch))[::k]  # type: ignore[attr-defined]
        out[ch] = resid_analysis(e, inputs, max_lag)
        out[ch]["rate_hz"] = run.rate_hz / k
    return out


def channels_of(runs: Sequence[TestRun]) -> list[str]:
    return [c for c in CHANNELS if any(r.channel(c) is not None for r in runs)]
