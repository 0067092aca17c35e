"""``bringup``: the rig in one command.

``ros2 run mr_strut_hw bringup [--params-file FILE] [--bag DIR]`` starts the observer, the
controller, the recorder and the hw node (the sim twin unless the file says ``backend: nidaq``),
each with the same ROS parameter file (default ``share/mr_strut_hw/config/rig.yaml``: one section
per node).  Once every node is up and their topics are matched it configures the hw node (it
acquires, coil at 0 A), waits until the controller answers the frames with the observer's
state, and activates it.  On Ctrl-C (SIGINT) or SIGTERM it deactivates the hw node (0 A), stops
the controller and the observer, shuts the hw node down, and stops the recorder last, which
closes the bag.  If any node ends on its own, everything is stopped the same way (exit 1).

The nodes run in their own process groups, so Ctrl-C reaches only the bring-up, which stops them
in that order; each node is also told to stop (SIGTERM) if the bring-up itself dies.

``--manage-only`` starts no node: it only walks an already started hw node through configure and
activate and deactivates it on Ctrl-C (``launch/rig.launch.py`` runs it beside the four nodes).
"""

from __future__ import annotations

import argparse
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from .config import find_config

PROG = "bringup"
NAMESPACE = "/strut"
READY_TIMEOUT_S = 120.0  # node start-up (imports, numba kernels from the cache) and topic matching
LIVE_TIMEOUT_S = 30.0    # configured hw node -> the controller answering with the observer's state
STOP_TIMEOUT_S = 30.0
# configure waits for the daq/frames matches (start_after_subscribers, at most 10 s) and builds
# the backend (the twin's model: seconds on a loaded 2-core PC)
CONFIGURE_TIMEOUT_S = 60.0
GONE_S = 1.0             # stopping: a hw node that does not answer in this is given up on


@dataclass(frozen=True)
class NodeSpec:
    package: str
    executable: str  # what `ros2 run <package> <executable>` starts
    module: str      # the same entry point as `python -m <module>`
    name: str        # the node's name, in NAMESPACE


# Started in this order; stopped controller, observer, hw node, recorder (the recorder last, so
# the bag holds the hw node's 0 A frames after deactivation).
NODES = (
    NodeSpec("mr_strut_model", "observer_node", "mr_strut_model.observer_node", "mr_strut_observer"),
    NodeSpec("mr_strut_controller", "controller_node", "mr_strut_controller.controller_node", "mr_strut_controller"),
    NodeSpec("mr_strut_hw", "recorder_node", "mr_strut_hw.recorder_node", "mr_strut_recorder"),
    NodeSpec("mr_strut_hw", "hw_node", "mr_strut_hw.hw_node", "mr_strut_hw"),
)
STOP_ORDER = ("controller_node", "observer_node", "hw_node", "recorder_node")
# topic: (publishers, subscribers) the running rig has before the hw node is configured
MATCHED = {
    f"{NAMESPACE}/daq/frames": (1, 3),       # hw -> observer, controller, recorder
    f"{NAMESPACE}/model/state": (1, 1),      # observer -> controller
    f"{NAMESPACE}/current/command": (1, 2),  # controller -> hw, recorder
}


