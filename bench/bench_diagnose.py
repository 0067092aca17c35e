"""Speed of the diagnosis and the report (targets: diagnosis over all nine effects < 120 s,
report < 30 s, on the reference campaign, 2 cores).

Reference campaign: the paper's campaign (``paper_campaign()``, 30 tests, ~43 s of rig time at
10 kHz) measured on a twin with the baseline moved 10-20 % from ``identified``, a hidden minor
loss (K = 2.5) and transducer noise.  In the same process it times

* the baseline: one full-campaign simulation at the fit step on one core (the unit every stage
  is counted in), and
* ``diagnose()`` from ``identified`` over all nine effects, with its own breakdown (baseline
  fit, nuisance Jacobians, effect signatures, score tests, refits) and simulation count, and
* ``write_report()`` for the diagnosis ladder (simulating each rung and drawing the figures),

then prints each as wall time and as a ratio to the one-simulation baseline, with PASS/FAIL.

The overhead of what the diagnosis says about a misfit (``verdict.unexplained`` and
``verdict.clues``, target: <= 1.20 x the diagnosis without them) is timed on a misfit campaign:
the same campaign with a 3 ms first-order lag on the measured p_fluid, which no effect of the
library models, so the final model leaves p_fluid above the noise and the clues are computed.
It is diagnosed twice in the same process, with the clues and with ``clues=False``.  The ratio
judged is the one inside the diagnosis with them: its wall time over that time less the
remainder's and the clues' own (``settings.timing_s``), which no load on the machine between two
runs can move.  The wall-time ratio of the two runs (the second less its remainder) is printed
beside it; on a shared machine it varies from run to run by more than the clues cost.
Usage: python bench/bench_diagnose.py [--compact] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src" / "mr_strut_model"))

from mr_strut_model.excitation import paper_campaign  # noqa: E402
from mr_strut_model.params import load_parameter_set  # noqa: E402
from mr_strut_model.workbench import demo, diagnose, report  # noqa: E402
from mr_strut_model.workbench import sensitivity as S  # noqa: E402

DIAGNOSE_TARGET_S = 120.0
REPORT_TARGET_S = 30.0
CLUES_RATIO_TARGET = 1.20
MISFIT_LAG_S = 3e-3      # first-order lag on the misfit campaign's p_fluid


def lagged_p_fluid(runs: list, tau_s: float) -> list:
    """The runs with their measured p_fluid through a first-order lag of tau_s [s]."""
    from dataclasses import replace

    from mr_strut_model.workbench.clues import lagged

    return [replace(r, p_fluid_pa=lagged(r.p_fluid_pa, r.time_s, tau_s)) for r in runs]


def clues_overhead(meas: list, start: object) -> dict:
    """Wall times [s] of the diagnosis of a misfit campaign with and without its remainder and clues."""
    misfit = lagged_p_fluid(meas, MISFIT_LAG_S)
    t0 = time.perf_counter()
    with_clues = diagnose.diagnose(misfit, start)
    t_with = time.perf_counter() - t0
    t0 = time.perf_counter()
    without = diagnose.diagnose(misfit, start, clues=False)
    t_without = time.perf_counter() - t0 - without["settings"]["timing_s"].get("remainder", 0.0)
    tm = with_clues["settings"]["timing_s"]
    own = tm.get("remainder", 0.0) + tm.get("clues", 0.0)
    return {"with_s": t_with, "without_s": t_without, "ratio": t_with / (t_with - own),
            "ratio_two_runs": t_with / t_without,
            "remainder_s": tm.get("remainder", 0.0), "clues_s": tm.get("clues", 0.0),
            "unexplained": [u["channel"] for u in with_clues["verdict"]["unexplained"]],
            "clues": [(c["channel"], c["family"], c["share"]) for c in with_clues["verdict"]["clues"]],
            "same_verdict": with_clues["verdict"]["missing"] == without["verdict"]["missing"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--compact", action="store_true", help="the demo's compact campaign instead of the full one")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    runs = demo.compact_campaign() if a.compact else paper_campaign()
    truth = demo.truth_parameters(["minor_loss"])
    meas = demo.synthesize(truth, runs, seed=7)
    start = load_parameter_set("identified")
    # warm-up: compile/load every kernel the diagnosis will use (disk cache), not timed
    for e in [None, *diagnose.all_effects()]:
        ps = start if e is None else start.with_effects([e])
        S.simulate(ps, meas[:1])
    t0 = time.perf_counter()
    S.simulate(start, meas)
    t_sim = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = diagnose.diagnose(meas, start)
    t_diag = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        report.write_report(meas, Path(tmp) / "rep", diagnosis=res, start=start)
        t_rep = time.perf_counter() - t0
    print(f"campaign: {len(meas)} tests, {sum(r.duration_s for r in meas):.1f} s of rig time at 10 kHz")
    print(f"baseline: one campaign simulation (fit step, 1 core)      {t_sim:7.2f} s   1.0x")
    print(f"diagnose: all {len(res['candidates'])} effects, {res['settings']['simulations']} simulations"
          f"          {t_diag:7.2f} s  {t_diag / t_sim:5.1f}x   "
          f"{'PASS' if t_diag < DIAGNOSE_TARGET_S else 'FAIL'} (< {DIAGNOSE_TARGET_S:g} s)")
    for k, v in res["settings"]["timing_s"].items():
        print(f"    {k:<22} {v:7.2f} s  {v / t_sim:5.1f}x")
    print(f"report:   {len(res['ladder'])} models + figures                       {t_rep:7.2f} s  "
          f"{t_rep / t_sim:5.1f}x   {'PASS' if t_rep < REPORT_TARGET_S else 'FAIL'} (< {REPORT_TARGET_S:g} s)")
    print(f"verdict: missing {res['verdict']['missing']}, ambiguous {res['verdict']['ambiguous']}")
    ov = clues_overhead(meas, start)
    ok_clues = ov["ratio"] <= CLUES_RATIO_TARGET
    print(f"misfit campaign: the same with a {1e3 * MISFIT_LAG_S:g} ms lag on p_fluid; unexplained "
          f"{', '.join(ov['unexplained']) or 'none'}; {len(ov['clues'])} clues")
    for ch, fam, share in ov["clues"][:5]:
        print(f"    clue {ch:<8} {fam:<36} share {share:.2f}")
    print(f"remainder + clues: diagnosis with them {ov['with_s']:7.2f} s, of which remainder {ov['remainder_s']:.2f} s "
          f"and clues {ov['clues_s']:.2f} s; ratio {ov['ratio']:.3f}   "
          f"{'PASS' if ok_clues else 'FAIL'} (<= {CLUES_RATIO_TARGET:g})")
    print(f"    a second run with clues=False: {ov['without_s']:7.2f} s without its remainder "
          f"(two-run wall ratio {ov['ratio_two_runs']:.3f}, load-dependent)")
    if a.json:
        Path(a.json).write_text(json.dumps({"sim_s": t_sim, "diagnose_s": t_diag, "report_s": t_rep,
                                            "timing_s": res["settings"]["timing_s"],
                                            "missing": res["verdict"]["missing"], "clues_overhead": ov}, indent=2))
    return 0 if (t_diag < DIAGNOSE_TARGET_S and t_rep < REPORT_TARGET_S and ok_clues) else 1


if __name__ == "__main__":
    sys.exit(main())
