"""The sim twin obeys physics: its truth never puts the liquid in tension.

Every truth the twin runs has the vapour-pressure floor (the ``cavitation`` effect's physics),
whatever effects its config names; the model side still adds or leaves out ``cavitation`` as an
effect.  Checked on the 3 Hz half-sine at 1 A (25 mm amplitude), the test that drives chamber 2
furthest below atmosphere, for the baseline truth, each effect alone and the packaged configs.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from mr_strut_hw.errors import HwConfigError
from mr_strut_hw.protocols import by_name
from mr_strut_hw.twin import CH, FLOOR_EFFECT, Twin, load_truth
from mr_strut_model.effects import all_effects, get_effect
from mr_strut_model.params import load_parameter_set
from mr_strut_model.workbench.demo import plausible_magnitude

HALF_SINE = "half_sine_a25mm_f3_i1"
P_VAP_PA = 2.0e3  # absolute floor the configs below set


def _truth_yaml(path, effects, parameters, p_vap_pa=P_VAP_PA):
    params = {k: {"value": float(v)} for k, v in parameters.items()}
    if p_vap_pa is not None:
        params["p_vap_pa"] = {"value": float(p_vap_pa)}
    data = {"truth": {"params": "identified", "effects": list(effects), "parameters": params,
                      "form": "mass", "max_step_s": 2.5e-5},
            "sensor": {"seed": 0, "channels": {}}}
    path.write_text(yaml.safe_dump(data))
    return path


def _absolute_pressures(cfg):
    """The twin's chamber pressures [Pa absolute] over the half-sine, ideal sensor."""
    proto = by_name(HALF_SINE)
    block = Twin(cfg).step(proto.x_demand_m, proto.v_demand_m_s, proto.current_a)
    p_atm = cfg.params.values["p_atm_pa"]
    return block[CH["p_fluid_pa"]] + p_atm, block[CH["p_gas_pa"]] + p_atm


def _truths():
    cases = [("baseline", [], {})]
    for name in sorted(all_effects()):
        eff = get_effect(name)
        mags = plausible_magnitude(name)
        if not mags and eff.strength:
            mags = {eff.strength: next(p.default for p in eff.parameters if p.name == eff.strength)}
        mags.pop("p_vap_pa", None)
        cases.append((name, [name], mags))
    return cases


@pytest.mark.parametrize("label, effects, parameters", _truths(), ids=[c[0] for c in _truths()])
def test_every_truth_keeps_the_liquid_above_its_vapour_pressure(tmp_path, label, effects, parameters):
    cfg = load_truth(_truth_yaml(tmp_path / f"truth_{label}.yaml", effects, parameters), ideal_sensor=True)
    assert FLOOR_EFFECT in cfg.physics_params.effects
    assert cfg.params.effects == tuple(effects), "the config's own effects stay as written"
    p_fluid, p_gas = _absolute_pressures(cfg)
    assert np.all(np.isfinite(p_fluid)) and np.all(np.isfinite(p_gas))
    offset = cfg.physics_params.values.get("offset_fluid_pa", 0.0)  # a transducer offset is no pressure
    assert float(np.min(p_fluid - offset)) >= P_VAP_PA - 1e-6, f"{label}: chamber 2 in tension"
    assert float(np.min(p_gas)) >= P_VAP_PA - 1e-6, f"{label}: chamber 1 in tension"


def test_the_floor_acts_where_the_baseline_would_go_into_tension(tmp_path):
    """Without the floor the same excitation drives chamber 2 well below 0 Pa absolute, so the
    checks above measure the floor rather than a test too gentle to reach it."""
    cfg = load_truth(_truth_yaml(tmp_path / "t.yaml", [], {}), ideal_sensor=True)
    proto = by_name(HALF_SINE)
    from mr_strut_model.strut import StrutModel

    free = StrutModel(cfg.params, max_step_s=cfg.max_step_s).simulate(
        np.arange(proto.n) / proto.fs_hz, proto.x_demand_m, proto.v_demand_m_s, proto.current_a)
    assert float(np.min(free.p_fluid_pa)) + cfg.params.values["p_atm_pa"] < -0.5e6
    p_fluid, _ = _absolute_pressures(cfg)
    assert np.count_nonzero(p_fluid < P_VAP_PA + 1.0) > 10, "the floor holds chamber 2 for a while"


@pytest.mark.parametrize("spec", ["truth_default.yaml", "truth_ideal.yaml", "truth_reference.yaml"])
def test_packaged_truths_have_the_floor(spec):
    cfg = load_truth(spec, ideal_sensor=True)
    assert FLOOR_EFFECT not in cfg.params.effects and FLOOR_EFFECT in cfg.physics_params.effects
    assert cfg.describe()["vapour_pressure_pa"] == cfg.vapour_pressure_pa > 0.0
    p_fluid, p_gas = _absolute_pressures(cfg)
    assert min(float(np.min(p_fluid)), float(np.min(p_gas))) >= cfg.vapour_pressure_pa - 1e-6


def test_the_demos_truth_has_the_floor(tmp_path):
    """The truth `mr-strut demo` writes for the twin (its hidden effect, moved baseline values)."""
    from mr_strut_model.workbench import demo

    path = tmp_path / "truth.yaml"
    demo.write_truth_yaml(demo.truth_parameters(["minor_loss"]), path, seed=0)
    cfg = load_truth(path, ideal_sensor=True)
    assert cfg.params.effects == ("minor_loss",) and FLOOR_EFFECT in cfg.physics_params.effects
    p_fluid, p_gas = _absolute_pressures(cfg)
    assert min(float(np.min(p_fluid)), float(np.min(p_gas))) >= cfg.vapour_pressure_pa - 1e-6


def test_the_model_side_keeps_cavitation_as_an_effect():
    assert FLOOR_EFFECT not in load_parameter_set("identified").effects
    cfg = load_truth("truth_default.yaml")
    assert FLOOR_EFFECT not in cfg.params.effects


@pytest.mark.parametrize("p_vap", [0.0, -1.0e9, -5.0e4])
def test_a_truth_that_would_carry_tension_is_refused(tmp_path, p_vap):
    with pytest.raises(HwConfigError, match="vapour pressure"):
        load_truth(_truth_yaml(tmp_path / "t.yaml", [], {}, p_vap_pa=p_vap))
    with pytest.raises(HwConfigError, match="vapour pressure"):
        load_truth(_truth_yaml(tmp_path / "c.yaml", ["cavitation"], {}, p_vap_pa=p_vap))
