"""Build and compile the strut model's ODE kernel for a given set of effects.

The kernel is generated as Python source that calls the baseline physics (``valve``,
``fluid``, ``yield_stress``) and each enabled effect's hooks (``effects/base.py``), written to
a cache directory and compiled by numba with ``cache=True``, so one combination of effects is
compiled once per machine.  One kernel serves the sim twin's truth, ``mr-strut simulate``,
the observer and every fit: one physics, many users.

Speed (bench/bench_model.py): the right-hand side and its helpers are inlined into ``run`` at
numba-IR level (``inline="always"``): as separate functions, each call of theirs passes arrays
and pays reference counting.  The gas volume's Newton iteration starts at the last evaluation's
root and evaluates the gas law and the density from Taylor series about exactly evaluated
base points (``gas_g``, ``inv_rho``), so pow and exp run once in tens of evaluations.
The generated functions use numba's ``error_model="numpy"``: a float division does not test
its divisor for zero (which would raise ZeroDivisionError); the results are otherwise
bit-identical.  The one zero divisor valid input could bring, a repeated sample time, is
rejected by ``StrutModel.simulate`` / ``Simulator.step`` before the kernel runs.

Integration: classical RK4 at a fixed internal step (default <= 25 us, the stability limit
for beta = 1.7 GPa, docs/model.md section 1), inputs between output samples reconstructed by
cubic Hermite interpolation of displacement with its velocity (so x and xdot stay
consistent) and linear interpolation of current.

Hooks that change the hot path are spliced in only when an enabled effect gives them, so a
model without them compiles to the same machine code (checked by comparing ``run``'s assembly
before and after each new hook).  ``gap`` and ``viscosity`` write the effective h and mu into
run's private copy of the parameter vector once per evaluation (every law downstream reads them
as usual); ``compliance`` makes chamber 2's pressure implicit (``compliant_p2``) and sends the
gas volume to the Newton solve; the sensor hooks run at the end of each evaluation, so their
states are integrated with the strut's (RK4 stages or AB2 steps), and their readings replace the
channel columns of the output (the evaluation's true values stay in aux, where the fluid
inertia step reads them).

Two forms of chamber continuity:

* ``mass`` (default): the states are the fluid masses m1, m2 of both chambers.  The valve mass
  flow is rho(P2) Q, which leaves chamber 2's equation identical to the paper's Eq 5, and
  enters chamber 1 unchanged, so m1 + m2 is a linear invariant that RK4 keeps to round-off.
* ``constant_density``: the paper's Eqs 3-5 with states (va, P2): volume flow Q leaves at
  rho(P2) and enters at rho(P1), which loses mass each pass and makes pressures drift.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
from functools import lru_cache
from pathlib import Path
from types import ModuleType

from .effects import check_compatible, get_effect
from .params import ConfigError

KERNEL_VERSION = "26"


def _cache_dir() -> Path:
    base = os.environ.get("MR_STRUT_KERNEL_CACHE")
    root = Path(base) if base else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mr_strut"
    d = root / f"kernels-v{KERNEL_VERSION}"
    d.mkdir(parents=True, exist_ok=True)
    return d


def _hook_ref(fn) -> tuple[str, str]:
    py = getattr(fn, "py_func", fn)
    return py.__module__, py.__name__


def _sources_digest(modules: set[str]) -> str:
    """Hash of the source files the kernel calls into.

    numba's on-disk cache does not notice changes in functions defined in other files, so the
    generated kernel carries this hash: editing a hook (or valve.py, fluid.py, ...) changes the
    kernel's text, hence its file name, and forces a fresh compile.
    """
    h = hashlib.sha1()
    for name in sorted(modules):
        h.update(name.encode())
        h.update(Path(sys.modules[name].__file__).read_bytes())
    return h.hexdigest()[:16]


def generate_source(effects: tuple[str, ...], form: str) -> str:
    """Python source of the kernel for these effects (in this order)."""
    check_compatible(effects)
    imports: list[str] = []
    # offsets are filled in at run time through the parameter vector layout: each effect's
    # first parameter index and first state index are module constants O_<i>, K_<i>.
    hooks: dict[str, list[tuple[str, int]]] = {}
    from .layout import N_BASE, N_STATE_BASE

    o = N_BASE
    k = N_STATE_BASE
    consts: list[str] = []
    for i, name in enumerate(effects):
        eff = get_effect(name)
        consts.append(f"O_{i} = {o}")
        consts.append(f"K_{i} = {k}")
        for hook, fn in eff.hooks.items():
            mod, fname = _hook_ref(fn)
            alias = f"h_{hook}_{i}"
            imports.append(f"from {mod} import {fname} as {alias}")
            hooks.setdefault(hook, []).append((alias, i))
        o += len(eff.parameters)
        k += len(eff.states)
    n_state = k
    from . import fluid, valve, yield_stress  # noqa: F401  (imported so that they are in sys.modules)

    callees = {f"{__package__}.{m}" for m in ("valve", "fluid", "yield_stress", "layout")}
    callees |= {_hook_ref(fn)[0] for n in effects for fn in get_effect(n).hooks.values()}
    if form == "constant_density":
        for bad in ("gas_deriv", "eos_p"):
            if bad in hooks:
                raise ConfigError(f"the constant-density form does not support effects with '{bad}' "
                                  f"({', '.join(n for n in effects if bad in get_effect(n).hooks)})")

    def one(hook: str, default: str, args: str) -> str:
        if hook in hooks:
            alias, i = hooks[hook][0]
            return f"{alias}({args}, O_{i})" if args else f"{alias}(O_{i})"
        return default

    def summed(hook: str, args: str) -> str:
        return " + ".join([f"{alias}({args}, O_{i})" for alias, i in hooks.get(hook, [])]) or "0.0"

    floor_lines = "".join(f"    pa = {alias}(pa, p, O_{i})\n" for alias, i in hooks.get("pressure_floor", []))
    # constitutive laws of the gap (yield stress, viscosity, gap) and the wall compliance; every
    # piece below is spliced in only when an effect gives the hook, so a model without them
    # compiles to the same code as before these hooks existed
    tau_ss_expr = one("yield_stress", "_ys.tau_ss(cur, p)", "cur, p")
    compliant = "compliance" in hooks
    compliance_lines = "".join(f"    a, b = {alias}(ch, pa, p, O_{i})\n    dv += a\n    cv += b\n"
                               for alias, i in hooks.get("compliance", []))
    # gap and viscosity overwrite p[P_H], p[P_MU] of run's private copy of the parameter vector
    # each evaluation (gap first: a viscosity law may read the gap), from the values at the start
    # of the run, kc[KC_H0], kc[KC_MU0]: every law downstream (valve, series drops, effects'
    # active-gap laws) then sees the effective values without an argument of its own
    gap_visc = [f"        p[P_H] = {alias}(kc[KC_H0], tau, p2, p1, p, O_{i})\n" for alias, i in hooks.get("gap", [])]
    gap_visc += [f"        p[P_MU] = {alias}(kc[KC_MU0], tau, p2, p1, p, O_{i})\n"
                 for alias, i in hooks.get("viscosity", [])]
    gap_visc_lines = "".join(gap_visc)
    copy_p = "    p = p.copy()  # private: rhs overwrites the gap / viscosity entries (gap, viscosity hooks)\n" \
        if gap_visc else ""
    kc_lines = "    kc[KC_MU0] = p[P_MU]\n    kc[KC_H0] = p[P_H]\n" if gap_visc else ""
    # sensors: each channel's chain of sensor hooks (effect order) maps the true value to the
    # measured one and writes its states' derivatives; the measured value of the evaluation is
    # kept in aux[A_SENS + channel] for sample_outputs
    sensor_lines = ""
    sensor_out = ""
    for j, (ch, true_expr, col, absolute) in enumerate((
            ("fluid", "p2 - p[P_PATM]", "O_P2", True), ("gas", "p1 - p[P_PATM]", "O_P1", True),
            ("force", "(p2 - p1) * a2i + (p1 - p[P_PATM]) * a1o + extra_force(x, xd, p)", "O_FORCE", False))):
        chain = hooks.get(f"sensor_{ch}", [])
        if not chain:
            continue
        sensor_lines += f"    ms = {true_expr}\n"
        sensor_lines += "".join(f"    ms = {alias}(ms, y, K_{i}, p, O_{i}, dy)\n" for alias, i in chain)
        sensor_lines += f"    aux[A_SENS + {j}] = ms\n"
        sensor_out += f"    out[i, {col}] = aux[A_SENS + {j}]" + (" + p[P_PATM]\n" if absolute else "\n")
    gas_deriv = "".join(f"    {alias}(p1, va, y, K_{i}, p, O_{i}, dy)\n" for alias, i in hooks.get("gas_deriv", []))
    closed_valve = not any(h in hooks for h in ("active_q", "series_dp"))
    bingham_active = "active_q" not in hooks
    # every series drop gives its derivative: the valve's Newton step is analytic
    analytic_series = all("series_ddp_dq" in get_effect(effects[i]).hooks for _, i in hooks.get("series_dp", []))
    inertia = "inertance" in hooks
    gas_c_args = f"y, K_{hooks['gas_constant'][0][1]}, p" if "gas_constant" in hooks else ""
    kq = f"K_{hooks['inertance'][0][1]}" if inertia else "-1"
    # the baseline equation of state rho = rho0 exp((P - Patm) / beta) has a Taylor series the
    # gas-volume Newton iteration can use; an effect's equation of state is called as it is
    # (solve_va's series solve needs it too; a gas constant that is a state, as with heat
    # exchange, only rescales P1 at the kept root)
    base_eos = not any(h in hooks for h in ("eos_p", "eos_rho", "eos_beta"))
    # solve_va's series solve knows the rigid chamber only: a compliant one goes to the Newton
    series_va = base_eos and not compliant
    gas_c_const = "gas_constant" not in hooks
    if base_eos:
        inv_rho_body = """    irb = aux[A_IRB]
    z = (aux[A_PB] - p1) * kc[KC_IBETA]
    if irb > 0.0 and abs(z) <= 5e-3:
        # exp(z) to z^6: truncation z^7 / 7! < 2e-20
        e = ((((((z * (1.0 / 720.0) + 1.0 / 120.0) * z + 1.0 / 24.0) * z + 1.0 / 6.0) * z + 0.5) * z + 1.0) * z
             + 1.0)
        return irb * e
    r = 1.0 / eos_rho(p1, p)
    aux[A_PB] = p1
    aux[A_IRB] = r
    return r"""
        fp_line = "fp = 1.0 + v1 * n * p1 * iva * kc[KC_IBETA]"
        ibeta1 = "kc[KC_IBETA]"
    else:
        inv_rho_body = "    return 1.0 / eos_rho(p1, p)"
        fp_line = "fp = 1.0 + v1 * n * p1 * iva / eos_beta(p1, p)"
        ibeta1 = "(1.0 / eos_beta(p1, p))"
    f_line = "f = va + v1 - vt1"
    if compliant:
        # chamber 1's wall gives way: va + v1 = vt1 + dV1(P1), and d(-dV1)/dva = C1 n P1 / va
        f_line = "dvc, cvc = compliance(1, p1, p)\n        f = va + v1 - vt1 - dvc"
        fp_line = f"fp = 1.0 + n * p1 * iva * (v1 * {ibeta1} + cvc)"
    # chamber 2 (mass form): rho2 = m2 / v2 and P2 = eos_p(rho2), or with a compliant wall the
    # implicit m2 = rho(P2) (v2 + dV2(P2)) from the rigid chamber's P2
    p2_mass = "p2 = floor(eos_p(rho2, p), p)"
    if compliant:
        p2_mass = "p2, rho2 = compliant_p2(m2, v2, eos_p(rho2, p), p)\n        p2 = floor(p2, p)"
    # constant-density form: the compliances add to the fluid's v / beta (Eqs 3-5 with a wall)
    cd_v = ""
    cd_va = "dy[S_VA] = ((a2i - a1o) * xd - qt) / (1.0 + n * p1 * v1 / (eos_beta(p1, p) * va))"
    cd_p2 = "dp2 = eos_beta(p2, p) * (a2i * xd - qt) / v2"
    if compliant:
        cd_v = ("        dv1, cv1 = compliance(1, p1, p)\n        v1 = v1 + dv1\n"
                "        dv2, cv2 = compliance(2, p2, p)\n        v2 = v2 + dv2\n")
        cd_va = "dy[S_VA] = ((a2i - a1o) * xd - qt) / (1.0 + n * p1 * (v1 / eos_beta(p1, p) + cv1) / va)"
        cd_p2 = "dp2 = (a2i * xd - qt) / (v2 / eos_beta(p2, p) + cv2)"

    src = f'''# generated by mr_strut_model.kernel (version {KERNEL_VERSION}); effects: {", ".join(effects) or "none"};
# form: {form}.  Do not edit: regenerated from the effect plug-ins.
# sources: {_sources_digest(callees)}
import math
import numpy as np
from numba import njit
from mr_strut_model.layout import *
from mr_strut_model import valve as _valve
from mr_strut_model import fluid as _fluid
from mr_strut_model import yield_stress as _ys
{chr(10).join(imports)}
{chr(10).join(consts)}
N_STATE = {n_state}
INERTIA = {inertia}
KQ = {kq}
CONSTANT_DENSITY = {form == "constant_density"}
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
def eos_p(rho, p):
    return {one("eos_p", "_fluid.p_of_rho(rho, p)", "rho, p")}


@njit(cache=True, error_model="numpy")
def eos_rho(pa, p):
    return {one("eos_rho", "_fluid.rho_of_p(pa, p)", "pa, p")}


@njit(cache=True, error_model="numpy")
def eos_beta(pa, p):
    return {one("eos_beta", "_fluid.beta_of_p(pa, p)", "pa, p")}


@njit(cache=True, error_model="numpy")
def floor(pa, p):
{floor_lines}    return pa


@njit(cache=True, error_model="numpy")
def gas_n(p):
    return {one("gas_exponent", "p[P_M]", "p")}


@njit(cache=True, error_model="numpy")
def gas_c(y, p):
    return {one("gas_constant", "p[P_PA0] * p[P_VA0] ** p[P_M]", gas_c_args)}


@njit(cache=True, error_model="numpy")
def tau_ss(cur, p):
    """Steady yield stress [Pa] at coil current cur [A], the target of Eq 7's lag (baseline:
    yield_stress.tau_ss; or an effect's ``yield_stress``)."""
    return {tau_ss_expr}


