"""Speed of the identification (target: < 20 s on the reference campaign, 2 cores).

Builds the reference campaign (``paper_campaign()``, about 43 s of rig time at 10 kHz) measured
on a twin whose baseline parameters are moved 10-20 % from ``identified`` (plus sensor noise),
then in the same process times

* the baselines: one full campaign simulation at the reference 25 us step on one thread, and
  at the fit step (100 us at beta ~ 0.3 GPa) on one thread and on all threads;
* ``identify()`` from the ``initial`` parameters: the staged estimates, the current-step stage
  and the output-error refinement, with the number of simulations it needed,

and prints the wall times, each as a ratio to the one-campaign baseline, the recovered
parameters against the truth, and PASS/FAIL against the 20 s target.
Usage: python bench/bench_identify.py [--workers N] [--json FILE] [--hidden minor_loss:k_minor=2.0]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src" / "mr_strut_model"))

import numpy as np  # noqa: E402

from mr_strut_model.excitation import paper_campaign  # noqa: E402
from mr_strut_model.params import load_parameter_set  # noqa: E402
from mr_strut_model.workbench.identify import fit_step_s, identify, simulate_runs  # noqa: E402

MOVED = {"mu_pa_s": 0.14 * 1.15, "tau_y_1a_pa": 43e3 * 0.85, "beta_pa": 0.3e9 * 1.2, "va0_m3": 66e-6 * 0.88,
         "m_poly": 1.33 * 1.1, "tau_m_s": 1.8e-3 * 1.2}
TARGET_S = 20.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=None, help="simulation threads (default: cores, <= 4)")
    ap.add_argument("--json", default=None, help="write the figures here")
    ap.add_argument("--hidden", default="", help="an effect hidden in the truth, e.g. minor_loss:k_minor=2.0")
    a = ap.parse_args()
    if a.workers:
        os.environ["MR_STRUT_WORKERS"] = str(a.workers)
    effects: list[str] = []
    extra: dict[str, float] = {}
    if a.hidden:
        name, _, sets = a.hidden.partition(":")
        effects = [name]
        extra = {k: float(v) for k, v in (kv.split("=") for kv in sets.split(",") if kv)}
    truth = load_parameter_set("identified", effects=effects, overrides={**MOVED, **extra})
    runs = paper_campaign()
    sim_s = sum(r.duration_s for r in runs)
    simulate_runs(truth, runs[:1], workers=1)  # compile / load the kernel outside the timings
    t0 = time.perf_counter()
    preds = simulate_runs(truth, runs, workers=1)
    base_ref = time.perf_counter() - t0
    rng = np.random.default_rng(5)
    for r in runs:
        p = preds[r.name]
        r.p_fluid_pa = p.p_fluid_pa + rng.normal(0, 5e3, r.n)
        r.p_gas_pa = p.p_gas_pa + rng.normal(0, 5e3, r.n)
        r.force_n = p.force_n + rng.normal(0, 10.0, r.n)
    step = fit_step_s(truth, runs)
    t0 = time.perf_counter()
    simulate_runs(truth, runs, max_step_s=step, workers=1)
    base_fit = time.perf_counter() - t0
    t0 = time.perf_counter()
    simulate_runs(truth, runs, max_step_s=step)
    base_fit_par = time.perf_counter() - t0

    t0 = time.perf_counter()
    res = identify(runs, load_parameter_set("initial"), progress=sys.stderr.isatty())
    total = time.perf_counter() - t0
    tm = res.timing
    rows = [
        ("one campaign simulation, 25 us step, 1 thread (baseline)", base_ref),
        (f"one campaign simulation, {step * 1e6:.0f} us fit step, 1 thread", base_fit),
        (f"one campaign simulation, {step * 1e6:.0f} us fit step, all threads", base_fit_par),
        ("identify: algebraic stages (dP-v, beta, va0, m)", tm.get("algebraic_stages_s", 0.0)),
        ("identify: current-step stage (tau_m, 1-D output error)", tm.get("current_step_stage_s", 0.0)),
        ("identify: bounded-influence test weights (1 simulation)", tm.get("robust_weights_s", 0.0)),
        ("identify: refinement least squares", tm.get("least_squares_s", 0.0)),
        ("identify: final Jacobian / standard errors", tm.get("final_jacobian_s", 0.0)),
        ("identify: total", total),
    ]
    print(f"truth: identified moved 10-20 %, hidden effects: {', '.join(effects) or 'none'}")
    print(f"reference campaign: {len(runs)} tests, {sim_s:.1f} s of rig time at 10 kHz; "
          f"{os.cpu_count()} cores; load {os.getloadavg()[0]:.2f}")
    print(f"{'phase':<62} {'wall s':>8} {'x baseline':>11}")
    for label, s in rows:
        print(f"{label:<62} {s:8.2f} {s / base_ref:11.2f}")
    print(f"refinement: {tm.get('simulations', 0)} test simulations = "
          f"{tm.get('simulated_s', 0.0) / sim_s:.1f} campaign equivalents of rig time, "
          f"{tm.get('simulation_wall_s', 0.0):.2f} s of simulation wall time; "
          f"{res.stages['refine']['nfev']} residual evaluations, "
          f"{res.stages['refine']['n_fd_jacobians']} finite-difference Jacobians")
    print(f"{'parameter':<14} {'truth':>11} {'identified':>11} {'error %':>8} {'z':>6}")
    errs = {}
    for n in MOVED:
        e = (res.params[n] - truth[n]) / truth[n]
        errs[n] = e
        z = abs(res.params[n] - truth[n]) / res.stderr[n] if res.stderr.get(n) else float("nan")
        print(f"{n:<14} {truth[n]:11.4g} {res.params[n]:11.4g} {100 * e:8.3f} {z:6.2f}")
    ok = total < TARGET_S
    print(f"identification {total:.2f} s vs target {TARGET_S:.0f} s: {'PASS' if ok else 'FAIL'} "
          f"({total / base_ref:.1f} x one 25 us campaign simulation)")
    if a.json:
        Path(a.json).write_text(json.dumps({"total_s": total, "baseline_s": base_ref, "rows": rows,
                                            "timing": tm, "errors": errs}, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
