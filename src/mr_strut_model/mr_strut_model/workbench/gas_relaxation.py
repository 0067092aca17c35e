"""The gas's thermal relaxation read from the rests of a campaign, whatever test they belong to.

The baseline's gas law is Eq 2 with a thermal relaxation (docs/model.md section 1; the law of the
``gas_heat_transfer`` effect, docs/effects.md): the gas is polytropic with exponent m_poly for
changes fast against tau_th and relaxes to the isothermal state P va = Pa0 va0 (wall temperature)
over tau_th.  Held at a fixed displacement the gas volume is fixed, and (G2) of that law gives

    d ln C / dt = (P_iso / P - 1) / tau_th  with C = P va^m  =>  dP/dt = (P_iso - P) / tau_th,

an exact exponential decay of the gas pressure toward the isothermal value with the time constant
itself (fluid compression makes va move by ~5 % of that, which the refinement takes up).  So every
rest of every test carries tau_th, the stationary holds and the rests before and after any stroke
alike, and no test kind decides whether the gas is isothermal or polytropic there.

:func:`stage_gas_relaxation` fits p_gas(t) = a_k + b_k exp(-(t - t_k) / tau) over the rests k with
one tau (a grid in log tau, the a_k, b_k by linear least squares at each), and compares it with a
constant per rest (an F test on the residual of 5 ms block means).  The decay counts as thermal
only in the direction heat exchange gives it: after a compression the gas is warmer than the wall
and its pressure falls (b > 0), after an extension it rises; a leak past the piston (bypass
leakage) moves the gas pressure the other way (the fluid that chamber 2 still pushes through the
valve compresses the gas further), and a transducer drift has no relation to the move before.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.stats import f as f_dist

from ..dataset import TestRun
from .segment import rest_intervals

GAS_LAW_EFFECT = "gas_heat_transfer"   # the effect that implements the relaxation (its G1-G2)
BLOCK_S = 5e-3          # block means over this span (white noise averaged, ~200 Hz left)
SKIP_S = 20e-3          # the chambers' own settling after a stop (ms) is left out of each rest
MIN_MOVE_M = 0.5e-3     # a rest after a move smaller than this says nothing about the decay's sign
TAU_GRID_S = np.geomspace(5e-3, 50.0, 121)
P_LEVEL = 1e-6          # the F test's level for "the rests relax"
SIGN_SHARE = 2.0 / 3.0  # at least this share of the clear decays in the thermal direction


def _rests(runs: Sequence[TestRun]) -> list[dict[str, Any]]:
    """The rests with a gas pressure: block-averaged time from the rest's start [s], p_gas [Pa],
    the displacement change of the move before it [m] and the rest's mean displacement [m]."""
    out = []
    for r in runs:
        if r.p_gas_pa is None or r.n < 10:
            continue
        dt = float(np.median(np.diff(r.time_s)))
        k = max(1, int(round(BLOCK_S / dt)))
        skip = int(round(SKIP_S / dt))
        prev_end = 0
        for a, b in rest_intervals(r):
            dx = float(r.displacement_m[a] - r.displacement_m[prev_end])
            prev_end = b - 1
            s = a + skip
            nb = (b - s) // k
            if nb < 8:
                continue
            p = r.p_gas_pa[s:s + nb * k].reshape(nb, k).mean(axis=1)
            t = (np.arange(nb) + 0.5) * k * dt
            dp = None if r.p_fluid_pa is None else float(np.mean(r.p_fluid_pa[s:b] - r.p_gas_pa[s:b]))
            out.append({"run": r.name, "t": t, "p": p, "dx_m": dx, "dp_pa": dp,
                        "x_m": float(np.mean(r.displacement_m[s:b]))})
    return out


def _fit(rests: Sequence[dict[str, Any]], tau: float) -> tuple[float, list[tuple[float, float, float]]]:
    """(SSR, [(a, b, se_b)] per rest) of p = a + b exp(-t / tau), se_b with the rest's own s^2."""
    ssr = 0.0
    coef = []
    for z in rests:
        e = np.exp(-z["t"] / tau)
        x = np.column_stack([np.ones_like(e), e])
        beta, res, rank, _ = np.linalg.lstsq(x, z["p"], rcond=None)
        r = z["p"] - x @ beta
        s = float(r @ r)
        ssr += s
        dof = max(1, z["p"].size - 2)
        try:
            cov = np.linalg.inv(x.T @ x) * (s / dof)
            se_b = float(math.sqrt(max(cov[1, 1], 0.0)))
        except np.linalg.LinAlgError:
            se_b = math.inf
        coef.append((float(beta[0]), float(beta[1]), se_b))
    return ssr, coef


