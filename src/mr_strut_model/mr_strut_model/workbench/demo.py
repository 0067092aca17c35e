"""``mr-strut demo``: the main job (``make run``): the paper's campaign on the sim twin with an effect
hidden from the model, then the workbench loop on those recordings:
validate -> diagnose -> add the effect it names -> refit, ending with the error ladder and the
path of the HTML report.

The campaign comes from the hardware package's campaign generator when it is installed (one bag
per test, so bag writing, loading and segmentation are all exercised); otherwise from the model
kernel here with the twin's sensor noise model, written as CSV runs (docs/formats.md, CSV).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ..dataset import TestRun
from ..excitation import constant_velocity, half_sine, sinusoid, stationary
from ..params import ConfigError, ParameterSet, load_parameter_set
from ..strut import MAX_STEP_S
from . import sensitivity as S
from .progress import Progress

# Sensor noise of the twin's transducers when the hw package is absent (assumed):
# 0-21 MPa pressure transducers, ~0.02 % FS white noise; load cell ~10 N.
NOISE_P_PA = 4.0e3
NOISE_F_N = 10.0
# Offsets of the baseline parameters in the twin's truth from `identified` (10-20 %).
TRUTH_SHIFT = {"mu_pa_s": 1.15, "tau_y_1a_pa": 0.88, "beta_pa": 1.18, "va0_m3": 0.9, "m_poly": 1.1,
               "tau_m_s": 1.15, "i_sat_a": 1.0}
def plausible_magnitude(effect_name: str) -> dict[str, float]:
    """The value a truth hides an effect at, {parameter: value (SI)}: what the effect declares
    (``Effect.magnitude``), else its strength parameter's default."""
    from ..effects import get_effect

    eff = get_effect(effect_name)
    if eff.magnitude:
        return {k: float(v) for k, v in eff.magnitude.items()}
    if not eff.strength:
        return {}
    return {eff.strength: float(next(p.default for p in eff.parameters if p.name == eff.strength))}


def compact_campaign(fs_hz: float = 10_000.0) -> list[TestRun]:
    """A shorter version of the paper's campaign (about 20 s) with every test kind.

    Quasi-steady compressions at four speeds and three currents (several currents at the same
    velocities separate velocity-squared losses from shear-rate effects), both step-velocity
    tests, two sinusoids, both half-sines and one current step; stationary holds every 12 mm.
    """
    runs: list[TestRun] = [stationary(step_m=12e-3, hold_s=0.8, fs_hz=fs_hz)]
    for i in (0.0, 1.0, 2.0):
        for v in (0.03, 0.1, 0.2, 0.4):
            runs.append(constant_velocity(v, i, fs_hz=fs_hz))
    for i in (0.5, 1.0):
        runs.append(constant_velocity(0.1, i, stroke_m=0.04, ramp_s=1e-3, kind="step_velocity", fs_hz=fs_hz))
    runs.append(sinusoid(0.025, 0.5, 0.5, fs_hz=fs_hz, cycles=1))
    runs.append(sinusoid(0.025, 1.0, 0.0, fs_hz=fs_hz))
    for i in (0.0, 1.0):
        runs.append(half_sine(0.025, 3.0, i, fs_hz=fs_hz))
    runs.append(constant_velocity(0.1, 0.5, stroke_m=0.045, kind="current_step", fs_hz=fs_hz,
                                  current_step=(0.26, 2.0)))
    return runs


_compact_full = compact_campaign


def truth_parameters(hidden: Sequence[str] = ("minor_loss",), magnitudes: dict | None = None,
                     shift: dict | None = None) -> ParameterSet:
    """`identified` moved by TRUTH_SHIFT, with the hidden effects at their magnitudes."""
    ps = load_parameter_set("identified")
    for k, f in (shift if shift is not None else TRUTH_SHIFT).items():
        ps.set(k, ps[k] * f)
    ps = ps.with_effects(list(hidden))
    for e in hidden:
        for k, v in ((magnitudes or {}).get(e) or plausible_magnitude(e)).items():
            ps.set(k, v)
    return ps


def synthesize(truth: ParameterSet, runs: Sequence[TestRun], seed: int = 0, noise_p_pa: float = NOISE_P_PA,
               noise_f_n: float = NOISE_F_N, max_step_s: float = MAX_STEP_S) -> list[TestRun]:
    """Measured runs from the truth model plus white sensor noise (seeded)."""
    rng = np.random.default_rng(seed)
    preds = S.simulate(truth, runs, max_step_s=max_step_s)
    out = []
    for r in runs:
        p = preds[r.name]
        m = TestRun(r.name, r.time_s, r.displacement_m, r.velocity_m_s, r.current_a,
                    p.p_fluid_pa + rng.normal(0, noise_p_pa, r.n), p.p_gas_pa + rng.normal(0, noise_p_pa, r.n),
                    p.force_n + rng.normal(0, noise_f_n, r.n), r.current_a.copy(), r.kind, dict(r.meta))
        out.append(m)
    return out


