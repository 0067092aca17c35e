"""The nine effect plug-ins of docs/effects.md (src/mr_strut_model/mr_strut_model/effects/).

For every effect: (a) at its neutral value the model equals the baseline to round-off, and
(b) switched on it changes the test kind docs/effects.md says it shows in, by the amount its
equation predicts in a case computed here by hand (formulas written out independently of the
hooks).  Samples at 10 kHz; SI units throughout; pressures gauge unless named ``*_abs``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from mr_strut_model import valve
from mr_strut_model.effects import all_effects, get_effect
from mr_strut_model.effects.entrained_air import eos_beta as air_beta
from mr_strut_model.effects.entrained_air import eos_p as air_p
from mr_strut_model.effects.entrained_air import eos_rho as air_rho
from mr_strut_model.effects.herschel_bulkley import active_dpa as hb_dpa
from mr_strut_model.effects.herschel_bulkley import active_q as hb_q
from mr_strut_model.effects.herschel_bulkley import slit_q_per_width
from mr_strut_model.layout import N_BASE
from mr_strut_model.params import PROVENANCES, ParameterSet, load_parameter_set
from mr_strut_model.strut import Prediction, StrutModel, parameter_vector

FS_HZ = 1e4
BASE = load_parameter_set("identified")
V = BASE.values
PATM = V["p_atm_pa"]
PA0 = BASE.pa0_abs_pa()
A2I, A1O = V["a2i_m2"], V["a1o_m2"]
B, H, LA, LI = V["b_m"], V["h_m"], V["la_m"], V["li_m"]
# every shipped effect, read from the registry (no list of names outside the effect files)
SHIPPED = tuple(sorted(all_effects()))
KINDS = ("stationary", "quasi_steady", "step_velocity", "sinusoid", "half_sine", "current_step")


# with gas_heat_transfer on, m_poly is the gas's ratio of specific heats: 1.4 for nitrogen
NITROGEN = BASE.copy(m_poly=1.4)


def times(duration_s: float) -> np.ndarray:
    return np.arange(int(round(duration_s * FS_HZ)) + 1) / FS_HZ


def simulate(ps: ParameterSet, t: np.ndarray, x: np.ndarray, xd: np.ndarray, cur: np.ndarray) -> Prediction:
    return StrutModel(ps).simulate(t, x, xd, cur)


def with_effect(name: str, base: ParameterSet = BASE, **values: float) -> ParameterSet:
    ps = base.with_effects([name])
    for k, v in values.items():
        ps.set(k, v)
    return ps


def constant_velocity(v_m_s: float, duration_s: float, x0_m: float = 0.0) -> tuple[np.ndarray, ...]:
    """A velocity step at t = 0 from rest at x0 to v (xdot = v at every sample)."""
    t = times(duration_s)
    return t, x0_m + v_m_s * t, np.full_like(t, v_m_s)


def rho_of_p(p_abs: np.ndarray | float, ps: ParameterSet = BASE) -> np.ndarray | float:
    """Baseline liquid density, rho0 exp((P - Patm)/beta)."""
    return ps["rho0_kg_m3"] * np.exp((p_abs - PATM) / ps["beta_pa"])


def max_diff(a: Prediction, b: Prediction) -> float:
    return max(float(np.max(np.abs(a.channel(c) - b.channel(c)))) for c in ("p_fluid", "p_gas", "force"))


# ---------------------------------------------------------------------------------------------
# declarations
# ---------------------------------------------------------------------------------------------

def test_every_shipped_effect_registered_with_complete_declarations():
    from pathlib import Path

    import mr_strut_model.effects as pkg

    effects = all_effects()
    files = [f for f in Path(pkg.__file__).parent.glob("*.py") if f.stem != "base" and not f.stem.startswith("_")]
    assert len(files) >= 9 and len(SHIPPED) == len(files)
    for name in SHIPPED:
        eff = effects[name]
        decls = {p.name: p for p in eff.parameters}
        # a plausible magnitude inside the parameter's bounds, and confusions with known effects
        assert eff.strength in eff.magnitude, name
        for k, v in eff.magnitude.items():
            assert decls[k].lower <= v <= decls[k].upper, (name, k)
            if decls[k].plausible:
                assert decls[k].plausible[0] <= v <= decls[k].plausible[1], (name, k)
        assert set(eff.confused_with) <= set(effects) - {name}, name
        assert eff.physics and eff.equations and eff.signature and "docs/effects.md" in eff.equations
        assert eff.shows_in and set(eff.shows_in) <= set(KINDS), name
        assert eff.channels, name
        names = [p.name for p in eff.parameters]
        assert eff.strength in names and set(eff.fitted) <= set(names), name
        for p in eff.parameters:
            assert p.provenance in PROVENANCES and p.unit and p.doc, p.name
            assert p.lower <= p.default <= p.upper, p.name
        strength = next(p for p in eff.parameters if p.name == eff.strength)
        assert strength.lower <= eff.neutral <= strength.upper, name
        assert strength.default != eff.neutral, name
        for hook in eff.hooks.values():
            assert hasattr(hook, "py_func"), f"{name}: hooks must be numba-compiled"
        if eff.states:
            assert eff.init_states is not None and len(eff.init_states(BASE.with_effects([name]))) == len(eff.states)
    assert "Lee & Wereley" in effects["herschel_bulkley"].equations
    # fluid inertia default: I_h = 1.2 rho l / (b h)
    ih = next(p for p in effects["fluid_inertia"].parameters if p.name == "inertance_kg_m4")
    assert ih.default == pytest.approx(1.2 * V["rho0_kg_m3"] * V["l_m"] / (B * H), rel=0.005)


# ---------------------------------------------------------------------------------------------
# (a) neutral = baseline, on an excitation that every effect changes at its default
# ---------------------------------------------------------------------------------------------

def _mixed_excitation() -> tuple[np.ndarray, ...]:
    """Sinusoid a = 20 mm, 2 Hz about x = 20 mm; 0.5 A, then 2 A (which cavitates in extension)."""
    t = times(0.6)
    w = 2 * math.pi * 2.0
    x = 0.02 * (1 - np.cos(w * t))
    xd = 0.02 * w * np.sin(w * t)
    cur = np.where(t < 0.25, 0.5, 2.0)
    return t, x, xd, cur


@pytest.fixture(scope="module")
def mixed_baseline() -> Prediction:
    return simulate(BASE, *_mixed_excitation())


@pytest.mark.parametrize("name", SHIPPED)
def test_neutral_value_equals_baseline(name: str, mixed_baseline: Prediction):
    eff = get_effect(name)
    exc = _mixed_excitation()
    ps = with_effect(name, **{eff.strength: eff.neutral})
    base = mixed_baseline
    off = simulate(ps, *exc)
    scale = max(float(np.max(np.abs(base.channel(c)))) for c in ("p_fluid", "p_gas", "force"))
    assert max_diff(off, base) < max(1e-6, 1e-12 * scale)
    # ... and the same excitation does show the effect at its default strength
    on = simulate(with_effect(name), *exc)
    assert max_diff(on, base) > 100.0


# ---------------------------------------------------------------------------------------------
# (b) each effect, on, against a hand computation
# ---------------------------------------------------------------------------------------------

def test_minor_loss_adds_k_rho_q2_over_2bh2_at_0a():
    """Steady compression at 0.3 m/s, 0 A (quasi_steady): dP rises by K rho Q^2 / (2 (b h)^2)."""
    k_minor, v = 2.5, 0.3
    t, x, xd = constant_velocity(v, 0.04)
    cur = np.zeros_like(t)
    base = simulate(BASE, t, x, xd, cur)
    on = simulate(with_effect("minor_loss", k_minor=k_minor), t, x, xd, cur)
    sel = t >= 0.02
    q = on.q_m3_s[sel]
    assert np.allclose(q, A2I * v, rtol=0.01)                      # steady: Q = a2i v
    rho2 = rho_of_p(on.p_fluid_pa[sel] + PATM)
    extra = (on.p_fluid_pa - on.p_gas_pa - (base.p_fluid_pa - base.p_gas_pa))[sel]
    expected_q = k_minor * rho2 * q**2 / (2 * (B * H) ** 2)
    expected_v = k_minor * V["rho0_kg_m3"] * (A2I * v) ** 2 / (2 * (B * H) ** 2)   # 1.37e5 Pa
    assert np.allclose(extra, expected_q, rtol=0.002)
    assert np.mean(extra) == pytest.approx(expected_v, rel=0.01)
    # the effect is quadratic: at a third of the velocity, a ninth of the extra drop
    t3, x3, xd3 = constant_velocity(v / 3, 0.04)
    base3 = simulate(BASE, t3, x3, xd3, cur)
    on3 = simulate(with_effect("minor_loss", k_minor=k_minor), t3, x3, xd3, cur)
    extra3 = (on3.p_fluid_pa - on3.p_gas_pa - (base3.p_fluid_pa - base3.p_gas_pa))[sel]
    assert np.mean(extra) / np.mean(extra3) == pytest.approx(9.0, rel=0.02)


@pytest.mark.parametrize("analytic", [True, False], ids=["analytic_derivative", "finite_difference"])
def test_minor_loss_valve_solve_matches_a_bracketed_root(analytic: bool, monkeypatch):
    """The kernel's general valve solve (Bingham active section in series with the inactive
    section, minor loss and an extra linear resistance, as fluid inertia's implicit step uses it)
    against brentq on dP = dPa(Q) + Ri Q + K rho Q|Q| / (2 (b h)^2) + r Q, to 1e-9 relative: both
    flow directions, from the yield point to 20 MPa, warm-started from the last root and cold.
    ``finite_difference``: the same effect without its ``series_ddp_dq`` hook (a plug-in that
    gives only its drop), so the solve differentiates the drop numerically."""
    import dataclasses

    from mr_strut_model import effects as effects_pkg
    from mr_strut_model import kernel as kernel_mod

    ml = get_effect("minor_loss")
    if not analytic:
        registry = dict(effects_pkg.all_effects())
        registry["minor_loss"] = dataclasses.replace(ml, hooks={"series_dp": ml.hooks["series_dp"]})
        monkeypatch.setattr(effects_pkg, "all_effects", lambda: registry)
        monkeypatch.setattr(kernel_mod, "get_effect", lambda n: registry[n])
    src = kernel_mod.generate_source(("minor_loss",), "mass")
    assert f"\nANALYTIC_SERIES = {analytic}\n" in src  # the switch of the core's branch below
    assert "if ANALYTIC_SERIES:\n                ds = series_ddp(qm, rho, p)" in src
    mod = kernel_mod.load_kernel.__wrapped__(("minor_loss",), "mass")
    k_minor, rho = 2.5, 2371.0
    ps = with_effect("minor_loss", k_minor=k_minor)
    pv = parameter_vector(ps)
    mu = V["mu_pa_s"]
    ca = B * H**3 / (12 * mu * LA)
    ri = 12 * mu * LI / (B * H**3)
    km = k_minor * rho / (2 * (B * H) ** 2)
    if analytic:  # the hook is the drop's derivative (central difference, both directions)
        drop, slope = ml.hooks["series_dp"], ml.hooks["series_ddp_dq"]
        for q in (-2e-3, -1e-5, 3e-6, 4e-4):
            d = 1e-6 * abs(q)
            fd = (drop(q + d, rho, pv, N_BASE) - drop(q - d, rho, pv, N_BASE)) / (2 * d)
            assert slope(q, rho, pv, N_BASE) == pytest.approx(fd, rel=1e-7)

    def q_active(w: float, tau: float) -> float:
        """Eq 6's active-section flow at w = dPa - 2 y0 >= 0, the drop above the yield pressure."""
        y0 = tau * LA / H
        return 0.0 if w <= 0 else ca * w * w * (w + 3 * y0) / (w + 2 * y0) ** 2

    worst = 0.0
    for tau in (0.0, 4.3e4):
        yield_pa = 2 * (tau * LA / H)
        for r_extra in (0.0, 1.4e11):
            aux = np.zeros(mod.N_AUX)
            # from below the yield pressure to 1e-6 above it (w ~ 1 Pa) and on to 20 MPa
            for mag in np.concatenate([yield_pa * np.array([0.5, 1.0, 1.0 + 1e-6, 1.001, 1.1]),
                                       np.geomspace(max(yield_pa, 1e3) * 1.2, 2e7, 25)]):
                ex = mag - yield_pa
                def total(w: float, tau: float, r: float, ex: float) -> float:
                    q = q_active(w, tau)
                    return w + (ri + r) * q + km * q * q - ex
                w_root = 0.0 if ex <= 0 else brentq(total, 0.0, ex, args=(tau, r_extra, ex),
                                                    xtol=1e-15 * ex, rtol=1e-15)
                for sign in (1.0, -1.0):
                    want = sign * q_active(w_root, tau)
                    for cold in (False, True):
                        if cold:
                            aux[:] = 0.0
                        got = mod.q_of_dp_general(sign * mag, r_extra, tau, rho, pv, aux, mod.A_DPB)
                        worst = max(worst, abs(got - want) / abs(want) if want != 0.0 else abs(got))
    assert worst <= 1e-9


