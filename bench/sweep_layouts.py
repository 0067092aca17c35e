"""The diagnosis on the paper's campaign in layouts no one chose (``mr_strut_model.layouts``).

For each seed a layout is drawn (hold lengths, step sizes, ramps, order, sample rate, tests joined
into long files or split over several), the truth (the paper's identified set moved 2-17 %, with
the case's hidden effect) is simulated through it and written as documented CSV files, and
``mr-strut diagnose`` runs on them.  Each line says what was hidden, what was named, what is left
unexplained, and the NRMSE of the affected channel from the baseline to the final model against
its noise floor.  Not part of ``make bench`` (minutes per case): an accuracy sweep, not a speed
figure.

Usage: python bench/sweep_layouts.py [--seeds 1,2,5] [--cases null,minor_loss,gas_heat_transfer]
                                     [--full-ranges] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src" / "mr_strut_model"))

from mr_strut_model.layouts import QUICK, Ranges, write_campaign  # noqa: E402

STRENGTH = {"minor_loss": {"k_minor": 1.8}, "gas_heat_transfer": {"tau_th_s": 2.0},
            "bypass_leakage": {"g_leak_m3_s_pa": 3e-11}, "entrained_air": {"phi_air": 0.015},
            "fluid_inertia": {"inertance_kg_m4": 1.0e6}, "sensor_offset": {"offset_fluid_pa": 25e3}}
CHANNEL = {"minor_loss": "p_fluid", "gas_heat_transfer": "p_gas", "bypass_leakage": "p_fluid",
           "entrained_air": "p_fluid", "fluid_inertia": "p_fluid", "sensor_offset": "p_fluid"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,5")
    ap.add_argument("--cases", default="null,minor_loss,gas_heat_transfer")
    ap.add_argument("--full-ranges", action="store_true", help="holds up to 5 s, steps from 1 mm, 1-20 kHz")
    ap.add_argument("--out", default=None, help="keep the campaigns and JSON here (a new directory)")
    a = ap.parse_args()
    base = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="sweep_layouts_"))
    exe = Path(sys.executable).parent / "mr-strut"
    ranges = Ranges() if a.full_ranges else QUICK
    rows = []
    for seed in [int(s) for s in a.seeds.split(",") if s]:
        for case in [c for c in a.cases.split(",") if c]:
            hidden = [] if case == "null" else [case]
            d = base / f"seed{seed}_{case}"
            info = write_campaign(d, seed, hidden, STRENGTH.get(case, {}), ranges)
            lay = info["layout"]
            t0 = time.perf_counter()
            p = subprocess.run([str(exe), "diagnose", str(d / "csv"), "--json", str(d / "diag.json"), "--quiet"],
                               capture_output=True, text=True)
            dt = time.perf_counter() - t0
            if p.returncode:
                print(f"seed {seed} {case}: exit {p.returncode}: {p.stderr.strip()[-200:]}", flush=True)
                continue
            res = json.loads((d / "diag.json").read_text())
            v = res["verdict"]
            ok = v["missing"][:1] == hidden[:1] and (hidden or not v["unexplained"])
            ch = CHANNEL.get(case, "p_fluid")
            lad = res["ladder"]
            floor = next((u["nrmse_floor"] for u in v["unexplained"] if u["channel"] == ch), None)
            print(f"seed {seed:3d} {lay['grouping']:6s} {lay['rate_hz']:6.0f} Hz holds {lay['hold_s']:4.2f} s "
                  f"steps {lay['step_m'] * 1e3:4.1f} mm | hidden {case:18s} "
                  f"named {','.join(v['missing']) or 'none':24s}"
                  f" unexplained {','.join(u['channel'] for u in v['unexplained']) or 'none':14s} "
                  f"{ch} {lad[0]['nrmse'][ch]:.4f} -> {lad[-1]['nrmse'][ch]:.4f}"
                  + (f" (floor {floor:.4f})" if floor else "") + f"  {'ok' if ok else 'WRONG'}  {dt:.0f} s",
                  flush=True)
            rows.append({"seed": seed, "case": case, "layout": lay, "verdict": v, "ok": bool(ok), "seconds": dt})
    good = sum(r["ok"] for r in rows)
    print(f"{good} of {len(rows)} right (campaigns and JSON under {base})")
    (base / "summary.json").write_text(json.dumps(rows, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
