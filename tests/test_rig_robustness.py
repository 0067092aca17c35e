"""The rig survives what a careless user does to it, over DDS (nodes as processes, as `ros2 run`
starts them): any lifecycle request, a replayed bag with commands, a mistyped parameter."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
from command_bags import command_bag

from mr_strut_hw.hw_client import HwClient
from mr_strut_hw.testing import ROOT, Proc, domain_id, ros_env
from mr_strut_model import frames

# Separate processes over DDS on a 2-core machine: discovery and scheduling jitter can starve a
# run; a timing miss is retried, a wrong result fails every attempt.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=2)

# the transitions a lifecycle node may take from each primary state (lifecycle_msgs/Transition)
VALID = {"unconfigured": {1: "configure", 5: "shutdown"},
         "inactive": {2: "cleanup", 3: "activate", 6: "shutdown"},
         "active": {4: "deactivate", 7: "shutdown"},
         "finalized": {}}
LABELS = ("configure", "cleanup", "activate", "deactivate", "shutdown", "unconfigured_shutdown",
          "transition_success", "transition_failure", "transition_error", "create", "destroy", "bogus")


def _all_transition_ids() -> list[int]:
    from lifecycle_msgs.msg import Transition

    ids = {int(getattr(Transition, n)) for n in dir(Transition) if n.startswith("TRANSITION_")}
    return sorted(ids | {0, 99, 200, 255})


def _request(c: HwClient, tid: int | None = None, label: str = "") -> bool:
    from lifecycle_msgs.srv import ChangeState

    req = ChangeState.Request()
    if tid is not None:
        req.transition.id = tid
    req.transition.label = label
    return bool(c._call(c.change, req, 10.0).success)


def _barrage(c: HwClient, state: str) -> int:
    """Every transition not valid in this state, by id and by label: each must answer False and
    leave the node where it was.  Returns how many were sent."""
    bad_ids = [i for i in _all_transition_ids() if i not in VALID[state]]
    bad_labels = [lab for lab in LABELS if lab not in VALID[state].values()]
    for tid in bad_ids:
        assert _request(c, tid=tid) is False, f"{state}: transition id {tid} answered success"
    for lab in bad_labels:
        assert _request(c, label=lab) is False, f"{state}: transition '{lab}' answered success"
    assert c.state() == state
    return len(bad_ids) + len(bad_labels)


def _other_requests(c: HwClient) -> None:
    """The node's other services, asked for what they cannot do: each answers, refusing."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    cli = c.node.create_client(SetParameters, "/strut/mr_strut_hw/set_parameters")
    assert cli.wait_for_service(timeout_sec=10)
    for name, value in (("i_max", ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=1.0)),
                        ("i_max_a", ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=5.0)),
                        ("watchdog_timeout_s", ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="x")),
                        ("use_sim_time", ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="x"))):
        res = c._call(cli, SetParameters.Request(parameters=[Parameter(name=name, value=value)]), 10.0)
        assert not res.results[0].successful, name  # unknown, read-only (the limits), wrong type
    c.node.destroy_client(cli)
    ok, msg = c.reset_fault()  # only in unconfigured
    assert not ok and "unconfigured" in msg


