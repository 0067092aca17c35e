"""The strut model's ODE kernel: the fixed numerics, specialised per set of effects.

This is a normal module (lintable, importable: as it stands it is the baseline kernel, no effects,
mass form), and it is also the text of every compiled kernel: ``kernel.generate_source`` takes
this file's source and replaces the block between the ``SPECIALISATION`` markers below with the
effect set's bindings -- its hook functions imported under fixed aliases (``h_<hook>_<i>``), the
effects' offsets ``O_<i>`` / ``K_<i>`` in the parameter and state vectors, the switches below, and
the hook slots (``eos_p``, ``series_dp_add``, ...) as small functions that call the bound hooks.
numba freezes module globals at compile time and prunes branches on them before typing, so
``if COMPLIANT:`` and the like cost nothing: each kernel compiles to the code it would have if the
branches it does not take had never been written.  Everything here is ``cache=True``: numba cannot
disk-cache functions that take compiled functions as arguments, or closures, hence the text.

What the kernel computes and how fast: see ``kernel.py``'s docstring and docs/model.md.
"""

import math

import numpy as np
from numba import njit

from mr_strut_model import fluid as _fluid
from mr_strut_model import valve as _valve
from mr_strut_model import yield_stress as _ys
from mr_strut_model.layout import (
    N_OUT,
    N_STATE_BASE,
    O_FORCE,
    O_MASS,
    O_P1,
    O_P2,
    O_Q,
    O_TAU,
    O_VA,
    P_A1O,
    P_A2I,
    P_B,
    P_BETA,
    P_H,
    P_LA,
    P_LI,
    P_M,
    P_MU,
    P_PA0,
    P_PATM,
    P_TAU_M,
    P_V10,
    P_V20,
    P_VA0,
    S_M1,
    S_M2,
    S_P2,
    S_TAU,
    S_VA,
)

# >>> SPECIALISATION: kernel.generate_source replaces everything from here to the end marker.
# The baseline's values (no effects, mass form), so that this module is itself the baseline kernel.
N_STATE = N_STATE_BASE  # number of states: the strut's, then each effect's
CONSTANT_DENSITY = False  # continuity form 'constant_density' (states va, P2) instead of 'mass'
INERTIA = False  # an effect gives the valve an inertance: the flow is a state, y[KQ]
KQ = -1
COMPLIANT = False  # chamber walls give way (compliance hooks): chamber 2's pressure is implicit
BASE_EOS = True  # the baseline equation of state (no eos_* hook): its Taylor series apply
NEWTON_VA = False  # solve_va's series solve does not apply (not BASE_EOS, or COMPLIANT)
GAS_C_CONST = True  # the gas constant C is constant over a run (no gas_constant hook)
CLOSED_VALVE = True  # the closed-form valve, Eq 6 (no active_q or series_dp hook)
BINGHAM_ACTIVE = True  # the active section is Bingham (no active_q hook)
ANALYTIC_SERIES = True  # every series drop gives its derivative (series_ddp_dq)
PRIVATE_P = False  # gap / viscosity hooks: run overwrites p[P_H], p[P_MU] of a private copy
GAS_DERIV = False  # effects' gas-side states (gas_deriv hooks)
SENSOR_FLUID = False  # sensor hooks on p_fluid, p_gas, force
SENSOR_GAS = False
SENSOR_FORCE = False


@njit(cache=True, error_model="numpy")
def eos_p(rho, p):
    """Pressure [Pa, absolute] at density rho [kg/m^3] (equation of state)."""
    return _fluid.p_of_rho(rho, p)


@njit(cache=True, error_model="numpy")
def eos_rho(pa, p):
    """Density [kg/m^3] at absolute pressure pa [Pa]."""
    return _fluid.rho_of_p(pa, p)


@njit(cache=True, error_model="numpy")
def eos_beta(pa, p):
    """Bulk modulus rho dP/drho [Pa] at absolute pressure pa [Pa]."""
    return _fluid.beta_of_p(pa, p)


@njit(cache=True, error_model="numpy")
def floor(pa, p):
    """Absolute pressure pa [Pa] after the effects' pressure floors (pressure_floor, in order)."""
    return pa


@njit(cache=True, error_model="numpy")
def gas_n(p):
    """Polytropic exponent n of P va^n = C."""
    return p[P_M]


@njit(cache=True, error_model="numpy")
def gas_c(y, p):
    """Gas constant C [Pa m^(3n)] (a state of an effect's, or the charge's Pa0 va0^n)."""
    return p[P_PA0] * p[P_VA0] ** p[P_M]


@njit(cache=True, error_model="numpy", inline="always")
def tau_ss(cur, p):
    """Steady yield stress [Pa] at coil current cur [A], the target of Eq 7's lag (baseline:
    yield_stress.tau_ss; or an effect's ``yield_stress``)."""
    return _ys.tau_ss(cur, p)


@njit(cache=True, error_model="numpy")
def compliance(ch, pa, p):
    """Extra volume [m^3] of chamber ch (1 or 2) at absolute pressure pa [Pa] over the rigid one
    (0 at the charge pressure Pa0) and its compliance d/dpa [m^3/Pa]: the effects' sum."""
    dv = 0.0
    cv = 0.0
    return dv, cv


@njit(cache=True, error_model="numpy")
def active_q(dpa, tau, p):
    """Flow [m^3/s] of the valve's active section at its pressure drop dpa [Pa]."""
    return bingham_active_q(dpa, tau, p)


@njit(cache=True, error_model="numpy", inline="always")
def series_dp_add(s, q, rho, p):
    """s plus the effects' series pressure drops [Pa] at flow q (series_dp, in order)."""
    return s + 0.0


@njit(cache=True, error_model="numpy", inline="always")
def series_ddp_add(s, q, rho, p):
    """s plus the derivatives d/dq of the effects' series drops [Pa s/m^3] (series_ddp_dq)."""
    return s + 0.0


