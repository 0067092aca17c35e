"""The constitutive-law and measurement hooks of effects/base.py, each through a small effect
defined here and registered for the test only: ``yield_stress``, ``viscosity``, ``gap``,
``compliance`` and the sensors ``sensor_fluid``, ``sensor_gas``, ``sensor_force`` (with states
of their own, integrated by the kernel).

For each hook: (a) at the effect's neutral value the model is the baseline to round-off, and
(b) on, it changes the outputs by what its law predicts, computed here independently of the
kernel.  Samples at 10 kHz; SI units; pressures gauge unless named ``*_abs``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numba import njit
from scipy.optimize import brentq

from mr_strut_model import effects as effects_pkg
from mr_strut_model import valve
from mr_strut_model.effects import Effect, StateDecl, check_compatible
from mr_strut_model.kernel import generate_source
from mr_strut_model.layout import P_H, P_MU, P_PA0, P_PATM
from mr_strut_model.params import ConfigError, Parameter, ParameterSet, load_parameter_set
from mr_strut_model.strut import Prediction, StrutModel
from mr_strut_model.yield_stress import tau_ss as base_tau_ss

FS_HZ = 1e4
BASE = load_parameter_set("identified")
V = BASE.values
PATM = V["p_atm_pa"]
PA0 = BASE.pa0_abs_pa()
A2I, A1O = V["a2i_m2"], V["a1o_m2"]
B, H, LA, LI, MU = V["b_m"], V["h_m"], V["la_m"], V["li_m"], V["mu_pa_s"]


# ---------------------------------------------------------------------------------------------
# the throwaway effects: one per hook, each with a strength whose neutral value is "off"
# ---------------------------------------------------------------------------------------------

@njit(cache=True)
def scaled_yield_stress(cur: float, p: np.ndarray, o: int) -> float:
    """The baseline curve tau_sat tanh(|I| / i_sat) times s [Pa]."""
    return p[o] * base_tau_ss(cur, p)


@njit(cache=True)
def barus_viscosity(mu0: float, tau_y: float, p2_abs: float, p1_abs: float, p: np.ndarray, o: int) -> float:
    """Piezoviscous plastic viscosity (Barus) [Pa s] at the gap's mean pressure."""
    return mu0 * math.exp(p[o] * (0.5 * (p2_abs + p1_abs) - p[P_PATM]))


@njit(cache=True)
def dilating_gap(h0: float, tau_y: float, p2_abs: float, p1_abs: float, p: np.ndarray, o: int) -> float:
    """A gap [m] that opens linearly with the gap's mean gauge pressure (elastic housing)."""
    return h0 * (1.0 + p[o] * (0.5 * (p2_abs + p1_abs) - p[P_PATM]))


@njit(cache=True)
def linear_wall(ch: int, pa: float, p: np.ndarray, o: int) -> tuple[float, float]:
    """A linear wall compliance c_ch [m^3/Pa] for chamber ch: dV = c (P - Pa0), 0 at the charge."""
    c = p[o] if ch == 2 else p[o + 1]
    return c * (pa - p[P_PA0]), c


@njit(cache=True)
def lag_fluid(v: float, y: np.ndarray, k: int, p: np.ndarray, o: int, dy: np.ndarray) -> float:
    """First-order transducer lag tau [s] on p_fluid: d m / dt = (v - m) / tau, reads m."""
    tau = p[o]
    if tau <= 0.0:
        dy[k] = 0.0
        return v
    dy[k] = (v - y[k]) / tau
    return y[k]


@njit(cache=True)
def drift_gas(v: float, y: np.ndarray, k: int, p: np.ndarray, o: int, dy: np.ndarray) -> float:
    """A zero that drifts at r [Pa/s] on p_gas: d d / dt = r, reads v + d."""
    dy[k] = p[o]
    return v + y[k]


@njit(cache=True)
def lag_force(v: float, y: np.ndarray, k: int, p: np.ndarray, o: int, dy: np.ndarray) -> float:
    """First-order lag tau [s] on the load cell."""
    tau = p[o]
    if tau <= 0.0:
        dy[k] = 0.0
        return v
    dy[k] = (v - y[k]) / tau
    return y[k]


