"""Loading a campaign: bags, CSV files and directories of runs (docs/formats.md).

``load_campaign(paths)`` accepts any mix of

* CSV files (``io_csv.read_run``: required ``time_s,displacement_m,current_a,p_fluid_pa,p_gas_pa``,
  optional ``force_n,current_cmd_a,velocity_m_s``; gauge Pa),
* rosbag2 bags (a bag directory with ``metadata.yaml``, or a single ``.mcap`` / ``.db3`` file),
  read through :mod:`mr_strut_model.bagio`: the ``daq/frames`` blocks (labels
  ``frames.DAQ_CHANNELS``) become one run, the bag's custom_data gives the test kind and settings;
  a bag without ``daq/frames`` is read from its standard topics (``joint_states``,
  ``pressure/fluid``, ``pressure/gas``, ``current/command``: :mod:`.standard_topics`),
* directories, searched recursively for bags and CSV files (sorted by path).

Every run is checked (finite samples, increasing time, pressures in Pa not bar/MPa, the channels
the workbench needs), then :func:`segment.segment_run` gives it a test kind.  Unusable input
raises :class:`WorkbenchError` (or ``DataError`` / ``BagError`` from the readers) with one line
naming the file and the problem; the CLI turns these into exit status 2.
"""

from __future__ import annotations

import ast
import json
import os
from collections.abc import Iterable, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from .. import outputs
from ..dataset import TEST_KINDS, TestRun, estimate_velocity
from ..displacement import denoise
from ..io_csv import MIN_PLAUSIBLE_PEAK_PA, DataError, check_current_units, check_time_units, read_run
from ..params import ParameterSet, load_parameter_set
from ..strut import outside_stroke, stroke_hint
from . import standard_topics
from .segment import segment_run

BAG_SUFFIXES = (".mcap", ".db3")
# An MR valve's coil takes a few amperes (the paper's rig: 2.39 A at most, Table 1): a current
# channel above this is in mA.  A charged strut's gas pressure alone holds it at kN (the rig:
# 0.75 MPa gauge on 8 cm^2, 600 N at full extension): a force channel that never reaches this is
# in kN (or a load cell that is not there).
MIN_PLAUSIBLE_FORCE_N = 50.0
# The workbench's filters need a run this long (twice the 5 ms current smoothing of metrics.py).
MIN_RUN_S = 0.01
# No transducer of a strut reads 1 GPa (the rig's: 21 MPa): a channel beyond it is not pressure in Pa.
MAX_PLAUSIBLE_PRESSURE_PA = 1.0e9
# Eq 6: the valve drop P2 - P1 (p_fluid - p_gas) drives the flow from chamber 2 to chamber 1 as
# the strut compresses, and chamber 2's compressibility raises P2 while the plug holds: the drop
# rises and falls with the velocity (the valve dissipates, it never returns power).  Every
# recorded test shows a correlation of +0.35 (a current step at 2 A) to +1; noise alone gives
# about 0 +- 1/sqrt(n).  Below -SWAPPED_CORRELATION the two pressure columns are swapped.
SWAPPED_CORRELATION = 0.2
# the strut at rest at full extension: both chambers hold the gas charge pa0 (physics: initial
# state x = 0, both chambers at Pa0); |v| and x below these count as that rest
REST_SPEED_M_S = 1e-3
REST_EXTENSION_M = 1e-3


class WorkbenchError(ValueError):
    """Unusable workbench input; one line naming the file and the problem."""


def _is_bag_dir(p: Path) -> bool:
    return p.is_dir() and (p / "metadata.yaml").is_file()