def _hb_dpa_reference(q: float, tau_y: float, mu: float, gamma_ref: float, n: float) -> float:
    """Active-gap dP for flow q from the brief's closed form, q/b = 2/(G^2 K'^(1/n)) [...], by brentq."""
    kp = mu * gamma_ref ** (1 - n)

    def flow(dpa: float) -> float:
        g = dpa / LA
        tw = g * H / 2
        s = tw - tau_y
        if s <= 0:
            return 0.0
        a = 1 / n
        return B * 2 / (g**2 * kp**a) * (s ** (2 + a) / (2 + a) + tau_y * s ** (1 + a) / (1 + a))

    lo = 2 * tau_y * LA / H
    hi = lo + 1e3
    while flow(hi) < q:
        hi *= 2
    return brentq(lambda d: flow(d) - q, lo, hi, xtol=1e-12, rtol=1e-15)


def test_herschel_bulkley_reduces_to_bingham_at_n1():
    """The general closed form (HB3) at n = 1 is Eq 6: (b h^3 dPa/(12 mu la)) (1 - 3X + 4X^3), to
    1e-12 (Eq 6 written in the factorised form (1 - 2X)^2 (1 + X) so the reference keeps full
    precision), and valve.q_of_dp with li = 0 to 1e-7 (its cubic has a double root at li = 0)."""
    mu = V["mu_pa_s"]
    for tau_y in (0.0, 5e3, 43e3):
        for dpa in 2 * tau_y * LA / H + np.geomspace(1e3, 5e6, 40):
            xx = tau_y * LA / (H * dpa)
            eq6 = B * H**3 * dpa / (12 * mu * LA) * (1 - 2 * xx) ** 2 * (1 + xx)
            tau_w = dpa * H / (2 * LA)
            got = B * slit_q_per_width(tau_w, tau_y, mu, 3e4, 1.0, H)
            assert got == pytest.approx(eq6, rel=1e-12)
            assert got == pytest.approx(valve.q_of_dp(dpa, tau_y, mu, LA, 0.0, B, H), rel=1e-7)


