"""Garbage-collection pauses in a live node's loop, with the start-up heap frozen against the
baseline without (target: no missed period; the controller's stale timeout is 50 ms).

Each case runs in a fresh process that imports and builds what the observer node does (rclpy,
the numba kernels, the model, the EKF), then feeds the observer ``--seconds`` of 10 kHz frames
(10 samples each, the stationary test replayed back to back) and times every collection with a
gc callback.  ``frozen`` calls ``observer_node.freeze_startup_heap()`` before the frames, as
``run_node`` does for every node; ``baseline`` does not.  Prints, per case, the full (generation
2) collections, their longest pause, the longest pause of any collection, and the ratio
baseline / frozen of the longest pause.

Usage: python bench/bench_gc.py [--seconds 120]
"""

from __future__ import annotations

import argparse
import gc
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = [str(ROOT / "src" / p) for p in ("mr_strut_model", "mr_strut_hw", "mr_strut_controller")]


def case(freeze: bool, seconds: float) -> dict:
    sys.path[:0] = SRC
    import numpy as np
    import rclpy  # noqa: F401  (the node's heap: rclpy and its messages are imported there too)

    from mr_strut_model import excitation, frames
    from mr_strut_model.observer import Observer, ObserverConfig
    from mr_strut_model.observer_node import CONFIG_DIR, freeze_startup_heap
    from mr_strut_model.params import load_parameter_set
    from mr_strut_model.strut import StrutModel

    obs = Observer.from_config(ObserverConfig.from_yaml(CONFIG_DIR / "observer.yaml"))
    obs.warm_up()
    run = excitation.paper_campaign()[0]
    pred = StrutModel(load_parameter_set("identified")).simulate(run.time_s, run.displacement_m,
                                                                 run.velocity_m_s, run.current_a)
    cols = {"time_s": run.time_s, "sample_index": np.arange(run.n, dtype=float), "displacement_m": run.displacement_m,
            "velocity_m_s": run.velocity_m_s, "current_a": run.current_a, "current_cmd_a": run.current_a,
            "p_fluid_pa": pred.p_fluid_pa, "p_gas_pa": pred.p_gas_pa, "force_n": pred.force_n,
            "x_demand_m": run.displacement_m}
    base = np.vstack([cols[c] for c in frames.DAQ_CHANNELS])
    heap = len(gc.get_objects())
    frozen = freeze_startup_heap() if freeze else 0
    pauses: list[tuple[int, float]] = []
    t0 = [0.0]

    def on_gc(phase: str, info: dict) -> None:
        if phase == "start":
            t0[0] = time.perf_counter()
        else:
            pauses.append((info["generation"], time.perf_counter() - t0[0]))

    gc.callbacks.append(on_gc)
    n_frames = int(seconds * 1000)
    per_rep = (run.n - 10) // 10
    c0 = time.process_time()
    for f in range(n_frames):
        rep, j = divmod(f, per_rep)
        blk = base[:, 10 * j:10 * j + 10].copy()
        blk[0] += rep * (run.duration_s + 1.0)
        blk[1] += rep * run.n
        obs.process_message(*frames.pack(frames.DAQ_CHANNELS, blk), "daq/frames")
    cpu = time.process_time() - c0
    gc.callbacks.remove(on_gc)
    full = [p for g, p in pauses if g == 2]
    return {"startup_objects": heap, "frozen": frozen, "collections": len(pauses), "full_collections": len(full),
            "full_max_ms": 1e3 * max(full, default=0.0), "any_max_ms": 1e3 * max((p for _, p in pauses), default=0.0),
            "cpu_s": cpu, "frames": n_frames}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0, help="seconds of 1 kHz frames per case (default 120)")
    ap.add_argument("--case", choices=["baseline", "frozen"], default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.case:
        print(json.dumps(case(a.case == "frozen", a.seconds)))
        return 0
    res = {}
    for name in ("baseline", "frozen"):
        out = subprocess.run([sys.executable, __file__, "--case", name, "--seconds", str(a.seconds)],
                             capture_output=True, text=True, check=True, cwd=ROOT)
        res[name] = json.loads(out.stdout.strip().splitlines()[-1])
        r = res[name]
        print(f"{name}: {r['frames']} frames ({r['cpu_s']:.1f} s CPU), {r['startup_objects']} objects at start-up, "
              f"{r['frozen']} frozen; {r['collections']} collections, {r['full_collections']} full, longest full "
              f"{r['full_max_ms']:.2f} ms, longest of any {r['any_max_ms']:.2f} ms")
    b, f = res["baseline"], res["frozen"]
    print(f"longest pause baseline / frozen: {b['any_max_ms'] / max(f['any_max_ms'], 1e-3):.1f} "
          f"(controller stale timeout 50 ms, hw watchdog 100 ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