def _write_csv_campaign(runs: Sequence[TestRun], out: Path) -> None:
    from ..io_csv import write_run

    out.mkdir(parents=True, exist_ok=True)
    for r in runs:
        write_run(out / f"{r.name}.csv", r)


# The paper-campaign tests the demo records on the twin (names of excitation.paper_campaign):
# every test kind, quasi-steady strokes at three currents and four common velocities.
DEMO_TESTS = tuple(
    ["stationary"]
    + [f"quasi_steady_v{v:g}_i{i:g}" for i in (0.0, 1.0, 2.0) for v in (0.03, 0.1, 0.2, 0.4)]
    + ["step_velocity_v0.1_i0.5", "step_velocity_v0.1_i1", "sinusoid_a25mm_f0.5_i0.5", "sinusoid_a25mm_f1_i0",
       "half_sine_a25mm_f3_i0", "half_sine_a25mm_f3_i1", "current_step_v0.1_i0.5_to2"])


def write_truth_yaml(truth: ParameterSet, path: Path, seed: int) -> None:
    """A truth config for mr_strut_hw's twin: `identified` + the moved values + hidden effects.

    The pressure transducers read down to -0.2 MPa gauge here: a 0-21 MPa gauge range clips the
    sub-atmospheric chamber-2 pressure of fast extensions, which the workbench would (rightly)
    see as a model error of its own and which is not the effect this demo hides.
    """
    import yaml

    base = load_parameter_set("identified")
    params = {k: {"value": float(v), "provenance": "assumed"} for k, v in truth.values.items()
              if k not in base.values or base.values[k] != v}
    from ..effects import origin_of

    data = {"truth": {"params": "identified", "effects": list(truth.effects), "parameters": params,
                      "form": "mass", "max_step_s": 5.0e-5},
            "sensor": {"seed": int(seed), "channels": {
                "p_fluid_pa": {"noise_std": 2000.0, "range": [-0.2e6, 21.0e6], "bits": 16},
                "p_gas_pa": {"noise_std": 1000.0, "range": [-0.2e6, 21.0e6], "bits": 16},
                "displacement_m": {"noise_std": 5.0e-6, "range": [-0.005, 0.065], "bits": 16},
                "force_n": {"noise_std": 10.0, "range": [-25000.0, 25000.0], "bits": 16},
                "current_a": {"noise_std": 0.002, "range": [-3.0, 3.0], "bits": 16}}}}
    # a hidden plug-in from a file (--effects-from): the twin loads the same file
    files = sorted({origin_of(e) for e in truth.effects if origin_of(e).endswith(".py")})
    if files:
        data["truth"]["effects_from"] = [str(Path(f).resolve()) for f in files]
    path.write_text("# written by mr-strut demo: the hidden truth of the sim twin\n" + yaml.safe_dump(data))


def _campaign_recorder() -> Callable[..., object] | None:
    """The first installed campaign recorder, or None: this package never imports the packages
    that depend on it (mr_strut_hw registers its twin's recorder under this group)."""
    from importlib.metadata import entry_points

    for ep in sorted(entry_points(group="mr_strut_model.campaign_recorders"), key=lambda e: e.name):
        try:
            return ep.load()
        except Exception:  # a broken or partial install: the demo falls back to its own runs
            continue
    return None


def _hw_campaign(truth: ParameterSet, out: Path, seed: int, quiet: bool) -> bool:
    """Bags from a sim twin's campaign recorder (entry-point group ``mr_strut_model.campaign_recorders``,
    which mr_strut_hw fills with its fast campaign path), when one is installed; False if not."""
    run_fast = _campaign_recorder()
    if run_fast is None:
        return False
    truth_yaml = out.parent / "truth.yaml"
    write_truth_yaml(truth, truth_yaml, seed)
    run_fast(list(DEMO_TESTS), str(truth_yaml), out, 2, 10_000.0, 10, None, False, quiet)
    return any(out.iterdir())


def ladder_rows(res: dict, start_effects: Sequence[str] = ()) -> list[tuple[str, dict]]:
    """The diagnosis' own ladder as (label, campaign NRMSE per channel) rows: the numbers
    ``validate``, ``diagnose --json`` and the report give for the same models."""
    base = "baseline" + (f" with {', '.join(start_effects)}" if start_effects else "") + " (refit)"
    return [(base if k == 0 else str(st["model"]), st["nrmse"]) for k, st in enumerate(res["ladder"])]