@pytest.mark.parametrize("n", [0.5, 1.5, 2.5])
def test_herschel_bulkley_hooks_inverse_of_each_other(n: float):
    ps = with_effect("herschel_bulkley", n_hb=n)
    p = parameter_vector(ps)
    for tau_y in (0.0, 43e3):
        yield_dp = 2 * tau_y * LA / H
        assert hb_q(0.999 * yield_dp, tau_y, p, N_BASE) == 0.0
        for dpa in yield_dp + np.geomspace(1.0, 5e6, 30):
            for sign in (1.0, -1.0):
                q = hb_q(sign * dpa, tau_y, p, N_BASE)
                assert math.copysign(1.0, q) == sign
                assert hb_dpa(q, tau_y, p, N_BASE) == pytest.approx(sign * dpa, rel=1e-11)


@pytest.mark.parametrize("n, current_a", [(1.5, 0.0), (0.6, 0.0), (1.5, 1.0)])
def test_herschel_bulkley_steady_dp_matches_closed_form(n: float, current_a: float):
    """Steady compression at 0.2 m/s (quasi_steady): P2 - P1 = dPa_HB(Q) + 12 mu li Q/(b h^3)."""
    v, gamma_ref = 0.2, 3e4
    mu = V["mu_pa_s"]
    t, x, xd = constant_velocity(v, 0.04)
    cur = np.full_like(t, current_a)
    on = simulate(with_effect("herschel_bulkley", n_hb=n, gamma_ref_1_s=gamma_ref), t, x, xd, cur)
    base = simulate(BASE, t, x, xd, cur)
    ri = 12 * mu * LI / (B * H**3)
    idx = np.nonzero(t >= 0.02)[0][::25]
    for i in idx:
        q = on.q_m3_s[i]
        assert q == pytest.approx(A2I * v, rel=0.01)
        expected = _hb_dpa_reference(q, on.tau_y_pa[i], mu, gamma_ref, n) + ri * q
        assert on.p_fluid_pa[i] - on.p_gas_pa[i] == pytest.approx(expected, rel=1e-7)
    # the nominal wall shear rate 6 Q/(b h^2) = 5.7e4 1/s exceeds gamma_ref: n > 1 stiffer, n < 1 softer
    dp_on = np.mean((on.p_fluid_pa - on.p_gas_pa)[idx])
    dp_base = np.mean((base.p_fluid_pa - base.p_gas_pa)[idx])
    assert (dp_on - dp_base) * (n - 1) > 0.02 * dp_base * abs(n - 1)


