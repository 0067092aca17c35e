"""Campaigns laid out the way another lab might lay them out (mr_strut_model.layouts): the
workbench must recognise the paper's tests by their physics, fit the baseline to the noise and
give an honest verdict, whatever the hold lengths, step sizes, ramps, order, rate and file split.

``make test`` runs the recognition on five layouts and one fit; the diagnosis sweeps over several
layouts, with nothing hidden and with hidden effects, are ``full`` (``make test-full``)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mr_strut_model.layouts import QUICK, Ranges, draw_layout, recognition, write_campaign
from mr_strut_model.workbench.loading import load_campaign

ROOT = Path(__file__).resolve().parents[1]
EXE = Path(sys.executable).parent / "mr-strut"
# quick layouts covering one test a file (1, 12: holds of 0.26 s), tests split over files (2) and
# several tests a file (5, 15: holds of 0.21 s)
QUICK_SEEDS = (1, 2, 5, 12, 15)
IDENTIFIABLE = ("mu_pa_s", "tau_y_1a_pa", "i_sat_a", "beta_pa", "va0_m3", "m_poly", "tau_m_s")


_MADE: dict[tuple, tuple[Path, dict]] = {}


def _campaign(tmp_path: Path, seed: int, hidden: tuple[str, ...] = (), over: dict | None = None,
              ranges: Ranges = QUICK) -> tuple[Path, dict]:
    """The campaign of a layout, written once per test session (tests only read it)."""
    key = (seed, hidden, tuple(sorted((over or {}).items())), repr(ranges))
    if key not in _MADE:
        out = tmp_path / f"layout_{seed}_{'_'.join(hidden) or 'null'}"
        _MADE[key] = (out, write_campaign(out, seed, hidden, over, ranges))
    return _MADE[key]


def _assert_recognised(d: Path, info: dict) -> list:
    runs = load_campaign([d / "csv"])
    rec = recognition(runs, info)
    wrong = [(r["test"], r["kind"], r["got"]) for r in rec if r["family"] != r["got_family"]]
    assert not wrong, f"{d}: {len(wrong)} of {len(rec)} tests misrecognised: {wrong}"
    return runs


@pytest.mark.parametrize("seed", [pytest.param(s, marks=pytest.mark.full) if s not in (2, 5) else s
                                  for s in QUICK_SEEDS] + [pytest.param(s, marks=pytest.mark.full)
                                                           for s in range(20, 28)])
def test_every_test_is_recognised_whatever_the_layout(tmp_path_factory, seed):
    tmp_path = tmp_path_factory.getbasetemp()
    ranges = QUICK if seed in QUICK_SEEDS else Ranges()  # the full sweep: holds to 5 s, steps from 1 mm, 1-20 kHz
    d, info = _campaign(tmp_path, seed, ranges=ranges)
    runs = _assert_recognised(d, info)
    lay = info["layout"]
    stationary = [r for r in runs if r.kind == "stationary"]
    # the staircase is one stationary test whose holds are all seen, not one run per step
    assert len(stationary) == 1, [r.name for r in stationary]
    holds = [t for t in info["tests"] if t["kind"] == "stationary"][0]["meta"]["holds"]
    assert stationary[0].meta["holds"] == holds
    assert "staircase" in stationary[0].meta["why"]
    if lay["grouping"] == "split":  # a test cut over files comes back as one recording
        assert any("joined_from" in r.meta for r in runs)
    if lay["grouping"] == "joined":  # several tests a file are cut at their settled rests
        assert sum(1 for r in runs if "parent" in r.meta) > len(info["tests"]) // 2


def test_split_files_join_in_time_order_whatever_their_names(tmp_path_factory):
    d, info = _campaign(tmp_path_factory.getbasetemp(), 2)
    runs = load_campaign([d / "csv"])
    joined = [r for r in runs if "joined_from" in r.meta]
    assert joined
    for r in joined:
        assert np.all(np.diff(r.time_s) > 0)
        dt = np.diff(r.time_s)
        assert dt.max() < 1.5 * np.median(dt)  # no gap where the files meet
    # the same campaign's files given one by one, in reverse order, join the same way
    files = sorted((d / "csv").glob("*.csv"), reverse=True)
    again = load_campaign([str(f) for f in files])
    assert sorted(r.n for r in again if "joined_from" in r.meta) == sorted(r.n for r in joined)


def test_held_pressure_is_no_cut_point(tmp_path):
    """A rest where a locked plug traps a pressure difference is not where the model can restart."""
    from mr_strut_model.dataset import TestRun
    from mr_strut_model.workbench.segment import segment_run

    t = np.arange(0, 3.0, 1e-3)
    x = np.interp(t, [0, 0.5, 0.9, 1.6, 2.0, 3.0], [0, 0, 0.02, 0.02, 0.04, 0.04])
    v = np.gradient(x, t)
    pg = 7.5e5 + 2e7 * x
    locked = TestRun("locked", t, x, v, np.ones_like(t), pg + 4e5, pg)
    assert len(segment_run(locked)) == 1
    open_ = TestRun("open", t, x, v, np.zeros_like(t), pg.copy(), pg.copy())
    assert len(segment_run(open_)) == 2


def _validate(d: Path, tmp_path: Path) -> dict:
    out = tmp_path / f"{d.name}_validate.json"
    p = subprocess.run([str(EXE), "validate", str(d / "csv"), "--json", str(out), "--quiet"],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr
    return json.loads(out.read_text())


def test_the_baseline_fits_an_unseen_layout_to_the_noise(tmp_path_factory, tmp_path):
    # 0.23 s holds, 4.3 mm steps, files split mid-test, no velocity column
    d, info = _campaign(tmp_path_factory.getbasetemp(), 2)
    res = _validate(d, tmp_path)
    truth = info["truth"]["values"]
    for name in IDENTIFIABLE:
        got = res["parameters"][name]
        assert got == pytest.approx(truth[name], rel=0.03), (name, got, truth[name])
    # the 5 um of LVDT noise biases mu and tau_y by many HAC standard errors (errors in variables);
    # the input-noise correction (SIMEX) removes most of it, and the intervals hold the truth
    noise = res["input_noise"]
    assert noise["displacement_noise_m"] == pytest.approx(5e-6, rel=0.1)
    for name in ("mu_pa_s", "tau_y_1a_pa"):
        fit_err = abs(res["parameters"][name] - truth[name])
        assert fit_err > 4 * res["stderr"][name], (name, fit_err, res["stderr"][name])
        assert abs(noise["corrected"][name] - truth[name]) < 0.5 * fit_err, (name, noise["corrected"][name])
    for name in IDENTIFIABLE:
        lo, hi = res["intervals"][name]
        assert lo <= truth[name] <= hi, (name, lo, truth[name], hi)
    # each channel within 1.5 noise deviations over the campaign (the residual power pooled over
    # the tests' durations), no test far off, and the stationary holds at the noise
    for ch in ("p_fluid", "p_gas"):
        w = np.array([t["duration_s"] for t in res["tests"]])
        r2 = np.array([t["noise_referenced"]["rms_over_noise"][ch] ** 2 for t in res["tests"]])
        assert math.sqrt(float(w @ r2 / w.sum())) < 1.5, ch
        for t in res["tests"]:
            ratio = t["noise_referenced"]["rms_over_noise"][ch]
            assert ratio < (1.5 if t["kind"] == "stationary" else 2.5), (t["name"], t["kind"], ch, ratio)
    kinds = {t["kind"] for t in res["tests"]}
    assert {"stationary", "sinusoid", "half_sine", "current_step"} <= kinds
    assert all(t["recognised"].get("why") for t in res["tests"])
    assert not any("cannot be identified" in n for n in res["notes"]), res["notes"]
    cons = res["stages"]["consistency"]
    assert {c["parameter"] for c in cons} >= {"mu_pa_s", "beta_pa", "va0_m3", "m_poly"}
    assert not any(c["disagree"] for c in cons), cons


@pytest.mark.full
def test_five_unseen_layouts_fit_to_the_noise_and_their_intervals_hold_the_truth(tmp_path_factory, tmp_path):
    """Nothing hidden, five layouts: every test recognised, each channel's campaign residual within
    1.5 noise deviations, and the truth inside the parameters' intervals (the input-noise corrected
    ones: the fitted mu, tau_y, va0 and m sit up to 15 HAC errors off).  35 intervals at 95 % miss
    about two by chance: each must hold the truth at the family's 95 % (Bonferroni, |z| < 3.19),
    and at most five may miss their own 95 % (six or more: a 0.6 % chance for correct intervals)."""
    z_all: dict[tuple[int, str], float] = {}
    for seed in QUICK_SEEDS:
        d, info = _campaign(tmp_path_factory.getbasetemp(), seed)
        _assert_recognised(d, info)
        res = _validate(d, tmp_path)
        w = np.array([t["duration_s"] for t in res["tests"]])
        for ch in ("p_fluid", "p_gas"):
            r2 = np.array([t["noise_referenced"]["rms_over_noise"][ch] ** 2 for t in res["tests"]])
            assert math.sqrt(float(w @ r2 / w.sum())) < 1.5, (seed, ch)
        truth = info["truth"]["values"]
        for name in IDENTIFIABLE:
            lo, hi = res["intervals"][name]
            centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
            z_all[(seed, name)] = 1.96 * (truth[name] - centre) / half
    worst = max(z_all.items(), key=lambda kv: abs(kv[1]))
    assert abs(worst[1]) < 3.19, worst
    outside = {k: round(v, 2) for k, v in z_all.items() if abs(v) > 1.96}
    assert len(outside) <= 5, outside


def test_a_stage_the_joint_fit_cannot_serve_is_reported():
    from mr_strut_model.params import load_parameter_set
    from mr_strut_model.workbench.identify import IdentResult, stage_consistency

    ps = load_parameter_set("identified")
    stages = {"quasi_steady": {"identified": ["mu_pa_s"], "mu_pa_s": 0.150, "stderr": {"mu_pa_s": 0.001}},
              "step_velocity": {"identified": ["beta_pa"], "beta_pa": 3.0e8,
                                "per_run": [{"beta_pa": 2.99e8}, {"beta_pa": 3.01e8}]}}
    ps.set("mu_pa_s", 0.140)
    ps.set("beta_pa", 3.0e8)
    res = IdentResult(ps, {"mu_pa_s": 0.001, "beta_pa": 1e6}, {}, [], 0.0)
    by = {c["parameter"]: c for c in stage_consistency(stages, res)}
    assert by["mu_pa_s"]["disagree"] and by["mu_pa_s"]["z"] > 3
    assert not by["beta_pa"]["disagree"]


def _diagnose(d: Path, tmp_path: Path, *extra: str) -> tuple[dict, str]:
    out = tmp_path / f"{d.name}_diag{len(extra)}.json"
    p = subprocess.run([str(EXE), "diagnose", str(d / "csv"), "--json", str(out), "--quiet", *extra],
                       capture_output=True, text=True, timeout=1800)
    assert p.returncode == 0, p.stderr
    return json.loads(out.read_text()), p.stdout


@pytest.mark.full
@pytest.mark.parametrize("seed", (1, 2, 5, 12, 15))
def test_null_layouts_name_nothing_and_leave_nothing(tmp_path, seed):
    d, _ = _campaign(tmp_path, seed)
    res, text = _diagnose(d, tmp_path)
    assert res["verdict"]["missing"] == [], text
    assert res["verdict"]["unexplained"] == [], text
    assert "missing: none" in text


@pytest.mark.full
@pytest.mark.parametrize("seed", (2, 5, 12))
@pytest.mark.parametrize("hidden, over, channel", [("minor_loss", {"k_minor": 1.8}, "p_fluid"),
                                                    ("gas_heat_transfer", {"tau_th_s": 2.0}, "p_gas")])
def test_hidden_effects_are_named_first_on_unseen_layouts(tmp_path, seed, hidden, over, channel):
    """Named first and the error at least halved, or (a gas heat transfer whose rests relax) taken
    up by the baseline's gas law with its time constant within 20 %; at the floor either way."""
    d, _ = _campaign(tmp_path, seed, (hidden,), over)
    res, text = _diagnose(d, tmp_path)
    base_fx = res["ladder"][0]["effects"]
    if hidden == "gas_heat_transfer" and hidden in base_fx:
        tau = res["ladder"][0]["parameters"]["tau_th_s"]
        assert tau == pytest.approx(over["tau_th_s"], rel=0.2), text
        assert hidden not in res["verdict"]["missing"], text
    else:
        assert res["verdict"]["missing"][:1] == [hidden], text
        base, final = res["ladder"][0]["nrmse"][channel], res["ladder"][-1]["nrmse"][channel]
        assert final <= 0.5 * base, (base, final)
    assert res["verdict"]["unexplained"] == [], text


