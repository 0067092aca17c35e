"""``mr-strut drop``: the landing-impact sweep (ROS-free; docs/drop.md).

Over sink speeds x upper masses (the lab gear of ``mr_strut_model.drop.gear``), each drop is run

* passive at each of a grid of fixed currents;
* with the drop absorber (:mod:`.drop_laws`) in the loop as the rig has it: one update per 1 ms
  DAQ frame, the command at the coil one sample (0.1 ms) later, the transducers' noise on its
  readings, the strut's 1.8 ms yield-stress lag and the controller's compensation of it;
* with the ideal absorber, the bound: the same law lag-free (the strut's yield stress follows the
  current at once), noise-free, every 0.1 ms, no transport delay;
* and, for what the lag costs, with the strut's lag at 0, 1.8 and 5 ms, the compensator set to
  that lag and on, or off.

The design point is the limit landing (the heaviest mass at the highest sink speed: a gear is
sized for it): the passive current that is best there is then run off it.  JSON and figures go
to one new directory (``outputs``: never over an existing path without ``--force``, and then only
over this command's own earlier output).  SI units.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

from mr_strut_model.drop.gear import GearConfig, lab_gear
from mr_strut_model.drop.merit import merit
from mr_strut_model.drop.simulate import DropRun, DropSettings, constant_current, simulate_drop
from mr_strut_model.drop.struts import ModelStrut
from mr_strut_model.params import ConfigError, ParameterSet
from mr_strut_model.strut import StrutModel

from .drop_laws import StaticForce, drop_config, drop_law

GENERATOR = "mr-strut drop"
SINK_SPEEDS_M_S = (0.4, 0.6, 0.8, 1.0, 1.2, 1.4)
UPPER_MASSES_KG = (100.0, 200.0)
PASSIVE_CURRENTS_A = (0.0, 0.5, 1.0, 1.5, 2.0, 2.39)
LAGS_S = (0.0, 1.8e-3, 5.0e-3)
EFFICIENCY_GOAL = 0.85
# the loop as the rig has it (hw twin config: 2 kPa and 1 kPa transducer noise; 10-sample frames
# at 10 kHz; lockstep: the command acts from the next sample)
RIG = DropSettings(control_period_s=1.0e-3, delay_s=1.0e-4, noise_p_fluid_pa=2000.0, noise_p_gas_pa=1000.0)
IDEAL = DropSettings(control_period_s=1.0e-4, delay_s=0.0)


@dataclass(frozen=True)
class Strategy:
    """How one drop is controlled: ``passive`` at current_a, or the ``absorber`` on a strut with
    lag lag_s, compensated or not, in the rig's loop or the ideal one."""

    kind: str
    current_a: float = 0.0
    lag_s: float = 1.8e-3
    compensate: bool = True
    ideal: bool = False

    @property
    def label(self) -> str:
        if self.kind == "passive":
            return f"passive {self.current_a:g} A"
        if self.ideal:
            return "ideal absorber"
        return f"absorber, lag {self.lag_s * 1e3:g} ms, " + ("compensated" if self.compensate else "uncompensated")


def run_drop(model: StrutModel, gear: GearConfig, strategy: Strategy, gas: StaticForce | None = None,
             controller_model: StrutModel | None = None) -> DropRun:
    """One drop of ``gear`` on the strut ``model`` (the truth) under ``strategy``; the absorber
    inverts ``controller_model`` (default: the truth itself), whose static force ``gas`` is when
    tabulated once for many drops."""
    if strategy.kind == "passive":
        return simulate_drop(ModelStrut(model), gear, constant_current(strategy.current_a), RIG)
    lag = 0.0 if strategy.ideal else strategy.lag_s
    cfg = drop_config(gear.upper_mass_kg, lag_s=lag, compensate=strategy.compensate and not strategy.ideal)
    law, _ = drop_law(controller_model or model, cfg, gear.net_weight_n, gas)
    return simulate_drop(ModelStrut(model, lag_s=lag), gear, law, IDEAL if strategy.ideal else RIG)


