"""`mr-strut report`: the HTML page with the paper's figures, written atomically."""

from __future__ import annotations

import numpy as np
import pytest

from mr_strut_model.params import load_parameter_set
from mr_strut_model.workbench import demo, report

EXPECTED = {"fig08_quasi_steady.png", "fig10_step_velocity.png", "fig11_gas.png", "fig12_13_sinusoid.png",
            "fig14_half_sine.png", "fig15_current_step.png", "ladder.png", "residual_map_baseline.png",
            "resid_baseline.png", "residual_map_final.png", "resid_final.png"}


def _runs():
    truth = demo.truth_parameters(["minor_loss"])
    return truth, demo.synthesize(truth, demo.compact_campaign(), seed=5)


def test_report_writes_every_figure_and_the_ladder(tmp_path):
    truth, runs = _runs()
    out = tmp_path / "rep"
    report.write_report(runs, out, models=[("baseline", load_parameter_set("identified")), ("+ minor_loss", truth)])
    names = {p.name for p in out.iterdir()}
    assert EXPECTED <= names
    page = (out / "index.html").read_text()
    for n in EXPECTED:
        assert f'src="{n}"' in page
    assert "+ minor_loss" in page and "Error ladder" in page
    for n in EXPECTED:  # real PNGs
        assert (out / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # no temporary directory left behind
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]


def test_report_ladder_numbers_match_the_models(tmp_path):
    truth, runs = _runs()
    out = tmp_path / "rep"
    report.write_report(runs, out, models=[("baseline", load_parameter_set("identified")), ("truth", truth)])
    page = (out / "index.html").read_text()
    rows = [line for line in page.split("<tr>") if line.startswith("<td>truth")]
    vals = [float(v.split("<")[0]) for v in rows[0].split("<td>")[2:5]]
    assert max(vals) < 0.02  # the true model leaves only noise


def test_report_never_replaces_a_directory_it_did_not_write(tmp_path):
    """A directory holding anything but an earlier report is refused and left as it was
    (tests/test_output_safety.py: an earlier report is replaced with --force)."""
    from mr_strut_model.outputs import OutputError

    truth, runs = _runs()
    out = tmp_path / "rep"
    out.mkdir()
    (out / "stale.txt").write_text("old")
    with pytest.raises(OutputError, match="refusing to overwrite"):
        report.write_report(runs[:6], out, models=[("truth", truth)])
    assert [p.name for p in out.iterdir()] == ["stale.txt"] and (out / "stale.txt").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]  # no temporary left


def test_report_cli_no_fit_and_bad_input(tmp_path, capsys):
    from mr_strut_model.cli import main

    truth, runs = _runs()
    d = tmp_path / "runs"
    demo._write_csv_campaign(runs[:8], d)
    assert main(["report", str(d), "--out", str(tmp_path / "r"), "--no-fit", "--quiet",
                 "--effects", "minor_loss"]) == 0
    assert (tmp_path / "r" / "index.html").exists()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.csv").write_text("time_s,displacement_m\n0,0\n")
    assert main(["report", str(bad), "--out", str(tmp_path / "r2"), "--no-fit", "--quiet"]) == 2
    assert not (tmp_path / "r2").exists()
    assert np.isfinite(1.0)
