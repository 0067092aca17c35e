"""`mr-strut demo`, the main job: twin campaign with a hidden effect -> diagnose -> refit -> report.

The test runs the whole chain exactly as `make run` does (bags from mr_strut_hw when installed).
"""

from __future__ import annotations

import argparse
import json

import pytest

from mr_strut_model.workbench import demo


def _run(tmp_path, capsys, hidden="minor_loss"):
    out = tmp_path / "demo"
    rc = demo.main(argparse.Namespace(hidden=hidden, out=str(out), quiet=True))
    text = capsys.readouterr().out
    return rc, out, text


@pytest.mark.full  # the main job end to end (~2 min); `make run` is the same command
def test_demo_chain(tmp_path, capsys):
    """The main job as `make run` runs it (about 2.5 min on 2 cores)."""
    rc, out, text = _run(tmp_path, capsys)
    assert rc == 0
    assert "error ladder:" in text and "+ minor_loss" in text and "[match]" in text
    assert (out / "report" / "index.html").exists()
    res = json.loads((out / "diagnose.json").read_text())
    assert res["verdict"]["missing"][0] == "minor_loss"
    assert not (tmp_path / "demo.tmp").exists()


def test_truth_yaml_round_trips_through_the_hw_loader(tmp_path):
    twin = pytest.importorskip("mr_strut_hw.twin")
    truth = demo.truth_parameters(["minor_loss"])
    p = tmp_path / "truth.yaml"
    demo.write_truth_yaml(truth, p, seed=3)
    cfg = twin.load_truth(str(p))
    assert cfg.params.effects == ("minor_loss",)
    for k in ("mu_pa_s", "beta_pa", "k_minor", "va0_m3"):
        assert cfg.params.values[k] == pytest.approx(truth.values[k], rel=1e-12)
    assert cfg.describe()["source"] == str(p)  # a user's file keeps its path (packaged ones: the name)
