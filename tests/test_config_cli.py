"""Bad input and the simulate command: one line naming the key or row, exit 2, no output."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mr_strut_model.cli import main
from mr_strut_model.io_csv import write_columns
from mr_strut_model.params import CONFIG_DIR, ConfigError, load_parameter_set

ROOT = Path(__file__).resolve().parents[1]


def _identified_text() -> str:
    return (CONFIG_DIR / "identified.yaml").read_text()


@pytest.mark.parametrize("edit, needle", [
    (lambda s: s.replace("  beta_pa:      {value: 0.3e+9,   provenance: paper}\n", ""),
     "missing parameter 'beta_pa'"),
    (lambda s: s.replace("value: 0.14,", "value: -0.14,"), "'mu_pa_s' = -0.14 is out of bounds; allowed [0.001, 5]"),
    (lambda s: s.replace("value: 0.14,", "value: .nan,"), "'mu_pa_s' = nan is not finite"),
    (lambda s: s.replace("value: 1.33,", "value: 7.0,"), "'m_poly' = 7 is out of bounds; allowed [1, 1.67]"),
    (lambda s: s.replace("effects: []", "effects: [warp_drive]"), "unknown effect 'warp_drive'"),
    # a typo for effects: refused with the known keys named, not run as "effects none"
    (lambda s: s.replace("effects: []", "effect: [minor_loss]"),
     "unknown top-level key 'effect'; a parameter file has only parameters and effects"),
    (lambda s: s + "notes: mine\nfit: true\n", "unknown top-level keys 'notes', 'fit'"),
    (lambda s: s, None),
])
def test_bad_config_refused_with_key_and_range(tmp_path, edit, needle):
    text = edit(_identified_text())
    if needle is None:  # an unknown key under parameters
        text = text.replace("parameters:\n", "parameters:\n  bogus_key: 1.0\n", 1)
        needle = "unknown parameter 'bogus_key'"
    cfg = tmp_path / "p.yaml"
    cfg.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_parameter_set(cfg)
    msg = str(exc.value)
    assert needle in msg and str(cfg) in msg and "\n" not in msg


def _excitation(tmp_path, rows=2000, name="in.csv", **overrides):
    t = np.arange(rows) / 1e4
    cols = {"time_s": t, "displacement_m": 0.05 * t, "current_a": np.full(rows, 0.5)}
    cols.update(overrides)
    path = tmp_path / name
    write_columns(path, cols)
    return path


def test_simulate_cli_bad_rows(tmp_path, capsys):
    out = tmp_path / "out.csv"
    t = np.arange(100) / 1e4
    bad_t = t.copy()
    bad_t[41] = bad_t[40]
    x = 0.05 * t
    x_nan = x.copy()
    x_nan[17] = np.nan
    x_mm = 1e3 * 0.6 * t  # 0 .. 59 mm, logged in mm
    cases = [
        (_excitation(tmp_path, 100, name="t.csv", time_s=bad_t), "row 42: time_s does not increase"),
        (_excitation(tmp_path, 100, name="mm.csv", displacement_m=x_mm),
         "row 3: displacement_m 0.12 m is outside the stroke, 0 .. 0.06 m (stroke_m) (in mm?)"),
        (_excitation(tmp_path, 100, name="ext.csv", displacement_m=-100 * x),  # 0 .. -50 mm
         "row 8: displacement_m -0.0035 m is outside the stroke, 0 .. 0.06 m (stroke_m) (extension-positive?)"),
        (_excitation(tmp_path, 100, name="nan.csv", displacement_m=x_nan),
         "row 18 column displacement_m: nan is not finite"),
    ]
    for path, needle in cases:
        assert main(["simulate", str(path), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and str(path) in err and len(err.splitlines()) == 1
        assert not out.exists()
    missing = tmp_path / "missing.csv"
    missing.write_text("time_s,current_a\n0,1\n0.0001,1\n")
    assert main(["simulate", str(missing), "--out", str(out)]) == 2
    assert "missing column(s) displacement_m" in capsys.readouterr().err
    assert not out.exists()


def test_simulate_cli_matches_library_and_sets(tmp_path):
    """`mr-strut simulate` as a separate process writes what StrutModel predicts."""
    src = _excitation(tmp_path)
    out = tmp_path / "out.csv"
    cmd = [sys.executable, "-m", "mr_strut_model.cli", "simulate", str(src), "--out", str(out),
           "--params", "identified", "--set", "mu_pa_s=0.2"]
    env = {"PYTHONPATH": str(ROOT / "src" / "mr_strut_model"), "PATH": "/usr/bin:/bin", "HOME": str(Path.home())}
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    data = np.genfromtxt(out, delimiter=",", names=True)
    from mr_strut_model.io_csv import read_excitation
    from mr_strut_model.strut import StrutModel

    run = read_excitation(src)
    pred = StrutModel(load_parameter_set("identified", overrides={"mu_pa_s": 0.2})).simulate(
        run.time_s, run.displacement_m, run.velocity_m_s, run.current_a)
    np.testing.assert_allclose(data["p_fluid_pa"], pred.p_fluid_pa, rtol=1e-12)
    np.testing.assert_allclose(data["force_n"], pred.force_n, rtol=1e-12)
    # the higher viscosity shows: steady dP at 0.05 m/s exceeds the identified prediction
    base = StrutModel(load_parameter_set("identified")).simulate(run.time_s, run.displacement_m,
                                                                 run.velocity_m_s, run.current_a)
    assert (pred.p_fluid_pa - pred.p_gas_pa)[-1] > (base.p_fluid_pa - base.p_gas_pa)[-1]


def test_every_value_has_provenance():
    for spec in ("initial", "identified"):
        ps = load_parameter_set(spec)
        assert set(ps.provenance.values()) <= {"paper", "derived", "assumed"}
        assert set(ps.provenance) == set(ps.values)
    assert load_parameter_set("initial")["beta_pa"] == 1.7e9
    assert load_parameter_set("identified")["tau_y_1a_pa"] == 43e3
    assert load_parameter_set("identified").tau_ss_pa(1.0) == pytest.approx(43e3)
    assert load_parameter_set("identified").tau_ss_pa(2.0) == pytest.approx(65e3, rel=0.01)


def test_simulate_cli_refuses_a_prediction_that_is_not_finite(tmp_path, capsys, monkeypatch):
    """A prediction that goes NaN (parameters far outside the rig's) is reported with its row, not written."""
    from mr_strut_model import strut

    real = strut.StrutModel.simulate

    def diverging(self, *args, **kwargs):
        pred = real(self, *args, **kwargs)
        pred.p_gas_pa[1234:] = np.nan
        return pred

    monkeypatch.setattr(strut.StrutModel, "simulate", diverging)
    path, out = _excitation(tmp_path), tmp_path / "out.csv"
    assert main(["simulate", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{path}: the prediction is not finite from row 1235 (t = 0.1234 s)" in err and len(err.splitlines()) == 1
    assert not out.exists()