def test_fluid_inertia_rings_at_the_lc_frequency():
    """Velocity step 0 -> 0.1 m/s at 0 A (step_velocity): Q rings at omega0 sqrt(1 - zeta^2),
    omega0^2 = (1/C1 + 1/C2)/I_h, zeta = (R_N/2) / sqrt(I_h (1/C1 + 1/C2)); mu = 0.03 Pa s so that
    several periods are visible."""
    ih, v = 1.03e6, 0.1
    ps0 = BASE.copy(mu_pa_s=0.03)
    t, x, xd = constant_velocity(v, 0.03)
    cur = np.zeros_like(t)
    base = simulate(ps0, t, x, xd, cur)
    on = simulate(with_effect("fluid_inertia", ps0, inertance_kg_m4=ih), t, x, xd, cur)
    # baseline: first order, no overshoot; with inertia: a large overshoot
    assert np.max(base.q_m3_s) < A2I * v * 1.005
    assert np.max(on.q_m3_s) > A2I * v * 1.2
    # ringing period from the zero crossings of Q - Q_baseline
    r = on.q_m3_s - base.q_m3_s
    i = np.nonzero(np.sign(r[1:]) != np.sign(r[:-1]))[0]
    i = i[(t[i] > 1e-4)][:6]
    tc = t[i] + (t[i + 1] - t[i]) * r[i] / (r[i] - r[i + 1])     # linear interpolation
    f_meas = 1.0 / (2.0 * np.mean(np.diff(tc)))
    # linearisation at the middle of the crossings
    j = int(np.mean(i))
    va, p1 = on.va_m3[j], on.p_gas_pa[j] + PATM
    v2 = V["v20_m3"] - A2I * x[j]
    v1 = V["v10_m3"] + V["va0_m3"] + (A2I - A1O) * x[j] - va
    beta = V["beta_pa"]
    c2 = v2 / beta
    c1 = va / (V["m_poly"] * p1) + v1 / beta
    stiff = 1 / c1 + 1 / c2
    r_n = 12 * 0.03 * V["l_m"] / (B * H**3)
    zeta = 0.5 * r_n / math.sqrt(ih * stiff)
    f_exp = math.sqrt(stiff / ih) * math.sqrt(1 - zeta**2) / (2 * math.pi)    # ~ 248 Hz
    assert f_meas == pytest.approx(f_exp, rel=0.03)
    # the decay per period matches zeta too: successive same-sign peaks shrink by exp(-2 pi zeta/sqrt(1-zeta^2))
    seg = [np.max(np.abs(r[i[k]:i[k + 1] + 1])) for k in range(4)]      # half-period peaks
    decay = seg[2] / seg[0]                                               # one period apart
    assert decay == pytest.approx(math.exp(-2 * math.pi * zeta / math.sqrt(1 - zeta**2)), rel=0.1)


