"""The paper's experiments as excitation generators (docs/model.md section 3), at 10 kHz.

Every test starts at full extension (x = 0) at rest, the model's initial state.  Each generator
returns a :class:`~mr_strut_model.dataset.TestRun` with displacement, velocity and current and
no measured channels; ``meta`` records the test kind and its settings (as they go into a
bag's custom_data).  Velocity profiles are piecewise linear with breakpoints on sample times,
so displacement, their exact integral, is consistent with velocity sample for sample.
"""

from __future__ import annotations

import numpy as np

from .dataset import TestRun

FS_HZ = 10_000.0


def _profile(segments: list[tuple[float, float]], fs_hz: float, x0_m: float = 0.0) -> tuple[np.ndarray, ...]:
    """Velocity linear over each (duration_s, v_end_m_s) segment, starting at rest; x integrated."""
    v_pts = [0.0]
    for dur, v_end in segments:
        n = max(1, int(round(dur * fs_hz)))
        v_pts.extend(np.linspace(v_pts[-1], v_end, n + 1)[1:])
    v = np.asarray(v_pts)
    dt = 1.0 / fs_hz
    x = x0_m + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    t = np.arange(v.size) * dt
    return t, x, v


def _move(dist_m: float, speed_m_s: float, ramp_s: float) -> list[tuple[float, float]]:
    """Segments for a move of dist at speed with linear velocity ramps (trapezoid)."""
    s = np.sign(dist_m) * abs(speed_m_s)
    cruise = abs(dist_m) / abs(speed_m_s) - ramp_s
    if cruise < 0:  # too short to cruise: shorter ramps, same peak speed
        cruise = 0.0
        ramp_s = abs(dist_m) / abs(speed_m_s)
    return [(ramp_s, s), (cruise, s), (ramp_s, 0.0)]


# public names for campaign builders (mr_strut_model.layouts)
velocity_profile = _profile
move_segments = _move


def _run(name: str, kind: str, t: np.ndarray, x: np.ndarray, v: np.ndarray, current: np.ndarray,
         **meta: object) -> TestRun:
    return TestRun(name, t, x, v, current, kind=kind, meta={"test_kind": kind, **meta})


def constant_velocity(speed_m_s: float, current_a: float, stroke_m: float | None = None, ramp_s: float = 0.01,
                      hold_s: float = 0.05, fs_hz: float = FS_HZ, kind: str = "quasi_steady",
                      current_step: tuple[float, float] | None = None) -> TestRun:
    """Constant-velocity compression from x = 0 (Figs 7-8; with a 1-2 ms ramp, Fig 10).

    The stroke defaults to what 1 s at that speed covers, at most 45 mm.  ``current_step`` =
    (time_s, new_current_a) switches the current mid-stroke (Fig 15).
    """
    if stroke_m is None:
        stroke_m = min(0.045, max(0.01, speed_m_s * 1.0))
    segs = [(hold_s, 0.0)] + _move(stroke_m, speed_m_s, ramp_s) + [(0.1, 0.0)]
    t, x, v = _profile(segs, fs_hz)
    cur = np.full_like(t, current_a)
    name = f"{kind}_v{speed_m_s:g}_i{current_a:g}"
    meta: dict[str, object] = {"speed_m_s": speed_m_s, "current_a": current_a, "stroke_m": stroke_m,
                               "ramp_s": ramp_s, "excitation": f"constant velocity {speed_m_s:g} m/s"}
    if current_step is not None:
        t_step, i_new = current_step
        cur[t >= t_step] = i_new
        name = f"{kind}_v{speed_m_s:g}_i{current_a:g}_to{i_new:g}"
        meta.update({"current_step_time_s": t_step, "current_after_a": i_new})
    return _run(name, kind, t, x, v, cur, **meta)


def stationary(step_m: float = 6e-3, top_m: float = 48e-3, hold_s: float = 1.2, speed_m_s: float = 0.02,
               current_a: float = 0.0, fs_hz: float = FS_HZ) -> TestRun:
    """Stationary points over the stroke, held for the gas to reach wall temperature (Fig 11a)."""
    segs: list[tuple[float, float]] = [(hold_s, 0.0)]
    points = np.arange(step_m, top_m + 1e-12, step_m)
    for _ in points:
        segs += _move(step_m, speed_m_s, 0.01) + [(hold_s, 0.0)]
    t, x, v = _profile(segs, fs_hz)
    return _run("stationary", "stationary", t, x, v, np.full_like(t, current_a), step_m=step_m, hold_s=hold_s,
                current_a=current_a, points_m=[0.0] + [float(p) for p in points],
                excitation=f"holds every {step_m * 1e3:g} mm, {hold_s:g} s each")