def _effect(name: str, hooks: dict, params: tuple[Parameter, ...], neutral: float, **kw) -> Effect:
    return Effect(name=name, physics="test", equations="test", signature="test", shows_in=("sinusoid",),
                  channels=("p_fluid",), parameters=params, hooks=hooks, strength=params[0].name,
                  neutral=neutral, **kw)


YIELD = _effect("hk_yield_scale", {"yield_stress": scaled_yield_stress},
                (Parameter("s_yield", "1", 1.5, 0.0, 10.0, "assumed", "yield-stress scale; 1 = off"),), 1.0)
VISC = _effect("hk_barus", {"viscosity": barus_viscosity},
               (Parameter("alpha_visc_1_pa", "1/Pa", 2e-8, 0.0, 1e-7, "assumed", "Barus coefficient"),), 0.0)
GAP = _effect("hk_gap_dilation", {"gap": dilating_gap},
              (Parameter("c_gap_1_pa", "1/Pa", 2e-8, 0.0, 1e-7, "assumed", "gap opening per Pa"),), 0.0)
WALL = _effect("hk_wall", {"compliance": linear_wall},
               (Parameter("c2_m3_pa", "m^3/Pa", V["v20_m3"] / V["beta_pa"], 0.0, 1e-9, "assumed", "chamber 2"),
                Parameter("c1_m3_pa", "m^3/Pa", 0.0, 0.0, 1e-9, "assumed", "chamber 1")), 0.0)
LAG_FLUID = _effect("hk_lag_fluid", {"sensor_fluid": lag_fluid},
                    (Parameter("tau_sensor_s", "s", 2e-3, 0.0, 1.0, "assumed", "transducer lag; 0 = off"),), 0.0,
                    states=(StateDecl("p_fluid_meas_pa", "Pa"),),
                    init_states=lambda ps: [ps.pa0_abs_pa() - ps["p_atm_pa"]])
DRIFT_GAS = _effect("hk_drift_gas", {"sensor_gas": drift_gas},
                    (Parameter("drift_pa_s", "Pa/s", 1e3, -1e6, 1e6, "assumed", "zero drift rate"),), 0.0,
                    states=(StateDecl("zero_gas_pa", "Pa"),), init_states=lambda ps: [0.0])
LAG_FORCE = _effect("hk_lag_force", {"sensor_force": lag_force},
                    (Parameter("tau_cell_s", "s", 2e-3, 0.0, 1.0, "assumed", "load-cell lag; 0 = off"),), 0.0,
                    states=(StateDecl("force_meas_n", "N"),),
                    init_states=lambda ps: [(ps.pa0_abs_pa() - ps["p_atm_pa"]) * ps["a1o_m2"]])
ALL = (YIELD, VISC, GAP, WALL, LAG_FLUID, DRIFT_GAS, LAG_FORCE)


@pytest.fixture(autouse=True)
def registered(monkeypatch):
    """The shipped effects plus this module's, for this test only (the registry is cached)."""
    registry = dict(effects_pkg.all_effects())
    registry.update({e.name: e for e in ALL})
    monkeypatch.setattr(effects_pkg, "all_effects", lambda: registry)
    return registry


def times(duration_s: float) -> np.ndarray:
    return np.arange(int(round(duration_s * FS_HZ)) + 1) / FS_HZ


def with_effect(name: str, base: ParameterSet = BASE, **values: float) -> ParameterSet:
    ps = base.with_effects([name])
    for k, v in values.items():
        ps.set(k, v)
    return ps


def simulate(ps: ParameterSet, t, x, xd, cur, **kw) -> Prediction:
    return StrutModel(ps, **kw).simulate(t, x, xd, cur)


def constant_velocity(v_m_s: float, duration_s: float, cur_a: float) -> tuple[np.ndarray, ...]:
    t = times(duration_s)
    return t, v_m_s * t, np.full_like(t, v_m_s), np.full_like(t, cur_a)


def mixed_excitation() -> tuple[np.ndarray, ...]:
    """Sinusoid a = 20 mm, 2 Hz about x = 20 mm; 0.5 A, then 2 A (test_effects' neutral case)."""
    t = times(0.6)
    w = 2 * math.pi * 2.0
    return t, 0.02 * (1 - np.cos(w * t)), 0.02 * w * np.sin(w * t), np.where(t < 0.25, 0.5, 2.0)


