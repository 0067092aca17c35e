"""``mr-strut validate PATH... [--params P] [--effects a,b] [--json FILE] [--no-fit] [--quiet]``.

Compare the model with a campaign and show where it fails.

1. Load every bag / CSV / directory under PATH (``loading.load_campaign``); runs without a test
   kind are segmented by their signals (``segment``).
2. Unless ``--no-fit``: identify the model's parameters from the campaign the paper's way
   (``identify.identify``: quasi-steady dP-v -> mu, tau_y(I); step transients -> beta;
   stationary points -> va0 with m = 1; sinusoids -> m; current steps -> tau_m), then one
   output-error least-squares refinement with HAC standard errors.  ``--params`` is the start
   (default ``identified``).  With ``--no-fit`` the given parameters are compared as they are.
3. Per test and per channel: fit % = 100 (1 - NRMSE), NRMSE = ||y - yhat|| / ||y - mean(y)||
   (MATLAB ``compare``); where the model fails (velocity band, current, compression vs
   extension, transient vs steady state); residual whiteness and residual-input
   cross-correlation against their 99 % bands (MATLAB ``resid``).
4. ``--effects a,b``: refit with effect a added, then a and b, and show the error ladder
   baseline -> +a -> +a+b per channel and per test.  Each rung is the diagnosis' fit
   (``pooled_fit``: every sample on the campaign's pooled, noise-weighted cost, the cost whose
   face is the campaign NRMSE), freeing every baseline model parameter, as the diagnosis does
   (those the staged baseline held or could not identify too), plus the effects' fit parameters
   (``Effect.fitted``), from the rung before (a minor loss starts at the K the dP-v fit's
   quadratic term suggests); HAC standard errors at its optimum.
5. The fit uses the pressure channels (the force too when a force-only effect such as
   seal_friction is in the model): in the model the force follows from the pressures (Eq 1).
   fit % is reported for every channel.

JSON (``--json FILE``, written atomically; nothing is written on error).  All values SI.

* ``tests``: list, one object per test of the final model: ``name``, ``kind``, ``source``,
  ``duration_s``, ``current_a`` (median), ``fit_percent`` and ``nrmse`` (objects keyed by channel
  ``p_fluid``, ``p_gas``, ``force``), ``resid`` (per channel: ``white`` (bool), ``acf_outside``
  (fraction of lags 1..25 outside the 99 % band), ``independent`` (bool), ``xcf_outside``
  ({input: fraction}) at ``rate_hz``).
* ``overall``: ``fit_percent`` and ``nrmse`` per channel of the campaign (``scoring``: pooled
  over the campaign's evaluation samples, the figures ``diagnose``, ``report`` and ``demo`` give).
* ``parameters``: {name: value} of the final model (model and effect parameters; rig geometry
  is in ``rig`` and is never fitted); ``stderr``: {name: standard error} of the fitted ones
  (sandwich with Newey-West, i.e. robust to autocorrelated residuals); ``intervals``:
  {name: [low, high]} 95 % (for the baseline fit, of the value without input noise);
  ``free``: the fitted names.
* ``input_noise``: the baseline fit's input-noise correction (``input_noise.simex``; None when
  the inputs are clean): ``bias``, ``corrected``, ``stderr``, ``intervals`` per parameter.
* ``stages``: the staged estimates: ``quasi_steady`` (``points`` of Fig 8: run, current_a,
  velocity_m_s, q_m3_s, dp_pa, dp_fit_pa (Bingham part), dp_fit_total_pa; ``tau_y_by_current``;
  ``mu_pa_s``; ``stderr``; with three or more speeds ``quadratic_pa_s2_m6``, ``k_minor_equivalent``
  and ``quadratic_share_max`` of the velocity-squared term), ``step_velocity`` (``per_run``
  beta_pa and window_s, ``source``, ``lag_s`` and ``lag_p_value`` of the rise's lag),
  ``stationary`` (``points``: x_m, p_gas_pa, p_fluid_pa; ``va0_m3``; ``isothermal``;
  ``n_stationary`` +- ``n_stationary_stderr``), ``sinusoid``
  (``m_poly``, ``per_run``), ``current_step`` (``tau_m_s``), ``staged`` (all base values before
  the refinement), ``held`` (parameters kept at their quasi-steady values), ``refine`` (free,
  start, cost, nfev, status, HAC bandwidths per test, correlation matrix, test_weights, sigma).
* ``breakdown``: {group: {class: {channel: {"rms": SI, "rel_rms": rms / campaign std, "n"}}}}
  for groups ``velocity_band_m_s`` (|xdot| bands "0-0.005", ...), ``current_a`` (levels),
  ``direction`` (compression, extension, rest), ``regime`` (transient, steady), ``kind``.
* ``worst``: the five (group, class, channel, rel_rms) cells with the largest error.
* ``residuals``: per channel, over tests: ``white_fraction`` (tests whose residual is white),
  ``independent_fraction``, ``mean_acf_outside``.
* ``ladder``: list, one step per model: ``model`` ("baseline", "+minor_loss", ...), ``effects``,
  ``overall`` (as above), ``tests`` ({name: {"fit_percent": {...}, "nrmse": {...}}}),
  ``parameters``, ``stderr``, ``cost``, ``rel_rms`` ({"velocity_band_m_s": {band: {channel: RMS / std}},
  "kind": {kind: {...}}}: where each step's error falls).  One step (the baseline) without ``--effects``.
* ``notes``: list of strings: parameters that could not be identified and why, fit warnings.
* ``troubles``: the final fit's signs of trouble (:mod:`.trouble`: a parameter at a bound, a stage
  estimate far from the joint fit), each ``kind``, ``parameter``, ``words``; the printout ends with
  them and says the baseline is unreliable until they are resolved.
* ``model``: {"start": PARAMS, "effects": [...], "fitted": bool}; ``timing``: seconds per phase.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..dataset import CHANNELS, TestRun
from ..effects import names_of
from ..io_csv import atomic_write_text
from ..params import RIG_PARAMETERS, ParameterSet, load_parameter_set
from . import metrics, trouble
from . import sensitivity as S
from .identify import (
    IdentResult,
    effect_fit_parameters,
    identify,
)
from .input_noise import simex
from .loading import WorkbenchError, absolute_pressure_notes, check_inputs, load_campaign
from .pooled_fit import PooledFit, pooled_fit
from .scoring import campaign_errors

RIG_NAMES = {p.name for p in RIG_PARAMETERS}


def _clean(obj: Any) -> Any:
    """JSON-safe copy: numpy scalars/arrays to Python, NaN/inf to null, tuple keys to strings."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


