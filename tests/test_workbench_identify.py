"""Identification: the paper's staged identification plus the output-error refinement.

The campaign is the paper's (docs/model.md section 3) with fewer quasi-steady speeds, simulated by
StrutModel with the baseline parameters moved 10-20 % from ``identified`` (the twin's truth),
plus white sensor noise (5 kPa on each pressure, 10 N on force).  Stated tolerances
(relative error of the refined estimate against the truth):

    mu 2 %, tau_y(1 A) 2 %, beta 3 %, va0 1 %, m 1 %, tau_m 10 %

and for the staged (paper-style) estimates before the refinement: 3 %, 3 %, 5 %, 2 %, 2 %, 15 %.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mr_strut_model.excitation import paper_campaign
from mr_strut_model.params import load_parameter_set
from mr_strut_model.workbench import identify as identify_stages
from mr_strut_model.workbench import metrics
from mr_strut_model.workbench.identify import identify, plateau_window, simulate_runs

MOVED = {"mu_pa_s": 0.14 * 1.15, "tau_y_1a_pa": 43e3 * 0.85, "beta_pa": 0.3e9 * 1.2, "va0_m3": 66e-6 * 0.88,
         "m_poly": 1.33 * 1.1, "tau_m_s": 1.8e-3 * 1.2}
TOL = {"mu_pa_s": 0.02, "tau_y_1a_pa": 0.02, "beta_pa": 0.03, "va0_m3": 0.01, "m_poly": 0.01, "tau_m_s": 0.10}
TOL_STAGED = {"mu_pa_s": 0.03, "tau_y_1a_pa": 0.03, "beta_pa": 0.05, "va0_m3": 0.02, "m_poly": 0.02,
              "tau_m_s": 0.15}
SPEEDS = (0.01, 0.1, 0.4)


def measured_campaign(truth, seed: int = 3, noise: bool = True, kinds: tuple[str, ...] | None = None,
                      speeds: tuple[float, ...] = SPEEDS):
    runs = paper_campaign(qs_speeds=speeds)
    if kinds is not None:
        runs = [r for r in runs if r.kind in kinds]
    preds = simulate_runs(truth, runs)
    rng = np.random.default_rng(seed)
    for r in runs:
        p = preds[r.name]
        r.p_fluid_pa = p.p_fluid_pa + (rng.normal(0.0, 5e3, r.n) if noise else 0.0)
        r.p_gas_pa = p.p_gas_pa + (rng.normal(0.0, 5e3, r.n) if noise else 0.0)
        r.force_n = p.force_n + (rng.normal(0.0, 10.0, r.n) if noise else 0.0)
    return runs


@pytest.fixture(scope="module")
def truth():
    return load_parameter_set("identified", overrides=MOVED)


@pytest.fixture(scope="module")
def campaign(truth):
    return measured_campaign(truth)


@pytest.fixture(scope="module")
def result(campaign):
    return identify(campaign, load_parameter_set("initial"), progress=False)


def rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


def test_refined_estimates_recover_the_truth(result, truth):
    errs = {n: rel(result.params[n], truth[n]) for n in TOL}
    bad = {n: e for n, e in errs.items() if e > TOL[n]}
    assert not bad, f"relative errors over tolerance: {bad} (all: {errs})"
    assert "i_sat_a" in result.free and rel(result.params["i_sat_a"], truth["i_sat_a"]) < 0.05


def test_staged_estimates_recover_the_truth(result, truth):
    staged = result.stages["staged"]
    errs = {n: rel(staged[n], truth[n]) for n in TOL_STAGED}
    bad = {n: e for n, e in errs.items() if e > TOL_STAGED[n]}
    assert not bad, f"staged estimates over tolerance: {bad}"
    # tau_y at each test current against the truth's tau_ss(I)
    for cur, tau in result.stages["quasi_steady"]["tau_y_by_current"].items():
        assert rel(tau, truth.tau_ss_pa(cur)) < 0.03, (cur, tau)


def test_standard_errors_are_finite_and_cover_the_truth(result, truth):
    for n in TOL:
        se = result.stderr[n]
        assert math.isfinite(se) and se > 0, (n, se)
        lo, hi = result.intervals[n]
        assert lo < result.params[n] < hi
    # |error| within 4 standard errors (a 99.99 % band) for every base parameter; the
    # refinement's residual here is sensor noise plus the 100 us fit step's ~1e-4 model error
    z = {n: abs(result.params[n] - truth[n]) / result.stderr[n] for n in TOL}
    assert max(z.values()) < 4.0, z


def test_the_papers_story_initial_underpredicts_and_identification_moves_toward_truth(campaign, result, truth):
    initial = load_parameter_set("initial")
    preds = simulate_runs(initial, [r for r in campaign if r.kind == "quasi_steady"])
    for r in campaign:
        if r.kind != "quasi_steady":
            continue
        a, b, _ = plateau_window(r)
        sl = slice((a + b) // 2, b)
        meas = np.mean(r.p_fluid_pa[sl] - r.p_gas_pa[sl])
        model = np.mean(preds[r.name].p_fluid_pa[sl] - preds[r.name].p_gas_pa[sl])
        assert model < meas, f"{r.name}: initial parameters give dP {model:.4g} >= measured {meas:.4g} (Fig 8)"
    for n in ("mu_pa_s", "tau_y_1a_pa", "beta_pa", "va0_m3", "m_poly"):
        assert abs(result.params[n] - truth[n]) < 0.2 * abs(initial[n] - truth[n]), n


def test_fit_percent_is_100_on_noise_free_self_data(truth):
    runs = measured_campaign(truth, noise=False, kinds=("quasi_steady", "half_sine", "current_step"), speeds=(0.1,))
    preds = simulate_runs(truth, runs)
    for r in runs:
        m = metrics.run_metrics(r, preds[r.name])
        assert set(m["fit_percent"]) == {"p_fluid", "p_gas", "force"}
        for ch, f in m["fit_percent"].items():
            assert f > 99.999, (r.name, ch, f)
    assert metrics.nrmse(np.array([1.0, 2.0, 3.0]), np.array([2.0, 2.0, 2.0])) == pytest.approx(1.0)
    assert metrics.fit_percent(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 3.0])) == 100.0


def test_campaign_without_step_tests_says_beta_cannot_come_from_steps_and_carries_on(truth):
    runs = measured_campaign(truth, kinds=("stationary", "quasi_steady", "sinusoid"), speeds=(0.03, 0.1, 0.4))
    res = identify(runs, load_parameter_set("initial"), progress=False, refine_fit=False)
    notes = " | ".join(res.notes)
    assert "beta_pa: cannot be identified from step tests" in notes
    assert "tau_m_s: cannot be identified" in notes and "current_step" in notes
    # tau_m keeps its start value; the rest is still identified (beta from the locked-plug rise
    # at the start of the strokes instead)
    assert res.params["tau_m_s"] == load_parameter_set("initial")["tau_m_s"]
    assert rel(res.params["beta_pa"], truth["beta_pa"]) < 0.10
    for n in ("mu_pa_s", "tau_y_1a_pa", "va0_m3", "m_poly"):
        assert rel(res.params[n], truth[n]) < TOL_STAGED[n], n


def test_campaign_with_nothing_for_beta_keeps_the_start_value(truth):
    runs = measured_campaign(truth, kinds=("stationary", "sinusoid"))
    start = load_parameter_set("initial")
    res = identify(runs, start, progress=False, refine_fit=False)
    notes = " | ".join(res.notes)
    assert "beta_pa: cannot be identified from step tests" in notes and "start value kept" in notes
    assert "mu_pa_s, tau_y_1a_pa, i_sat_a: cannot be identified" in notes
    assert res.params["beta_pa"] == start["beta_pa"] and res.params["mu_pa_s"] == start["mu_pa_s"]
    assert "beta_pa" not in res.free


def test_rig_like_data_noisy_lvdt_and_adiabatic_holds(truth):
    """Data as the sim twin records them: 5 um LVDT noise quantised to 16 bits over 70 mm, an
    exact velocity channel, and stationary holds that stay adiabatic (no heat transfer in the
    truth).  The holds' curvature shows they are not isothermal, va0 and m still come back, and
    the model driven by the noisy displacement still fits (the inputs are made consistent)."""
    runs = paper_campaign(qs_speeds=(0.1,), qs_currents=(0.0, 1.0))
    runs = [r for r in runs if r.kind in ("stationary", "quasi_steady", "sinusoid", "step_velocity")]
    preds = simulate_runs(truth, runs)
    rng = np.random.default_rng(9)
    lsb = 0.07 / 2**16
    for r in runs:
        p = preds[r.name]
        r.displacement_m = np.round((r.displacement_m + rng.normal(0.0, 5e-6, r.n)) / lsb) * lsb
        r.p_fluid_pa = p.p_fluid_pa + rng.normal(0.0, 2e3, r.n)
        r.p_gas_pa = p.p_gas_pa + rng.normal(0.0, 1e3, r.n)
        r.force_n = p.force_n + rng.normal(0.0, 10.0, r.n)
    res = identify(runs, load_parameter_set("initial"), progress=False, refine_fit=False)
    st = res.stages["stationary"]
    assert st["isothermal"] is False and abs(st["n_stationary"] - truth["m_poly"]) < 0.02
    assert any("not isothermal" in n for n in res.notes)
    assert rel(res.params["va0_m3"], truth["va0_m3"]) < 0.01
    assert rel(res.params["m_poly"], truth["m_poly"]) < 0.01
    # the holds do not relax (no heat exchange in the truth): the gas law stays polytropic
    assert res.stages["gas_relaxation"]["relaxes"] is False
    assert "gas_heat_transfer" not in res.params.effects
    fitted = simulate_runs(res.params, runs)
    for r in runs:
        f = metrics.run_metrics(r, fitted[r.name])["fit_percent"]
        assert f["p_gas"] > 99.0 and f["p_fluid"] > 98.5, (r.name, f)


@pytest.mark.parametrize("k_minor", [1.0, 2.5])
def test_quadratic_dp_growth_is_separated_from_mu_and_reported(k_minor):
    """A hidden minor loss (docs/effects.md): the dP-v fit's velocity-squared nuisance term
    keeps mu and tau_y(1 A) at the truth (within 3 %), reports the minor-loss equivalent K (within
    20 %), and the baseline refinement holds them instead of trading them against the effect."""
    truth = load_parameter_set("identified", effects=["minor_loss"], overrides={**MOVED, "k_minor": k_minor})
    runs = measured_campaign(truth, kinds=("quasi_steady",), speeds=(0.01, 0.03, 0.1, 0.2, 0.4), seed=int(k_minor))
    res = identify(runs, load_parameter_set("initial"), progress=False, refine_fit=False)
    qs = res.stages["quasi_steady"]
    assert rel(qs["k_minor_equivalent"], k_minor) < 0.2, qs["k_minor_equivalent"]
    assert rel(res.params["mu_pa_s"], truth["mu_pa_s"]) < 0.03
    assert rel(res.params["tau_y_1a_pa"], truth["tau_y_1a_pa"]) < 0.03
    assert any("faster than linearly" in n for n in res.notes)
    assert set(res.stages["held"]) == {"mu_pa_s", "tau_y_1a_pa", "i_sat_a"}
    assert math.isfinite(qs["stderr"]["mu_pa_s"]) and qs["stderr"]["mu_pa_s"] > 0


def test_the_linearisation_reproduces_the_fit_and_clean_inputs_need_no_correction(campaign, result):
    """input_noise refits by one Gauss-Newton step from the optimum: on the fitted campaign itself
    that step stays within a standard error (the fit stops after its evaluation budget, short of the
    exact optimum: input_noise measures its shifts from that same step on the unperturbed campaign);
    with inputs clean to round-off (this campaign's) there is nothing to correct."""
    from mr_strut_model.workbench.input_noise import simex

    lin = result.linearisation
    assert lin is not None and lin.free == result.free
    again = lin.shifted([campaign])[0]
    for j, n in enumerate(lin.free):
        assert abs(again[j] - result.params[n]) < result.stderr[n], n
    assert simex(campaign, result) is None


@pytest.fixture
def lagged_transducer():
    """The example plug-in transducer_lag (a first-order lag on the p_fluid reading), forgotten after."""
    from mr_strut_model.effects import all_effects
    from mr_strut_model.plugins import load_from, unload

    before = set(all_effects())
    load_from([Path(__file__).resolve().parents[1] / "examples" / "effects" / "transducer_lag.py"])
    yield "transducer_lag"
    unload([n for n in all_effects() if n not in before])


@pytest.mark.parametrize("lag_s", [0.0, 1e-3])
def test_beta_from_the_step_tests_is_read_through_a_transducer_lag(truth, lagged_transducer, lag_s):
    """Rig-like step tests (5 um LVDT noise, a velocity channel, 2 kPa on the pressures) whose fluid
    pressure is read through a first-order lag: the rise's slope still gives beta, and the lag is
    found and noted; without a lag none is noted."""
    runs = [r for r in paper_campaign() if r.kind == "step_velocity"]
    sensed = truth.with_effects([lagged_transducer]).copy(tau_pt_s=lag_s)
    preds = simulate_runs(sensed, runs)
    rng = np.random.default_rng(5)
    for r in runs:
        r.displacement_m = r.displacement_m + rng.normal(0.0, 5e-6, r.n)
        r.p_fluid_pa = preds[r.name].p_fluid_pa + rng.normal(0.0, 2e3, r.n)
        r.p_gas_pa = preds[r.name].p_gas_pa + rng.normal(0.0, 1e3, r.n)
    notes: list[str] = []
    st = identify_stages.stage_step_velocity(runs, truth, notes)
    assert rel(st["beta_pa"], truth["beta_pa"]) < 0.03, st
    lagging = [n for n in notes if "trails the sealed chamber" in n]
    if lag_s > 0:
        assert st["lag_s"] == pytest.approx(lag_s, rel=0.10) and lagging, (st, notes)
    else:
        assert st["lag_s"] < 1e-4 and not lagging, (st, notes)


@pytest.mark.parametrize("q", [0.5, 0.74, 1.0, 2.0])
def test_the_input_noise_extrapolant_finds_a_power_law_bias(q):
    """SIMEX's extrapolant a + c (1 + lambda)^q: from refits at the lambdas input_noise uses, with
    their scatter, the bias c at the data is found within its stated error, whatever q, and told
    from none; with no trend in lambda the bias is nil within its error."""
    from mr_strut_model.workbench.input_noise import LAMBDAS, REPLICATES, extrapolate

    rng = np.random.default_rng(int(q * 100))
    lam = np.array([0.0] + [v for v in LAMBDAS for _ in range(REPLICATES)])
    a, c, scatter = 1.0, -0.2, 0.004
    theta = a + c * (1.0 + lam) ** q + rng.normal(0.0, scatter, lam.size)
    bias, se, q_hat = extrapolate(lam, theta)
    assert abs(bias - c) < 3.0 * se and se < 0.75 * abs(c), (bias, se, q_hat)  # found, and resolved
    flat, se0, _ = extrapolate(lam, a + rng.normal(0.0, scatter, lam.size))
    assert abs(flat) < 3.0 * se0 and se0 < 0.1, (flat, se0)