def max_diff(a: Prediction, b: Prediction) -> float:
    return max(float(np.max(np.abs(a.channel(c) - b.channel(c)))) for c in ("p_fluid", "p_gas", "force"))


def first_order_filter(t: np.ndarray, v: np.ndarray, tau: float, s0: float) -> np.ndarray:
    """d s / dt = (v - s) / tau, solved exactly for v linear between samples."""
    s = np.empty_like(v)
    s[0] = s0
    for i in range(v.size - 1):
        h = t[i + 1] - t[i]
        e = math.exp(-h / tau)
        s[i + 1] = v[i + 1] + (s[i] - v[i]) * e - (v[i + 1] - v[i]) * tau / h * (1.0 - e)
    return s


@pytest.fixture(scope="module")
def mixed_baseline() -> Prediction:
    return simulate(BASE, *mixed_excitation())


# ---------------------------------------------------------------------------------------------
# (a) neutral = baseline, every hook
# ---------------------------------------------------------------------------------------------

# each throwaway effect compiles its own kernels (10-20 s each on a fresh cache): make test checks
# neutrality for the sensor with a state under RK4, make test-full for all of them under both
@pytest.mark.parametrize("eff", [e if e is LAG_FLUID else pytest.param(e, marks=pytest.mark.full) for e in ALL],
                         ids=lambda e: e.name)
@pytest.mark.parametrize("method", ["rk4", pytest.param("ab2", marks=pytest.mark.full)])
def test_neutral_value_equals_baseline(eff: Effect, method: str, mixed_baseline: Prediction):
    exc = mixed_excitation()
    base = mixed_baseline if method == "rk4" else simulate(BASE, *exc, method=method)
    off = simulate(with_effect(eff.name, **{eff.strength: eff.neutral}), *exc, method=method)
    scale = max(float(np.max(np.abs(base.channel(c)))) for c in ("p_fluid", "p_gas", "force"))
    assert max_diff(off, base) < max(1e-6, 1e-12 * scale)
    on = simulate(with_effect(eff.name), *exc, method=method)
    assert max_diff(on, base) > 100.0


def test_baseline_source_has_none_of_the_new_hooks():
    """Without the hooks the kernel's hot path is the one before they existed: the module
    constants that switch the core's branches (numba prunes them) are off -- no private
    parameter copy, no compliance solve, no sensor -- and the yield stress is the baseline's."""
    for effects in ((), ("minor_loss",)):
        src = generate_source(effects, "mass")
        for off in ("COMPLIANT", "PRIVATE_P", "SENSOR_FLUID", "SENSOR_GAS", "SENSOR_FORCE"):
            assert f"\n{off} = False\n" in src, off
        assert "def tau_ss(cur, p):\n    return _ys.tau_ss(cur, p)\n" in src


# ---------------------------------------------------------------------------------------------
# (b) each hook, on, against its law
# ---------------------------------------------------------------------------------------------

def test_yield_stress_hook_raises_low_speed_dp_by_the_yield_pressure():
    """1 A, 10 mm/s compression (quasi_steady): a yield curve 1.5 x the baseline's raises the
    yield stress state to 1.5 tau_ss(1 A) and dP by Eq 6's change at the same flow, mostly the
    yield pressure's 2 (0.5 tau) la / h = 0.41 MPa."""
    t, x, xd, cur = constant_velocity(0.01, 0.4, 1.0)
    base = simulate(BASE, t, x, xd, cur)
    on = simulate(with_effect(YIELD.name, s_yield=1.5), t, x, xd, cur)
    tau1 = BASE.tau_ss_pa(1.0)
    assert on.tau_y_pa[-1] == pytest.approx(1.5 * tau1, rel=1e-12)
    assert on.tau_y_pa[0] == pytest.approx(1.5 * tau1, rel=1e-12)  # the initial state uses the hook too
    sel = t >= 0.3  # steady: the chambers have built up the yield pressure
    dp_on = (on.p_fluid_pa - on.p_gas_pa)[sel]
    dp_base = (base.p_fluid_pa - base.p_gas_pa)[sel]
    q = on.q_m3_s[sel]
    assert np.allclose(q, A2I * 0.01, rtol=0.02)
    expected = np.array([valve.dp_of_q(qq, 1.5 * tau1, MU, LA, LI, B, H) for qq in q])
    np.testing.assert_allclose(dp_on, expected, rtol=1e-6)
    rise = float(np.mean(dp_on - dp_base))
    assert rise == pytest.approx(2 * 0.5 * tau1 * LA / H, rel=0.1)


