"""``observer_node``: the live model and state observer ``/strut/mr_strut_observer``.

Subscribes ``daq/frames`` (std_msgs/Float64MultiArray, frames.DAQ_CHANNELS) and
``current/command`` (std_msgs/Float64); publishes ``model/frames`` (frames.MODEL_CHANNELS:
prediction and residual aligned sample for sample with the DAQ frames, gathered into messages of
at least ``model_frames_samples`` samples, default 100, and sent at least every 20 ms),
``model/state`` (frames.STATE_CHANNELS: the EKF's tau_y, Q, P1, P2, one message per batch of
frames processed, published first: the controller waits on it).  The prediction trails the
data by the model input's look-ahead (25 ms at 10 kHz; 50 ms at a record's start); when no
frame has come for RECORD_END_S the record is taken as ended and its last samples predicted.
``/diagnostics`` at 1 Hz carries the live fit % per channel.  The prediction is for display
and recording, not for the loop, and every DDS message costs a Python node ~0.1-0.25 ms of CPU here.  All logic is in
:mod:`mr_strut_model.observer`; this file is the ROS shell.  Parameters: ``config_file``
(observer YAML, default the installed config/observer.yaml), ``params`` / ``effects``
(comma-separated) to override the file, and ``model_frames_samples`` (1 = one ``model/frames``
message per batch).
"""

from __future__ import annotations

import array
import gc
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from . import frames
from .observer import CONFIG_DIR, Observer, ObserverConfig
from .params import ConfigError

NAMESPACE = "/strut"
MODEL_FRAMES_MAX_AGE_S = 0.02  # a prediction sample waits at most this long (wall clock) for its message
RECORD_END_S = 0.2             # no frame for this long (wall clock): the record ended, predict its tail
FRAMES_QOS = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


# -- message helpers shared by the live nodes (observer, controller, replay) ----------------------
def msg_dims(msg: Float64MultiArray) -> list[tuple[str, int, int]]:
    return [(d.label, int(d.size), int(d.stride)) for d in msg.layout.dim]


def msg_data(msg: Float64MultiArray) -> np.ndarray:
    """The message's values after its layout's data_offset (the block itself)."""
    d = msg.data
    arr = np.frombuffer(d, dtype=np.float64) if isinstance(d, array.array) else np.asarray(d, dtype=np.float64)
    return arr[int(msg.layout.data_offset):]


def block_msg(labels: Sequence[str], block: np.ndarray) -> Float64MultiArray:
    """A Float64MultiArray frame for a (C, N) block with these channel labels."""
    dims, flat = frames.pack(tuple(labels), block)
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=lab, size=size, stride=stride) for lab, size, stride in dims]
    data = array.array("d")
    data.frombytes(np.ascontiguousarray(flat, dtype=np.float64).tobytes())
    msg.data = data
    return msg


def diagnostic(node: Node, name: str, level: int, message: str, values: dict[str, Any]) -> DiagnosticArray:
    st = DiagnosticStatus()
    st.name = name
    st.hardware_id = "mr_strut"
    st.level = level
    st.message = message
    st.values = [KeyValue(key=k, value=str(v)) for k, v in {**values, **gc_health()}.items()]
    arr = DiagnosticArray()
    arr.header.stamp = node.get_clock().now().to_msg()
    arr.status = [st]
    return arr


def make_executor() -> Executor:
    """rclpy's EventsExecutor where this rclpy has it, else the SingleThreadedExecutor.

    Measured with bench/bench_latency.py on this 2-core machine (30 s at 1 kHz frames, one run
    against four): median sample-to-command latency 2.15 -> 1.0-1.6 ms, p99 7.1 -> 4.2-8.8 ms,
    observer CPU 82 -> 61-75 %, controller 43 -> 26-40 %: the SingleThreadedExecutor rebuilds its
    wait set in Python on every spin.  The EventsExecutor takes no guard conditions (the nodes
    here use none).
    """
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        return SingleThreadedExecutor()
    return EventsExecutor()


def apply_rt_priority(priority: int) -> str:
    """Put every thread of this process (the executor's and the DDS receive threads; threads
    started later inherit it) under SCHED_FIFO at ``priority`` (1-99), as ros2_control's
    controller manager does for its loop.  On a shared 2-core PC the loop's processes then
    preempt the observer and everything else instead of waiting their turn.  Returns "" when
    done, else why not (no permission: the caller warns and runs at normal priority)."""
    if priority <= 0:
        return ""
    if not 1 <= priority <= 99:
        raise ConfigError(f"parameter rt_priority: {priority} must be 0 (off) or 1-99 (SCHED_FIFO)")
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_FIFO is not available on this system"
    param = os.sched_param(priority)
    try:
        for tid in os.listdir("/proc/self/task"):
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, param)
    except (PermissionError, OSError) as exc:
        return f"SCHED_FIFO priority {priority} refused ({exc.strerror or exc}); running at normal priority"
    return ""


