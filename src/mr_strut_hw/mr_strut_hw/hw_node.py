"""``hw_node``: the lifecycle (managed) hardware node ``/strut/mr_strut_hw``.

States (rclpy.lifecycle, in the spirit of ros2_control hardware components):

* unconfigured: nothing runs, coil at 0 A;
* inactive (after configure): the backend acquires and the node publishes ``daq/frames``,
  ``joint_states``, ``pressure/fluid`` and ``pressure/gas``; the coil is held at 0 A;
* active: ``current/command`` is accepted (clamped, counted, watchdog) and sent to the amplifier;
* deactivate / cleanup / shutdown / error: 0 A first.

A fault (over-pressure, over-travel, actuator limit, backend error) drives 0 A in the
acquisition thread at once, then the node goes through ErrorProcessing (0 A, acquisition
stopped) to unconfigured with the fault *latched*: configure is refused until the operator calls
``~/reset_fault`` (std_srvs/Trigger).  ``/diagnostics`` at 1 Hz whatever the state.  The logic is
in ROS-free modules (acquisition, safety, backends, protocols); this file is the ROS shell.
"""

from __future__ import annotations

import array
import json
import math
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.exceptions import NameValidationException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension
from std_srvs.srv import Trigger

from mr_strut_model.frames import DAQ_CHANNELS, pack
from mr_strut_model.io_csv import DataError
from mr_strut_model.node_common import (
    COMMAND_QOS,
    DIAGNOSTICS_DEPTH,
    FRAMES_DEEP_QOS,
    NAMESPACE,
    SENSOR_QOS,
    Param,
    apply_rt_priority,
    declare_parameters,
    format_limits,
    freeze_startup_heap,
    gc_health,
    lifecycle_services,
)
from mr_strut_model.node_common import run_node as _run_node
from mr_strut_model.workbench.standard_topics import P_ATM_PA  # FluidPressure is absolute: gauge + this

from .acquisition import CH, CURRENT_SOURCES, Acquisition
from .backends import BACKENDS, make_backend
from .backends.base import Backend
from .config import find_config, read_yaml
from .errors import BackendError, HwConfigError
from .protocols import by_name
from .safety import Fault, SafetyLimits, SafetySupervisor

NODE_NAME = "mr_strut_hw"
FAULT_POLL_S = 0.02  # the lifecycle follows a fault within this (the coil is at 0 A at once)
MATCH_WAIT_S = 10.0  # start_after_subscribers: configure waits at most this long for the matches

