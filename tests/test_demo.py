"""`mr-strut demo`, the main job: twin campaign with a hidden effect -> diagnose -> refit -> report.

The default test runs the whole chain on a reduced set of the paper's tests (bags from
mr_strut_hw when it is installed); MR_STRUT_FULL_SWEEP=1 runs the demo exactly as `make run` does.
"""

from __future__ import annotations

import argparse
import json
import os

import pytest

from mr_strut_model.workbench import demo

REDUCED = tuple(t for t in demo.DEMO_TESTS if t != "stationary" and "_i2" not in t)


def _run(tmp_path, capsys, hidden="minor_loss"):
    out = tmp_path / "demo"
    rc = demo.main(argparse.Namespace(hidden=hidden, out=str(out), quiet=True))
    text = capsys.readouterr().out
    return rc, out, text


def test_demo_chain_on_reduced_campaign(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(demo, "DEMO_TESTS", REDUCED)
    monkeypatch.setattr(demo, "compact_campaign",
                        lambda fs_hz=10_000.0: [r for r in demo.__dict__["_compact_full"]() if r.name in REDUCED])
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


@pytest.mark.skipif(os.environ.get("MR_STRUT_FULL_SWEEP") != "1", reason="full demo: MR_STRUT_FULL_SWEEP=1")
def test_full_demo(tmp_path, capsys):
    rc, out, text = _run(tmp_path, capsys)
    assert rc == 0 and "[match]" in text
