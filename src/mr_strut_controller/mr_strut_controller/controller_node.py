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
controller.  Parameters: every setting of the control law as a ROS parameter (PARAMETERS, with
descriptions and ranges; defaults from the installed ROS parameter file config/controller.yaml,
``--params-file`` and ``-p`` override them); ``mode`` (unknown modes are rejected) and
``lag_compensation`` can be changed while the node runs.  The law itself is ROS-free:
:mod:`mr_strut_controller.control_law`.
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
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from std_msgs.msg import Float64, Float64MultiArray

from mr_strut_model import frames
from mr_strut_model.node_common import (
    COMMAND_QOS,
    DIAGNOSTICS_DEPTH,
    FRAMES_QOS,
    NAMESPACE,
    NEWEST_QOS,
    Param,
    apply_rt_priority,
    block_msg,
    declare_parameters,
    diagnostic,
    format_limits,
    msg_data,
    msg_dims,
    params_file_values,
    run_node,
)
from mr_strut_model.params import ConfigError, load_parameter_set

from .control_law import (
    MODES,
    REFERENCE_KINDS,
    ControllerConfig,
    ControllerConfigError,
    CurrentController,
    Measurement,
)
from .model_inverse import valve_inverse_for

STATUS_CHANNELS = ("time_s", "sample_index", "dp_ref_pa", "dp_meas_pa", "tau_target_pa", "tau_cmd_pa",
                   "current_cmd_a", "saturation", "cavitation_guard", "safe", "q_m3_s")
STATUS_MAX_AGE_S = 0.01  # a status row waits at most this long (wall clock) for its message
DAQ_NEEDED = ("time_s", "sample_index", "displacement_m", "velocity_m_s", "p_fluid_pa", "p_gas_pa")


def _reference_params(key: str, unit: str, what: str) -> dict[str, Param]:
    return {
        f"{key}.kind": Param("constant", f"{what} reference wave: {' | '.join(REFERENCE_KINDS)}"),
        f"{key}.offset_{unit}": Param(0.0, f"{what} reference offset [{unit.upper() if unit == 'n' else 'Pa'}]",
                                      (-1e8, 1e8)),
        f"{key}.amplitude_{unit}": Param(0.0, f"{what} reference amplitude [{unit.upper() if unit == 'n' else 'Pa'}]",
                                         (-1e8, 1e8)),
        f"{key}.frequency_hz": Param(0.0, f"{what} reference frequency [Hz] (0: constant)", (0.0, 1e4)),
        f"{key}.start_s": Param(0.0, f"{what} reference start after the mode is entered [s]", (0.0, 1e6)),
    }


# The controller's ROS parameters: every ControllerConfig setting (the references as dotted
# names) plus the node's own.  Defaults are the installed config/controller.yaml's values.
PARAMETERS: dict[str, Param] = {
    "mode": Param("passive", f"control mode: {' | '.join(MODES)} (may change while running)", dynamic=True),
    "model_params": Param("identified", "parameter set for the inverted valve map: initial | identified | FILE"),
    "passive_current_a": Param(0.5, "passive mode: constant coil current [A]", (0.0, 10.0)),
    "safe_current_a": Param(0.0, "current commanded when the observer or the DAQ goes stale [A]", (0.0, 10.0)),
    "i_min_a": Param(0.0, "current clamp, low [A]", (0.0, 10.0)),
    "i_max_a": Param(2.39, "current clamp, high [A]", (0.0, 10.0)),
    "rate_limit_a_per_s": Param(2000.0, "current slew limit [A/s]", (1e-3, 1e7)),
    "stale_timeout_s": Param(0.05, "observer or DAQ silent this long -> safe current [s]", (1e-4, 60.0)),
    "max_frame_age_s": Param(0.01, "sample older than this on arrival -> feed-forward only [s]", (1e-5, 3600.0)),
    "wait_for_state": Param(False, "answer each frame only once the observer's state for it is in (lockstep runs)"),
    "lag_compensation": Param(True, "invert the 1.8 ms yield-stress lag (Eq 7) (may change while running)",
                              dynamic=True),
    "tau_m_s": Param(1.8e-3, "yield-stress lag time constant [s]", (1e-6, 1.0)),
    "lag_horizon_s": Param(1.0e-3, "horizon of the lag inverse [s] (= control period: deadbeat)", (1e-6, 1.0)),
    "preview_s": Param(1.5e-3, "reference look-ahead covering the sample -> coil delay [s]", (0.0, 1.0)),
    "flow_source": Param("observer", "valve flow from: observer (model/state q_m3_s) | velocity (a2i * xdot)"),
    "kp": Param(0.3, "PI proportional gain on the pressure-drop error, in yield-stress units [1]", (0.0, 1e3)),
    "ki_per_s": Param(150.0, "PI integral gain [1/s]", (0.0, 1e6)),
    "q_min_m3_s": Param(2e-6, "below this flow no feedback (the plug holds) [m^3/s]", (0.0, 1.0)),
    "cavitation_guard": Param(True, "cap the current on extension so chamber 2 stays above p_min_abs_pa"),
    "p_min_abs_pa": Param(50e3, "chamber 2 not below this absolute pressure on extension [Pa]", (0.0, 1e7)),
    **_reference_params("dp_reference", "pa", "dp_tracking: pressure-drop"),
    **_reference_params("force_reference", "n", "force_tracking: force"),
    "absorber_mass_kg": Param(50.0, "constant_force: effective landing mass [kg]", (1e-3, 1e5)),
    "absorber_x_end_m": Param(0.055, "constant_force: stroke by which the energy is absorbed [m]", (1e-4, 1.0)),
    "absorber_v_min_m_s": Param(0.01, "constant_force: no force demanded below this velocity [m/s]", (0.0, 10.0)),
    "status_rows": Param(10, "control updates per controller/status message (1 = one message per update)",
                         (1, 10_000)),
    "rt_priority": Param(0, "SCHED_FIFO priority of the node's threads, 1-99 (0: normal scheduling); "
                            "needs CAP_SYS_NICE or root", (0, 99)),
}
NODE_ONLY = ("status_rows", "rt_priority")
LIMITS = ("i_min_a", "i_max_a", "safe_current_a", "passive_current_a", "rate_limit_a_per_s", "stale_timeout_s",
          "max_frame_age_s")