def sinusoid(amplitude_m: float, freq_hz: float, current_a: float, centre_m: float = 0.030, cycles: int = 2,
             fs_hz: float = FS_HZ, kind: str = "sinusoid") -> TestRun:
    """x = centre - a cos(2 pi f t) after a slow move from x = 0 to centre - a (Figs 11b, 12-13)."""
    start = centre_m - amplitude_m
    segs = [(0.05, 0.0)] + (_move(start, 0.02, 0.01) if start > 0 else []) + [(0.2, 0.0)]
    t0, x0, v0 = _profile(segs, fs_hz)
    n = int(round(cycles / freq_hz * fs_hz))
    ts = np.arange(1, n + 1) / fs_hz
    w = 2 * np.pi * freq_hz
    xs = centre_m - amplitude_m * np.cos(w * ts)
    vs = amplitude_m * w * np.sin(w * ts)
    t = np.concatenate([t0, t0[-1] + ts])
    x = np.concatenate([x0, xs + (x0[-1] - start)])  # continuous with the approach move
    v = np.concatenate([v0, vs])
    name = f"{kind}_a{amplitude_m * 1e3:g}mm_f{freq_hz:g}_i{current_a:g}"
    return _run(name, kind, t, x, v, np.full_like(t, current_a), amplitude_m=amplitude_m, freq_hz=freq_hz,
                centre_m=centre_m, cycles=cycles, current_a=current_a,
                excitation=f"sinusoid {amplitude_m * 1e3:g} mm {freq_hz:g} Hz about {centre_m * 1e3:g} mm")


def half_sine(amplitude_m: float = 0.025, freq_hz: float = 3.0, current_a: float = 0.0,
              fs_hz: float = FS_HZ) -> TestRun:
    """x = a sin(2 pi f t) over half a period: compression and return at 2 pi f a peak speed (Fig 14)."""
    pre = int(round(0.05 * fs_hz))
    n = int(round(0.5 / freq_hz * fs_hz))
    post = int(round(0.1 * fs_hz))
    w = 2 * np.pi * freq_hz
    ts = np.arange(n + 1) / fs_hz
    x = np.concatenate([np.zeros(pre), amplitude_m * np.sin(w * ts), np.zeros(post)])
    v = np.concatenate([np.zeros(pre), amplitude_m * w * np.cos(w * ts), np.zeros(post)])
    v[pre + n] = 0.0  # back at rest at the end of the half period
    x[pre + n] = 0.0
    t = np.arange(x.size) / fs_hz
    return _run(f"half_sine_a{amplitude_m * 1e3:g}mm_f{freq_hz:g}_i{current_a:g}", "half_sine", t, x, v,
                np.full_like(t, current_a), amplitude_m=amplitude_m, freq_hz=freq_hz, current_a=current_a,
                excitation=f"half-sine {amplitude_m * 1e3:g} mm {freq_hz:g} Hz")


QS_SPEEDS_M_S = (0.01, 0.03, 0.1, 0.2, 0.4)
QS_CURRENTS_A = (0.0, 0.5, 1.0, 2.0)


def paper_campaign(fs_hz: float = FS_HZ, qs_speeds: tuple[float, ...] = QS_SPEEDS_M_S,
                   qs_currents: tuple[float, ...] = QS_CURRENTS_A) -> list[TestRun]:
    """The campaign of docs/model.md section 3 (about 45 s of rig time at 10 kHz)."""
    runs: list[TestRun] = [stationary(fs_hz=fs_hz)]
    for i in qs_currents:
        for v in qs_speeds:
            runs.append(constant_velocity(v, i, fs_hz=fs_hz))
    for i in (0.5, 1.0):
        runs.append(constant_velocity(0.1, i, stroke_m=0.04, ramp_s=1e-3, kind="step_velocity", fs_hz=fs_hz))
    runs.append(sinusoid(0.025, 0.5, 0.5, fs_hz=fs_hz))
    runs.append(sinusoid(0.010, 0.5, 0.5, fs_hz=fs_hz))
    runs.append(sinusoid(0.025, 1.0, 0.0, fs_hz=fs_hz))
    for i in (0.0, 1.0):
        runs.append(half_sine(0.025, 3.0, i, fs_hz=fs_hz))
    for i_new in (1.0, 2.0):
        # 0.05 s hold + 10 ms ramp + 0.2 s at 0.1 m/s: the step comes at x ~ 20 mm
        runs.append(constant_velocity(0.1, 0.5, stroke_m=0.045, kind="current_step", fs_hz=fs_hz,
                                      current_step=(0.26, i_new)))
    return runs
