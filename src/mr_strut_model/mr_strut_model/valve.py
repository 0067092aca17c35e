"""The MR valve: Bingham plastic in parallel-plate approximation (Buckingham, Eq 6).

An active section of length ``la`` (Bingham, yield stress tau_y) in series with an
inactive Newtonian section of length ``li``.  Symbols (SI):

* c_a = b h^3 / (12 mu la)   active-section Newtonian conductance [m^3/(s Pa)]
* R_i = 12 mu li / (b h^3)   inactive-section resistance [Pa s/m^3]
* y0  = tau_y la / h         so that X = y0 / dPa and the plug holds while |dPa| <= 2 y0

Eq 6 factorises: 1 - 3X + 4X^3 = (1 - 2X)^2 (1 + X), so with w = dPa - 2 y0 >= 0

    Q = c_a w^2 (w + 3 y0) / (w + 2 y0)^2                        (no cancellation at yield)

Forward map Q(dP): dP - 2 y0 = w + R_i Q(w) gives a cubic in w with exactly one positive
root; inverse map dP(Q): Q / c_a = w^2 (w + 3 y0)/(w + 2 y0)^2, again a cubic in w.  Both are
solved in closed form (Cardano / trigonometric) and polished with Newton steps in w, which is
well conditioned, so the result is exact to round-off.

All functions are numba-compiled and usable from Python and from the simulation kernel.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _largest_real_root(b: float, c: float, d: float) -> float:
    """Largest real root of w^3 + b w^2 + c w + d = 0 (closed form)."""
    p = c - b * b / 3.0
    q = 2.0 * b * b * b / 27.0 - b * c / 3.0 + d
    shift = -b / 3.0
    disc = (q * 0.5) ** 2 + (p / 3.0) ** 3
    if disc > 0.0:  # one real root (Cardano)
        s = math.sqrt(disc)
        u = -q * 0.5 + s if q <= 0.0 else -q * 0.5 - s
        u = math.copysign(abs(u) ** (1.0 / 3.0), u)
        t = u - p / (3.0 * u) if u != 0.0 else 0.0
        return t + shift
    if p == 0.0:
        return shift
    r = math.sqrt(-p / 3.0)
    arg = (3.0 * q / (2.0 * p)) * math.sqrt(-3.0 / p)
    arg = min(1.0, max(-1.0, arg))
    return 2.0 * r * math.cos(math.acos(arg) / 3.0) + shift


@njit(cache=True)
def _positive_root(b: float, c: float, d: float, w_max: float) -> float:
    """The unique positive root of w^3 + b w^2 + c w + d (d < 0), polished by Newton.

    ``w_max`` is a known upper bound of the root; the root is kept in [0, w_max].
    """
    w = _largest_real_root(b, c, d)
    if not (w > 0.0) or w > w_max:
        w = 0.5 * w_max
    lo, hi = 0.0, w_max
    for _ in range(60):
        f = ((w + b) * w + c) * w + d
        if f > 0.0:
            hi = w
        else:
            lo = w
        fp = (3.0 * w + 2.0 * b) * w + c
        step = f / fp if fp > 0.0 else 0.0
        w_new = w - step
        if not (lo <= w_new <= hi) or fp <= 0.0:
            w_new = 0.5 * (lo + hi)
        # quadratic convergence: after a relative step below 1e-8 the error is at round-off
        if abs(w_new - w) <= 1e-8 * abs(w_new):
            return w_new
        w = w_new
    return w


@njit(cache=True)
def _positive_root_warm(b: float, c: float, d: float, w_max: float, w0: float) -> float:
    """As :func:`_positive_root`, but Newton from the guess ``w0`` first (in the kernel: the
    previous evaluation's root, a relative distance ~1e-4 away, so two or three polynomial
    steps replace the cube root or arccos of the closed form).  Same stopping rule, hence the
    same root to round-off; a guess outside (0, w_max] or a step that leaves it, a non-positive
    slope, or no convergence in four steps falls back to the closed form.
    """
    if 0.0 < w0 <= w_max:
        w = w0
        for _ in range(4):
            f = ((w + b) * w + c) * w + d
            fp = (3.0 * w + 2.0 * b) * w + c
            if not (fp > 0.0):
                break
            w_new = w - f / fp
            if not (0.0 < w_new <= w_max):
                break
            if abs(w_new - w) <= 1e-8 * w_new:
                return w_new
            w = w_new
    return _positive_root(b, c, d, w_max)


@njit(cache=True)
def q_w_of_dp(dp: float, tau_y: float, mu: float, la: float, li: float, b: float, h: float,
              w0: float) -> tuple[float, float]:
    """:func:`q_of_dp` warm-started from a previous root ``w0`` [Pa]: returns (Q [m^3/s], w [Pa]).

    w = dPa - 2 y0 is the active section's pressure drop above yield (``w0`` if no cubic was
    solved, so that it can be passed on to the next call).
    """
    s = 1.0 if dp >= 0.0 else -1.0
    e_tot = abs(dp)
    h3 = h * h * h
    ri = 12.0 * mu * li / (b * h3)
    if la <= 0.0:
        return s * e_tot / ri, w0
    ca = b * h3 / (12.0 * mu * la)
    y0 = tau_y * la / h
    e = e_tot - 2.0 * y0
    if e <= 0.0:
        return 0.0, w0
    if y0 <= 0.0:
        return s * e_tot / (1.0 / ca + ri), w0
    if ri <= 0.0:
        # no inactive section: w = e exactly (the cubic below becomes (w - e)(w + 2 y0)^2, whose
        # double root next to the wanted one costs the root-finder ~1e-8 of precision)
        return s * ca * e * e * (e + 3.0 * y0) / ((e + 2.0 * y0) ** 2), e
    r = ca * ri
    # e (w + 2y0)^2 = w (w + 2y0)^2 + r w^2 (w + 3 y0)   (cubic in w = dPa - 2 y0)
    a3 = 1.0 + r
    bb = (4.0 * y0 + 3.0 * r * y0 - e) / a3
    cc = (4.0 * y0 * y0 - 4.0 * e * y0) / a3
    dd = -4.0 * e * y0 * y0 / a3
    w = _positive_root_warm(bb, cc, dd, e, w0)
    return s * ca * w * w * (w + 3.0 * y0) / ((w + 2.0 * y0) ** 2), w


@njit(cache=True)
def q_of_dp(dp: float, tau_y: float, mu: float, la: float, li: float, b: float, h: float) -> float:
    """Flow Q [m^3/s] through the valve at total pressure drop dp = P2 - P1 [Pa].

    Positive Q flows from chamber 2 to chamber 1 (compression).  Zero while the plug holds
    (|dp| <= 2 tau_y la / h).  Closed form (no warm start).
    """
    return q_w_of_dp(dp, tau_y, mu, la, li, b, h, 0.0)[0]


@njit(cache=True)
def dpa_of_q(q: float, tau_y: float, mu: float, la: float, b: float, h: float) -> float:
    """Pressure drop over the active (Bingham) section alone for flow q [Pa]."""
    if la <= 0.0:
        return 0.0
    s = 1.0 if q >= 0.0 else -1.0
    qa = abs(q)
    if qa == 0.0:
        return 0.0
    h3 = h * h * h
    ca = b * h3 / (12.0 * mu * la)
    y0 = tau_y * la / h
    sq = qa / ca
    if y0 <= 0.0:
        return s * sq
    # w^2 (w + 3 y0) = sq (w + 2 y0)^2 ; the root is below sq (since (w+3y0)/(w+2y0)^2 w^2 >= ...)
    w_max = sq + y0
    w = _positive_root(3.0 * y0 - sq, -4.0 * sq * y0, -4.0 * sq * y0 * y0, w_max)
    return s * (2.0 * y0 + w)


@njit(cache=True)
def dp_of_q(q: float, tau_y: float, mu: float, la: float, li: float, b: float, h: float) -> float:
    """Inverse map: total pressure drop [Pa] that drives flow q [m^3/s] (0 at q = 0)."""
    ri = 12.0 * mu * li / (b * h * h * h)
    return dpa_of_q(q, tau_y, mu, la, b, h) + ri * q


def yield_dp(tau_y: float, la: float, h: float) -> float:
    """Pressure drop below which the plug holds and no fluid flows [Pa]."""
    return 2.0 * tau_y * la / h


def q_of_dp_array(dp: np.ndarray, tau_y: float, mu: float, la: float, li: float, b: float, h: float) -> np.ndarray:
    """Vectorised convenience wrapper of :func:`q_of_dp`."""
    return np.array([q_of_dp(float(v), tau_y, mu, la, li, b, h) for v in np.ravel(dp)]).reshape(np.shape(dp))
