"""The semi-active control law, ROS-free: valve inverse, lag compensation, limits, closed loop."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from mr_strut_controller.control_law import (
    ControllerConfig,
    ControllerConfigError,
    CurrentController,
    Measurement,
    Reference,
)
from mr_strut_controller.lag import LagCompensator, frequency_response
from mr_strut_controller.loop_sim import constant_velocity_profile, run_loop
from mr_strut_controller.valve_inverse import ValveInverse
from mr_strut_model.params import load_parameter_set

CONFIG = Path(__file__).resolve().parents[1] / "src/mr_strut_controller/config/controller.yaml"


@pytest.fixture(scope="module")
def ps():
    return load_parameter_set("identified")


@pytest.fixture(scope="module")
def valve(ps):
    return ValveInverse.from_params(ps)


def test_valve_inverse_matches_forward_map(valve):
    """tau_for_dp inverts Eq 6: the forward map at the returned tau gives the wanted dP (1e-9)."""
    for q in (1e-6, 2e-5, 1.1e-4, 5e-4, -1.1e-4, -3e-5):
        lo, hi = valve.dp_range_pa(q)
        for frac in np.linspace(0.001, 0.999, 23):
            dp = math.copysign(lo + frac * (hi - lo), q)
            tau, flag = valve.tau_for_dp(dp, q)
            assert flag == 0
            assert valve.dp_of_q_pa(q, tau) == pytest.approx(dp, rel=1e-9)
            # independent check: bracketed root of the forward map in tau
            ref = brentq(lambda tt, q=q, dp=dp: valve.dp_of_q_pa(q, tt) - dp, 0.0, valve.tau_max_pa,
                         xtol=1e-12, rtol=1e-14)
            assert tau == pytest.approx(ref, rel=1e-7, abs=1e-6)


def test_valve_inverse_saturates_and_reports(valve):
    q = 1.1e-4
    lo, hi = valve.dp_range_pa(q)
    assert valve.tau_for_dp(1.5 * hi, q) == (valve.tau_max_pa, 1)
    assert valve.tau_for_dp(0.5 * lo, q) == (0.0, -1)
    assert valve.tau_for_dp(-0.5 * hi, q) == (0.0, -1)      # a damper cannot push
    assert valve.tau_for_dp(float("nan"), q) == (0.0, -1)
    # no flow: the plug holds dp at tau = dp h / (2 la)
    tau, flag = valve.tau_for_dp(5e5, 0.0)
    assert flag == 0 and tau == pytest.approx(5e5 * valve.h_m / (2 * valve.la_m))
    assert valve.current_for_tau_a(1e9) == valve.i_max_a
    assert valve.tau_ss_pa(valve.current_for_tau_a(30e3)) == pytest.approx(30e3, rel=1e-9)


def test_lag_compensator_frequency_response():
    """The inverse-lag filter recovers the phase the 1.8 ms lag loses at the frequencies that matter."""
    f = np.array([10.0, 20.0, 40.0, 88.4, 150.0])
    T = 1e-3
    fr = frequency_response(f, T, 1.8e-3, 1.0e-3)
    ph_lag = np.degrees(np.angle(fr["G_continuous"]))
    ph_g = np.degrees(np.angle(fr["G"]))
    ph_cg = np.degrees(np.angle(fr["CG"]))
    # the sampled lag with ZOH is the continuous lag plus about half a sample of delay (phase)
    assert np.allclose(ph_g, ph_lag - np.degrees(2 * np.pi * f * T / 2), atol=3.0)
    assert ph_lag[3] == pytest.approx(-45.0, abs=0.5)          # corner at 1 / (2 pi tau_m) = 88 Hz
    # compensated (deadbeat, H = T): only the one-sample delay remains, magnitude 1
    assert np.allclose(np.abs(fr["CG"]), 1.0, atol=1e-12)
    assert np.allclose(ph_cg, -np.degrees(2 * np.pi * f * T), atol=1e-9)
    recovered = ph_cg - ph_g
    assert np.all(recovered[:4] > np.array([4.5, 9.0, 17.0, 29.0]))  # degrees
    # the class does what the formula says: drive the exact ZOH lag with it at 40 Hz
    comp = LagCompensator(1.8e-3, 1.0e-3)
    p = math.exp(-T / 1.8e-3)
    tau = 0.0
    n = 2000
    k = np.arange(n)
    r = np.sin(2 * np.pi * 40.0 * k * T)
    out = np.empty(n)
    for i in range(n):
        comp.advance(T)
        u = comp.command(r[i])
        comp.sent(u)
        out[i] = tau
        tau = p * tau + (1 - p) * u
    # tau[k] = r[k-1]: exact tracking one update late
    assert np.allclose(out[10:], r[9:-1], atol=1e-9)


@pytest.mark.parametrize("freq_hz", [20.0, 40.0])
def test_closed_loop_lag_compensation_lowers_tracking_error(ps, freq_hz):
    """Full strut model with the 1.8 ms lag and a 1 ms transport delay, 1 kHz control."""
    t, x, xd = constant_velocity_profile(0.1, 0.005, 0.04)
    cfg = ControllerConfig.from_yaml(CONFIG)
    cfg.mode = "dp_tracking"
    cfg.dp_reference = Reference("sine", 0.9e6, 0.3e6, freq_hz, 0.0)
    res = {c: run_loop(ps, cfg, t, x, xd, noise_pa=5e3, seed=3, lag_compensation=c) for c in (True, False)}
    rms = {c: r.rms_error_pa(0.1, 0.43) for c, r in res.items()}
    ratio = rms[True] / rms[False]
    print(f"{freq_hz} Hz: tracking RMS with {rms[True]:.0f} Pa, without {rms[False]:.0f} Pa, ratio {ratio:.3f}")
    assert ratio < 0.5
    assert rms[True] < 0.1 * 0.3e6
    for r in res.values():
        assert np.all(r.current_a >= 0.0) and np.all(r.current_a <= cfg.i_max_a)
        assert np.all(np.abs(np.diff(r.current_a)) <= cfg.rate_limit_a_per_s * 1e-3 + 1e-12)


def test_square_reference_steps_settle_faster_with_compensation(ps):
    t, x, xd = constant_velocity_profile(0.1, 0.005, 0.04)
    cfg = ControllerConfig(mode="dp_tracking", dp_reference=Reference("square", 0.9e6, 0.25e6, 10.0, 0.0))
    rms = [run_loop(ps, cfg, t, x, xd, lag_compensation=c).rms_error_pa(0.1, 0.43) for c in (True, False)]
    print(f"square 10 Hz: RMS with {rms[0]:.0f} Pa, without {rms[1]:.0f} Pa, ratio {rms[0] / rms[1]:.3f}")
    assert rms[0] < 0.9 * rms[1]  # steps: the transport delay and the rate limit dominate both


def _meas(**kw):
    base = {"time_s": 0.0, "displacement_m": 0.02, "velocity_m_s": 0.1, "dp_pa": 5e5, "p_gas_pa": 1.2e6,
                "q_m3_s": 1.1e-4, "p1_abs_pa": 1.3e6}
    base.update(kw)
    return Measurement(**base)


def test_reference_beyond_valve_saturates_never_beyond_limit(valve):
    cfg = ControllerConfig(mode="dp_tracking", dp_reference=Reference("constant", 50e6), rate_limit_a_per_s=1e6)
    ctl = CurrentController(cfg, valve)
    for k in range(50):
        out = ctl.update(_meas(time_s=k * 1e-3, dp_pa=1.2e6))
        assert out.current_a <= cfg.i_max_a
        assert out.saturation == 1
    assert out.current_a == pytest.approx(cfg.i_max_a)
    assert ctl.counts["saturated_high"] == 50
    # below what the valve does at 0 A: 0 A (i_min), reported
    ctl = CurrentController(ControllerConfig(mode="dp_tracking", dp_reference=Reference("constant", 1e3)), valve)
    out = ctl.update(_meas())
    assert out.saturation == -1 and out.current_a == 0.0


def test_cavitation_guard_on_extension(valve):
    cfg = ControllerConfig(mode="dp_tracking", dp_reference=Reference("constant", 3e6), rate_limit_a_per_s=1e6)
    ctl = CurrentController(cfg, valve)
    q = -1.1e-4
    p1 = 0.9e6
    for k in range(40):
        out = ctl.update(_meas(time_s=k * 1e-3, velocity_m_s=-0.1, q_m3_s=q, dp_pa=-0.3e6, p1_abs_pa=p1))
    assert out.cavitation_guard
    dp = abs(valve.dp_of_q_pa(q, valve.tau_ss_pa(out.current_a)))
    assert p1 - dp >= cfg.p_min_abs_pa - 1.0
    assert dp > 0.5 * (p1 - cfg.p_min_abs_pa)       # guard caps, it does not switch off
    # passive mode is guarded as well
    ctl = CurrentController(ControllerConfig(mode="passive", passive_current_a=2.39, rate_limit_a_per_s=1e6), valve)
    out = ctl.update(_meas(velocity_m_s=-0.3, q_m3_s=-3.3e-4, p1_abs_pa=0.6e6))
    assert out.cavitation_guard and out.current_a < 2.39


def test_rate_limit_clamp_and_safe_current(valve):
    cfg = ControllerConfig(mode="passive", passive_current_a=2.0, rate_limit_a_per_s=500.0, safe_current_a=0.2)
    ctl = CurrentController(cfg, valve)
    outs = [ctl.update(_meas(time_s=k * 1e-3)) for k in range(10)]
    steps = np.diff([0.0] + [o.current_a for o in outs])
    assert np.all(steps <= 0.5 + 1e-12) and outs[-1].current_a == pytest.approx(2.0)
    s = [ctl.safe(0.01 + k * 1e-3) for k in range(1, 6)]
    assert s[-1].current_a == pytest.approx(0.2) and s[-1].safe
    # NaN measurement -> safe, never NaN out
    out = ctl.update(_meas(time_s=0.02, dp_pa=float("nan")))
    assert out.safe and math.isfinite(out.current_a)


def test_unknown_mode_and_bad_config_rejected(valve, tmp_path):
    ctl = CurrentController(ControllerConfig(), valve)
    with pytest.raises(ControllerConfigError, match="unknown mode 'turbo'"):
        ctl.set_mode("turbo")
    assert ctl.mode == "passive"
    ctl.set_mode("constant_force")
    assert ctl.mode == "constant_force"
    bad = tmp_path / "c.yaml"
    for text, msg in (("mode: turbo\n", "mode"), ("i_max_a: 20.0\n", "i_max_a"), ("kp: fast\n", "kp"),
                      ("nonsense: 1\n", "unknown key 'nonsense'"), ("safe_current_a: 5.0\n", "safe_current_a"),
                      ("dp_reference: {kind: chirp}\n", "dp_reference.kind"), ("[1, 2\n", "not valid YAML")):
        bad.write_text(text)
        with pytest.raises(ControllerConfigError, match=msg) as ei:
            ControllerConfig.from_yaml(bad)
        assert str(bad) in str(ei.value) and "\n" not in str(ei.value)
    cfg = ControllerConfig.from_yaml(CONFIG)
    assert cfg.tau_m_s == pytest.approx(1.8e-3)


def test_constant_force_law(valve):
    cfg = ControllerConfig(mode="constant_force", absorber_mass_kg=400.0, absorber_x_end_m=0.05)
    ctl = CurrentController(cfg, valve)
    m = _meas(displacement_m=0.01, velocity_m_s=0.8)
    force = 400.0 * 0.8 ** 2 / (2 * 0.04)
    assert ctl.dp_reference(m, 0.0) == pytest.approx((force - m.p_gas_pa * valve.a1o_m2) / valve.a2i_m2)
    assert ctl.dp_reference(_meas(velocity_m_s=-0.5), 0.0) == 0.0
    out = ctl.update(m)
    assert 0.0 <= out.current_a <= cfg.i_max_a
