"""The hardware node over DDS: lifecycle services, command clamping, watchdog, over-pressure fault."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from mr_strut_hw.hw_client import HwClient
from mr_strut_hw.testing import Proc, domain_id, ros_env

# Separate processes over DDS on a 2-core machine: discovery and scheduling jitter can starve a
# run; a timing miss is retried, a wrong result fails every attempt.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=2)


def _start(tmp_path, offset, *ros_args):
    dom = domain_id(offset)
    env = ros_env(dom)
    hw = Proc.module("mr_strut_hw.hw_node", ["-p", "watchdog_timeout_s:=0.1", *ros_args], env, tmp_path / "hw.log")
    client = HwClient(dom)
    return hw, client


def test_lifecycle_commands_clamped_and_watchdog(tmp_path):
    hw, c = _start(tmp_path, 1)
    try:
        hw.wait_for("ready")
        c.wait_services()
        assert c.state() == "unconfigured"
        assert c.transition("configure")
        assert c.state() == "inactive"
        c.wait(lambda: c.samples().get("sample_index", np.empty(0)).size > 2000, 30, "frames while inactive")
        # inactive: commands ignored, coil at 0 A
        for _ in range(20):
            c.command(1.0)
            time.sleep(0.01)
        s = c.samples()
        assert np.all(s["current_cmd_a"] == 0.0) and np.all(np.diff(s["sample_index"]) == 1)
        assert c.transition("activate") and c.state() == "active"
        # bad commands: clamped and counted, never passed on
        for v in (float("nan"), -1.0, 5.0):
            c.command(v)
            time.sleep(0.05)
        # steady commands at 100 Hz, then silence: watchdog -> 0 A within one frame after the timeout
        for _ in range(50):
            c.command(1.2)
            time.sleep(0.01)
        t_last = time.time()
        time.sleep(0.5)
        s = c.samples()
        assert s["current_cmd_a"].max() <= 2.39 + 1e-12 and s["current_cmd_a"].min() >= 0.0
        assert np.any(np.isclose(s["current_cmd_a"], 2.39)), "above-limit command clamped to I_max"
        on = np.flatnonzero(np.isclose(s["current_cmd_a"], 1.2))
        assert on.size > 1000, "1.2 A applied while commands arrived"
        after = np.flatnonzero((s["time_s"] > s["time_s"][on[-1]]) & (s["current_cmd_a"] == 0.0))
        t_zero = s["time_s"][after[0]]
        frame_s = 10 / 1e4
        # the command's transport delay only makes the measured delay shorter; allow 2 ms scheduling jitter
        delay = t_zero - t_last
        assert delay <= 0.1 + frame_s + 0.002, f"0 A {delay * 1e3:.2f} ms after the last command"
        assert np.all(s["current_cmd_a"][after[0]:] == 0.0)
        c.wait(lambda: any(int(d["commands_clamped"]) >= 3 and int(d["watchdog_trips"]) >= 1 for d in c.hw_diag()),
               5, "diagnostics with the clamped commands and the watchdog trip")
        d = c.hw_diag()[-1]
        assert (d["commands_nan"], d["commands_negative"], d["commands_above_limit"]) == ("1", "1", "1")
        assert int(d["watchdog_trips"]) >= 1 and d["backend"] == "sim"
        assert 9000 < float(d["rate_hz"]) < 11000, d
        assert d["samples_lost"] == "0"
        # its start-up heap (rclpy, numba, the twin's model) is frozen: no full garbage collection
        # scans it in the loop (one took 34-85 ms: longer than the controller's stale timeout)
        assert int(d["gc_frozen_objects"]) > 20_000 and float(d["gc_pause_max_ms"]) >= 0.0, d
        # back down the lifecycle, 0 A all along
        assert c.transition("deactivate") and c.state() == "inactive"
        assert c.transition("cleanup") and c.state() == "unconfigured"
        n = c.samples()["sample_index"].size
        time.sleep(0.3)
        assert c.samples()["sample_index"].size - n < 200, "no frames after cleanup"
        assert c.transition("configure") and c.transition("activate")
        assert c.transition("shutdown") and c.state() == "finalized"
    finally:
        c.close()
        rc = hw.stop()
    assert rc == 0, hw.text()[-2000:]


def _debounced_fault_sample(s, channels, limit, debounce=3):
    """The sample that completes `debounce` consecutive readings at or over `limit` on any channel
    (safety.Limits.debounce_samples): with 1 kPa of noise the first reading at full scale may stand alone."""
    ends = []
    for ch in channels:
        runs = np.flatnonzero(np.convolve(s[ch] >= limit, np.ones(debounce), "valid") == debounce)
        if runs.size:
            ends.append(int(runs[0]) + debounce - 1)
    assert ends, "no debounced over-limit reading"
    return min(ends)


def test_over_pressure_fault_zero_current_error_until_reset(tmp_path):
    truth = tmp_path / "overcharged.yaml"
    # a strut charged at 19.5 MPa: a few mm of compression take the gas over the 21 MPa transducer range
    truth.write_text("truth:\n  params: identified\n  parameters: {pa0_gauge_pa: 19.5e+6}\n  max_step_s: 1.0e-4\n"
                     "sensor:\n  seed: 1\n  channels:\n    p_gas_pa: {noise_std: 1000.0, range: [0.0, 21.0e+6], "
                     "bits: 16}\n    p_fluid_pa: {noise_std: 1000.0, range: [0.0, 21.0e+6], bits: 16}\n")
    hw, c = _start(tmp_path, 2, "-p", f"truth_config:={truth}", "-p", "protocol:=quasi_steady_v0.03_i0.5",
                   "-p", "current_source:=protocol")
    try:
        hw.wait_for("ready")
        c.wait_services()
        c.wait_matched("/strut/daq/frames", publishers=1)
        assert c.transition("configure") and c.transition("activate")
        hw.wait_for("FAULT over_pressure", 30)
        c.wait(lambda: c.state() == "unconfigured", 10, "error processing -> unconfigured")
        s = c.samples()
        k = _debounced_fault_sample(s, ("p_gas_pa", "p_fluid_pa"), 21e6)
        assert np.any(s["current_cmd_a"][:k] == 0.5), "coil at the protocol's 0.5 A before the fault"
        assert np.all(s["current_cmd_a"][k + 10:] == 0.0), "0 A from the frame after the fault on"
        c.wait(lambda: any(d["fault_latched"] == "true" for d in c.hw_diag()), 5, "fault in diagnostics")
        d = [d for d in c.hw_diag() if d["fault_latched"] == "true"][-1]
        assert d["_level"] == 2 and "over_pressure" in d["_message"] and "over_pressure" in json.loads(d["faults"])[0]
        assert not c.transition("configure"), "configure refused while the fault is latched"
        assert "configure refused: fault latched" in hw.text()
        ok, msg = c.reset_fault()
        assert ok, msg
        assert c.transition("configure") and c.state() == "inactive"
    finally:
        c.close()
        rc = hw.stop()
    assert rc == 0, hw.text()[-2000:]


def test_joint_states_and_pressures_carry_each_frames_last_sample(tmp_path):
    """joint_states and pressure/fluid, pressure/gas (sensor-data QoS, 1 kHz: one per frame) carry
    the frame's last sample with its time stamp: position / velocity / effort [m, m/s, N] and the
    pressures as FluidPressure wants them, absolute [Pa] (gauge + 101325 Pa)."""
    dom = domain_id(9)
    hw = Proc.module("mr_strut_hw.hw_node", [], ros_env(dom), tmp_path / "hw.log")
    c = HwClient(dom, states=True)
    try:
        hw.wait_for("ready")
        c.wait_services()
        assert c.transition("configure")  # inactive: acquiring and publishing
        # (on a loaded machine the client's best-effort frame subscription drops some frames: wait
        # for enough messages that a few hundred of them meet a frame the client kept)
        c.wait(lambda: len(c.state_rows("pressure/gas")) > 1000, 30, "1000 pressure/gas messages")
        s = c.samples()
        js, pf, pg = (c.state_rows(t) for t in ("joint_states", "pressure/fluid", "pressure/gas"))
    finally:
        c.close()
        hw.stop()
    last = np.arange(9, s["time_s"].size, 10)  # each frame's last sample
    t_last = s["time_s"][last]

    def frame_of(stamps: np.ndarray) -> np.ndarray:
        """Index of the sample whose time is the stamp (within 10 us: samples are 100 us apart and
        the stamp's sec + nanosec carries ~0.2 us of the epoch time's rounding), else -1."""
        j = np.clip(np.searchsorted(t_last, stamps), 1, t_last.size - 1)
        j = np.where(np.abs(t_last[j - 1] - stamps) < np.abs(t_last[j] - stamps), j - 1, j)
        return np.where(np.abs(t_last[j] - stamps) < 1e-5, last[j], -1)

    k = frame_of(js[:, 0])
    ok = k >= 0  # (a frame the client's frame subscription did not keep: before its match)
    assert ok.sum() > 200
    np.testing.assert_array_equal(js[ok, 1], s["displacement_m"][k[ok]])
    np.testing.assert_array_equal(js[ok, 2], s["velocity_m_s"][k[ok]])
    np.testing.assert_array_equal(js[ok, 3], s["force_n"][k[ok]])
    for rows, ch in ((pf, "p_fluid_pa"), (pg, "p_gas_pa")):
        k = frame_of(rows[:, 0])
        ok = k >= 0
        assert ok.sum() > 200
        want = s[ch][k[ok]] + 101325.0
        np.testing.assert_allclose(rows[ok, 1], want, rtol=0, atol=1e-6)
        assert np.all(want > 0.8e6)  # absolute: the gas charge is 0.85 MPa absolute
    # one message per frame: the stamps advance by one frame period (1 ms)
    steps = np.diff(js[:, 0])
    assert np.median(steps) == pytest.approx(1e-3, abs=1e-6)
