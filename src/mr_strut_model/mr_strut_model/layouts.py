"""The paper's campaign laid out the way another lab might lay it out (ROS-free).

The workbench must not care how a lab lays out its tests.  :func:`draw_layout` draws, from a seed,
a layout of the paper's experiments (docs/model.md, "The paper's experiments"): hold lengths,
staircase step sizes, velocity ramps, test order, sample rate, tests joined into long files or
one test split over several files, and which optional columns are written.  :func:`write_campaign`
simulates a truth model through that layout and writes the documented CSV files (gauge Pa,
compression-positive displacement) with sensor noise, plus ``truth.json`` *beside* the campaign
directory: the truth parameters and, per test, where it lies (file, start and stop time) and what
kind it is.  The workbench never reads ``truth.json``; tests and benches compare against it.

Every test starts and ends at rest.  In a file that joins several tests, each test is followed by
a slow return to full extension at 0 A and a rest, so the strut is back at its initial state
(valve open, pressures equal) before the next; those return strokes are tests in their own right
(slow extension strokes) and are listed in ``truth.json`` too.  Every test is simulated with the
one truth model, whatever its kind: the staircase's holds are isothermal when the truth's gas
exchanges heat with the wall (``gas_heat_transfer``, a time constant shorter than the holds) and
stay at the polytropic pressure when it does not (the truth without hidden effects, as the sim twin).

    python -m mr_strut_model.layouts --seed 3 --out DIR [--hidden minor_loss] [--set NAME=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .excitation import move_segments, velocity_profile
from .io_csv import write_columns
from .params import ParameterSet, load_parameter_set

# What a stroke family is: the classifier may call a constant-velocity stroke with a short ramp a
# velocity step and the other way round; both identify the same parameters (the plateau gives the
# valve, the locked-plug rise gives beta), so a test checks the family, and the ramp it reports.
FAMILY = {"quasi_steady": "stroke", "step_velocity": "stroke", "current_step": "current_step",
          "stationary": "stationary", "sinusoid": "sinusoid", "half_sine": "half_sine"}

NOISE = {"displacement_m": 5e-6, "current_a": 2e-3, "p_fluid_pa": 4e3, "p_gas_pa": 4e3, "force_n": 12.0}
# The paper's parameters moved 2-17 %, as another lab's strut would differ from the paper's.
SHIFT_RANGE = (0.02, 0.17)
SHIFTED = ("mu_pa_s", "tau_y_1a_pa", "beta_pa", "va0_m3", "m_poly", "tau_m_s")
RATES_HZ = (1000.0, 2000.0, 2500.0, 4000.0, 5000.0, 8000.0, 10000.0, 12500.0, 20000.0)


@dataclass
class Ranges:
    """Where the random choices are drawn from (SI units)."""

    hold_s: tuple[float, float] = (0.2, 5.0)
    step_m: tuple[float, float] = (1e-3, 10e-3)
    ramp_s: tuple[float, float] = (1e-3, 50e-3)
    rates_hz: tuple[float, ...] = RATES_HZ
    staircase_top_m: tuple[float, float] = (40e-3, 50e-3)
    max_holds: int = 50


QUICK = Ranges(hold_s=(0.2, 0.8), step_m=(3e-3, 10e-3), rates_hz=(2000.0, 2500.0, 4000.0, 5000.0), max_holds=16)


@dataclass
class Layout:
    """One drawn layout: the settings every file of the campaign is written with."""

    seed: int
    rate_hz: float
    hold_s: float
    step_m: float
    staircase_speed_m_s: float
    staircase_top_m: float
    grouping: str  # "single": a test a file; "joined": several tests a file; "split": some tests over files
    with_velocity: bool
    with_force: bool
    ramps_s: dict[str, float] = field(default_factory=dict)
    order: list[str] = field(default_factory=list)


@dataclass
class _Test:
    name: str
    kind: str
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    i: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)


def _u(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(*lo_hi))


def _logu(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(math.exp(rng.uniform(math.log(lo_hi[0]), math.log(lo_hi[1]))))


def _test(name: str, kind: str, segs: list[tuple[float, float]], fs_hz: float, current: Any,
          x0_m: float = 0.0, **meta: Any) -> _Test:
    t, x, v = velocity_profile(segs, fs_hz, x0_m)
    cur = current(t) if callable(current) else np.full_like(t, float(current))
    return _Test(name, kind, t, x, v, cur, meta=meta)


def draw_layout(seed: int, ranges: Ranges = Ranges()) -> Layout:
    """A layout drawn from ``seed`` (the same seed gives the same layout)."""
    rng = np.random.default_rng(seed)
    top = _u(rng, ranges.staircase_top_m)
    step = _logu(rng, ranges.step_m)
    step = max(step, top / ranges.max_holds)
    return Layout(seed=seed, rate_hz=float(rng.choice(ranges.rates_hz)), hold_s=_logu(rng, ranges.hold_s),
                  step_m=step, staircase_speed_m_s=_u(rng, (0.005, 0.05)), staircase_top_m=top,
                  grouping=str(rng.choice(["single", "joined", "split"])), with_velocity=bool(rng.random() < 0.5),
                  with_force=bool(rng.random() < 0.7))


def paper_tests(lay: Layout, rng: np.random.Generator, ranges: Ranges = Ranges()) -> list[_Test]:
    """The paper's experiments in this layout, in a random order."""
    fs = lay.rate_hz
    tests: list[_Test] = []
    # Fig 11a: the stationary staircase, holds of about lay.hold_s (each within +-20 %)
    segs: list[tuple[float, float]] = [(lay.hold_s, 0.0)]
    n_steps = max(3, int(lay.staircase_top_m / lay.step_m))
    for _ in range(n_steps):
        segs += move_segments(lay.step_m, lay.staircase_speed_m_s, min(0.01, 0.25 * lay.step_m
                                                                      / lay.staircase_speed_m_s))
        segs.append((lay.hold_s * float(rng.uniform(0.8, 1.2)), 0.0))
    tests.append(_test("staircase", "stationary", segs, fs, 0.0, step_m=lay.step_m, hold_s=lay.hold_s,
                       holds=n_steps + 1))
    # Figs 7-8: constant-velocity compressions, each with its own ramp
    for cur in (0.0, 0.5, 1.0, 2.0):
        for speed in (0.01, 0.03, 0.1, 0.2, 0.4):
            ramp = _logu(rng, ranges.ramp_s)
            stroke = min(0.045, max(0.01, speed * 1.0)) * float(rng.uniform(0.8, 1.0))
            name = f"stroke_v{speed:g}_i{cur:g}"
            lay.ramps_s[name] = ramp
            kind = "step_velocity" if ramp <= 4e-3 else "quasi_steady"
            tests.append(_test(name, kind, [(0.05, 0.0)] + move_segments(stroke, speed, ramp) + [(0.1, 0.0)],
                               fs, cur, speed_m_s=speed, current_a=cur, ramp_s=ramp))
    # Fig 10: velocity steps 0 -> 0.1 m/s with the plug locked
    for cur in (0.5, 1.0):
        ramp = float(rng.uniform(0.5e-3, 2e-3))
        name = f"vstep_i{cur:g}"
        lay.ramps_s[name] = ramp
        tests.append(_test(name, "step_velocity", [(0.05, 0.0)] + move_segments(0.04, 0.1, ramp) + [(0.1, 0.0)],
                           fs, cur, speed_m_s=0.1, current_a=cur, ramp_s=ramp))
    # Figs 11b-13: sinusoids about mid-stroke after a slow approach
    for amp, f, cur in ((0.025, 0.5, 0.5), (0.010, 0.5, 0.5), (0.025, 1.0, 0.0)):
        centre = float(rng.uniform(0.027, 0.032))
        cycles = int(rng.integers(1, 4))
        start = centre - amp
        app, xa, va = velocity_profile([(0.05, 0.0)] + move_segments(start, 0.02, 0.01) + [(0.2, 0.0)], fs)
        n = int(round(cycles / f * fs))
        ts = np.arange(1, n + 1) / fs
        w = 2 * math.pi * f
        t = np.concatenate([app, app[-1] + ts, app[-1] + ts[-1] + np.arange(1, int(0.1 * fs) + 1) / fs])
        x = np.concatenate([xa, xa[-1] + amp * (1 - np.cos(w * ts)), np.full(int(0.1 * fs), xa[-1])])
        v = np.concatenate([va, amp * w * np.sin(w * ts), np.zeros(int(0.1 * fs))])
        tests.append(_Test(f"sine_a{amp * 1e3:g}mm_f{f:g}_i{cur:g}", "sinusoid", t, x, v, np.full_like(t, cur),
                           meta={"amplitude_m": amp, "freq_hz": f, "cycles": cycles}))
    # Fig 14: half-sines x = a sin(2 pi f t) over half a period
    for cur in (0.0, 1.0):
        amp, f = float(rng.uniform(0.02, 0.025)), float(rng.uniform(2.5, 3.5))
        pre, post, n = int(0.05 * fs), int(0.1 * fs), int(round(0.5 / f * fs))
        w = 2 * math.pi * f
        ts = np.arange(n + 1) / fs
        x = np.concatenate([np.zeros(pre), amp * np.sin(w * ts), np.zeros(post)])
        v = np.concatenate([np.zeros(pre), amp * w * np.cos(w * ts), np.zeros(post)])
        x[pre + n], v[pre + n] = 0.0, 0.0
        t = np.arange(x.size) / fs
        tests.append(_Test(f"halfsine_i{cur:g}", "half_sine", t, x, v, np.full_like(t, cur),
                           meta={"amplitude_m": amp, "freq_hz": f}))
    # Fig 15: current steps at 0.1 m/s
    for i_new in (1.0, 2.0):
        ramp = _logu(rng, ranges.ramp_s)
        t_step = 0.05 + ramp + float(rng.uniform(0.12, 0.2))
        tests.append(_test(f"istep_to{i_new:g}", "current_step", [(0.05, 0.0)] + move_segments(0.045, 0.1, ramp)
                           + [(0.1, 0.0)], fs, lambda t, t_step=t_step, i_new=i_new: np.where(t >= t_step, i_new, 0.5),
                           speed_m_s=0.1, current_a=0.5, current_after_a=i_new))
    order = rng.permutation(len(tests))
    lay.order = [tests[k].name for k in order]
    return [tests[k] for k in order]


