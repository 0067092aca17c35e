"""The model's displacement input: the measured x made consistent with the velocity channel.

The kernel interpolates x between samples with xdot as its derivative (strut.py), and the
fluid is stiff: beta a2i dx / v2 ~ 3 kPa per um at the identified beta.  Sample-to-sample LVDT
noise on x (a few um) would therefore act as a velocity and pump the chambers, putting 15-22 kPa
RMS of noise, and a bias, into the predicted pressure that no model error explains (errors in
variables).  With a velocity channel the displacement is rebuilt as a complementary filter:

    xi[k]  = xi[k-1] + (v[k] + v[k-1]) (t[k] - t[k-1]) / 2        trapezoid integral of v
    d[k]   = x[k] - xi[k]                                          what x adds: level and drift
    x_m[k] = xi[k] + mean(d[k - P], ..., d[k + L])                 a centred WINDOW_S moving mean

(K = WINDOW_S / dt samples, P = K // 2, L = K - 1 - P; before the first sample the mean of the
first K values of d stands in, after the last one the mean of the last K), so fast motion comes
from the velocity and the absolute level and slow drift from x, without its noise (5 um white ->
0.22 um) and without a velocity bias accumulating.  For consistent noise-free inputs x_m equals
x to within the trapezoid rule's error.  A record shorter than K samples is left as measured.

Why centred, not causal: any causal filter starts from x[0] alone, one noise sample, and then
moves x_m by that sample's error (5-8 um) as it converges; against a plug that holds, that is
15-25 kPa of predicted pressure at the start of every test.  The centred mean needs L samples
(25 ms at 10 kHz) of look-ahead, K before its first output: the live observer
(``CentredFusion.push`` frame by frame, ``finish`` when the record ends) therefore gives its
prediction that much later, and computes exactly what the offline workbench does (``fuse``
over a whole run is the same stream in one piece), bit for bit.  SI units.
"""

from __future__ import annotations

import numpy as np
from numba import njit

WINDOW_S = 0.05  # moving-mean window for x's slow part [s]: noise / 22 at 10 kHz
RATE_SAMPLES = 11  # the window length in samples comes from the median step of the first 11 samples

# state vector layout of the stream
S_T, S_V, S_XI, S_N, S_SUM, S_M0 = range(6)


@njit(cache=True)
def _push(t, x, v, state, d_ring, xi_ring, x_ring, k, out) -> int:
    """Push samples; write the outputs that became computable to ``out``; return how many."""
    pad = k // 2
    lead = k - 1 - pad
    m = 0
    for j in range(t.size):
        i = int(state[S_N])
        if i == 0:
            xi = 0.0
        else:
            xi = state[S_XI] + 0.5 * (v[j] + state[S_V]) * (t[j] - state[S_T])
        d = x[j] - xi
        slot = i % k
        d_old = d_ring[slot]  # d[i - k] (read before it is overwritten)
        d_ring[slot] = d
        xi_ring[slot] = xi
        x_ring[slot] = x[j]
        state[S_T], state[S_V], state[S_XI], state[S_N] = t[j], v[j], xi, i + 1
        if i == k - 1:
            s = 0.0
            for q in range(k):
                s += d_ring[q]
            m0 = s / k
            state[S_M0] = m0
            s = pad * m0
            for q in range(lead + 1):
                s += d_ring[q]
            out[m] = xi_ring[0] + s / k
            m += 1
            for jj in range(1, pad + 1):  # outputs 1..pad: the window slides over d[lead+1..k-1],
                s += d_ring[jj + lead] - m0  # dropping the start padding
                out[m] = xi_ring[jj] + s / k
                m += 1
            state[S_SUM] = s
        elif i >= k:
            s = state[S_SUM] + d - d_old
            state[S_SUM] = s
            out[m] = xi_ring[(i - lead) % k] + s / k
            m += 1
    return m