def _find(path: Path) -> list[Path]:
    """Run sources under a path: bag dirs, bag files, CSV files."""
    if not path.exists():
        os.stat(path)  # a symlink loop or no permission: the OSError says which
        raise WorkbenchError(f"{path}: no such file or directory")
    odd = outputs.not_regular(path)
    if odd is not None:  # a device is read for ever, a FIFO waited on
        raise WorkbenchError(f"{path}: is {odd}; a run is a regular file or a bag directory")
    if path.is_file():
        return [path]
    if _is_bag_dir(path):
        return [path]
    found: list[Path] = []
    for child in sorted(path.iterdir()):
        if child.name.startswith("."):
            continue
        if child.is_dir():
            found.extend(_find(child))
        elif child.suffix.lower() == ".csv" or child.suffix.lower() in BAG_SUFFIXES:
            # files of a bag directory are found through the directory, not one by one
            odd = outputs.not_regular(child)
            if odd is not None:
                raise WorkbenchError(f"{child}: is {odd}; a run is a regular file or a bag directory")
            found.append(child)
    return found


@lru_cache(maxsize=1)
def _rig_areas_m2() -> tuple[float, float]:
    """(a2i, a1o) [m^2] of the reference rig (config/rig.yaml, never refitted)."""
    ps = load_parameter_set("identified")
    return float(ps["a2i_m2"]), float(ps["a1o_m2"])


def check_run(run: TestRun, where: str) -> None:
    """Refuse a run the workbench cannot use (one-line WorkbenchError naming ``where``)."""
    if run.n < 10:
        raise WorkbenchError(f"{where}: only {run.n} samples; a run needs at least 10")
    if run.time_s[-1] - run.time_s[0] < MIN_RUN_S:
        raise WorkbenchError(f"{where}: only {1e3 * (run.time_s[-1] - run.time_s[0]):.3g} ms of data; a run needs "
                             f"at least {1e3 * MIN_RUN_S:g} ms (the workbench's filters span 5 ms)")
    for name in ("time_s", "displacement_m", "velocity_m_s", "current_a", "p_fluid_pa", "p_gas_pa", "force_n",
                 "current_cmd_a"):
        a = getattr(run, name)
        if a is None:
            if name in ("p_fluid_pa", "p_gas_pa"):
                raise WorkbenchError(f"{where}: no {name} channel (measured pressures are required)")
            continue
        if a.shape != run.time_s.shape:
            raise WorkbenchError(f"{where}: {name} has {a.size} samples, time_s has {run.n}")
        bad = np.nonzero(~np.isfinite(a))[0]
        if bad.size:
            raise WorkbenchError(f"{where}: {name} sample {int(bad[0]) + 1} is not finite ({a[bad[0]]})")
    dt = np.diff(run.time_s)
    bad = np.nonzero(dt <= 0)[0]
    if bad.size:
        i = int(bad[0])
        raise WorkbenchError(f"{where}: time_s does not increase at sample {i + 2} "
                             f"({run.time_s[i]:.9g} -> {run.time_s[i + 1]:.9g})")
    for name in ("p_fluid_pa", "p_gas_pa"):
        peak = float(np.max(np.abs(getattr(run, name))))
        if peak < MIN_PLAUSIBLE_PEAK_PA:
            unit = "MPa" if peak < 30 else "bar"
            raise WorkbenchError(f"{where}: {name} peaks at {peak:g}: looks like {unit}, expected gauge Pa")
    if np.max(np.abs(run.displacement_m)) > 1.0:
        raise WorkbenchError(f"{where}: displacement_m reaches {np.max(np.abs(run.displacement_m)):g}: "
                             "looks like mm, expected m")
    for name in ("p_fluid_pa", "p_gas_pa"):
        peak = float(np.max(np.abs(getattr(run, name))))
        if peak > MAX_PLAUSIBLE_PRESSURE_PA:
            raise WorkbenchError(f"{where}: {name} reaches {peak:g} Pa: no strut transducer reads that, "
                                 "expected gauge Pa")
    check_time_units(where, run.time_s)
    check_current_units(where, run.current_a)
    if run.force_n is not None:
        f_peak = float(np.max(np.abs(run.force_n)))
        if f_peak < MIN_PLAUSIBLE_FORCE_N:
            raise WorkbenchError(f"{where}: force_n peaks at {f_peak:g}: looks like kN, expected N "
                                 "(no load cell: leave the column out)")
        # Eq 1 from the measured pressures, F1 = (P2 - P1) a2i + P1 a1o (gauge): a load cell that
        # reads it with the opposite sign (slope of F on F1 below -1/2; friction, inertia or an
        # area error cannot turn +1 into that) is tension-positive.  Fast extension can make
        # both negative, so the sign of F alone would not do.
        a2i, a1o = _rig_areas_m2()
        f1 = (run.p_fluid_pa - run.p_gas_pa) * a2i + run.p_gas_pa * a1o
        den = float(f1 @ f1)
        if den > 0.0 and float(run.force_n @ f1) < -0.5 * den:
            raise WorkbenchError(f"{where}: force_n has the opposite sign of Eq 1's force from the measured "
                                 "pressures: expected compression-positive (flip its sign)")
    x_lo, x_hi = float(np.min(run.displacement_m)), float(np.max(run.displacement_m))
    if x_lo < -1e-3 and x_hi < 0.2 * -x_lo:
        # a stroke that goes (but for noise or an offset) only below full extension is an
        # extension-positive sensor: fed as is, the model would expand the strut while it is compressed
        raise WorkbenchError(f"{where}: displacement_m is never positive beyond {x_hi:.3g} m but reaches {x_lo:.4g} m: "
                             "expected compression-positive from full extension (flip its sign)")
    if run.kind is not None and run.kind not in TEST_KINDS:
        raise WorkbenchError(f"{where}: test kind '{run.kind}' is not one of {', '.join(TEST_KINDS)}")
    r = swapped_correlation(run)
    if r is not None and r < -SWAPPED_CORRELATION:
        raise WorkbenchError(f"{where}: p_fluid_pa and p_gas_pa look swapped: the valve drop p_fluid - p_gas falls "
                             f"as the strut compresses (correlation {r:+.2f} with velocity_m_s; chamber 2, the fluid "
                             "side, is the one the valve drop raises in compression): swap the two columns")


