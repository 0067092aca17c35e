"""The paper's story, on the reference bags.

``bags/`` is the paper's campaign recorded from the twin (``make bags``) with the truth of
``truth_reference.yaml``: the ``identified`` parameters plus minor losses (K 2.5), fluid
inertia, gas heat transfer (tau_th 0.7 s) and seal friction -- what the paper saw.  From the
``initial`` parameters (Part 1):

1. they under-predict the quasi-steady pressure drop (Fig 8);
2. identification moves mu, tau_y(1 A), beta, va0 and m toward the twin's truth;
3. the identified baseline fits the low velocities and fails at the 3 Hz half-sine (Fig 14);
4. the effects a diagnosis of the dynamic tests names (two rounds), added and refitted with
   ``validate --effects``, bring the high-velocity error down.

The full nine-effect diagnosis of all 30 bags (three rounds: gas_heat_transfer, minor_loss,
seal_friction; fluid inertia is kept out by the size rule) takes minutes and is left to
``mr-strut diagnose bags``; here the diagnosis runs two rounds on the bags where the paper's
model fails: the half-sines and the strokes at 0.1 m/s and faster.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ROOT

from mr_strut_model.params import load_parameter_set
from mr_strut_model.workbench.diagnose import diagnose
from mr_strut_model.workbench.identify import identify, plateau_window, simulate_runs
from mr_strut_model.workbench.loading import load_campaign
from mr_strut_model.workbench.validate import evaluate, run_validate

BAGS = ROOT / "bags"
PAPER = ("mu_pa_s", "tau_y_1a_pa", "beta_pa", "va0_m3", "m_poly")

pytestmark = pytest.mark.skipif(not (BAGS / "stationary").is_dir(), reason="bags/ not in this checkout")


@pytest.fixture(scope="module")
def runs():
    return load_campaign([BAGS])


@pytest.fixture(scope="module")
def baseline(runs):
    return identify(runs, load_parameter_set("initial"), progress=False)


def _nrmse(params, runs, channel="p_fluid"):
    _, ev = evaluate(params, runs)
    return {name: t["nrmse"][channel] for name, t in ev["tests"].items()}


def test_initial_parameters_underpredict_the_quasi_steady_pressure_drop(runs):
    qs = [r for r in runs if r.kind == "quasi_steady"]
    assert len(qs) == 20
    preds = simulate_runs(load_parameter_set("initial"), qs)
    for r in qs:
        a, b, _ = plateau_window(r)
        sl = slice((a + b) // 2, b)
        meas = np.mean(r.p_fluid_pa[sl] - r.p_gas_pa[sl])
        model = np.mean(preds[r.name].p_fluid_pa[sl] - preds[r.name].p_gas_pa[sl])
        assert model < meas, f"{r.name}: initial dP {model:.4g} Pa >= measured {meas:.4g} Pa (Fig 8)"


def test_identification_moves_the_paper_parameters_toward_the_twins_truth(baseline):
    truth = load_parameter_set("identified")  # truth_reference.yaml: params identified
    initial = load_parameter_set("initial")
    # toward, not onto: the hidden effects pull the baseline's estimates (gas heat transfer in the
    # holds leaves va0 ~5 % high; the minor loss inflates mu)
    for n in PAPER:
        assert abs(baseline.params[n] - truth[n]) < abs(initial[n] - truth[n]), \
            f"{n}: initial {initial[n]:.4g}, identified {baseline.params[n]:.4g}, truth {truth[n]:.4g}"


def test_baseline_fits_low_velocities_and_fails_at_the_3hz_half_sine(runs, baseline):
    e = _nrmse(baseline.params, runs)
    # measured here (per-test NRMSE of p_fluid, the transducer's floor at 0 Pa gauge censored):
    # 0.035-0.17 up to 0.1 m/s (0.05 typical: a 95 % fit), 0.09-0.16 at 0.2 m/s, 0.21-0.38 at
    # 0.4 m/s, 0.29 and 0.13 on the 3 Hz half-sines at 0 and 1 A
    slow = [e[n] for n in e if n.startswith(("quasi_steady_v0.01", "quasi_steady_v0.03", "quasi_steady_v0.1_"))]
    assert len(slow) == 12 and np.median(slow) < 0.08, slow
    for n in ("half_sine_a25mm_f3_i0", "half_sine_a25mm_f3_i1"):
        assert e[n] > 2 * np.median(slow), (n, e[n], slow)


@pytest.mark.full
def test_the_effects_the_diagnosis_names_bring_the_high_velocity_error_down(runs, baseline):
    dyn = [r for r in runs if r.kind == "half_sine"
           or (r.kind == "quasi_steady" and np.max(np.abs(r.velocity_m_s)) > 0.09)]
    assert len(dyn) == 14
    res = diagnose(dyn, baseline.params, max_effects=2)
    named = res["verdict"]["missing"]
    # the twin hides minor losses, the paper's explanation of the high-velocity misfit
    assert "minor_loss" in named, named
    # then what the analyst runs: validate --effects NAMED, the error ladder per test
    out = run_validate([str(BAGS)], "initial", effects=named, progress=False)
    base, added = out["ladder"][0]["tests"], out["ladder"][-1]["tests"]
    before = {n: t["nrmse"]["p_fluid"] for n, t in base.items()}
    after = {n: t["nrmse"]["p_fluid"] for n, t in added.items()}
    fast = [n for n in before if n.startswith(("half_sine_a25mm_f3", "quasi_steady_v0.4"))]
    assert len(fast) == 6
    # each fast test's error falls by a quarter or more, their sum by 40 % or more (measured:
    # half-sines 0.29 -> 0.09 and 0.13 -> 0.05 with gas heat transfer and the minor loss; what
    # they leave is mostly fluid inertia's)
    for n in fast:
        assert after[n] < 0.75 * before[n], (named, n, before[n], after[n])
    assert sum(after[n] for n in fast) < 0.6 * sum(before[n] for n in fast), (named, before, after)