@njit(cache=True, error_model="numpy")
def parallel_q(dp, p):
    """Flow [m^3/s] of the effects' paths in parallel with the valve at drop dp [Pa]."""
    return 0.0


@njit(cache=True, error_model="numpy")
def extra_force(x, xd, p):
    """The effects' force [N] on top of Eq 1's."""
    return 0.0


@njit(cache=True, error_model="numpy")
def offsets(p):
    """The effects' zero offsets of p_fluid and p_gas [Pa]."""
    return (0.0, 0.0)


@njit(cache=True, error_model="numpy")
def inertance(p):
    """The valve flow's inertance I_h [kg/m^4] (fluid inertia; 0: none)."""
    return 0.0


@njit(cache=True, error_model="numpy", inline="always")
def gap_viscosity(tau, p2, p1, p, kc):
    """Write the effective gap and viscosity into p[P_H], p[P_MU] (PRIVATE_P): gap hooks, then
    viscosity hooks, from the run's starting values kc[KC_H0], kc[KC_MU0]."""
    return


@njit(cache=True, error_model="numpy", inline="always")
def gas_deriv(p1, va, y, p, dy):
    """The effects' gas-side state derivatives into dy (GAS_DERIV)."""
    return


@njit(cache=True, error_model="numpy", inline="always")
def sensor_fluid(ms, y, p, dy):
    """The p_fluid reading [Pa gauge] from its true value ms: the chain of sensor hooks (writes
    their states' derivatives into dy).  SENSOR_FLUID."""
    return ms


@njit(cache=True, error_model="numpy", inline="always")
def sensor_gas(ms, y, p, dy):
    """sensor_fluid for p_gas [Pa gauge].  SENSOR_GAS."""
    return ms


@njit(cache=True, error_model="numpy", inline="always")
def sensor_force(ms, y, p, dy):
    """sensor_fluid for the force [N].  SENSOR_FORCE."""
    return ms


# <<< SPECIALISATION (end)

A_VA = 0            # aux: gas volume of the last evaluation (Newton warm start) [m^3]
A_OUT = 1           # aux[A_OUT:A_OUT + N_OUT]: the outputs of the last evaluation
A_W = A_OUT + N_OUT  # valve root w of the last evaluation (warm start of the cubic) [Pa]
# base point of the gas law's Taylor series: va_b, 1 / va_b, va_b^-n (va_b = 0: none yet)
A_VB = A_W + 1
A_IVB = A_W + 2
A_GB = A_W + 3
# base point of the density's Taylor series (baseline equation of state): P_b, 1 / rho(P_b)
A_PB = A_W + 4
A_IRB = A_W + 5
# solve_va's P1 and 1 / rho at the last root aux[A_VA] (A_P1L = 0: none), evaluations since they
# were last computed from the Taylor bases
A_P1L = A_W + 6
A_RL = A_W + 7
A_NCH = A_W + 8
A_RHO2 = A_W + 9    # chamber-2 density of the last evaluation [kg/m^3] (fluid inertia's valve solve)
A_DPA = A_W + 10    # active-section pressure drop of fluid inertia's last valve solve [Pa] (warm start)
A_DPB = A_W + 11    # ... of the algebraic valve law's last solve [Pa] (warm start)
A_CL = A_W + 12     # gas constant C at the last root aux[A_VA] (when C is a state) [Pa m^(3n)]
# the steady yield stress tau_ss(I) [Pa] at the last evaluation's current aux[A_IC] [A] (A_TSV = 0:
# none): the current is constant over most of a test, and the tanh costs ~6 % of an evaluation
A_IC = A_W + 13
A_TSS = A_W + 14
A_TSV = A_W + 15
# Adams-Bashforth 2 (run_ab2): 1 once aux[A_FP:] holds the last step's derivative, that step [s]
A_AB = A_W + 16
A_HP = A_W + 17
A_FP = A_W + 18
# aux[A_SENS + j]: the measured value (sensor hooks) of channel j = p_fluid, p_gas [Pa gauge], force [N]
# at the last evaluation
A_SENS = A_FP + N_STATE
N_AUX = A_SENS + 3
# run-time constants (computed once per run): gas constant C (of P va^n = C, unless an effect
# makes it a state), exponent n, 1 / beta, and the binomial series of (1 + d)^-n to d^6
KC_C = 0
KC_N = 1
KC_IBETA = 2
KC_T = 3
# viscosity and gap at the start of the run [Pa s], [m] (the gap and viscosity hooks' mu0, h0)
KC_MU0 = KC_T + 6
KC_H0 = KC_T + 7
N_KC = KC_T + 8


@njit(cache=True, error_model="numpy")
def compliant_p2(m2, v2, pg, p):
    """Chamber-2 pressure [Pa, absolute] and density [kg/m^3] with compliant walls:
    m2 = rho(P2) (v2 + dV2(P2)), v2 [m^3] the rigid volume, from pg, the rigid chamber's P2.

    Newton on G(P) = eos_p(m2 / (v2 + dV2(P))) - P, G' = -(1 + beta C2 / (v2 + dV2)) (beta =
    rho dP/drho); the wall is stiffer than the fluid, so two or three steps.  Returns P =
    eos_p(rho) with rho at the last volume, so that P and rho agree exactly (with no
    compliance, the rigid chamber's values unchanged)."""
    pa = pg
    for _ in range(50):
        dv, cv = compliance(2, pa, p)
        vv = v2 + dv
        rho = m2 / vv
        pn = eos_p(rho, p)
        g = pn - pa
        if abs(g) <= 1e-13 * abs(pa):
            return pn, rho
        pa = pa + g / (1.0 + eos_beta(pa, p) * cv / vv)
    return pn, rho