@pytest.mark.full
def test_viscosity_hook_barus_law_scales_the_newtonian_drop():
    """0 A, 0.2 m/s compression: the valve is Newtonian, dP = 12 mu(Pm) (la + li) Q / (b h^3), with
    the Barus viscosity mu0 exp(alpha (Pm - Patm)) at the gap's mean pressure Pm."""
    alpha = 5e-8
    t, x, xd, cur = constant_velocity(0.2, 0.03, 0.0)
    on = simulate(with_effect(VISC.name, alpha_visc_1_pa=alpha), t, x, xd, cur)
    base = simulate(BASE, t, x, xd, cur)
    sel = t >= 0.01
    pm = 0.5 * (on.p_fluid_pa + on.p_gas_pa)[sel]  # gauge = Pm - Patm
    mu = MU * np.exp(alpha * pm)
    expected = 12 * mu * (LA + LI) * on.q_m3_s[sel] / (B * H**3)
    np.testing.assert_allclose((on.p_fluid_pa - on.p_gas_pa)[sel], expected, rtol=1e-9)
    ratio = (on.p_fluid_pa - on.p_gas_pa)[sel] / (base.p_fluid_pa - base.p_gas_pa)[sel]
    assert float(np.mean(ratio)) > 1.04  # the viscosity is ~5 % higher at ~1 MPa mean pressure


@pytest.mark.full
def test_gap_hook_dilating_gap_lowers_the_newtonian_drop_by_h_cubed():
    """0 A, 0.2 m/s compression: with h = h0 (1 + c (Pm - Patm)) the Newtonian drop is
    12 mu (la + li) Q / (b h^3), every section at the effective gap."""
    c = 5e-8
    t, x, xd, cur = constant_velocity(0.2, 0.03, 0.0)
    on = simulate(with_effect(GAP.name, c_gap_1_pa=c), t, x, xd, cur)
    sel = t >= 0.01
    pm = 0.5 * (on.p_fluid_pa + on.p_gas_pa)[sel]
    h = H * (1.0 + c * pm)
    expected = 12 * MU * (LA + LI) * on.q_m3_s[sel] / (B * h**3)
    np.testing.assert_allclose((on.p_fluid_pa - on.p_gas_pa)[sel], expected, rtol=1e-9)
    assert float(np.max(h / H)) > 1.04


@pytest.mark.full
def test_gap_and_viscosity_reach_the_other_effects_and_leave_the_parameters_alone():
    """The effective gap is what minor loss's area b h sees (its drop falls as 1/h^2), and the
    parameter vector the caller holds keeps h0 (a second run gives the same outputs)."""
    t, x, xd, cur = constant_velocity(0.3, 0.03, 0.0)
    ps = BASE.with_effects(["minor_loss", GAP.name])
    ps.set("c_gap_1_pa", 5e-8)
    model = StrutModel(ps)
    first = model.simulate(t, x, xd, cur)
    assert model.p[P_H] == H and model.p[P_MU] == MU
    again = model.simulate(t, x, xd, cur)
    assert max_diff(first, again) == 0.0
    sel = t >= 0.01
    pm = 0.5 * (first.p_fluid_pa + first.p_gas_pa)[sel] + PATM
    h = H * (1.0 + 5e-8 * (pm - PATM))
    q = first.q_m3_s[sel]
    rho2 = V["rho0_kg_m3"] * np.exp((first.p_fluid_pa[sel]) / V["beta_pa"])
    expected = 12 * MU * (LA + LI) * q / (B * h**3) + ps["k_minor"] * rho2 * q * np.abs(q) / (2 * (B * h) ** 2)
    np.testing.assert_allclose((first.p_fluid_pa - first.p_gas_pa)[sel], expected, rtol=1e-8)


