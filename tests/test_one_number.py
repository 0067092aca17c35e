"""One campaign NRMSE everywhere: validate's JSON, diagnose's ladder, the report's table and the
demo's printout give the same number for the same campaign and model (docs/statistics.md)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import yaml

from mr_strut_model.cli import main as cli_main
from mr_strut_model.params import MODEL_PARAMETERS
from mr_strut_model.workbench import demo, report
from mr_strut_model.workbench.diagnose import diagnose, ladder_parameter_sets
from mr_strut_model.workbench.loading import load_campaign

CHANNELS = ("p_fluid", "p_gas", "force")
# no stationary test: the parameter file a ladder step is written to then says everything about
# how each test is simulated (the holds' gas exponent is not a parameter)
SUBSET = ("quasi_steady_v0.03_i2", "quasi_steady_v0.1_i0", "quasi_steady_v0.4_i1", "half_sine_a25mm_f3_i1",
          "sinusoid_a25mm_f0.5_i0.5")


def _write_params(ps, path) -> None:
    """A parameter file of a model (every model parameter, its effects and their parameters)."""
    names = {p.name for p in MODEL_PARAMETERS}
    from mr_strut_model.effects import declared_parameters

    names |= {p.name for p in declared_parameters(ps.effects)}
    doc = {"effects": list(ps.effects), "parameters": {k: float(v) for k, v in ps.values.items() if k in names}}
    path.write_text(yaml.safe_dump(doc))


@pytest.fixture(scope="module")
def diagnosed(tmp_path_factory):
    truth = demo.truth_parameters(["minor_loss"])
    planned = [r for r in demo.compact_campaign() if r.name in SUBSET]
    assert len(planned) == len(SUBSET)
    d = tmp_path_factory.mktemp("one") / "campaign"
    demo._write_csv_campaign(demo.synthesize(truth, planned, seed=3), d)
    runs = load_campaign([str(d)])  # what every command reads from these files
    res = diagnose(runs, effects=["minor_loss", "seal_friction"], max_effects=1, base_nfev=10, refit_nfev=6,
                   polish_nfev=6, heldout=False)
    assert [s["model"] for s in res["ladder"]][:1] == ["baseline"] and len(res["ladder"]) == 2
    # the hidden minor loss is what the diagnosis names, and nothing is left above the noise
    assert res["verdict"]["missing"] == ["minor_loss"]
    assert res["verdict"]["unexplained"] == []
    return d, runs, res


def test_validate_gives_the_diagnosis_ladder_numbers(diagnosed, tmp_path):
    d, _runs, res = diagnosed
    for k, (label, ps) in enumerate(ladder_parameter_sets(res)):
        pfile = tmp_path / f"step{k}.yaml"
        _write_params(ps, pfile)
        out = tmp_path / f"v{k}.json"
        assert cli_main(["validate", str(d), "--no-fit", "--params", str(pfile), "--json", str(out), "--quiet"]) == 0
        got = json.loads(out.read_text())["overall"]
        want = res["ladder"][k]["nrmse"]
        for c in CHANNELS:
            assert got["nrmse"][c] == pytest.approx(want[c], abs=1e-9), (label, c)
            assert got["fit_percent"][c] == pytest.approx(100.0 * (1.0 - want[c]), abs=1e-7)


def test_report_and_demo_print_the_diagnosis_ladder(diagnosed, tmp_path):
    _d, runs, res = diagnosed
    out = tmp_path / "rep"
    report.write_report(runs, out, diagnosis=res)
    lad = json.loads((out / "ladder.json").read_text())
    assert "differ" not in lad["note"]
    cells = [float(v) for v in re.findall(r"data-nrmse='([^']+)'", (out / "index.html").read_text())]
    want = [s["nrmse"][c] for s in res["ladder"] for c in CHANNELS]
    assert len(cells) == len(want) and np.max(np.abs(np.array(cells) - np.array(want))) <= 1e-9
    # the demo prints the diagnosis' ladder rows, to the digits it shows
    printed = demo.ladder_lines(demo.ladder_rows(res))[1:]
    for line, step in zip(printed, res["ladder"], strict=True):
        nums = [float(v) for v in line.split()[-3:]]
        assert nums == pytest.approx([round(step["nrmse"][c], 4) for c in CHANNELS], abs=5e-5)


def _ladder_checks(v: dict, diag: dict) -> None:
    """validate --effects minor_loss reaches the diagnosis' final p_fluid NRMSE (within 5 %) and
    adding the effect lowers no test's fit by more than 0.5 points."""
    base, added = v["ladder"]
    final = diag["ladder"][-1]["nrmse"]["p_fluid"]
    assert added["overall"]["nrmse"]["p_fluid"] <= 1.05 * final, (added["overall"]["nrmse"], final)
    for name, t in base["tests"].items():
        for ch, before in t["fit_percent"].items():
            after = added["tests"][name]["fit_percent"][ch]
            assert after >= before - 0.5, (name, ch, before, after)


def test_validate_effects_reaches_the_diagnosis_fit(diagnosed, tmp_path):
    d, _runs, res = diagnosed
    out = tmp_path / "v.json"
    assert cli_main(["validate", str(d), "--effects", "minor_loss", "--json", str(out), "--quiet"]) == 0
    _ladder_checks(json.loads(out.read_text()), res)


@pytest.mark.full
def test_validate_effects_reaches_the_demo_diagnosis(tmp_path):
    """The demo's own campaign (minor loss hidden) and its diagnosis, as a user runs them."""
    out = tmp_path / "demo"
    assert cli_main(["demo", "--out", str(out), "--quiet"]) == 0
    diag = json.loads((out / "diagnose.json").read_text())
    assert diag["verdict"]["missing"] == ["minor_loss"]
    start = tmp_path / "start.yaml"
    ps = ladder_parameter_sets(diag)[0][1]  # the demo's model starts with the vapour floor
    _write_params(ps.with_effects([e for e in ps.effects if e != "minor_loss"]), start)
    v = tmp_path / "v.json"
    assert cli_main(["validate", str(out / "campaign"), "--params", str(start), "--effects", "minor_loss",
                     "--json", str(v), "--quiet"]) == 0
    _ladder_checks(json.loads(v.read_text()), diag)