def default_config() -> Path:
    """The installed config/controller.yaml (the source tree's when not installed through colcon)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        p = Path(get_package_share_directory("mr_strut_controller")) / "config" / "controller.yaml"
        if p.exists():
            return p
    except Exception:  # not installed through colcon: the source tree
        pass
    return Path(__file__).resolve().parents[1] / "config" / "controller.yaml"


def config_from_parameters(values: dict[str, Any]) -> ControllerConfig:
    """The ControllerConfig of these parameter values (dotted reference names nested), validated."""
    nested: dict[str, Any] = {}
    for name, v in values.items():
        if name in NODE_ONLY:
            continue
        head, dot, tail = name.partition(".")
        if dot:
            nested.setdefault(head, {})[tail] = v
        else:
            nested[name] = v
    return ControllerConfig.from_mapping(nested, "controller parameters")


class ControllerNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("mr_strut_controller", namespace=NAMESPACE, **kwargs)
        defaults = params_file_values(default_config(), ControllerConfigError)
        unknown = sorted(set(defaults) - set(PARAMETERS))
        if unknown:
            raise ControllerConfigError(f"{default_config()}: unknown parameter(s) {', '.join(unknown)}")
        p = declare_parameters(self, PARAMETERS, defaults)
        if p["mode"] not in MODES:
            raise ControllerConfigError(f"parameter mode: unknown mode '{p['mode']}'; known: {', '.join(MODES)}")
        self.cfg = config_from_parameters(p)
        self.status_rows = int(p["status_rows"])
        ps = load_parameter_set(self.cfg.model_params)  # a FILE may list its effects: the inverse takes them
        self.ctl = CurrentController(self.cfg, valve_inverse_for(ps, self.cfg.i_max_a))
        self.patm = ps["p_atm_pa"]
        # load / compile the numba valve map now, not on the first update with flow
        self.ctl.valve.dp_sensitivity(1e-4, 1e4)
        self.ctl.valve.dp_range_pa(1e-4)
        self.add_on_set_parameters_callback(self._on_params)
        self.cmd_pub = self.create_publisher(Float64, "current/command", COMMAND_QOS)
        self.status_pub = self.create_publisher(Float64MultiArray, "controller/status", FRAMES_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_DEPTH)
        # depth 1: a controller that falls behind answers the newest sample, never a queue of old ones
        self.create_subscription(Float64MultiArray, "daq/frames", self._on_frame, NEWEST_QOS)
        self.create_subscription(Float64MultiArray, "model/state", self._on_state, NEWEST_QOS)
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
        why = apply_rt_priority(int(p["rt_priority"]))  # after the publishers and subscriptions: DDS threads exist
        if why:
            self.get_logger().warn(why)
        self.get_logger().info(f"running with: {format_limits(vars(self.cfg), LIMITS)}; model {self.cfg.model_params}")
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
        for p in params:
            if p.name == "mode":
                self.ctl.set_mode(p.value)
                self.cfg.mode = p.value
                self.get_logger().info(f"mode -> {p.value}")
            elif p.name == "lag_compensation":
                self.ctl.lag.enabled = bool(p.value)
                self.get_logger().info(f"lag compensation -> {'on' if p.value else 'off'}")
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