@njit(cache=True, error_model="numpy")
def bingham_active_q(dpa, tau, p):
    """Eq 6 for the active section alone, explicit: Q = c_a w^2 (w + 3 y0) / (w + 2 y0)^2, w = |dpa| - 2 y0.

    (valve.q_of_dp with li = 0 solves a cubic with a double root there and loses ~1e-8 relative.)
    """
    la = p[P_LA]
    if la <= 0.0:
        return _valve.q_of_dp(dpa, tau, p[P_MU], la, 0.0, p[P_B], p[P_H])
    h = p[P_H]
    y0 = tau * la / h
    w = abs(dpa) - 2.0 * y0
    if w <= 0.0:
        return 0.0
    ca = p[P_B] * h * h * h / (12.0 * p[P_MU] * la)
    return math.copysign(ca * w * w * (w + 3.0 * y0) / ((w + 2.0 * y0) ** 2), dpa)


@njit(cache=True, error_model="numpy")
def series_dp(q, rho, p):
    ri = 12.0 * p[P_MU] * p[P_LI] / (p[P_B] * p[P_H] ** 3)
    return series_dp_add(ri * q, q, rho, p)


@njit(cache=True, error_model="numpy")
def series_ddp(q, rho, p):
    """d series_dp / dq [Pa s/m^3] (called only if ANALYTIC_SERIES)."""
    ri = 12.0 * p[P_MU] * p[P_LI] / (p[P_B] * p[P_H] ** 3)
    return series_ddp_add(ri, q, rho, p)


@njit(cache=True, error_model="numpy", inline="always")
def q_of_dp(dp, tau, rho, p, aux):
    """Valve flow at total pressure drop dp (forward map) [m^3/s]."""
    return q_of_dp_series(dp, 0.0, tau, rho, p, aux, A_DPB)


@njit(cache=True, error_model="numpy", inline="always")
def q_of_dp_series(dp, r_extra, tau, rho, p, aux, slot):
    """Valve flow [m^3/s] at pressure drop dp [Pa] across the valve in series with an extra linear
    resistance r_extra [Pa s/m^3] (0: the valve alone; fluid inertia's implicit step adds I_h/h).

    The closed-form valve (Eq 6, inlined) or the general one (:func:`q_of_dp_general`, a call:
    inlined at every call site it doubled a kernel's compile time)."""
    if CLOSED_VALVE:
        li = p[P_LI]
        if r_extra != 0.0:  # a linear resistance is a longer inactive section
            li = li + r_extra * p[P_B] * p[P_H] ** 3 / (12.0 * p[P_MU])
        q, w = _valve.q_w_of_dp(dp, tau, p[P_MU], p[P_LA], li, p[P_B], p[P_H], aux[A_W])
        aux[A_W] = w  # warm start of the next evaluation's cubic
        return q
    return q_of_dp_general(dp, r_extra, tau, rho, p, aux, slot)


@njit(cache=True, error_model="numpy")
def valve_residual(x, s, e, r_extra, tau, rho, p):
    """q_of_dp_general's F at active-section drop x [Pa]: (F [Pa], Q [m^3/s], series drop [Pa])."""
    qm = active_q(s * x, tau, p)
    sq = series_dp(qm, rho, p)
    return x + s * (sq + r_extra * qm) - e, qm, sq


@njit(cache=True, error_model="numpy")
def q_of_dp_general(dp, r_extra, tau, rho, p, aux, slot):
    """:func:`q_of_dp_series` for the general valve.

    The general valve (an effect's active-section law or series drop) is solved for its
    active-section drop dpa: F(dpa) = dpa + series(Q(dpa)) - |dp| is increasing, F(0) = -|dp|,
    F(|dp|) >= 0.  With the Bingham active section, Newton (series drops that give their
    derivative, ``series_ddp_dq``, make it analytic: minor loss costs ~25 % over the closed-form
    valve, where a finite-difference Newton cost 120 %); otherwise, or if Newton fails, the drive
    changes little between evaluations, so the root is bracketed at +-0.1 % about the last one
    (aux[slot]; widened 8x until it holds the root) and refined by Illinois: a few iterations
    where the whole range [0, |dp|] takes dozens."""
    s = 1.0 if dp >= 0.0 else -1.0
    e = abs(dp)
    if e == 0.0:
        return 0.0
    g0 = aux[slot]
    if not (0.0 < g0 < e):
        g0 = 0.5 * e  # no usable last root: start mid-range (the bracket reaches 0 and e in 3 widenings)
    if BINGHAM_ACTIVE and p[P_LA] > 0.0:
        # Bingham active section (Eq 6), solved for w = dpa - 2 y0, the drop above the yield
        # pressure: Q(w) = ca w^2 (w + 3 y0) / (w + 2 y0)^2 and dQ/dw are explicit, and
        # F(w) = w + series(Q(w)) + r_extra Q(w) - (e - 2 y0) is increasing with F' >= 1 (and
        # convex for a convex series drop such as minor loss's), so Newton from the last root
        # stays in (0, e - 2 y0] and converges in two or three steps.  The accepted step is
        # applied to w and, to first order, to Q (its error is then ~1e-16 relative); a step
        # that leaves the range hands over to the bracketed Illinois below.
        hh = p[P_H]
        y0 = tau * p[P_LA] / hh
        ex = e - 2.0 * y0
        if ex <= 0.0:
            return 0.0  # the plug holds (|dp| <= 2 tau_y la / h): no flow, so no series drop either
        ca = p[P_B] * hh * hh * hh / (12.0 * p[P_MU] * p[P_LA])
        w = g0 - 2.0 * y0
        if not (0.0 < w <= ex):
            w = 0.5 * ex
        for _ in range(12):
            u = 1.0 / (w + 2.0 * y0)
            qm = ca * w * w * (w + 3.0 * y0) * u * u
            dq = ca * w * (w * w + 6.0 * w * y0 + 12.0 * y0 * y0) * u * u * u
            sq = series_dp(qm, rho, p)
            if ANALYTIC_SERIES:
                ds = series_ddp(qm, rho, p)
            else:
                dd = 1e-7 * qm + 1e-15
                ds = (series_dp(qm + dd, rho, p) - sq) / dd
            dw = (w + sq + r_extra * qm - ex) / (1.0 + (ds + r_extra) * dq)
            wn = w - dw
            if not (0.0 < wn <= ex):
                break
            if abs(dw) <= 1e-8 * wn:
                aux[slot] = wn + 2.0 * y0
                return s * (qm - dq * dw)
            w = wn
        g0 = min(max(w + 2.0 * y0, 0.0), e)
    d = 1e-3 * g0
    lo = max(0.0, g0 - d)
    hi = min(e, g0 + d)
    flo = valve_residual(lo, s, e, r_extra, tau, rho, p)[0]
    fhi = valve_residual(hi, s, e, r_extra, tau, rho, p)[0]
    while flo > 0.0 and lo > 0.0:       # F increasing: the root is below lo
        hi, fhi = lo, flo
        d *= 8.0
        lo = max(0.0, g0 - d)
        flo = valve_residual(lo, s, e, r_extra, tau, rho, p)[0]
    while fhi < 0.0 and hi < e:         # ... above hi
        lo, flo = hi, fhi
        d *= 8.0
        hi = min(e, g0 + d)
        fhi = valve_residual(hi, s, e, r_extra, tau, rho, p)[0]
    side = 0
    mid = 0.5 * (lo + hi)
    for _ in range(200):
        if flo == 0.0:
            mid = lo
            break
        if fhi == 0.0:
            mid = hi
            break
        den = fhi - flo
        mid = (lo * fhi - hi * flo) / den if den > 0.0 else 0.5 * (lo + hi)
        if not (lo < mid < hi):
            mid = 0.5 * (lo + hi)
        fm = valve_residual(mid, s, e, r_extra, tau, rho, p)[0]
        if fm == 0.0:
            break
        if fm > 0.0:
            hi, fhi = mid, fm
            if side == 1:
                flo *= 0.5
            side = 1
        else:
            lo, flo = mid, fm
            if side == -1:
                fhi *= 0.5
            side = -1
        if hi - lo <= 1e-13 * e:
            mid = 0.5 * (lo + hi)
            break
    aux[slot] = mid
    return active_q(s * mid, tau, p)


