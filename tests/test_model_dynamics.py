"""Mass conservation vs the paper's drift, the yield-stress lag, stationary points."""

import numpy as np
import pytest

from mr_strut_model.excitation import constant_velocity, stationary
from mr_strut_model.params import load_parameter_set
from mr_strut_model.strut import StrutModel

FS = 10_000.0


def _sinusoid_100_cycles():
    t = np.arange(0, 200.0, 1 / FS)  # 100 cycles of 0.5 Hz
    w = 2 * np.pi * 0.5
    x = 0.030 - 0.025 * np.cos(w * t)
    xd = 0.025 * w * np.sin(w * t)
    return t, x, xd, np.full_like(t, 1.0)


@pytest.fixture(scope="module")
def hundred_cycles():
    ps = load_parameter_set("identified")
    t, x, xd, cur = _sinusoid_100_cycles()
    return {form: StrutModel(ps, form=form).simulate(t, x, xd, cur) for form in ("mass", "constant_density")}


def _cycle_means(p):
    return p.reshape(100, -1).mean(axis=1)


def test_mass_conserving_form_does_not_drift(hundred_cycles):
    pr = hundred_cycles["mass"]
    rel_mass = np.max(np.abs(pr.mass_kg - pr.mass_kg[0])) / pr.mass_kg[0]
    assert rel_mass < 1e-9
    means = _cycle_means(pr.p_gas_pa)
    # cycle 1 contains the start-up transient from rest; cycles 2..100 must not move
    assert np.ptp(means[1:]) < 100.0, f"cycle-mean gas pressure moved {np.ptp(means[1:]):.3g} Pa"


def test_constant_density_form_drifts_measurably(hundred_cycles):
    """The paper's Eqs 3-5 lose mass each pass through the valve (docs/model.md section 5)."""
    pr = hundred_cycles["constant_density"]
    means = _cycle_means(pr.p_gas_pa)
    drift_pa = means[-1] - means[1]
    mass_loss = (pr.mass_kg[-1] - pr.mass_kg[0]) / pr.mass_kg[0]
    # measured on this rig: about -0.2 MPa of cycle-mean gas pressure and -2 % of the fluid mass
    # over 100 cycles -- four orders of magnitude above the mass-conserving form's bound
    assert drift_pa < -50e3, f"drift {drift_pa:.3g} Pa"
    assert mass_loss < -1e-3, f"mass change {mass_loss:.3g}"


def test_yield_stress_lag_and_pressure_time_constant():
    """0.5 -> 1 A at 0.1 m/s: tau_y reaches 63 % in 1.8 ms (Eq 7); dP in about 2.5 ms (paper).

    Measured with the identified set: tau_y 1.85 ms (the step lands between samples and the
    current is interpolated over one 0.1 ms sample) and dP 2.6-2.7 ms, against the paper's 2.5 ms.
    """
    ps = load_parameter_set("identified")
    t_step = 0.26
    run = constant_velocity(0.1, 0.5, stroke_m=0.045, kind="current_step", current_step=(t_step, 1.0))
    pr = StrutModel(ps).simulate(run.time_s, run.displacement_m, run.velocity_m_s, run.current_a)
    k = int(np.searchsorted(run.time_s, t_step))
    t0 = run.time_s[k - 1] + 0.5 / FS  # the step is half-way through the interpolated sample

    def t63(sig, settle):
        a, b = sig[k - 1], sig[k + settle]
        thr = a + 0.632 * (b - a)
        j = k + int(np.argmax(sig[k:] >= thr))
        # linear interpolation between samples for the crossing
        frac = (thr - sig[j - 1]) / (sig[j] - sig[j - 1])
        return run.time_s[j - 1] + frac / FS - t0

    tau63 = t63(pr.tau_y_pa, 150)
    dp = pr.p_fluid_pa - pr.p_gas_pa
    # the gas spring keeps rising with the stroke: the dP step is measured against 10 ms later
    dp63 = t63(dp, 100)
    assert tau63 == pytest.approx(1.8e-3, abs=0.1e-3)
    assert 2.0e-3 < dp63 < 3.2e-3, f"dP 63 % at {dp63 * 1e3:.2f} ms"
    assert dp63 > tau63  # compressibility adds to the field lag


def _hold_ends(run):
    held = np.abs(run.velocity_m_s) == 0.0
    ends = np.nonzero(held[:-1] & ~held[1:])[0]  # last held sample before each move
    return np.append(ends, run.n - 1)


@pytest.mark.parametrize("spec", ["initial", "identified"])
def test_stationary_points_follow_isothermal_gas_law(spec):
    """Stationary holds with m = 1: P (va0 - a1o x) = const (Fig 11a).

    The relation assumes incompressible fluid.  With the initial set (beta = 1.7 GPa) it holds
    to 0.5 % over the whole stroke.  With the identified beta = 0.3 GPa the 160 cm^3 of fluid
    compresses by ~1 cm^3 at 2.5 MPa, which the gas takes up: the relation then drifts by ~2 %
    at 48 mm (and by 0.65 % at 48 mm even at 1.7 GPa, where the gas volume is down to 22 cm^3:
    the 0.5 % check covers the stroke up to 42 mm)
    at 48 mm, and the hold pressures instead match the compressible hand calculation
    P va = Pa0 va0 with va = v10 + v20 + va0 - a1o x - M / rho(P) to 0.05 %.
    """
    ps = load_parameter_set(spec).copy(m_poly=1.0)
    v = ps.values
    run = stationary()
    pr = StrutModel(ps).simulate(run.time_s, run.displacement_m, run.velocity_m_s, run.current_a)
    ends = _hold_ends(run)
    p_abs = pr.p_gas_pa[ends] + v["p_atm_pa"]
    x = run.displacement_m[ends]
    assert x.max() > 0.04 and len(ends) >= 8
    pv = p_abs * (v["va0_m3"] - v["a1o_m2"] * x)
    if spec == "initial":
        within = x <= 0.042
        assert within.sum() >= 7
        assert np.max(np.abs(pv[within] / pv[0] - 1.0)) < 0.005
    # compressible isothermal hand calculation, solved by bisection per point
    pa0 = ps.pa0_abs_pa()
    rho = lambda p: v["rho0_kg_m3"] * np.exp((p - v["p_atm_pa"]) / v["beta_pa"])  # noqa: E731
    mass = rho(pa0) * (v["v10_m3"] + v["v20_m3"])
    for xi, pi in zip(x, p_abs):
        lo, hi = 1e5, 1e8
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            va = v["v10_m3"] + v["v20_m3"] + v["va0_m3"] - v["a1o_m2"] * xi - mass / rho(mid)
            lo, hi = (mid, hi) if mid * va < pa0 * v["va0_m3"] else (lo, mid)
        assert pi == pytest.approx(mid, rel=5e-4)
