"""A second, independent implementation of the baseline model for checks and benchmarks.

Plain NumPy/SciPy: the same equations as docs/model.md section 1 in the mass-conserving form
(states m1, m2, tau_y), integrated by ``scipy.integrate.solve_ivp`` (LSODA), with
``scipy.interpolate.CubicHermiteSpline`` for the displacement input.  It shares only the valve
map with the kernel (which is checked against a bracketed root-finder on its own).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline
from scipy.optimize import brentq

from mr_strut_model.params import ParameterSet
from mr_strut_model.valve import q_of_dp


def simulate_lsoda(ps: ParameterSet, t: np.ndarray, x: np.ndarray, xd: np.ndarray, cur: np.ndarray,
                   rtol: float = 1e-6) -> dict[str, np.ndarray]:
    v = ps.values
    mu, beta, va0, m = v["mu_pa_s"], v["beta_pa"], v["va0_m3"], v["m_poly"]
    la, li, b, h = v["la_m"], v["li_m"], v["b_m"], v["h_m"]
    a2i, a1o, v10, v20 = v["a2i_m2"], v["a1o_m2"], v["v10_m3"], v["v20_m3"]
    rho0, patm, tau_m = v["rho0_kg_m3"], v["p_atm_pa"], v["tau_m_s"]
    pa0 = ps.pa0_abs_pa()
    tau_sat, i_sat = ps.tau_sat_pa(), v["i_sat_a"]
    xs = CubicHermiteSpline(t, x, xd)

    def rho(p: float) -> float:
        return rho0 * math.exp(min((p - patm) / beta, 50.0))

    def gas(m1: float, xx: float) -> tuple[float, float]:
        m1 = max(m1, 0.0)  # LSODA may probe unphysical states
        vt1 = v10 + va0 + (a2i - a1o) * xx
        c = pa0 * va0**m
        # va + m1 / rho(P1(va)) = vt1, solved by bracketing (independent of the kernel's Newton)
        va = brentq(lambda va_: va_ + m1 / rho(c * va_**-m) - vt1, 1e-3 * va0, vt1, xtol=1e-18,
                    rtol=1e-14)
        return c * va**-m, va

    def rhs(tt: float, y: np.ndarray) -> list[float]:
        m1, m2, tau = y
        xx = float(xs(tt))
        v2 = v20 - a2i * xx
        p2 = patm + beta * math.log(max(m2, 1e-9) / v2 / rho0)  # LSODA may probe m2 <= 0
        p1, _ = gas(m1, xx)
        q = q_of_dp(p2 - p1, tau, mu, la, li, b, h)
        mdot = (m2 / v2) * q
        ic = float(np.interp(tt, t, cur))
        return [mdot, -mdot, (tau_sat * math.tanh(abs(ic) / i_sat) - tau) / tau_m]

    m_tot = rho(pa0) * (v10 + v20)
    y0 = [m_tot - rho(pa0) * v20, rho(pa0) * v20, tau_sat * math.tanh(abs(cur[0]) / i_sat)]
    assert x[0] == 0.0, "the reference starts at x = 0"
    # max_step: one sample, so that holds at rest do not let LSODA step over the next motion
    sol = solve_ivp(rhs, (t[0], t[-1]), y0, method="LSODA", t_eval=t, rtol=rtol, atol=[1e-12, 1e-12, 1e-3],
                    max_step=float(np.min(np.diff(t))))
    m1, m2, tau = sol.y
    p2 = patm + beta * np.log(m2 / (v20 - a2i * x) / rho0)
    p1 = np.array([gas(a, b_)[0] for a, b_ in zip(m1, x)])
    force = (p2 - p1) * a2i + (p1 - patm) * a1o
    return {"p_fluid": p2 - patm, "p_gas": p1 - patm, "force": force, "nfev": np.array(sol.nfev)}