def test_fluid_inertia_zero_inertance_is_stable_and_exact():
    """I_h = 0 must fall back to the algebraic valve (the kernel would divide by I_h otherwise)."""
    t, x, xd = constant_velocity(0.1, 0.01)
    cur = np.full_like(t, 1.0)
    off = simulate(with_effect("fluid_inertia", inertance_kg_m4=0.0), t, x, xd, cur)
    assert max_diff(off, simulate(BASE, t, x, xd, cur)) < 1e-6


def test_fluid_inertia_converges_in_the_step_through_stick_and_break_away():
    """A 0.4 m/s stroke at 2 A (quasi_steady) and a 3 Hz half-sine at 1 A (half_sine): the plug
    locks and breaks away, and just after break-away the valve's incremental resistance is
    unbounded (stiff).  The model at the diagnosis' 100 us step and the twin's 25 us agree with
    a 2.5 us reference far below transducer noise (4 kPa).  The explicit-flow Karnopp scheme this
    replaced was off by 180 kPa RMS on the stroke at 25 us."""
    from mr_strut_model.excitation import constant_velocity as stroke

    ps = with_effect("fluid_inertia", inertance_kg_m4=1.2e6)
    n = int(0.35 * FS_HZ)
    t = np.arange(n) / FS_HZ
    w = 2 * math.pi * 3.0
    on = t < 0.5 / 3.0
    hs = (t, np.where(on, 0.025 * np.sin(w * t), 0.0), np.where(on, 0.025 * w * np.cos(w * t), 0.0),
          np.full_like(t, 1.0))
    r = stroke(0.4, 2.0)
    for case in (hs, (r.time_s, r.displacement_m, r.velocity_m_s, r.current_a)):
        ref = StrutModel(ps, max_step_s=2.5e-6).simulate(*case)
        for h_s, tol_pa in ((25e-6, 20.0), (100e-6, 200.0)):
            got = StrutModel(ps, max_step_s=h_s).simulate(*case)
            err = np.sqrt(np.mean((got.p_fluid_pa - ref.p_fluid_pa) ** 2))
            assert err < tol_pa, (h_s, err)
        # the case does exercise stick and break-away: the flow is exactly zero for a while, then not
        stuck = ref.q_m3_s == 0.0
        assert 0.02 < stuck.mean() < 0.98
        # and inertia matters here: against the baseline the difference is far above noise
        base = simulate(BASE, *case)
        assert np.sqrt(np.mean((base.p_fluid_pa - ref.p_fluid_pa) ** 2)) > 4e3


