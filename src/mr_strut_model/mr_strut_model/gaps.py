"""Samples inserted across the gaps of a time base, so that one dropout does not set the step of
a whole run.

The kernel takes the same number of internal steps in every sample interval, enough for the
longest one (``StrutModel.n_sub``).  A record with a gap -- a DAQ dropout, a paused logger, a
hand-cut file -- would then integrate every sample at the gap's resolution: a 50 ms gap in a
10 kHz record makes every simulation of it ~6x slower, a 1 s gap ~100x, and every fit runs
hundreds.  Instead, points are inserted inside each interval longer than GAP_FACTOR times the
median one, at most the median apart, on the inputs the kernel would have used there: cubic
Hermite interpolation of displacement with its velocity, linear current (kernel.hermite_row,
kernel.inputs_at).  A cubic on a sub-interval is its own Hermite interpolant, so the kernel sees
the same inputs and integrates with the same bound on its step; only the intervals' step count
differs.  The caller keeps the outputs at the original samples (``keep``).  SI units.
"""

from __future__ import annotations

import numpy as np

GAP_FACTOR = 1.5  # an interval longer than this times the median one is a gap


def _intervals(t_s: np.ndarray, factor: float) -> tuple[np.ndarray, float, np.ndarray]:
    """(sample intervals [s], their median [s], which of them are gaps); t_s has >= 3 samples."""
    dt = np.diff(t_s)
    ref = float(np.median(dt))
    return dt, ref, dt > factor * ref


def contiguous_slices(t_s: np.ndarray, factor: float = GAP_FACTOR) -> list[slice]:
    """The stretches of a time base between its gaps (one slice when it has none).  Filters that
    assume uniform sampling (Savitzky-Golay derivatives, the displacement denoiser) run on each:
    across a gap they would take a 40 ms jump in x for one sample's, a velocity of metres per second."""
    if t_s.size < 3:
        return [slice(0, t_s.size)]
    cuts = np.flatnonzero(_intervals(t_s, factor)[2]) + 1
    edges = [0, *cuts.tolist(), t_s.size]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def fill_gaps(t_s: np.ndarray, x_m: np.ndarray, v_m_s: np.ndarray, i_a: np.ndarray,
              factor: float = GAP_FACTOR) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """(t, x, xdot, current, keep) with points inserted in every gap, ``keep`` the indices of the
    original samples in the new arrays; None when the time base has no gap."""
    if t_s.size < 3:
        return None
    dt, ref, gap = _intervals(t_s, factor)
    if not gap.any():
        return None
    m = np.ones(dt.size, dtype=np.int64)
    m[gap] = np.ceil(dt[gap] / ref - 1e-9).astype(np.int64)
    start = np.cumsum(m) - m                      # index of each original sample k < n - 1 in the output
    k = np.repeat(np.arange(dt.size), m)          # the interval each output point lies in
    u = (np.arange(k.size) - start[k]) / m[k]     # its position in that interval, [0, 1)
    h = dt[k]
    x0, x1, v0, v1 = x_m[k], x_m[k + 1], v_m_s[k] * h, v_m_s[k + 1] * h
    u2, u3 = u * u, u * u * u
    x = (2 * u3 - 3 * u2 + 1) * x0 + (u3 - 2 * u2 + u) * v0 + (-2 * u3 + 3 * u2) * x1 + (u3 - u2) * v1
    v = ((6 * u2 - 6 * u) * x0 + (3 * u2 - 4 * u + 1) * v0 + (-6 * u2 + 6 * u) * x1 + (3 * u2 - 2 * u) * v1) / h
    cur = i_a[k] + (i_a[k + 1] - i_a[k]) * u
    t = t_s[k] + h * u
    # the original samples themselves exactly (u = 0), and the last one
    t[start], x[start], v[start], cur[start] = t_s[:-1], x_m[:-1], v_m_s[:-1], i_a[:-1]
    keep = np.append(start, k.size)
    return (np.append(t, t_s[-1]), np.append(x, x_m[-1]), np.append(v, v_m_s[-1]), np.append(cur, i_a[-1]), keep)
