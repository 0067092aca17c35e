"""Clues (workbench/clues.py): a known term added to the measurement is named by the right family.

Each case takes a short campaign from the compact paper campaign (demo.compact_campaign: quasi-steady
strokes at 0, 1 and 2 A, a velocity step, a sinusoid, a half-sine and a current step), measured by the
model at the ``identified`` parameters plus white transducer noise, and adds one known term to the
measurement: an extra valve pressure in Q|Q| at 2 A only, a 3 ms first-order lag on p_fluid, a 2 %
gain error on p_gas, a drift of p_fluid, a viscosity 30 % higher at 2 A, a Coulomb friction.  The
fitted model is the identified one with its Gauss-Newton step to the measurement (its residual is
orthogonal to the fitted parameters' Jacobian, as a converged fit leaves it), and the clues are
computed on the channels ``remainder.unexplained`` lists.  On the measurement without a term no
clue comes out.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from mr_strut_model.dataset import TestRun
from mr_strut_model.params import load_parameter_set
from mr_strut_model.strut import MAX_STEP_S
from mr_strut_model.workbench import clues as C
from mr_strut_model.workbench import demo, remainder
from mr_strut_model.workbench import diagnose as D
from mr_strut_model.workbench import sensitivity as S

SUBSET = ("quasi_steady_v0.1_i0", "quasi_steady_v0.4_i0", "quasi_steady_v0.1_i1", "quasi_steady_v0.4_i1",
          "quasi_steady_v0.1_i2", "quasi_steady_v0.4_i2", "step_velocity_v0.1_i1", "sinusoid_a25mm_f1_i0",
          "half_sine_a25mm_f3_i1", "current_step_v0.1_i0.5_to2")
NOISE_P_PA, NOISE_F_N = 4.0e3, 10.0

_CACHE: dict = {}


def _base():
    """(the planned runs, the identified parameters, their full-step predictions), built once."""
    if not _CACHE:
        runs = [r for r in demo.compact_campaign() if r.name in SUBSET]
        ps = load_parameter_set("identified")
        _CACHE.update(runs=runs, ps=ps, preds=S.simulate(ps, runs, max_step_s=MAX_STEP_S))
    return _CACHE["runs"], _CACHE["ps"], _CACHE["preds"]


def _measure(add, seed: int, leave_out: tuple[str, ...] = ()) -> list[TestRun]:
    """The model's prediction with ``add(run, prediction, p_fluid, p_gas, force, t0)`` applied (t0: the
    run's start in campaign time [s]), plus seeded white noise; without the runs ``leave_out``."""
    runs, _ps, preds = _base()
    rng = np.random.default_rng(seed)
    out, t0 = [], 0.0
    for r in runs:
        if r.name in leave_out:
            continue
        p = preds[r.name]
        pf, pg, f = add(r, p, p.p_fluid_pa.copy(), p.p_gas_pa.copy(), p.force_n.copy(), t0)
        out.append(TestRun(r.name, r.time_s, r.displacement_m, r.velocity_m_s, r.current_a,
                           pf + rng.normal(0, NOISE_P_PA, r.n), pg + rng.normal(0, NOISE_P_PA, r.n),
                           f + rng.normal(0, NOISE_F_N, r.n), r.current_a.copy(), r.kind, dict(r.meta)))
        t0 += float(r.time_s[-1] - r.time_s[0] + (r.time_s[1] - r.time_s[0]))
    return out