@njit(cache=True, error_model="numpy")
def constants(y, p, kc):
    """Fill the run-time constants kc[N_KC] (see KC_*)."""
    kc[KC_C] = gas_c(y, p) if GAS_C_CONST else 0.0
    n = gas_n(p)
    kc[KC_N] = n
    kc[KC_IBETA] = 1.0 / p[P_BETA]
    if PRIVATE_P:
        kc[KC_MU0] = p[P_MU]
        kc[KC_H0] = p[P_H]
    a = 1.0
    for j in range(6):
        a *= (-n - j) / (j + 1.0)
        kc[KC_T + j] = a


@njit(cache=True, error_model="numpy")
def invalidate(aux):
    """Forget the Taylor base points (the parameter vector may have changed since aux was last used)."""
    aux[A_VB] = 0.0
    aux[A_IRB] = 0.0
    aux[A_P1L] = 0.0
    aux[A_TSV] = 0.0


@njit(cache=True, error_model="numpy", inline="always")
def gas_g(va, aux, kc):
    """va^-n (gas law, Eq 2: P1 = C va^-n).

    Within |d| <= 2e-3 of the base point (d = va / va_b - 1) from the binomial series to d^6
    (truncation below 3e-19 relative, under round-off); elsewhere pow, and va becomes the base.
    The Newton iteration for va calls this two or three times per evaluation, and va moves by
    about 1e-4 relative per RK4 stage at 1 m/s, so the pow runs once in tens of calls.
    """
    vb = aux[A_VB]
    d = (va - vb) * aux[A_IVB]
    if vb > 0.0 and abs(d) <= 2e-3:
        t = ((((kc[KC_T + 5] * d + kc[KC_T + 4]) * d + kc[KC_T + 3]) * d + kc[KC_T + 2]) * d
             + kc[KC_T + 1]) * d + kc[KC_T]
        return aux[A_GB] * (1.0 + d * t)
    g = va ** (-kc[KC_N])
    aux[A_VB] = va
    aux[A_IVB] = 1.0 / va
    aux[A_GB] = g
    return g


@njit(cache=True, error_model="numpy", inline="always")
def inv_rho(p1, p, aux, kc):
    """1 / rho(p1) [m^3/kg] (baseline: the exponential's Taylor series about a base pressure)."""
    if BASE_EOS:
        irb = aux[A_IRB]
        z = (aux[A_PB] - p1) * kc[KC_IBETA]
        if irb > 0.0 and abs(z) <= 5e-3:
            # exp(z) to z^6: truncation z^7 / 7! < 2e-20
            e = ((((((z * (1.0 / 720.0) + 1.0 / 120.0) * z + 1.0 / 24.0) * z + 1.0 / 6.0) * z + 0.5) * z + 1.0) * z
                 + 1.0)
            return irb * e
        r = 1.0 / eos_rho(p1, p)
        aux[A_PB] = p1
        aux[A_IRB] = r
        return r
    return 1.0 / eos_rho(p1, p)


