"""What every ROS node of the three packages shares: QoS profiles, frame messages, diagnostics,
parameters, real-time priority, start-up heap freezing and the process main.

The observer, the replay node (this package), the hw node and the recorder (``mr_strut_hw``)
and the controller (``mr_strut_controller``) all import their plumbing from here.  Only node
modules import this module (it imports rclpy); the workbench never does.
"""

from __future__ import annotations

import array
import gc
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from . import frames
from .params import ConfigError

NAMESPACE = "/strut"

# -- QoS profiles ---------------------------------------------------------------------------------
# daq/frames, model/frames, model/state, controller/status: reliable, keep-last; the nodes'
# subscriptions keep 200 messages.
FRAMES_QOS = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# 10 s of 1 kHz frames: the hw node's daq/frames publisher (a reliable subscriber that falls
# behind, a recorder on a loaded PC, still gets every frame, and the publisher never blocks) and
# the recorder's frames subscriptions (a slow disk write never drops a sample)
FRAMES_DEEP_QOS = QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# the recorder's other reliable subscriptions and the replay node's publishers
DEEP_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# current/command: reliable, short history (the newest command is the one that counts)
COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# a subscriber that answers only the newest message (the controller): never a queue of old ones
NEWEST_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# joint_states, pressure/*: sensor data (best effort)
SENSOR_QOS = qos_profile_sensor_data
DIAGNOSTICS_DEPTH = 10


# -- frame messages -------------------------------------------------------------------------------
def msg_dims(msg: Float64MultiArray) -> list[tuple[str, int, int]]:
    """(label, size, stride) of each dimension of a frame message's layout."""
    return [(d.label, int(d.size), int(d.stride)) for d in msg.layout.dim]


def msg_data(msg: Float64MultiArray) -> np.ndarray:
    """The message's values after its layout's data_offset (the block itself)."""
    d = msg.data
    arr = np.frombuffer(d, dtype=np.float64) if isinstance(d, array.array) else np.asarray(d, dtype=np.float64)
    return arr[int(msg.layout.data_offset):]


def layout_dims(labels: Sequence[str], block: np.ndarray) -> list[MultiArrayDimension]:
    """The layout dimensions of a (C, N) block with these channel labels (frames.pack)."""
    dims, _ = frames.pack(tuple(labels), block)
    return [MultiArrayDimension(label=lab, size=size, stride=stride) for lab, size, stride in dims]


def block_msg(labels: Sequence[str], block: np.ndarray) -> Float64MultiArray:
    """A Float64MultiArray frame for a (C, N) block with these channel labels."""
    dims, flat = frames.pack(tuple(labels), block)
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=lab, size=size, stride=stride) for lab, size, stride in dims]
    data = array.array("d")
    data.frombytes(np.ascontiguousarray(flat, dtype=np.float64).tobytes())
    msg.data = data
    return msg


# -- diagnostics ----------------------------------------------------------------------------------
def diagnostic(node: Node, name: str, level: int, message: str, values: Mapping[str, Any],
               hardware_id: str = "mr_strut") -> DiagnosticArray:
    """One DiagnosticArray with one status; the garbage collector's health is added to its values."""
    st = DiagnosticStatus()
    st.name = name
    st.hardware_id = hardware_id
    st.level = level
    st.message = message
    st.values = [KeyValue(key=k, value=str(v)) for k, v in {**values, **gc_health()}.items()]
    arr = DiagnosticArray()
    arr.header.stamp = node.get_clock().now().to_msg()
    arr.status = [st]
    return arr


# -- parameters -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Param:
    """One ROS parameter of a node: its default (whose Python type is the parameter's type), a
    description (with the unit), an optional [low, high] range, and whether it may change while
    the node runs."""

    default: Any
    description: str
    range: tuple[float, float] | None = None
    dynamic: bool = False


def descriptor(name: str, p: Param) -> ParameterDescriptor:
    d = ParameterDescriptor(name=name, description=p.description, read_only=not p.dynamic)
    v = p.default
    if isinstance(v, bool):
        d.type = ParameterType.PARAMETER_BOOL
    elif isinstance(v, int):
        d.type = ParameterType.PARAMETER_INTEGER
        if p.range:
            d.integer_range = [IntegerRange(from_value=int(p.range[0]), to_value=int(p.range[1]), step=1)]
    elif isinstance(v, float):
        d.type = ParameterType.PARAMETER_DOUBLE
        if p.range:
            d.floating_point_range = [FloatingPointRange(from_value=float(p.range[0]),
                                                         to_value=float(p.range[1]), step=0.0)]
    elif isinstance(v, list):
        d.type = ParameterType.PARAMETER_STRING_ARRAY
    else:
        d.type = ParameterType.PARAMETER_STRING
    return d