def rig_notes(runs: Sequence[TestRun], ps: ParameterSet) -> list[str]:
    """Notes where a bag's recorded rig (custom_data ``rig``) differs from the model's rig config."""
    out: list[str] = []
    for r in runs:
        rig = r.meta.get("rig")
        if not isinstance(rig, Mapping):
            continue
        diff = [f"{k} {float(val):g} (model {ps[k]:g})" for k, val in rig.items()
                if k in RIG_NAMES and isinstance(val, (int, float))
                and abs(float(val) - ps[k]) > 1e-9 * max(abs(ps[k]), 1e-30)]
        if diff:
            out.append(f"{r.name}: recorded on a rig with {', '.join(diff)}; the model uses its rig config "
                       "(geometry is never fitted)")
    return out


def model_parameters(ps: ParameterSet) -> dict[str, float]:
    return {k: v for k, v in ps.values.items() if k not in RIG_NAMES}


def evaluate(params: ParameterSet, runs: Sequence[TestRun], camp: S.Campaign | None = None
             ) -> tuple[dict[str, Any], dict[str, Any]]:
    """(predictions, {"tests": {name: run_metrics}, "overall": campaign errors}).

    The predictions are ``sensitivity.simulate``'s, the one prediction of a run every command
    uses; ``overall`` is the campaign NRMSE and fit % of ``scoring`` (pooled over the campaign's
    evaluation samples), the numbers ``diagnose``, ``report`` and ``demo`` print."""
    camp = camp if camp is not None else S.Campaign.build(runs)
    preds = S.simulate(params, runs)
    tests = {r.name: metrics.run_metrics(r, preds[r.name]) for r in runs}
    return preds, {"tests": tests, "overall": campaign_errors(camp, preds)}