def _return_tail(test: _Test, fs: float, rng: np.random.Generator) -> _Test | None:
    """The current off and a rest (the chambers settle through the open valve), then a slow return
    from where the test ended to full extension at 0 A and a rest; only the rest when the test
    ended there (listed as no test of its own)."""
    x_end = float(test.x[-1])
    if x_end < 0.5e-3:
        n = int(float(rng.uniform(0.3, 0.8)) * fs)
        z = np.zeros(n)
        return _Test(f"{test.name}_rest", "rest", np.arange(n) / fs, np.full(n, x_end), z, z.copy())
    speed = float(rng.uniform(0.01, 0.05))
    # the current off first, so the valve opens and the chambers settle, then back and rest
    segs = [(float(rng.uniform(0.2, 0.5)), 0.0)] + move_segments(-x_end, speed, 0.01) + [
        (float(rng.uniform(0.5, 1.0)), 0.0)]
    tail = _test(f"{test.name}_return", "quasi_steady", segs, fs, 0.0, x0_m=x_end, speed_m_s=-speed)
    tail.x[-int(0.3 * fs):] = 0.0  # exactly back at full extension (float round-off of the integral)
    return tail


def _simulate(truth: ParameterSet, test: _Test, max_step_s: float) -> dict[str, np.ndarray]:
    from .strut import StrutModel

    pr = StrutModel(truth, max_step_s=max_step_s).simulate(test.t, test.x, test.v, test.i)
    return {"p_fluid_pa": pr.p_fluid_pa, "p_gas_pa": pr.p_gas_pa, "force_n": pr.force_n}


