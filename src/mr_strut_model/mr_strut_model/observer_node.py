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
(observer YAML, default the installed config/observer.yaml) and, overriding it, ``params``,
``effects``, ``overrides``, ``current_source`` and the EKF noise figures; ``model_frames_samples``
(1 = one ``model/frames`` message per batch).  Plumbing (QoS, frames, the process main):
:mod:`mr_strut_model.node_common`.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.exceptions import NameValidationException
from rclpy.node import Node
from std_msgs.msg import Float64, Float64MultiArray

from . import frames
from .node_common import (
    COMMAND_QOS,
    DIAGNOSTICS_DEPTH,
    FRAMES_QOS,
    NAMESPACE,
    Param,
    block_msg,
    declare_parameters,
    diagnostic,
    format_limits,
    msg_data,
    msg_dims,
    run_node,
)

# bench/bench_latency.py and bench/bench_gc.py take these from here
from .node_common import apply_rt_priority as apply_rt_priority
from .node_common import freeze_startup_heap as freeze_startup_heap
from .node_common import make_executor as make_executor
from .observer import CONFIG_DIR, Observer, ObserverConfig
from .params import ConfigError

MODEL_FRAMES_MAX_AGE_S = 0.02  # a prediction sample waits at most this long (wall clock) for its message
RECORD_END_S = 0.2             # no frame for this long (wall clock): the record ended, predict its tail

PARAMETERS: dict[str, Param] = {
    "config_file": Param(str(CONFIG_DIR / "observer.yaml"),
                         "observer YAML (model, effects, EKF noise); the parameters below override it"),
    "params": Param("", "model parameter set: initial | identified | a parameter YAML ('' = config_file's)"),
    "effects": Param("", "comma-separated effect plug-ins switched on ('' = config_file's)"),
    "effects_from": Param("", "comma-separated plug-in files or folders to load effects from ('' = config_file's)"),
    "overrides": Param("", "comma-separated NAME=VALUE model parameter overrides, SI ('' = config_file's)"),
    "current_source": Param("", "model current from: measured (daq/frames current_a) | command "
                                "(current/command) ('' = config_file's)"),
    "command_topic": Param("current/command", "where the coil current commands are read (current_source command); "
                                              "a replayed bag's are on replay/current/command"),
    "sigma_p_fluid_pa": Param(0.0, "EKF measurement noise std of the fluid pressure [Pa] (0 = config_file's)",
                              (0.0, 1e8)),
    "sigma_p_gas_pa": Param(0.0, "EKF measurement noise std of the gas pressure [Pa] (0 = config_file's)",
                            (0.0, 1e8)),
    "q_p2_pa2_per_s": Param(0.0, "EKF process noise spectral density of P2 [Pa^2/s] (0 = config_file's)",
                            (0.0, 1e20)),
    "q_p1_pa2_per_s": Param(0.0, "EKF process noise spectral density of P1 [Pa^2/s] (0 = config_file's)",
                            (0.0, 1e20)),
    "q_tau_pa2_per_s": Param(0.0, "EKF process noise spectral density of tau_y [Pa^2/s] (0 = config_file's)",
                             (0.0, 1e20)),
    "fit_window_s": Param(0.0, "live fit % in /diagnostics over this window [s] (0 = config_file's)", (0.0, 3600.0)),
    "model_frames_samples": Param(100, "prediction samples gathered into one model/frames message "
                                       "(1 = one message per batch of frames)", (1, 100_000)),
}


class ObserverNode(Node):
    def __init__(self) -> None:
        super().__init__("mr_strut_observer", namespace=NAMESPACE)
        p = declare_parameters(self, PARAMETERS)
        try:  # (no callback runs before the node is built: the executor spins it afterwards)
            self.create_subscription(Float64, p["command_topic"], self._on_command, COMMAND_QOS)
        except NameValidationException as exc:
            raise ConfigError(f"parameter command_topic: {' '.join(str(exc).split())}") from None
        self.model_samples = int(p["model_frames_samples"])
        self.cfg = ObserverConfig.from_yaml(p["config_file"])
        chosen: dict[str, Any] = {}
        for key in ("params", "current_source", "sigma_p_fluid_pa", "sigma_p_gas_pa", "q_p2_pa2_per_s",
                    "q_p1_pa2_per_s", "q_tau_pa2_per_s", "fit_window_s"):
            if p[key]:  # '' and 0 keep the config file's value
                chosen[key] = p[key]
        if p["effects"]:
            chosen["effects"] = [e.strip() for e in str(p["effects"]).split(",") if e.strip()]
        if p["effects_from"]:
            chosen["effects_from"] = str(p["effects_from"])
        if p["overrides"]:
            chosen["overrides"] = parse_overrides(str(p["overrides"]))
        if chosen:  # checked as the file's values are (current_source, positive numbers)
            merged = {**{k: getattr(self.cfg, k) for k in vars(self.cfg)}, **chosen}
            self.cfg = ObserverConfig.from_mapping(merged, "observer parameters")
        self.obs = Observer.from_config(self.cfg)
        c = self.cfg
        self.get_logger().info(
            f"running with: config_file {p['config_file']}, params {c.params}, effects "
            f"{','.join(c.effects) or 'none'}, overrides {c.overrides or 'none'}, current_source {c.current_source}, "
            + format_limits(vars(c), ("sigma_p_fluid_pa", "sigma_p_gas_pa", "q_p2_pa2_per_s", "q_p1_pa2_per_s",
                                      "q_tau_pa2_per_s", "fit_window_s"))
            + f", model_frames_samples {self.model_samples}, commands from {p['command_topic']}")
        self.get_logger().info("compiling the model ...")
        self.obs.warm_up()
        self.model_pub = self.create_publisher(Float64MultiArray, "model/frames", FRAMES_QOS)
        self.state_pub = self.create_publisher(Float64MultiArray, "model/state", FRAMES_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_DEPTH)
        self.create_subscription(Float64MultiArray, "daq/frames", self._on_frame, FRAMES_QOS)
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


def parse_overrides(text: str) -> dict[str, float]:
    """'k_minor=2.5, mu_pa_s=0.12' -> {'k_minor': 2.5, 'mu_pa_s': 0.12}; ConfigError naming a bad item."""
    out: dict[str, float] = {}
    for item in (t.strip() for t in text.split(",")):
        if not item:
            continue
        name, eq, value = item.partition("=")
        try:
            if not eq:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"parameter overrides: '{item}' is not NAME=VALUE with a number") from None
    return out


def main(argv: Sequence[str] | None = None) -> int:
    return run_node(ObserverNode, "observer_node", argv)


if __name__ == "__main__":
    sys.exit(main())