PARAMETERS: dict[str, Param] = {
    "backend": Param("sim", f"hardware backend: {' | '.join(BACKENDS)}"),
    "sample_rate_hz": Param(10000.0, "DAQ sample rate [Hz]", (100.0, 100000.0)),
    "frame_samples": Param(10, "samples per daq/frames message", (1, 10000)),
    "state_every_frames": Param(1, "publish joint_states and pressure/* every n frames", (1, 100000)),
    "truth_config": Param("truth_default.yaml", "sim: truth + sensor config (share/mr_strut_hw/config name or path)"),
    "ideal_sensor": Param(False, "sim: bypass the sensor model (no noise, no quantisation)"),
    "realtime": Param(True, "sim: pace by the wall clock (false: as fast as possible)"),
    "lockstep": Param(False, "sim, active: after each frame wait for the controller's command (up to "
                             "watchdog_timeout_s) before the next frame -- a one-frame command delay whatever "
                             "the machine's load (with realtime, also never ahead of the clock)"),
    "nidaq_config": Param("nidaq.yaml", "nidaq: channel map and scaling (share/mr_strut_hw/config name or path)"),
    "protocol": Param("hold", "actuator demand: 'hold' or a campaign test name (mr_strut_hw.protocols)"),
    "hold_x_m": Param(0.0, "position held by the 'hold' protocol [m]", (-0.1, 0.1)),
    "current_source": Param("topic", f"coil current from: {' | '.join(CURRENT_SOURCES)}"),
    "command_topic": Param("current/command", "the only topic current commands are taken from (std_msgs/Float64 "
                                              "[A]; relative names are in the node's namespace)"),
    "exit_when_done": Param(False, "leave the process when the protocol has run to its end"),
    "start_after_subscribers": Param(0, "configure starts the acquisition only once daq/frames has this many "
                                        f"matched subscribers (at most {MATCH_WAIT_S:g} s, then it starts and "
                                        "warns): a recorder among them gets the first sample", (0, 1000)),
    "autostart": Param("", "'' (lifecycle services drive the node) | inactive | active"),
    "i_max_a": Param(2.39, "current clamp [A] (paper Table 1); 0 locks the coil at 0 A", (0.0, 10.0)),
    "watchdog_timeout_s": Param(0.1, "command watchdog: 0 A when commands stop this long [s]", (1e-3, 60.0)),
    "p_max_gauge_pa": Param(21e6, "over-pressure fault threshold [Pa gauge]", (1e5, 1e8)),
    "x_min_m": Param(-0.002, "over-travel fault below this displacement [m]", (-1.0, 1.0)),
    "x_max_m": Param(0.058, "over-travel fault above this displacement [m]", (-1.0, 1.0)),
    "force_max_n": Param(25000.0, "actuator force limit [N]", (1.0, 1e6)),
    "velocity_max_m_s": Param(1.0, "actuator velocity limit [m/s]", (1e-3, 100.0)),
    "rt_priority": Param(0, "SCHED_FIFO priority of the node's threads, 1-99 (0: normal scheduling); "
                            "needs CAP_SYS_NICE or root", (0, 99)),
}
LIMITS = ("i_max_a", "watchdog_timeout_s", "p_max_gauge_pa", "x_min_m", "x_max_m", "force_max_n", "velocity_max_m_s")


