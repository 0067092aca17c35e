"""A fit that says when it is in trouble (workbench/trouble.py): a parameter at a bound, a stage
estimate far from the joint fit, a parameter that would have to differ between tests."""

from __future__ import annotations

from mr_strut_model.excitation import constant_velocity, sinusoid, stationary
from mr_strut_model.params import load_parameter_set
from mr_strut_model.workbench import demo, trouble
from mr_strut_model.workbench import diagnose as D
from mr_strut_model.workbench.identify import identify


def test_a_gas_exponent_the_bounds_cannot_hold_is_a_trouble():
    """The truth's gas at exponent 1.9, beyond m_poly's range (1-1.67): the fit ends at the bound,
    and that is named, not passed over."""
    truth = demo.truth_parameters(())
    truth.values["m_poly"] = 1.9  # past the declared bound, as a strut the paper's law does not describe
    fs = 2000.0
    runs = demo.synthesize(truth, [stationary(step_m=10e-3, top_m=40e-3, hold_s=0.5, fs_hz=fs),
                                   sinusoid(0.02, 0.5, 0.5, fs_hz=fs),
                                   constant_velocity(0.1, 1.0, stroke_m=0.04, fs_hz=fs)], seed=3)
    res = identify(runs, load_parameter_set("identified"), progress=False)
    found = trouble.at_bounds(res.params, res.free)
    hit = [t for t in found if t["parameter"] == "m_poly"]
    assert hit and hit[0]["side"] == "upper" and hit[0]["bound"] == 1.67, found
    assert "at its upper bound" in hit[0]["words"]
    assert "m_poly (at bound)" in trouble.verdict_line(found)


def test_an_effect_switched_off_is_no_trouble_and_an_inside_value_is_none():
    ps = load_parameter_set("identified", ["gas_heat_transfer", "minor_loss"])
    ps.set("tau_th_s", 1.0e6)  # the upper bound, and the neutral value: no heat exchange
    ps.set("k_minor", 0.0)     # the lower bound, and neutral: no minor loss
    assert trouble.at_bounds(ps, ["mu_pa_s", "m_poly", "tau_th_s", "k_minor"]) == []
    ps.set("mu_pa_s", 5.0 * 0.999)  # within 0.5 % of the log range below the 5 Pa s bound
    assert [t["parameter"] for t in trouble.at_bounds(ps, ["mu_pa_s"])] == ["mu_pa_s"]
    assert trouble.verdict_line([]) is None and trouble.lines([]) == []
    # a linear range from a far sentinel ("off") to 100 kPa: 6.5 kPa is nowhere near its top
    cav = load_parameter_set("identified", ["cavitation"])
    cav.set("p_vap_pa", 6491.0)
    assert trouble.at_bounds(cav, ["p_vap_pa"]) == []
    cav.set("p_vap_pa", 0.9999e5)
    assert [t["side"] for t in trouble.at_bounds(cav, ["p_vap_pa"])] == ["upper"]


def test_stage_and_clue_troubles_and_the_diagnosis_printout():
    cons = [{"stage": "stationary", "parameter": "va0_m3", "stage_value": 9.5e-5, "joint_value": 7.0e-5,
             "z": 12.0, "disagree": True},
            {"stage": "sinusoid", "parameter": "m_poly", "stage_value": 1.2, "joint_value": 1.2, "z": 0.1,
             "disagree": False}]
    st = trouble.stage_disagreements(cons)
    assert [t["parameter"] for t in st] == ["va0_m3"] and "12.0 standard errors" in st[0]["words"]
    clues = [{"family": "param m_poly by test", "words": "the gas exponent would have to be 1.02 (m_poly) in "
              "test a, against 1.2 in the others"},
             {"family": "sensor lag p_fluid", "words": "p_fluid lags the model by 3 ms"}]
    diff = trouble.differing_parameters(clues)
    assert [t["parameter"] for t in diff] == ["m_poly"] and "does not serve every test" in diff[0]["words"]
    res = {"candidates": [], "ladder": [],
           "verdict": {"missing": [], "ambiguous": [], "unexplained": [], "clues": [], "likely_proxies": [],
                       "troubles": st + diff, "baseline_reliable": False}}
    text = D.format_result(res)
    assert "trouble: va0_m3: the stationary stage gives" in text
    assert "the baseline is unreliable until this is resolved: va0_m3 (stage disagrees), m_poly (differs " \
           "between tests)" in text