def _clues(add, seed: int, **kw):
    """(clues, unexplained channels, campaign pieces) of a measurement with a known term."""
    _runs, ps, _preds = _base()
    camp = S.Campaign.build(_measure(add, seed, kw.pop("leave_out", ())))
    with S.Evaluator(camp) as ev:
        y0 = ev.output(ps)
        x = S.jacobian(ev, ps, S.BASE_FREE, y0)
    valid = camp.valid
    delta = np.linalg.lstsq(x[valid], (camp.y - y0)[valid], rcond=None)[0]
    yfit = y0 + x @ delta  # the fitted model, linearised: residual orthogonal to X
    left = [u["channel"] for u in remainder.unexplained(camp, camp.y, yfit, yfit)]
    preds = S.simulate(ps, camp.runs)
    found = C.find_clues(camp, camp.y, yfit, x, S.BASE_FREE, ps, preds, kw.pop("channels", left),
                         D.score_test, **kw)
    return found, left, (camp, yfit, x, ps, preds)


def _printed(words: str, unit: str) -> float:
    """The first number printed with ``unit`` in a clue's words, in SI (kPa, MPa, ms, cm^3 scaled)."""
    scale = {"kPa": 1e3, "MPa": 1e6, "ms": 1e-3, "cm^3": 1e-6}.get(unit, 1.0)
    m = re.search(r"([-+]?[0-9]*\.?[0-9]+(?:e[-+]?[0-9]+)?) " + re.escape(unit) + r"(?![A-Za-z^])", words)
    assert m is not None, (unit, words)
    return float(m.group(1)) * scale


def _of(found, channel):
    return [c for c in found if c["channel"] == channel]


def _qq_at_2a(r, p, pf, pg, f, t0):
    d = 5e11 * p.q_m3_s * np.abs(p.q_m3_s) * (np.abs(r.current_a - 2.0) < 0.05)
    return pf + d, pg, f + load_parameter_set("identified")["a2i_m2"] * d


def _lag_3ms(r, p, pf, pg, f, t0):
    return C.lagged(pf, r.time_s, 3e-3), pg, f


def _gain_2pct(r, p, pf, pg, f, t0):
    return pf, 1.02 * pg, f


def _drift(r, p, pf, pg, f, t0):
    return pf + 3e3 * (t0 + r.time_s - r.time_s[0]), pg, f


def _coulomb(r, p, pf, pg, f, t0):
    return pf, pg, f + 300.0 * np.tanh(r.velocity_m_s / 2e-3)


def test_extra_valve_pressure_at_the_highest_current_is_named_with_its_current():
    found, left, _ = _clues(_qq_at_2a, 1)
    assert "p_fluid" in left
    top = _of(found, "p_fluid")
    assert top[0]["family"] == "valve Q|Q| at 2 A", [c["family"] for c in top]
    assert top[0]["share"] > 0.9
    assert top[0]["estimate"] == pytest.approx(5e11, rel=0.1)
    assert top[0]["unit"] == "Pa s^2/m^6" and "Q|Q| at 2 A" in top[0]["words"]
    # printed: the coefficient in its unit, and the drop it makes at the largest flow, in kPa
    assert _printed(top[0]["words"], "Pa s^2/m^6") == pytest.approx(5e11, rel=0.2)
    runs, _ps, preds = _base()
    q_peak = max(float(np.max(np.abs(preds[r.name].q_m3_s))) for r in runs if r.name.endswith("_i2"))
    assert _printed(top[0]["words"], "kPa") == pytest.approx(5e11 * q_peak ** 2, rel=0.2)


def test_first_order_lag_on_p_fluid_is_a_sensor_lag_of_its_size():
    found, left, _ = _clues(_lag_3ms, 2)
    assert "p_fluid" in left
    top = _of(found, "p_fluid")
    assert top[0]["family"] == "sensor lag p_fluid", [c["family"] for c in top]
    assert top[0]["share"] > 0.9
    assert top[0]["estimate"] == pytest.approx(3e-3, rel=0.15)
    assert "lags the model by" in top[0]["words"]
    assert _printed(top[0]["words"], "ms") == pytest.approx(3e-3, rel=0.2)


