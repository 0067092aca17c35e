"""Speed of the strut model on the paper campaign, side by side with SciPy LSODA.

Simulates every test of ``paper_campaign()`` (about 43 s of rig time, 10 kHz output, RK4 at
25 us internal steps) with the numba kernel on one core, then the same tests with the
independent SciPy implementation (``solve_ivp`` LSODA, rtol 1e-6), and prints: kernel speed
in multiples of real time, the wall-time ratio LSODA / kernel, the agreement (NRMSE per channel),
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
from mr_strut_model.strut import StrutModel  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--lsoda-tests", type=int, default=0, help="run LSODA on only the first N tests (0 = all)")
    ap.add_argument("--params", default="identified")
    a = ap.parse_args()
    ps = load_parameter_set(a.params)
    runs = paper_campaign()
    model = StrutModel(ps)
    r0 = runs[1]
    model.simulate(r0.time_s[:50], r0.displacement_m[:50], r0.velocity_m_s[:50], r0.current_a[:50])  # compile
    rig_s = sum(r.duration_s for r in runs)
    t0 = time.perf_counter()
    c0 = time.process_time()
    preds = [model.simulate(r.time_s, r.displacement_m, r.velocity_m_s, r.current_a) for r in runs]
    kernel_cpu_s = time.process_time() - c0
    kernel_s = time.perf_counter() - t0
    n_sub = model.n_sub(r0.time_s)
    # right-hand-side evaluations: 4 RK4 stages per internal step (the output evaluation of a
    # sample is the first stage of the next step) and one at the start of each run
    n_rhs = sum(4 * model.n_sub(r.time_s) * (r.time_s.size - 1) + 1 for r in runs)
    print(f"campaign: {len(runs)} tests, {rig_s:.1f} s of rig time at 10 kHz, internal step "
          f"{1e6 * 1e-4 / n_sub:.0f} us, {4 * n_sub} RHS evaluations per sample ({n_rhs / 1e6:.2f} M)")
    print(f"kernel (numba RK4): {kernel_s:.2f} s wall = {rig_s / kernel_s:.0f} x real time (target >= 500 x); "
          f"CPU {kernel_cpu_s:.2f} s = {rig_s / kernel_cpu_s:.0f} x real time, {1e9 * kernel_cpu_s / n_rhs:.0f} ns "
          f"per RHS evaluation")
    subset = runs[: a.lsoda_tests] if a.lsoda_tests else runs
    sub_rig = sum(r.duration_s for r in subset)
    sub_kernel = sum(kernel_s * r.duration_s / rig_s for r in subset)
    t0 = time.perf_counter()
    worst = {"p_fluid": 0.0, "p_gas": 0.0, "force": 0.0}
    for r, pr in zip(subset, preds):
        ref = simulate_lsoda(ps, r.time_s, r.displacement_m, r.velocity_m_s, r.current_a, rtol=1e-6)
        for ch in worst:
            y = ref[ch]
            e = float(np.linalg.norm(y - pr.channel(ch)) / max(np.linalg.norm(y - y.mean()), 1e-9))
            worst[ch] = max(worst[ch], e)
    lsoda_s = time.perf_counter() - t0
    print(f"scipy solve_ivp LSODA rtol 1e-6 on {len(subset)} tests ({sub_rig:.1f} s rig): {lsoda_s:.1f} s wall = "
          f"{sub_rig / lsoda_s:.2f} x real time")
    print(f"ratio LSODA / kernel wall time: {lsoda_s / sub_kernel:.0f}")
    print("agreement, worst NRMSE per channel over the tests: "
          + ", ".join(f"{k} {100 * v:.3f} %" for k, v in worst.items()))
    print(f"peak memory (ru_maxrss): {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