def stage_gas_relaxation(runs: Sequence[TestRun], notes: list[str]) -> dict[str, Any]:
    """tau_th [s] of the gas from every rest of the campaign (see the module docstring).

    Returns ``{"rests": n, "identified": ["tau_th_s"], "tau_th_s": ..., "p_value": ...,
    "thermal_share": ...}`` when the rests relax the thermal way, ``identified`` empty (with the
    reason in ``relaxes``/``notes``) otherwise."""
    rests = _rests(runs)
    out: dict[str, Any] = {"rests": len(rests), "identified": []}
    if len(rests) < 1:
        out["relaxes"] = False
        return out
    n = int(sum(z["p"].size for z in rests))
    ssr0 = float(sum(float(np.sum((z["p"] - z["p"].mean()) ** 2)) for z in rests))
    ssrs = [(_fit(rests, float(tau))[0], float(tau)) for tau in TAU_GRID_S]
    k = int(np.argmin([s for s, _ in ssrs]))
    ssr, tau = ssrs[k]
    # refine between the grid's neighbours (golden section in log tau)
    if 0 < k < len(TAU_GRID_S) - 1:
        lo, hi = math.log(TAU_GRID_S[k - 1]), math.log(TAU_GRID_S[k + 1])
        g = (math.sqrt(5.0) - 1.0) / 2.0
        for _ in range(30):
            m1, m2 = hi - g * (hi - lo), lo + g * (hi - lo)
            if _fit(rests, math.exp(m1))[0] < _fit(rests, math.exp(m2))[0]:
                hi = m2
            else:
                lo = m1
        tau = math.exp(0.5 * (lo + hi))
        ssr = _fit(rests, tau)[0]
    _, coef = _fit(rests, tau)
    q = len(rests) + 1
    dof = n - 2 * len(rests) - 1
    if dof <= 0 or ssr <= 0:
        out["relaxes"] = False
        return out
    fstat = ((ssr0 - ssr) / q) / (ssr / dof)
    p_value = float(f_dist.sf(max(fstat, 0.0), q, dof))
    clear = [(z, c) for z, c in zip(rests, coef) if abs(z["dx_m"]) >= MIN_MOVE_M and abs(c[1]) > 3.0 * c[2]]
    thermal = [1.0 if math.copysign(1.0, c[1]) == math.copysign(1.0, z["dx_m"]) else 0.0 for z, c in clear]
    share = float(np.mean(thermal)) if thermal else math.nan
    out.update({"tau_th_s": float(tau), "p_value": p_value, "clear_decays": len(clear), "thermal_share": share,
                "tau_at_grid_edge": bool(k in (0, len(TAU_GRID_S) - 1))})
    relaxes = (p_value < P_LEVEL and len(clear) >= 2 and share >= SIGN_SHARE and not out["tau_at_grid_edge"])
    out["relaxes"] = bool(relaxes)
    if relaxes:
        out["identified"] = ["tau_th_s"]
        # each rest's asymptote a_k is its isothermal pressure (the gas at wall temperature): the
        # points of Fig 11a without waiting for the holds to settle, where the rest lasts a time
        # constant or more and the valve has let the chambers equalise (P1 = P2, as Fig 11a needs)
        out["isothermal_points"] = [
            {"run": z["run"], "x_m": z["x_m"], "p_gas_pa": c[0],
             "p_fluid_pa": c[0] + (z["dp_pa"] or 0.0)}
            for z, c in zip(rests, coef)
            if z["t"][-1] >= tau and (z["dp_pa"] is None or abs(z["dp_pa"]) < 0.01 * abs(c[0]) + 5e3)]
        notes.append(f"tau_th_s: the gas pressure relaxes in the rests ({len(clear)} clear decays, "
                     f"{100 * share:.0f} % in the thermal direction, p = {p_value:.1e}): the gas law's "
                     f"thermal relaxation is fitted, staged at tau_th = {tau:.3g} s")
    elif p_value < P_LEVEL and len(clear) >= 2 and share < SIGN_SHARE:
        notes.append(f"the gas pressure moves in the rests, but in the thermal direction in only {100 * share:.0f} % "
                     "of the clear decays (heat exchange lowers it after a compression): not taken as thermal "
                     "relaxation (a leak, a drift or an effect the model lacks)")
    return out