def shifted_truth(seed: int, hidden: Sequence[str] = (), overrides: dict[str, float] | None = None) -> ParameterSet:
    """The paper's identified set, each of SHIFTED moved 2-17 % up or down (seeded), hidden effects on."""
    rng = np.random.default_rng(10_000 + seed)
    ps = load_parameter_set("identified").with_effects(list(hidden))
    for k in SHIFTED:
        f = 1.0 + float(rng.choice([-1.0, 1.0])) * _u(rng, SHIFT_RANGE)
        ps.set(k, ps[k] * f)
    for k, v in (overrides or {}).items():
        ps.set(k, float(v))
    return ps


def write_campaign(out: Path, seed: int, hidden: Sequence[str] = (), overrides: dict[str, float] | None = None,
                   ranges: Ranges = Ranges(), layout: Layout | None = None, truth: ParameterSet | None = None,
                   max_step_s: float = 25e-6) -> dict[str, Any]:
    """Write the campaign's CSV files under ``out/csv`` and ``out/truth.json``; returns that JSON.

    ``out`` must not exist (nothing is written over).  ``overrides``: truth parameter values (the
    hidden effects' strengths, or baseline values)."""
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out}: exists; the generator writes only new directories")
    lay = layout or draw_layout(seed, ranges)
    rng = np.random.default_rng(seed + 1)
    truth = truth or shifted_truth(seed, hidden, overrides)
    noise_rng = np.random.default_rng(seed + 2)
    tests = paper_tests(lay, rng, ranges)
    fs = lay.rate_hz
    # sequences: lists of tests simulated back to back in one time base
    seqs: list[list[_Test]] = []
    if lay.grouping == "joined":
        # the staircase keeps a file of its own; the others are recorded back to back, one
        # simulation a file, so the strut's state carries from test to test
        others = [t for t in tests if t.kind != "stationary"]
        k = 0
        while k < len(others):
            size = int(rng.integers(2, 7))
            seqs.append(others[k:k + size])
            k += size
        seqs.insert(int(rng.integers(0, len(seqs) + 1)), [t for t in tests if t.kind == "stationary"])
    else:
        seqs = [[t] for t in tests]
    files: list[tuple[str, dict[str, np.ndarray]]] = []
    records: list[dict[str, Any]] = []
    t_file0 = 0.0
    for si, seq in enumerate(seqs):
        parts: list[_Test] = []
        for j, test in enumerate(seq):
            parts.append(test)
            if len(seq) > 1 and j < len(seq) - 1:
                tail = _return_tail(test, fs, rng)
                if tail is not None:
                    parts.append(tail)
        cols: dict[str, list[np.ndarray]] = {c: [] for c in ("time_s", "displacement_m", "velocity_m_s",
                                                             "current_a", "p_fluid_pa", "p_gas_pa", "force_n")}
        t0 = t_file0
        for part in parts:
            tt = t0 + part.t
            if part.kind != "rest":
                records.append({"test": part.name, "kind": part.kind, "family": FAMILY[part.kind],
                                "start_s": float(tt[0]), "stop_s": float(tt[-1]), "meta": part.meta})
            cols["time_s"].append(tt)
            cols["displacement_m"].append(part.x)
            cols["velocity_m_s"].append(part.v)
            cols["current_a"].append(part.i)
            t0 = float(tt[-1]) + 1.0 / fs
        data = {c: np.concatenate(v) for c, v in cols.items() if v}
        whole = _Test(f"seq{si}", parts[0].kind, data["time_s"] - data["time_s"][0], data["displacement_m"],
                      data["velocity_m_s"], data["current_a"])
        data.update(_simulate(truth, whole, max_step_s))
        t_file0 = t0 + float(rng.uniform(5.0, 50.0))  # the next sequence later on the rig's clock
        if lay.grouping == "split" and si % 3 == 0 and data["time_s"].size > 2000:
            # this test over two or three files, cut anywhere (mid-motion too), time continuous
            n = data["time_s"].size
            cuts = sorted(int(c) for c in rng.integers(n // 5, 4 * n // 5, size=int(rng.integers(1, 3))))
            edges = [0, *cuts, n]
            for a, b in zip(edges[:-1], edges[1:]):
                if b > a:
                    files.append((f"seq{si}", {c: v[a:b] for c, v in data.items()}))
        else:
            files.append((f"seq{si}", data))
    csv_dir = out / "csv"
    csv_dir.mkdir(parents=True)
    names = noise_rng.permutation(len(files))
    for k, (_tag, data) in enumerate(files):
        cols_out: dict[str, np.ndarray] = {"time_s": data["time_s"]}
        for c in ("displacement_m", "current_a", "p_fluid_pa", "p_gas_pa"):
            cols_out[c] = data[c] + noise_rng.normal(0.0, NOISE[c], data[c].size)
        if lay.with_force:
            cols_out["force_n"] = data["force_n"] + noise_rng.normal(0.0, NOISE["force_n"], data["force_n"].size)
        if lay.with_velocity:
            cols_out["velocity_m_s"] = data["velocity_m_s"]
        write_columns(csv_dir / f"file_{int(names[k]):03d}.csv", cols_out)
    info = {"layout": asdict(lay), "truth": {"effects": list(truth.effects), "values": dict(truth.values)},
            "noise": NOISE, "tests": records, "files": len(files)}
    (out / "truth.json").write_text(json.dumps(info, indent=1, default=float) + "\n")
    return info


def recognition(runs: Sequence[Any], info: dict[str, Any]) -> list[dict[str, Any]]:
    """Per truth test, the kinds of the workbench's runs that overlap it in time (by the largest
    overlap): ``[{"test", "kind", "family", "got", "got_family", "runs"}]``.  ``runs``: segmented
    :class:`~mr_strut_model.dataset.TestRun` objects (their ``time_s`` is the files' clock)."""
    spans = [(r, float(r.time_s[0]), float(r.time_s[-1])) for r in runs]
    out = []
    for rec in info["tests"]:
        a, b = rec["start_s"], rec["stop_s"]
        best, best_ov = None, 0.0
        over = []
        for r, ra, rb in spans:
            ov = min(b, rb) - max(a, ra)
            if ov > 0:
                over.append(r.name)
                if ov > best_ov:
                    best, best_ov = r, ov
        got = best.kind if best is not None else None
        out.append({"test": rec["test"], "kind": rec["kind"], "family": rec["family"], "got": got,
                    "got_family": FAMILY.get(got or "", None), "runs": over})
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--out", required=True, help="new directory: csv/ and truth.json are written there")
    ap.add_argument("--hidden", default="", help="effects in the truth, comma-separated")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="truth parameter (SI)")
    ap.add_argument("--quick", action="store_true", help="short holds and few steps (the tests' layouts)")
    a = ap.parse_args(argv)
    over: dict[str, float] = {}
    for item in a.set:
        k, sep, v = item.partition("=")
        try:
            over[k] = float(v)
        except ValueError:
            sep = ""
        if not sep:
            print(f"error: --set {item}: expected NAME=VALUE with a number", file=sys.stderr)
            return 2
    hidden = [h for h in a.hidden.split(",") if h]
    try:
        info = write_campaign(Path(a.out), a.seed, hidden, over, QUICK if a.quick else Ranges())
    except (FileExistsError, KeyError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    lay = info["layout"]
    print(f"{a.out}: {info['files']} files, {len(info['tests'])} tests, {lay['rate_hz']:g} Hz, "
          f"{lay['grouping']}, holds {lay['hold_s']:.2f} s, steps {lay['step_m'] * 1e3:.1f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