def strategies(currents: Sequence[float], lags: Sequence[float]) -> list[Strategy]:
    out = [Strategy("passive", current_a=c) for c in currents]
    out.append(Strategy("absorber", ideal=True))
    for lag in lags:
        out.append(Strategy("absorber", lag_s=lag, compensate=True))
        if lag > 0.0:
            out.append(Strategy("absorber", lag_s=lag, compensate=False))
    if not any(s.kind == "absorber" and not s.ideal and s.lag_s == 1.8e-3 and s.compensate for s in out):
        out.append(Strategy("absorber", lag_s=1.8e-3, compensate=True))
    return out


def sweep(ps: ParameterSet, masses_kg: Sequence[float] = UPPER_MASSES_KG, speeds_m_s: Sequence[float] = SINK_SPEEDS_M_S,
          currents_a: Sequence[float] = PASSIVE_CURRENTS_A, lags_s: Sequence[float] = LAGS_S,
          keep: Callable[[GearConfig, Strategy], bool] | None = None,
          progress: Callable[[str], None] | None = None) -> dict:
    """Every strategy at every design point: {"points": [...], "runs": {(i, label): DropRun}}
    (runs only where ``keep`` says, for the figures)."""
    model = StrutModel(ps)
    gas = StaticForce(model)
    plan = strategies(currents_a, lags_s)
    points = []
    runs: dict[tuple[int, str], DropRun] = {}
    for m1 in masses_kg:
        for v0 in speeds_m_s:
            gear = lab_gear(m1, v0)
            i = len(points)
            res: dict[str, dict] = {}
            for s in plan:
                run = run_drop(model, gear, s, gas)
                res[s.label] = merit(run).as_dict()
                if keep is not None and keep(gear, s):
                    runs[(i, s.label)] = run
            points.append({"upper_mass_kg": m1, "lower_mass_kg": gear.lower_mass_kg, "sink_speed_m_s": v0,
                           "impact_energy_j": gear.impact_energy_j, "results": res})
            if progress:
                progress(f"m1 {m1:g} kg, v0 {v0:g} m/s done")
    return {"points": points, "runs": runs, "strategies": plan}


def _ok(r: dict) -> bool:
    return not r["bottomed"] and r["efficiency"] >= EFFICIENCY_GOAL