@njit(cache=True, error_model="numpy")
def compliance(ch, pa, p):
    """Extra volume [m^3] of chamber ch (1 or 2) at absolute pressure pa [Pa] over the rigid one
    (0 at the charge pressure Pa0) and its compliance d/dpa [m^3/Pa]: the effects' sum."""
    dv = 0.0
    cv = 0.0
{compliance_lines}    return dv, cv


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
def active_q(dpa, tau, p):
    return {one("active_q", "bingham_active_q(dpa, tau, p)", "dpa, tau, p")}


@njit(cache=True, error_model="numpy")
def series_dp(q, rho, p):
    ri = 12.0 * p[P_MU] * p[P_LI] / (p[P_B] * p[P_H] ** 3)
    return ri * q + {summed("series_dp", "q, rho, p")}


@njit(cache=True, error_model="numpy")
def series_ddp(q, rho, p):
    """d series_dp / dq [Pa s/m^3] (generated only for effects that give their derivative)."""
    ri = 12.0 * p[P_MU] * p[P_LI] / (p[P_B] * p[P_H] ** 3)
    return ri + {summed("series_ddp_dq", "q, rho, p")}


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
    if {closed_valve}:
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
    if {bingham_active} and p[P_LA] > 0.0:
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
            if {analytic_series}:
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
def parallel_q(dp, p):
    return {summed("parallel_q", "dp, p")}