@pytest.mark.parametrize("chamber", [2, pytest.param(1, marks=pytest.mark.full)])
def test_compliance_hook_softens_a_closed_chamber(chamber: int):
    """2 A, compression by 0.2 mm at 10 mm/s: the plug holds (no flow), so each chamber keeps its
    fluid mass.  With a wall compliance c, chamber 2: m2 = rho(P2) (v20 - a2i x + c (P2 - Pa0));
    chamber 1: va + m1 / rho(P1) = vt1 + c (P1 - Pa0), P1 va^n = Pa0 va0^n.  c = v20 / beta on
    chamber 2 halves its stiffness."""
    t, x, xd, cur = constant_velocity(0.01, 0.02, 2.0)
    c = V["v20_m3"] / V["beta_pa"]
    values = {"c2_m3_pa": c, "c1_m3_pa": 0.0} if chamber == 2 else {"c2_m3_pa": 0.0, "c1_m3_pa": c}
    on = simulate(with_effect(WALL.name, **values), t, x, xd, cur)
    base = simulate(BASE, t, x, xd, cur)
    assert np.max(np.abs(on.q_m3_s)) == 0.0  # below the yield pressure
    beta, rho0, n = V["beta_pa"], V["rho0_kg_m3"], V["m_poly"]

    def rho(pa):
        return rho0 * math.exp((pa - PATM) / beta)

    got = (on.p_fluid_pa if chamber == 2 else on.p_gas_pa) + PATM
    for i in range(0, t.size, 20):
        xi = x[i]
        if chamber == 2:
            m2 = rho(PA0) * V["v20_m3"]
            want = brentq(lambda pa, xi=xi, m2=m2: rho(pa) * (V["v20_m3"] - A2I * xi + c * (pa - PA0)) - m2, 1e5, 1e8,
                          xtol=1e-9, rtol=1e-15)
        else:
            m1 = rho(PA0) * V["v10_m3"]
            vt1 = V["v10_m3"] + V["va0_m3"] + (A2I - A1O) * xi
            cg = PA0 * V["va0_m3"] ** n
            want = brentq(lambda pa, vt1=vt1, m1=m1, cg=cg: (cg / pa) ** (1 / n) + m1 / rho(pa) - vt1 - c * (pa - PA0),
                          1e5, 1e8, xtol=1e-9, rtol=1e-15)
        assert got[i] == pytest.approx(want, rel=1e-11, abs=1e-4), i
    if chamber == 2:
        rise_on = on.p_fluid_pa[-1] - on.p_fluid_pa[0]
        rise_base = base.p_fluid_pa[-1] - base.p_fluid_pa[0]
        assert rise_on / rise_base == pytest.approx(0.5, rel=0.01)


@pytest.mark.full
def test_compliance_hook_constant_density_form_and_a_start_away_from_zero():
    """The constant-density form adds c to v2 / beta (dP2/dt = a2i xdot / (v2 / beta + c): half
    the baseline's rate at c = v20 / beta), and a start at rest at x0 = 50 mm includes the walls'
    volumes in the equilibrium (the strut stays at rest: no transient)."""
    t, x, xd, cur = constant_velocity(0.01, 0.005, 2.0)
    ps = with_effect(WALL.name, c1_m3_pa=0.0)
    on = simulate(ps, t, x, xd, cur, form="constant_density")
    base = simulate(BASE, t, x, xd, cur, form="constant_density")
    rate_on = (on.p_fluid_pa[5] - on.p_fluid_pa[0]) / t[5]
    rate_base = (base.p_fluid_pa[5] - base.p_fluid_pa[0]) / t[5]
    assert rate_on / rate_base == pytest.approx(0.5, rel=0.01)
    ps2 = with_effect(WALL.name, c1_m3_pa=2e-13)
    t2 = times(0.01)
    rest = simulate(ps2, t2, np.full_like(t2, 0.05), np.zeros_like(t2), np.zeros_like(t2))
    for ch in ("p_fluid", "p_gas"):
        assert np.ptp(rest.channel(ch)) < 1e-3, ch
    assert rest.p_fluid_pa[0] > 1.2e6  # compressed: above the 0.75 MPa charge