def summarise(points: list[dict], currents_a: Sequence[float]) -> dict:
    """What the sweep shows (docs/drop.md): the absorber's worst point, the passive current best at
    the design point and where it falls short off it, the best passive current per point, the
    single passive current with the best worst case, and what the lag and its compensation do."""
    absorber = Strategy("absorber").label
    design = max(range(len(points)), key=lambda i: (points[i]["upper_mass_kg"], points[i]["sink_speed_m_s"]))

    def passive(i: int, c: float) -> dict:
        return points[i]["results"][Strategy("passive", current_a=c).label]

    def score(r: dict) -> float:  # a bottomed drop is a failure: it never counts as efficient
        return -math.inf if r["bottomed"] else r["efficiency"]

    best_at = [max(currents_a, key=lambda c, i=i: score(passive(i, c))) for i in range(len(points))]
    i_design = best_at[design]
    rows = []
    for i, p in enumerate(points):
        a = p["results"][absorber]
        d = passive(i, i_design)
        b = passive(i, best_at[i])
        rows.append({"upper_mass_kg": p["upper_mass_kg"], "sink_speed_m_s": p["sink_speed_m_s"],
                     "absorber_efficiency": a["efficiency"], "absorber_bottomed": a["bottomed"],
                     "absorber_peak_force_n": a["peak_force_n"],
                     "design_current_efficiency": d["efficiency"], "design_current_bottomed": d["bottomed"],
                     "design_current_peak_force_n": d["peak_force_n"],
                     "design_current_shortfall": max(EFFICIENCY_GOAL - d["efficiency"], 0.0) if not d["bottomed"]
                     else None,
                     "best_passive_current_a": best_at[i], "best_passive_efficiency": b["efficiency"],
                     "best_passive_peak_force_n": b["peak_force_n"]})
    worst = {c: min(score(passive(i, c)) for i in range(len(points))) for c in currents_a}
    single = max(currents_a, key=lambda c: worst[c])
    lag_rows = {}
    for lab in sorted(points[0]["results"]):
        if lab.startswith("absorber") or lab == "ideal absorber":
            effs = [p["results"][lab]["efficiency"] for p in points]
            lag_rows[lab] = {"min_efficiency": min(effs), "mean_efficiency": sum(effs) / len(effs),
                             "mean_peak_force_n": sum(p["results"][lab]["peak_force_n"] for p in points) / len(points),
                             "bottomed": sum(bool(p["results"][lab]["bottomed"]) for p in points)}
    off = [r for r in rows if r["design_current_bottomed"] or r["design_current_efficiency"] < EFFICIENCY_GOAL]
    return {
        "efficiency_goal": EFFICIENCY_GOAL,
        "design_point": {"upper_mass_kg": points[design]["upper_mass_kg"],
                         "sink_speed_m_s": points[design]["sink_speed_m_s"], "best_passive_current_a": i_design},
        "absorber_min_efficiency": min(r["absorber_efficiency"] for r in rows),
        "absorber_bottomed": sum(bool(r["absorber_bottomed"]) for r in rows),
        "absorber_meets_goal": all(_ok(p["results"][absorber]) for p in points),
        "design_current_points_short": len(off),
        "design_current_min_efficiency": min(r["design_current_efficiency"] for r in rows),
        "single_best_passive_current_a": single,
        # None: it bottoms somewhere
        "single_best_passive_worst_efficiency": worst[single] if worst[single] > -math.inf else None,
        "points": rows,
        "lag": lag_rows,
    }


def table_lines(summary: dict) -> list[str]:
    """The sweep's table: per point, the absorber against the design point's passive current and
    the best passive current there."""
    d = summary["design_point"]
    lines = [f"design point (limit landing): m1 {d['upper_mass_kg']:g} kg at {d['sink_speed_m_s']:g} m/s; "
             f"the best passive current there is {d['best_passive_current_a']:g} A",
             f"{'m1 kg':>6} {'v0 m/s':>6} | {'absorber eta':>12} {'F kN':>6} | {'passive@design eta':>18} {'F kN':>6} "
             f"{'short':>6} | {'best passive A':>14} {'eta':>6} {'F kN':>6}"]
    for r in summary["points"]:
        de = "bottoms" if r["design_current_bottomed"] else f"{r['design_current_efficiency']:.3f}"
        short = "fail" if r["design_current_shortfall"] is None else (
            f"{r['design_current_shortfall']:.3f}" if r["design_current_shortfall"] > 0 else "-")
        ae = ("bottoms " if r["absorber_bottomed"] else "") + f"{r['absorber_efficiency']:.3f}"
        lines.append(f"{r['upper_mass_kg']:6g} {r['sink_speed_m_s']:6g} | "
                     f"{ae:>12} {r['absorber_peak_force_n'] / 1e3:6.2f} | "
                     f"{de:>18} {r['design_current_peak_force_n'] / 1e3:6.2f} {short:>6} | "
                     f"{r['best_passive_current_a']:14g} {r['best_passive_efficiency']:6.3f} "
                     f"{r['best_passive_peak_force_n'] / 1e3:6.2f}")
    lines.append(f"absorber: efficiency >= {summary['absorber_min_efficiency']:.3f} at every point, "
                 f"bottomed {summary['absorber_bottomed']} times")
    lines.append(f"passive at the design point's {d['best_passive_current_a']:g} A: short of "
                 f"{summary['efficiency_goal']:.2f} (or bottoming) at {summary['design_current_points_short']} of "
                 f"{len(summary['points'])} points, lowest efficiency {summary['design_current_min_efficiency']:.3f}")
    w = summary["single_best_passive_worst_efficiency"]
    lines.append("the single passive current with the best worst case: "
                 f"{summary['single_best_passive_current_a']:g} A, "
                 f"worst efficiency {'bottoms' if w is None else f'{w:.3f}'}")
    lines.append("what the lag costs (over the sweep):")
    for lab, r in summary["lag"].items():
        lines.append(f"  {lab:<42} min eta {r['min_efficiency']:.3f}  mean eta {r['mean_efficiency']:.3f}  "
                     f"mean peak {r['mean_peak_force_n'] / 1e3:.3f} kN  bottomed {r['bottomed']}")
    return lines


