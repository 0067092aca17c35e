"""Herschel-Bulkley fluid in the active gap (Lee & Wereley 1999) instead of Bingham.

docs/effects.md, ``herschel_bulkley``.  Above the yield stress the MR fluid's shear
stress need not grow linearly with shear rate.  The Herschel-Bulkley law, written about a
reference shear rate gamma_ref so that mu keeps its meaning and n = 1 is exactly Bingham:

    tau = tau_y + mu gamma_ref (gamma / gamma_ref)^n = tau_y + K' gamma^n,
    K' = mu gamma_ref^(1 - n)                                                  (HB1)

Parallel-plate slit of gap h, width b, active length la, pressure drop dpa (the quasi-steady
analysis of Lee & Wereley 1999, J. Intell. Mater. Syst. Struct. 10, 761-769).  With the
pressure gradient G = dpa / la the shear stress is G y (y from the mid-plane), the wall stress
tau_w = G h / 2 and the plug |y| < tau_y / G.  Integrating the velocity profile,
q = 2 int_0^{h/2} y gamma(y) dy, and with tau = G y, S = tau_w - tau_y:

    q / width = 2 / (G^2 K'^(1/n)) [S^(2+1/n) / (2+1/n) + tau_y S^(1+1/n) / (1+1/n)]   (HB2)

for tau_w > tau_y and 0 while tau_w <= tau_y (the plug holds, the same yield pressure
2 tau_y la / h as Eq 6).  Q = b q.  Written with r = tau_y / tau_w (no division by G):

    q / width = (h^2 / 2) (tau_w / K')^(1/n) (1 - r)^(1+1/n) [(1 - r)/(2+1/n) + r/(1+1/n)]  (HB3)

At n = 1, K' = mu, (HB3) is (h^3 G / (24 mu)) (1 - r)^2 (2 + r) = Buckingham's Eq 6 with
X = r / 2 (the forward hook evaluates (HB3) for every n, explicit; the inverse hook returns the
baseline's closed-form valve.dpa_of_q at n = 1 and a bracketed Newton on (HB3) otherwise).

Derivative for Newton: with J = int_{tau_y}^{tau_w} tau gamma(tau) dtau, q = h^2 J / (2 tau_w^2),
dq/dtau_w = (h^2 / (2 tau_w)) gamma_w - 2 q / tau_w, gamma_w = ((tau_w - tau_y) / K')^(1/n).  (HB4)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import valve as _valve
from ..layout import P_B, P_H, P_LA, P_MU
from ..parameter import Parameter
from .base import Effect

I_N = 0       # flow index n [1]
I_GREF = 1    # reference shear rate gamma_ref [1/s]


@njit(cache=True)
def slit_q_per_width(tau_w: float, tau_y: float, mu: float, gamma_ref: float, n: float, h: float) -> float:
    """Flow per unit width [m^2/s] of a Herschel-Bulkley slit at wall stress tau_w [Pa] (HB3).

    tau_y [Pa] yield stress, mu [Pa s] plastic viscosity at gamma_ref [1/s], n [1] flow index,
    h [m] gap.  Zero while tau_w <= tau_y.
    """
    if tau_w <= tau_y or tau_w <= 0.0:
        return 0.0
    r = tau_y / tau_w
    a = 1.0 / n
    # (tau_w / K')^(1/n) = gamma_ref (tau_w / (mu gamma_ref))^(1/n)   (HB1)
    gam = gamma_ref * (tau_w / (mu * gamma_ref)) ** a
    return 0.5 * h * h * gam * (1.0 - r) ** (1.0 + a) * ((1.0 - r) / (2.0 + a) + r / (1.0 + a))


@njit(cache=True)
def slit_tau_w(qw: float, tau_y: float, mu: float, gamma_ref: float, n: float, h: float) -> float:
    """Wall stress [Pa] at which the slit carries qw >= 0 [m^2/s] per unit width (inverse of HB3).

    Bracketed Newton on (HB3) with the derivative (HB4).  Lower bound: q(tau_y + S0) <= qw where
    S0 is the yield-free inverse, because q(tau_w) <= q_0(tau_w - tau_y) for every n > 0.
    """
    if qw <= 0.0:
        return tau_y
    a = 1.0 / n
    # yield-free inverse: qw = (h^2/2) gamma_ref (S0 / (mu gamma_ref))^(1/n) / (2 + 1/n)
    s0 = mu * gamma_ref * (2.0 * (2.0 + a) * qw / (h * h * gamma_ref)) ** n
    lo = tau_y + s0
    hi = 2.0 * lo
    for _ in range(200):
        if slit_q_per_width(hi, tau_y, mu, gamma_ref, n, h) >= qw:
            break
        lo = hi
        hi *= 2.0
    tw = lo
    for _ in range(100):
        f = slit_q_per_width(tw, tau_y, mu, gamma_ref, n, h) - qw
        if f > 0.0:
            hi = tw
        else:
            lo = tw
        gam_w = gamma_ref * ((tw - tau_y) / (mu * gamma_ref)) ** a if tw > tau_y else 0.0
        fp = 0.5 * h * h * gam_w / tw - 2.0 * (f + qw) / tw          # (HB4)
        tn = tw - f / fp if fp > 0.0 else 0.5 * (lo + hi)
        if not (lo < tn < hi):
            tn = 0.5 * (lo + hi)
        if abs(tn - tw) <= 1e-15 * tn or hi - lo <= 1e-15 * hi:
            return tn
        tw = tn
    return tw


@njit(cache=True)
def active_q(dpa: float, tau_y: float, p: np.ndarray, o: int) -> float:
    """Flow Q [m^3/s] through the active gap at pressure drop dpa [Pa] (HB2/HB3), sign of dpa."""
    n = p[o + I_N]
    h = p[P_H]
    # explicit for every n (at n = 1 it is Eq 6 factorised; valve.q_of_dp with li = 0 is avoided:
    # its cubic has a double root there and loses ~1e-8 relative)
    tau_w = abs(dpa) * h / (2.0 * p[P_LA])  # tau_w = G h / 2, G = dpa / la (la > 0 required)
    q = p[P_B] * slit_q_per_width(tau_w, tau_y, p[P_MU], p[o + I_GREF], n, h)
    return math.copysign(q, dpa)


@njit(cache=True)
def active_dpa(q: float, tau_y: float, p: np.ndarray, o: int) -> float:
    """Active-gap pressure drop [Pa] that drives flow q [m^3/s] (inverse of active_q; 0 at q = 0)."""
    n = p[o + I_N]
    if n == 1.0:  # exactly Bingham (Eq 6 inverse, closed form)
        return _valve.dpa_of_q(q, tau_y, p[P_MU], p[P_LA], p[P_B], p[P_H])
    if q == 0.0:
        return 0.0
    h = p[P_H]
    tw = slit_tau_w(abs(q) / p[P_B], tau_y, p[P_MU], p[o + I_GREF], n, h)
    return math.copysign(2.0 * p[P_LA] * tw / h, q)


EFFECT = Effect(
    name="herschel_bulkley",
    physics=("The fluid above yield follows tau = tau_y + K' gamma^n (Herschel-Bulkley) rather than the "
             "Bingham tau_y + mu gamma: shear thickening (n > 1) makes the valve pressure drop grow faster "
             "than linearly with flow, shear thinning (n < 1) slower; the yield pressure is unchanged."),
    equations=("tau = tau_y + mu gamma_ref (gamma/gamma_ref)^n; slit flow per width "
               "q = 2/(G^2 K'^(1/n)) [S^(2+1/n)/(2+1/n) + tau_y S^(1+1/n)/(1+1/n)], G = dpa/la, "
               "tau_w = G h/2, S = tau_w - tau_y, K' = mu gamma_ref^(1-n), Q = b q, no flow while "
               "tau_w <= tau_y (Lee & Wereley 1999; docs/effects.md). n = 1 is Eq 6 exactly."),
    signature=("like minor_loss (dP grows non-linearly with velocity), but scales with the fluid's shear "
               "rate and interacts with the plug: its share depends on current"),
    shows_in=("quasi_steady", "half_sine", "sinusoid"),
    channels=("p_fluid", "force"),
    parameters=(
        Parameter("n_hb", "1", 1.3, 0.2, 3.0, "assumed",
                  "Herschel-Bulkley flow index; 1 = Bingham (off); > 1 shear thickening, which is what "
                  "reproduces the paper's faster-than-linear growth of dP (Fig 14)", plausible=(0.8, 2.0)),
        Parameter("gamma_ref_1_s", "1/s", 3.0e4, 1.0, 1.0e7, "derived",
                  "reference shear rate at which the HB viscous stress equals mu gamma_ref: the nominal "
                  "Newtonian wall shear rate 6 a2i v/(b h^2) = 2.86e4 1/s at v = 0.1 m/s, rounded"),
    ),
    hooks={"active_q": active_q, "active_dpa": active_dpa},
    strength="n_hb",
    neutral=1.0,
    fit=("n_hb",),
    magnitude={"n_hb": 1.4},
    reference=("Lee, D.Y., Wereley, N.M. (1999) Quasi-steady Herschel-Bulkley analysis of electro- and "
               "magneto-rheological flow mode dampers, J. Intell. Mater. Syst. Struct. 10, 761-769; "
               "docs/effects.md"),
)