def swapped_correlation(run: TestRun) -> float | None:
    """The correlation of the valve drop p_fluid - p_gas with the velocity (Eq 6: positive; the
    columns swapped: negative), None when either does not vary."""
    if run.p_fluid_pa is None or run.p_gas_pa is None or run.velocity_m_s is None or run.n < 3:
        return None
    dp = run.p_fluid_pa - run.p_gas_pa
    v = run.velocity_m_s
    dp_c, v_c = dp - dp.mean(), v - v.mean()
    den = float(np.sqrt((dp_c @ dp_c) * (v_c @ v_c)))
    return float(dp_c @ v_c) / den if den > 0.0 and np.isfinite(den) else None


def absolute_pressure_notes(runs: Sequence[TestRun], ps: ParameterSet) -> list[str]:
    """A note when runs that begin at rest at full extension, where both chambers hold the gas
    charge ``pa0_gauge_pa``, read about one atmosphere more on both channels: absolute pressures
    logged as gauge.  (A note, not a refusal: the model's charge may be another strut's.)"""
    pa0, atm = float(ps["pa0_gauge_pa"]), float(ps["p_atm_pa"])
    hits: list[tuple[str, float, float]] = []
    for r in runs:
        if r.p_fluid_pa is None or r.p_gas_pa is None or r.velocity_m_s is None or r.n < 10:
            continue
        moving = (np.abs(r.velocity_m_s) > REST_SPEED_M_S) | (np.abs(r.displacement_m) > REST_EXTENSION_M)
        k = int(np.argmax(moving)) if moving.any() else r.n
        if k < 10:
            continue
        pf, pg = float(np.median(r.p_fluid_pa[:k])), float(np.median(r.p_gas_pa[:k]))
        # within 30 % of an atmosphere of pa0 + p_atm on both, and not of pa0
        if all(abs(p - (pa0 + atm)) < 0.3 * atm for p in (pf, pg)):
            hits.append((r.name, pf, pg))
    if not hits:
        return []
    name, pf, pg = hits[0]
    more = f" and {len(hits) - 1} more" if len(hits) > 1 else ""
    return [f"{name}{more}: at rest at full extension p_fluid reads {pf / 1e3:.0f} kPa and p_gas {pg / 1e3:.0f} kPa, "
            f"about one atmosphere above the gas charge pa0_gauge_pa = {pa0 / 1e3:.0f} kPa: the pressures look "
            f"absolute, logged as gauge (subtract p_atm_pa = {atm:g} Pa)"]


