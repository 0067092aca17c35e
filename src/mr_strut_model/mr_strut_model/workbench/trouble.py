"""A fit that says when it is in trouble (``troubles`` in validate's and the diagnosis' JSON).

Three signs that a fitted model's parameters are not the strut's, whatever its residual:

* ``at_bound``: a fitted parameter at or near a bound of its declared range (within BOUND_SHARE of
  the range, on a log scale for a positive parameter whose range starts above zero, and on a
  linear one also within BOUND_SHARE of the bound's own size): the fit would
  move it further, so no physical value serves the data (an effect the model lacks, a test misread,
  a fixed parameter that is wrong).  An effect's strength at its neutral value is not a trouble:
  that is the effect switched off (tau_th at 1e6 s: no heat exchange).
* ``stage_disagrees``: a staged estimate (the paper's way, from the tests that carry the parameter)
  far from the joint fit (``identify.stage_consistency``).
* ``differs_between_tests``: a clue that a fitted parameter would have to differ between groups
  of tests (``clues``, family ``param ...``): one value cannot serve them all.

Each trouble is a dict with ``kind``, ``parameter`` and ``words``; :func:`verdict_line` is the line
the printouts end the verdict with: the baseline is unreliable until they are resolved.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from ..effects import get_effect
from ..params import ParameterSet, all_declarations

BOUND_SHARE = 0.005  # "near a bound": within 0.5 % of the parameter's (log) range


def _neutral(ps: ParameterSet, name: str) -> bool:
    """Is ``name`` an effect's strength at its neutral value (the effect switched off)?"""
    for e in ps.effects:
        eff = get_effect(e)
        if eff.strength == name and eff.neutral is not None and float(ps[name]) == float(eff.neutral):
            return True
    return False


def at_bounds(ps: ParameterSet, free: Iterable[str]) -> list[dict[str, Any]]:
    """The fitted parameters at or near a bound (see the module docstring)."""
    decls = all_declarations(ps.effects)
    out = []
    for name in free:
        d = decls.get(name)
        if d is None or name not in ps.values or _neutral(ps, name):
            continue
        v, lo, hi = float(ps[name]), float(d.lower), float(d.upper)
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            continue
        if lo > 0 and v > 0:
            span = math.log(hi / lo)
            gaps = {"lower": math.log(v / lo) / span, "upper": math.log(hi / v) / span}
        else:
            # on a linear range, near a bound also relative to the bound itself: a range that
            # starts at a far sentinel (p_vap_pa's "off") would put every value near its other end
            gaps = {side: max((abs(v - bound)) / (hi - lo), abs(v - bound) / abs(bound) if bound else 0.0)
                    for side, bound in (("lower", lo), ("upper", hi))}
        side = min(gaps, key=lambda k: gaps[k])
        if gaps[side] > BOUND_SHARE:
            continue
        bound = lo if side == "lower" else hi
        out.append({"kind": "at_bound", "parameter": name, "value": v, "bound": bound, "side": side,
                    "unit": d.unit,
                    "words": (f"{name} = {v:.4g} {d.unit} is at its {side} bound ({bound:g} {d.unit}): the fit "
                              "would take it further, so no physical value serves the data (an effect the model "
                              "lacks, a test misread, or a fixed parameter that is wrong)")})
    return out


def stage_disagreements(consistency: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """``identify.stage_consistency`` entries that disagree, as troubles."""
    return [{"kind": "stage_disagrees", "parameter": c["parameter"], "stage": c["stage"], "z": float(c["z"]),
             "words": (f"{c['parameter']}: the {c['stage']} stage gives {c['stage_value']:.5g}, the joint fit "
                       f"{c['joint_value']:.5g} ({c['z']:.1f} standard errors apart): one value does not serve "
                       "that stage's tests and the rest")}
            for c in consistency if c.get("disagree")]


def differing_parameters(clues: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Clues that a fitted parameter would have to differ between groups of tests, as troubles
    (one per parameter, the first clue's words)."""
    out: dict[str, dict[str, Any]] = {}
    for c in clues:
        fam = str(c.get("family", ""))
        if not fam.startswith("param "):
            continue
        name = fam.split()[1]
        out.setdefault(name, {"kind": "differs_between_tests", "parameter": name, "family": fam,
                              "words": f"{c['words']}: one value of {name} does not serve every test"})
    return list(out.values())


def verdict_line(troubles: Sequence[Mapping[str, Any]]) -> str | None:
    """The verdict's line when there is trouble (None without)."""
    if not troubles:
        return None
    names = ", ".join(dict.fromkeys(f"{t['parameter']} ({t['kind'].replace('_', ' ')})" for t in troubles))
    return f"the baseline is unreliable until this is resolved: {names}"


def lines(troubles: Sequence[Mapping[str, Any]]) -> list[str]:
    """Printout lines: one per trouble, then the verdict line."""
    if not troubles:
        return []
    return [f"trouble: {t['words']}" for t in troubles] + [str(verdict_line(troubles))]