def _beta_mixture(p_abs: np.ndarray, phi: float) -> np.ndarray:
    """1/beta_e = (1 - phi')/beta + phi'/(1.4 P), phi' the local air fraction (docs/effects.md)."""
    beta = V["beta_pa"]
    liq = np.exp(-(p_abs - PATM) / beta)
    air = phi * (PATM / p_abs) ** (1 / 1.4)
    frac = air / (liq + air)
    return 1.0 / ((1 - frac) / beta + frac / (1.4 * p_abs))


def test_entrained_air_eos_hooks_consistent():
    phi = 0.01
    p = parameter_vector(with_effect("entrained_air", phi_air=phi))
    for pa in np.geomspace(2e3, 3e7, 60):
        rho = air_rho(pa, p, N_BASE)
        assert air_p(rho, p, N_BASE) == pytest.approx(pa, rel=1e-12)
        # beta_e = rho dP/drho by central difference, and the closed form (A2)
        drho = rho * 1e-7
        fd = rho * (air_p(rho + drho, p, N_BASE) - air_p(rho - drho, p, N_BASE)) / (2 * drho)
        assert air_beta(pa, p, N_BASE) == pytest.approx(fd, rel=1e-5)
        assert air_beta(pa, p, N_BASE) == pytest.approx(_beta_mixture(np.array(pa), phi), rel=1e-12)
    # any density has a positive pressure (no tension in a bubbly mixture)
    rho_lo = air_rho(2e3, p, N_BASE)
    assert 0 < air_p(0.5 * rho_lo, p, N_BASE) < 2e3


def test_entrained_air_slows_low_pressure_transients_by_the_beta_ratio():
    """Velocity step 0 -> 0.05 m/s at 2 A, plug held (step_velocity): dP2/dt = beta_e(P2) a2i v / v2.

    From x = 0 (P = 0.85 MPa abs) and from x = 45 mm (about 2.6 MPa abs): the rise is slower than
    the baseline's by beta_e/beta, and more so at the low pressure."""
    phi, v = 0.01, 0.05
    ratios = []
    for x0 in (0.0, 0.045):
        t, x, xd = constant_velocity(v, 0.004, x0)
        cur = np.full_like(t, 2.0)
        base = simulate(BASE, t, x, xd, cur)
        on = simulate(with_effect("entrained_air", phi_air=phi), t, x, xd, cur)
        i = 10                                                     # t = 1 ms, plug still held
        assert abs(on.q_m3_s[i]) == 0.0
        slope_on = (on.p_fluid_pa[i + 1] - on.p_fluid_pa[i - 1]) * FS_HZ / 2
        slope_base = (base.p_fluid_pa[i + 1] - base.p_fluid_pa[i - 1]) * FS_HZ / 2
        v2 = V["v20_m3"] - A2I * x[i]
        be = float(_beta_mixture(np.array(on.p_fluid_pa[i] + PATM), phi))
        assert slope_on == pytest.approx(be * A2I * v / v2, rel=2e-3)
        assert slope_base == pytest.approx(V["beta_pa"] * A2I * v / v2, rel=2e-3)
        assert slope_on / slope_base == pytest.approx(be / V["beta_pa"], rel=2e-3)
        ratios.append(slope_on / slope_base)
    assert ratios[0] < 0.7 < ratios[0] + 0.1 and ratios[0] < ratios[1] - 0.1   # 0.64 at 0.85 MPa, 0.86 at 2.6 MPa


def test_gas_heat_transfer_loop_on_sinusoid():
    """Sinusoid 1 Hz, a = 5 mm (sinusoid): p_gas vs x encloses pi X^2 a1o (P/va) Im n_eff,
    Im n_eff = (gamma - 1) w tau/(1 + (w tau)^2); the polytropic baseline encloses almost nothing."""
    tau, f, amp = 0.2, 1.0, 0.005
    t = times(4.0)
    w = 2 * math.pi * f
    x = amp * (1 - np.cos(w * t))
    xd = amp * w * np.sin(w * t)
    cur = np.zeros_like(t)
    on = simulate(with_effect("gas_heat_transfer", NITROGEN, tau_th_s=tau), t, x, xd, cur)
    base = simulate(BASE, t, x, xd, cur)
    last = t >= 3.0

    def loop(pred: Prediction) -> float:   # closed integral of p_gas dx over the last period
        pg, xx = pred.p_gas_pa[last], x[last]
        return float(np.sum(0.5 * (pg[1:] + pg[:-1]) * np.diff(xx)))

    va_mean = float(np.mean(on.va_m3[last]))
    p_mean = PA0 * V["va0_m3"] / va_mean                            # isothermal at the mean volume
    im_n = (NITROGEN["m_poly"] - 1) * w * tau / (1 + (w * tau) ** 2)
    expected = math.pi * amp**2 * A1O * p_mean * im_n / va_mean     # ~ 180 Pa m
    area_on, area_base = loop(on), loop(base)
    assert area_on == pytest.approx(expected, rel=0.1)
    # the baseline's small loop is the valve's lag (chamber-2 time constant ~0.7 ms at 1 Hz); the
    # thermal loop adds to it: 176 Pa m against the linearised 179 Pa m
    assert abs(area_base) < 0.05 * area_on
    assert area_on - area_base == pytest.approx(expected, rel=0.03)


