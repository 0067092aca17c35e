"""``controller_node``: the semi-active current controller ``/strut/mr_strut_controller``.

One control update per ``daq/frames`` message (on its newest sample), using the newest
``model/state`` from the observer (Q, P1); publishes ``current/command`` (std_msgs/Float64 [A]),
``controller/status`` (a Float64MultiArray frame, STATUS_CHANNELS, one sample per update, so a
command can be traced to the DAQ sample it answers) and ``/diagnostics`` at 1 Hz.  Status rows go
out ``status_rows`` updates to a message (default 10, and at least every 10 ms): every DDS message
costs a Python node ~0.1-0.25 ms of CPU here, and the status is for logging, not for the loop.

Safety: if no ``daq/frames`` or no ``model/state`` arrived for ``stale_timeout_s`` (wall clock)
the node commands the safe current (from a 200 Hz timer when the DAQ itself is silent); NaN or
malformed frames are rejected and counted.  The hardware node's watchdog covers a dead
controller.  Parameters: ``config_file`` (YAML, default the installed config/controller.yaml),
``mode`` (switchable at run time; unknown modes are rejected), ``lag_compensation`` (bool).
The law itself is ROS-free: :mod:`mr_strut_controller.control_law`.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64, Float64MultiArray

from mr_strut_model import frames
from mr_strut_model.observer_node import (
    FRAMES_QOS,
    apply_rt_priority,
    block_msg,
    diagnostic,
    msg_data,
    msg_dims,
    run_node,
)
from mr_strut_model.params import ConfigError, load_parameter_set

from .control_law import MODES, ControllerConfig, ControllerConfigError, CurrentController, Measurement
from .valve_inverse import ValveInverse

NAMESPACE = "/strut"
STATUS_CHANNELS = ("time_s", "sample_index", "dp_ref_pa", "dp_meas_pa", "tau_target_pa", "tau_cmd_pa",
                   "current_cmd_a", "saturation", "cavitation_guard", "safe", "q_m3_s")
STATUS_MAX_AGE_S = 0.01  # a status row waits at most this long (wall clock) for its message
DAQ_NEEDED = ("time_s", "sample_index", "displacement_m", "velocity_m_s", "p_fluid_pa", "p_gas_pa")


def default_config() -> Path:
    try:
        from ament_index_python.packages import get_package_share_directory
        p = Path(get_package_share_directory("mr_strut_controller")) / "config" / "controller.yaml"
        if p.exists():
            return p
    except Exception:  # not installed through colcon: the source tree
        pass
    return Path(__file__).resolve().parents[1] / "config" / "controller.yaml"


class ControllerNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("mr_strut_controller", namespace=NAMESPACE, **kwargs)
        path = self.declare_parameter("config_file", str(default_config())).value
        self.cfg = ControllerConfig.from_yaml(path)
        mode = self.declare_parameter("mode", self.cfg.mode,
                                      ParameterDescriptor(description=" | ".join(MODES))).value
        lagc = self.declare_parameter("lag_compensation", self.cfg.lag_compensation).value
        self.status_rows = int(self.declare_parameter(
            "status_rows", 10, ParameterDescriptor(description="control updates per controller/status message "
                                                   "(1 = one message per update)")).value)
        if self.status_rows < 1:
            raise ControllerConfigError(f"parameter status_rows: {self.status_rows} must be >= 1")
        rt = int(self.declare_parameter(
            "rt_priority", 0, ParameterDescriptor(description="SCHED_FIFO priority of the node's threads, 1-99 "
                                                  "(0: normal scheduling); needs CAP_SYS_NICE or root")).value)
        if mode not in MODES:
            raise ControllerConfigError(f"parameter mode: unknown mode '{mode}'; known: {', '.join(MODES)}")
        self.cfg.mode = mode
        self.cfg.lag_compensation = bool(lagc)
        ps = load_parameter_set(self.cfg.model_params)
        self.ctl = CurrentController(self.cfg, ValveInverse.from_params(ps, self.cfg.i_max_a))
        self.patm = ps["p_atm_pa"]
        # load / compile the numba valve map now, not on the first update with flow
        self.ctl.valve.dp_sensitivity(1e-4, 1e4)
        self.ctl.valve.dp_range_pa(1e-4)
        self.add_on_set_parameters_callback(self._on_params)
        self.cmd_pub = self.create_publisher(Float64, "current/command",
                                             QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.status_pub = self.create_publisher(Float64MultiArray, "controller/status", FRAMES_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # depth 1: a controller that falls behind answers the newest sample, never a queue of old ones
        newest = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(Float64MultiArray, "daq/frames", self._on_frame, newest)
        self.create_subscription(Float64MultiArray, "model/state", self._on_state, newest)
        self.create_timer(0.005, self._watch)
        self.create_timer(1.0, self._diagnostics)
        self.state: dict[str, float] | None = None
        self.t_frame = self.t_state = -math.inf      # wall-clock receipt times (monotonic)
        self.last_index: float | None = None
        self._waiting: dict[str, float] | None = None  # wait_for_state: the frame not answered yet
        self._rows: list[np.ndarray] = []  # status rows not published yet
        self._t_rows = time.monotonic()    # when the oldest of them was made
        self.counts = {"frames": 0, "bad_frames": 0, "nan_frames": 0, "out_of_order": 0, "stale_updates": 0,
                       "mode_rejected": 0}
        self.last_error = ""
        self.last_out = None
        why = apply_rt_priority(rt)  # after the publishers and subscriptions: DDS threads exist now
        if why:
            self.get_logger().warn(why)
        self.get_logger().info(f"controller ready: mode {self.cfg.mode}, lag compensation "
                               f"{'on' if self.cfg.lag_compensation else 'off'}")

    # -- parameters ---------------------------------------------------------------------------
    def _on_params(self, params) -> SetParametersResult:
        for p in params:
            if p.name == "mode":
                if p.value not in MODES:
                    self.counts["mode_rejected"] += 1
                    reason = f"unknown mode '{p.value}'; known: {', '.join(MODES)}"
                    self.get_logger().error(f"parameter mode rejected: {reason}")
                    return SetParametersResult(successful=False, reason=reason)
            elif p.name == "lag_compensation" and not isinstance(p.value, bool):
                return SetParametersResult(successful=False, reason="lag_compensation must be a bool")
            elif p.name == "config_file":
                return SetParametersResult(successful=False, reason="config_file is read at start-up only")
        for p in params:
            if p.name == "mode":
                self.ctl.set_mode(p.value)
                self.get_logger().info(f"mode -> {p.value}")
            elif p.name == "lag_compensation":
                self.ctl.lag.enabled = bool(p.value)
        return SetParametersResult(successful=True)

    # -- inputs -------------------------------------------------------------------------------
    def _on_state(self, msg: Float64MultiArray) -> None:
        try:
            b = frames.unpack(msg_dims(msg), msg_data(msg), frames.STATE_CHANNELS, "model/state")
        except frames.FrameError as exc:
            self.counts["bad_frames"] += 1
            self.last_error = str(exc)
            return
        last = {lab: float(b.data[i, -1]) for i, lab in enumerate(b.labels)}
        if not all(math.isfinite(last[k]) for k in ("q_m3_s", "p1_abs_pa", "tau_y_pa")):
            self.counts["nan_frames"] += 1
            self.last_error = "model/state: NaN in the newest sample"
            return
        self.state = last
        self.t_state = time.monotonic()
        if self._waiting is not None and last["time_s"] >= self._waiting["time_s"]:
            s, self._waiting = self._waiting, None
            self._answer(s)

    def _stale(self, now: float, t_sample: float | None = None) -> bool:
        """Observer or DAQ silent for stale_timeout_s (wall clock), or the observer's newest state
        older than that in data time than the sample being answered (observer fallen behind)."""
        to = self.cfg.stale_timeout_s
        if self.state is None or now - self.t_state > to or now - self.t_frame > to:
            return True
        return t_sample is not None and t_sample - self.state["time_s"] > to

    def _on_frame(self, msg: Float64MultiArray) -> None:
        try:
            b = frames.unpack(msg_dims(msg), msg_data(msg), DAQ_NEEDED, "daq/frames")
        except frames.FrameError as exc:
            self.counts["bad_frames"] += 1
            self.last_error = str(exc)
            self.get_logger().warn(self.last_error, throttle_duration_sec=1.0)
            return
        col = b.data[:, -1]
        s = {lab: float(col[i]) for i, lab in enumerate(b.labels)}
        if not all(math.isfinite(s[k]) for k in DAQ_NEEDED):
            self.counts["nan_frames"] += 1
            self.last_error = "daq/frames: NaN in the newest sample; frame ignored"
            self.get_logger().warn(self.last_error, throttle_duration_sec=1.0)
            return
        if self.last_index is not None and s["sample_index"] <= self.last_index:
            self.counts["out_of_order"] += 1
            self.last_error = f"daq/frames: sample index {s['sample_index']:.0f} not after {self.last_index:.0f}"
            return
        self.last_index = s["sample_index"]
        self.t_frame = time.monotonic()
        self.counts["frames"] += 1
        if self.cfg.wait_for_state and not self._stale(self.t_frame) and self.state["time_s"] < s["time_s"]:
            # answered when the observer's state for this sample arrives (_on_state); a newer
            # frame replaces a waiting one; an observer silent for stale_timeout_s is not waited
            # for (the frame is answered at once, with the safe current)
            self._waiting = s
            return
        self._answer(s)

    def _answer(self, s: dict[str, float]) -> None:
        """One control update for the DAQ sample s and the newest observer state; publish it."""
        now = time.monotonic()
        if self._stale(now, s["time_s"]):
            self.counts["stale_updates"] += 1
            out = self.ctl.safe(s["time_s"])
            q = math.nan
        else:
            st = self.state
            m = Measurement(time_s=s["time_s"], displacement_m=s["displacement_m"], velocity_m_s=s["velocity_m_s"],
                            dp_pa=s["p_fluid_pa"] - s["p_gas_pa"], p_gas_pa=s["p_gas_pa"], q_m3_s=st["q_m3_s"],
                            p1_abs_pa=st["p1_abs_pa"], late=time.time() - s["time_s"] > self.cfg.max_frame_age_s)
            out = self.ctl.update(m)
            q = st["q_m3_s"]
        self._publish(out, s["time_s"], s["sample_index"], s["p_fluid_pa"] - s["p_gas_pa"], q)

    def _publish(self, out, t_s: float, index: float, dp_meas: float, q: float) -> None:
        self.cmd_pub.publish(Float64(data=float(out.current_a)))
        self.last_out = out
        if not self._rows:
            self._t_rows = time.monotonic()
        self._rows.append(np.array([t_s, index, out.dp_ref_pa, dp_meas, out.tau_target_pa, out.tau_cmd_pa,
                                    out.current_a, out.saturation, float(out.cavitation_guard), float(out.safe), q]))
        if len(self._rows) >= self.status_rows:
            self._flush_status()

    def _flush_status(self) -> None:
        if self._rows:
            rows, self._rows = self._rows, []
            self.status_pub.publish(block_msg(STATUS_CHANNELS, np.column_stack(rows)))

    def _watch(self) -> None:
        """The DAQ went silent: keep commanding the safe current (time from the wall clock)."""
        now = time.monotonic()
        if self._rows and now - self._t_rows > STATUS_MAX_AGE_S:
            self._flush_status()
        if now - self.t_frame > self.cfg.stale_timeout_s:
            t_data = (self.ctl.t_last_s or 0.0) + 0.005
            out = self.ctl.safe(t_data)
            self.counts["stale_updates"] += 1
            self._publish(out, t_data, math.nan, math.nan, math.nan)

    def _diagnostics(self) -> None:
        c = self.ctl.counts
        now = time.monotonic()
        stale = self._stale(now)
        values = {"mode": self.cfg.mode, "lag_compensation": str(self.ctl.lag.enabled).lower(),
                  "current_a": f"{self.ctl.i_last_a:.4f}", "stale": str(stale).lower(),
                  "observer_age_s": f"{now - self.t_state:.4f}", "daq_age_s": f"{now - self.t_frame:.4f}",
                  **{k: str(v) for k, v in c.items()}, **{k: str(v) for k, v in self.counts.items()},
                  "last_error": self.last_error}
        if stale:
            level, msg = DiagnosticStatus.WARN, f"stale inputs: safe current {self.cfg.safe_current_a:g} A"
        elif c["saturated_high"] or c["saturated_low"]:
            level = DiagnosticStatus.WARN
            msg = (f"reference out of the valve's reach: {c['saturated_high']} updates above, "
                   f"{c['saturated_low']} below (saturated at the limits)")
        else:
            level, msg = DiagnosticStatus.OK, f"mode {self.cfg.mode}, {self.ctl.i_last_a:.3f} A"
        self.diag_pub.publish(diagnostic(self, f"{NAMESPACE}/mr_strut_controller: control", level, msg, values))

    def close(self) -> None:
        """Shutdown: leave the coil at the safe current (the hw node then times out to 0 A)."""
        try:
            self.cmd_pub.publish(Float64(data=float(self.cfg.safe_current_a)))
            self._flush_status()
        except Exception:  # context already gone
            pass


def main(argv: Sequence[str] | None = None) -> int:
    return run_node(ControllerNode, "controller_node", argv, (ConfigError, ControllerConfigError))


if __name__ == "__main__":
    sys.exit(main())