@njit(cache=True, error_model="numpy", inline="always")
def solve_va_newton(m1, vt1, c, n, p, aux, kc, va):
    """Gas volume such that gas + chamber-1 fluid fill chamber 1: va + m1 / rho(P1(va)) = vt1.

    Newton from va; returns (va, P1(va)).
    """
    aux[A_P1L] = 0.0  # (solve_va's values at the last root: not kept by this path)
    for _ in range(60):
        p1 = c * gas_g(va, aux, kc)
        v1 = m1 * inv_rho(p1, p, aux, kc)
        iva = 1.0 / va
        if COMPLIANT:
            # chamber 1's wall gives way: va + v1 = vt1 + dV1(P1), and d(-dV1)/dva = C1 n P1 / va
            dvc, cvc = compliance(1, p1, p)
            f = va + v1 - vt1 - dvc
            if BASE_EOS:
                fp = 1.0 + n * p1 * iva * (v1 * kc[KC_IBETA] + cvc)
            else:
                fp = 1.0 + n * p1 * iva * (v1 * (1.0 / eos_beta(p1, p)) + cvc)
        else:
            f = va + v1 - vt1
            if BASE_EOS:
                fp = 1.0 + v1 * n * p1 * iva * kc[KC_IBETA]
            else:
                fp = 1.0 + v1 * n * p1 * iva / eos_beta(p1, p)
        dva = f / fp
        va_new = va - dva
        if va_new <= 0.0:
            va_new = 0.5 * va
        # Newton converges quadratically: after a relative step below 1e-8 the error is ~1e-16
        if abs(va_new - va) <= 1e-8 * va_new:
            # P1 at va_new: (1 + e)^-n to e^2, e = relative step (truncation < 1e-23)
            e = (va_new - va) * iva
            aux[A_VA] = va_new
            return va_new, p1 * (1.0 + e * (kc[KC_T] + e * kc[KC_T + 1]))
        va = va_new
    aux[A_VA] = va
    return va, c * va ** (-n)


@njit(cache=True, error_model="numpy", inline="always")
def solve_va(m1, vt1, c, n, p, aux, kc):
    """solve_va_newton from the last evaluation's root aux[A_VA]; returns (va, P1(va)).

    Baseline equation of state: P1 and 1/rho at the last root are kept (aux[A_P1L], aux[A_RL];
    recomputed from the Taylor bases every 32nd evaluation, which bounds their round-off drift),
    so the first Newton step costs no series evaluation (with C a state, P1 is rescaled by
    C / C_last and 1/rho is a Taylor evaluation).  With x = va/va0 - 1
    the residual is a power series, f = f0 + va0 x + v1 (exp(k (1 - (1 + x)^-n)) - 1) with
    k = P1/beta, v1 = m1/rho; taken to x^4 (truncation ~ k x^5 v1, below 1e-19 va for |x| <= 1e-4),
    the certifying second Newton step is polynomial.  Same stopping rule as solve_va_newton (a
    relative step <= 1e-8); any other case goes to solve_va_newton.
    """
    va = aux[A_VA]
    if NEWTON_VA:  # an effect's equation of state or a compliant chamber: the series below does not apply
        return solve_va_newton(m1, vt1, c, n, p, aux, kc, va)
    cnt = aux[A_NCH]
    if aux[A_P1L] > 0.0 and cnt < 32.0:
        if GAS_C_CONST:
            p1 = aux[A_P1L]
            r = aux[A_RL]
        else:
            # C has moved since the last root (an effect's state, e.g. heat exchange): at the same
            # va, P1 = C va^-n scales with C, and 1/rho comes from its Taylor base
            p1 = aux[A_P1L] * (c / aux[A_CL])
            r = inv_rho(p1, p, aux, kc)
        cnt += 1.0
    else:
        p1 = c * gas_g(va, aux, kc)
        r = inv_rho(p1, p, aux, kc)
        cnt = 0.0
    v1 = m1 * r
    f = va + v1 - vt1
    kap = p1 * kc[KC_IBETA]
    # exp(w) = 1 + e1 x + e2 x^2 + ..., w = -kap ((1 + x)^-n - 1) = b1 x + b2 x^2 + ...
    b1 = -kap * kc[KC_T]
    fpv = va + v1 * b1  # va * df/dva
    s = -f / fpv
    if abs(s) <= 1e-8 * (1.0 + s):
        x = s
    elif abs(s) <= 1e-4:
        b2 = -kap * kc[KC_T + 1]
        b3 = -kap * kc[KC_T + 2]
        b4 = -kap * kc[KC_T + 3]
        e2 = b2 + 0.5 * b1 * b1
        e3 = b3 + b1 * b2 + b1 * b1 * b1 * (1.0 / 6.0)
        e4 = b4 + b1 * b3 + 0.5 * b2 * b2 + 0.5 * b1 * b1 * b2 + b1 * b1 * b1 * b1 * (1.0 / 24.0)
        # f(x = s) = v1 s^2 (e2 + e3 s + e4 s^2): the first step cancels f0 + f'(0) s
        fs = v1 * s * s * (e2 + s * (e3 + s * e4))
        fps = va + v1 * (b1 + s * (2.0 * e2 + s * (3.0 * e3 + s * 4.0 * e4)))
        ds = -fs / fps
        x = s + ds
        if not (abs(ds) <= 1e-8 * (1.0 + x)):
            return solve_va_newton(m1, vt1, c, n, p, aux, kc, va + va * x)
    else:
        return solve_va_newton(m1, vt1, c, n, p, aux, kc, va + va * s)
    va_new = va + va * x
    # P1 and 1/rho at the root: (1 + x)^-n to x^4, exp(w) to w^4 (|w| <= 4e-4: truncation < 1e-19)
    tm1 = x * (kc[KC_T] + x * (kc[KC_T + 1] + x * (kc[KC_T + 2] + x * kc[KC_T + 3])))
    p1n = p1 + p1 * tm1
    w = -kap * tm1
    rn = r + r * (w * (1.0 + w * (0.5 + w * (1.0 / 6.0 + w * (1.0 / 24.0)))))
    aux[A_VA] = va_new
    aux[A_P1L] = p1n
    aux[A_RL] = rn
    aux[A_NCH] = cnt
    aux[A_CL] = c
    return va_new, p1n