def _ladder_step(label: str, params: ParameterSet, ev: Mapping[str, Any], res: IdentResult | PooledFit | None,
                 runs: Sequence[TestRun], preds: Mapping[str, Any]) -> dict[str, Any]:
    bd = metrics.breakdown(runs, preds)
    by_band = {g: {lab: {ch: c["rel_rms"] for ch, c in chans.items()} for lab, chans in bd.get(g, {}).items()}
               for g in ("velocity_band_m_s", "kind")}
    return {"model": label, "effects": list(params.effects), "overall": ev["overall"], "tests": ev["tests"],
            "parameters": model_parameters(params), "stderr": dict(res.stderr) if res else {},
            "cost": res.cost if res else None, "rel_rms": by_band}


def run_validate(paths: Sequence[str], params_spec: str = "identified", effects: Sequence[str] = (),
                 fit: bool = True, progress: bool = True, raw_displacement: bool = False) -> dict[str, Any]:
    """Everything ``validate`` reports, as a JSON-ready dict (see the module docstring).
    ``raw_displacement``: drive the model with the displacement as measured (what the live
    observer does), not the denoised one (loading.denoise_input)."""
    timing: dict[str, float] = {}
    from ..effects import get_effect

    for e in effects:
        get_effect(e)  # unknown names fail now (ConfigError), not after the baseline fit
    t0 = time.perf_counter()
    runs = load_campaign(paths, denoise_displacement=not raw_displacement)
    timing["load_s"] = time.perf_counter() - t0
    start = load_parameter_set(params_spec)
    check_inputs(runs, start)
    notes: list[str] = rig_notes(runs, start) + absolute_pressure_notes(runs, start)
    unknown = [r.name for r in runs if r.kind is None]
    if unknown:
        notes.append(f"no test kind for {', '.join(unknown)}")
    t0 = time.perf_counter()
    res: IdentResult | None = None
    if fit:
        extra = effect_fit_parameters(start.effects)
        res = identify(runs, start, progress=progress, extra_free=extra)
        params = res.params
        notes.extend(res.notes)
    else:
        params = start
    timing["identify_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    in_noise = simex(runs, res) if res is not None else None
    timing["input_noise_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    camp = S.Campaign.build(runs)
    preds, ev = evaluate(params, runs, camp)
    timing["simulate_s"] = time.perf_counter() - t0
    ladder = [_ladder_step("baseline", params, ev, res, runs, preds)]
    final_res: IdentResult | PooledFit | None = res
    added: list[str] = []
    for eff in effects:
        if eff in params.effects:
            notes.append(f"--effects {eff}: already in the model; skipped")
            continue
        added.append(eff)
        t0 = time.perf_counter()
        p_k = params.with_effects(list(params.effects) + [eff])
        k_eq = (res.stages.get("quasi_steady", {}).get("k_minor_equivalent") if res else None)
        if eff == "minor_loss" and k_eq and "k_minor" in p_k.values:  # seed K with the dP-v quadratic term
            p_k.set("k_minor", float(min(max(k_eq, 0.0), 10.0)))
        if fit:
            # the diagnosis' fit: every sample of the campaign on its pooled cost (pooled_fit), so
            # from the same start this rung reaches the model diagnose adds the effect in
            free = [*S.BASE_FREE, *(n for n in effect_fit_parameters(p_k.effects) if n not in S.BASE_FREE)]
            r_k = pooled_fit(camp, p_k, free)
            notes.extend(f"+{eff}: {n}" for n in r_k.notes)
            p_k = r_k.params
            final_res = r_k
        preds_k, ev_k = evaluate(p_k, runs, camp)
        timing[f"effect_{eff}_s"] = time.perf_counter() - t0
        ladder.append(_ladder_step("+" + "+".join(added), p_k, ev_k, final_res if fit else None, runs, preds_k))
        params, preds, ev = p_k, preds_k, ev_k
    t0 = time.perf_counter()
    tests = []
    resid_acc: dict[str, list[dict[str, Any]]] = {}
    for r in runs:
        rr = metrics.run_resid(r, preds[r.name])
        for ch, v in rr.items():
            resid_acc.setdefault(ch, []).append(v)
        tests.append({
            "name": r.name, "kind": r.kind, "source": r.meta.get("source"), "duration_s": r.duration_s,
            "current_a": float(np.median(r.current_a)), "fit_percent": ev["tests"][r.name]["fit_percent"],
            "nrmse": ev["tests"][r.name]["nrmse"],
            "noise_referenced": metrics.noise_referenced(r, preds[r.name]),
            "recognised": {k: r.meta[k] for k in ("why", "segmented", "parent", "start_s", "joined_from")
                           if k in r.meta},
            "resid": {ch: {k: v[k] for k in ("white", "acf_outside", "independent", "xcf_outside", "rate_hz")}
                      for ch, v in rr.items()},
        })
    residuals = {ch: {"white_fraction": float(np.mean([v["white"] for v in vs])),
                      "independent_fraction": float(np.mean([v["independent"] for v in vs])),
                      "mean_acf_outside": float(np.mean([v["acf_outside"] for v in vs]))}
                 for ch, vs in resid_acc.items()}
    bd = metrics.breakdown(runs, preds)
    timing["analysis_s"] = time.perf_counter() - t0
    stages = {k: v for k, v in (res.stages.items() if res else []) if k != "kinds"}
    intervals = {k: list(v) for k, v in final_res.intervals.items()} if final_res else {}
    if in_noise is not None and final_res is res:  # the baseline's: for the parameter without input noise
        intervals.update(in_noise["intervals"])
    out = {
        "command": "validate", "paths": [str(p) for p in paths],
        "model": {"start": params_spec, "effects": list(params.effects), "fitted": bool(fit)},
        "tests": tests, "overall": ev["overall"],
        "parameters": model_parameters(params),
        "rig": {k: v for k, v in params.values.items() if k in RIG_NAMES},
        "free": list(final_res.free) if final_res else [],
        "stderr": dict(final_res.stderr) if final_res else {},
        "intervals": intervals,
        "input_noise": in_noise,
        "stages": stages, "breakdown": bd,
        "worst": [list(c) for c in metrics.worst_classes(bd)],
        "residuals": residuals, "ladder": ladder, "notes": notes, "timing": timing,
        "troubles": (trouble.at_bounds(final_res.params, final_res.free)
                     + trouble.stage_disagreements(res.stages.get("consistency", [])) if final_res and res else []),
    }
    return out


def format_report(out: Mapping[str, Any]) -> str:
    """The text ``validate`` prints."""
    chans = [c for c in CHANNELS if any(c in t["fit_percent"] for t in out["tests"])]
    m = out["model"]
    how = f"fitted from {m['start']}" if m["fitted"] else f"parameters {m['start']} (no fit)"
    lines = [f"validate: {len(out['tests'])} tests, model effects: {', '.join(m['effects']) or 'none'}, {how}"]
    head = f"{'test':<34} {'kind':<13}" + "".join(f" {c + ' fit%':>13}" for c in chans)
    lines += ["", head, "-" * len(head)]

    def f(v: Any) -> str:
        return f"{v:13.2f}" if isinstance(v, (int, float)) and math.isfinite(v) else f"{'-':>13}"

    def cell(t: Mapping[str, Any], c: str) -> str:
        nr = t.get("noise_referenced") or {}
        spread = (nr.get("spread_over_noise") or {}).get(c)
        if spread is not None and spread < metrics.HOLD_SPREAD:  # a channel that barely moves: fit % is noise
            return f"{(nr.get('rms_over_noise') or {}).get(c, math.nan):11.2f} N"
        return f(t["fit_percent"].get(c))

    for t in out["tests"]:
        lines.append(f"{t['name'][:34]:<34} {str(t['kind']):<13}" + "".join(f" {cell(t, c)}" for c in chans))
    lines.append(f"{'campaign (pooled NRMSE)':<48}" + "".join(f" {f(out['overall']['fit_percent'].get(c))}"
                                                             for c in chans))
    if any("N" in ln[48:] for ln in lines[4:]):
        lines.append("  (N: residual RMS in noise standard deviations, shown where the channel barely moves "
                     f"(spread under {metrics.HOLD_SPREAD:g} x its noise) and fit % would measure only the noise)")
    lines += ["", "parameters (SI):"]
    for n, v in out["parameters"].items():
        se = out["stderr"].get(n)
        iv = out["intervals"].get(n)
        # the baseline's correction, shown when the baseline is the model printed
        corr = (out.get("input_noise") or {}).get("corrected", {}).get(n) if len(out["ladder"]) == 1 else None
        if se is None or not iv:
            extra = "  (not fitted)"
        else:
            noise_free = f"without input noise {corr:.5g}, " if corr is not None else ""
            extra = f"  +- {se:.3g}  {noise_free}95 % [{iv[0]:.5g}, {iv[1]:.5g}]"
        lines.append(f"  {n:<18} {v:<12.5g}{extra}")
    lines += ["", "where it fails (RMS error / channel std, pooled over tests):"]
    def r3(v: Any) -> str:  # a relative RMS, or '-' where the channel had no spread (JSON null)
        return f"{v:.3f}" if isinstance(v, (int, float)) and math.isfinite(v) else "-"

    for g, lab, ch, rel in out["worst"]:
        lines.append(f"  {g:<18} {lab:<14} {ch:<8} {r3(rel)}")
    bd = out["breakdown"]
    for g in ("direction", "regime"):
        cells = bd.get(g, {})
        row = ", ".join(f"{lab}: " + "/".join(r3(cells[lab][c]["rel_rms"]) for c in chans if c in cells[lab])
                        for lab in cells)
        lines.append(f"  {g:<18} {row}  ({'/'.join(chans)})")
    lines += ["", "residuals (99 % bands, MATLAB resid):"]
    for ch, v in out["residuals"].items():
        lines.append(f"  {ch:<8} white in {100 * v['white_fraction']:.0f} % of tests, independent of input in "
                     f"{100 * v['independent_fraction']:.0f} %, mean {100 * v['mean_acf_outside']:.0f} % of lags "
                     "outside the band")
    if len(out["ladder"]) > 1:
        lines += ["", "error ladder (campaign fit %):"]
        lines.append(f"  {'model':<40}" + "".join(f" {c:>10}" for c in chans))
        for step in out["ladder"]:
            lines.append(f"  {step['model'][:40]:<40}" + "".join(
                f" {step['overall']['fit_percent'].get(c, math.nan):10.2f}" for c in chans))
        bands = list(out["ladder"][0]["rel_rms"].get("velocity_band_m_s", {}))
        lines.append("  p_fluid RMS error / std by |velocity| band [m/s]: " + ", ".join(bands))
        for step in out["ladder"]:
            vb = step["rel_rms"].get("velocity_band_m_s", {})
            lines.append(f"    {step['model'][:36]:<36} " + " ".join(
                f"{vb.get(b, {}).get('p_fluid') or math.nan:7.4f}" for b in bands))
        lines.append("  per test (p_fluid fit %): " + ", ".join(s["model"] for s in out["ladder"]))
        for t in out["tests"]:
            vals = " -> ".join(f"{s['tests'][t['name']]['fit_percent'].get('p_fluid', math.nan):.1f}"
                               for s in out["ladder"])
            lines.append(f"    {t['name'][:34]:<34} {vals}")
    if out["notes"]:
        lines += ["", "notes:"] + [f"  - {n}" for n in out["notes"]]
    if out.get("troubles"):
        lines += [""] + trouble.lines(out["troubles"])
    return "\n".join(lines)


def _validate_campaign(job: tuple[str, str, tuple[str, ...], bool, bool]) -> dict[str, Any]:
    """One campaign of a fleet, as a worker runs it (no progress output)."""
    path, params_spec, effects, fit, raw = job
    return run_validate([path], params_spec, effects, fit=fit, progress=False, raw_displacement=raw)


def fleet_summary(results: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per campaign: its path, test count, effects, campaign NRMSE per channel and the
    number of notes (``validate --fleet``'s table and JSON ``summary``)."""
    rows = []
    for res in results:
        rows.append({"path": res["paths"][0], "tests": len(res["tests"]), "effects": list(res["model"]["effects"]),
                     "nrmse": dict(res["overall"]["nrmse"]), "fit_percent": dict(res["overall"]["fit_percent"]),
                     "notes": len(res["notes"])})
    return rows


def run_fleet(paths: Sequence[str], params_spec: str = "identified", effects: Sequence[str] = (), fit: bool = True,
              raw_displacement: bool = False, scheduler: str | None = None, jobs: int | None = None
              ) -> dict[str, Any]:
    """``validate --fleet``: each path is its own campaign (one strut of a fleet), validated on its
    own, in local worker processes or on a Dask cluster (:mod:`.cluster`); the results are the
    ones ``validate PATH`` gives for each path alone, in the order of ``paths``."""
    from ..effects import get_effect
    from .cluster import make_runner

    for e in effects:
        get_effect(e)
    if len(set(paths)) != len(paths):
        raise WorkbenchError("--fleet: a campaign directory is named twice")
    t0 = time.perf_counter()
    jobs_ = [(str(p), params_spec, tuple(effects), fit, raw_displacement) for p in paths]
    with make_runner(scheduler, jobs, n_items=len(jobs_)) as runner:
        where = runner.describe()
        results = runner.map(_validate_campaign, jobs_)
    return {"command": "validate", "fleet": True, "paths": [str(p) for p in paths], "campaigns": results,
            "summary": fleet_summary(results), "ran": where, "timing": {"total_s": time.perf_counter() - t0}}


def format_fleet(out: Mapping[str, Any]) -> str:
    """The table ``validate --fleet`` prints after each campaign's own report."""
    chans = [c for c in CHANNELS if any(c in row["nrmse"] for row in out["summary"])]
    head = f"{'campaign':<40} {'tests':>5}" + "".join(f" {c + ' NRMSE':>14}" for c in chans) + "  notes"
    lines = [f"fleet: {len(out['summary'])} campaigns, validated {out['ran']}", "", head, "-" * len(head)]
    for row in out["summary"]:
        cells = "".join(f" {row['nrmse'][c]:14.4f}" if row["nrmse"].get(c) is not None else f" {'-':>14}"
                        for c in chans)
        lines.append(f"{row['path'][-40:]:<40} {row['tests']:>5}{cells}  {row['notes']}")
    return "\n".join(lines)


def _fleet_text(out: Mapping[str, Any]) -> str:
    """Each campaign's report, then the fleet's table."""
    parts = [f"== {res['paths'][0]}\n{format_report(res)}\n" for res in out["campaigns"]]
    return "\n".join([*parts, format_fleet(out)])


def main(args: argparse.Namespace) -> int:
    quiet = bool(getattr(args, "quiet", False))
    spec = getattr(args, "params", "identified") or "identified"
    effects = names_of(getattr(args, "effects", ""))
    fit = not getattr(args, "no_fit", False)
    raw = bool(getattr(args, "raw_displacement", False))
    if getattr(args, "fleet", False):
        out = run_fleet(list(args.paths), spec, effects, fit=fit, raw_displacement=raw,
                        scheduler=getattr(args, "scheduler", None), jobs=getattr(args, "jobs", None))
        report = _fleet_text
    else:
        out = run_validate(list(args.paths), spec, effects, fit=fit, progress=not quiet, raw_displacement=raw)
        report = format_report
    out = _clean(out)
    if getattr(args, "json", None):
        atomic_write_text(args.json, json.dumps(out, indent=1, allow_nan=False) + "\n")
    print(report(out))
    if getattr(args, "json", None):
        print(f"\nwrote {args.json}")
    sys.stdout.flush()
    return 0
