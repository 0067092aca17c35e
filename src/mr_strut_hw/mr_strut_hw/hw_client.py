"""A ROS client of the hw node (lifecycle services, commands, diagnostics, frames)."""

from __future__ import annotations

import os
import threading
import time
from typing import Any

import numpy as np


class SpinThread:
    """A single-threaded executor spinning one node on a daemon thread until :meth:`close`
    (which stops it, joins the thread and shuts the executor down: before ``rclpy.shutdown``)."""

    def __init__(self, node: Any, ctx: Any):
        from rclpy.executors import SingleThreadedExecutor

        self.node = node
        self.ctx = ctx
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and self.ctx.ok():
            try:
                self.ex.spin_once(timeout_sec=0.05)
            except Exception:  # the context shut down under us
                return

    def close(self) -> None:
        self._stop.set()
        self.thread.join(5)
        self.ex.remove_node(self.node)
        self.ex.shutdown()


class ClientTimeout(TimeoutError):
    """The hw node did not answer (a service, a topic match, a condition) in time."""


class HwClient:
    """A ROS client of the hw node in its own context and executor thread: drives its lifecycle
    and fault reset through the services, publishes current commands, and collects /diagnostics
    and (optionally) the DAQ frames.  The campaign's ``--ros`` mode, the DDS tests and the
    benchmarks use it."""

    def __init__(self, domain: int, frames: bool = True, node_name: str = "hw_client", states: bool = False):
        """``states``: also collect ``joint_states`` and ``pressure/fluid``, ``pressure/gas``
        (sensor-data QoS) as rows (stamp [s], values...), see :meth:`state_rows`."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from lifecycle_msgs.srv import ChangeState, GetState
        from rclpy.context import Context
        from std_msgs.msg import Float64, Float64MultiArray
        from std_srvs.srv import Trigger

        from mr_strut_model.node_common import COMMAND_QOS, FRAMES_DEEP_QOS, SENSOR_QOS

        self.rclpy = rclpy
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node(node_name, namespace="/strut", context=self.ctx)
        self.lock = threading.Lock()
        self.blocks: list[np.ndarray] = []
        self.frame_rx_s: list[float] = []
        self.diag: list[dict[str, Any]] = []
        if frames:
            self.node.create_subscription(Float64MultiArray, "/strut/daq/frames", self._on_frame,
                                          FRAMES_DEEP_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self.rows: dict[str, list[tuple[float, ...]]] = {"joint_states": [], "pressure/fluid": [], "pressure/gas": []}
        if states:
            from sensor_msgs.msg import FluidPressure, JointState

            def stamp(m: Any) -> float:
                return m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec

            def on_state(m: Any) -> None:
                with self.lock:
                    self.rows["joint_states"].append((stamp(m), m.position[0], m.velocity[0], m.effort[0]))
            self.node.create_subscription(JointState, "/strut/joint_states", on_state, SENSOR_QOS)
            for topic in ("pressure/fluid", "pressure/gas"):
                def on_pressure(m: Any, topic: str = topic) -> None:
                    with self.lock:
                        self.rows[topic].append((stamp(m), m.fluid_pressure, m.variance))
                self.node.create_subscription(FluidPressure, "/strut/" + topic, on_pressure, SENSOR_QOS)
        self.cmd_pub = self.node.create_publisher(Float64, "/strut/current/command", COMMAND_QOS)
        self.change = self.node.create_client(ChangeState, "/strut/mr_strut_hw/change_state")
        self.get = self.node.create_client(GetState, "/strut/mr_strut_hw/get_state")
        self.reset = self.node.create_client(Trigger, "/strut/mr_strut_hw/reset_fault")
        self._types = (ChangeState, GetState, Trigger, Float64)
        self.spin = SpinThread(self.node, self.ctx)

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
    def state_rows(self, topic: str) -> np.ndarray:
        """Rows received on ``joint_states`` (stamp, position, velocity, effort) or ``pressure/...``
        (stamp, fluid_pressure [Pa absolute], variance), as an array."""
        with self.lock:
            return np.array(self.rows[topic], dtype=float).reshape(-1, 4 if topic == "joint_states" else 3)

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
        raise ClientTimeout(f"timed out after {timeout_s} s waiting for {what}")

    def wait_services(self, timeout_s: float = 60.0) -> None:
        for c in (self.change, self.get, self.reset):
            if not c.wait_for_service(timeout_sec=timeout_s):
                raise ClientTimeout(f"service {c.srv_name} not available in {timeout_s} s")

    def wait_matched(self, topic: str, publishers: int = 0, subscribers: int = 0, timeout_s: float = 60.0) -> None:
        self.wait(lambda: self.node.count_publishers(topic) >= publishers
                  and self.node.count_subscribers(topic) >= subscribers, timeout_s,
                  f"{topic}: {publishers} publishers, {subscribers} subscribers")

    def _call(self, client: Any, req: Any, timeout_s: float = 30.0) -> Any:
        fut = client.call_async(req)
        t_end = time.monotonic() + timeout_s
        while not fut.done():
            if time.monotonic() > t_end:
                raise ClientTimeout(f"service {client.srv_name}: no response in {timeout_s} s")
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
        self.spin.close()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)
