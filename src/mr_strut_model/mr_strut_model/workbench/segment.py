"""Segmentation of raw runs into the paper's test kinds by their signals, whatever the layout.

When neither the run's ``kind`` nor its metadata (``meta["test_kind"]``, from a bag's
custom_data) says what a run is, the excitation decides (docs/model.md, the paper's experiments):

* rests: the speed (a 10 ms Savitzky-Golay derivative of the displacement) below
  ``MOVE_SPEED_M_S`` or six times its noise for at least ``MIN_REST_S``; motion events are what
  lies between rests (a velocity reversal is no rest: it lasts an instant);
* ``stationary``: three or more small slow moves (< 15 mm, < 0.1 m/s, one direction each) with
  rests between them, however long the holds (Fig 11a: points over the stroke held until the gas
  is at wall temperature), or a run with no motion at all.  A staircase is one test whose data
  are the pressures at its holds;
* of the other events, one stroke in one direction (a rest-to-rest move): ``current_step`` if the current changes by
  more than 0.1 A while moving, else ``step_velocity`` when the velocity reaches 90 % of its
  plateau within ``STEP_RISE_S`` of reaching 10 % (Fig 10), else ``quasi_steady`` (Figs 7-8);
  both are constant-velocity strokes and the identification uses both alike;
* velocity reversing once with the displacement returning: ``half_sine`` (Fig 14) when the
  motion starts at speed (x = a sin wt starts at its peak velocity), ``sinusoid`` when it starts
  from rest (one period of x = c - a cos wt);
* velocity reversing twice or more: ``sinusoid`` (Figs 11b-13).

A recording with several tests is cut in the middle of the rests between them, but only at a
rest where the pressures have settled (|p_fluid - p_gas| within its noise): the model restarts
at rest with equal chamber pressures, so a cut where a locked plug traps a pressure difference
would start the model in a state it cannot know.  Events between unsettled rests stay in one
piece, whose kind is that of its largest event (by the travel times the peak speed).  Each
piece keeps its samples unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_coeffs

from ..dataset import TEST_KINDS, TestRun, estimate_velocity
from .signals import noise_sigma

MOVE_SPEED_M_S = 2e-3
MIN_REST_S = 0.1   # a stop this long separates events; holds are 0.2 s or longer, reversals an instant
REST_WINDOW_S = 0.05  # ... with the speed over this window
HOLD_SPEED_M_S = 5e-4  # ... below this (or six noise deviations)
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


def rest_intervals(run: TestRun) -> list[tuple[int, int]]:
    """[start, stop) of the rests: at least MIN_REST_S with the speed over a 50 ms window below
    HOLD_SPEED_M_S or six times its noise.  The longer window tells a hold from the slow turn of
    a slow sinusoid, whose 10 ms speed stays as low for as long (0.15 s at 10 mm, 0.5 Hz) while
    the strut keeps moving."""
    need = max(3, int(round(MIN_REST_S / _dt(run))))
    vs = smoothed_velocity(run, REST_WINDOW_S)
    thr = max(HOLD_SPEED_M_S, 6.0 * velocity_noise_m_s(run, REST_WINDOW_S))
    return [(a, b) for a, b in _intervals(np.abs(vs) <= thr) if b - a >= need]


def motion_events(run: TestRun) -> list[Event]:
    """The intervals between rests that move (current changes at rest are not events: a test's
    current is set before it moves); blips shorter than 2 ms or moving less than MIN_LOBE_M are
    noise."""
    dt = _dt(run)
    rests = rest_intervals(run)
    edges = [0] + [e for ab in rests for e in ab] + [run.n]
    x = run.displacement_m
    out = []
    for a, b in zip(edges[0::2], edges[1::2]):
        if b - a < 1:
            continue
        if (b - a) * dt >= 2e-3 and float(np.ptp(x[a:min(b + 1, run.n)])) >= MIN_LOBE_M:
            out.append(Event(a, b))
    return out


def _is_small_move(run: TestRun, ev: Event, vs: np.ndarray) -> bool:
    dx = abs(run.displacement_m[min(ev.stop, run.n - 1)] - run.displacement_m[ev.start])
    sp = float(np.max(np.abs(vs[ev.start:ev.stop])))
    lobes = _lobes(vs[ev.start:ev.stop], _dt(run), move_threshold_m_s(run))
    # a move too slow for any stretch of it to pass as a lobe (a 1 mm step at 5 mm/s, its speed
    # barely over the noise threshold) is still one small slow move
    return dx < 15e-3 and sp < 0.1 and len(lobes) <= 1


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
    # the ramps tried: up to twice the time the smoothed speed takes to reach 90 % of the plateau
    # (at least 30 ms), in steps of one sample of this campaign (at least 0.25 ms, at most 200)
    reach = float(t[c0] - t[a])
    tr_max = max(30e-3, 2.0 * reach)
    step = max(0.25e-3, dt, tr_max / 200.0)
    half = max(0.04, tr_max)
    w = (t > t_int - half) & (t < t_int + half)
    best, best_t = np.inf, float("nan")
    for tr in np.arange(max(0.5e-3, dt), tr_max, step):
        t_on = t_int - tr / 2
        u = np.clip((t[w] - t_on) / tr, 0.0, None)
        model = x0 + k * tr * np.where(u < 1.0, 0.5 * u * u, u - 0.5)
        sse = float(np.sum((x[w] - model) ** 2))
        if sse < best:
            best, best_t = sse, float(tr)
    return best_t


def _groups(run: TestRun, events: list[Event]) -> list[tuple[str | None, int, int]]:
    """Consecutive events grouped: a series of three or more small moves (a staircase) as one
    stationary group, each other event a group of its own."""
    vs = smoothed_velocity(run)
    small = [_is_small_move(run, ev, vs) for ev in events]
    sign = [float(np.sign(np.mean(vs[ev.start:ev.stop]))) for ev in events]
    out: list[tuple[str | None, int, int]] = []
    i = 0
    while i < len(events):
        j = i  # a staircase goes one way: up the stroke (or down it)
        while small[i] and j + 1 < len(events) and small[j + 1] and sign[j + 1] == sign[i]:
            j += 1
        if small[i] and j - i + 1 >= 3:
            out.append(("stationary", events[i].start, events[j].stop))
            i = j + 1
        else:
            out.append((None, events[i].start, events[i].stop))
            i += 1
    return out


def settled(run: TestRun, a: int, b: int) -> bool:
    """Have the pressures settled over the rest [a, b)?  |median(p_fluid - p_gas)| over its second
    half within four noise standard deviations of the difference (or 1 % of the run's dP span),
    and the gas pressure no longer moving: over that half without the rest's last tenth (where
    the next test may already have begun at rest), the means of its first and last quarter within
    four standard errors of their difference (or 1 kPa).  At 0 A the valve equalises the
    chambers in milliseconds; a locked plug keeps a difference; a gas still exchanging heat with
    the wall keeps relaxing over its thermal time constant, and a cut there would start the next
    piece from a gas state the model cannot know (docs/limitations.md)."""
    if run.p_fluid_pa is None or run.p_gas_pa is None:
        return True
    dp = run.p_fluid_pa - run.p_gas_pa
    h = dp[(a + b) // 2:b]
    if h.size < 8:
        return False
    tol = max(4.0 * noise_sigma(h), 0.01 * float(np.ptp(dp)), 2e3)
    if abs(float(np.median(h))) > tol:
        return False
    g = run.p_gas_pa[(a + b) // 2:b - (b - a) // 10]
    q = g.size // 4
    drift = abs(float(np.mean(g[:q])) - float(np.mean(g[-q:])))
    return drift <= max(4.0 * math.sqrt(2.0 / q) * noise_sigma(g), 1e3)


def _weight(run: TestRun, a: int, b: int) -> float:
    vs = smoothed_velocity(run)[a:b]
    return float(np.sum(np.abs(vs)) * _dt(run) * np.max(np.abs(vs))) if vs.size else 0.0


def _rise_share(vs: np.ndarray, a: int, b: int) -> float:
    """Time from the lobe's start [a, b) to 80 % of its peak speed, over the lobe's duration:
    near 0 for x = a sin(wt), which starts at its peak velocity (a step, blurred only by the
    smoothing); about 0.25 for a motion from rest such as one period of x = c - a cos wt."""
    seg = np.abs(vs[a:b])
    if seg.size < 8:
        return 1.0
    return float(np.argmax(seg >= 0.8 * seg.max()) / seg.size)


def _flat_share(vs: np.ndarray, noise_m_s: float = 0.0) -> float:
    """Share of the time above half the peak speed that stays within 3 % of the plateau speed
    (or 2.5 noise standard deviations): ~0.5-1 for a trapezoid (a constant-velocity stroke),
    ~0.2 for a velocity half-sine."""
    sp = np.abs(vs)
    above = sp > 0.5 * sp.max()
    if not above.any():
        return 0.0
    plateau = float(np.median(sp[above]))
    tol = max(0.03 * plateau, 2.5 * noise_m_s)
    return float(np.count_nonzero(np.abs(sp[above] - plateau) < tol) / np.count_nonzero(above))


def classify(run: TestRun) -> tuple[str, dict[str, object]]:
    """(kind, meta) of a run holding one test (perhaps with an approach move), from its signals."""
    events = motion_events(run)
    vs = smoothed_velocity(run)
    cur_med = float(np.median(run.current_a))
    info: dict[str, object] = {"current_a": round(cur_med, 4), "segmented": True}
    if not events:
        info["why"] = "no motion: a hold"
        return "stationary", info
    groups = _groups(run, events)
    weights = [_weight(run, g[1], g[2]) for g in groups]
    stationary = [k for k, g in enumerate(groups) if g[0] == "stationary"]
    main = int(np.argmax(weights))
    if stationary and (main in stationary or sum(weights[k] for k in stationary) >= 0.5 * sum(weights)):
        n_moves = sum(1 for ev in events if any(groups[k][1] <= ev.start < groups[k][2] for k in stationary))
        info["why"] = f"a staircase: {n_moves} small slow moves with holds between them"
        info["holds"] = n_moves + 1
        return "stationary", info
    a, b = groups[main][1], groups[main][2]
    if len(groups) > 1:
        info["preamble_events"] = len(groups) - 1
    dt = _dt(run)
    thr = move_threshold_m_s(run)
    lobe_iv = _lobe_intervals(vs[a:b], dt, thr)
    lobes = [s for _, _, s in lobe_iv]
    if not lobes:  # motion too small to be a test: a hold
        info["why"] = "motion below the noise: a hold"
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
            info["why"] = f"one stroke with the current changing by {cur_range:.2f} A while moving"
            return "current_step", info
        flat = _flat_share(vs[a:b], velocity_noise_m_s(run))
        if flat < 0.2:
            # a smooth rest-to-rest move: a stroke, but with no plateau to read a steady dP from
            info["plateau"] = False
            info["why"] = f"a rest-to-rest move with no constant-velocity plateau (flat share {flat:.2f})"
            return "quasi_steady", info
        rise = ramp_time_s(run, a, b, plateau)
        info["rise_s"] = round(rise, 5)
        if rise <= STEP_RISE_S:
            info["why"] = (f"a constant-velocity stroke at {plateau:.3g} m/s reached within {rise * 1e3:.1f} ms "
                           "(a velocity step)")
            return "step_velocity", info
        plateau_s = float(np.count_nonzero(np.abs(sp - plateau) < 0.05 * plateau)) * dt
        info["plateau_s"] = round(plateau_s, 4)
        info["why"] = (f"a constant-velocity stroke at {plateau:.3g} m/s, ramp {rise * 1e3:.3g} ms, "
                       f"plateau {plateau_s:.3g} s (flat share {flat:.2f})")
        return "quasi_steady", info
    if len(lobes) == 2:
        rise_share = _rise_share(vs[a:b], lobe_iv[0][0], lobe_iv[0][1])
        info["rise_share"] = round(rise_share, 3)
        if rise_share < 0.12:
            info["why"] = (f"out and back, at speed from the start (80 % of the peak after {100 * rise_share:.0f} % "
                           "of the stroke): x = a sin wt")
            return "half_sine", info
    # sinusoid: frequency from the velocity reversals between lobes (half a period apart)
    rev = [a + int(np.argmin(np.abs(vs[a + e0:a + s1]))) + e0 if s1 > e0 else a + e0
           for (_, e0, _), (s1, _, _) in zip(lobe_iv[:-1], lobe_iv[1:])]
    if len(rev) >= 2:
        info["freq_hz"] = round(float(1.0 / (2.0 * np.median(np.diff(run.time_s[rev])))), 4)
        xa = run.displacement_m[rev[0]:b]
        info["amplitude_m"] = round(float(0.5 * np.ptp(xa)), 5)
    elif lobe_iv:
        xa = run.displacement_m[a:b]
        info["amplitude_m"] = round(float(0.5 * np.ptp(xa)), 5)
        info["freq_hz"] = round(float(1.0 / max(run.time_s[min(b, run.n - 1)] - run.time_s[a], 1e-9)), 4)
    info["why"] = f"{len(lobes)} lobes of motion, reversing from rest"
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
    # pieces: runs of groups joined across rests where the pressures have not settled
    pieces: list[list[tuple[str | None, int, int]]] = []
    for g in groups:
        if pieces and not settled(run, pieces[-1][-1][2], g[1]):
            pieces[-1].append(g)
        else:
            pieces.append([g])
    if len(pieces) <= 1:
        kind, info = classify(run)
        run.kind = kind
        run.meta.update(info)
        run.meta["test_kind"] = kind
        return [run]
    # several tests in one recording: cut in the middle of the settled rests between pieces
    cuts = [0]
    for prev, nxt in zip(pieces[:-1], pieces[1:]):
        cuts.append((prev[-1][2] + nxt[0][1]) // 2)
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