class BringupError(RuntimeError):
    """The rig could not be brought up (one line); ``code`` is the exit code to leave with."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def default_params_file() -> Path:
    return find_config("rig.yaml")


def default_bag() -> Path:
    return Path(datetime.now(UTC).strftime("rig_%Y%m%d_%H%M%S"))


def node_arguments(spec: NodeSpec, params_file: Path, bag: Path) -> list[str]:
    """The ROS arguments a node of the rig is started with (the launch file gives the same)."""
    args = ["--ros-args", "--params-file", str(params_file)]
    if spec.executable == "recorder_node":
        args += ["-p", f"bag_path:={bag}"]
    return args


def _die_with_parent() -> None:
    """In the child: its own process group (Ctrl-C in the terminal reaches only the bring-up),
    and SIGTERM when the bring-up dies (Linux PR_SET_PDEATHSIG)."""
    os.setpgrp()
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class Manager:
    """The bring-up's ROS side: a client of the hw node's lifecycle services, the rig's graph,
    and the controller's status (its own rclpy context and executor thread)."""

    def __init__(self, ros_args: Sequence[str]) -> None:
        import rclpy
        from lifecycle_msgs.srv import ChangeState, GetState
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Float64MultiArray

        from mr_strut_model.frames import FrameError, unpack
        from mr_strut_model.node_common import FRAMES_QOS, msg_data, msg_dims

        from .hw_client import SpinThread

        self.rclpy = rclpy
        self.ctx = Context()
        rclpy.init(args=["bringup", *ros_args], context=self.ctx, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("mr_strut_bringup", namespace=NAMESPACE, context=self.ctx)
        self._types = (ChangeState, GetState)
        self.change = self.node.create_client(ChangeState, f"{NAMESPACE}/mr_strut_hw/change_state")
        self.get = self.node.create_client(GetState, f"{NAMESPACE}/mr_strut_hw/get_state")
        self.live = threading.Event()  # a controller/status row answered with the observer's state

        def on_status(msg: Float64MultiArray) -> None:
            try:
                b = unpack(msg_dims(msg), msg_data(msg), ("safe",), "controller/status")
            except FrameError:
                return
            if (b["safe"] == 0.0).any():
                self.live.set()

        self.node.create_subscription(Float64MultiArray, f"{NAMESPACE}/controller/status", on_status, FRAMES_QOS)
        self.spin = SpinThread(self.node, self.ctx)

    def log(self, text: str) -> None:
        self.node.get_logger().info(text)

    def matched(self) -> bool:
        n = self.node
        return (self.change.service_is_ready() and self.get.service_is_ready()
                and all(n.count_publishers(t) >= p and n.count_subscribers(t) >= s for t, (p, s) in MATCHED.items()))

    def graph(self) -> str:
        return ", ".join(f"{t}: {self.node.count_publishers(t)} pub / {self.node.count_subscribers(t)} sub"
                         for t in MATCHED)

    def _call(self, client: Any, req: Any, timeout_s: float = 20.0) -> Any:
        fut = client.call_async(req)
        t_end = time.monotonic() + timeout_s
        while not fut.done():
            if time.monotonic() > t_end:
                raise BringupError(f"service {client.srv_name}: no answer in {timeout_s:g} s")
            time.sleep(0.01)
        return fut.result()

    def state(self, timeout_s: float = 20.0) -> str:
        return str(self._call(self.get, self._types[1].Request(), timeout_s).current_state.label)

    def transition(self, label: str, timeout_s: float = 20.0) -> bool:
        req = self._types[0].Request()
        req.transition.label = label
        ok = bool(self._call(self.change, req, timeout_s).success)
        self.log(f"hw node {label}: {'done' if ok else 'refused'}")
        return ok

    def close(self) -> None:
        self.spin.close()  # executor stopped and its thread joined before rclpy shuts down
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)