@njit(cache=True)
def _finish(state, d_ring, xi_ring, x_ring, k, out) -> int:
    """The outputs still owed at the end of the record (end padding); return how many."""
    n = int(state[S_N])
    pad = k // 2
    lead = k - 1 - pad
    if n < k:  # too short to filter: as measured
        for j in range(n):
            out[j] = x_ring[j]
        return n
    s_end = 0.0
    for q in range(n - k, n):
        s_end += d_ring[q % k]
    m_end = s_end / k
    s = state[S_SUM]
    m = 0
    for j in range(n - lead, n):  # j - 1 >= pad here (n >= k): the window drops d[j - 1 - pad]
        s += m_end - d_ring[(j - 1 - pad) % k]
        out[m] = xi_ring[j % k] + s / k
        m += 1
    return m


class CentredFusion:
    """Streaming form: ``push`` consecutive chunks of one record (each call returns the model
    displacement [m] of the oldest samples not yet returned, in order), ``finish`` at its end
    (returns the rest and starts a new record)."""

    def __init__(self, window_s: float = WINDOW_S) -> None:
        if not window_s > 0.0:
            raise ValueError(f"input fusion window {window_s!r} s must be > 0")
        self.window_s = float(window_s)
        self.reset()

    def reset(self) -> None:
        self.k = 0                    # window [samples], from the first RATE_SAMPLES samples
        self._held: list[np.ndarray] = []
        self.state = np.zeros(6)
        self.rings: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def delay_samples(self) -> int:
        """Samples pushed whose output is still owed."""
        held = sum(h.shape[1] for h in self._held)
        if self.k == 0:
            return held
        n = int(self.state[S_N])
        return n if n < self.k else self.k - 1 - self.k // 2

    def _start(self, t: np.ndarray) -> None:
        dt = float(np.median(np.diff(t[:RATE_SAMPLES])))
        if not dt > 0.0:
            raise ValueError("input fusion: time does not increase")
        self.k = max(1, int(round(self.window_s / dt)))
        self.rings = (np.zeros(self.k), np.zeros(self.k), np.zeros(self.k))

    def push(self, t_s: np.ndarray, x_m: np.ndarray, v_m_s: np.ndarray) -> np.ndarray:
        """Time [s], measured displacement [m] and velocity [m/s] of the next samples."""
        blk = np.vstack([np.asarray(t_s, float), np.asarray(x_m, float), np.asarray(v_m_s, float)])
        if self.k == 0:
            self._held.append(blk)
            if sum(h.shape[1] for h in self._held) < RATE_SAMPLES:
                return np.empty(0)
            blk = np.hstack(self._held)
            self._held = []
            self._start(blk[0])
        return self._run(blk)

    def _run(self, blk: np.ndarray) -> np.ndarray:
        assert self.rings is not None
        out = np.empty(blk.shape[1] + self.k)
        m = _push(np.ascontiguousarray(blk[0]), np.ascontiguousarray(blk[1]), np.ascontiguousarray(blk[2]),
                  self.state, *self.rings, self.k, out)
        return out[:m]

    def finish(self) -> np.ndarray:
        """The model displacement of the samples still owed; the next push starts a new record."""
        if self.k == 0 and self._held:
            blk = np.hstack(self._held)
            self._held = []
            if blk.shape[1] >= 2:
                self._start(blk[0])
                head = self._run(blk)
            else:
                self.reset()
                return blk[1].copy()
        elif self.k == 0:
            return np.empty(0)
        else:
            head = np.empty(0)
        assert self.rings is not None
        out = np.empty(self.k)
        m = _finish(self.state, *self.rings, self.k, out)
        res = np.concatenate([head, out[:m]])
        self.reset()
        return res


def fuse(t_s: np.ndarray, x_m: np.ndarray, v_m_s: np.ndarray, window_s: float = WINDOW_S) -> np.ndarray:
    """The model displacement [m] of a whole record: the stream in one piece."""
    f = CentredFusion(window_s)
    return np.concatenate([f.push(t_s, x_m, v_m_s), f.finish()])
