"""Staleness and bad input over DDS: hw (sim) + observer + controller as processes.

Kill the observer mid-run: the controller commands its safe current within the timeout.  Kill
the controller: the hw node's watchdog drives 0 A.  Bad frames / NaN samples / an unknown mode
are rejected while the current stays within its limits.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from test_live_common import (
    ROOT,
    NodeProc,
    Recorder,
    controller_params,
    domain_id,
    hw_params,
    lifecycle,
    module_proc,
    ros_env,
    wait_graph,
)

from mr_strut_model import frames

# Separate processes over DDS on a 2-core machine: discovery and scheduling jitter can starve a
# run; a timing miss is retried, a wrong result fails every attempt.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=2)

SAFE_A = 0.3
PASSIVE_A = 1.2
# Three Python nodes and this test on two cores: the observer's state reaches the controller
# with a p99 delay of 30-70 ms (scheduling, not work), so a 50 ms timeout trips now and then while
# the observer is alive.  0.15 s keeps "alive" and "dead" apart; the mechanism is the same.
STALE_S = 0.15
WATCHDOG_S = 0.1


def _trace(rec: Recorder) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sample time [s], current_cmd_a [A], receipt wall time [s]) of every twin sample recorded so
    far (our own injected bad frames excluded: their times are not finite or not recent)."""
    it, ic = frames.DAQ_CHANNELS.index("time_s"), frames.DAQ_CHANNELS.index("current_cmd_a")
    with rec.lock:
        pairs = list(zip(rec.stamps["daq/frames"], rec.data["daq/frames"], strict=True))
    if not pairs:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    t = np.concatenate([b[it] for _, b in pairs])
    i = np.concatenate([b[ic] for _, b in pairs])
    rx = np.concatenate([np.full(b.shape[1], r) for r, b in pairs])
    ok = np.isfinite(t) & (t > 1e9)
    return t[ok], i[ok], rx[ok]


def _settled_after(rec: Recorder, t_from: float, value: float, tol: float = 2e-3, wait_s: float = 15.0,
                   hold_s: float = 0.3) -> float:
    """Wall-clock delay from t_from until current_cmd_a reached value and stayed there for hold_s.

    Found on the samples' own time stamps (the twin's sampling schedule), then corrected by how
    late the twin produced those samples: the least receipt delay of the frames around them (the
    in-test recorder only ever adds delay).  So neither a recorder backlog nor a twin running
    behind the clock on a loaded machine hides or invents latency."""
    t_end = time.monotonic() + wait_s
    while time.monotonic() < t_end:
        t, i, rx = _trace(rec)
        sel = t >= t_from - 1.0
        t, i, rx = t[sel], i[sel], rx[sel]
        if t.size and t[-1] - t_from > hold_s:
            off = np.flatnonzero((np.abs(i - value) >= tol) | (t < t_from))
            start = 0 if off.size == 0 else off[-1] + 1  # after the last sample not at value (or too early)
            if start < t.size and t[-1] - t[start] >= hold_s:
                near = np.abs(t - t[start]) < 0.1
                behind_s = max(0.0, float(np.min(rx[near] - t[near])))
                return float(t[start] + behind_s - t_from)
        time.sleep(0.05)
    raise AssertionError(f"current_cmd_a never settled at {value} A within {wait_s} s")


def _fraction_at(rec: Recorder, t0: float, t1: float, value: float, tol: float = 2e-3) -> float:
    t, i, _ = _trace(rec)
    sel = (t >= t0) & (t < t1)
    return float(np.mean(np.abs(i[sel] - value) < tol)) if np.any(sel) else 0.0


def _set_param(rec: Recorder, node: str, name: str, value: str):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    cli = rec.node.create_client(SetParameters, f"{node}/set_parameters")
    assert cli.wait_for_service(timeout_sec=10)
    req = SetParameters.Request()
    req.parameters = [Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                                string_value=value))]
    fut = cli.call_async(req)
    t_end = time.monotonic() + 10
    while not fut.done() and time.monotonic() < t_end:
        time.sleep(0.01)
    rec.node.destroy_client(cli)
    return fut.result().results[0]


