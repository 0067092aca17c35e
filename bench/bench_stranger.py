"""Diagnosis on campaigns written the way another lab would write them (data no one on
this team generated), through the documented CSV format and the ``mr-strut diagnose`` command.

Unlike the tests' and the demo's campaigns, each campaign here is:

* the whole paper campaign of docs/model.md section 3 (``excitation.paper_campaign``, 30 tests),
* written with the documented columns only (no ``velocity_m_s``: the workbench must estimate it),
  one CSV per test under a neutral name (``run_07.csv``) in a shuffled order, so that the test
  kinds come from segmentation alone,
* measured with noise on every channel: 3 kPa / 1.5 kPa on the pressures, 12 N on the force,
  5 um on the displacement (an LVDT), 2 mA on the current monitor,
* from a truth whose baseline is moved from ``identified`` the other way from the demo's
  (``SHIFT``: mu and beta down, tau_y(1 A) and va0 up) and whose hidden effect sits at a
  magnitude (``MAGNITUDE``) below the demo's plausible one.

For each case it prints what ``diagnose`` names, and for the hidden effect its evidence
(score-test p, dBIC, held-out z, systematic share), the fitted strength against the truth and
the NRMSE before -> after on every channel.  The null campaign (nothing hidden) is the baseline:
it must name nothing.  About 2-4 minutes per case on 2 cores.

Usage: python bench/bench_stranger.py [--cases null,minor_loss,...] [--seed 101] [--rate-hz 10000] [--out DIR]
                                     [--set EFFECT.PARAM=VALUE ...]

``--set`` hides an effect in another of its forms than ``MAGNITUDE``'s, the way another lab's
rig may carry it: e.g. ``--set sensor_offset.offset_fluid_pa=0 --set sensor_offset.offset_gas_pa=15e3``
(an offset on the gas transducer only) or ``--set seal_friction.f_coulomb_n=0 --set
seal_friction.c_visc_n_s_m=800`` (viscous friction only).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src" / "mr_strut_model"))

from mr_strut_model.effects import all_effects, get_effect  # noqa: E402
from mr_strut_model.excitation import paper_campaign  # noqa: E402
from mr_strut_model.io_csv import write_columns  # noqa: E402
from mr_strut_model.strut import MAX_STEP_S  # noqa: E402
from mr_strut_model.workbench import demo  # noqa: E402
from mr_strut_model.workbench import sensitivity as S  # noqa: E402

SHIFT = {"mu_pa_s": 0.87, "tau_y_1a_pa": 1.13, "beta_pa": 0.85, "va0_m3": 1.12, "m_poly": 0.93, "tau_m_s": 0.86}
MAGNITUDE = {"minor_loss": {"k_minor": 1.6}, "herschel_bulkley": {"n_hb": 1.3},
             "fluid_inertia": {"inertance_kg_m4": 7e5}, "entrained_air": {"phi_air": 0.01},
             "gas_heat_transfer": {"tau_th_s": 2.0}, "bypass_leakage": {"g_leak_m3_s_pa": 2e-11},
             "seal_friction": {"f_coulomb_n": 150.0}, "cavitation": {"p_vap_pa": 2.0e3},
             "sensor_offset": {"offset_fluid_pa": 25e3}}
NOISE = {"displacement_m": 5e-6, "current_a": 2e-3, "p_fluid_pa": 3e3, "p_gas_pa": 1.5e3, "force_n": 12.0}


def write_campaign(hidden: list[str], seed: int, out: Path, every: int = 1,
                   overrides: dict[str, dict[str, float]] | None = None):
    """The truth and the CSV directory of one case (``every``: keep every n-th sample, a DAQ
    slower than 10 kHz; ``overrides``: effect -> {parameter: value} on top of ``MAGNITUDE``)."""
    over = overrides or {}
    truth = demo.truth_parameters(hidden, {e: {**MAGNITUDE[e], **over.get(e, {})} for e in hidden}, shift=SHIFT)
    runs = paper_campaign()
    preds = S.simulate(truth, runs, max_step_s=MAX_STEP_S)  # the twin's step
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    for j, k in enumerate(rng.permutation(len(runs))):
        r, p = runs[k], preds[runs[k].name]
        clean = {"displacement_m": r.displacement_m, "current_a": r.current_a, "p_fluid_pa": p.p_fluid_pa,
                 "p_gas_pa": p.p_gas_pa, "force_n": p.force_n}
        cols = {"time_s": (r.time_s + 100.0 * j)[::every]}
        cols.update({c: v[::every] + rng.normal(0.0, NOISE[c], v[::every].size) for c, v in clean.items()})
        write_columns(out / f"run_{j:02d}.csv", cols)
    return truth


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(["null", *all_effects()]))
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--out", default=None, help="keep the campaigns and JSON here (default: a temp dir)")
    ap.add_argument("--rate-hz", type=float, default=10_000.0,
                    help="DAQ rate of the CSV files: 10 kHz (default) or a divisor of it, e.g. 5000")
    ap.add_argument("--set", action="append", default=[], metavar="EFFECT.PARAM=VALUE",
                    help="truth parameter of a hidden effect, on top of MAGNITUDE (repeatable)")
    a = ap.parse_args()
    overrides: dict[str, dict[str, float]] = {}
    for item in a.set:
        key, sep, val = item.partition("=")
        eff, dot, par = key.partition(".")
        if not sep or not dot or eff not in MAGNITUDE or par not in {q.name for q in get_effect(eff).parameters}:
            raise SystemExit(f"--set {item}: expected EFFECT.PARAM=VALUE with a parameter of that effect")
        overrides.setdefault(eff, {})[par] = float(val)
    every = int(round(10_000.0 / a.rate_hz))
    if every < 1 or abs(10_000.0 / every - a.rate_hz) > 1e-6:
        raise SystemExit(f"--rate-hz {a.rate_hz}: must be 10000 / n for an integer n")
    base = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="bench_stranger_"))
    exe = Path(sys.executable).parent / "mr-strut"
    rows = []
    for case in [c.strip() for c in a.cases.split(",") if c.strip()]:
        hidden = [] if case == "null" else case.split("+")
        d = base / f"{case}_{a.seed}" if every == 1 else base / f"{case}_{a.seed}_{a.rate_hz:g}hz"
        if any(e in overrides for e in hidden):
            tag = "_".join(f"{k}{v:g}" for e in hidden for k, v in overrides.get(e, {}).items())
            d = d.with_name(f"{d.name}_{tag}")
        truth = write_campaign(hidden, a.seed, d / "csv", every, overrides)
        t0 = time.perf_counter()
        proc = subprocess.run([str(exe), "diagnose", str(d / "csv"), "--json", str(d / "diag.json"), "--quiet"],
                              capture_output=True, text=True)
        dt = time.perf_counter() - t0
        if proc.returncode:
            print(f"{case}: diagnose exit {proc.returncode}: {proc.stderr.strip()[-300:]}", flush=True)
            rows.append({"case": case, "error": proc.stderr.strip()[-300:]})
            continue
        res = json.loads((d / "diag.json").read_text())
        missing = res["verdict"]["missing"]
        ok = missing == [] if not hidden else set(missing[:len(hidden)]) == set(hidden)
        print(f"{case:20s} names {missing or 'none'}{'' if ok else '   <-- WRONG'} ({dt:.0f} s)", flush=True)
        row = {"case": case, "missing": missing, "ambiguous": res["verdict"]["ambiguous"], "ok": ok, "seconds": dt}
        for e in hidden:
            c = next(x for x in res["candidates"] if x["effect"] == e)
            nb, na = c["nrmse_before"], c["nrmse_after"]
            fitted = "  ".join(f"{p} {c['parameters'].get(p, float('nan')):.4g} (truth {truth.values[p]:.4g})"
                               for p in get_effect(e).fitted)
            print(f"    {e}: p {c['p_value']:.2g}  dBIC {c['delta_bic'] or float('nan'):.0f}  held-out z "
                  f"{c['heldout_z'] if c['heldout_z'] is not None else float('nan'):.1f}  share "
                  f"{c['systematic_share'] if c['systematic_share'] is not None else float('nan'):.2f}  "
                  f"{fitted}  NRMSE "
                  + ", ".join(f"{ch} {nb[ch]:.4f}->{na[ch]:.4f}" for ch in nb), flush=True)
            row[e] = {k: c[k] for k in ("p_value", "delta_bic", "heldout_z", "systematic_share", "parameters",
                                         "nrmse_before", "nrmse_after")}
        rows.append(row)
    good = sum(1 for r in rows if r.get("ok"))
    print(f"{good} of {len(rows)} cases right (campaigns and JSON under {base})")
    (base / "summary.json").write_text(json.dumps(rows, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