def check_stroke(runs: Iterable[TestRun], ps: ParameterSet) -> None:
    """Refuse a run whose displacement leaves the rig's stroke (``strut.outside_stroke``): the
    model's geometry does not hold there and every fit would stop on a NaN prediction."""
    for r in runs:
        x = r.displacement_m
        i = outside_stroke(x, ps)
        if i is not None:
            raise WorkbenchError(f"{r.meta.get('source', r.name)}: {r.name}: displacement_m reaches {x[i]:.4g} m, "
                                 f"outside the rig's stroke 0 .. {ps['stroke_m']:g} m (stroke_m){stroke_hint(x, i)}")


def check_simulable(runs: Sequence[TestRun], ps: ParameterSet) -> None:
    """Refuse a run the model cannot simulate with the start parameters (a prediction that is not
    finite), naming it, before any fit: from a NaN start every fitter's step is NaN too."""
    from .identify import simulate_runs

    preds = simulate_runs(ps, list(runs))
    for r in runs:
        p = preds[r.name]
        for ch in ("p_fluid", "p_gas", "force"):
            bad = np.flatnonzero(~np.isfinite(p.channel(ch)))
            if bad.size:
                raise WorkbenchError(f"{r.meta.get('source', r.name)}: {r.name}: the model's {ch} prediction is not "
                                     f"finite from t = {r.time_s[bad[0]]:.6g} s with the start parameters ({ps.name}): "
                                     "its inputs leave the model's domain")


def check_inputs(runs: Sequence[TestRun], ps: ParameterSet) -> None:
    """The checks that need the model's parameters: the stroke, then one simulation of every run."""
    check_stroke(runs, ps)
    check_simulable(runs, ps)


def _read_bag(path: Path) -> list[TestRun]:
    try:
        from .. import bagio
    except ImportError as exc:  # pragma: no cover - bagio ships with the package
        raise WorkbenchError(f"{path}: cannot read bags ({exc})") from None
    try:
        return bagio_runs(bagio, path)
    except (DataError, WorkbenchError):
        raise
    except Exception as exc:  # noqa: BLE001 - any reader failure is an unreadable bag
        if type(exc).__name__ in ("BagError", "FrameError"):
            raise
        msg = str(exc).splitlines()[0] if str(exc) else ""
        raise WorkbenchError(f"{path}: unreadable bag ({type(exc).__name__}: {msg})") from None


DAQ_REQUIRED = ("time_s", "displacement_m", "current_a", "p_fluid_pa", "p_gas_pa")


def _custom_value(text: str) -> object:
    """A custom_data value: JSON or a Python literal when it parses, else the text."""
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        pass
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return text