_GC_PAUSE_MAX_S = [0.0]  # longest garbage collection since the start-up heap was frozen [s]
_GC_STARTED_S = [0.0]
_GC_FROZEN = [0]         # objects frozen (gc.get_freeze_count walks them all: ~12 ms, never in the loop)


def _on_gc(phase: str, info: dict[str, int]) -> None:
    if phase == "start":
        _GC_STARTED_S[0] = time.perf_counter()
    else:
        _GC_PAUSE_MAX_S[0] = max(_GC_PAUSE_MAX_S[0], time.perf_counter() - _GC_STARTED_S[0])


def freeze_startup_heap() -> int:
    """Exempt what a node built while starting (modules, numba kernels, rclpy, its model) from
    Python's garbage collector, and time every collection from now on.

    A full collection scans every tracked object: ~165,000 in the observer after start-up, 34-85 ms
    per collection on this machine.  One comes every minute or so of frames (the observer fed
    80 s of data paused 49 ms once), which is longer than the controller's 50 ms stale timeout
    and half the hw node's command watchdog: the loop would fall back to its safe current mid-test.
    Frozen, those objects are never scanned again (bench/bench_gc.py).  Returns how many were frozen.
    """
    gc.collect()
    gc.freeze()
    if _on_gc not in gc.callbacks:
        gc.callbacks.append(_on_gc)
    _GC_FROZEN[0] = gc.get_freeze_count()
    return _GC_FROZEN[0]


def gc_health() -> dict[str, str]:
    """/diagnostics values of the garbage collector: objects frozen at start-up, longest pause since.

    Cheap: the count is the one taken when the heap was frozen (gc.get_freeze_count() walks every
    frozen object, ~12 ms; called by each 1 Hz diagnostics it blocked the node's executor and
    the controller left ten frames a second unanswered, bench/bench_latency.py)."""
    return {"gc_frozen_objects": str(_GC_FROZEN[0]), "gc_pause_max_ms": f"{1e3 * _GC_PAUSE_MAX_S[0]:.2f}"}