def test_every_invalid_lifecycle_request_answers_false_and_the_node_keeps_acquiring(tmp_path):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    dom = domain_id(61)
    # commands are taken from this topic only (the client's /strut/current/command is not it)
    hw = Proc.module("mr_strut_hw.hw_node", ["-p", "command_topic:=rig/command"], ros_env(dom), tmp_path / "hw.log")
    c = HwClient(dom)
    rig_cmd = c.node.create_publisher(Float64, "/strut/rig/command",
                                      QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    try:
        hw.wait_for("ready")
        # the limits it runs with are in its start-up log
        assert "running with: i_max_a 2.39, watchdog_timeout_s 0.1, p_max_gauge_pa 2.1e+07" in hw.text()
        assert "commands from /strut/rig/command" in hw.text()
        c.wait_services()
        sent = _barrage(c, "unconfigured")
        assert c.transition("configure")
        c.wait(lambda: c.samples().get("sample_index", np.empty(0)).size > 1000, 30, "frames while inactive")
        sent += _barrage(c, "inactive")
        assert c.transition("activate")
        n0 = c.samples()["sample_index"].size
        sent += _barrage(c, "active")
        _other_requests(c)
        # still acquiring and publishing while the requests were refused: no sample lost
        c.wait(lambda: c.samples()["sample_index"].size > n0 + 2000, 30, "frames after the refused requests")
        s = c.samples()
        assert np.all(np.diff(s["sample_index"]) == 1)
        assert np.all(s["current_cmd_a"] == 0.0)  # no command came: the coil stayed at 0 A
        # a command on current/command is not taken; one on the configured topic is
        c.wait(lambda: c.node.count_subscribers("/strut/rig/command") >= 1, 10, "the command topic matched")
        # (waits on conditions with deadlines, not on a fixed delay: a loaded machine only slows them)

        def received() -> int:
            """commands_received of a hw status published after now."""
            n = len(c.hw_diag())
            c.wait(lambda: len(c.hw_diag()) > n, 10, "a hw status")
            return int(c.hw_diag()[-1]["commands_received"])

        assert received() == 0
        k0 = len(c.blocks)
        for _ in range(30):
            c.cmd_pub.publish(Float64(data=1.0))  # /strut/current/command: not the node's topic
            time.sleep(0.01)
        received()  # a status after the commands were sent (the executor takes callbacks in order)
        assert received() == 0, "a command on /strut/current/command was taken"
        k1 = len(c.blocks)

        def applied() -> bool:
            rig_cmd.publish(Float64(data=1.0))
            with c.lock:
                new = c.blocks[k1:]
            return any(np.any(np.isclose(b[frames.DAQ_CHANNELS.index("current_cmd_a")], 1.0)) for b in new)

        c.wait(applied, 30, "a command on /strut/rig/command applied")
        with c.lock:
            before = c.blocks[k0:k1]
        assert not any(np.any(b[frames.DAQ_CHANNELS.index("current_cmd_a")] != 0.0) for b in before)
        assert received() > 0
        assert c.transition("shutdown") and c.state() == "finalized"
        sent += _barrage(c, "finalized")
        assert hw.p.poll() is None, "the node died"
    finally:
        c.close()
        rc = hw.stop()
    assert rc == 0, hw.text()[-2000:]
    log = hw.text()
    assert "Traceback" not in log and "Exception in" not in log and "FATAL" not in log, log[-2000:]
    assert log.count("refused: not a transition from") == sent


def test_a_replayed_bag_with_commands_leaves_the_coil_at_zero(tmp_path):
    """Replayed into an active hw node, the bag's 0.8 A commands go to /strut/replay/current/command
    (seen there) and the coil stays at 0 A; only publish_real_commands:=true sends them to the
    real topic, where the same hw node applies them (so the test can see a leak)."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    n = command_bag(tmp_path / "bag", "/strut/current/command", diagnostics=False)
    dom = domain_id(62)
    env = ros_env(dom)
    hw = Proc.module("mr_strut_hw.hw_node", ["-p", "autostart:=active", "-p", "watchdog_timeout_s:=0.1"], env,
                     tmp_path / "hw.log")
    c = HwClient(dom)
    seen: list[float] = []
    c.node.create_subscription(Float64, "/strut/replay/current/command", lambda m: seen.append(m.data),
                               QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    reps = []
    try:
        hw.wait_for("active: current commands accepted")

        def replay(tag: str, *extra: str) -> Proc:
            rep = Proc.module("mr_strut_model.replay_node", ["-p", f"bag:={tmp_path / 'bag'}", *extra], env,
                              tmp_path / f"rep_{tag}.log")
            reps.append(rep)
            rep.p.wait(60)
            assert rep.p.returncode == 0, rep.text()[-2000:]
            return rep

        c.wait(lambda: c.node.count_subscribers("/strut/replay/current/command") >= 1
               and c.samples().get("sample_index", np.empty(0)).size > 1000, 30, "the client matched")
        ic, it = frames.DAQ_CHANNELS.index("current_cmd_a"), frames.DAQ_CHANNELS.index("time_s")

        def live_coil(k: int) -> np.ndarray:
            """current_cmd_a of the twin's samples received since block k (the replayed frames,
            dated in 2025, left out); marks by block, not by wall time: a loaded twin lags the clock."""
            with c.lock:
                new = c.blocks[k:]
            b = np.concatenate(new, axis=1) if new else np.zeros((len(frames.DAQ_CHANNELS), 0))
            return b[ic][b[it] > 1.76e9]

        k_start = len(c.blocks)
        rep = replay("default", "-p", "wait_for_subscribers:=1")
        assert "/strut/current/command -> /strut/replay/current/command" in rep.text()
        k_end = len(c.blocks)
        c.wait(lambda: len(c.blocks) > k_end + 300, 30, "the twin's frames after the replay")
        coil = live_coil(k_start)
        assert coil.size > 4000, "the twin kept publishing during the replay"
        assert np.all(coil == 0.0), "a replayed command reached the coil"
        c.wait(lambda: len(seen) == n, 10, "the bag's commands on the replay topic")
        assert set(seen) == {0.8}
        # the replay node is /strut/mr_strut_replay and says on /diagnostics where the commands went
        c.wait(lambda: any(d["_name"] == "/strut/mr_strut_replay: replay" and d["state"] == "done"
                           for d in list(c.diag)), 5, "the replay node's diagnostics")
        d = [d for d in list(c.diag) if d["_name"] == "/strut/mr_strut_replay: replay"][-1]
        assert d["commands_to"] == "/strut/replay/current/command" and int(d["messages_played"]) == 2 * n, d
        # asked for explicitly, the recorded commands do reach the coil
        k_real = len(c.blocks)
        rep = replay("real", "-p", "publish_real_commands:=true", "-p", "topics:=/strut/current/command",
                     "-p", "wait_for_subscribers:=1")
        assert "publish_real_commands" in rep.text()
        c.wait(lambda: np.any(np.isclose(live_coil(k_real), 0.8)), 30, "publish_real_commands reached the coil")
    finally:
        c.close()
        rc = hw.stop()
        for r in reps:
            r.stop()
    assert rc == 0, hw.text()[-2000:]


NODE_MAINS = ("mr_strut_hw.recorder_node", "mr_strut_model.observer_node", "mr_strut_model.replay_node",
              "mr_strut_controller.controller_node")


def test_unknown_parameters_are_refused_in_one_line(tmp_path, capsys):
    """`-p i_max:=1.0` (for i_max_a) and a mistyped key in a --params-file: exit 2, one line
    naming the parameter, before anything starts (rclpy alone would run on the default).  The hw
    node as a process; the other nodes through their main() in this process (the same path)."""
    import importlib
    import signal

    env = ros_env(domain_id(63))
    typo = tmp_path / "typo.yaml"
    typo.write_text("/strut/mr_strut_hw:\n  ros__parameters:\n    i_max_a: 1.0\n    watchdog_timout_s: 0.2\n")
    cases = [(["-p", "i_max:=1.0"], "unknown parameter i_max"),
             (["--params-file", str(typo)], "unknown parameter watchdog_timout_s"),
             (["-p", "i_max_a:=11.0"], "i_max_a"),  # out of its range
             (["-p", "command_topic:=current command"], "parameter command_topic")]  # no topic name
    procs = [(subprocess.Popen([sys.executable, "-m", "mr_strut_hw.hw_node", "--ros-args", *a], env=env, cwd=ROOT,
                               text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE), want) for a, want in cases]
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        for module in NODE_MAINS:
            main = importlib.import_module(module).main
            capsys.readouterr()
            assert main([module, "--ros-args", "-p", "i_max:=1.0"]) == 2, module
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and "unknown parameter i_max" in err[0], (module, err)
    finally:
        signal.signal(signal.SIGINT, handlers[0])
        signal.signal(signal.SIGTERM, handlers[1])
    for p, want in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 2, (out[-500:], err[-500:])
        lines = err.strip().splitlines()
        assert len(lines) == 1 and want in lines[0], err
        assert "Traceback" not in out + err


def test_every_node_parameter_has_a_description_and_numbers_a_range():
    """What `ros2 param describe` shows: each parameter of each node has a description, and each
    number a range (the descriptor rclpy enforces), with the default inside it."""
    from mr_strut_controller.controller_node import PARAMETERS as controller
    from mr_strut_hw.hw_node import PARAMETERS as hw
    from mr_strut_hw.recorder_node import PARAMETERS as recorder
    from mr_strut_model.node_common import descriptor
    from mr_strut_model.observer_node import PARAMETERS as observer
    from mr_strut_model.replay_node import PARAMETERS as replay

    for node, table in (("hw", hw), ("observer", observer), ("controller", controller), ("recorder", recorder),
                        ("replay", replay)):
        for name, p in table.items():
            d = descriptor(name, p)
            assert len(d.description) > 10, (node, name)
            if isinstance(p.default, bool):
                continue
            if isinstance(p.default, float):
                (r,) = d.floating_point_range
            elif isinstance(p.default, int):
                (r,) = d.integer_range
            else:
                continue
            assert r.from_value <= p.default <= r.to_value, (node, name)
            assert d.read_only == (not p.dynamic)
    assert {n for t in (hw, observer, controller, recorder, replay) for n, p in t.items() if p.dynamic} == \
        {"mode", "lag_compensation"}


def test_fifty_simultaneous_change_state_requests_are_all_answered(tmp_path):
    """50 callers (each its own client, as 50 `ros2 lifecycle set` would be) ask at once, while
    the first configure runs: every one gets an answer, and the answers agree with the state the
    node ends in (one configure and at most one activate succeed; the rest are refused)."""
    from lifecycle_msgs.srv import ChangeState

    dom = domain_id(64)
    hw = Proc.module("mr_strut_hw.hw_node", [], ros_env(dom), tmp_path / "hw.log")
    c = HwClient(dom, frames=False)
    from mr_strut_model.node_common import LIFECYCLE_SERVICE_QOS

    # the callers keep every response too (KEEP_ALL): what is tested is the node's side
    clients = [c.node.create_client(ChangeState, "/strut/mr_strut_hw/change_state",
                                    qos_profile=LIFECYCLE_SERVICE_QOS) for _ in range(50)]
    try:
        hw.wait_for("ready")
        c.wait_services()
        c.wait(lambda: all(cl.service_is_ready() for cl in clients), 60, "50 clients matched")
        reqs = []
        for k, _ in enumerate(clients):
            req = ChangeState.Request()
            req.transition.label = ("configure", "activate")[k % 2]
            reqs.append(req)
        futures = [cl.call_async(r) for cl, r in zip(clients, reqs, strict=True)]
        # configure builds the twin (seconds on a loaded PC): the deadline is generous, a lost
        # request never comes
        try:
            c.wait(lambda: all(f.done() for f in futures), 180, "an answer to each of the 50 requests")
        except AssertionError:
            raise
        except Exception as exc:
            raise AssertionError(f"{sum(f.done() for f in futures)} of 50 answered: {exc}") from None
        answers = [(r.transition.label, f.result().success) for r, f in zip(reqs, futures, strict=True)]
        ok = [lab for lab, success in answers if success]
        assert ok.count("configure") == 1 and ok.count("activate") <= 1, answers
        assert c.state() == ("active" if "activate" in ok else "inactive")
        assert hw.p.poll() is None
    finally:
        c.close()
        rc = hw.stop()
    log = hw.text()
    assert rc == 0 and "Traceback" not in log, log[-2000:]
    assert log.count("refused: not a transition from") == 50 - len(ok)
