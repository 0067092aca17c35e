"""Helpers for the multi-process (DDS) tests: node processes, an in-test recorder, configs.

No tests here.  Every test gets its own ROS_DOMAIN_ID (pid-derived + an offset per test) and
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, so tests never see each other.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from mr_strut_hw.testing import Proc

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
SRC_PATHS = [str(ROOT / "src" / p) for p in ("mr_strut_model", "mr_strut_hw", "mr_strut_controller")]


def ros_env(offset: int, extra_pythonpath: list[str] | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id(offset))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONPATH"] = os.pathsep.join((extra_pythonpath or []) + SRC_PATHS + [env.get("PYTHONPATH", "")])
    env["PYTHONUNBUFFERED"] = "1"
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


def domain_id(offset: int) -> int:
    """A test-unique domain id in 100..229 (valid for Fast DDS on localhost); under pytest-xdist
    each worker draws from its own slice, so concurrent tests never share a domain."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    workers = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1))
    if worker.startswith("gw") and worker[2:].isdigit() and workers > 1:
        span = 130 // workers
        return 100 + int(worker[2:]) % workers * span + (os.getpid() + 7 * offset) % span
    return 100 + (os.getpid() + 7 * offset) % 130


# one process helper for every DDS test (mr_strut_hw.testing.Proc), under the name these tests use
NodeProc = Proc


def module_proc(module: str, ros_args: list[str], env: dict[str, str], log: Path) -> Proc:
    return Proc.module(module, ros_args, env, log)


def hw_params(path: Path, **values: object) -> Path:
    """A hw_node params file: the installed defaults with these values changed."""
    base = yaml.safe_load((ROOT / "src/mr_strut_hw/config/hw_node.yaml").read_text())
    base["/**"]["ros__parameters"].update(values)
    path.write_text(yaml.safe_dump(base))
    return path


def controller_params(path: Path, **values: object) -> Path:
    """A controller_node params file: the installed defaults (config/controller.yaml, a ROS
    parameter file) with these values changed (references as nested mappings)."""
    base = yaml.safe_load((ROOT / "src/mr_strut_controller/config/controller.yaml").read_text())
    base["/**"]["ros__parameters"].update(values)
    path.write_text(yaml.safe_dump(base))
    return path


class Recorder:
    """In-test subscriber (own rclpy context, own thread) collecting frames and commands."""

    def __init__(self, domain: int, topics: dict[str, str]):
        import rclpy
        from rclpy.context import Context
        from std_msgs.msg import Float64, Float64MultiArray

        from mr_strut_hw.hw_client import SpinThread
        from mr_strut_model import frames
        from mr_strut_model.node_common import FRAMES_QOS, msg_data, msg_dims

        self.rclpy = rclpy
        self.ctx = Context()
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("test_recorder", namespace="/strut", context=self.ctx)
        self.data: dict[str, list] = {k: [] for k in topics}
        self.stamps: dict[str, list[float]] = {k: [] for k in topics}
        self.lock = threading.Lock()
        for key, kind in topics.items():
            if kind == "frames":
                def cb(m, key=key):
                    b = frames.unpack(msg_dims(m), msg_data(m))
                    with self.lock:
                        self.data[key].append(b.data.copy())
                        self.stamps[key].append(time.time())
                        if not hasattr(self, f"labels_{key.replace('/', '_')}"):
                            setattr(self, f"labels_{key.replace('/', '_')}", b.labels)
                self.node.create_subscription(Float64MultiArray, key, cb, FRAMES_QOS)
            elif kind == "clock":
                from rosgraph_msgs.msg import Clock

                def cb3(m, key=key):
                    with self.lock:
                        self.data[key].append(m.clock.sec + 1e-9 * m.clock.nanosec)
                        self.stamps[key].append(time.time())
                self.node.create_subscription(Clock, key, cb3, 100)
            else:
                def cb2(m, key=key):
                    with self.lock:
                        self.data[key].append(float(m.data))
                        self.stamps[key].append(time.time())
                self.node.create_subscription(Float64, key, cb2, 100)
        self.spin = SpinThread(self.node, self.ctx)

    def frames(self, key: str) -> np.ndarray:
        with self.lock:
            return np.hstack(self.data[key]) if self.data[key] else np.zeros((0, 0))

    def labels(self, key: str) -> tuple[str, ...]:
        return getattr(self, f"labels_{key.replace('/', '_')}")

    def values(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        with self.lock:
            return np.asarray(self.stamps[key]), np.asarray(self.data[key])

    def close(self) -> None:
        self.spin.close()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)


def wait_graph(rec: Recorder, node_names: list[str], subscribed: dict[str, int], timeout_s: float = 30.0,
               published: dict[str, int] | None = None) -> None:
    """Wait until these nodes are discovered and these topics have that many subscribers (and,
    in ``published``, publishers)."""
    published = published or {}
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        names = set(rec.node.get_node_names())
        if (all(n in names for n in node_names)
                and all(rec.node.count_subscribers(t) >= k for t, k in subscribed.items())
                and all(rec.node.count_publishers(t) >= k for t, k in published.items())):
            time.sleep(0.3)  # let the endpoint discovery settle
            return
        time.sleep(0.05)
    counts = ([f"{t}: {rec.node.count_subscribers(t)} subscribers" for t in subscribed]
              + [f"{t}: {rec.node.count_publishers(t)} publishers" for t in published])
    raise AssertionError(f"graph not ready: nodes {sorted(rec.node.get_node_names())}, " + ", ".join(counts))


def lifecycle(rec: Recorder, node: str, transitions: list[str], timeout_s: float = 20.0) -> None:
    """Drive a lifecycle node through transitions ('configure', 'activate', ...) via its service."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    ids = {"configure": Transition.TRANSITION_CONFIGURE, "activate": Transition.TRANSITION_ACTIVATE,
           "deactivate": Transition.TRANSITION_DEACTIVATE, "cleanup": Transition.TRANSITION_CLEANUP}
    cli = rec.node.create_client(ChangeState, f"{node}/change_state")
    assert cli.wait_for_service(timeout_sec=timeout_s), f"no {node}/change_state service"
    for tr in transitions:
        req = ChangeState.Request()
        req.transition.id = ids[tr]
        fut = cli.call_async(req)
        t_end = time.monotonic() + timeout_s
        while not fut.done() and time.monotonic() < t_end:
            time.sleep(0.01)
        assert fut.done() and fut.result().success, f"{node}: transition {tr} failed"
    rec.node.destroy_client(cli)