@njit(cache=True, error_model="numpy")
def extra_force(x, xd, p):
    return {summed("force", "x, xd, p")}


@njit(cache=True, error_model="numpy")
def offsets(p):
    return ({summed("offset_fluid", "p")}, {summed("offset_gas", "p")})


@njit(cache=True, error_model="numpy")
def inertance(p):
    return {one("inertance", "0.0", "p")}


@njit(cache=True, error_model="numpy")
def constants(y, p, kc):
    """Fill the run-time constants kc[N_KC] (see KC_*)."""
    kc[KC_C] = gas_c(y, p) if {gas_c_const} else 0.0
    n = gas_n(p)
    kc[KC_N] = n
    kc[KC_IBETA] = 1.0 / p[P_BETA]
{kc_lines}    a = 1.0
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
{inv_rho_body}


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
        {f_line}
        {fp_line}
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
    if not {series_va}:
        return solve_va_newton(m1, vt1, c, n, p, aux, kc, va)
    cnt = aux[A_NCH]
    if aux[A_P1L] > 0.0 and cnt < 32.0:
        if {gas_c_const}:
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
    c = kc[KC_C] if {gas_c_const} else gas_c(y, p)
    n = kc[KC_N]
    tau = y[S_TAU]
    if CONSTANT_DENSITY:
        va = y[S_VA]
        p2 = floor(y[S_P2], p)
        p1 = c * va ** (-n)
        v1 = vt1 - va
{cd_v}        dp = p2 - p1
        rho2 = eos_rho(p2, p)
{gap_visc_lines}        q = valve_flow(y, dp, tau, rho2, p, dy, aux)
        qt = q + parallel_q(dp, p)
        {cd_va}
        {cd_p2}
        # at (or within 1 Pa of) a pressure floor chamber 2 does not fall further
        if dp2 < 0.0 and floor(y[S_P2] - 1.0, p) > y[S_P2] - 1.0:
            dp2 = 0.0
        dy[S_P2] = dp2
        mass = eos_rho(p1, p) * v1 + rho2 * v2
    else:
        m1 = y[S_M1]
        m2 = y[S_M2]
        rho2 = m2 / v2
        {p2_mass}
        va, p1 = solve_va(m1, vt1, c, n, p, aux, kc)
        p1 = floor(p1, p)
        dp = p2 - p1
{gap_visc_lines}        q = valve_flow(y, dp, tau, rho2, p, dy, aux)
        qt = q + parallel_q(dp, p)
        mdot = rho2 * qt
        dy[S_M1] = mdot
        dy[S_M2] = -mdot
        mass = m1 + m2
    if cur != aux[A_IC] or aux[A_TSV] == 0.0:
        aux[A_IC] = cur
        aux[A_TSS] = {tau_ss_expr}
        aux[A_TSV] = 1.0
    dy[S_TAU] = (aux[A_TSS] - tau) / p[P_TAU_M]  # Eq 7 (yield_stress.dtau_dt, its tau_ss cached)
{gas_deriv}{sensor_lines}    aux[A_OUT + O_P2] = p2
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
{sensor_out}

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
{copy_p}    constants(y, p, kc)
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
{copy_p}    constants(y, p, kc)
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
'''
    return src


@lru_cache(maxsize=64)
def load_kernel(effects: tuple[str, ...] = (), form: str = "mass") -> ModuleType:
    """The compiled kernel module for this effect combination (cached on disk)."""
    if form not in ("mass", "constant_density"):
        raise ConfigError(f"unknown continuity form '{form}'; use 'mass' or 'constant_density'")
    src = generate_source(tuple(effects), form)
    digest = hashlib.sha1(src.encode()).hexdigest()[:16]
    name = f"mr_strut_kernel_{digest}"
    path = _cache_dir() / f"{name}.py"
    if not path.exists() or path.read_text() != src:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(src)
        os.replace(tmp, path)
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod
