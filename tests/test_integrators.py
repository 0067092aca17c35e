"""The kernel's two integrators: RK4 (the default) and two-step Adams-Bashforth (``ab2``).

AB2 takes one right-hand-side evaluation per internal step where RK4 takes four, so it is the
fast choice at the same <= 25 us step (bench/bench_model.py measures both against LSODA).
These tests pin what makes it usable: it agrees with RK4 far below transducer noise, with and
without effects; it conserves the fluid mass as RK4 does; a run continued chunk by chunk is
the same run; and its step bound (half the fastest chamber pole) is what keeps it stable at
beta = 1.7 GPa.
"""

from __future__ import annotations

import numpy as np
import pytest

from mr_strut_model.excitation import paper_campaign
from mr_strut_model.params import ConfigError, load_parameter_set
from mr_strut_model.strut import Simulator, StrutModel, chamber_pole_s, half_pole_step_s

CHANNELS = ("p_fluid", "p_gas", "force")
# the reference bags' truth (src/mr_strut_hw/config/truth_reference.yaml): four effects at once
REFERENCE_EFFECTS = {"minor_loss": {"k_minor": 2.5}, "fluid_inertia": {"inertance_kg_m4": 1.03e6},
                     "gas_heat_transfer": {"tau_th_s": 0.7},
                     "seal_friction": {"f_coulomb_n": 100.0, "c_visc_n_s_m": 200.0}}


def nrmse(ref: np.ndarray, got: np.ndarray) -> float:
    return float(np.linalg.norm(got - ref) / max(np.linalg.norm(ref - ref.mean()), 1e-9))


def worst_nrmse(ps, runs) -> float:
    a, b = StrutModel(ps), StrutModel(ps, method="ab2")
    worst = 0.0
    for r in runs:
        pa = a.simulate(r.time_s, r.displacement_m, r.velocity_m_s, r.current_a)
        pb = b.simulate(r.time_s, r.displacement_m, r.velocity_m_s, r.current_a)
        worst = max(worst, *(nrmse(pa.channel(c), pb.channel(c)) for c in CHANNELS))
    return worst


@pytest.mark.parametrize("spec, bound", [("identified", 1e-4), ("initial", 1e-3)])
def test_ab2_agrees_with_rk4_on_the_paper_campaign(spec: str, bound: float):
    """Every test of the campaign, every channel: measured 3.4e-5 (identified, beta 0.3 GPa) and
    4.1e-4 (initial, 1.7 GPa: the fast pole at 38 us is what AB2 resolves least well)."""
    assert worst_nrmse(load_parameter_set(spec), paper_campaign()) < bound


@pytest.mark.full  # regenerates / integrates the whole reference campaign
def test_ab2_agrees_with_rk4_with_the_reference_effects():
    """Minor loss, fluid inertia, gas heat transfer and seal friction together, on the tests that
    show them: below 1e-4 of each channel's spread.  (Fluid inertia's flow lives at half steps
    and is held over a step; extrapolating its mass flow with the rest of AB2's derivative made
    the scheme first order: 3e-3 on the 3 Hz half-sine.)"""
    ps = load_parameter_set("identified", effects=list(REFERENCE_EFFECTS))
    for values in REFERENCE_EFFECTS.values():
        for k, v in values.items():
            ps.set(k, v)
    runs = [r for r in paper_campaign() if r.name.startswith(("half_sine", "step_velocity", "current_step",
                                                              "sinusoid_a25mm_f1"))]
    assert len(runs) == 7
    assert worst_nrmse(ps, runs) < 1e-4


def test_ab2_conserves_mass_over_100_cycles():
    """Mass conservation for AB2 (a linear method keeps the linear invariant m1 + m2)."""
    t = np.arange(0, 200.0, 1e-4)
    w = 2 * np.pi * 0.5
    x, xd = 0.030 - 0.025 * np.cos(w * t), 0.025 * w * np.sin(w * t)
    pr = StrutModel(load_parameter_set("identified"), method="ab2").simulate(t, x, xd, np.full_like(t, 1.0))
    assert np.max(np.abs(pr.mass_kg - pr.mass_kg[0])) / pr.mass_kg[0] < 1e-9
    means = pr.p_gas_pa.reshape(100, -1).mean(axis=1)
    assert np.ptp(means[1:]) < 100.0


def test_ab2_chunked_simulator_equals_one_simulate_call():
    """The previous step's derivative is carried in the state: chunks give the long run."""
    ps = load_parameter_set("identified", effects=["fluid_inertia"])
    ps.set("inertance_kg_m4", 1.03e6)
    run = next(r for r in paper_campaign() if r.name == "half_sine_a25mm_f3_i1")
    t, x, xd, cur = run.time_s, run.displacement_m, run.velocity_m_s, run.current_a
    model = StrutModel(ps, method="ab2")
    whole = model.simulate(t, x, xd, cur)
    sim = Simulator(model, float(x[0]), float(cur[0]), float(t[0]), float(xd[0]))
    parts, i = [], 1
    for n in (1, 2, 997, 50, 1000, 7):
        parts.append(sim.step(t[i:i + n], x[i:i + n], xd[i:i + n], cur[i:i + n]))
        i += n
    parts.append(sim.step(t[i:], x[i:], xd[i:], cur[i:]))
    for c in CHANNELS:
        got = np.concatenate([p.channel(c) for p in parts])
        ref = whole.channel(c)[1:]
        assert np.max(np.abs(got - ref)) <= 1e-9 * np.max(np.abs(ref)), c


def test_ab2_step_bound_is_what_keeps_it_stable_at_1_7_gpa():
    """At beta = 1.7 GPa the fastest pole is ~38 us at full stroke: the bound (half of it) gives
    6 steps per 100 us sample, not 4, and the result agrees with RK4.  At one step per sample
    (h lambda ~ -2 at this run's 45 mm) RK4 is still stable (its limit is -2.79) but AB2 (-1)
    blows up: the bound is what keeps AB2 usable."""
    ps = load_parameter_set("initial")
    tau_c = chamber_pole_s(ps)
    assert 30e-6 < tau_c < 45e-6
    model = StrutModel(ps, method="ab2")
    assert model.max_step_s == pytest.approx(half_pole_step_s(ps)) and model.max_step_s <= 0.5 * tau_c
    run = next(r for r in paper_campaign() if r.name == "quasi_steady_v0.4_i0")
    args = (run.time_s, run.displacement_m, run.velocity_m_s, run.current_a)
    assert model.n_sub(run.time_s) == 6
    ref = StrutModel(ps).simulate(*args)
    assert nrmse(ref.p_fluid_pa, model.simulate(*args).p_fluid_pa) < 1e-3
    rk4_long = StrutModel(ps, max_step_s=100e-6).simulate(*args)
    assert nrmse(ref.p_fluid_pa, rk4_long.p_fluid_pa) < 1e-2
    model.max_step_s = 100e-6  # past AB2's limit
    with np.errstate(all="ignore"):
        bad = model.simulate(*args).p_fluid_pa
    assert not np.all(np.isfinite(bad)) or nrmse(ref.p_fluid_pa, bad) > 1.0


def test_unknown_integrator_and_unsupported_combination_are_config_errors():
    with pytest.raises(ConfigError, match="unknown integrator 'euler'; use one of rk4, ab2"):
        StrutModel(load_parameter_set("identified"), method="euler")
    ps = load_parameter_set("identified", effects=["fluid_inertia"])
    with pytest.raises(ConfigError, match="'ab2' does not take fluid_inertia in the constant-density form"):
        StrutModel(ps, form="constant_density", method="ab2")
