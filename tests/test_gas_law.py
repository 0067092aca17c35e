"""The gas follows its own thermal time scale, the same way in every test (workbench.gas_relaxation).

No test kind decides whether the gas is isothermal or polytropic: the rests of every test show
whether it relaxes toward wall temperature, and with what time constant; the baseline then carries
that relaxation (the gas_heat_transfer law) in every run.  A stationary staircase whose holds are
tens of millimetres apart (which the recogniser does not call stationary) fits to the noise.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mr_strut_model.excitation import constant_velocity, sinusoid, stationary
from mr_strut_model.io_csv import write_run
from mr_strut_model.params import load_parameter_set
from mr_strut_model.workbench import demo, metrics
from mr_strut_model.workbench.gas_relaxation import stage_gas_relaxation
from mr_strut_model.workbench.identify import identify, simulate_runs
from mr_strut_model.workbench.loading import load_campaign

FS_HZ = 2000.0


def _runs():
    return [stationary(step_m=20e-3, top_m=40e-3, hold_s=1.5, fs_hz=FS_HZ),
            sinusoid(0.02, 0.5, 0.5, fs_hz=FS_HZ),
            constant_velocity(0.1, 0.0, stroke_m=0.04, fs_hz=FS_HZ),
            constant_velocity(0.1, 1.0, stroke_m=0.04, fs_hz=FS_HZ)]


def _truth(hidden=(), tau_s=None):
    mags = {"gas_heat_transfer": {"tau_th_s": tau_s}} if tau_s else None
    return demo.truth_parameters(hidden, magnitudes=mags)


@pytest.mark.parametrize("tau_s", (0.4, 2.0))
def test_the_rests_give_the_thermal_time_constant(tau_s):
    meas = demo.synthesize(_truth(("gas_heat_transfer",), tau_s), _runs(), seed=4)
    notes: list[str] = []
    st = stage_gas_relaxation(meas, notes)
    assert st["relaxes"] and st["identified"] == ["tau_th_s"]
    assert abs(st["tau_th_s"] / tau_s - 1.0) < 0.1, st
    assert any("relaxes in the rests" in n for n in notes)


@pytest.mark.parametrize("hidden", ((), ("bypass_leakage",)))
def test_rests_that_do_not_relax_the_thermal_way_leave_the_gas_polytropic(hidden):
    """No heat exchange in the truth: nothing relaxes.  A leak past the piston moves the gas
    pressure in a rest too, but the other way (it rises after a compression): not thermal."""
    truth = _truth(hidden)
    if hidden:
        truth.set("g_leak_m3_s_pa", 4.0e-11)
    runs = [stationary(step_m=20e-3, top_m=40e-3, hold_s=1.5, current_a=1.0, fs_hz=FS_HZ), *_runs()[1:]]
    assert runs[-1].name != runs[-2].name
    st = stage_gas_relaxation(demo.synthesize(truth, runs, seed=5), [])
    assert not st["relaxes"] and st["identified"] == []


def _fit(csv_dir: Path, relabel: str | None = None):
    runs = load_campaign([csv_dir])
    if relabel:
        for r in runs:
            if r.name.startswith("stationary"):
                r.kind = relabel
    res = identify(runs, load_parameter_set("identified"), progress=False)
    preds = simulate_runs(res.params, runs)
    over = {r.name: metrics.noise_referenced(r, preds[r.name])["rms_over_noise"] for r in runs}
    return runs, res, over


def test_a_staircase_with_holds_tens_of_mm_apart_fits_to_the_noise_whatever_its_kind(tmp_path):
    """Holds 20 mm apart, 1.5 s each, a gas relaxing with tau_th = 0.4 s (isothermal by the end of
    each hold, polytropic in the moves and the sinusoid).  Recognised as whatever it is recognised
    as, or declared stationary, the campaign fits to the noise and tau_th comes back."""
    tau_s = 0.4
    truth = _truth(("gas_heat_transfer",), tau_s)
    d = tmp_path / "csv"
    d.mkdir()
    for r in demo.synthesize(truth, _runs(), seed=4):
        write_run(d / f"{r.name}.csv", r)
    for relabel in (None, "stationary"):
        runs, res, over = _fit(d, relabel)
        # one recording, not cut at a hold where the gas is still relaxing
        assert sum(r.name.startswith("stationary") for r in runs) == 1
        assert "gas_heat_transfer" in res.params.effects and "tau_th_s" in res.free
        assert abs(res.params["tau_th_s"] / tau_s - 1.0) < 0.2, res.params["tau_th_s"]
        assert abs(res.params["m_poly"] / truth["m_poly"] - 1.0) < 0.02
        for name, rms in over.items():
            assert rms["p_fluid"] < 1.5 and rms["p_gas"] < 1.5, (relabel, name, rms)
