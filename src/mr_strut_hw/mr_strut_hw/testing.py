"""Helpers for the multi-process tests of mr_strut_hw: ROS environments and node processes.

Not used by the nodes (the ROS client the tests drive the hw node with is hw_client.HwClient).  Each
test passes its own ROS domain id; discovery is localhost only.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
SRC_PATHS = [str(ROOT / "src" / p) for p in ("mr_strut_model", "mr_strut_hw", "mr_strut_controller")]


def domain_id(offset: int) -> int:
    """A test-unique ROS domain id (pid-derived, offset per test) in 1..99.

    Under pytest-xdist each worker (``PYTEST_XDIST_WORKER`` gw0, gw1, ...) draws from its own
    slice of the range, so tests running at the same time in two workers never share a domain."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    workers = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1))
    if worker.startswith("gw") and worker[2:].isdigit() and workers > 1:
        span = 99 // workers
        return 1 + int(worker[2:]) % workers * span + (os.getpid() * 3 + 11 * offset) % span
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
