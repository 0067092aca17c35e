"""The rig in one command: `bringup` starts hw node (sim twin), observer, controller and recorder
from one parameter file, activates the hw node once the others are matched, and on SIGINT stops
everything in order, leaving a complete bag and 0 A.  The launch file starts the same nodes with
the same parameters (checked by importing it with a stand-in for the `launch` packages, which
are not on PyPI)."""

from __future__ import annotations

import importlib.util
import signal
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest

from mr_strut_hw import bringup
from mr_strut_hw.testing import ROOT, Proc, domain_id, ros_env
from mr_strut_model import bagio

pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=2)

LAUNCH_FILE = ROOT / "src/mr_strut_hw/launch/rig.launch.py"


def test_bringup_starts_the_rig_and_sigint_leaves_a_complete_bag_and_zero_amps(tmp_path):
    bag = tmp_path / "rig_bag"
    proc = Proc([sys.executable, "-m", "mr_strut_hw.bringup", "--bag", str(bag)], ros_env(domain_id(71)),
                tmp_path / "bringup.log")
    try:
        proc.wait_for("rig up: hw node active", 120)
        time.sleep(2.0)  # the controller's passive current reaches the coil (fewer samples on a loaded machine)
        assert proc.p.poll() is None, proc.text()[-3000:]
    finally:
        rc = proc.stop(signal.SIGINT, timeout_s=90)
    log = proc.text()
    assert rc == 0, log[-3000:]
    assert "Traceback" not in log, log[-3000:]
    # configured and activated only once the others were matched, stopped in order
    order = [log.index(s) for s in ("matched:", "hw node configure: done", "hw node activate: done",
                                    "hw node deactivate: done", "controller_node stopped (exit 0)",
                                    "observer_node stopped (exit 0)", "shut down: coil at 0 A",
                                    "hw_node stopped (exit 0)", "bag closed:", "recorder_node stopped (exit 0)")]
    assert order == sorted(order), log[-3000:]
    for needle in ("[strut.mr_strut_hw]: running with: i_max_a 2.39", "[strut.mr_strut_controller]: running with:",
                   "[strut.mr_strut_observer]: running with:", "[strut.mr_strut_recorder]: running with:"):
        assert needle in log
    # a complete, readable bag: every frame, the commands, 0 A at the end
    assert (bag / "metadata.yaml").is_file() and not Path(f"{bag}.partial").exists()
    with bagio.read_bag(bag) as b:
        assert b.layout == "directory"
        fr = b.frames("/strut/daq/frames")
        cmd = b.float64("/strut/current/command")
        assert "/strut/model/frames" in b.topics and "/strut/controller/status" in b.topics
    idx, i_cmd = fr["sample_index"], fr["current_cmd_a"]
    assert idx[0] == 0, f"the bag starts at index {idx[0]}: its first samples are missing"
    assert idx.size > 5000 and np.all(np.diff(idx) == 1), "every sample from configure to shutdown"
    # `mr-strut inspect` reads every frames topic the rig's nodes write, with no notes
    from mr_strut_model.inspect_data import inspect_path

    info = inspect_path(bag)
    assert not info["notes"], info["notes"]
    assert {"/strut/daq/frames", "/strut/model/frames", "/strut/model/state", "/strut/controller/status"} <= \
        {f["topic"] for f in info["frames"]}, info["frames"]
    assert len(cmd) > 500 and np.any(np.isclose(cmd.value, 0.5)), "the controller's passive 0.5 A recorded"
    on = np.flatnonzero(np.isclose(i_cmd, 0.5))
    assert on.size > 2000, "the hw node applied the controller's current while active"
    assert np.all(i_cmd[on[-1] + 1:] == 0.0) and i_cmd[on[-1] + 1:].size > 100, "0 A after deactivation"
    assert i_cmd[-1] == 0.0