def bagio_runs(bagio: Any, path: Path) -> list[TestRun]:
    """The run a bag holds: its ``daq/frames`` blocks as one run, custom_data as metadata."""
    with bagio.read_bag(path) as bag:
        promised = sum(t.metadata_count for t in bag.topics.values() if t.metadata_count is not None)
        stored = sum(t.count for t in bag.topics.values() if t.metadata_count is not None)
        if stored < promised:  # a copy cut short, a storage file truncated: not the recording
            short = next(t for t in bag.topics.values()
                         if t.metadata_count is not None and t.count < t.metadata_count)
            raise WorkbenchError(f"{path}: holds {stored} of the {promised} messages its metadata.yaml lists "
                                 f"({short.name}: {short.count} of {short.metadata_count}): the bag is truncated or "
                                 "damaged (a copy cut short?)")
        topics = standard_topics.frames_topics(bag.topics)
        custom = dict(bag.custom_data or {})
        if not topics:
            meta = {k: _custom_value(v) for k, v in custom.items()}
            try:
                roles = standard_topics.find_topics(bag.topics, str(path))
                if roles is None:
                    has = ", ".join(sorted(bag.topics)) or "none"
                    raise WorkbenchError(f"{path}: no daq/frames topic, nor joint_states, pressure/fluid, "
                                         f"pressure/gas and current/command (has {has})")
                kind = meta.get("test_kind")
                return [standard_topics.run_from_topics(
                    bag, roles, str(path), str(meta.get("test_name") or meta.get("name") or path.stem), meta,
                    kind if isinstance(kind, str) and kind in TEST_KINDS else None)]
            except standard_topics.TopicsError as exc:
                raise WorkbenchError(str(exc)) from None
        fs = bag.frames(topics[0], expected=DAQ_REQUIRED)
    if fs.n_samples < 2:
        raise WorkbenchError(f"{path}: {topics[0]} holds {fs.n_samples} samples")
    meta: dict[str, object] = {k: _custom_value(v) for k, v in custom.items()}
    meta["topic"] = topics[0]
    if "sample_index" in fs.labels:
        gaps = fs.sample_index_gaps()
        if gaps.get("not_counts"):
            raise WorkbenchError(f"{path}: {topics[0]}: {gaps['not_counts']} of {fs.n_samples} sample_index values are "
                                 "no sample count (not whole or not finite): the bag's frames are corrupt")
        if gaps.get("missing_samples"):
            meta["missing_samples"] = gaps["missing_samples"]
        if gaps.get("repeated_or_backwards"):
            raise WorkbenchError(f"{path}: {topics[0]}: sample_index repeats or goes backwards "
                                 f"{gaps['repeated_or_backwards']} times")

    def opt(label: str) -> np.ndarray | None:
        return np.array(fs[label], dtype=float) if label in fs.labels else None

    t_abs = np.array(fs["time_s"], dtype=float)
    meta["start_time_s"] = float(t_abs[0])
    t = t_abs - t_abs[0]
    x = np.array(fs["displacement_m"], dtype=float)
    vel = opt("velocity_m_s")
    if vel is None:
        meta["velocity_estimated"] = True
    kind = meta.get("test_kind")
    name = str(meta.get("test_name") or meta.get("name") or path.stem)
    return [TestRun(name, t, x, vel if vel is not None else estimate_velocity(t, x), np.array(fs["current_a"], float),
                    np.array(fs["p_fluid_pa"], float), np.array(fs["p_gas_pa"], float), opt("force_n"),
                    opt("current_cmd_a"), kind if isinstance(kind, str) and kind in TEST_KINDS else None, meta)]


def load_source(path: Path, denoise_displacement: bool = True, prepare: bool = True) -> list[TestRun]:
    """Runs of one file or bag (not yet segmented).  ``denoise_displacement=False``: x as
    measured all the way into the model (no denoise_input here, no fusion with the velocity in
    identify.model_inputs / sensitivity.clean_displacement): what the live observer does.
    ``prepare=False``: as read, before the velocity estimate, the checks and the denoising
    (:func:`prepare_run`), so that pieces of one recording can be joined first."""
    suffix = path.suffix.lower()
    if _is_bag_dir(path) or suffix in BAG_SUFFIXES:
        runs = _read_bag(path)
    elif suffix == ".csv":
        runs = [read_run(path)]
    elif path.is_dir():
        raise WorkbenchError(f"{path}: directory holds no bags or CSV files")
    else:
        raise WorkbenchError(f"{path}: not a bag (.mcap, .db3, bag directory) or a CSV file")
    for r in runs:
        r.meta.setdefault("source", str(path))
        if prepare:
            prepare_run(r, str(path), denoise_displacement)
    return runs


def prepare_run(r: TestRun, where: str, denoise_displacement: bool = True) -> None:
    """Velocity estimated where the run has none, the run checked, its displacement denoised."""
    if r.velocity_m_s is None:
        r.velocity_m_s = estimate_velocity(r.time_s, r.displacement_m)
        r.meta["velocity_estimated"] = True
    check_run(r, where)
    if denoise_displacement:
        denoise_input(r)
    else:
        r.meta["raw_displacement"] = True  # the model input stage leaves x as measured too


