"""Speed of the strut model on the paper campaign, side by side with SciPy LSODA.

Simulates every test of ``paper_campaign()`` (about 43 s of rig time, 10 kHz output, <= 25 us
internal steps) with the numba kernel on one core, with each integrator (RK4, the default, and
two-step Adams-Bashforth), then the same tests with the independent SciPy implementation
(``solve_ivp`` LSODA, rtol 1e-6), and prints for each integrator: kernel speed in multiples of
real time, the wall-time ratio LSODA / kernel, the agreement (NRMSE per channel),
the CPU cost per right-hand-side evaluation (CPU time: robust on a shared machine) and the
peak memory (ru_maxrss).  Usage: python bench/bench_model.py [--lsoda-tests N]
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src" / "mr_strut_model"))

import numpy as np  # noqa: E402
from reference_lsoda import simulate_lsoda  # noqa: E402

from mr_strut_model.excitation import paper_campaign  # noqa: E402
from mr_strut_model.params import load_parameter_set  # noqa: E402
from mr_strut_model.strut import METHODS, StrutModel  # noqa: E402


def run_campaign(model: StrutModel, runs) -> tuple[list, float, float]:
    """Predictions, wall time [s] and CPU time [s] of the whole campaign on one core."""
    t0, c0 = time.perf_counter(), time.process_time()
    preds = [model.simulate(r.time_s, r.displacement_m, r.velocity_m_s, r.current_a) for r in runs]
    return preds, time.perf_counter() - t0, time.process_time() - c0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--lsoda-tests", type=int, default=0, help="run LSODA on only the first N tests (0 = all)")
    ap.add_argument("--params", default="identified")
    a = ap.parse_args()
    ps = load_parameter_set(a.params)
    runs = paper_campaign()
    rig_s = sum(r.duration_s for r in runs)
    r0 = runs[1]
    results = {}
    for method in METHODS:
        model = StrutModel(ps, method=method)
        model.warm_up()  # compile / load before the clock starts
        preds, wall, cpu = run_campaign(model, runs)
        n_sub = model.n_sub(r0.time_s)
        per_step = 4 if method == "rk4" else 1  # RK4: the output evaluation is the next step's first stage
        n_rhs = sum(per_step * model.n_sub(r.time_s) * (r.time_s.size - 1) + 1 for r in runs)
        results[method] = (preds, wall, cpu)
        print(f"kernel {method}: internal step {1e6 * 1e-4 / n_sub:.1f} us, {per_step * n_sub} RHS evaluations "
              f"per sample ({n_rhs / 1e6:.2f} M); {wall:.2f} s wall = {rig_s / wall:.0f} x real time "
              f"(target >= 500 x); CPU {cpu:.2f} s = {rig_s / cpu:.0f} x, {1e9 * cpu / n_rhs:.0f} ns per evaluation")
    print(f"campaign: {len(runs)} tests, {rig_s:.1f} s of rig time at 10 kHz; ab2 / rk4 speed (CPU): "
          f"{results['rk4'][2] / results['ab2'][2]:.2f}")
    subset = runs[: a.lsoda_tests] if a.lsoda_tests else runs
    sub_rig = sum(r.duration_s for r in subset)
    t0 = time.perf_counter()
    worst = {m: {"p_fluid": 0.0, "p_gas": 0.0, "force": 0.0} for m in METHODS}
    for k, r in enumerate(subset):
        ref = simulate_lsoda(ps, r.time_s, r.displacement_m, r.velocity_m_s, r.current_a, rtol=1e-6)
        for m in METHODS:
            for ch in worst[m]:
                y = ref[ch]
                e = float(np.linalg.norm(y - results[m][0][k].channel(ch)) / max(np.linalg.norm(y - y.mean()), 1e-9))
                worst[m][ch] = max(worst[m][ch], e)
    lsoda_s = time.perf_counter() - t0
    print(f"scipy solve_ivp LSODA rtol 1e-6 on {len(subset)} tests ({sub_rig:.1f} s rig): {lsoda_s:.1f} s wall = "
          f"{sub_rig / lsoda_s:.2f} x real time")
    for m in METHODS:
        sub_kernel = sum(results[m][1] * r.duration_s / rig_s for r in subset)
        print(f"{m}: ratio LSODA / kernel wall time {lsoda_s / sub_kernel:.0f}; agreement with LSODA, worst NRMSE "
              "per channel over the tests: " + ", ".join(f"{k} {100 * v:.4f} %" for k, v in worst[m].items()))
    print(f"peak memory (ru_maxrss): {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