def ladder_lines(rows: list[tuple[str, dict]]) -> list[str]:
    lines = [f"{'model':<40} {'p_fluid':>9} {'p_gas':>9} {'force':>9}   (campaign NRMSE; fit % = 100 (1 - NRMSE))"]
    for label, nr in rows:
        cells = []
        for ch in ("p_fluid", "p_gas", "force"):
            v = nr.get(ch)
            cells.append(f"{v:9.4f}" if v is not None else f"{'-':>9}")
        lines.append(f"{label:<40} {' '.join(cells)}")
    return lines


def main(args: argparse.Namespace) -> int:
    from ..effects import all_effects, get_effect
    from ..plugins import load_from
    from .diagnose import diagnose, format_result

    # plug-ins for the twin's truth only: the model side's diagnosis does not know them, as a lab
    # does not know the physics its strut has and the library lacks
    unknown_to_model = set(load_from(list(getattr(args, "hide_from", None) or [])))
    hidden = [h.strip() for h in str(args.hidden).split(",") if h.strip()]
    for h in hidden:
        get_effect(h)
    quiet = bool(args.quiet)
    say = (lambda s: None) if quiet else (lambda s: print(s, flush=True))
    out = Path(args.out)
    t_start = time.perf_counter()
    truth = truth_parameters(hidden)
    work = out.with_name(out.name + ".tmp")
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    data_dir = work / "campaign"
    data_dir.mkdir()
    say(f"demo: sim twin with hidden effect(s) {', '.join(hidden)}; baseline parameters moved 10-20 % from "
        f"'identified'")
    t0 = time.perf_counter()
    if _hw_campaign(truth, data_dir, 0, quiet):
        source = "bags from mr_strut_hw.campaign"
    else:  # the model kernel as the truth, with the vapour floor every twin truth has
        floored = truth if "cavitation" in truth.effects else truth.with_effects([*truth.effects, "cavitation"])
        runs = synthesize(floored, compact_campaign(), seed=0)
        _write_csv_campaign(runs, data_dir)
        source = "CSV runs from the model kernel + sensor noise"
    say(f"campaign: {source} -> {data_dir} ({time.perf_counter() - t0:.1f} s)")
    from .loading import load_campaign

    runs = load_campaign([data_dir])
    # The twin's liquid never carries tension (every truth floors at the vapour pressure), and the
    # campaign's fast extensions at current reach that floor: the model starts with it too, so
    # that what the loop finds is the effect hidden, not the paper's model's lack of a floor
    # (unless the floor is what is hidden: then the model starts without it).
    start = load_parameter_set("identified", [] if "cavitation" in hidden else ["cavitation"])
    prog = None if quiet else Progress(quiet=False, stream=sys.stdout)
    t0 = time.perf_counter()
    candidates = [e for e in all_effects() if e not in unknown_to_model]
    res = diagnose(runs, start, progress=prog, staged_start=True, effects=candidates)
    say(f"diagnose ({time.perf_counter() - t0:.1f} s):")
    say(format_result(res))
    (work / "diagnose.json").write_text(json.dumps(res, indent=2) + "\n")
    rows = ladder_rows(res, start.effects)
    report_path = None
    try:
        from .report import write_report

        t0 = time.perf_counter()
        report_path = write_report(runs, work / "report", diagnosis=res, start=start, quiet=quiet)
        say(f"report ({time.perf_counter() - t0:.1f} s)")
    except ImportError:
        pass
    from .. import outputs

    outputs.write_marker(work, "demo")  # what a later run checks before it replaces the directory
    with outputs.hold_signals():
        if out.exists():
            why = outputs.owned_by_marker("demo")(out) if any(out.iterdir()) else None
            if why is not None:  # (checked when the command began; again now, before it is removed)
                raise outputs.OutputError(f"{out}: {why}; not replaced")
            shutil.rmtree(out)
        work.rename(out)
    print("\nerror ladder:")
    print("\n".join(ladder_lines(rows)))
    found = res["verdict"]["missing"]
    print(f"hidden: {', '.join(hidden)}; diagnosis names: {', '.join(found) or 'none'}"
          + ("  [match]" if found[:len(hidden)] and set(found[:len(hidden)]) == set(hidden) else "  [MISMATCH]"))
    from .remainder import describe

    left = res["verdict"].get("unexplained") or []
    print("\n".join(describe(left, found)) if left else "the final model reaches the noise floor on every channel")
    if report_path is not None:
        print(f"report: {out / 'report' / 'index.html'}")
    print(f"total {time.perf_counter() - t_start:.1f} s")
    return 0 if math.isfinite(0.0) else 1


__all__ = ["compact_campaign", "truth_parameters", "synthesize", "main", "ConfigError"]
