"""docs/new-effect.md, run as a user runs it: physics the library lacks hidden in the twin, the
diagnosis' remainder and clues without it, then the plug-in loaded with --effects-from, and the
same plug-in installed as a distribution's entry point. Both example plug-ins (a valve law on
the active-gap hook, a sensor model with a state) go through the same checks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from plugin_dist import install_effect_distribution

from mr_strut_model.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples" / "effects"
# per example: its strength parameter, the truth (its declared magnitude) and the clue families
# that describe its physics
CASES = {
    "field_viscosity": ("c_mu", 0.8, ("param mu_pa_s by current", "valve Q at")),
    "transducer_lag": ("tau_pt_s", 1.0e-3, ("sensor lag p_fluid",)),
}

pytestmark = pytest.mark.full


def _floor_ratio(res: dict, channel: str, step: int = 0) -> float:
    """A ladder step's campaign NRMSE on a channel over the channel's noise floor."""
    return res["ladder"][step]["nrmse"][channel] / res["settings"]["nrmse_floor"][channel]


@pytest.fixture(scope="module", params=sorted(CASES))
def hidden(request, tmp_path_factory):
    """1-2 of the tutorial: the plug-in hidden in the twin only, the diagnosis not knowing it."""
    name = request.param
    out = tmp_path_factory.mktemp(name) / "tutorial"
    proc = subprocess.run([sys.executable, "-m", "mr_strut_model.cli", "demo", "--hidden", name, "--hide-from",
                           str(EXAMPLES / f"{name}.py"), "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=3600)
    assert proc.returncode == 0, proc.stderr
    return name, out, proc.stdout, json.loads((out / "diagnose.json").read_text())


def _check_found(name: str, res: dict) -> None:
    strength, truth, _families = CASES[name]
    assert res["verdict"]["missing"][:1] == [name], res["verdict"]
    assert res["verdict"]["unexplained"] == []
    assert res["final_parameters"][strength] == pytest.approx(truth, rel=0.10)


def test_without_the_plug_in_the_remainder_and_clues_point_at_it(hidden):
    name, _out, text, res = hidden
    v = res["verdict"]
    assert name not in res["candidates_considered"]
    assert v["unexplained"] or v["likely_proxies"]
    assert "reaches the noise floor" not in text and "missing: none" not in text
    families = CASES[name][2]
    top3 = [c["family"] for c in v["clues"] if c["channel"] == "p_fluid"][:3]
    assert any(f.startswith(families) for f in top3), top3
    # the baseline's gas channel is not broken by the hidden physics
    assert _floor_ratio(res, "p_gas") <= 2.0, res["ladder"][0]


def test_loaded_with_effects_from_it_is_named_and_the_ladder_falls(hidden, tmp_path):
    name, out, _text, _res = hidden
    plugin = EXAMPLES / f"{name}.py"
    dj = tmp_path / "after.json"
    assert cli_main(["diagnose", str(out / "campaign"), "--effects", "cavitation", "--effects-from", str(plugin),
                     "--json", str(dj), "--quiet"]) == 0
    after = json.loads(dj.read_text())
    _check_found(name, after)
    vj = tmp_path / "validate.json"
    assert cli_main(["validate", str(out / "campaign"), "--effects", f"cavitation,{name}",
                     "--effects-from", str(plugin), "--json", str(vj), "--quiet"]) == 0
    lad = json.loads(vj.read_text())["ladder"]
    assert lad[-1]["overall"]["nrmse"]["p_fluid"] <= 1.05 * after["ladder"][-1]["nrmse"]["p_fluid"]
    strength, truth, _f = CASES[name]
    assert lad[-1]["parameters"][strength] == pytest.approx(truth, rel=0.10)


def test_installed_as_an_entry_point_it_is_named(hidden, tmp_path):
    """The same plug-in in a throwaway distribution installed with pip, found through the group
    mr_strut_model.effects by a fresh interpreter."""
    name, out, _text, _res = hidden
    env = install_effect_distribution(tmp_path, name, (EXAMPLES / f"{name}.py").read_text())
    dj = tmp_path / "after.json"
    proc = subprocess.run([sys.executable, "-m", "mr_strut_model.cli", "diagnose", str(out / "campaign"),
                           "--effects", "cavitation", "--json", str(dj), "--quiet"],
                          capture_output=True, text=True, env=env, timeout=3600)
    assert proc.returncode == 0, proc.stderr
    _check_found(name, json.loads(dj.read_text()))