def test_gas_heat_transfer_hold_relaxes_to_isothermal():
    """Ramp to 30 mm in 0.1 s, hold 1.9 s (stationary): the gas cools at tau_th to P va = Pa0 va0."""
    tau = 0.1
    t = times(2.0)
    u = np.clip(t / 0.1, 0, 1)
    x = 0.03 * (u - np.sin(2 * math.pi * u) / (2 * math.pi))
    xd = np.where(t < 0.1, 0.03 / 0.1 * (1 - np.cos(2 * math.pi * u)), 0.0)
    cur = np.zeros_like(t)
    on = simulate(with_effect("gas_heat_transfer", NITROGEN, tau_th_s=tau), t, x, xd, cur)
    pva = (on.p_gas_pa + PATM) * on.va_m3
    theta = np.log(pva / (PA0 * V["va0_m3"]))                        # ln(T/Tw), (G1)
    assert theta[int(0.1 * FS_HZ)] > 0.05                            # hot after the fast ramp
    assert abs(theta[-1]) < 1e-5
    # hand computation of the isothermal end state: P va = Pa0 va0 with the fluid mass conserved
    mass = rho_of_p(PA0) * (V["v10_m3"] + V["v20_m3"])
    vtot = V["v10_m3"] + V["v20_m3"] + V["va0_m3"] - A1O * 0.03

    def resid(p: float) -> float:
        return mass / rho_of_p(p) + PA0 * V["va0_m3"] / p - vtot

    p_iso = brentq(resid, 1e5, 1e8, rtol=1e-14)
    assert on.p_gas_pa[-1] + PATM == pytest.approx(p_iso, rel=1e-5)
    assert on.p_fluid_pa[-1] == pytest.approx(on.p_gas_pa[-1], abs=1.0)
    # the temperature excess decays with time constant tau_th (linear regime, theta < 0.02)
    sel = (t > 0.3) & (t < 0.8)
    slope = np.polyfit(t[sel], np.log(theta[sel]), 1)[0]
    assert -1 / slope == pytest.approx(tau, rel=0.02)


def test_bypass_leakage_creep_below_yield():
    """Compression at 5 mm/s, 2 A (plug holds to 1.25 MPa): the leak carries the flow, so P2 - P1
    settles at (a2i v - (v2/beta) dP2/dt) / g_leak ~ a2i v / g_leak = 0.5 MPa; the baseline's
    pressure difference keeps rising to the yield pressure."""
    g, v = 1.1e-11, 0.005
    t, x, xd = constant_velocity(v, 0.3)
    cur = np.full_like(t, 2.0)
    on = simulate(with_effect("bypass_leakage", g_leak_m3_s_pa=g), t, x, xd, cur)
    base = simulate(BASE, t, x, xd, cur)
    dp = on.p_fluid_pa - on.p_gas_pa
    yield_dp = 2 * on.tau_y_pa[-1] * LA / H
    assert dp[-1] < 0.6 * yield_dp                                   # below yield: the plug holds
    assert on.q_m3_s[-1] == pytest.approx(g * dp[-1], rel=1e-12)     # all the flow is leak
    dp2dt = (on.p_fluid_pa[-1] - on.p_fluid_pa[-11]) * FS_HZ / 10
    v2 = V["v20_m3"] - A2I * x[-1]
    assert dp[-1] == pytest.approx((A2I * v - v2 / V["beta_pa"] * dp2dt) / g, rel=2e-3)
    assert dp[-1] == pytest.approx(A2I * v / g, rel=0.01)
    assert (base.p_fluid_pa - base.p_gas_pa)[-1] > 0.95 * yield_dp