@njit(cache=True, error_model="numpy", inline="always")
def valve_flow(y, dp, tau, rho2, p, dy, aux):
    """Valve flow 2 -> 1 [m^3/s]: the valve law, or with fluid inertia the flow state.

    With fluid inertia the flow is advanced by :func:`inertial_flow_step` between RK4 steps and
    held over each step (dy = 0)."""
    aux[A_RHO2] = rho2
    if INERTIA:
        dy[KQ] = 0.0
        if inertance(p) > 0.0:
            return y[KQ]
        # zero inertance: the algebraic valve law, exactly the baseline
    return q_of_dp(dp, tau, rho2, p, aux)


@njit(cache=True, error_model="numpy")
def inertial_flow_step(y, p, aux, h):
    """Advance the valve flow y[KQ] over a step h [s] of (F1), I_h dQ/dt = (P2 - P1) - dP_valve(Q).

    Staggered in time: the flow lives at half steps (Q(n - 1/2) -> Q(n + 1/2)) with P2 - P1 at
    t_n, from the last evaluation (at the state y), and the chambers are then advanced from t_n to
    t_(n+1) with Q(n + 1/2) held: second order for the LC loop (leapfrog, no numerical damping of
    its ringing).  The valve term is integrated by the two-stage L-stable SDIRK method
    (Alexander 1977, gamma = 1 - 1/sqrt 2), each stage an implicit solve of the form

        I_h (Q' - Q*) / (gamma h) = (P2 - P1) - dP_valve(Q'),

    i.e. the valve in series with a resistance I_h / (gamma h), driven by (P2 - P1) + I_h Q* /
    (gamma h).  The plug's set-valued law is solved exactly -- Q' = 0 while the drive is below
    the yield pressure (a Karnopp stick without a switching logic) -- and the stiff limit
    (I_h / h far below the valve's incremental resistance, just after break-away) is the
    quasi-static valve law, where an explicit step explodes."""
    g = 1.0 - 0.7071067811865476
    c = inertance(p) / (g * h)
    dp = aux[A_OUT + O_P2] - aux[A_OUT + O_P1]
    tau = y[S_TAU]
    rho2 = aux[A_RHO2]
    q0 = y[KQ]
    q1 = q_of_dp_series(dp + c * q0, c, tau, rho2, p, aux, A_DPA)
    f1 = (q1 - q0) / (g * h)                       # dQ/dt at stage 1
    y[KQ] = q_of_dp_series(dp + c * (q0 + (1.0 - g) * h * f1), c, tau, rho2, p, aux, A_DPA)


@njit(cache=True, error_model="numpy", inline="always")
def rhs(y, x, xd, cur, p, dy, aux, kc):
    """dy/dt of the strut; writes the algebraic outputs but the force to aux[A_OUT:]; kc from constants()."""
    a2i = p[P_A2I]
    a1o = p[P_A1O]
    v2 = p[P_V20] - a2i * x
    vt1 = p[P_V10] + p[P_VA0] + (a2i - a1o) * x
    c = kc[KC_C] if GAS_C_CONST else gas_c(y, p)
    n = kc[KC_N]
    tau = y[S_TAU]
    if CONSTANT_DENSITY:
        va = y[S_VA]
        p2 = floor(y[S_P2], p)
        p1 = c * va ** (-n)
        v1 = vt1 - va
        if COMPLIANT:
            dv1, cv1 = compliance(1, p1, p)
            v1 = v1 + dv1
            dv2, cv2 = compliance(2, p2, p)
            v2 = v2 + dv2
        dp = p2 - p1
        rho2 = eos_rho(p2, p)
        if PRIVATE_P:
            gap_viscosity(tau, p2, p1, p, kc)
        q = valve_flow(y, dp, tau, rho2, p, dy, aux)
        qt = q + parallel_q(dp, p)
        if COMPLIANT:
            dy[S_VA] = ((a2i - a1o) * xd - qt) / (1.0 + n * p1 * (v1 / eos_beta(p1, p) + cv1) / va)
            dp2 = (a2i * xd - qt) / (v2 / eos_beta(p2, p) + cv2)
        else:
            dy[S_VA] = ((a2i - a1o) * xd - qt) / (1.0 + n * p1 * v1 / (eos_beta(p1, p) * va))
            dp2 = eos_beta(p2, p) * (a2i * xd - qt) / v2
        # at (or within 1 Pa of) a pressure floor chamber 2 does not fall further
        if dp2 < 0.0 and floor(y[S_P2] - 1.0, p) > y[S_P2] - 1.0:
            dp2 = 0.0
        dy[S_P2] = dp2
        mass = eos_rho(p1, p) * v1 + rho2 * v2
    else:
        m1 = y[S_M1]
        m2 = y[S_M2]
        rho2 = m2 / v2
        if COMPLIANT:  # the implicit m2 = rho(P2) (v2 + dV2(P2)) from the rigid chamber's P2
            p2, rho2 = compliant_p2(m2, v2, eos_p(rho2, p), p)
            p2 = floor(p2, p)
        else:
            p2 = floor(eos_p(rho2, p), p)
        va, p1 = solve_va(m1, vt1, c, n, p, aux, kc)
        p1 = floor(p1, p)
        dp = p2 - p1
        if PRIVATE_P:
            gap_viscosity(tau, p2, p1, p, kc)
        q = valve_flow(y, dp, tau, rho2, p, dy, aux)
        qt = q + parallel_q(dp, p)
        mdot = rho2 * qt
        dy[S_M1] = mdot
        dy[S_M2] = -mdot
        mass = m1 + m2
    if cur != aux[A_IC] or aux[A_TSV] == 0.0:
        aux[A_IC] = cur
        aux[A_TSS] = tau_ss(cur, p)
        aux[A_TSV] = 1.0
    dy[S_TAU] = (aux[A_TSS] - tau) / p[P_TAU_M]  # Eq 7 (yield_stress.dtau_dt, its tau_ss cached)
    if GAS_DERIV:
        gas_deriv(p1, va, y, p, dy)
    # sensors: each channel's chain maps the true value to the measured one (and writes its
    # states' derivatives); the evaluation's measured value is kept for sample_outputs
    if SENSOR_FLUID:
        aux[A_SENS] = sensor_fluid(p2 - p[P_PATM], y, p, dy)
    if SENSOR_GAS:
        aux[A_SENS + 1] = sensor_gas(p1 - p[P_PATM], y, p, dy)
    if SENSOR_FORCE:
        aux[A_SENS + 2] = sensor_force((p2 - p1) * a2i + (p1 - p[P_PATM]) * a1o + extra_force(x, xd, p), y, p, dy)
    aux[A_OUT + O_P2] = p2
    aux[A_OUT + O_P1] = p1
    aux[A_OUT + O_TAU] = tau
    aux[A_OUT + O_Q] = qt
    aux[A_OUT + O_VA] = va
    aux[A_OUT + O_MASS] = mass


