"""The drop's current laws and sweep (mr_strut_controller.drop_laws, drop_sweep) and `mr-strut drop`.

In `make test`: the absorber's force target, the lag compensation at one design point (a test
that fails if compensation stops helping at 1.8 ms), the command's outputs and errors.  The
sweep's claims (docs/drop.md) are `full`.
"""

from __future__ import annotations

import json

import pytest

from mr_strut_controller.drop_laws import DropAbsorber, StaticForce, drop_config
from mr_strut_controller.drop_sweep import EFFICIENCY_GOAL, Strategy, run_drop, summarise, sweep
from mr_strut_controller.valve_inverse import ValveInverse
from mr_strut_model import cli
from mr_strut_model.drop.gear import lab_gear
from mr_strut_model.drop.merit import merit
from mr_strut_model.drop.struts import ModelStrut
from mr_strut_model.params import load_parameter_set
from mr_strut_model.strut import StrutModel


@pytest.fixture(scope="module")
def ps():
    return load_parameter_set("identified")


@pytest.fixture(scope="module")
def model(ps):
    return StrutModel(ps)


def test_static_force_is_the_strut_models_at_rest(model):
    """Tabulated from the model (compressible fluid: 8 % below the incompressible gas law's at
    55 mm with beta = 0.3 GPa), interpolated to 0.1 % between its 1 mm points."""
    gas = StaticForce(model)
    for x in (0.0, 0.0305, 0.055):
        assert gas(x) == pytest.approx(ModelStrut(model).force_at_rest_n(x), rel=1e-3)
    assert gas(0.055) > 4.0 * gas(0.0)


def test_target_is_the_flattest_constant_force(ps, model):
    ctl = DropAbsorber(drop_config(100.0), ValveInverse.from_params(ps), StaticForce(model), net_weight_n=300.0)
    ke = 0.5 * 100.0 * 0.8 ** 2
    f = ctl.target_force_n(0.0, 0.8)
    s = (ke) / (f - 300.0)  # the stroke the constant force takes for the energy at hand
    assert ctl.gas(s) == pytest.approx(f, rel=1e-6)  # it ends where the gas spring alone carries it
    assert s < ctl.cfg.absorber_x_end_m
    # near the end of the stroke the stroke left decides: F s = ke + W s
    x = 0.05
    f_end = ctl.target_force_n(x, 1.2)
    assert f_end == pytest.approx(0.5 * 100.0 * 1.2 ** 2 / (ctl.cfg.absorber_x_end_m - x) + 300.0, rel=1e-12)


def test_lag_compensation_helps_at_1_8_ms(model):
    """With the strut's 1.8 ms yield-stress lag, the compensated absorber absorbs the drop with a
    flatter force (higher efficiency) and a lower peak than the same law uncompensated."""
    gear = lab_gear(100.0, 1.0)
    on = merit(run_drop(model, gear, Strategy("absorber", lag_s=1.8e-3, compensate=True)))
    off = merit(run_drop(model, gear, Strategy("absorber", lag_s=1.8e-3, compensate=False)))
    assert on.efficiency > off.efficiency + 0.01
    assert on.peak_force_n < off.peak_force_n
    assert not on.bottomed and on.efficiency >= EFFICIENCY_GOAL
    assert on.energy_residual_rel < 1e-6


def test_drop_command_writes_its_directory_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "drop"
    args = ["drop", "--out", str(out), "--masses", "100", "--sink-speeds", "0.4", "--currents", "0", "--quiet"]
    assert cli.main(args) == 0
    doc = json.loads((out / "drop.json").read_text())
    assert doc["generator"] == "mr-strut drop" and len(doc["points"]) == 1
    res = doc["points"][0]["results"]
    assert {"passive 0 A", "ideal absorber", "absorber, lag 1.8 ms, compensated",
            "absorber, lag 1.8 ms, uncompensated", "absorber, lag 5 ms, compensated"} <= set(res)
    for name in ("force_stroke.png", "force_current_time.png", "efficiency_sink_speed.png", "lag_cost.png",
                 "table.txt"):
        assert (out / name).stat().st_size > 0
    assert "absorber: efficiency" in capsys.readouterr().out
    before = (out / "drop.json").read_text()
    assert cli.main(args) == 2  # exists: refused without --force, nothing touched
    assert "--force" in capsys.readouterr().err
    assert (out / "drop.json").read_text() == before


@pytest.mark.parametrize(("extra", "what"), [(["--masses", "heavy"], "--masses"),
                                             (["--currents", "0,5"], "i_max_a"),
                                             (["--sink-speeds", "0"], "> 0")])
def test_drop_command_bad_input_is_one_line(tmp_path, capsys, extra, what):
    out = tmp_path / "drop"
    assert cli.main(["drop", "--out", str(out), "--quiet", *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and what in err[0] and err[0].startswith("mr-strut drop: error:")
    assert not out.exists()


def test_an_existing_foreign_directory_is_refused(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep")
    assert cli.main(["drop", "--out", str(out), "--force", "--quiet"]) == 2
    assert (out / "notes.txt").read_text() == "keep"
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@pytest.mark.full
def test_the_sweep_shows_what_the_absorber_buys(ps):
    """5+ sink speeds x 2 masses: the absorber keeps efficiency >= 0.85 and never bottoms; the
    passive current best at the design point (the limit landing) falls short off it; the
    compensation helps at 1.8 ms at every point."""
    currents = (0.0, 0.5, 1.0, 1.5, 2.0, 2.39)
    res = sweep(ps, lags_s=(1.8e-3,), currents_a=currents)
    s = summarise(res["points"], currents)
    assert len(res["points"]) >= 10
    assert s["absorber_meets_goal"] and s["absorber_bottomed"] == 0
    assert s["absorber_min_efficiency"] >= EFFICIENCY_GOAL
    assert s["design_current_points_short"] >= 1 and s["design_current_min_efficiency"] < EFFICIENCY_GOAL
    for p in res["points"]:
        on = p["results"]["absorber, lag 1.8 ms, compensated"]
        off = p["results"]["absorber, lag 1.8 ms, uncompensated"]
        assert on["efficiency"] > off["efficiency"], p["sink_speed_m_s"]
