"""The valve map (Eq 6) from the geometry, against Table 1 and a root-finder."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from mr_strut_model.params import load_parameter_set
from mr_strut_model.valve import dp_of_q, dpa_of_q, q_of_dp, yield_dp

RIG = load_parameter_set("identified").values
LA, LI, B, H = RIG["la_m"], RIG["li_m"], RIG["b_m"], RIG["h_m"]


def test_table1_from_geometry():
    """1 m/s steady compression, mu = 0.1 Pa s: 3.02 MPa at 65 kPa, control ratio 2.26, Re 815 (3 %)."""
    mu = 0.1
    q = RIG["a2i_m2"] * 1.0
    dp_on = dp_of_q(q, 65e3, mu, LA, LI, B, H)
    dp_off = dp_of_q(q, 0.0, mu, LA, LI, B, H)
    reynolds = 2 * RIG["rho0_kg_m3"] * q / (B * mu)
    assert dp_on == pytest.approx(3.02e6, rel=0.03)
    assert dp_on / dp_off == pytest.approx(2.26, rel=0.03)
    assert reynolds == pytest.approx(815, rel=0.03)


def _reference_flow(dp_mag, tau, mu):
    """Q from a bracketed root-find of dP = dPa + dPi(Q(dPa)) over dPa in [2 y0, dP], with Eq 6
    for Q(dPa) written as ca dPa (1 - 2X)^2 (1 + X) (the same polynomial, factored, so that the
    reference itself keeps full precision next to the yield point)."""
    ca = B * H**3 / (12 * mu * LA)
    ri = 12 * mu * LI / (B * H**3)
    y0 = tau * LA / H

    def q_eq6(dpa):
        x = y0 / dpa
        return ca * dpa * (1 - 2 * x) ** 2 * (1 + x)

    dpa = brentq(lambda d: d + ri * q_eq6(d) - dp_mag, max(2 * y0, 1e-12 * dp_mag), dp_mag,
                 xtol=1e-300, rtol=8.9e-16, maxiter=1000)
    return q_eq6(dpa)


@pytest.mark.parametrize("tau", [0.0, 5e3, 43e3, 65e3])
@pytest.mark.parametrize("mu", [0.1, 0.14])
def test_forward_map_matches_bracketed_root_finder(tau, mu):
    dpy = yield_dp(tau, LA, H)
    grid = np.concatenate([dpy * np.array([0.5, 0.999999, 1.0, 1.000001, 1.001, 1.01, 1.1, 2, 5]),
                           [1e3, 1e5, 1e6, 3e6, 1e7]])
    for dp in grid:
        for sign in (1.0, -1.0):
            q = q_of_dp(sign * dp, tau, mu, LA, LI, B, H)
            if dp <= dpy:
                assert q == 0.0, (dp, dpy)
                continue
            assert math.copysign(1.0, q) == sign
            # reference flow by bracketed root-finding on the total pressure balance
            q_ref = _reference_flow(dp, tau, mu)
            assert abs(abs(q) - q_ref) <= 1e-9 * q_ref, (tau, mu, dp, q, q_ref)


@pytest.mark.parametrize("tau", [0.0, 23.6e3, 43e3, 65e3])
def test_forward_then_inverse_returns_input(tau):
    mu = 0.14
    dpy = yield_dp(tau, LA, H)
    for dp in np.concatenate([dpy * np.array([1.0 + 1e-6, 1.01, 1.5, 3.0]), [2e6, 8e6]]):
        if dp <= dpy:
            continue
        for sign in (1.0, -1.0):
            q = q_of_dp(sign * dp, tau, mu, LA, LI, B, H)
            assert dp_of_q(q, tau, mu, LA, LI, B, H) == pytest.approx(sign * dp, rel=1e-9)
    for q in (1e-9, 1e-6, 1e-4, 1.1e-3, 5e-3):
        for sign in (1.0, -1.0):
            dp = dp_of_q(sign * q, tau, mu, LA, LI, B, H)
            assert q_of_dp(dp, tau, mu, LA, LI, B, H) == pytest.approx(sign * q, rel=1e-9)


def test_plug_holds_below_yield_and_active_section_alone():
    tau = 43e3
    dpy = yield_dp(tau, LA, H)
    assert q_of_dp(0.999 * dpy, tau, 0.14, LA, LI, B, H) == 0.0
    assert q_of_dp(-0.999 * dpy, tau, 0.14, LA, LI, B, H) == 0.0
    # Q -> 0+ the active section drop approaches the yield pressure 2 tau_y la / h
    assert dpa_of_q(1e-12, tau, 0.14, LA, B, H) == pytest.approx(dpy, rel=1e-4)


@pytest.mark.parametrize("tau", [5e3, 43e3, 65e3])
def test_active_section_alone_is_exact(tau):
    """li = 0 (no inactive section): Eq 6 alone, Q = ca w^2 (w + 3 y0) / (w + 2 y0)^2 with w = dP - 2 y0,
    to round-off (the series cubic has a double root at -2 y0 there)."""
    mu = 0.14
    ca, y0 = B * H**3 / (12 * mu * LA), tau * LA / H
    for dp in yield_dp(tau, LA, H) * np.array([1.000001, 1.001, 1.1, 2.0, 10.0, 100.0]):
        w = dp - 2 * y0
        q_ref = ca * w * w * (w + 3 * y0) / (w + 2 * y0) ** 2
        for sign in (1.0, -1.0):
            assert q_of_dp(sign * dp, tau, mu, LA, 0.0, B, H) == pytest.approx(sign * q_ref, rel=1e-14)
            assert dp_of_q(sign * q_ref, tau, mu, LA, 0.0, B, H) == pytest.approx(sign * dp, rel=1e-12)