def test_staleness_fallbacks_and_bad_input(tmp_path):
    offset = 41
    env = ros_env(offset)
    cfg_path = controller_params(tmp_path / "ctl.yaml", mode="passive", passive_current_a=PASSIVE_A,
                                 safe_current_a=SAFE_A, stale_timeout_s=STALE_S)
    rec = Recorder(domain_id(offset), {"daq/frames": "frames", "controller/status": "frames"})
    obs = module_proc("mr_strut_model.observer_node", [], env, tmp_path / "obs.log")
    ctl = module_proc("mr_strut_controller.controller_node", ["--params-file", str(cfg_path)], env,
                      tmp_path / "ctl.log")
    hw = NodeProc([str(ROOT / ".venv/bin/python"), "-m", "mr_strut_hw.hw_node", "--ros-args", "--params-file",
                   str(hw_params(tmp_path / "hw.yaml", protocol="hold", hold_x_m=0.02, autostart="", frame_samples=20,
                                 watchdog_timeout_s=WATCHDOG_S))], env, tmp_path / "hw.log")
    try:
        for p, needle in ((obs, "observer ready"), (ctl, "controller ready"), (hw, "ready")):
            p.wait_for(needle)
        wait_graph(rec, ["mr_strut_hw", "mr_strut_observer", "mr_strut_controller"],
                   {"/strut/daq/frames": 3, "/strut/current/command": 1})
        lifecycle(rec, "/strut/mr_strut_hw", ["configure", "activate"])
        _settled_after(rec, time.time(), PASSIVE_A)

        # unknown mode: rejected, mode unchanged, current unchanged
        res = _set_param(rec, "/strut/mr_strut_controller", "mode", "turbo")
        assert not res.successful and "unknown mode 'turbo'" in res.reason
        assert _settled_after(rec, time.time(), PASSIVE_A) < 1.0

        # bad frames straight to the controller (wrong labels, NaN): rejected, command stays in limits
        from std_msgs.msg import Float64MultiArray

        from mr_strut_model.node_common import block_msg
        pub = rec.node.create_publisher(Float64MultiArray, "daq/frames", 10)
        t_match = time.monotonic() + 10.0  # a new publisher: let the controller and observer match it first
        while pub.get_subscription_count() < 2 and time.monotonic() < t_match:
            time.sleep(0.05)
        time.sleep(0.3)
        bad = np.zeros((len(frames.DAQ_CHANNELS), 10))
        labels = tuple(lab.replace("p_gas_pa", "p_gas_psi") for lab in frames.DAQ_CHANNELS)
        nan = np.full((len(frames.DAQ_CHANNELS), 10), np.nan)
        # the controller keeps only the newest frame (depth 1): the twin's next frame may replace a
        # single bad one before it is taken, so send each kind a few times
        for _ in range(20):
            pub.publish(block_msg(labels, bad))
            time.sleep(0.01)
            pub.publish(block_msg(frames.DAQ_CHANNELS, nan))
            time.sleep(0.01)
        time.sleep(0.5)
        assert _settled_after(rec, time.time(), PASSIVE_A) < 1.0

        # observer dies: safe current within the stale timeout (+ transport and the loaded machine).
        # Before the kill the loop is in passive mode (not already at the safe current).
        time.sleep(0.5)
        t_kill = time.time()
        passive = _fraction_at(rec, t_kill - 0.5, t_kill, PASSIVE_A)
        obs.kill()
        dt_safe = _settled_after(rec, t_kill, SAFE_A)
        print(f"observer killed -> safe {SAFE_A} A after {dt_safe * 1e3:.0f} ms (timeout {STALE_S * 1e3:.0f} ms); "
              f"{passive:.0%} of the samples in the 0.5 s before at {PASSIVE_A} A")
        assert passive > 0.9
        assert dt_safe < STALE_S + 0.25
        st = rec.frames("controller/status")
        assert np.any(st[9] == 1.0)
        # controller dies: the hw watchdog drives 0 A
        t_kill = time.time()
        ctl.kill()
        dt_zero = _settled_after(rec, t_kill, 0.0)
        print(f"controller killed -> 0 A after {dt_zero * 1e3:.0f} ms (watchdog {WATCHDOG_S * 1e3:.0f} ms)")
        assert dt_zero < WATCHDOG_S + 0.25
        daq = rec.frames("daq/frames")
        assert np.nanmax(daq[frames.DAQ_CHANNELS.index("current_cmd_a")]) <= 2.39 + 1e-12  # (NaN: our bad frame)
        assert "daq/frames" in ctl.text() and "missing channels p_gas_pa" in ctl.text()
    finally:
        for p in (hw, ctl, obs):
            p.stop()
        rec.close()