@pytest.mark.full
def test_an_effect_left_out_of_the_candidates_leaves_the_misfit_named(tmp_path):
    d, _ = _campaign(tmp_path, 5, ("minor_loss",), {"k_minor": 2.5})
    cands = "sensor_offset,bypass_leakage,cavitation"
    res, text = _diagnose(d, tmp_path, "--candidates", cands)
    assert res["candidates_considered"] == cands.split(",")
    left = {u["channel"]: u for u in res["verdict"]["unexplained"]}
    assert "p_fluid" in left, text
    u = left["p_fluid"]
    assert u["nrmse"] > u["nrmse_floor"] * 1.5 and math.isfinite(u["share_left"])
    assert any(w["group"] == "kind" for w in u["where"])
    assert "missing: none" not in text
    assert "unexplained:" in text


def test_layout_generator_draws_what_it_promises():
    lays = [draw_layout(s, Ranges()) for s in range(40)]
    r = Ranges()
    assert {lay.grouping for lay in lays} == {"single", "joined", "split"}
    assert all(r.hold_s[0] <= lay.hold_s <= r.hold_s[1] for lay in lays)
    assert all(lay.rate_hz in r.rates_hz for lay in lays)
    assert min(lay.hold_s for lay in lays) < 0.3 and max(lay.hold_s for lay in lays) > 2.0
    assert draw_layout(7) == draw_layout(7)


def test_inspect_says_what_it_recognised_and_why(tmp_path_factory):
    from mr_strut_model.inspect_data import format_inspection, inspect_path

    d, info = _campaign(tmp_path_factory.getbasetemp(), 5)  # several tests a file
    files = sorted((d / "csv").glob("*.csv"))
    found = [inspect_path(f) for f in files]
    assert sum(len(f["tests"]) for f in found) >= len(info["tests"])
    assert all(t["why"] for f in found for t in f["tests"])
    text = format_inspection(found[0])
    assert "tests recognised:" in text
    assert any(t["kind"] in text for t in found[0]["tests"])
