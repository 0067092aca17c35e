"""Topic-level closed loop on the twin: hw (sim) + observer + controller as separate processes.

The hw node runs the paper's 0.03 m/s constant-velocity compression (protocol
quasi_steady_v0.03_i0.5, current from the topic); the controller tracks a 20 Hz pressure-drop
sine with and without the lag compensation.  Asserts the tracking-error RMS ratio and that the
current never left [0, i_max].

By default the twin runs in lockstep (``lockstep: true``): it waits for the controller's
command after each frame, and the controller answers each frame with the observer's state for
that same sample (``wait_for_state: true``), so the loop's transport delay is exactly one frame
(2 ms) however busy the machine is, and the comparison measures the control design, not the
scheduler.  In real time (``MR_STRUT_LIVE_CLOSED_LOOP=1``) the same loop also carries the DDS and
Python latency of three nodes on two cores (several ms, varying from run to run), which the lag
compensation does not model -- bench/bench_latency.py measures that latency.
"""

from __future__ import annotations

import os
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

# Separate processes over DDS on a 2-core machine: discovery can starve a start-up; a timing
# miss is retried, a wrong result fails every attempt.
pytestmark = [pytest.mark.flaky(reruns=2, reruns_delay=2)]
REALTIME = pytest.mark.skipif(os.environ.get("MR_STRUT_LIVE_CLOSED_LOOP") != "1",
                              reason="set MR_STRUT_LIVE_CLOSED_LOOP=1 on a quiet machine (timing-sensitive)")

STATUS = ("time_s", "sample_index", "dp_ref_pa", "dp_meas_pa", "tau_target_pa", "tau_cmd_pa",
          "current_cmd_a", "saturation", "cavitation_guard", "safe", "q_m3_s")


def _wait_until_live(rec: Recorder, lockstep: bool, timeout_s: float = 20.0) -> None:
    if not lockstep:
        return
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        st = rec.frames("controller/status")
        if st.size and np.any(st[STATUS.index("safe"), -5:] == 0.0):
            return
        time.sleep(0.05)
    raise AssertionError("the controller never answered with a live observer state while the twin was inactive")


def _run(tmp_path, offset: int, lag_comp: bool, lockstep: bool) -> dict[str, np.ndarray]:
    env = ros_env(offset)
    cfg: dict[str, object] = {}
    # control quality is measured here (the timeout itself in test_live_safety): a loaded 2-core
    # machine may let the observer fall behind for a moment, which must not end the run in safe mode
    ref = {"kind": "sine", "offset_pa": 0.9e6, "amplitude_pa": 0.3e6, "frequency_hz": 20.0, "start_s": 0.0}
    # 20 samples per frame (500 control periods per second): three Python nodes and the twin share
    # two cores here; at 1 kHz of messages the observer falls behind whenever the machine is busy
    cfg.update(mode="dp_tracking", stale_timeout_s=1.0, dp_reference=ref, lag_horizon_s=2e-3)
    if lockstep:  # data time runs behind the wall clock: frame age says nothing about staleness;
        # each frame answered with the observer's state for that same sample: deterministic
        cfg.update(max_frame_age_s=60.0, wait_for_state=True)
    cfg_path = controller_params(tmp_path / f"ctl_{offset}.yaml", **cfg)
    tag = "on" if lag_comp else "off"
    obs = module_proc("mr_strut_model.observer_node", [], env, tmp_path / f"obs_{tag}.log")
    ctl = module_proc("mr_strut_controller.controller_node",
                      ["--params-file", str(cfg_path), "-p", f"lag_compensation:={str(lag_comp).lower()}"],
                      env, tmp_path / f"ctl_{tag}.log")
    rec = Recorder(domain_id(offset), {"daq/frames": "frames", "controller/status": "frames"})
    hw = None
    try:
        obs.wait_for("observer ready")
        ctl.wait_for("controller ready")
        params = hw_params(tmp_path / f"hw_{tag}.yaml", protocol="quasi_steady_v0.03_i0.5", autostart="",
                           exit_when_done=True, frame_samples=20, lockstep=lockstep)
        hw = NodeProc([str(ROOT / ".venv/bin/python"), "-m", "mr_strut_hw.hw_node", "--ros-args",
                       "--params-file", str(params)], env, tmp_path / f"hw_{tag}.log")
        hw.wait_for("ready")
        wait_graph(rec, ["mr_strut_hw", "mr_strut_observer", "mr_strut_controller"],
                   {"/strut/daq/frames": 3, "/strut/current/command": 1, "/strut/model/state": 1})
        lifecycle(rec, "/strut/mr_strut_hw", ["configure"])
        # inactive: the twin rests and publishes; activate once the whole chain carries data
        # (the controller answering with the observer's state, not stale), since a loop started
        # before the state topic has matched runs at once in safe mode
        _wait_until_live(rec, lockstep)
        lifecycle(rec, "/strut/mr_strut_hw", ["activate"])
        hw.p.wait(60)
        assert hw.p.returncode == 0, hw.text()[-2000:]
    finally:
        rc = [p.stop() for p in (ctl, obs)]
        if hw is not None:
            hw.stop()
        rec.close()
    assert rc == [0, 0], (ctl.text()[-1500:], obs.text()[-1500:])
    daq = rec.frames("daq/frames")
    st = rec.frames("controller/status")
    return {"daq": daq, "status": st}