def test_sensor_fluid_lag_delays_a_pressure_step_by_tau():
    """0 A, a velocity step to 0.1 m/s: the fluid pressure steps by ~0.19 MPa within the chamber
    pole (54 us at beta = 1.7 GPa).  A transducer lag tau = 5 ms reads 63 % (1 - 1/e) of the step
    at t = tau, and its reading is the first-order filter of the true pressure at every sample
    (the kernel integrates the sensor's state with the strut's)."""
    tau = 5e-3
    stiff = BASE.copy(beta_pa=1.7e9)
    t, x, xd, cur = constant_velocity(0.1, 0.03, 0.0)
    true = simulate(stiff, t, x, xd, cur)
    meas = simulate(with_effect(LAG_FLUID.name, stiff, tau_sensor_s=tau), t, x, xd, cur)
    np.testing.assert_array_equal(meas.p_gas_pa, true.p_gas_pa)      # the physics is untouched
    np.testing.assert_array_equal(meas.force_n, true.force_n)
    p0 = true.p_fluid_pa[0]
    step = float(true.p_fluid_pa[int(1e-3 * FS_HZ)] - p0)               # after ~20 chamber poles
    i_tau = int(round(tau * FS_HZ))
    assert (meas.p_fluid_pa[i_tau] - p0) / step == pytest.approx(1 - math.exp(-1), rel=0.02)
    want = first_order_filter(t, true.p_fluid_pa, tau, p0)
    assert np.max(np.abs(meas.p_fluid_pa - want)) < 2e-3 * step


@pytest.mark.full
def test_sensor_gas_drift_state_is_integrated_by_both_integrators():
    """A zero drifting at r = 2 kPa/s: p_gas reads the true value plus r t, exactly (a constant
    derivative), with RK4 and with AB2; the other channels are untouched."""
    r = 2e3
    t, x, xd, cur = mixed_excitation()
    for method in ("rk4", "ab2"):
        true = simulate(BASE, t, x, xd, cur, method=method)
        meas = simulate(with_effect(DRIFT_GAS.name, drift_pa_s=r), t, x, xd, cur, method=method)
        np.testing.assert_allclose(meas.p_gas_pa - true.p_gas_pa, r * t, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(meas.p_fluid_pa, true.p_fluid_pa)


@pytest.mark.full
def test_sensor_force_lag_filters_the_force_with_the_extra_forces():
    """A load cell with a 2 ms lag on a 2 Hz sinusoid with seal friction: the reading is the
    first-order filter of the true force (Eq 1 plus the friction), which the kernel now forms in
    every evaluation; the pressures are untouched."""
    tau = 2e-3
    t, x, xd, cur = mixed_excitation()
    true = simulate(BASE.with_effects(["seal_friction"]), t, x, xd, cur)
    ps = BASE.with_effects(["seal_friction", LAG_FORCE.name])
    ps.set("tau_cell_s", tau)
    meas = simulate(ps, t, x, xd, cur)
    np.testing.assert_array_equal(meas.p_fluid_pa, true.p_fluid_pa)
    want = first_order_filter(t, true.force_n, tau, float(true.force_n[0]))
    assert meas.force_n[0] == pytest.approx(true.force_n[0], rel=1e-12)   # initial state: at rest
    assert np.max(np.abs(meas.force_n - want)) < 1e-3 * np.ptp(true.force_n)
    assert np.max(np.abs(meas.force_n - true.force_n)) > 0.02 * np.ptp(true.force_n)


@pytest.mark.full
def test_sensor_chain_and_offsets_compose():
    """The offset hooks (sensor_offset) add to a sensor hook's reading."""
    t, x, xd, cur = mixed_excitation()
    lag = simulate(with_effect(LAG_FLUID.name), t, x, xd, cur)
    ps = BASE.with_effects([LAG_FLUID.name, "sensor_offset"])
    ps.set("offset_fluid_pa", 3e4)
    both = simulate(ps, t, x, xd, cur)
    np.testing.assert_allclose(both.p_fluid_pa, lag.p_fluid_pa + 3e4, rtol=0, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# declarations
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("eff", [YIELD, VISC, GAP], ids=lambda e: e.name)
def test_two_effects_with_one_exclusive_hook_are_refused(eff: Effect, registered):
    twin = dataclasses.replace(eff, name=eff.name + "_twin")
    registered[twin.name] = twin
    with pytest.raises(ConfigError, match="both replace"):
        check_compatible([eff.name, twin.name])
    check_compatible([eff.name, WALL.name, LAG_FLUID.name])  # additive / chained hooks combine


def test_states_need_a_hook_that_integrates_them():
    with pytest.raises(ValueError, match="states but no hook"):
        dataclasses.replace(YIELD, name="hk_bad", states=(StateDecl("s", "1"),))