def _floats(text: str, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ConfigError(f"--{what} {text!r}: not a comma-separated list of numbers") from None
    if not vals or not all(math.isfinite(v) and v >= 0.0 for v in vals):
        raise ConfigError(f"--{what} {text!r}: needs finite values >= 0")
    return vals


def main(a: argparse.Namespace) -> int:
    """``mr-strut drop`` (arguments from mr_strut_model.cli)."""
    from mr_strut_model import outputs
    from mr_strut_model.drop.figures import write_figures
    from mr_strut_model.effects import names_of
    from mr_strut_model.params import load_parameter_set

    masses = _floats(a.masses, "masses")
    speeds = _floats(a.sink_speeds, "sink-speeds")
    currents = _floats(a.currents, "currents")
    if any(m <= 0.0 for m in masses) or any(v <= 0.0 for v in speeds):
        raise ConfigError("--masses and --sink-speeds need values > 0")
    ps = load_parameter_set(a.params, names_of(a.effects))
    if any(c > ps["i_max_a"] for c in currents):
        raise ConfigError(f"--currents: above the current limit i_max_a = {ps['i_max_a']:g} A")
    outputs.plan(a.out, "dir", inputs=a.param_inputs, force=a.force, owner=outputs.owned_by_marker(GENERATOR),
                 command="drop")
    design = (max(masses), max(speeds))
    low = (min(masses), min(speeds))
    t0 = time.perf_counter()

    def keep(gear: GearConfig, s: Strategy) -> bool:
        at = (gear.upper_mass_kg, gear.sink_speed_m_s)
        return at in (design, low) and (s.kind == "passive" or s.ideal or (s.lag_s == 1.8e-3 and s.compensate))

    say = None if a.quiet else (lambda msg: print(msg, flush=True))
    res = sweep(ps, masses, speeds, currents, LAGS_S, keep=keep, progress=say)
    wall = time.perf_counter() - t0
    summary = summarise(res["points"], currents)
    stage = outputs.stage_directory(a.out, marker=GENERATOR, command="drop")
    doc = {"generator": GENERATOR, "params": str(a.params), "effects": list(ps.effects),
           "settings": {"rig": asdict(RIG), "ideal": asdict(IDEAL)},
           "strategies": [asdict(s) | {"label": s.label} for s in res["strategies"]],
           "points": res["points"], "summary": summary, "wall_time_s": wall,
           "drops": len(res["points"]) * len(res["strategies"])}
    (stage.path / "drop.json").write_text(json.dumps(doc, indent=1, default=_json_default) + "\n", encoding="utf-8")
    lines = table_lines(summary)
    (stage.path / "table.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    write_figures(stage.path, res["points"], res["runs"], summary, design, low)
    stage.commit()
    print("\n".join(lines))
    print(f"wrote {a.out}: drop.json, table.txt and figures ({doc['drops']} drops, {wall:.1f} s)")
    return 0


def _json_default(o: object) -> object:
    return str(o)
