"""`mr-strut simulate` with bags: a recorded bag as the excitation, a new bag as the output that
the workbench reads back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mr_strut_model.cli import main
from mr_strut_model.excitation import constant_velocity
from mr_strut_model.io_csv import read_columns, write_columns
from mr_strut_model.params import load_parameter_set
from mr_strut_model.strut import StrutModel
from mr_strut_model.workbench.diagnose import load_runs
from mr_strut_model.workbench.loading import load_source

ROOT = Path(__file__).resolve().parents[1]
REF_BAG = ROOT / "bags" / "quasi_steady_v0.4_i1"
OUT_COLUMNS = ["time_s", "displacement_m", "current_a", "velocity_m_s", "p_fluid_pa", "p_gas_pa", "force_n"]


@pytest.fixture(scope="module")
def excitation(tmp_path_factory) -> Path:
    r = constant_velocity(0.1, 1.0, stroke_m=0.02)
    path = tmp_path_factory.mktemp("exc") / "stroke.csv"
    # 7,107 samples (3 x 23 x 103): the bag gets frames of 3 samples, the most that divide the run
    n = 7107
    write_columns(path, {"time_s": r.time_s[:n], "displacement_m": r.displacement_m[:n],
                         "current_a": r.current_a[:n], "velocity_m_s": r.velocity_m_s[:n]})
    return path


def test_a_simulated_bag_reads_back_as_the_csv_prediction(tmp_path, excitation, capsys):
    assert main(["simulate", str(excitation), "--out", str(tmp_path / "pred.csv")]) == 0
    assert main(["simulate", str(excitation), "--out", str(tmp_path / "pred_bag")]) == 0
    csv = read_columns(tmp_path / "pred.csv", OUT_COLUMNS)
    (run,) = load_runs([str(tmp_path / "pred_bag")], raw_displacement=True)
    for c, got in (("time_s", run.time_s), ("displacement_m", run.displacement_m), ("current_a", run.current_a),
                   ("velocity_m_s", run.velocity_m_s), ("p_fluid_pa", run.p_fluid_pa),
                   ("p_gas_pa", run.p_gas_pa), ("force_n", run.force_n)):
        np.testing.assert_array_equal(got, csv[c], err_msg=c)
    assert run.meta["generator"] == "mr-strut simulate" and run.meta["params"] == "identified"
    # validating the bag against the parameters that made it, driven as simulate drove it
    # (displacement as recorded): nothing left to explain beyond the step (the workbench predicts
    # at the chamber pole's stable step, <= 100 us; simulate at the 25 us reference step)
    js = tmp_path / "v.json"
    assert main(["validate", str(tmp_path / "pred_bag"), "--no-fit", "--quiet", "--raw-displacement",
                 "--json", str(js)]) == 0
    (test,) = json.loads(js.read_text())["tests"]
    assert max(test["nrmse"].values()) < 1e-6, test["nrmse"]


def test_a_recorded_bag_drives_the_model_with_its_measured_inputs(tmp_path):
    assert main(["simulate", str(REF_BAG), "--out", str(tmp_path / "ref.csv"), "--params", "initial"]) == 0
    got = read_columns(tmp_path / "ref.csv", OUT_COLUMNS)
    (run,) = load_source(REF_BAG, denoise_displacement=False)
    want = StrutModel(load_parameter_set("initial")).simulate(run.time_s, run.displacement_m, run.velocity_m_s,
                                                              run.current_a)
    np.testing.assert_array_equal(got["displacement_m"], run.displacement_m)  # as measured, not denoised
    for c in ("p_fluid_pa", "p_gas_pa", "force_n"):
        np.testing.assert_array_equal(got[c], getattr(want, c), err_msg=c)


def test_an_existing_output_bag_is_refused_and_left_alone(tmp_path, excitation, capsys):
    out = tmp_path / "pred_bag"
    assert main(["simulate", str(excitation), "--out", str(out)]) == 0
    before = sorted((p.name, p.stat().st_size) for p in out.iterdir())
    capsys.readouterr()
    assert main(["simulate", str(excitation), "--out", str(out), "--params", "initial"]) == 2
    err = capsys.readouterr().err
    assert f"{out}: exists" in err and err.count("\n") == 1
    assert sorted((p.name, p.stat().st_size) for p in out.iterdir()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pred_bag"]  # no temporary left


def test_a_bag_without_a_run_is_refused_and_nothing_written(tmp_path, capsys):
    src = ROOT / "tests" / "fixtures" / "rosbag2"
    bag = next(p.parent for p in sorted(src.rglob("metadata.yaml")) if "wrong" not in str(p))
    assert main(["simulate", str(bag), "--out", str(tmp_path / "x.csv")]) == 2
    assert "no daq/frames topic" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
