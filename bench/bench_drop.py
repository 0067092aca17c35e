"""The drop sweep's wall time against one drop simulation in the same run (``mr-strut drop``'s
default sweep: 2 masses x 6 sink speeds x 12 strategies).

One drop: the semi-active absorber at the design point (200 kg at 1.4 m/s, the rig's loop, the
strut's 1.8 ms lag), timed as the best of ``--repeat``.  Then the sweep as ``mr-strut drop`` runs
it, without the figures.  Prints both wall times, the drops in the sweep, the ratio sweep / one
drop and the ratio per drop (above 1: the sweep's drops are on average dearer than the design
point's), and the simulated time per wall second of the one drop ("x real time").

Usage: python bench/bench_drop.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src" / p) for p in ("mr_strut_model", "mr_strut_controller")]

from mr_strut_controller.drop_sweep import (  # noqa: E402
    LAGS_S,
    PASSIVE_CURRENTS_A,
    SINK_SPEEDS_M_S,
    UPPER_MASSES_KG,
    Strategy,
    run_drop,
    strategies,
    sweep,
)
from mr_strut_model.drop.gear import lab_gear  # noqa: E402
from mr_strut_model.params import load_parameter_set  # noqa: E402
from mr_strut_model.strut import StrutModel  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    ps = load_parameter_set("identified")
    model = StrutModel(ps)
    gear = lab_gear(max(UPPER_MASSES_KG), max(SINK_SPEEDS_M_S))
    absorber = Strategy("absorber", lag_s=1.8e-3, compensate=True)
    run_drop(model, gear, absorber)  # compile (or load) the kernel's right-hand side first
    one = []
    for _ in range(max(1, a.repeat)):
        t0 = time.perf_counter()
        run = run_drop(model, gear, absorber)
        one.append(time.perf_counter() - t0)
    t_one = min(one)
    simulated = float(run.time_s[-1])
    t0 = time.perf_counter()
    res = sweep(ps, UPPER_MASSES_KG, SINK_SPEEDS_M_S, PASSIVE_CURRENTS_A, LAGS_S)
    t_sweep = time.perf_counter() - t0
    n = len(res["points"]) * len(strategies(PASSIVE_CURRENTS_A, LAGS_S))
    print(f"one drop (absorber at the design point, {run.steps} RK4 steps, {simulated * 1e3:.0f} ms simulated): "
          f"{t_one:.3f} s ({simulated / t_one:.2f} x real time)")
    print(f"sweep: {n} drops in {t_sweep:.1f} s")
    print(f"ratio sweep / one drop: {t_sweep / t_one:.0f} (for {n} drops: {t_sweep / t_one / n:.2f} per drop)")
    print("on a cluster: not measured (no cluster here); the sweep's drops are independent, each single-threaded")
    return 0


if __name__ == "__main__":
    sys.exit(main())
