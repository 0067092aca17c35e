"""Smallest detectable magnitude of each hidden effect, beside a null baseline.

For each effect of docs/effects.md the demo's compact campaign (20 tests) is synthesised
with that effect hidden at a fraction of its plausible magnitude (``Effect.magnitude``; the
strength parameter is scaled about its neutral value: neutral + f (m - neutral)), the baseline
moved 10-20 % from ``identified`` and 4 kPa / 10 N transducer noise (see :func:`magnitudes` for
the scaling of time constants and of the vapour pressure), and diagnosed from
``identified``.  In the same run the null campaign (nothing hidden) is diagnosed as the baseline:
any effect it names is a false alarm, and a detection only counts where the null stays clean.

By default each campaign is judged with the hidden effect as the only candidate (the detection
threshold of the evidence chain: score test, BIC, held-out error); ``--all-candidates`` runs the
full nine-effect diagnosis instead (the effect must then be named first; ~5x slower).

Usage: python bench/bench_detectability.py [--effects a,b] [--fractions 1,0.5,0.25,0.125]
       [--all-candidates] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src" / "mr_strut_model"))

from mr_strut_model.effects import all_effects, get_effect  # noqa: E402
from mr_strut_model.params import load_parameter_set  # noqa: E402
from mr_strut_model.workbench import demo  # noqa: E402
from mr_strut_model.workbench.diagnose import diagnose  # noqa: E402


def magnitudes(effect: str, fraction: float) -> dict[str, float]:
    """The hidden effect at this fraction of its plausible strength.

    Linear about the neutral value, except where the strength is a time constant whose neutral
    is 'never' (gas heat transfer: the rate 1/tau_th scales) or an absolute pressure whose neutral
    is 'never reached' (cavitation: the vapour pressure above vacuum scales)."""
    eff = get_effect(effect)
    mags = demo.plausible_magnitude(effect)
    p = eff.strength
    m = mags[p]
    if p.startswith("tau_") and eff.neutral > m:
        mags[p] = 1.0 / (fraction / m + (1.0 - fraction) / eff.neutral)
    elif effect == "cavitation":
        mags[p] = fraction * m
    else:
        mags[p] = eff.neutral + fraction * (m - eff.neutral)
    return mags


def judge(effect: str | None, fraction: float, runs_plan: list, all_candidates: bool, seed: int) -> dict:
    hidden = [effect] if effect else []
    truth = demo.truth_parameters(hidden, {effect: magnitudes(effect, fraction)} if effect else None)
    runs = demo.synthesize(truth, runs_plan, seed=seed)
    t0 = time.perf_counter()
    cands = None if all_candidates or effect is None else [effect]
    res = diagnose(runs, load_parameter_set("identified"), effects=cands)
    missing = res["verdict"]["missing"]
    row = {"effect": effect, "fraction": fraction, "missing": missing, "seconds": time.perf_counter() - t0,
           "detected": bool(effect) and missing[:1] == [effect]}
    if effect:
        c = next(c for c in res["candidates"] if c["effect"] == effect)
        eff = get_effect(effect)
        row.update({eff.strength: magnitudes(effect, fraction)[eff.strength], "p_value": c["p_value"],
                    "delta_bic": c["delta_bic"], "heldout_z": c["heldout_z"],
                    "fitted": c["parameters"].get(eff.strength)})
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--effects", default=",".join(all_effects()))
    ap.add_argument("--fractions", default="1,0.5,0.25,0.125")
    ap.add_argument("--all-candidates", action="store_true")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    effects = [e.strip() for e in a.effects.split(",") if e.strip()]
    fractions = sorted((float(f) for f in a.fractions.split(",")), reverse=True)
    plan = demo.compact_campaign()
    rows = [judge(None, 0.0, plan, True, a.seed)]
    print(f"null campaign (nothing hidden, all nine candidates): names {rows[0]['missing'] or 'none'} "
          f"({rows[0]['seconds']:.0f} s)", flush=True)
    smallest: dict[str, float | None] = {}
    for e in effects:
        smallest[e] = None
        for f in fractions:  # largest first: stop below the first miss
            r = judge(e, f, plan, a.all_candidates, a.seed)
            rows.append(r)
            p = get_effect(e).strength
            print(f"  {e:18s} {p} = {r[p]:<10.4g} ({f:5.3f} of plausible): "
                  f"{'found ' if r['detected'] else 'missed'}  p {r['p_value']:.2g}  dBIC {r['delta_bic']:.0f}  "
                  f"held-out z {r['heldout_z'] if r['heldout_z'] is not None else float('nan'):.2f}  "
                  f"fitted {r['fitted'] if r['fitted'] is not None else float('nan'):.4g}  ({r['seconds']:.0f} s)",
                  flush=True)
            if not r["detected"]:
                break
            smallest[e] = r[p]
    print("smallest magnitude found (of those tried; null must stay clean):")
    for e, v in smallest.items():
        print(f"  {e:18s} {get_effect(e).strength} = {v if v is not None else 'not found at the plausible value'}")
    if a.json:
        Path(a.json).write_text(json.dumps({"rows": rows, "smallest": smallest}, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