@njit(cache=True, error_model="numpy")
def rhs_cold(y, x, xd, cur, p, dy, aux, kc):
    """rhs as a function call, for the call sites off the hot loop (compiled only if called)."""
    rhs(y, x, xd, cur, p, dy, aux, kc)


@njit(cache=True, error_model="numpy", inline="always")
def hermite_row(hw, j, u):
    """Row j of hw: the cubic Hermite weights at u in [0, 1] of x0, v0, x1, v1 for x and (times
    dt) for xdot, and u itself (linear interpolation of the current)."""
    u2 = u * u
    u3 = u2 * u
    hw[j, 0] = 2 * u3 - 3 * u2 + 1
    hw[j, 1] = u3 - 2 * u2 + u
    hw[j, 2] = -2 * u3 + 3 * u2
    hw[j, 3] = u3 - u2
    hw[j, 4] = 6 * u2 - 6 * u
    hw[j, 5] = 3 * u2 - 4 * u + 1
    hw[j, 6] = -6 * u2 + 6 * u
    hw[j, 7] = 3 * u2 - 2 * u
    hw[j, 8] = u


@njit(cache=True, error_model="numpy", inline="always")
def sample_interval(i, t, x, xd, cur, n_sub):
    """The interval from sample i to i + 1: (dt [s], x1 [m], v0 = xdot0 dt and v1 = xdot1 dt [m],
    current c1 [A], steps); at the last sample a still interval of one step, of which only the
    output evaluation runs."""
    if i == t.shape[0] - 1:
        return 1.0, x[i], 0.0, 0.0, cur[i], 1
    dt = t[i + 1] - t[i]
    return dt, x[i + 1], xd[i] * dt, xd[i + 1] * dt, cur[i + 1], n_sub


@njit(cache=True, error_model="numpy", inline="always")
def inputs_at(hw, j, x0, v0, x1, v1, c0, c1, dt):
    """(x [m], xdot [m/s], current [A]) at hw's row j between two samples (v0, v1 = xdot dt)."""
    xs = hw[j, 0] * x0 + hw[j, 1] * v0 + hw[j, 2] * x1 + hw[j, 3] * v1
    xds = (hw[j, 4] * x0 + hw[j, 5] * v0 + hw[j, 6] * x1 + hw[j, 7] * v1) / dt
    return xs, xds, c0 + (c1 - c0) * hw[j, 8]


@njit(cache=True, error_model="numpy", inline="always")
def sample_outputs(out, i, x0, xd0, p, aux):
    """out[i] from the evaluation at sample i.  The force (Eq 1 and any effect's extra force) is
    an output only: the rig prescribes x, so it is computed here, not in every evaluation."""
    p1o = aux[A_OUT + O_P1]
    aux[A_OUT + O_FORCE] = ((aux[A_OUT + O_P2] - p1o) * p[P_A2I] + (p1o - p[P_PATM]) * p[P_A1O]
                           + extra_force(x0, xd0, p))
    for j in range(N_OUT):
        out[i, j] = aux[A_OUT + j]
    if SENSOR_FLUID:
        out[i, O_P2] = aux[A_SENS] + p[P_PATM]
    if SENSOR_GAS:
        out[i, O_P1] = aux[A_SENS + 1] + p[P_PATM]
    if SENSOR_FORCE:
        out[i, O_FORCE] = aux[A_SENS + 2]

@njit(cache=True, error_model="numpy", inline="always")
def flow_half_step(y, xs, xds, cs, p, dy, aux, kc, hstep):
    """Fluid inertia: the flow's half step with the pressures of the evaluation at the substep
    start (dy, aux), and dy updated to the new flow."""
    q_old = y[KQ]
    inertial_flow_step(y, p, aux, hstep)
    if CONSTANT_DENSITY:
        rhs_cold(y, xs, xds, cs, p, dy, aux, kc)
    else:
        # the chambers' pressures do not depend on Q: only the mass flow changes
        dq = y[KQ] - q_old
        dy[S_M1] += aux[A_RHO2] * dq
        dy[S_M2] -= aux[A_RHO2] * dq
        aux[A_OUT + O_Q] += dq