def test_bypass_leakage_pressure_decays_while_stationary():
    """Compress 0.3 mm at 0.05 m/s at 2 A, then hold (stationary): the baseline's plug holds
    P2 - P1 for ever; with the leak it decays with time constant 1/(g_leak (1/C1 + 1/C2))."""
    g = 1e-11
    t = times(0.12)
    t_stop = 0.006
    xd = np.where(t < t_stop, 0.05, 0.0)
    x = np.minimum(t, t_stop) * 0.05
    cur = np.full_like(t, 2.0)
    on = simulate(with_effect("bypass_leakage", g_leak_m3_s_pa=g), t, x, xd, cur)
    base = simulate(BASE, t, x, xd, cur)
    hold = t > t_stop + 0.005
    dpb = (base.p_fluid_pa - base.p_gas_pa)[hold]
    assert np.ptp(dpb) < 1e-3 * dpb[0]
    dp = (on.p_fluid_pa - on.p_gas_pa)[hold]
    slope = np.polyfit(t[hold], np.log(dp), 1)[0]
    j = np.nonzero(hold)[0][len(dp) // 2]
    va, p1 = on.va_m3[j], on.p_gas_pa[j] + PATM
    v2 = V["v20_m3"] - A2I * x[j]
    v1 = V["v10_m3"] + V["va0_m3"] + (A2I - A1O) * x[j] - va
    c1 = va / (V["m_poly"] * p1) + v1 / V["beta_pa"]
    c2 = v2 / V["beta_pa"]
    tau_exp = 1 / (g * (1 / c1 + 1 / c2))                            # ~ 39 ms
    assert -1 / slope == pytest.approx(tau_exp, rel=0.01)


def test_seal_friction_adds_force_only():
    """Sinusoid (sinusoid): F - F_baseline = F_c tanh(xdot/v_eps) + c xdot exactly; pressures unchanged."""
    fc, c, veps = 150.0, 300.0, 2e-3
    t = times(0.5)
    w = 2 * math.pi * 2.0
    x = 0.01 * (1 - np.cos(w * t))
    xd = 0.01 * w * np.sin(w * t)
    cur = np.full_like(t, 0.5)
    base = simulate(BASE, t, x, xd, cur)
    on = simulate(with_effect("seal_friction", f_coulomb_n=fc, c_visc_n_s_m=c, v_eps_m_s=veps), t, x, xd, cur)
    assert np.array_equal(on.p_fluid_pa, base.p_fluid_pa) and np.array_equal(on.p_gas_pa, base.p_gas_pa)
    expected = fc * np.tanh(xd / veps) + c * xd
    assert np.allclose(on.force_n - base.force_n, expected, rtol=0, atol=1e-9)
    assert np.max(np.abs(expected)) > 150.0


def test_cavitation_floors_p_fluid_during_fast_extension():
    """Extension at 0.3 m/s from x = 40 mm at 2 A (half_sine / sinusoid extension): the baseline's
    P2 goes negative absolute; with the effect it stays at p_vap - Patm gauge, and the valve flow is
    set by the floored pressure, Q = Q_valve(p_vap - P1)."""
    pvap = 2e3
    t, x, xd = constant_velocity(-0.3, 0.03, 0.04)
    cur = np.full_like(t, 2.0)
    base = simulate(BASE, t, x, xd, cur)
    on = simulate(with_effect("cavitation", p_vap_pa=pvap), t, x, xd, cur)
    floor = pvap - PATM
    assert np.min(base.p_fluid_pa) < floor - 2e5
    assert np.min(on.p_fluid_pa) == pytest.approx(floor, abs=1e-6)
    at_floor = np.abs(on.p_fluid_pa - floor) < 1e-6
    assert at_floor.sum() > 50
    first = np.argmax(base.p_fluid_pa < floor)
    assert np.array_equal(on.p_fluid_pa[:first], base.p_fluid_pa[:first])   # identical until it cavitates
    for i in np.nonzero(at_floor)[0][::10]:
        q = valve.q_of_dp(pvap - (on.p_gas_pa[i] + PATM), on.tau_y_pa[i], V["mu_pa_s"], LA, LI, B, H)
        assert on.q_m3_s[i] == pytest.approx(q, rel=1e-9)
        assert q < 0


def test_sensor_offset_is_a_constant_shift():
    """Any excitation (here the mixed one): channels shift by the offsets, the force does not."""
    off_f, off_g = 12.5e3, -7.0e3
    exc = _mixed_excitation()
    base = simulate(BASE, *exc)
    on = simulate(with_effect("sensor_offset", offset_fluid_pa=off_f, offset_gas_pa=off_g), *exc)
    assert np.allclose(on.p_fluid_pa - base.p_fluid_pa, off_f, rtol=0, atol=1e-8)
    assert np.allclose(on.p_gas_pa - base.p_gas_pa, off_g, rtol=0, atol=1e-8)
    assert np.array_equal(on.force_n, base.force_n)