def test_gain_error_on_p_gas_is_a_sensor_gain():
    found, left, _ = _clues(_gain_2pct, 3)
    assert "p_gas" in left
    top = _of(found, "p_gas")
    families = [c["family"] for c in top]
    assert "sensor gain p_gas" in families[:3], families
    gain = top[families.index("sensor gain p_gas")]
    assert gain["estimate"] == pytest.approx(0.02, rel=0.15)
    assert gain["share"] > 0.9
    # printed: the gain, and what it makes of the mean reading in kPa (2 % of the mean)
    assert _printed(gain["words"], "%") == pytest.approx(2.0, rel=0.2)
    mean = _printed(gain["words"].split("mean of")[1], "MPa")
    assert _printed(gain["words"], "kPa") == pytest.approx(0.02 * mean, rel=0.2)


def test_drift_of_p_fluid_over_the_campaign_is_a_drift():
    found, left, _ = _clues(_drift, 4)
    assert "p_fluid" in left
    top = _of(found, "p_fluid")
    families = [c["family"] for c in top]
    assert "drift p_fluid" in families[:3], families
    drift = top[families.index("drift p_fluid")]
    assert drift["estimate"] == pytest.approx(3e3, rel=0.15)
    assert drift["share"] > 0.9
    duration = _printed(drift["words"], "s")
    assert _printed(drift["words"], "kPa") == pytest.approx(3e3 * duration, rel=0.2)


def test_viscosity_that_differs_at_one_current_is_a_parameter_split_by_current():
    """mu 30 % higher in the 2 A tests (a post-yield viscosity rising with the field, which the
    model's one mu cannot follow; a yield stress changed at one current is not a clue here, because
    tau_y_1a and i_sat together follow any yield stress at two currents)."""
    runs, ps, preds = _base()
    stronger = ps.copy()
    stronger.values["mu_pa_s"] = 1.3 * ps["mu_pa_s"]
    at_2a = [r for r in runs if r.name.endswith("_i2")]
    other = S.simulate(stronger, at_2a, max_step_s=MAX_STEP_S)

    def add(r, p, pf, pg, f, t0):
        if r.name in other:
            q = other[r.name]
            return q.p_fluid_pa.copy(), q.p_gas_pa.copy(), q.force_n.copy()
        return pf, pg, f

    # the current step reaches 2 A within a test: it is left out, so "at 2 A" is what was changed
    found, left, _ = _clues(add, 5, leave_out=("current_step_v0.1_i0.5_to2",))
    assert "p_fluid" in left
    families = [c["family"] for c in _of(found, "p_fluid")]
    assert "param mu_pa_s by current" in families[:3], families
    clue = next(c for c in found if c["family"] == "param mu_pa_s by current")
    assert "at 2 A" in clue["words"]
    # the viscosity the 2 A tests would need, in Pa s (not a percentage of the fitted value)
    assert clue["unit"] == "Pa s"
    assert clue["estimate"]["2 A"] == pytest.approx(1.3 * ps["mu_pa_s"], rel=0.2)
    assert _printed(clue["words"], "Pa s") == pytest.approx(1.3 * ps["mu_pa_s"], rel=0.2)
    assert "%" not in clue["words"]


def test_coulomb_friction_on_the_force_is_named():
    found, left, _ = _clues(_coulomb, 6)
    assert "force" in left
    top = _of(found, "force")
    assert top[0]["family"] == "friction Coulomb", [c["family"] for c in top]
    assert top[0]["estimate"] == pytest.approx(300.0, rel=0.15)
    assert _printed(top[0]["words"], "N") == pytest.approx(300.0, rel=0.2)


def _offset_in_one_test(r, p, pf, pg, f, t0):
    return (pf + 25e3 if r.name == "sinusoid_a25mm_f1_i0" else pf), pg, f


