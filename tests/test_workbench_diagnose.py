"""Diagnose finds hidden effects on sim-twin campaigns.

Every campaign is the compact paper campaign (demo.compact_campaign, ~21 s at 10 kHz) simulated
by the model kernel with the hidden effect(s) enabled and the baseline parameters moved 10-20 %
from `identified` (demo.TRUTH_SHIFT), plus seeded white transducer noise; the diagnosis starts
from `identified`.  Seeds and magnitudes vary between the cases.

The full nine-effect sweep is expensive (about a minute per effect on 2 cores); `make test` runs
a representative subset and the rest runs with MR_STRUT_FULL_SWEEP=1.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mr_strut_model.effects import all_effects, get_effect
from mr_strut_model.params import load_parameter_set
from mr_strut_model.workbench import demo
from mr_strut_model.workbench import diagnose as D
from mr_strut_model.workbench import sensitivity as S

# the nine hidden cases on the compact campaign run in make test-full; make test finds a hidden minor
# loss on a smaller campaign (tests/test_one_number.py)
DEFAULT_EFFECTS: tuple[str, ...] = ()

# (magnitude overrides, noise seed, parameter identifiable on the compact campaign)
CASES = {
    "minor_loss": ({"k_minor": 2.0}, 11, True),
    "herschel_bulkley": ({"n_hb": 1.35}, 12, True),
    "fluid_inertia": ({"inertance_kg_m4": 1.2e6}, 13, True),
    "entrained_air": ({"phi_air": 0.02}, 14, True),
    "gas_heat_transfer": ({"tau_th_s": 1.5}, 15, True),
    "bypass_leakage": ({"g_leak_m3_s_pa": 4.0e-11}, 16, True),
    "seal_friction": ({"f_coulomb_n": 250.0}, 17, True),
    "cavitation": ({"p_vap_pa": 3.0e3}, 18, False),
    "sensor_offset": ({"offset_fluid_pa": 40.0e3}, 19, True),
}

_CAMPAIGN: list = []


def campaign():
    if not _CAMPAIGN:
        _CAMPAIGN.extend(demo.compact_campaign())
    return _CAMPAIGN


def measured(hidden, magnitudes=None, seed=0, runs=None):
    truth = demo.truth_parameters(hidden, magnitudes=magnitudes)
    return truth, demo.synthesize(truth, runs or campaign(), seed=seed)


def candidate(res, name):
    return next(c for c in res["candidates"] if c["effect"] == name)


# -- statistics units (cheap) -------------------------------------------------------------------------
def test_hac_fast_equals_direct():
    rng = np.random.default_rng(3)
    u = rng.normal(size=(900, 2))
    sl = [slice(0, 400), slice(400, 900)]
    assert np.allclose(D.hac_cov(u, sl, 7), D.hac_cov_fast(u, sl, 7), rtol=1e-9, atol=1e-9)


def test_score_test_size_with_autocorrelated_residuals():
    """Under the null, with AR(1) residuals (phi = 0.95), the HAC score test keeps its level.

    A naive (white) variance rejects far too often here; this is why the diagnosis uses HAC.
    """
    rng = np.random.default_rng(4)
    n, reps = 3000, 200
    rej_hac = rej_naive = 0
    t = np.arange(n)
    x = np.column_stack([np.ones(n), np.sin(t / 150.0)])
    z = np.cos(t / 90.0)[:, None]
    sl = [slice(0, n)]
    for _ in range(reps):
        e = np.empty(n)
        e[0] = rng.normal()
        w = rng.normal(size=n)
        for i in range(1, n):
            e[i] = 0.95 * e[i - 1] + w[i]
        lag, _tau = D.residual_lag(e, sl)
        rej_hac += D.score_test(e, x, z, sl, lag, False).p_value < 0.05
        rej_naive += D.score_test(e, x, z, sl, 0, False).p_value < 0.05
    assert rej_hac / reps < 0.15
    assert rej_naive / reps > 0.4


# -- hidden effects -------------------------------------------------------------------------------------------
@pytest.mark.full  # a whole diagnosis of the demo-sized campaign; make test keeps the small null below
def test_null_campaign_via_cli_gives_empty_missing(tmp_path):
    """Nothing hidden, written as another lab's DAQ would: the documented columns only (no
    velocity), neutral file names, 5 um of LVDT noise on the displacement.  The verdict is 'none'
    and no candidate comes near it (score-test p > 1e-6: fed the raw noisy displacement, the
    model's predicted pressure carried ~15 kPa of input noise and a bias, and minor_loss and
    seal_friction scored p ~ 1e-24 and 1e-31 here); the JSON has exactly the keys of docs/formats.md."""
    from mr_strut_model.cli import main
    from mr_strut_model.io_csv import write_columns

    _truth, runs = measured([], seed=21)
    d = tmp_path / "null"
    d.mkdir()
    rng = np.random.default_rng(21)
    for j, r in enumerate(runs):
        write_columns(d / f"run_{j:02d}.csv", {
            "time_s": r.time_s, "displacement_m": r.displacement_m + rng.normal(0.0, 5e-6, r.n),
            "current_a": r.current_a, "p_fluid_pa": r.p_fluid_pa, "p_gas_pa": r.p_gas_pa, "force_n": r.force_n})
    out = tmp_path / "diag.json"
    assert main(["diagnose", str(d), "--json", str(out), "--quiet"]) == 0
    res = json.loads(out.read_text())
    assert res["verdict"]["missing"] == []
    assert min(c["p_value"] for c in res["candidates"]) > 1e-6, [(c["effect"], c["p_value"]) for c in res["candidates"]]
    assert set(res["verdict"]) == {"missing", "ambiguous", "unexplained", "likely_proxies", "clues", "troubles",
                                   "baseline_reliable"}
    assert res["verdict"]["baseline_reliable"] is (not res["verdict"]["troubles"])
    assert res["verdict"]["unexplained"] == []
    assert {c["effect"] for c in res["candidates"]} == set(all_effects())
    for c in res["candidates"]:
        assert {"effect", "significant", "nrmse_before", "nrmse_after", "parameters", "p_value",
                "delta_bic", "heldout_nrmse_before", "heldout_nrmse_after", "score_stat"} <= set(c)
        assert set(c["nrmse_before"]) == {"p_fluid", "p_gas", "force"}
        assert c["significant"] is False


def test_an_effect_the_data_cannot_show_is_reported_untestable(tmp_path, capsys):
    """Without a force channel seal friction (force only) cannot be told absent: its candidate
    says testable False and why, the printout says so, and the rest is diagnosed as usual."""
    from mr_strut_model.cli import main
    from mr_strut_model.io_csv import write_columns

    keep = ("quasi_steady_v0.1_i0", "quasi_steady_v0.1_i1", "quasi_steady_v0.4_i0")
    runs = [r for r in campaign() if r.name in keep]
    assert len(runs) == 3
    _truth, runs = measured([], seed=23, runs=runs)
    for j, r in enumerate(runs):
        write_columns(tmp_path / f"run_{j}.csv", {
            "time_s": r.time_s, "displacement_m": r.displacement_m, "current_a": r.current_a,
            "p_fluid_pa": r.p_fluid_pa, "p_gas_pa": r.p_gas_pa})
    out = tmp_path / "diag.json"
    assert main(["diagnose", str(tmp_path), "--json", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    res = json.loads(out.read_text())
    assert res["verdict"]["missing"] == []
    assert set(res["verdict"]) == {"missing", "ambiguous", "unexplained", "likely_proxies", "clues", "troubles",
                                   "baseline_reliable"}
    sf = candidate(res, "seal_friction")
    assert sf["testable"] is False and "needs force_n in every run" in sf["untestable_reason"]
    assert res["untestable"] == [{"effect": "seal_friction", "reason": sf["untestable_reason"]}]
    assert all(c["testable"] for c in res["candidates"] if c["effect"] != "seal_friction")
    assert "untestable: seal_friction: shows only in force" in text
    assert any(line.startswith("seal_friction") and " n/a " in line for line in text.splitlines())


def test_bad_path_exit_2(tmp_path, capsys):
    from mr_strut_model.cli import main

    assert main(["diagnose", str(tmp_path / "nothing_here"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nothing_here" in err[0]


def _check_hidden(effect, res, truth, identifiable):
    eff = get_effect(effect)
    assert res["verdict"]["missing"], f"{effect}: nothing found"
    assert res["verdict"]["missing"][0] == effect, res["verdict"]
    c = candidate(res, effect)
    assert c["significant"]
    # the channel it affects most: NRMSE at least halved there
    ch = max(eff.channels, key=lambda k: (c["nrmse_before"][k] or 0) / max(c["nrmse_after"][k] or 1e-12, 1e-12))
    assert c["nrmse_after"][ch] <= 0.5 * c["nrmse_before"][ch], (ch, c)
    # once the hidden effect is in, nothing is left above the noise (no false alarm, no clue)
    assert res["verdict"]["unexplained"] == [], res["verdict"]["unexplained"]
    assert res["verdict"]["clues"] == []
    if identifiable:
        got, want = c["parameters"][eff.strength], truth.values[eff.strength]
        if effect == "herschel_bulkley":  # the index: relative to its neutral value n = 1
            got, want = got - 1.0, want - 1.0
        assert abs(got - want) <= 0.2 * abs(want), (eff.strength, got, want)


@pytest.mark.parametrize("effect", [e if e in DEFAULT_EFFECTS else pytest.param(e, marks=pytest.mark.full)
                                    for e in sorted(CASES)])
def test_hidden_effect_found_first(effect):
    mags, seed, identifiable = CASES[effect]
    truth, runs = measured([effect], {effect: mags}, seed=seed)
    res = D.diagnose(runs, load_parameter_set("identified"))
    _check_hidden(effect, res, truth, identifiable)


@pytest.mark.full
def test_two_hidden_effects_both_found():
    hidden = ["minor_loss", "seal_friction"]
    truth, runs = measured(hidden, {"minor_loss": {"k_minor": 2.5}, "seal_friction": {"f_coulomb_n": 200.0}},
                           seed=31)
    # two rounds: the question is whether both are found first (a third round would only compile
    # and fit seven more three-effect kernels)
    res = D.diagnose(runs, load_parameter_set("identified"), max_effects=2)
    assert set(res["verdict"]["missing"][:2]) == set(hidden), res["verdict"]
    assert math.isclose(res["final_parameters"]["k_minor"], 2.5, rel_tol=0.2)


@pytest.mark.full
def test_ambiguity_reported_and_resolved_by_the_suggested_experiment():
    """One 0 A stroke at one velocity (noisy transducers, 20 kPa): a minor loss and shear thickening
    both explain the extra pressure drop, so the verdict names them as an ambiguous group with the
    separating experiment; adding that experiment (strokes at several currents at the same
    velocities) resolves it in favour of the hidden minor loss."""
    full = {r.name: r for r in campaign()}
    base = [full["stationary"], full["quasi_steady_v0.2_i0"]]
    truth = demo.truth_parameters(["minor_loss"], {"minor_loss": {"k_minor": 2.5}})
    pair = ["minor_loss", "herschel_bulkley"]
    runs = demo.synthesize(truth, base, seed=41, noise_p_pa=20e3, noise_f_n=50.0)
    res = D.diagnose(runs, load_parameter_set("identified"), effects=pair)
    groups = [set(g["effects"]) for g in res["verdict"]["ambiguous"]]
    assert set(pair) in groups, res["verdict"]
    text = next(g["separating_test"] for g in res["verdict"]["ambiguous"] if set(g["effects"]) == set(pair))
    assert "several currents" in text and "same velocities" in text
    extra = [full[f"quasi_steady_v{v:g}_i{i:g}"] for i in (0.0, 1.0, 2.0) for v in (0.1, 0.2, 0.4)
             if f"quasi_steady_v{v:g}_i{i:g}" != "quasi_steady_v0.2_i0"]
    runs2 = demo.synthesize(truth, base + extra, seed=41, noise_p_pa=20e3, noise_f_n=50.0)
    res2 = D.diagnose(runs2, load_parameter_set("identified"), effects=pair)
    assert res2["verdict"]["missing"][:1] == ["minor_loss"], res2["verdict"]
    assert not any(set(pair) <= set(g["effects"]) for g in res2["verdict"]["ambiguous"]), res2["verdict"]


def test_probe_and_scale_conventions():
    """Sentinel 'off' values (cavitation, heat transfer) are probed at a plausible magnitude."""
    for name in all_effects():
        eff = get_effect(name)
        pv = S.probe_value(name)
        assert pv != eff.neutral
        decl = {p.name: p for p in eff.parameters}[eff.strength]
        assert decl.lower <= pv <= decl.upper
    assert S.probe_value("cavitation") == pytest.approx(2e3)
    assert S.one_sided("minor_loss") and not S.one_sided("sensor_offset")


def test_model_failure_inside_a_fit_is_a_rejected_step_not_a_crash(monkeypatch):
    """A kernel division by zero at an extreme parameter combination (seen in a refit) makes that
    evaluation all-NaN: the Jacobian drops the column, the LM step is rejected, the fit returns."""
    from mr_strut_model.excitation import constant_velocity

    ps = load_parameter_set("identified")
    truth = demo.truth_parameters([])
    runs = demo.synthesize(truth, [constant_velocity(0.1, 1.0, stroke_m=0.02)], seed=3)
    camp = S.Campaign.build(runs)
    real = S.simulate

    def fragile(p, rr, **kw):
        if p.values["mu_pa_s"] > 1.001 * ps.values["mu_pa_s"]:
            raise ZeroDivisionError("division by zero")
        return real(p, rr, **kw)

    monkeypatch.setattr(S, "simulate", fragile)
    with S.Evaluator(camp, workers=1) as ev:
        bad = ps.copy()
        bad.values["mu_pa_s"] *= 1.1
        assert np.all(np.isnan(ev.output(bad)))
        y0 = ev.output(ps)
        jac = S.jacobian(ev, ps, ["mu_pa_s", "beta_pa"], y0)
        assert np.all(jac[:, 0] == 0.0) and np.any(jac[:, 1] != 0.0)
        fit = S.lm_fit(ev, ps, ["mu_pa_s", "beta_pa"], max_nfev=8)
    assert np.isfinite(fit.ssr) and fit.params.values["mu_pa_s"] <= 1.001 * ps.values["mu_pa_s"]


def test_bounded_step_holds_the_far_parameter_and_resolves_the_others():
    """The trust box clips the one component that overshoots and re-solves the rest given it;
    scaling the whole step instead (the old rule) froze every other parameter."""
    a = np.array([[2.0, 1.0], [1.0, 2.0]])
    want = np.array([10.0, 0.5])
    g = a @ want
    # the first held at +1, the second re-solved given it: (g1 - a10) / a11 = 5, not 0.5 / 10
    s = S.bounded_step(a, g, np.array([1.0, 10.0]))
    assert s == pytest.approx([1.0, (g[1] - a[1, 0] * 1.0) / a[1, 1]])
    # ... and clipped by its own bound when that is tighter
    assert S.bounded_step(a, g, np.array([1.0, 1.0])) == pytest.approx([1.0, 1.0])
    assert S.bounded_step(a, g, np.array([20.0, 20.0])) == pytest.approx(want)


def _refit_after_baseline(effect: str, magnitudes: dict, seed: int):
    """A campaign with ``effect`` hidden, the baseline fit from `identified` and the round-1
    refits with the effect (and without, key D.NULL): (truth's cost, baseline fit, refits, the
    refit budget)."""
    truth, runs = measured([effect], {effect: magnitudes}, seed=seed)
    d = D.Diagnoser(runs, load_parameter_set("identified"), effects=[effect])
    try:
        yt = d.ev.output(truth)
        r = (d.camp.y - yt)[d.train]
        base = S.lm_fit(d.ev, d.start, S.BASE_FREE, mask=d.train, max_nfev=40)
        x = S.jacobian(d.ev, base.params, S.BASE_FREE, base.yhat)
        sigs = S.effect_signatures(d.ev, base.params, [effect], base.yhat)
        fits = d._refits(base.params, S.BASE_FREE, x, sigs, [effect], base.yhat)
    finally:
        d.ev.close()
    return float(r @ r), base, fits, d.refit_nfev


def test_refit_reaches_a_leak_eight_times_its_probe():
    """A hidden leak 8x the signature's probe, a baseline fit that hid it in a 4x-short lag and a
    low yield stress: 16 simulations of the refit must reach the truth's cost and conductance
    (before the geometric trust region they crawled to a third of it, and rivals won)."""
    truth_cost, base, fits, budget = _refit_after_baseline("bypass_leakage", {"g_leak_m3_s_pa": 4.0e-11}, 16)
    fit = fits["bypass_leakage"]
    assert fit.nfev <= budget
    assert fits[D.NULL].ssr > 10 * truth_cost    # refitted without the effect: still far off
    assert base.ssr > 10 * truth_cost            # the baseline cannot explain the leak
    assert fit.ssr < 1.3 * truth_cost, (fit.ssr, truth_cost)
    assert fit.params.values["g_leak_m3_s_pa"] == pytest.approx(4.0e-11, rel=0.05)


def test_refit_reaches_a_large_gas_transducer_offset():
    """60 kPa on the gas channel alone (its parameter's fit scale is 2 kPa, 1e-3 of its range):
    with the offsets declared linear the refit takes their Gauss-Newton step in full and reaches
    the truth in its 16 simulations; under the trust region it had reached 7 kPa, and the
    diagnosis named nothing (stranger-style seed 1313)."""
    truth_cost, base, fits, budget = _refit_after_baseline(
        "sensor_offset", {"offset_fluid_pa": 0.0, "offset_gas_pa": 60.0e3}, 19)
    fit = fits["sensor_offset"]
    assert base.ssr > 10 * truth_cost
    assert fit.nfev <= budget
    assert fit.ssr < 1.3 * truth_cost, (fit.ssr, truth_cost)
    assert fit.params.values["offset_gas_pa"] == pytest.approx(60.0e3, rel=0.05)
    assert abs(fit.params.values["offset_fluid_pa"]) < 3.0e3


@pytest.mark.parametrize("fluid_pa, gas_pa, noted", [(101.1e3, 101.3e3, True), (101.1e3, 0.0, False),
                                                      (60e3, 60e3, False)])
def test_offsets_of_one_atmosphere_are_noted_as_absolute_pressures(fluid_pa, gas_pa, noted):
    ps = load_parameter_set("identified").with_effects(["sensor_offset"])
    ps.set("offset_fluid_pa", fluid_pa)
    ps.set("offset_gas_pa", gas_pa)
    notes = D._notes(["sensor_offset"], ps)
    assert bool(notes) is noted
    if noted:
        assert "look absolute, logged as gauge" in notes[0]
        assert "note: " + notes[0] in D.format_result({"candidates": [], "verdict": {"missing": ["sensor_offset"],
                                                       "ambiguous": []}, "notes": notes})
    assert D._notes([], ps) == []


def test_an_effect_fitted_outside_its_plausible_range_is_a_likely_proxy():
    """A named effect whose fit lands where no real strut is (a shear-thinning index of 0.47 for a
    fluid that thickens) is reported as a likely proxy for other physics, not as a finding."""
    ps = load_parameter_set("identified", ["herschel_bulkley", "minor_loss"])
    ps.set("n_hb", 0.47)
    ps.set("k_minor", 2.0)
    got = D.likely_proxies(["herschel_bulkley", "minor_loss"], ps)
    assert [(g["effect"], g["parameter"]) for g in got] == [("herschel_bulkley", "n_hb")]
    assert got[0]["plausible"][0] > 0.47
    text = D.format_result({"candidates": [], "verdict": {"missing": ["herschel_bulkley"], "ambiguous": [],
                                                          "unexplained": [], "likely_proxies": got}})
    assert "likely proxy: herschel_bulkley" in text
    # every shipped effect declares where its strength is plausible
    for name, eff in all_effects().items():
        strength = next(p for p in eff.parameters if p.name == eff.strength)
        assert strength.plausible is not None, name
        assert strength.lower <= strength.plausible[0] < strength.plausible[1] <= strength.upper, name
