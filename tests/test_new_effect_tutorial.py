"""docs/new-effect.md, run as a user runs it: physics the library lacks hidden in the twin, the
diagnosis' remainder and clues without it, then the plug-in loaded with --effects-from."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mr_strut_model.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "examples" / "effects" / "field_viscosity.py"
# the clue families that describe a plastic viscosity rising with the field
FAMILIES = ("param mu_pa_s by current", "valve Q at")

pytestmark = pytest.mark.full


def _floor_ratio(res: dict, channel: str, step: int = 0) -> float:
    """A ladder step's campaign NRMSE on a channel over the channel's noise floor."""
    return res["ladder"][step]["nrmse"][channel] / res["settings"]["nrmse_floor"][channel]


def test_the_tutorial(tmp_path, capsys):
    out = tmp_path / "tutorial"
    # 1-2: hidden in the twin only; the diagnosis does not know it
    assert cli_main(["demo", "--hidden", "field_viscosity", "--hide-from", str(PLUGIN), "--out", str(out),
                     "--quiet"]) == 0
    text = capsys.readouterr().out
    before = json.loads((out / "diagnose.json").read_text())
    assert "field_viscosity" not in before["candidates_considered"]
    v = before["verdict"]
    assert v["unexplained"] or v["likely_proxies"]
    assert "reaches the noise floor" not in text and "missing: none" not in text
    top3 = [c["family"] for c in v["clues"] if c["channel"] == "p_fluid"][:3]
    assert any(f.startswith(FAMILIES) for f in top3), top3
    # the baseline's gas channel is not broken by the hidden valve physics
    assert _floor_ratio(before, "p_gas") <= 2.0

    # 4: loaded, the diagnosis names it and nothing is left
    dj = tmp_path / "after.json"
    assert cli_main(["diagnose", str(out / "campaign"), "--effects", "cavitation", "--effects-from", str(PLUGIN),
                     "--json", str(dj), "--quiet"]) == 0
    after = json.loads(dj.read_text())
    assert after["verdict"]["missing"][:1] == ["field_viscosity"]
    assert after["verdict"]["unexplained"] == []
    c_mu = after["final_parameters"]["c_mu"]
    assert c_mu == pytest.approx(0.8, rel=0.10)

    # 5: the ladder falls to the noise
    vj = tmp_path / "validate.json"
    assert cli_main(["validate", str(out / "campaign"), "--effects", "cavitation,field_viscosity",
                     "--effects-from", str(PLUGIN), "--json", str(vj), "--quiet"]) == 0
    lad = json.loads(vj.read_text())["ladder"]
    assert lad[-1]["overall"]["nrmse"]["p_fluid"] <= 1.05 * after["ladder"][-1]["nrmse"]["p_fluid"]
    assert lad[-1]["parameters"]["c_mu"] == pytest.approx(0.8, rel=0.10)