def _wait(cond: Any, timeout_s: float, stop: threading.Event, procs: dict[str, subprocess.Popen] | None) -> bool:
    """Wait for cond(); False on stop or timeout; BringupError if a node process ended."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end and not stop.is_set():
        if cond():
            return True
        _check_alive(procs)
        time.sleep(0.05)
    return False


def _check_alive(procs: dict[str, subprocess.Popen] | None) -> None:
    for exe, p in (procs or {}).items():
        if p.poll() is not None:  # exit 2: it refused its parameters (its own line says which)
            raise BringupError(f"{exe} ended (exit {p.returncode})", 2 if p.returncode == 2 else 1)


def check_sections(params_file: Path) -> None:
    """Every section of the rig's parameter file names one of its nodes (or is a wildcard): a
    misspelt section would otherwise be ignored by every node, its settings silently unused."""
    from mr_strut_model.params import read_yaml_mapping

    from .errors import HwConfigError

    names = {n for spec in NODES
             for n in (spec.name, f"{NAMESPACE}/{spec.name}", f"{NAMESPACE.lstrip('/')}/{spec.name}")}
    for key in read_yaml_mapping(params_file, HwConfigError):
        if "*" not in str(key) and str(key) not in names:
            raise HwConfigError(f"{params_file}: section '{key}' names no node of the rig (nodes: "
                                + ", ".join(f"{NAMESPACE}/{spec.name}" for spec in NODES) + ")")


def check_parameters(params_file: Path) -> None:
    """Every parameter the file gives a node is one that node takes (known, of its type, in its
    range): each node would refuse it alone, in one line, but only once the others had started,
    and the bring-up would leave them half-started.  Checked here, before any node starts."""
    import importlib

    from mr_strut_model.node_common import check_value, params_file_sections

    from .errors import HwConfigError

    sections = params_file_sections(params_file, HwConfigError)
    for spec in NODES:
        table = importlib.import_module(spec.module).PARAMETERS
        full = f"{NAMESPACE}/{spec.name}"
        for key, values in sections.items():
            if "*" in key or key in (spec.name, full, full.lstrip("/")):
                for name, value in values.items():
                    why = check_value(table, name, value, full)
                    if why:
                        raise HwConfigError(f"{params_file}: section '{key}': {why}")


def walk_up(mgr: Manager, stop: threading.Event, procs: dict[str, subprocess.Popen] | None) -> bool:
    """Matched -> configure -> the loop live -> activate.  False if stopped on the way."""
    if not _wait(mgr.matched, READY_TIMEOUT_S, stop, procs):
        if stop.is_set():
            return False
        raise BringupError(f"the rig's topics did not match in {READY_TIMEOUT_S:g} s ({mgr.graph()})")
    mgr.log(f"matched: {mgr.graph()}")
    state = mgr.state()
    if state == "unconfigured" and not mgr.transition("configure", CONFIGURE_TIMEOUT_S):
        raise BringupError("the hw node refused configure (a latched fault? see its log; "
                           "call /strut/mr_strut_hw/reset_fault)")
    # inactive: the twin or the DAQ publishes, coil at 0 A.  Activate once the controller answers
    # the frames with the observer's state: activated earlier, the loop starts in safe mode.
    if not _wait(mgr.live.is_set, LIVE_TIMEOUT_S, stop, procs):
        if stop.is_set():
            return False
        mgr.node.get_logger().warn(f"the controller did not answer with a live observer state in "
                                   f"{LIVE_TIMEOUT_S:g} s; activating anyway (it commands its safe current)")
    if mgr.state() == "inactive" and not mgr.transition("activate"):
        raise BringupError("the hw node refused activate")
    mgr.log("rig up: hw node active, current commands accepted; Ctrl-C to stop")
    return True


def walk_down(mgr: Manager, say: Any) -> None:
    """Deactivate the hw node (0 A) if it is active (its own shutdown drives 0 A as well).

    Bounded: a hw node that has left the graph is not asked, and one that does not answer within
    GONE_S is given up on (under ``ros2 launch`` Ctrl-C reaches every node at once: the hw node
    may be shutting down itself, which drives 0 A).  Says what it did."""
    try:
        if not mgr.get.service_is_ready():
            say("hw node gone: nothing to deactivate (its own shutdown drives 0 A)")
            return
        state = mgr.state(GONE_S)
        if state != "active":
            say(f"hw node {state}: nothing to deactivate")
            return
        mgr.transition("deactivate", GONE_S)
    except BringupError as exc:
        say(f"hw node did not answer ({exc}): given up (its own shutdown drives 0 A)")


def _stop(procs: dict[str, subprocess.Popen], say: Any) -> int:
    """SIGINT each node in STOP_ORDER and wait for it; the worst exit code (a kill counts 1)."""
    worst = 0
    for exe in STOP_ORDER:
        p = procs.get(exe)
        if p is None:
            continue
        if exe == "recorder_node":
            time.sleep(0.5)  # the hw node's last frames reach the recorder
        if p.poll() is None:
            # SIGTERM, not SIGINT: a node still importing (no handler yet, nothing of it open)
            # ends at once without a KeyboardInterrupt traceback; a running one stops as on SIGINT
            p.send_signal(signal.SIGTERM)
        try:
            rc = p.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            say(f"{exe} did not stop in {STOP_TIMEOUT_S:g} s: killed")
            p.kill()
            p.wait(10)
            rc = 1
        say(f"{exe} stopped (exit {rc})")
        worst = max(worst, abs(rc))
    return worst


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=PROG, description="Bring up the MR strut rig: hw node (sim twin by default), "
                                 "observer, controller and recorder from one parameter file.")
    ap.add_argument("--params-file", type=Path, default=None,
                    help="ROS parameter file with a section per node (default: share/mr_strut_hw/config/rig.yaml)")
    ap.add_argument("--bag", type=Path, default=None, help="bag directory to record (must not exist; "
                    "default rig_YYYYmmdd_HHMMSS in the current directory)")
    ap.add_argument("--manage-only", action="store_true",
                    help="start no node: walk a running hw node through configure/activate, deactivate on Ctrl-C")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args_in = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in args_in:  # (ros2 launch passes remappings for the manager node)
        k = args_in.index("--ros-args")
        args_in, ros_args = args_in[:k], ["--ros-args", *args_in[k + 1:]]
    args = build_parser().parse_args(args_in)
    from mr_strut_model.node_common import params_file_values

    from .errors import HwConfigError

    bag = args.bag or default_bag()
    try:
        params_file = Path(args.params_file or default_params_file()).resolve()
        params_file_values(params_file, HwConfigError)
        check_sections(params_file)
        check_parameters(params_file)
        if not args.manage_only and bag.exists():
            raise HwConfigError(f"{bag}: exists already; a bag is never overwritten")
    except HwConfigError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    def say(text: str) -> None:
        print(f"[{PROG}] {text}", file=sys.stderr, flush=True)

    procs: dict[str, subprocess.Popen] = {}
    if not args.manage_only:
        say(f"parameters {params_file}; bag {bag.resolve()}")
        for spec in NODES:
            cmd = [sys.executable, "-m", spec.module, *node_arguments(spec, params_file, bag)]
            procs[spec.executable] = subprocess.Popen(cmd, preexec_fn=_die_with_parent)  # noqa: PLW1509
    code = 0
    mgr = None
    try:
        mgr = Manager(ros_args)
        if walk_up(mgr, stop, procs):
            while not stop.is_set():
                _check_alive(procs)
                time.sleep(0.1)
            say("stopping: deactivate the hw node" + ("" if args.manage_only else
                                                        ", then controller, observer, hw node, recorder"))
    except BringupError as exc:
        say(f"error: {exc}; stopping the rig")
        code = exc.code
    finally:
        if mgr is not None:
            walk_down(mgr, say)
            mgr.close()
        worst = _stop(procs, say)
    if not args.manage_only:
        if code == 0 and worst == 0:
            say(f"bag closed: {bag.resolve()}")
        else:
            drop_empty_bag(bag, say)
    return code or (1 if worst else 0)


def drop_empty_bag(bag: Path, say: Any) -> None:
    """A failed bring-up leaves no bag without messages (a rerun with the same --bag would be
    refused for an empty directory); a bag with messages is kept, a .partial one left to recover."""
    import shutil

    from mr_strut_model.bagio import BagError, read_bag

    if not (bag / "metadata.yaml").is_file():
        return
    try:
        with read_bag(bag) as b:
            n = sum(t.count for t in b.topics.values())
    except BagError:
        return
    if n == 0:
        shutil.rmtree(bag)
        say(f"no messages recorded: {bag.resolve()} removed")


if __name__ == "__main__":
    sys.exit(main())