class _Recorded:
    """Stands for a launch / launch_ros action: keeps the arguments it was built with."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    def __init__(self, name: str) -> None:
        self.name = name


def _load_launch_file(monkeypatch, share: Path) -> list[_Recorded]:
    """Import the launch file with stand-ins for launch, launch_ros and the ament index."""
    mods = {
        "launch": types.ModuleType("launch"), "launch.actions": types.ModuleType("launch.actions"),
        "launch.substitutions": types.ModuleType("launch.substitutions"),
        "launch_ros": types.ModuleType("launch_ros"), "launch_ros.actions": types.ModuleType("launch_ros.actions"),
    }
    mods["launch"].LaunchDescription = lambda entities: list(entities)
    mods["launch.actions"].DeclareLaunchArgument = type("DeclareLaunchArgument", (_Recorded,), {})
    mods["launch.substitutions"].LaunchConfiguration = _LaunchConfiguration
    mods["launch_ros.actions"].Node = type("Node", (_Recorded,), {})
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    import ament_index_python.packages as aip

    monkeypatch.setattr(aip, "get_package_share_directory", lambda pkg: str(share / pkg))
    spec = importlib.util.spec_from_file_location("rig_launch", LAUNCH_FILE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.generate_launch_description()


def test_launch_file_starts_the_same_nodes_with_the_same_parameters(monkeypatch, tmp_path):
    entities = _load_launch_file(monkeypatch, tmp_path / "share")
    args = {e.args[0]: e.kwargs["default_value"] for e in entities if type(e).__name__ == "DeclareLaunchArgument"}
    nodes = [e.kwargs for e in entities if type(e).__name__ == "Node"]
    assert args["params_file"] == str(tmp_path / "share/mr_strut_hw/config/rig.yaml")  # the installed rig.yaml
    assert bringup.default_params_file().name == "rig.yaml"
    rig_nodes = [n for n in nodes if n["executable"] != "bringup"]
    assert [(n["package"], n["executable"], n["name"], n["namespace"]) for n in rig_nodes] == \
        [(s.package, s.executable, s.name, bringup.NAMESPACE) for s in bringup.NODES]
    for spec, n in zip(bringup.NODES, rig_nodes, strict=True):
        # the bring-up's arguments: the one parameter file, and for the recorder the bag path
        ros = bringup.node_arguments(spec, Path("PARAMS"), Path("BAG"))
        files = [p.name for p in n["parameters"] if isinstance(p, _LaunchConfiguration)]
        extra = {k: (v.name if isinstance(v, _LaunchConfiguration) else v)
                 for p in n["parameters"] if isinstance(p, dict) for k, v in p.items()}
        assert files == ["params_file"] and ros[:3] == ["--ros-args", "--params-file", "PARAMS"]
        want = dict(a.split(":=", 1) for a in ros[4::2])
        assert extra == {k: "bag" for k in want} and set(want.values()) <= {"BAG"}, (spec, extra, want)
    (manager,) = [n for n in nodes if n["executable"] == "bringup"]
    assert manager["package"] == "mr_strut_hw" and "--manage-only" in manager["arguments"]
    # every executable it names is one `ros2 run` finds: a console script of that package
    for n in nodes:
        setup = (ROOT / "src" / n["package"] / "setup.py").read_text()
        assert f"'{n['executable']} = " in setup, n
    # and the package installs the launch file
    assert '"/launch", glob("launch/*.launch.py")' in (ROOT / "src/mr_strut_hw/setup.py").read_text()


def test_docs_rig_names_every_parameter_of_every_node():
    """docs/rig.md (the users' page of the rig) lists every parameter each node declares."""
    from mr_strut_controller.controller_node import PARAMETERS as controller
    from mr_strut_hw.hw_node import PARAMETERS as hw
    from mr_strut_hw.recorder_node import PARAMETERS as recorder
    from mr_strut_model.observer_node import PARAMETERS as observer
    from mr_strut_model.replay_node import PARAMETERS as replay

    text = (ROOT / "docs/rig.md").read_text()
    missing = [f"{node}: {name}" for node, table in (("hw", hw), ("observer", observer), ("controller", controller),
                                                      ("recorder", recorder), ("replay", replay))
               for name in table if f"| `{name}` |" not in text]
    assert not missing, missing
    assert "ros2 run mr_strut_hw bringup" in text and "rig.launch.py" in text


def test_bringup_refuses_a_bad_parameter_file_in_one_line(tmp_path, capsys):
    """A misspelt node section (every node would ignore it), a file that is not a ROS parameter
    file, a missing file or an existing bag: one line, exit 2, no node started (checked before
    anything starts, so bringup's main is called here directly)."""
    typo = tmp_path / "typo.yaml"
    typo.write_text("/strut/mr_strut_hww:\n  ros__parameters:\n    i_max_a: 1.0\n")
    flat = tmp_path / "flat.yaml"
    flat.write_text("i_max_a: 1.0\n")
    (tmp_path / "bag").mkdir()
    for args, want in ((["--params-file", str(typo)], "section '/strut/mr_strut_hww' names no node"),
                       (["--params-file", str(flat)], "not a ROS parameter file"),
                       (["--params-file", str(tmp_path / "nope.yaml")], "not found"),
                       (["--bag", str(tmp_path / "bag")], "exists already")):
        capsys.readouterr()
        assert bringup.main(args) == 2, args
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and want in lines[0], (args, lines)


def _bringup_once(tmp_path, tag: str, offset: int) -> np.ndarray:
    """One bring-up, stopped as soon as it is up: the bag's sample indices."""
    bag = tmp_path / f"bag_{tag}"
    proc = Proc([sys.executable, "-m", "mr_strut_hw.bringup", "--bag", str(bag)], ros_env(domain_id(offset)),
                tmp_path / f"bringup_{tag}.log")
    try:
        proc.wait_for("rig up: hw node active", 120)
    finally:
        rc = proc.stop(signal.SIGINT, timeout_s=90)
    assert rc == 0, proc.text()[-3000:]
    with bagio.read_bag(bag) as b:
        return b.frames("/strut/daq/frames")["sample_index"]


@pytest.mark.full
def test_ten_bringups_in_a_row_each_bag_starts_at_the_first_sample(tmp_path):
    """The hw node's first sample waits for its daq/frames publisher to match the recorder: no
    bring-up loses the first samples (one in six did, by 380 samples, when it waited on the graph)."""
    firsts = [int(_bringup_once(tmp_path, str(k), 90 + k)[0]) for k in range(10)]
    assert firsts == [0] * 10, firsts


def _launch_style(tmp_path, offset: int) -> tuple[dict[str, Proc], Path]:
    """The four nodes and `bringup --manage-only`, started as rig.launch.py starts them."""
    env = ros_env(domain_id(offset))
    params = bringup.default_params_file()
    bag = tmp_path / "launch_bag"
    procs = {spec.executable: Proc([sys.executable, "-m", spec.module,
                                    *bringup.node_arguments(spec, params, bag)], env,
                                   tmp_path / f"{spec.executable}.log") for spec in bringup.NODES}
    procs["bringup"] = Proc([sys.executable, "-m", "mr_strut_hw.bringup", "--manage-only", "--params-file",
                             str(params)], env, tmp_path / "manager.log")
    return procs, bag


def test_launch_style_sigint_to_every_process_at_once_ends_within_3_s(tmp_path):
    """What Ctrl-C on `ros2 launch` does: SIGINT to the four nodes and the manager at once.  All
    end within 3 s (the manager gives up on a hw node that is gone within a second), exit 0, the
    manager says what it did (it stops no node), the hw node shuts down at 0 A, the bag is closed."""
    procs, bag = _launch_style(tmp_path, 77)
    try:
        procs["bringup"].wait_for("rig up: hw node active", 120)
        t0 = time.monotonic()
        for p in procs.values():
            p.p.send_signal(signal.SIGINT)
        t_end = t0 + 30
        ended: dict[str, float] = {}
        while time.monotonic() < t_end and len(ended) < len(procs):
            ended.update({name: round(time.monotonic() - t0, 2) for name, p in procs.items()
                          if name not in ended and p.p.poll() is not None})
            time.sleep(0.02)
    finally:
        codes = {name: p.stop(timeout_s=30) for name, p in procs.items()}
    logs = {name: p.text() for name, p in procs.items()}
    print("ended after SIGINT [s]:", ended)
    assert len(ended) == len(procs) and max(ended.values()) < 3.0, (ended, logs["bringup"][-1500:])
    assert all(c == 0 for c in codes.values()), (codes, {k: v[-800:] for k, v in logs.items()})
    manager = logs["bringup"]
    assert "stopping: deactivate the hw node\n" in manager and "controller, observer" not in manager, manager
    assert any(s in manager for s in ("hw node deactivate: done", "hw node gone", "given up",
                                      "nothing to deactivate")), manager
    assert not any("Traceback" in v for v in logs.values())
    assert "shut down: coil at 0 A" in logs["hw_node"]
    # the bag is closed and readable (stopped at once with the hw node, it need not end at 0 A)
    assert (bag / "metadata.yaml").is_file() and not Path(f"{bag}.partial").exists()
    with bagio.read_bag(bag) as b:
        assert b.frames("/strut/daq/frames")["sample_index"].size > 0  # as long as the rig ran before the signal


def test_a_typo_in_the_parameter_file_is_one_line_and_leaves_no_bag(tmp_path, capfd):
    """A mistyped parameter name or an out-of-range value in one node's section: one line naming
    the file, the section and the parameter, exit 2, before any node starts (no other node's
    traceback, no bag directory to block the rerun)."""
    text = bringup.default_params_file().read_text()
    cases = ((text.replace("    mode: passive", "    mdoe: passive"),
              "unknown parameter mdoe for /strut/mr_strut_controller"),
             (text.replace("    i_max_a: 2.39                     # current clamp [A]\n    watchdog",
                           "    i_max_a: 12.0\n    watchdog", 1), "parameter i_max_a for /strut/mr_strut_hw"),
             (text.replace("/strut/mr_strut_recorder:\n  ros__parameters:\n",
                           "/strut/mr_strut_recorder:\n  ros__parameters:\n    bag_pth: x\n"),
              "unknown parameter bag_pth"))
    for k, (body, want) in enumerate(cases):
        assert body != text, want
        params = tmp_path / f"typo{k}.yaml"
        params.write_text(body)
        bag = tmp_path / f"bag{k}"
        capfd.readouterr()
        assert bringup.main(["--params-file", str(params), "--bag", str(bag)]) == 2, want
        err = capfd.readouterr().err.strip().splitlines()
        assert len(err) == 1 and want in err[0] and str(params) in err[0], err
        assert not bag.exists() and not Path(f"{bag}.partial").exists()
