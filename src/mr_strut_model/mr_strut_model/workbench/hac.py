"""The workbench's one HAC (heteroskedasticity and autocorrelation consistent) estimator.

Newey-West: the covariance of a sum sum_t u_t of a series u (n, k) that is correlated in time is

    V = sum_{|l| <= L} w_l sum_t u_{t+l} u_t',   w_l = 1 - |l| / (L + 1)   (Bartlett weights),

summed within each segment (a test, or a test x channel) with no lags across segments, because
segments are independent records.  The Bartlett weights keep V positive semi-definite.

One bandwidth rule (:func:`residual_lag`, docs/statistics.md "HAC bandwidth"): L is twice the first lag
at which the autocorrelation of a series, pooled over its segments, falls below ``CROSSING_RHO``
(at least 2, at most a cap).  The caller chooses the series (the diagnosis its residual, the fit's
standard errors each test's leading score direction) and the cap.

Both the diagnosis (``diagnose.score_test``, ``diagnose._heldout_z``) and the fit's standard errors
(``identify.refine``) use it.  A leaf module (numpy only).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

CROSSING_RHO = 0.05      # the autocorrelation has "died out" below this
MAX_LAG_SAMPLES = 2000   # default cap on the bandwidth [samples]: 2 s at the diagnosis' 1 kHz


def autocovariance_sums(u: np.ndarray, max_lag: int) -> np.ndarray:
    """sum_t u_t u_{t+l} for l = 0..max_lag of a 1-D series (FFT; zero beyond its length)."""
    n = u.size
    lag = min(max_lag, n - 1)
    m = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(u, m)
    ac = np.fft.irfft(f * np.conj(f), m)[:lag + 1]
    out = np.zeros(max_lag + 1)
    out[:lag + 1] = ac
    return out


def residual_lag(r: np.ndarray, slices: Sequence[slice], max_lag: int = MAX_LAG_SAMPLES) -> tuple[int, float]:
    """HAC bandwidth L [samples] and integrated autocorrelation time tau_int [samples] of a segmented series.

    rho(l) is the autocorrelation pooled over the segments ``r[s]``, each about its own mean.  L is twice
    the first lag where rho < CROSSING_RHO, at least 2 and at most ``max_lag``;
    tau_int = 1 + 2 sum_{l<=L} (1 - l/(L+1)) rho(l) (n / tau_int is the effective sample size).
    """
    ac = np.zeros(max_lag + 1)
    for s in slices:
        seg = r[s]
        if seg.size > 2:
            ac += autocovariance_sums(seg - seg.mean(), max_lag)
    if ac[0] <= 0:
        return min(2, max_lag), 1.0
    rho = ac / ac[0]
    below = np.nonzero(rho < CROSSING_RHO)[0]
    first = int(below[0]) if below.size else max_lag
    lag = int(min(max_lag, max(2, 2 * first)))
    w = 1.0 - np.arange(1, lag + 1) / (lag + 1.0)
    tau = 1.0 + 2.0 * float(np.sum(w * rho[1:lag + 1]))
    return lag, float(max(tau, 1.0))


def hac_cov(u: np.ndarray, slices: Sequence[slice], lag: int) -> np.ndarray:
    """Newey-West (Bartlett) covariance of sum_t u_t, u (n, k), no cross-segment lags [unit of u squared].

    The definition summed lag by lag: O(n k^2 L), for short bandwidths and as the reference of
    :func:`hac_cov_fast`, which gives the same to round-off."""
    k = u.shape[1]
    v = np.zeros((k, k))
    w = 1.0 - np.arange(0, lag + 1) / (lag + 1.0)
    for s in slices:
        seg = u[s]
        n = seg.shape[0]
        if n == 0:
            continue
        v += seg.T @ seg
        for j in range(1, min(lag, n - 1) + 1):
            g = seg[j:].T @ seg[:-j]
            v += w[j] * (g + g.T)
    return v


def hac_cov_fast(u: np.ndarray, slices: Sequence[slice], lag: int) -> np.ndarray:
    """:func:`hac_cov` via FFT cross-covariances: O(k^2 n log n) whatever the bandwidth (the one in use)."""
    k = u.shape[1]
    v = np.zeros((k, k))
    w = 1.0 - np.arange(0, lag + 1) / (lag + 1.0)
    for s in slices:
        seg = u[s]
        n = seg.shape[0]
        if n < 2:
            if n == 1:
                v += seg.T @ seg
            continue
        m = 1 << (2 * n - 1).bit_length()
        f = np.fft.rfft(seg, m, axis=0)
        L = min(lag, n - 1)
        for a in range(k):
            for b in range(a, k):
                cc = np.fft.irfft(f[:, a] * np.conj(f[:, b]), m)
                # cc[l] = sum_t u_a[t+l] u_b[t]; negative lags at the end
                tot = cc[0] + float(np.sum(w[1:L + 1] * (cc[1:L + 1] + cc[m - L:][::-1])))
                v[a, b] += tot
                if b != a:
                    v[b, a] += tot
    return v