def _channels_of(r: TestRun) -> tuple[bool, ...]:
    return tuple(getattr(r, n) is not None for n in ("velocity_m_s", "p_fluid_pa", "p_gas_pa", "force_n",
                                                     "current_cmd_a"))


def _continues(a: TestRun, b: TestRun) -> bool:
    """Does run ``b`` carry on where run ``a`` stops: the next sample on the same clock (at the
    same rate, within a quarter of a sample), with the same channels?  Such files are one
    recording split by a logger (by size or time), whatever their names or order."""
    if a.n < 3 or b.n < 3 or _channels_of(a) != _channels_of(b):
        return False
    dt_a = float(np.median(np.diff(a.time_s)))
    dt_b = float(np.median(np.diff(b.time_s)))
    if dt_a <= 0 or abs(dt_b - dt_a) > 1e-3 * dt_a:
        return False
    return abs(float(b.time_s[0] - a.time_s[-1]) - dt_a) < 0.25 * dt_a


def join_continued(runs: Sequence[TestRun]) -> list[TestRun]:
    """Runs that continue one another in time (:func:`_continues`) joined into one run each, in
    time order; other runs are returned as they are.  A test split over several files is then
    simulated as the one recording it was: the model restarts only at the start of a recording
    (a file cut mid-motion is no rest the model could restart from)."""
    order = sorted(range(len(runs)), key=lambda k: float(runs[k].time_s[0]) if runs[k].n else 0.0)
    chains: list[list[int]] = []
    for k in order:
        r = runs[k]
        last = runs[chains[-1][-1]] if chains else None
        if last is not None and not r.kind and not last.kind and _continues(last, r):
            chains[-1].append(k)
        else:
            chains.append([k])
    chains.sort(key=min)  # the campaign's own order otherwise (the held-out split depends on it)
    return [runs[c[0]] if len(c) == 1 else _concat([runs[k] for k in c]) for c in chains]


def _concat(parts: Sequence[TestRun]) -> TestRun:
    def cat(name: str) -> np.ndarray | None:
        arrs = [getattr(p, name) for p in parts]
        return None if arrs[0] is None else np.concatenate(arrs)

    first = parts[0]
    meta = dict(first.meta)
    meta["joined_from"] = [str(p.meta.get("source", p.name)) for p in parts]
    meta["source"] = " + ".join(meta["joined_from"])
    return TestRun("+".join(p.name for p in parts), cat("time_s"), cat("displacement_m"), cat("velocity_m_s"),
                   cat("current_a"), cat("p_fluid_pa"), cat("p_gas_pa"), cat("force_n"), cat("current_cmd_a"),
                   None, meta)


def denoise_input(run: TestRun) -> None:
    """Without a velocity channel, drive the model with the denoised displacement and its
    derivative (displacement.denoise: the stiff fluid turns LVDT noise into predicted-pressure
    noise and bias).  With one, x is left as measured: the model's input stage fuses it with the
    velocity's integral (identify.model_inputs, sensitivity.clean_displacement), which is better
    than any smoother of x alone.  The noise estimate and mean window go into the run's meta."""
    if not run.meta.get("velocity_estimated"):
        return
    d = denoise(run.time_s, run.displacement_m)
    run.displacement_raw_m = run.displacement_m  # kept: input_noise re-runs the denoising on it
    run.displacement_m, run.velocity_m_s = d.displacement_m, d.velocity_m_s
    run.meta["displacement_noise_m"] = d.noise_std_m
    run.meta["displacement_window_s"] = d.mean_window_s


