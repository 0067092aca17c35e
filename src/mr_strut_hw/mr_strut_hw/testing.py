"""Helpers for the multi-process tests of mr_strut_hw (node processes, an in-test ROS client).

Not used by the nodes.  Each test passes its own ROS domain id; discovery is localhost only.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
SRC_PATHS = [str(ROOT / "src" / p) for p in ("mr_strut_model", "mr_strut_hw", "mr_strut_controller")]


def domain_id(offset: int) -> int:
    """A test-unique ROS domain id (pid-derived, offset per test) in 1..99."""
    return 1 + (os.getpid() * 3 + 11 * offset) % 99


def ros_env(domain: int, pythonpath: list[str] | None = None, ament_prefix: list[str] | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONPATH"] = os.pathsep.join((pythonpath if pythonpath is not None else SRC_PATHS)
                                        + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    if ament_prefix is not None:
        env["AMENT_PREFIX_PATH"] = os.pathsep.join(ament_prefix)
    return env


class Proc:
    """A node process; stdout+stderr into a log file."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path):
        self.args = args
        self.log = log
        self.fh = open(log, "w")  # noqa: SIM115 - closed in stop()
        self.p = subprocess.Popen(args, env=env, stdout=self.fh, stderr=subprocess.STDOUT, cwd=ROOT)

    @classmethod
    def module(cls, module: str, ros_args: list[str], env: dict[str, str], log: Path) -> Proc:
        return cls([sys.executable, "-m", module, "--ros-args", *ros_args], env, log)

    def text(self) -> str:
        if not self.fh.closed:
            self.fh.flush()
        return self.log.read_text()

    def wait_for(self, needle: str, timeout_s: float = 90.0) -> None:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if needle in self.text():
                return
            if self.p.poll() is not None:
                raise AssertionError(f"{self.log.name} exited ({self.p.returncode}) before '{needle}':\n"
                                     f"{self.text()[-3000:]}")
            time.sleep(0.05)
        raise AssertionError(f"{self.log.name}: no '{needle}' within {timeout_s} s:\n{self.text()[-3000:]}")

    def kill(self) -> None:
        """SIGKILL (a crashed node: no shutdown code runs); the log stays open for text()."""
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(5)

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 30.0) -> int:
        if self.fh.closed:
            return int(self.p.returncode)
        if self.p.poll() is None:
            self.p.send_signal(sig)
            try:
                self.p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
                self.fh.close()
                raise AssertionError(f"{self.log.name} did not stop on signal {sig}:\n{self.text()[-3000:]}") from None
        self.fh.close()
        return int(self.p.returncode)


class RosClient:
    """In-test ROS node (own context + executor thread): frames, diagnostics, commands, lifecycle."""

    def __init__(self, domain: int, frames: bool = True):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from lifecycle_msgs.srv import ChangeState, GetState
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64, Float64MultiArray
        from std_srvs.srv import Trigger

        self.rclpy = rclpy
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("hw_test_client", namespace="/strut", context=self.ctx)
        self.lock = threading.Lock()
        self.blocks: list[np.ndarray] = []
        self.frame_rx_s: list[float] = []
        self.diag: list[dict[str, Any]] = []
        if frames:
            self.node.create_subscription(Float64MultiArray, "/strut/daq/frames", self._on_frame,
                                          QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self.cmd_pub = self.node.create_publisher(Float64, "/strut/current/command",
                                                  QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.change = self.node.create_client(ChangeState, "/strut/mr_strut_hw/change_state")
        self.get = self.node.create_client(GetState, "/strut/mr_strut_hw/get_state")
        self.reset = self.node.create_client(Trigger, "/strut/mr_strut_hw/reset_fault")
        self._types = (ChangeState, GetState, Trigger, Float64)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            try:
                self.ex.spin_once(timeout_sec=0.05)
            except Exception:  # context shut down under us
                return

    def _on_frame(self, msg: Any) -> None:
        from mr_strut_model.frames import unpack

        dims = [(d.label, int(d.size), int(d.stride)) for d in msg.layout.dim]
        b = unpack(dims, np.frombuffer(msg.data, dtype=np.float64))
        with self.lock:
            self.blocks.append(b.data.copy())
            self.frame_rx_s.append(time.time())
            self.labels = b.labels

    def _on_diag(self, msg: Any) -> None:
        with self.lock:
            for st in msg.status:
                d = {kv.key: kv.value for kv in st.values}
                d["_name"], d["_level"], d["_message"] = st.name, int.from_bytes(st.level, "little") if isinstance(
                    st.level, bytes) else int(st.level), st.message
                self.diag.append(d)

    # -- queries ----------------------------------------------------------------------------
    def samples(self) -> dict[str, np.ndarray]:
        with self.lock:
            if not self.blocks:
                return {}
            data = np.concatenate(self.blocks, axis=1)
            labels = self.labels
        return {lab: data[k] for k, lab in enumerate(labels)}

    def hw_diag(self) -> list[dict[str, Any]]:
        with self.lock:
            return [d for d in self.diag if d["_name"].endswith("mr_strut_hw: acquisition")]

    def wait(self, cond: Any, timeout_s: float, what: str) -> None:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if cond():
                return
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")

    def wait_services(self, timeout_s: float = 60.0) -> None:
        for c in (self.change, self.get, self.reset):
            if not c.wait_for_service(timeout_sec=timeout_s):
                raise AssertionError(f"service {c.srv_name} not available")

    def wait_matched(self, topic: str, publishers: int = 0, subscribers: int = 0, timeout_s: float = 60.0) -> None:
        self.wait(lambda: self.node.count_publishers(topic) >= publishers
                  and self.node.count_subscribers(topic) >= subscribers, timeout_s,
                  f"{topic}: {publishers} publishers, {subscribers} subscribers")

    def _call(self, client: Any, req: Any, timeout_s: float = 30.0) -> Any:
        fut = client.call_async(req)
        t_end = time.monotonic() + timeout_s
        while not fut.done():
            if time.monotonic() > t_end:
                raise AssertionError(f"service {client.srv_name}: no response in {timeout_s} s")
            time.sleep(0.01)
        return fut.result()

    def transition(self, label: str) -> bool:
        ChangeState = self._types[0]
        req = ChangeState.Request()
        req.transition.label = label
        return bool(self._call(self.change, req).success)

    def state(self) -> str:
        return str(self._call(self.get, self._types[1].Request()).current_state.label)

    def reset_fault(self) -> tuple[bool, str]:
        r = self._call(self.reset, self._types[2].Request())
        return bool(r.success), str(r.message)

    def command(self, current_a: float) -> None:
        self.cmd_pub.publish(self._types[3](data=float(current_a)))

    def close(self) -> None:
        self._stop.set()
        self.thread.join(5)
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)
