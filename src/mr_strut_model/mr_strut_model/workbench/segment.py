"""Segmentation of raw runs into the paper's test kinds by their signals (physics.md section 3).

When neither the run's ``kind`` nor its metadata (``meta["test_kind"]``, from a bag's
custom_data) says what a run is, the excitation decides:

* motion events: samples where the speed (a 10 ms Savitzky-Golay derivative of the displacement)
  exceeds ``MOVE_SPEED_M_S`` or six times its noise (estimated from the displacement), merged
  across pauses shorter than ``MERGE_GAP_S``; current changes at rest are not events;
* ``stationary``: three or more small slow moves in one direction (< 15 mm, < 0.1 m/s) separated
  by holds of at least ``MIN_HOLD_S`` (Fig 11a: points over the stroke held until the gas is at
  wall temperature), or a run with no motion at all;
* one stroke in one direction: ``current_step`` if the current changes by more than 0.1 A while moving,
  else ``step_velocity`` when the velocity reaches 90 % of its plateau within ``STEP_RISE_S``
  of reaching 10 % (Fig 10), else ``quasi_steady`` (Figs 7-8);
* velocity reversing once and the displacement returning: ``half_sine`` (Fig 14);
* velocity reversing twice or more: ``sinusoid`` (Figs 11b-13).

A recording with several tests is cut in the middle of the rests between them (one stationary
series stays whole).  Each piece keeps its samples unchanged; the model restarts at rest at
the piece's first displacement, so cuts are only made at rests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_coeffs

from ..dataset import TEST_KINDS, TestRun, estimate_velocity

MOVE_SPEED_M_S = 2e-3
MERGE_GAP_S = 0.3
MIN_HOLD_S = 0.5
STEP_RISE_S = 4e-3
SMOOTH_S = 10e-3
MIN_LOBE_M = 0.3e-3
CURRENT_CHANGE_A = 0.1


_VS_CACHE: dict[tuple[int, float], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


@dataclass
class Event:
    start: int
    stop: int  # exclusive

    def __len__(self) -> int:
        return self.stop - self.start


def _smooth(a: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or a.size < n:
        return a.copy()
    k = np.ones(n) / n
    pad = n // 2
    ap = np.concatenate([np.full(pad, a[0]), a, np.full(n - 1 - pad, a[-1])])
    return np.convolve(ap, k, mode="valid")


def _intervals(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of the True runs of a boolean array."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts = np.nonzero(d == 1)[0]
    stops = np.nonzero(d == -1)[0]
    return list(zip(starts.tolist(), stops.tolist()))


def _dt(run: TestRun) -> float:
    return float(np.median(np.diff(run.time_s))) if run.n > 1 else 1e-4


def smoothed_velocity(run: TestRun, window_s: float = SMOOTH_S) -> np.ndarray:
    """Velocity [m/s] from the displacement by a Savitzky-Golay derivative (default 10 ms window).

    A measured LVDT signal carries noise and quantisation; the velocity channel of a run may be
    a 2 ms estimate or missing, so classification always differentiates the displacement itself.
    """
    key = (id(run.displacement_m), window_s)
    hit = _VS_CACHE.get(key)
    if hit is not None and hit[0] is run.displacement_m and hit[1] is run.time_s:
        return hit[2]
    vs = estimate_velocity(run.time_s, run.displacement_m, window_s=window_s)
    if len(_VS_CACHE) > 512:
        _VS_CACHE.clear()
    _VS_CACHE[key] = (run.displacement_m, run.time_s, vs)
    return vs


def displacement_noise_m(run: TestRun) -> float:
    """Robust standard deviation of the displacement noise [m]: MAD of second differences / sqrt(6)."""
    if run.n < 5:
        return 0.0
    d2 = np.diff(run.displacement_m, 2)
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def velocity_noise_m_s(run: TestRun, window_s: float = SMOOTH_S) -> float:
    """Standard deviation [m/s] that the displacement noise leaves in :func:`smoothed_velocity`."""
    dt = _dt(run)
    win = max(5, int(round(window_s / dt)) | 1)
    if win >= run.n:
        return 0.0
    c = savgol_coeffs(win, 3, deriv=1, delta=dt)
    return displacement_noise_m(run) * float(np.linalg.norm(c))


def move_threshold_m_s(run: TestRun) -> float:
    """Speed above which a run is moving: MOVE_SPEED_M_S or six noise standard deviations."""
    return max(MOVE_SPEED_M_S, 6.0 * velocity_noise_m_s(run))


def motion_events(run: TestRun) -> list[Event]:
    """Intervals of motion, merged across pauses < MERGE_GAP_S (current changes at rest are not
    events: a test's current is set before it moves)."""
    dt = _dt(run)
    vs = smoothed_velocity(run)
    ivs = _intervals(np.abs(vs) > move_threshold_m_s(run))
    merged: list[list[int]] = []
    gap = int(round(MERGE_GAP_S / dt))
    for a, b in ivs:
        if merged and a - merged[-1][1] < gap:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    # drop blips: shorter than 2 ms, or moving less than MIN_LOBE_M (noise)
    x = run.displacement_m
    return [Event(a, b) for a, b in merged
            if (b - a) * dt >= 2e-3 and float(np.ptp(x[a:min(b + 1, run.n)])) >= MIN_LOBE_M]


def _is_small_move(run: TestRun, ev: Event, vs: np.ndarray) -> bool:
    dx = abs(run.displacement_m[min(ev.stop, run.n - 1)] - run.displacement_m[ev.start])
    sp = float(np.max(np.abs(vs[ev.start:ev.stop])))
    lobes = _lobes(vs[ev.start:ev.stop], _dt(run), move_threshold_m_s(run))
    return dx < 15e-3 and sp < 0.1 and len(lobes) == 1


def _lobe_intervals(vs: np.ndarray, dt: float, floor_m_s: float = MOVE_SPEED_M_S) -> list[tuple[int, int, int]]:
    """(start, stop, sign) of the successive motion lobes: |v| above max(floor, 5 % of the peak)
    and moving at least MIN_LOBE_M; consecutive lobes of one sign are merged."""
    if vs.size == 0:
        return []
    thr = max(floor_m_s, 0.05 * float(np.max(np.abs(vs))))
    out: list[tuple[int, int, int]] = []
    for a, b in _intervals(np.abs(vs) > thr):
        if abs(float(np.sum(vs[a:b])) * dt) < MIN_LOBE_M:
            continue
        s = int(np.sign(np.mean(vs[a:b])))
        if out and out[-1][2] == s:
            out[-1] = (out[-1][0], b, s)
        else:
            out.append((a, b, s))
    return out


def _lobes(vs: np.ndarray, dt: float = 1e-4, floor_m_s: float = MOVE_SPEED_M_S) -> list[int]:
    return [s for _, _, s in _lobe_intervals(vs, dt, floor_m_s)]


def ramp_time_s(run: TestRun, a: int, b: int, speed: float) -> float:
    """Duration [s] of the velocity ramp at the start of a stroke, from the displacement.

    The plateau line x = x1 + v (t - t1) meets the rest position x0 at t_int = t_on + T / 2 for a
    linear ramp of duration T; T is found by a grid search on the displacement around t_int,
    which is robust to the noise a differentiated LVDT signal would amplify.
    """
    t, x = run.time_s, run.displacement_m
    dt = _dt(run)
    vs = smoothed_velocity(run)
    sp = np.abs(vs)
    core = np.nonzero(sp[a:b] > 0.9 * abs(speed))[0]
    if core.size < 10:
        return float("nan")
    c0, c1 = a + int(core[0]), a + int(core[-1])
    mid = slice(c0 + (c1 - c0) // 4, c0 + (c1 - c0) // 2 + 1)
    k, x1 = np.polyfit(t[mid] - t[mid][0], x[mid], 1)
    pre = slice(max(0, a - int(0.05 / dt)), max(1, a - int(0.01 / dt)))
    x0 = float(np.median(x[pre])) if pre.stop > pre.start else float(x[0])
    t_int = float(t[mid][0] + (x0 - x1) / k)
    w = (t > t_int - 0.04) & (t < t_int + 0.04)
    best, best_t = np.inf, float("nan")
    for tr in np.arange(0.5e-3, 30e-3, 0.25e-3):
        t_on = t_int - tr / 2
        u = np.clip((t[w] - t_on) / tr, 0.0, None)
        model = x0 + k * tr * np.where(u < 1.0, 0.5 * u * u, u - 0.5)
        sse = float(np.sum((x[w] - model) ** 2))
        if sse < best:
            best, best_t = sse, float(tr)
    return best_t


def _groups(run: TestRun, events: list[Event]) -> list[tuple[str | None, int, int]]:
    """Consecutive events grouped: stationary series as one group, others one per event."""
    dt = _dt(run)
    vs = smoothed_velocity(run)
    hold = int(round(MIN_HOLD_S / dt))
    out: list[tuple[str | None, int, int]] = []
    i = 0
    while i < len(events):
        j = i
        if _is_small_move(run, events[i], vs):
            sign = np.sign(np.mean(vs[events[i].start:events[i].stop]))
            while (j + 1 < len(events) and _is_small_move(run, events[j + 1], vs)
                   and events[j + 1].start - events[j].stop >= hold
                   and np.sign(np.mean(vs[events[j + 1].start:events[j + 1].stop])) == sign):
                j += 1
        if j - i + 1 >= 3:
            out.append(("stationary", events[i].start, events[j].stop))
        else:
            j = i
            out.append((None, events[i].start, events[i].stop))
        i = j + 1
    return out


def classify(run: TestRun) -> tuple[str, dict[str, object]]:
    """(kind, meta) of a run holding one test, from its signals alone."""
    events = motion_events(run)
    vs = smoothed_velocity(run)
    cur_med = float(np.median(run.current_a))
    info: dict[str, object] = {"current_a": round(cur_med, 4), "segmented": True}
    if not events:
        return "stationary", info
    groups = _groups(run, events)
    if any(g[0] == "stationary" for g in groups):
        return "stationary", info
    a, b = events[0].start, events[-1].stop
    dt = _dt(run)
    thr = move_threshold_m_s(run)
    lobe_iv = _lobe_intervals(vs[a:b], dt, thr)
    lobes = [s for _, _, s in lobe_iv]
    if not lobes:  # motion too small to be a test: a hold
        return "stationary", info
    moving = np.abs(vs[a:b]) > thr
    cur_s = _smooth(run.current_a[a:b], max(1, int(round(SMOOTH_S / dt))))[moving]
    cur_range = float(np.ptp(cur_s)) if cur_s.size else 0.0
    if len(lobes) <= 1:
        sp = np.abs(vs[a:b])
        plateau = float(np.median(sp[sp > 0.5 * sp.max()])) if sp.size else 0.0
        info["speed_m_s"] = round(plateau * lobes[0], 5)  # signed: negative for an extension stroke
        if cur_range > CURRENT_CHANGE_A:
            c = run.current_a[a:b][moving]
            info["current_a"] = round(float(np.median(c[: max(1, c.size // 10)])), 4)
            info["current_after_a"] = round(float(np.median(c[-max(1, c.size // 10):])), 4)
            return "current_step", info
        rise = ramp_time_s(run, a, b, plateau)
        info["rise_s"] = round(rise, 5)
        return ("step_velocity" if rise <= STEP_RISE_S else "quasi_steady"), info
    if len(lobes) == 2:
        return "half_sine", info
    # sinusoid: frequency from the velocity reversals between lobes (half a period apart)
    rev = [a + int(np.argmin(np.abs(vs[a + e0:a + s1]))) + e0 if s1 > e0 else a + e0
           for (_, e0, _), (s1, _, _) in zip(lobe_iv[:-1], lobe_iv[1:])]
    if len(rev) >= 2:
        info["freq_hz"] = round(float(1.0 / (2.0 * np.median(np.diff(run.time_s[rev])))), 4)
        xa = run.displacement_m[rev[0]:b]
        info["amplitude_m"] = round(float(0.5 * np.ptp(xa)), 5)
    return "sinusoid", info


def segment_run(run: TestRun) -> list[TestRun]:
    """The run as one or more runs with ``kind`` set (metadata first, else the signals)."""
    if run.kind in TEST_KINDS:
        return [run]
    k = run.meta.get("test_kind")
    if isinstance(k, str) and k in TEST_KINDS:
        run.kind = k
        return [run]
    events = motion_events(run)
    groups = _groups(run, events) if events else []
    if len(groups) <= 1:
        kind, info = classify(run)
        run.kind = kind
        run.meta.update(info)
        run.meta["test_kind"] = kind
        return [run]
    # several tests in one recording: cut in the middle of the rests between groups
    cuts = [0]
    for (_, _, stop), (_, start, _) in zip(groups[:-1], groups[1:]):
        cuts.append((stop + start) // 2)
    cuts.append(run.n)
    out: list[TestRun] = []
    for i, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
        piece = run.slice(a, b, name=f"{run.name}#{i + 1}")
        piece.time_s = piece.time_s.copy()
        kind, info = classify(piece)
        piece.kind = kind
        piece.meta.update(info)
        piece.meta.update({"test_kind": kind, "parent": run.name, "start_s": float(run.time_s[a])})
        out.append(piece)
    return out