def test_an_offset_in_one_test_is_a_sensor_offset_by_test_in_kpa():
    found, left, _ = _clues(_offset_in_one_test, 9)
    assert "p_fluid" in left
    top = _of(found, "p_fluid")
    families = [c["family"] for c in top]
    assert "sensor offset p_fluid by test" in families[:3], families
    clue = top[families.index("sensor offset p_fluid by test")]
    assert "sinusoid_a25mm_f1_i0" in clue["words"]
    assert _printed(clue["words"], "kPa") == pytest.approx(25.0e3, rel=0.2)


def test_a_gas_exponent_that_differs_in_one_test_is_given_as_that_exponent():
    """The sinusoid's gas at exponent 1.20 (the others at the fitted 1.33): the clue gives the
    exponent that test would need, not a percentage of the fitted one."""
    runs, ps, _preds = _base()
    other_ps = ps.copy(m_poly=1.20)
    name = "sinusoid_a25mm_f1_i0"
    other = S.simulate(other_ps, [r for r in runs if r.name == name], max_step_s=MAX_STEP_S)[name]

    def add(r, p, pf, pg, f, t0):
        if r.name == name:
            return other.p_fluid_pa.copy(), other.p_gas_pa.copy(), other.force_n.copy()
        return pf, pg, f

    found, left, _ = _clues(add, 10)
    assert "p_gas" in left
    clue = next(c for c in found if c["family"] == "param m_poly by test" and name in c["words"])
    assert clue["unit"] == "1" and "%" not in clue["words"]
    assert "the gas exponent would have to be" in clue["words"]
    assert float(clue["words"].split("would have to be ")[1].split()[0]) == pytest.approx(1.20, rel=0.2)
    assert clue["estimate"] == pytest.approx(1.20, abs=0.05)


def test_no_clue_at_the_noise_floor():
    """Nothing added: nothing is unexplained, and forced onto every channel the terms' shares stay
    far below MIN_CLUE_SHARE (the best is about 1 %), so no clue comes out."""
    found, left, (camp, yfit, x, ps, preds) = _clues(lambda r, p, pf, pg, f, t0: (pf, pg, f), 7,
                                                    channels=["p_fluid", "p_gas", "force"])
    assert left == []
    assert found == []
    loose = C.find_clues(camp, camp.y, yfit, x, S.BASE_FREE, ps, preds, ["p_fluid", "p_gas", "force"],
                         D.score_test, min_share=0.0, alpha=1e9)
    assert loose and max(c["share"] for c in loose) < C.MIN_CLUE_SHARE


def test_clues_are_json_and_print_under_a_hint_heading():
    found, _left, _ = _clues(_lag_3ms, 2)
    assert {"channel", "family", "term", "share", "stat", "p_value", "estimate", "words"} <= set(found[0])
    assert json.loads(json.dumps(found)) == found
    lines = C.describe(found)
    assert "hints, not a verdict" in lines[0]
    assert any("sensor lag p_fluid" in ln for ln in lines[1:])
    assert C.describe([]) == []


def test_diagnosis_lists_clues_only_for_a_misfit_and_can_skip_them():
    """Through the diagnosis (baseline only, max_effects=0): a 3 ms lag on p_fluid leaves p_fluid
    unexplained and verdict.clues names the lag; with clues=False the list is empty."""
    meas = _measure(_lag_3ms, 8)
    start = load_parameter_set("identified")
    res = D.diagnose(meas, start, effects=["minor_loss"], max_effects=0, base_nfev=12)
    v = res["verdict"]
    assert "p_fluid" in [u["channel"] for u in v["unexplained"]]
    fams = [c["family"] for c in v["clues"] if c["channel"] == "p_fluid"]
    assert "sensor lag p_fluid" in fams[:3], fams
    assert "clues" in res["settings"]["timing_s"] and "remainder" in res["settings"]["timing_s"]
    text = D.format_result(res)
    assert "clues (hints, not a verdict" in text
    res2 = D.diagnose(meas, start, effects=["minor_loss"], max_effects=0, base_nfev=12, clues=False)
    assert res2["verdict"]["clues"] == []
    assert res2["verdict"]["unexplained"]