class HwNode(LifecycleNode):
    def __init__(self, defaults_file: str = "hw_node.yaml", **kwargs: Any):
        # the lifecycle services are the node's own (lifecycle_services): every request answered
        super().__init__(NODE_NAME, namespace=NAMESPACE, enable_communication_interface=False, **kwargs)
        lifecycle_services(self)
        self.cfg: dict[str, Any] = declare_parameters(self, PARAMETERS, load_defaults(defaults_file, PARAMETERS))
        self._validate()
        self.supervisor = SafetySupervisor(self._limits())
        self.backend: Backend | None = self._make_backend()  # validates the configs up front
        self.acq: Acquisition | None = None
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        # faults found in the acquisition thread (coil already at 0 A there) are taken through the
        # lifecycle by the executor; polled, since the EventsExecutor takes no guard conditions
        self.create_timer(FAULT_POLL_S, self._on_fault_in_executor)
        self._pending_faults: list[Fault] = []
        self._answered = threading.Event()  # lockstep: a command arrived since the last frame
        self._pub_lock = threading.Lock()
        self._msgs: dict[str, Any] = {}  # the published messages, reused frame after frame
        self.exit_requested = threading.Event()
        # Endpoints live as long as the node (subscribers stay matched across configure/cleanup);
        # nothing is published unless acquiring, commands are ignored unless active.
        self.frames_pub = self.create_publisher(Float64MultiArray, "daq/frames", FRAMES_DEEP_QOS)
        self.state_pub = self.create_publisher(JointState, "joint_states", SENSOR_QOS)
        self.pf_pub = self.create_publisher(FluidPressure, "pressure/fluid", SENSOR_QOS)
        self.pg_pub = self.create_publisher(FluidPressure, "pressure/gas", SENSOR_QOS)
        # the marker a replay recognises a hw node by (node_common.command_takers): offered
        # before the command subscription exists, so no subscriber of ours is ever unmarked
        self.create_service(Trigger, "~/reset_fault", self._on_reset_fault)
        # commands from this one topic only (a replay publishes its recorded commands elsewhere)
        try:
            self.cmd_sub = self.create_subscription(Float64, self.cfg["command_topic"], self._on_command, COMMAND_QOS)
        except NameValidationException as exc:
            raise HwConfigError(f"parameter command_topic: {' '.join(str(exc).split())}") from None
        self.frames_published = 0
        self.last_error = ""
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_DEPTH)
        self.create_timer(1.0, self._publish_diagnostics)
        why = apply_rt_priority(int(self.cfg["rt_priority"]))  # the acquisition thread inherits it
        if why:
            self.get_logger().warn(why)
        if self.cfg["autostart"]:
            self._autostart_timer = self.create_timer(0.05, self._autostart)
        c = self.cfg
        self.get_logger().info(f"running with: {format_limits(c, LIMITS)}; commands from "
                               f"{self.cmd_sub.topic_name} (current_source {c['current_source']})")
        self.get_logger().info(f"ready: backend {c['backend']}, {c['sample_rate_hz']:g} Hz, "
                               f"frames of {c['frame_samples']}, protocol {c['protocol']}")

    # -- configuration ----------------------------------------------------------------------
    def _validate(self) -> None:
        c = self.cfg
        if c["backend"] not in BACKENDS:
            raise HwConfigError(f"parameter backend: unknown backend '{c['backend']}'; choose one of "
                                f"{', '.join(BACKENDS)}")
        if c["current_source"] not in CURRENT_SOURCES:
            raise HwConfigError(f"parameter current_source: '{c['current_source']}' is not one of "
                                f"{', '.join(CURRENT_SOURCES)}")
        if not str(c["command_topic"]).strip():
            raise HwConfigError("parameter command_topic: give the topic current commands come from")
        if c["autostart"] not in ("", "inactive", "active"):
            raise HwConfigError(f"parameter autostart: '{c['autostart']}' is not '', 'inactive' or 'active'")
        if c["lockstep"] and c["backend"] != "sim":
            raise HwConfigError("parameter lockstep: only the sim backend can wait for commands (real "
                                "hardware runs on its own clock)")
        if not c["x_min_m"] < c["x_max_m"]:
            raise HwConfigError("parameters x_min_m / x_max_m: x_min_m must be below x_max_m")
        by_name(c["protocol"], c["sample_rate_hz"], c["hold_x_m"])  # unknown test names refused here

    def _limits(self) -> SafetyLimits:
        c = self.cfg
        return SafetyLimits(i_max_a=c["i_max_a"], watchdog_timeout_s=c["watchdog_timeout_s"],
                            p_max_gauge_pa=c["p_max_gauge_pa"], x_min_m=c["x_min_m"], x_max_m=c["x_max_m"],
                            force_max_n=c["force_max_n"], velocity_max_m_s=c["velocity_max_m_s"])

    def _make_backend(self) -> Backend:
        c = self.cfg
        if c["backend"] == "sim":
            return make_backend("sim", truth=c["truth_config"], sample_rate_hz=c["sample_rate_hz"],
                                frame_samples=c["frame_samples"], realtime=c["realtime"],
                                ideal_sensor=c["ideal_sensor"])
        return make_backend("nidaq", nidaq_config=c["nidaq_config"], sample_rate_hz=c["sample_rate_hz"],
                            frame_samples=c["frame_samples"])

    def _autostart(self) -> None:
        # once only: the EventsExecutor may still run an expiry queued while configure was busy
        if self._autostart_timer is None:
            return
        self.destroy_timer(self._autostart_timer)
        self._autostart_timer = None
        if self.trigger_configure() == TransitionCallbackReturn.SUCCESS and self.cfg["autostart"] == "active":
            self.trigger_activate()

    # -- lifecycle callbacks ---------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.supervisor.faulted:
            self.get_logger().error("configure refused: fault latched (" + "; ".join(
                f.message for f in self.supervisor.faults) + "); call ~/reset_fault")
            return TransitionCallbackReturn.FAILURE
        try:
            if self.backend is None:
                self.backend = self._make_backend()
            self._wait_for_subscribers()
            protocol = by_name(self.cfg["protocol"], self.cfg["sample_rate_hz"], self.cfg["hold_x_m"])
            self.acq = Acquisition(self.backend, self.supervisor, protocol, self.cfg["current_source"],
                                   hold_until_active=self.cfg["lockstep"])
            self.acq.open()
        except (HwConfigError, BackendError) as exc:
            self.last_error = str(exc)
            self.get_logger().error(f"configure failed: {exc}")
            self.backend = None
            return TransitionCallbackReturn.FAILURE
        freeze_startup_heap()  # the backend (the twin's model and kernel) is start-up too
        self._running.set()
        self._thread = threading.Thread(target=self._loop, name="acquisition", daemon=True)
        self._thread.start()
        self.get_logger().info("configured: acquiring, coil held at 0 A")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.supervisor.faulted:
            return TransitionCallbackReturn.FAILURE
        self.supervisor.set_enabled(True)
        self.get_logger().info("active: current commands accepted")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._zero()
        if self.supervisor.faulted:
            return TransitionCallbackReturn.ERROR  # -> ErrorProcessing -> on_error
        self.get_logger().info("inactive: coil at 0 A")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_acquisition()
        if self.supervisor.faulted:
            return TransitionCallbackReturn.ERROR
        self.get_logger().info("cleaned up: acquisition stopped, coil at 0 A")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_acquisition()
        self.get_logger().info("shut down: coil at 0 A")
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_acquisition()
        self.get_logger().error("error processing: coil at 0 A, acquisition stopped; faults latched: "
                                + ("; ".join(f.message for f in self.supervisor.faults) or "none"))
        return TransitionCallbackReturn.SUCCESS  # -> unconfigured, fault stays latched until reset

    # -- helpers ---------------------------------------------------------------------------
    def _wait_for_subscribers(self) -> None:
        """Before the first sample: until daq/frames has start_after_subscribers matched readers.
        The count is the DDS match of this publisher (kept by the middleware's own threads), not
        the graph's: a reader the graph lists but the writer has not matched yet would miss the
        first frames (published volatile), and a bag would start at index 380."""
        want = int(self.cfg["start_after_subscribers"])
        t_end = time.monotonic() + MATCH_WAIT_S
        while self.frames_pub.get_subscription_count() < want:
            if time.monotonic() > t_end:
                self.get_logger().warn(f"{self.frames_pub.get_subscription_count()} of {want} daq/frames "
                                       f"subscribers matched in {MATCH_WAIT_S:g} s; acquiring anyway")
                return
            time.sleep(0.005)

    def _zero(self) -> None:
        self.supervisor.set_enabled(False)
        if self.backend is not None:
            self.backend.safe()

    def _stop_acquisition(self) -> None:
        self._zero()
        self._running.clear()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._thread = None
        if self.acq is not None:
            self.acq.close()
            self.acq = None
        self.backend = None  # rebuilt on the next configure

    def _on_command(self, msg: Float64) -> None:
        if not self.supervisor.enabled:
            return  # inactive: commands are ignored, the coil stays at 0 A
        value = msg.data
        applied = self.supervisor.command(value, time.monotonic())
        self._answered.set()
        if math.isnan(value) or applied != value:
            self.get_logger().warn(f"current/command {value!r} A clamped to {applied:g} A "
                                   f"(limit [0, {self.supervisor.limits.i_max_a:g}] A)",
                                   throttle_duration_sec=1.0)

    def _on_reset_fault(self, req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        state = self._state_machine.current_state[1]
        if state != "unconfigured":
            resp.success, resp.message = False, f"reset only in unconfigured (now {state})"
            return resp
        cleared = self.supervisor.reset()
        self.last_error = ""
        resp.success = True
        resp.message = f"cleared {len(cleared)} fault(s)"
        self.get_logger().info(resp.message)
        return resp

    # -- acquisition thread ----------------------------------------------------------------
    def _loop(self) -> None:
        c = self.cfg
        dims = None
        every = int(c["state_every_frames"])
        frame = 0
        acq = self.acq
        assert acq is not None
        while self._running.is_set():
            try:
                block, faults = acq.step()
            except Exception as exc:  # backend failure: fail safe
                self.backend and self.backend.safe()
                f = Fault("backend", f"backend: {type(exc).__name__}: {exc}", time.time(), -1)
                self.supervisor.latch(f)
                self._report_faults([f])
                break
            if dims is None:
                dims, _ = pack(DAQ_CHANNELS, block)
                layout_dims = [MultiArrayDimension(label=lab, size=size, stride=stride) for lab, size, stride in dims]
            if block.shape[1] != dims[1][1]:
                dims, _ = pack(DAQ_CHANNELS, block)
                layout_dims = [MultiArrayDimension(label=lab, size=size, stride=stride) for lab, size, stride in dims]
            self._answered.clear()
            self._publish_block(block, layout_dims, frame % every == 0)
            frame += 1
            if c["lockstep"] and self.supervisor.enabled:
                # the twin's clock stops until the loop has answered this frame; a silent
                # controller costs one watchdog timeout, after which the watchdog has tripped
                self._answered.wait(c["watchdog_timeout_s"])
            if faults:
                self._report_faults(faults)
            if c["exit_when_done"] and acq.protocol.done:
                self.get_logger().info(f"protocol {acq.protocol.name} done")
                self._zero()
                self.exit_requested.set()
                break

    def _publish_block(self, block: Any, layout_dims: list[MultiArrayDimension], with_state: bool) -> None:
        # The messages are built once and only their changing fields are set per frame: publish
        # serialises synchronously, and constructing four messages a frame was ~17 us of the
        # twin's per-frame Python (measured), at 1 kHz of frames
        with self._pub_lock:
            msg = self._msgs.get("frames")
            if msg is None or msg.layout.dim is not layout_dims:
                msg = self._msgs["frames"] = Float64MultiArray()
                msg.layout.dim = layout_dims
            data = array.array("d")
            data.frombytes(block.tobytes())
            msg.data = data
            self.frames_pub.publish(msg)
            self.frames_published += 1
            if with_state:
                t = float(block[CH["time_s"], -1])
                sec = int(t)
                stamp_ns = int(round((t - sec) * 1e9))
                js = self._msgs.get("state")
                if js is None:
                    js = self._msgs["state"] = JointState()
                    js.header.frame_id = "strut"
                    js.name = ["strut"]
                    self._msgs["p_fluid_pa"], self._msgs["p_gas_pa"] = FluidPressure(), FluidPressure()
                js.header.stamp.sec, js.header.stamp.nanosec = sec, min(stamp_ns, 999_999_999)
                js.position = [float(block[CH["displacement_m"], -1])]
                js.velocity = [float(block[CH["velocity_m_s"], -1])]
                js.effort = [float(block[CH["force_n"], -1])]
                self.state_pub.publish(js)
                for p, ch in ((self.pf_pub, "p_fluid_pa"), (self.pg_pub, "p_gas_pa")):
                    fp = self._msgs[ch]
                    fp.header = js.header
                    fp.fluid_pressure = float(block[CH[ch], -1]) + P_ATM_PA
                    fp.variance = 0.0
                    p.publish(fp)

    def _report_faults(self, faults: list[Fault]) -> None:
        for f in faults:
            self.get_logger().error(f"FAULT {f.message} at sample {f.sample_index}: coil at 0 A")
        self._pending_faults.extend(faults)

    def _on_fault_in_executor(self) -> None:
        """Runs in the executor: take the node through ErrorProcessing (0 A, stop) to unconfigured."""
        if not self._pending_faults:
            return
        self._pending_faults.clear()
        state = self._state_machine.current_state[1]
        if state == "active":
            self.trigger_deactivate()
        elif state == "inactive":
            self.trigger_cleanup()

    # -- diagnostics -----------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        st = DiagnosticStatus()
        st.name = f"{NAMESPACE}/{NODE_NAME}: acquisition"
        st.hardware_id = f"mr_strut_hw/{self.cfg['backend']}"
        state = self._state_machine.current_state[1]
        sup = self.supervisor
        acq = self.acq
        be = self.backend
        rate = acq.stats.rate_hz(now) if acq is not None else 0.0
        nominal = self.cfg["sample_rate_hz"]
        cnt = sup.counters
        values = {
            "state": state, "backend": self.cfg["backend"], "rate_hz": f"{rate:.1f}",
            "nominal_rate_hz": f"{nominal:g}", "samples": str(acq.stats.samples if acq else 0),
            "frames_published": str(self.frames_published),
            "samples_lost": str(be.samples_lost if be else 0), "frames_late": str(be.frames_late if be else 0),
            "max_latency_s": f"{getattr(be, 'max_latency_s', 0.0):.6f}",
            "current_demand_a": f"{getattr(be, 'current_a', 0.0):.4f}",
            "commands_received": str(cnt.received), "commands_clamped": str(cnt.clamped),
            "commands_nan": str(cnt.nan), "commands_negative": str(cnt.negative),
            "commands_above_limit": str(cnt.above_limit), "watchdog_trips": str(sup.watchdog_trips),
            "watchdog_ok": str(sup.watchdog_ok(now)).lower(),
            "faults": json.dumps([f.message for f in sup.faults]), "fault_latched": str(sup.faulted).lower(),
            "protocol": acq.protocol.name if acq else self.cfg["protocol"],
            "command_topic": self.cmd_sub.topic_name,
            **gc_health(),
        }
        others = self.count_publishers(self.frames_pub.topic_name) - 1
        if sup.faulted:
            st.level = DiagnosticStatus.ERROR
            st.message = "FAULT latched: " + "; ".join(f.message for f in sup.faults)
        elif self.last_error:
            st.level = DiagnosticStatus.ERROR
            st.message = self.last_error
        elif state in ("inactive", "active") and others > 0:
            st.level = DiagnosticStatus.WARN
            st.message = (f"{state}: {others} other publisher(s) on {self.frames_pub.topic_name} (a replay?): "
                          "a controller would answer their frames")
        elif state in ("inactive", "active") and rate < 0.9 * nominal and acq and acq.stats.samples > nominal:
            st.level = DiagnosticStatus.WARN
            st.message = f"rate {rate:.0f} Hz below {nominal:g} Hz"
        else:
            st.level = DiagnosticStatus.OK
            st.message = f"{state}, {rate:.0f} Hz"
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self.diag_pub.publish(arr)

    def finish(self) -> None:
        """Process exit: lifecycle shutdown transition (0 A) whatever the state."""
        state = self._state_machine.current_state[1]
        try:
            if state in ("unconfigured", "inactive", "active"):
                self.trigger_shutdown()
        finally:
            self._stop_acquisition()


def load_defaults(spec: str, table: dict[str, Param]) -> dict[str, Any]:
    """Declared defaults from a ROS parameter YAML (``/**: ros__parameters: {...}``), type-checked.

    The file's values become the defaults of the declared parameters, so ``-p`` and
    ``--params-file`` on the command line override them as usual.
    """
    path = find_config(spec)
    data = read_yaml(path)
    params: dict[str, Any] = {}
    for key, body in data.items():
        if not isinstance(body, dict) or not isinstance(body.get("ros__parameters"), dict):
            raise HwConfigError(f"{path}: '{key}' has no 'ros__parameters' mapping")
        params.update(body["ros__parameters"])
    out = {name: p.default for name, p in table.items()}
    for name, value in params.items():
        if name not in table:
            raise HwConfigError(f"{path}: unknown parameter '{name}' (known: {', '.join(table)})")
        default = table[name].default
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if type(value) is not type(default):
            raise HwConfigError(f"{path}: parameter '{name}' = {value!r} is a {type(value).__name__}, "
                                f"expected {type(default).__name__}")
        out[name] = value
    return out


def run_node(node_cls: type, prog: str, argv: Sequence[str] | None = None) -> int:
    """The shared node main (:func:`mr_strut_model.node_common.run_node`) with this package's
    configuration errors (exit 2, one line)."""
    return _run_node(node_cls, prog, argv, (HwConfigError, BackendError, DataError))


def main(argv: Sequence[str] | None = None) -> int:
    return run_node(HwNode, "hw_node", argv)


if __name__ == "__main__":
    sys.exit(main())
