"""Effect plug-ins from outside the package: --effects-from files and folders, entry points of an
installed distribution, and the one-line refusal of every kind of broken plug-in."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from plugin_dist import install_effect_distribution

from mr_strut_model.cli import main as cli_main
from mr_strut_model.effects import PluginError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples" / "effects"
MR_STRUT = [sys.executable, "-m", "mr_strut_model.cli"]

GOOD = '''
from numba import njit
from mr_strut_model.effects import Effect
from mr_strut_model.parameter import Parameter

@njit(cache=True)
def force(x, xdot, p, o):
    return p[o] * xdot

EFFECT = Effect(name="{name}", physics="viscous damper", equations="F = c xdot", signature="force in xdot",
                shows_in=("sinusoid",), channels=("force",),
                parameters=(Parameter("{name}_c_n_s_m", "N s/m", 100.0, 0.0, 1e5, "assumed", "damping"),),
                hooks={{"force": force}}, strength="{name}_c_n_s_m", neutral=0.0)
'''

BROKEN = {
    "syntax": ("def broken(:\n    pass\n", "line 1: syntax error"),
    "no_effect": ("X = 1\n", "defines no EFFECT"),
    "not_an_effect": ("EFFECT = {'name': 'x'}\n", "EFFECT is a dict"),
    # sys.exit() at import would end the command with status 0 and no word: an error naming the file
    "exits_at_import": ("import sys\nsys.exit(0)\n", "calls sys.exit(0) at import"),
    "import_fails": ("import mr_strut_model.no_such_module\n", "import failed: ModuleNotFoundError"),
    "unknown_hook": (GOOD.format(name="uh").replace('hooks={"force": force}', 'hooks={"torque": force}'),
                     "unknown hook"),
    "wrong_signature": (GOOD.format(name="ws").replace("def force(x, xdot, p, o):", "def force(x, p, o):"),
                        "hook force takes 3 argument(s)"),
    "not_compiled": (GOOD.format(name="nc").replace("@njit(cache=True)\n", ""), "is not compiled"),
    # a force of 50 N whatever its strength: not the baseline at strength 0
    "not_neutral": (GOOD.format(name="nn").replace("return p[o] * xdot", "return 50.0 + p[o] * xdot"),
                    "not neutral at nn_c_n_s_m = 0"),
}


@pytest.fixture(autouse=True)
def own_registry():
    """Plug-ins a test loads are forgotten after it: later tests see the shipped effects only."""
    from mr_strut_model.effects import all_effects
    from mr_strut_model.plugins import unload

    before = set(all_effects())
    yield
    unload([n for n in all_effects() if n not in before])


@pytest.fixture(scope="module")
def excitation(tmp_path_factory) -> Path:
    from mr_strut_model.excitation import sinusoid
    from mr_strut_model.io_csv import write_columns

    r = sinusoid(0.01, 2.0, 0.5, fs_hz=2000.0, cycles=1)
    path = tmp_path_factory.mktemp("exc") / "sine.csv"
    write_columns(path, {"time_s": r.time_s, "displacement_m": r.displacement_m, "current_a": r.current_a,
                         "velocity_m_s": r.velocity_m_s})
    return path


@pytest.mark.parametrize("kind", sorted(BROKEN))
def test_a_broken_plug_in_is_refused_in_one_line(kind, tmp_path, excitation):
    src, fault = BROKEN[kind]
    bad = tmp_path / f"{kind}.py"
    bad.write_text(textwrap.dedent(src))
    out = tmp_path / "out.csv"
    proc = subprocess.run([*MR_STRUT, "simulate", str(excitation), "--out", str(out), "--effects-from", str(bad)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert str(bad) in lines[0] and fault in lines[0], lines[0]
    assert not out.exists()


@pytest.mark.full  # (make test loads a folder through the twin's truth below)
def test_a_folder_of_plug_ins_loads_and_its_effect_is_used_by_name(tmp_path, excitation):
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "damper.py").write_text(GOOD.format(name="folder_damper"))
    (folder / "_helper.py").write_text("raise RuntimeError('never imported: starts with _')\n")
    base, damped = tmp_path / "base.csv", tmp_path / "damped.csv"
    assert cli_main(["simulate", str(excitation), "--out", str(base)]) == 0
    assert cli_main(["simulate", str(excitation), "--out", str(damped), "--effects-from", str(folder),
                     "--effects", "folder_damper", "--set", "folder_damper_c_n_s_m=2000"]) == 0
    from mr_strut_model.io_csv import read_columns

    a = read_columns(base, ("time_s", "force_n", "velocity_m_s"))
    b = read_columns(damped, ("time_s", "force_n", "velocity_m_s"))
    # the plug-in's force, 2000 N s/m x velocity, and nothing else
    np.testing.assert_allclose(b["force_n"] - a["force_n"], 2000.0 * a["velocity_m_s"], atol=1e-6)


@pytest.mark.full  # (the tutorial's test loads and uses both examples)
def test_the_shipped_examples_load(tmp_path):
    from mr_strut_model.effects import get_effect, origin_of
    from mr_strut_model.plugins import load_from

    load_from([EXAMPLES])  # (again: a file already loaded is not loaded twice)
    load_from([EXAMPLES])
    for n in ("field_viscosity", "transducer_lag"):
        assert get_effect(n).magnitude and origin_of(n).endswith(f"{n}.py")
    with pytest.raises(PluginError, match="is taken"):
        clash = tmp_path / "minor_loss_again.py"
        clash.write_text(GOOD.format(name="minor_loss"))
        load_from([clash])


def test_an_entry_point_of_an_installed_distribution_is_an_effect(tmp_path, excitation):
    """A throwaway distribution, installed with pip into a directory on the path of a fresh
    interpreter, declares its effect in the group mr_strut_model.effects."""
    env = install_effect_distribution(tmp_path, "ep_damper", GOOD.format(name="ep_damper"))
    probe = subprocess.run([sys.executable, "-c", "from mr_strut_model.effects import origin_of, get_effect; "
                            "get_effect('ep_damper'); print(origin_of('ep_damper'))"],
                           capture_output=True, text=True, env=env, timeout=300)
    assert probe.returncode == 0, probe.stderr
    assert "entry point ep_damper = ep_damper_pkg (ep-damper-plugin)" in probe.stdout
    out = tmp_path / "out.csv"
    run = subprocess.run([*MR_STRUT, "simulate", str(excitation), "--out", str(out), "--effects", "ep_damper"],
                         capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode == 0 and out.exists(), run.stderr
    # a broken entry point is refused in one line naming it, once effects are looked up
    install_effect_distribution(tmp_path, "ep_damper", "EFFECT = None\nX = (\n", version="0.2")
    bad = subprocess.run([*MR_STRUT, "simulate", str(excitation), "--out", str(tmp_path / "o2.csv"),
                          "--effects", "ep_damper"],
                         capture_output=True, text=True, env=env, timeout=300)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert "entry point ep_damper" in bad.stderr and "syntax error" in bad.stderr


def test_the_observer_and_the_twin_load_plug_ins_from_their_configs(tmp_path):
    """effects_from in the observer's config and truth.effects_from in the twin's (relative to the
    file) make a plug-in's effect usable by name there; a broken path is one line naming it."""
    import yaml

    from mr_strut_hw.errors import HwConfigError
    from mr_strut_hw.twin import load_truth
    from mr_strut_model.observer import ObserverConfig

    folder = tmp_path / "cfg"
    (folder / "plugins").mkdir(parents=True)
    (folder / "plugins" / "cfg_damper.py").write_text(GOOD.format(name="cfg_damper"))
    obs = folder / "observer.yaml"
    obs.write_text(yaml.safe_dump({"effects_from": ["plugins/cfg_damper.py"], "effects": ["cfg_damper"]}))
    ps = ObserverConfig.from_yaml(obs).parameter_set()
    assert "cfg_damper" in ps.effects and ps["cfg_damper_c_n_s_m"] == 100.0
    truth = folder / "truth.yaml"
    truth.write_text(yaml.safe_dump({"truth": {"effects_from": ["plugins"], "effects": ["cfg_damper"],
                                               "parameters": {"cfg_damper_c_n_s_m": 300.0}}}))
    t = load_truth(str(truth))
    assert "cfg_damper" in t.params.effects and t.params["cfg_damper_c_n_s_m"] == 300.0
    truth.write_text(yaml.safe_dump({"truth": {"effects_from": ["nowhere.py"], "effects": []}}))
    with pytest.raises(HwConfigError, match="truth.effects_from: .*nowhere.py: no such file"):
        load_truth(str(truth))
