"""Every value a parameter's descriptor allows is one the node runs with, or a one-line refusal
(exit 2): never a traceback.  `ros2 param describe` is what a user reads; a node that crashes on
a value its own range admits (`i_max_a: 0.0`, range 0..10) tells them the range is wrong.

Each node's real main (the path `ros2 run` takes) is called with each end of each numeric range;
the node is built and closed at once.  The hw node with `i_max_a: 0.0` also runs over DDS: it
acquires, takes commands, and holds the coil at 0 A."""

from __future__ import annotations

import importlib
import signal

import numpy as np
import pytest

from mr_strut_hw.hw_client import HwClient
from mr_strut_hw.testing import Proc, domain_id, ros_env
from mr_strut_model import bagio, frames

pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=2)

# module, node class, what the node needs to start at all
NODES = {
    "hw": ("mr_strut_hw.hw_node", "HwNode"),
    "observer": ("mr_strut_model.observer_node", "ObserverNode"),
    "controller": ("mr_strut_controller.controller_node", "ControllerNode"),
    "recorder": ("mr_strut_hw.recorder_node", "RecorderNode"),
    "replay": ("mr_strut_model.replay_node", "ReplayNode"),
}


def _yaml_number(v: float | int, is_float: bool) -> str:
    """A -p value rcl reads as the parameter's type (YAML 1.1 wants a dot in a float: 1.0e-05)."""
    if not is_float:
        return str(int(v))
    s = repr(float(v))
    mant, _, exp = s.partition("e")
    if "." not in mant:
        mant += ".0"
    return mant + (f"e{exp}" if exp else "")


def _range_ends(table) -> list[tuple[str, str]]:
    out = []
    for name, p in table.items():
        if p.range is None or isinstance(p.default, bool):
            continue
        for v in p.range:
            out.append((name, _yaml_number(v, isinstance(p.default, float))))
    return out


def _small_bag(path) -> None:
    with bagio.BagWriter(path, {}) as w:
        w.add_topic("/strut/daq/frames", bagio.FLOAT64_MULTIARRAY)
        block = np.zeros((len(frames.DAQ_CHANNELS), 10))
        dims, flat = frames.pack(frames.DAQ_CHANNELS, block)
        for k in range(3):
            w.write("/strut/daq/frames", 1_750_000_000_000_000_000 + k * 1_000_000,
                    bagio.encode_float64_multiarray(dims, flat))


def _start_and_stop(monkeypatch, node: str, name: str, value: str, tmp_path, capfd) -> tuple[int, list[str]]:
    """The node's main with -p name:=value: built, closed at once (exit 0), or refused."""
    module, cls_name = NODES[node]
    mod = importlib.import_module(module)
    base = getattr(mod, cls_name)

    class Once(base):  # the node's own class, done as soon as it is built
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            self.done = True

    monkeypatch.setattr(mod, cls_name, Once)
    extra: list[str] = []
    if node == "recorder":
        extra = ["-p", f"bag_path:={tmp_path / f'bag_{name}_{value}'}"]
    elif node == "replay":
        extra = ["-p", f"bag:={tmp_path / 'small'}"]
    capfd.readouterr()
    rc = mod.main([module, "--ros-args", "-p", f"{name}:={value}", *extra])
    err = [ln for ln in capfd.readouterr().err.splitlines() if ln.strip()]
    return rc, err


def _sweep(monkeypatch, tmp_path, capfd, nodes) -> dict[str, list[str]]:
    _small_bag(tmp_path / "small")
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    refused: dict[str, list[str]] = {}
    try:
        for node in nodes:
            table = importlib.import_module(NODES[node][0]).PARAMETERS
            for name, value in _range_ends(table):
                rc, err = _start_and_stop(monkeypatch, node, name, value, tmp_path, capfd)
                errors = [ln for ln in err if "error" in ln.lower() or "Traceback" in ln]
                assert "Traceback" not in "\n".join(err), (node, name, value, err)
                if rc == 2:
                    # refused: one line naming the parameter
                    assert len(errors) == 1 and name.split(".")[0] in errors[0], (node, name, value, err)
                    refused.setdefault(node, []).append(f"{name}={value}")
                else:
                    assert rc == 0 and not errors, (node, name, value, rc, err)
    finally:
        signal.signal(signal.SIGINT, handlers[0])
        signal.signal(signal.SIGTERM, handlers[1])
    return refused


@pytest.mark.full  # each main() brings up a DDS participant in this process: about 200 threads by the end
def test_the_hw_node_runs_with_every_value_its_ranges_allow(monkeypatch, tmp_path, capfd):
    """Each end of each range of the hw node: it starts (x_min_m = 1 above the default x_max_m
    and the like are refused by the cross-check, in one line)."""
    refused = _sweep(monkeypatch, tmp_path, capfd, ["hw"])
    # only values that contradict another parameter's default are refused; i_max_a 0 runs
    assert set(refused.get("hw", [])) <= {"x_min_m=1.0", "x_max_m=-1.0"}, refused


@pytest.mark.full
def test_every_node_runs_with_every_value_its_ranges_allow_or_refuses_in_one_line(monkeypatch, tmp_path, capfd):
    refused = _sweep(monkeypatch, tmp_path, capfd, ["observer", "controller", "recorder", "replay"])
    print("refused (contradict another parameter):", refused)


def test_i_max_a_zero_runs_and_holds_the_coil_at_zero_amps(tmp_path):
    """`i_max_a: 0.0` (inside its documented 0..10): the hw node starts, acquires, takes the
    commands and clamps every one to 0 A, counted above the limit."""
    dom = domain_id(84)
    hw = Proc.module("mr_strut_hw.hw_node", ["-p", "i_max_a:=0.0", "-p", "autostart:=active"], ros_env(dom),
                     tmp_path / "hw.log")
    c = HwClient(dom)
    try:
        hw.wait_for("active: current commands accepted")
        assert "running with: i_max_a 0," in hw.text()
        c.wait(lambda: c.node.count_subscribers("/strut/current/command") >= 1, 30, "the command topic matched")
        c.wait(lambda: len(c.blocks) > 100, 30, "frames")

        def above() -> int:
            d = c.hw_diag()
            return int(d[-1]["commands_above_limit"]) if d else 0

        def command_until_counted() -> bool:
            c.command(1.0)
            return above() >= 20

        c.wait(command_until_counted, 30, "commands counted above the limit")
        s = c.samples()
        assert s["current_cmd_a"].size > 1000 and np.all(s["current_cmd_a"] == 0.0)
    finally:
        c.close()
        rc = hw.stop()
    log = hw.text()
    assert rc == 0 and "Traceback" not in log, log[-2000:]
