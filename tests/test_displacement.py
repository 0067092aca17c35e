"""The measured displacement as a model input (displacement.denoise): noise estimate, the
edge-preserving smoother, and what it buys the model's predicted pressure."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mr_strut_model import excitation
from mr_strut_model.displacement import denoise, noise_std_m
from mr_strut_model.params import load_parameter_set
from mr_strut_model.strut import StrutModel

SIGMA_M = 5e-6  # the twin's (and a plausible LVDT's) displacement noise


def _noisy(run, sigma=SIGMA_M, seed=3):
    return run.displacement_m + np.random.default_rng(seed).normal(0.0, sigma, run.n)


@pytest.mark.parametrize("sigma", [3e-7, 5e-6, 2e-5])
def test_noise_estimate_is_within_five_percent(sigma):
    run = excitation.half_sine(0.025, 3.0, 1.0)  # curvature and two velocity jumps
    assert noise_std_m(_noisy(run, sigma)) == pytest.approx(sigma, rel=0.05)


def test_clean_displacement_is_returned_unchanged():
    run = excitation.constant_velocity(0.1, 0.5, stroke_m=0.04, ramp_s=1e-3, kind="step_velocity")
    d = denoise(run.time_s, run.displacement_m, run.velocity_m_s)
    assert d.displacement_m is run.displacement_m or np.array_equal(d.displacement_m, run.displacement_m)
    assert np.array_equal(d.velocity_m_s, run.velocity_m_s) and d.mean_window_s == 0.0


def test_long_windows_on_the_stroke_short_ones_at_the_corners():
    """A step-velocity stroke (1 ms ramps): overall error a fraction of the noise, and at the
    corners better than a fixed window as long as the rule's longest (64 ms cubic)."""
    from scipy.signal import savgol_filter

    run = excitation.constant_velocity(0.1, 0.5, stroke_m=0.04, ramp_s=1e-3, kind="step_velocity")
    xn = _noisy(run)
    d = denoise(run.time_s, xn)
    err = d.displacement_m - run.displacement_m
    assert np.sqrt(np.mean(err ** 2)) < 0.2 * SIGMA_M
    assert d.mean_window_s > 0.03  # mostly long windows
    accel = np.abs(np.gradient(run.velocity_m_s, run.time_s))
    corner = np.convolve(accel > 1.0, np.ones(641), mode="same") > 0  # within 32 ms of a ramp
    fixed = savgol_filter(xn, 641, 3, mode="interp") - run.displacement_m
    rms = lambda e: float(np.sqrt(np.mean(e[corner] ** 2)))  # noqa: E731
    assert rms(err) < 0.5 * rms(fixed), (rms(err), rms(fixed))
    # the velocity follows too (the model needs little of it, but segmentation does)
    assert np.sqrt(np.mean((d.velocity_m_s - run.velocity_m_s)[~corner] ** 2)) < 1e-3


def test_the_model_driven_by_the_denoised_input_predicts_the_clean_pressure():
    """The point of it: 5 um of displacement noise, fed raw, puts kPa of noise into the predicted
    fluid pressure (the fluid is stiff); denoised, a small fraction of that."""
    ps = load_parameter_set("identified")
    model = StrutModel(ps)
    for run in (excitation.stationary(), excitation.constant_velocity(0.1, 1.0)):
        clean = model.simulate(run.time_s, run.displacement_m, run.velocity_m_s, run.current_a).p_fluid_pa
        xn = _noisy(run)
        raw = model.simulate(run.time_s, xn, run.velocity_m_s, run.current_a).p_fluid_pa
        d = denoise(run.time_s, xn, run.velocity_m_s)
        den = model.simulate(run.time_s, d.displacement_m, run.velocity_m_s, run.current_a).p_fluid_pa
        e_raw, e_den = (float(np.sqrt(np.mean((p - clean) ** 2))) for p in (raw, den))
        print(f"{run.name}: predicted p_fluid error {e_raw:.0f} Pa RMS raw, {e_den:.0f} Pa denoised")
        assert e_raw > 5e3 and e_den < 0.25 * e_raw


def test_the_loader_denoises_a_csv_and_says_so(tmp_path):
    from mr_strut_model.io_csv import write_columns
    from mr_strut_model.workbench.loading import load_campaign

    run = excitation.constant_velocity(0.1, 1.0)
    p = StrutModel(load_parameter_set("identified")).simulate(run.time_s, run.displacement_m, run.velocity_m_s,
                                                              run.current_a)
    write_columns(tmp_path / "a.csv", {"time_s": run.time_s, "displacement_m": _noisy(run),
                                       "current_a": run.current_a, "p_fluid_pa": p.p_fluid_pa, "p_gas_pa": p.p_gas_pa})
    r = load_campaign([tmp_path])[0]
    assert r.meta["displacement_noise_m"] == pytest.approx(SIGMA_M, rel=0.1)
    assert r.meta["displacement_window_s"] > 0.02
    assert np.sqrt(np.mean((r.displacement_m - run.displacement_m[:r.n]) ** 2)) < 0.3 * SIGMA_M


@pytest.mark.parametrize("with_velocity", [False, True])
def test_validate_raw_displacement_flag_compares_as_the_live_observer_does(tmp_path, capsys, with_velocity):
    """``--raw-displacement`` drives the model with the displacement as measured (the live
    observer's input); by default the denoised one (no velocity channel) or x fused with the
    velocity's integral (with one): the comparison is fairer by a wide margin either way."""
    from mr_strut_model.cli import main
    from mr_strut_model.io_csv import write_columns

    run = excitation.constant_velocity(0.1, 1.0)
    p = StrutModel(load_parameter_set("identified")).simulate(run.time_s, run.displacement_m, run.velocity_m_s,
                                                              run.current_a)
    cols = {"time_s": run.time_s, "displacement_m": _noisy(run), "current_a": run.current_a,
            "p_fluid_pa": p.p_fluid_pa, "p_gas_pa": p.p_gas_pa}
    if with_velocity:
        cols["velocity_m_s"] = run.velocity_m_s
    write_columns(tmp_path / "a.csv", cols)
    nrmse = {}
    for flag in ([], ["--raw-displacement"]):
        out = tmp_path / f"v{len(flag)}.json"
        assert main(["validate", str(tmp_path / "a.csv"), "--no-fit", "--quiet", "--json", str(out), *flag]) == 0
        nrmse[bool(flag)] = json.loads(out.read_text())["overall"]["nrmse"]["p_fluid"]
    capsys.readouterr()
    assert nrmse[True] > 4 * nrmse[False], nrmse