def load_campaign(paths: Iterable[str | Path], denoise_displacement: bool = True) -> list[TestRun]:
    """All runs under ``paths``, checked, their displacement denoised (unless told not to: the
    live observer drives its model with the raw one) and segmented into test kinds; names made
    unique."""
    sources: list[Path] = []
    for p in paths:
        sources.extend(_find(Path(p)))
    if not sources:
        raise WorkbenchError(f"{', '.join(str(p) for p in paths)}: no bags or CSV files found")
    raw: list[TestRun] = []
    for src in sources:
        try:
            raw.extend(load_source(src, denoise_displacement, prepare=False))
        except (DataError, WorkbenchError):
            raise
        except (OSError, UnicodeDecodeError) as exc:
            raise WorkbenchError(f"{src}: unreadable ({exc.__class__.__name__}: {exc})") from None
    refuse_duplicates(raw)
    refuse_overlaps(raw)
    runs: list[TestRun] = []
    for r in join_continued(raw):
        prepare_run(r, str(r.meta.get("source", r.name)), denoise_displacement)
        runs.extend(segment_run(r))
    seen: dict[str, int] = {}
    for r in runs:
        if r.name in seen:
            seen[r.name] += 1
            r.name = f"{r.name}~{seen[r.name]}"
        else:
            seen[r.name] = 1
    return runs


def run_digest(run: TestRun) -> str:
    """A hash of a run's samples (time from its start, displacement, current, pressures): equal
    for two copies of one recording, whatever their file names or formats."""
    import hashlib

    h = hashlib.sha256()
    for a in (run.time_s - run.time_s[0] if run.time_s.size else run.time_s, run.displacement_m, run.current_a,
              run.p_fluid_pa, run.p_gas_pa):
        if a is not None:
            h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return h.hexdigest()


def _clock_s(r: TestRun) -> np.ndarray:
    """A run's sample times on its recorder's clock (a bag's start time added back) [s]."""
    return r.time_s + float(r.meta.get("start_time_s", 0.0) or 0.0)


def refuse_overlaps(runs: Sequence[TestRun]) -> None:
    """Refuse two recordings of which one starts while the other is still going, on the same
    clock at the same rate, with the same samples in the overlap: a split recording cut with
    overlap, whose overlap would count twice.  Recordings that overlap in time with other
    samples come from two sources at once (two twins recording in parallel, two struts) and are
    taken as they are.  Recordings that start together (each file from t = 0, a campaign's bags
    stamped from one epoch) are not on a shared clock and are not compared."""
    spans = []
    for r in runs:
        if r.n < 3:
            continue
        t = _clock_s(r)
        dt = float(np.median(np.diff(t)))
        if dt > 0:
            spans.append((float(t[0]), float(t[-1]), dt, r, t))
    spans.sort(key=lambda s: s[0])
    for k, (t0, _t1, dt, r, _t) in enumerate(spans):
        for a0, a1, adt, a, at in spans[:k]:
            if abs(adt - dt) > 1e-3 * dt or t0 - a0 < 0.5 * dt or t0 > a1 - 0.25 * dt:
                continue  # another rate, started together, or starting after a ended
            n = int(np.count_nonzero(at >= t0 - 0.25 * dt))
            if n > r.n or not all(np.array_equal(x[-n:], y[:n]) for x, y in
                                  ((a.displacement_m, r.displacement_m), (a.current_a, r.current_a))):
                continue  # other samples at the same times: another source, not this one twice
            raise WorkbenchError(f"{r.meta.get('source', r.name)}: starts at {t0:.6f} s, {n} samples before "
                                 f"{a.meta.get('source', a.name)} ends ({a1:.6f} s): the two recordings overlap in "
                                 "time; cut the overlap from one of them")


def refuse_duplicates(runs: Sequence[TestRun]) -> None:
    """Refuse a run given twice (the same file twice, or two copies of one recording): counted
    twice it would shrink every standard error by sqrt 2."""
    first: dict[str, str] = {}
    for r in runs:
        where = str(r.meta.get("source", r.name))
        if r.time_s.size == 0:
            continue
        d = run_digest(r)
        if d in first:
            other = first[d]
            same = Path(other).resolve() == Path(where).resolve()
            why = "is given twice" if same else f"holds the same run as {other}"
            raise WorkbenchError(f"{where}: {why} (identical samples); pass each run once")
        first[d] = where