def run_node(factory: Callable[[], Node], prog: str, argv: Sequence[str] | None = None,
             errors: tuple[type[BaseException], ...] = (ConfigError,)) -> int:
    """The main of every node of the three packages: SIGINT/SIGTERM -> clean shutdown (exit 0 or
    the node's ``exit_code``); bad arguments or configuration (``errors``) -> one line, exit 2.

    The loop ends early when the node says it is done (``done`` true, or its ``exit_requested``
    event set); on the way out the node's ``close()`` (or ``finish()``) runs before it is destroyed:
    that is where the hw node drives 0 A and the recorder finalises its bag."""
    args = list(sys.argv if argv is None else argv)
    stop = threading.Event()
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rcl refuses the arguments (e.g. a -p value that is not YAML)
        print(f"{prog}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        node = factory()
    except errors as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        rclpy.shutdown()
        return 2
    except (rclpy.exceptions.InvalidParameterTypeException, rclpy.exceptions.InvalidParameterValueException) as exc:
        print(f"{prog}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        rclpy.shutdown()
        return 2
    freeze_startup_heap()  # the node is built: nothing of its start-up is garbage any more
    exit_event = getattr(node, "exit_requested", None)

    def done() -> bool:
        return bool(getattr(node, "done", False)) or (exit_event is not None and exit_event.is_set())

    ex = make_executor()
    ex.add_node(node)
    code = 0
    try:
        while not stop.is_set() and rclpy.ok() and not done():
            ex.spin_once(timeout_sec=0.05)
        code = int(getattr(node, "exit_code", 0))
    finally:
        closer = getattr(node, "close", None) or getattr(node, "finish", None)
        if closer is not None:
            closer()
        ex.remove_node(node)
        node.destroy_node()
        ex.shutdown()
        if rclpy.ok():
            rclpy.shutdown()
    return code


class ObserverNode(Node):
    def __init__(self) -> None:
        super().__init__("mr_strut_observer", namespace=NAMESPACE)
        path = self.declare_parameter("config_file", str(CONFIG_DIR / "observer.yaml")).value
        params = self.declare_parameter("params", "").value
        effects = self.declare_parameter("effects", "").value
        self.model_samples = int(self.declare_parameter("model_frames_samples", 100).value)
        if self.model_samples < 1:
            raise ConfigError(f"parameter model_frames_samples: {self.model_samples} must be >= 1")
        self.cfg = ObserverConfig.from_yaml(path)
        if params:
            self.cfg.params = str(params)
        if effects:
            self.cfg.effects = [e.strip() for e in str(effects).split(",") if e.strip()]
        self.obs = Observer.from_config(self.cfg)
        self.get_logger().info(f"compiling the model (params {self.cfg.params}, effects "
                               f"{','.join(self.cfg.effects) or 'none'}) ...")
        self.obs.warm_up()
        self.model_pub = self.create_publisher(Float64MultiArray, "model/frames", FRAMES_QOS)
        self.state_pub = self.create_publisher(Float64MultiArray, "model/state", FRAMES_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(Float64MultiArray, "daq/frames", self._on_frame, FRAMES_QOS)
        self.create_subscription(Float64, "current/command", self._on_command, 10)
        self.create_timer(1.0, self._diagnostics)
        # The callback only queues; a worker runs the model on everything queued since its last
        # run.  On a loaded machine the observer then catches up in one call instead of falling
        # further behind frame by frame (and the controller would see a stale state).
        self._pending: list[Float64MultiArray] = []
        self._cv = threading.Condition()
        self._lock = threading.Lock()  # the Observer: worker vs diagnostics
        self._diag_snapshot: tuple[dict[str, float], dict[str, Any]] = ({}, dict(self.obs.counts))
        self._closing = False
        self._model_blocks: list[np.ndarray] = []  # model/frames samples not published yet
        self._t_model = 0.0                         # when the oldest of them was made (monotonic)
        self._worker = threading.Thread(target=self._work, name="observer_worker", daemon=True)
        self._worker.start()
        self.get_logger().info("observer ready")

    def _on_command(self, msg: Float64) -> None:
        self.obs.set_command(float(msg.data))

    def _on_frame(self, msg: Float64MultiArray) -> None:
        with self._cv:
            self._pending.append(msg)
            self._cv.notify()

    def _work(self) -> None:
        t_frame = time.monotonic()
        while True:
            with self._cv:
                while not self._pending and not self._closing:
                    self._cv.wait(MODEL_FRAMES_MAX_AGE_S / 2)
                    now = time.monotonic()
                    if now - t_frame > RECORD_END_S and self.obs.waiting_samples:
                        # the data stopped: the record ended (a bag replayed, a test done)
                        self._end_record()
                    if self._model_blocks and now - self._t_model > MODEL_FRAMES_MAX_AGE_S:
                        self._flush_model()
                if self._closing:
                    self._end_record()
                    return
                batch, self._pending = self._pending, []
                t_frame = time.monotonic()
            with self._lock:
                before = self.obs.counts["bad_frames"]
                out = self.obs.process_messages([(msg_dims(m), msg_data(m)) for m in batch], "daq/frames")
                if self.obs.counts["bad_frames"] != before:
                    self.get_logger().warn(self.obs.last_error, throttle_duration_sec=1.0)
            if out is None:
                continue
            self.state_pub.publish(block_msg(frames.STATE_CHANNELS, out.state))
            self._add_model(out.model)
            if sum(b.shape[1] for b in self._model_blocks) >= self.model_samples:
                self._flush_model()

    def _end_record(self) -> None:
        """Predict and publish the samples waiting for the model input's look-ahead (the end
        padding the workbench uses at a record's end)."""
        with self._lock:
            self._add_model(self.obs.finish_record())
        self._flush_model()

    def _add_model(self, block: np.ndarray) -> None:
        if block.shape[1]:
            if not self._model_blocks:
                self._t_model = time.monotonic()
            self._model_blocks.append(block)

    def _flush_model(self) -> None:
        """Publish the gathered prediction samples as one model/frames message (worker thread)."""
        if self._model_blocks:
            blocks, self._model_blocks = self._model_blocks, []
            self.model_pub.publish(block_msg(frames.MODEL_CHANNELS, np.concatenate(blocks, axis=1)))

    def close(self) -> None:
        """Stop the worker before the node goes (run_node calls this on shutdown)."""
        with self._cv:
            self._closing = True
            self._cv.notify()
        self._worker.join(5.0)

    def _diagnostics(self) -> None:
        # never wait for the worker: a long backlog batch would stall the executor (and with it
        # SIGINT handling) for as long as the batch runs; report the last snapshot instead
        if self._lock.acquire(blocking=False):
            try:
                self._diag_snapshot = (self.obs.fit.fit_percent(), dict(self.obs.counts))
            finally:
                self._lock.release()
        fit, c = self._diag_snapshot
        with self._cv:
            backlog = len(self._pending)
        values: dict[str, Any] = {f"fit_{ch}_pct": f"{v:.2f}" for ch, v in fit.items()}
        values.update({k: v for k, v in c.items()})
        values["backlog_frames"] = backlog
        values.update({"params": self.cfg.params, "effects": ",".join(self.cfg.effects) or "none",
                       "last_error": self.obs.last_error})
        bad = c["bad_frames"] + c["out_of_order"] + c["nan_samples"]
        level = DiagnosticStatus.WARN if bad else DiagnosticStatus.OK
        msg = ("fit % " + ", ".join(f"{ch} {v:.1f}" for ch, v in fit.items())) if fit else "waiting for daq/frames"
        if bad:
            msg += f"; {bad} bad frames/samples ({self.obs.last_error})"
        self.diag_pub.publish(diagnostic(self, f"{NAMESPACE}/mr_strut_observer: model", level, msg, values))


def main(argv: Sequence[str] | None = None) -> int:
    return run_node(ObserverNode, "observer_node", argv)


if __name__ == "__main__":
    sys.exit(main())