def declare_parameters(node: Node, table: Mapping[str, Param],
                       defaults: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Declare every parameter of ``table`` (with its description and range) and return their
    values; ``defaults`` replaces table defaults (e.g. from an installed params file).

    A parameter given on the command line or in a ``--params-file`` that the node does not
    declare is refused (:class:`ConfigError`: one line naming it, exit 2 from :func:`run_node`);
    a value outside its range or of the wrong type is refused by rclpy the same way.  rclpy
    itself would ignore an unknown one silently: ``-p i_max:=1.0`` (for ``i_max_a``) would run
    on the default limit.
    """
    out: dict[str, Any] = {}
    for name, p in table.items():
        value = p.default if defaults is None or name not in defaults else defaults[name]
        desc = descriptor(name, p)
        if isinstance(p.default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        override = node._parameter_overrides.get(name)  # noqa: SLF001 - rclpy keeps them only here
        if (override is not None and isinstance(p.default, float) and isinstance(override.value, int)
                and not isinstance(override.value, bool)):
            # a float written without a decimal point (-p i_max_a:=2): take it as the float it means
            node._parameter_overrides[name] = Parameter(name, value=float(override.value))  # noqa: SLF001
        out[name] = node.declare_parameter(name, value, desc).value
    refuse_unknown_parameters(node)
    return out


def refuse_unknown_parameters(node: Node) -> None:
    """ConfigError naming any parameter given for this node that it has not declared."""
    declared = set(node._parameters)  # noqa: SLF001
    unknown = sorted(set(node._parameter_overrides) - declared)  # noqa: SLF001
    if unknown:
        known = sorted(n for n in declared if n not in ("use_sim_time", "start_type_description_service"))
        raise ConfigError(f"unknown parameter{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} for "
                          f"{node.get_fully_qualified_name()} (known: {', '.join(known)})")


AUTO_PARAMETERS = ("use_sim_time", "start_type_description_service")  # every rclpy node declares these


def check_value(table: Mapping[str, Param], name: str, value: Any, node: str) -> str:
    """Why ``value`` for parameter ``name`` would be refused by the node with this table
    (unknown name, wrong type, outside the range), as the node's own refusal says it; '' when
    the node takes it.  The bring-up checks a parameter file with it before any node starts."""
    if name in AUTO_PARAMETERS:
        return ""
    p = table.get(name)
    if p is None:
        return f"unknown parameter {name} for {node} (known: {', '.join(sorted(table))})"
    d = p.default
    if isinstance(d, bool):
        ok = isinstance(value, bool)
    elif isinstance(d, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif isinstance(d, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(d, list):
        ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
    else:
        ok = isinstance(value, str)
    if not ok:
        return (f"parameter {name} for {node}: {value!r} is not a "
                f"{'list of strings' if isinstance(d, list) else type(d).__name__}")
    if p.range is not None and not p.range[0] <= value <= p.range[1]:
        return f"parameter {name} for {node}: {value!r} is outside its range {p.range[0]:g} .. {p.range[1]:g}"
    return ""


def params_file_values(path: str | os.PathLike[str], error: type[Exception] = ConfigError) -> dict[str, Any]:
    """The parameters of a ROS parameter file (``NODE: ros__parameters: {...}`` sections, merged in
    file order), nested mappings flattened to dotted names as rcl does (``dp_reference.kind``)."""
    out: dict[str, Any] = {}
    for section in params_file_sections(path, error).values():
        out.update(section)
    return out


def params_file_sections(path: str | os.PathLike[str],
                         error: type[Exception] = ConfigError) -> dict[str, dict[str, Any]]:
    """Each section of a ROS parameter file (keyed as in the file: a node name or a wildcard)
    with its parameters, nested mappings flattened to dotted names as rcl does."""
    from .params import read_yaml_mapping

    def flat(prefix: str, m: Mapping[str, Any], out: dict[str, Any]) -> dict[str, Any]:
        for k, v in m.items():
            if isinstance(v, Mapping):
                flat(f"{prefix}{k}.", v, out)
            else:
                out[f"{prefix}{k}"] = v
        return out

    sections: dict[str, dict[str, Any]] = {}
    for key, body in read_yaml_mapping(path, error).items():
        if not isinstance(body, Mapping) or not isinstance(body.get("ros__parameters"), Mapping):
            raise error(f"{path}: '{key}' has no 'ros__parameters' mapping (not a ROS parameter file)")
        sections[str(key)] = flat("", body["ros__parameters"], {})
    return sections


def format_limits(values: Mapping[str, Any], names: Iterable[str]) -> str:
    """'name value, name value, ...' of the named parameters, for the start-up log line."""
    def fmt(v: Any) -> str:
        return f"{v:g}" if isinstance(v, float) and math.isfinite(v) else str(v)
    return ", ".join(f"{n} {fmt(values[n])}" for n in names)


# -- who takes coil commands ----------------------------------------------------------------------
HW_NODE_NAME = "mr_strut_hw"
# Every hw node offers ``~/reset_fault`` (created before its command subscription), whatever its
# name, namespace or command topic: a node subscribed to a topic that offers it takes coil commands.
HW_MARKER_SERVICE = "reset_fault"


def command_takers(node: Node, topic: str) -> tuple[list[str], int]:
    """The hw nodes subscribed to ``topic`` (full names), and how many of its subscriptions belong
    to nodes not yet known in the graph (DDS matched the endpoint before the node's entry came).

    A hw node is known by its ``~/reset_fault`` service (or the name ``mr_strut_hw``), not by the
    topic's name: a remapped or configured command topic is found the same way."""
    hw: list[str] = []
    unknown = 0
    for info in node.get_subscriptions_info_by_topic(topic):
        name, ns = info.node_name, info.node_namespace
        if not name or name.startswith("_"):  # _NODE_NAME_UNKNOWN_: the graph lags the match
            unknown += 1
            continue
        fqn = f"{ns.rstrip('/')}/{name}"
        if name == HW_NODE_NAME:
            hw.append(fqn)
            continue
        try:
            services = {s for s, _ in node.get_service_names_and_types_by_node(name, ns)}
        except Exception:  # the node left between the two queries
            unknown += 1
            continue
        if f"{fqn}/{HW_MARKER_SERVICE}" in services:
            hw.append(fqn)
    return sorted(set(hw)), unknown


# -- the lifecycle services -----------------------------------------------------------------------
# Lifecycle requests queue without a limit (KEEP_ALL: a burst waits in the middleware, the
# caller's side blocks rather than a request being dropped).  rcl_lifecycle's own services keep
# the 10 newest requests: 21 change_state requests at once while configure ran left 10 unanswered.
LIFECYCLE_SERVICE_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_ALL)


def lifecycle_services(node: Any) -> None:
    """The standard lifecycle services of a lifecycle node built with
    ``enable_communication_interface=False`` (``~/change_state``, ``~/get_state``,
    ``~/get_available_states``, ``~/get_available_transitions``, ``~/get_transition_graph``, and
    the ``~/transition_event`` topic), with LIFECYCLE_SERVICE_QOS, so every request is answered
    whatever the rate.

    ``change_state`` answers an invalid request with ``success: false``: rclpy's handler passes
    the requested transition id straight to the state machine, which raises for a transition not
    registered from the current state (activate from unconfigured, configure from active or
    finalized, an unknown id): the exception leaves the executor and ends the process, and the
    caller gets no answer.  This handler checks the request against the transitions available in
    the current state first (by label when one is given, as rclpy does, else by id), refuses
    anything else with ``success: false`` and a log line, and takes a valid one through the
    node's own transition machinery.
    """
    from lifecycle_msgs.msg import State, TransitionDescription, TransitionEvent
    from lifecycle_msgs.srv import ChangeState, GetAvailableStates, GetAvailableTransitions, GetState
    from rclpy.lifecycle import TransitionCallbackReturn

    sm = node._state_machine  # noqa: SLF001
    change = node._LifecycleNodeMixin__change_state  # noqa: SLF001 - the transition itself
    events = node.create_publisher(TransitionEvent, "~/transition_event", 10)

    def change_and_tell(tid: int) -> Any:
        start = sm.current_state
        labels = {int(t[0]): str(t[1]) for t in sm.available_transitions}
        ret = change(tid)
        ev = TransitionEvent()
        ev.timestamp = node.get_clock().now().nanoseconds
        ev.transition.id, ev.transition.label = int(tid), labels.get(int(tid), "")
        ev.start_state = State(id=int(start[0]), label=str(start[1]))
        goal = sm.current_state
        ev.goal_state = State(id=int(goal[0]), label=str(goal[1]))
        events.publish(ev)
        return ret

    # every transition (requested, autostart, a fault's) goes through the mixin's private
    # __change_state: an instance attribute of that name is what the trigger_* methods call
    node._LifecycleNodeMixin__change_state = change_and_tell  # noqa: SLF001

    def on_change_state(req: ChangeState.Request, resp: ChangeState.Response) -> ChangeState.Response:
        state = sm.current_state[1]
        available = {int(t[0]): str(t[1]) for t in sm.available_transitions}
        label = str(req.transition.label)
        if label:
            ids = [i for i, lab in available.items() if lab == label]
            tid = ids[0] if ids else None
            what = f"'{label}'"
        else:
            tid = int(req.transition.id) if int(req.transition.id) in available else None
            what = f"id {int(req.transition.id)}"
        if tid is None:
            node.get_logger().warn(f"change_state {what} refused: not a transition from {state} (available: "
                                   + (", ".join(f"{lab} ({i})" for i, lab in sorted(available.items())) or "none")
                                   + ")")
            resp.success = False
            return resp
        try:
            resp.success = change_and_tell(tid) == TransitionCallbackReturn.SUCCESS
        except Exception as exc:  # the state machine refused after all: answer, never die
            node.get_logger().error(f"change_state {what} from {state} failed: {exc}")
            resp.success = False
        return resp

    def on_get_state(req: GetState.Request, resp: GetState.Response) -> GetState.Response:
        resp.current_state.id, resp.current_state.label = sm.current_state
        return resp

    def on_states(req: GetAvailableStates.Request, resp: GetAvailableStates.Response) -> GetAvailableStates.Response:
        resp.available_states = [State(id=i, label=lab) for i, lab in sm.available_states]
        return resp

    def describe(rows: Any, resp: GetAvailableTransitions.Response) -> GetAvailableTransitions.Response:
        for tid, tlab, s_id, s_lab, g_id, g_lab in rows:
            item = TransitionDescription()
            item.transition.id, item.transition.label = tid, tlab
            item.start_state = State(id=s_id, label=s_lab)
            item.goal_state = State(id=g_id, label=g_lab)
            resp.available_transitions.append(item)
        return resp

    q = LIFECYCLE_SERVICE_QOS
    node.create_service(ChangeState, "~/change_state", on_change_state, qos_profile=q)
    node.create_service(GetState, "~/get_state", on_get_state, qos_profile=q)
    node.create_service(GetAvailableStates, "~/get_available_states", on_states, qos_profile=q)
    node.create_service(GetAvailableTransitions, "~/get_available_transitions",
                        lambda req, resp: describe(sm.available_transitions, resp), qos_profile=q)
    node.create_service(GetAvailableTransitions, "~/get_transition_graph",
                        lambda req, resp: describe(sm.transition_graph, resp), qos_profile=q)


# -- real-time priority and the garbage collector -------------------------------------------------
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
    per collection on a 2-core PC.  One comes every minute or so of frames, which is longer than
    the controller's 50 ms stale timeout and half the hw node's command watchdog: the loop would
    fall back to its safe current mid-test.  Frozen, those objects are never scanned again
    (bench/bench_gc.py).  Returns how many were frozen.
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
    frozen object, ~12 ms; called by each 1 Hz diagnostics it would block the node's executor)."""
    return {"gc_frozen_objects": str(_GC_FROZEN[0]), "gc_pause_max_ms": f"{1e3 * _GC_PAUSE_MAX_S[0]:.2f}"}


# -- the process main -----------------------------------------------------------------------------
def make_executor() -> Executor:
    """rclpy's EventsExecutor where this rclpy has it, else the SingleThreadedExecutor.

    The SingleThreadedExecutor rebuilds its wait set in Python on every spin: with it the
    sample-to-command latency and the nodes' CPU were about twice as high (bench/bench_latency.py).
    The EventsExecutor takes no guard conditions (the nodes here use none).
    """
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        return SingleThreadedExecutor()
    return EventsExecutor()


def run_node(factory: Callable[[], Node], prog: str, argv: Sequence[str] | None = None,
             errors: tuple[type[BaseException], ...] = (ConfigError,)) -> int:
    """The main of every node of the three packages: SIGINT/SIGTERM -> clean shutdown (exit 0 or
    the node's ``exit_code``); bad arguments or configuration (``errors``, an unknown parameter,
    a value out of its range or of the wrong type, an invalid topic name) -> one line, exit 2.

    The loop ends early when the node says it is done (``done`` true, or its ``exit_requested``
    event set); on the way out the node's ``close()`` (or ``finish()``) runs before it is destroyed:
    that is where the hw node drives 0 A and the recorder finalises its bag.  The executor is shut
    down before rclpy."""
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
    except (*errors, ConfigError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        rclpy.shutdown()
        return 2
    except (rclpy.exceptions.ParameterException, rclpy.exceptions.NameValidationException) as exc:
        # a value out of its range or of the wrong type; a topic parameter that is no valid name
        print(f"{prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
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