def _rms_ratio(tmp_path, lockstep: bool) -> float:
    res = {c: _run(tmp_path, 11 + int(c), c, lockstep) for c in (True, False)}
    rms = {}
    for comp, r in res.items():
        daq, st = r["daq"], r["status"]
        assert daq.shape[1] > 5000, "the twin's protocol did not arrive"
        # the stroke's start in the data (the demand leaves its rest); the protocol rests 0.05 s
        # before it, and the window is the protocol's 0.3-1.0 s
        xd = daq[frames.DAQ_CHANNELS.index("x_demand_m")]
        t0 = daq[0, int(np.argmax(np.abs(xd - xd[0]) > 1e-9))]
        ok = np.isfinite(st[1])
        s = st[:, ok]
        t = s[0] - t0
        cruise = (t > 0.25) & (t < 0.95)
        # 0.7 s of 20-sample frames at 10 kHz is 350 control periods; the controller keeps only the
        # newest frame, so a busy machine drops some -- the loop must still have run for most of it
        assert cruise.sum() > 100, f"controller answered only {cruise.sum()} frames during the stroke"
        safe = s[STATUS.index("safe")] > 0
        assert np.mean(safe[cruise]) < 0.5, "controller in safe mode for most of the run"
        use = cruise & ~safe
        err = s[2][use] - s[3][use]
        rms[comp] = float(np.sqrt(np.mean(err ** 2)))
        cur = st[STATUS.index("current_cmd_a")]
        assert np.all(cur >= 0.0) and np.all(cur <= 2.39 + 1e-12)
        # what the hw applied (DAQ current_cmd_a) is within limits as well
        assert np.all(daq[5] >= 0.0) and np.all(daq[5] <= 2.39 + 1e-12)
    ratio = rms[True] / rms[False]
    print(f"live closed loop ({'lockstep' if lockstep else 'real time'}), 20 Hz dP sine at 0.03 m/s: "
          f"RMS with {rms[True]:.0f} Pa, without {rms[False]:.0f} Pa, ratio {ratio:.3f}")
    return ratio


def test_closed_loop_lag_compensation_on_the_twin_in_lockstep(tmp_path):
    # measured 0.367-0.376 in ten runs (RMS ~9.8 kPa with, ~26.4 kPa without)
    assert _rms_ratio(tmp_path, lockstep=True) < 0.5


@REALTIME
def test_closed_loop_lag_compensation_on_the_twin_in_real_time(tmp_path):
    assert _rms_ratio(tmp_path, lockstep=False) < 0.75