@njit(cache=True, error_model="numpy", nogil=True)
def run(p, t, x, xd, cur, n_sub, y, aux, out):
    """Integrate from sample 0 to the last sample; out[i] gets the outputs at sample i.

    y and aux hold the state at t[0] on entry and at t[-1] on return.  The evaluation that
    gives sample i's outputs is also the first RK4 stage of the next step (same state, time
    and inputs), so a sample costs 4 n_sub evaluations.  Every evaluation goes through the one
    inlined rhs call in the stage loop: each inlined copy of rhs costs numba more than a second
    of compile time per effect combination, and a called rhs runs ~17 % slower.
    """
    n = t.shape[0]
    ns = N_STATE
    kk = np.empty(3 * ns)  # RK4 stages 1-3
    dy = np.empty(ns)
    ys = np.empty(ns)
    kc = np.empty(N_KC)
    if PRIVATE_P:
        p = p.copy()  # private: rhs overwrites the gap / viscosity entries (gap, viscosity hooks)
    constants(y, p, kc)
    invalidate(aux)
    # the stage points u = j / (2 n_sub), j = 0 .. 2 n_sub
    hw = np.empty((2 * n_sub + 1, 9))
    for j in range(2 * n_sub + 1):
        hermite_row(hw, j, (j // 2) / n_sub if j % 2 == 0 else (j // 2 + 0.5) / n_sub)
    for i in range(n):
        last = i == n - 1
        x0 = x[i]
        c0 = cur[i]
        dt, x1, v0, v1, c1, n_sub_i = sample_interval(i, t, x, xd, cur, n_sub)
        hstep = dt / n_sub
        for s in range(n_sub_i):
            for stage in range(4):
                if stage == 0:
                    for j in range(ns):
                        ys[j] = y[j]
                if s == 0 and stage == 0:  # the sample itself: its inputs exactly
                    xs = x0
                    xds = xd[i]
                    cs = c0
                else:
                    ju = 2 * s + (0 if stage == 0 else (2 if stage == 3 else 1))
                    xs, xds, cs = inputs_at(hw, ju, x0, v0, x1, v1, c0, c1, dt)
                rhs(ys, xs, xds, cs, p, dy, aux, kc)
                if s == 0 and stage == 0:
                    sample_outputs(out, i, x0, xd[i], p, aux)
                    if last:
                        break
                if stage == 0 and INERTIA and inertance(p) > 0.0:
                    flow_half_step(y, xs, xds, cs, p, dy, aux, kc, hstep)
                if stage < 3:
                    a = hstep if stage == 2 else 0.5 * hstep
                    for j in range(ns):
                        kk[stage * ns + j] = dy[j]
                        ys[j] = y[j] + a * dy[j]
                else:
                    for j in range(ns):
                        y[j] = y[j] + hstep / 6.0 * (kk[j] + 2.0 * kk[ns + j] + 2.0 * kk[2 * ns + j] + dy[j])


@njit(cache=True, error_model="numpy", nogil=True)
def run_ab2(p, t, x, xd, cur, n_sub, y, aux, out):
    """:func:`run` with the two-step Adams-Bashforth method instead of RK4: one evaluation per
    internal step (RK4 takes four), second order.

        y(n+1) = y(n) + h (1 + w/2) f(n) - h (w/2) f(n-1),   w = h / h_prev

    (the variable-step form: samples need not be evenly spaced).  Linear, so m1 + m2 stays a
    round-off invariant.  Its stability interval on the real axis is h lambda in (-1, 0), against
    RK4's (-2.79, 0): ``StrutModel`` keeps h below half the fastest chamber pole.  The first
    step of a run is forward Euler (one O(h^2) local error, so the method stays second order);
    aux carries f(n-1) and h_prev, so a run continued in chunks (``Simulator``) is the same run.
    """
    n = t.shape[0]
    ns = N_STATE
    dy = np.empty(ns)
    kc = np.empty(N_KC)
    if PRIVATE_P:
        p = p.copy()  # private: rhs overwrites the gap / viscosity entries (gap, viscosity hooks)
    constants(y, p, kc)
    invalidate(aux)
    hw = np.empty((n_sub + 1, 9))
    for j in range(n_sub + 1):
        hermite_row(hw, j, j / n_sub)
    for i in range(n):
        last = i == n - 1
        x0 = x[i]
        c0 = cur[i]
        dt, x1, v0, v1, c1, n_sub_i = sample_interval(i, t, x, xd, cur, n_sub)
        hstep = dt / n_sub
        for s in range(n_sub_i):
            if s == 0:  # the sample itself: its inputs exactly
                xs = x0
                xds = xd[i]
                cs = c0
            else:
                xs, xds, cs = inputs_at(hw, s, x0, v0, x1, v1, c0, c1, dt)
            rhs(y, xs, xds, cs, p, dy, aux, kc)
            if s == 0:
                sample_outputs(out, i, x0, xd[i], p, aux)
                if last:
                    break
            fl = 0.0
            if INERTIA and inertance(p) > 0.0:
                flow_half_step(y, xs, xds, cs, p, dy, aux, kc, hstep)
                # the valve's mass flow with the flow of the half step, held over this step (the
                # staggered leapfrog of inertial_flow_step, second order): not extrapolated, which
                # would make the scheme first order; AB2 takes the rest of the derivative
                # (mass form only: StrutModel refuses ab2 with inertia in the constant-density form)
                if not CONSTANT_DENSITY:
                    fl = aux[A_RHO2] * y[KQ]
                    dy[S_M1] -= fl
                    dy[S_M2] += fl
            if aux[A_AB] > 0.0:
                w = 0.5 * hstep / aux[A_HP]
                a = hstep * (1.0 + w)
                b = hstep * w
                for j in range(ns):
                    y[j] = y[j] + a * dy[j] - b * aux[A_FP + j]
                    aux[A_FP + j] = dy[j]
            else:
                for j in range(ns):
                    y[j] = y[j] + hstep * dy[j]
                    aux[A_FP + j] = dy[j]
                aux[A_AB] = 1.0
            aux[A_HP] = hstep
            y[S_M1] += hstep * fl
            y[S_M2] -= hstep * fl
