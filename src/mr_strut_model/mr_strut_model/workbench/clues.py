"""Clues for a person: what the remainder looks like, in generic physical terms (``verdict.clues``).

When the final model of a diagnosis does not reach the noise floor (``remainder.unexplained``),
no effect of the library explains what is left.  This module describes that remainder through a
library of generic terms a person would reach for -- an extra valve pressure in Q|Q|, a sensor
lag, a gain error, friction, a drift, a baseline parameter that differs between currents -- each
tested on its own against the weighted residual with the same score (Lagrange-multiplier) test as
the diagnosis' effects (HAC covariance, the fitted parameters' Jacobian projected out).

A term is one column, or a small group of columns, in the campaign's weighted sample space (each
channel divided by its noise level, so the noise floor is 1 per sample), built from the run's
inputs and the fitted model's own prediction and internal signals (the valve flow Q, the predicted
channels and their rates, ``lag_rate``).  For each term z, with X the Jacobian of the fitted
parameters and M_X = I - X X^+:

* ``share``: the one-step least-squares estimate b = (M_X z)^+ M_X r (the term fitted together
  with a re-adjustment of the fitted parameters) removes from the channel's residual power
  ||r_c||^2 the amount ||(M_X r)_c||^2 - ||(M_X r - M_X z b)_c||^2; the share is that amount over
  the channel's excess residual power ||r_c||^2 - n_c (the power above the noise floor, as in
  ``remainder``), floored at EXCESS_FLOOR_SD standard deviations of the noise's own power,
  sqrt(2 n_c), so that a channel at the noise has no share to give;
* ``stat``, ``p_value``: the diagnosis' score test of z against r, the HAC variance taken from the
  residual after the term (the robust form); a clue is listed only when p is below
  ALPHA / (number of terms built) (Bonferroni) and its share is at least MIN_CLUE_SHARE;
* ``estimate``: b in the term's SI unit (a dict per group for the parameter splits, relative
  changes against the reference group), and ``words``: what that b means, in plain words.

These are hints, never a verdict: the terms are generic, several may describe one shape of the
remainder, and none is refitted nonlinearly (docs/statistics.md, section "Clues").

This module does not import ``diagnose`` (which imports it): the diagnosis passes its score test in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.signal import lfilter

from ..params import ParameterSet, all_declarations
from . import sensitivity as S
from .hac import residual_lag
from .metrics import sample_classes

ALPHA = 1e-3             # family-wise level of the clues' score tests (Bonferroni over the terms)
MIN_CLUE_SHARE = 0.05    # a clue explains at least 5 % of the channel's residual power above the noise
TOP_CLUES = 5            # clues listed per unexplained channel (and overall)
EXCESS_FLOOR_SD = 3.0    # the excess power is floored at 3 sqrt(2 n): the noise's own power varies that much
MIN_GROUP_SHARE = 0.02   # a current level is a group when it holds >= 2 % of the campaign's samples
SIGN_SPEED_M_S = 2e-3    # sign(xdot), sign(Q): tanh(v / 2 mm/s) (a smooth sign, no jump at rest)
SHORTLIST = 4            # terms per channel given the score test: TOP_CLUES x SHORTLIST, by share
LAG_PROBES_S = (1e-3, 3e-3, 10e-3)  # first-order lags whose signatures stand for a sensor's dynamics
RATE_LAG_S = 1e-3        # the time derivatives of the terms are seen through a 1 ms first-order lag

ScoreFn = Callable[..., Any]       # diagnose.score_test(r, x, z, slices, lag, one_sided, r_var=...)
LagFn = Callable[..., tuple[int, float]]  # hac.residual_lag(r, slices) -> (bandwidth, tau_int)


@dataclass
class Term:
    """One generic term: weighted columns on the campaign vector and how to read its estimate."""

    family: str                                   # e.g. "valve Q|Q| at 2 A", "sensor lag p_fluid"
    term: str                                     # the column(s) in symbols, e.g. "p_fluid+force: c Q|Q|, 2 A"
    channels: tuple[str, ...]                     # channels the columns act on
    unit: str                                     # unit of the estimate (SI)
    build: Callable[[], np.ndarray]               # (n, k) columns, weighted units per unit of estimate
    read: Callable[[np.ndarray], tuple[Any, str]]  # one-step b -> (estimate, plain words)


# --- formatting -----------------------------------------------------------------------------------
def _pa(v: float) -> str:
    """A pressure [Pa] in kPa or MPa."""
    return f"{v / 1e6:.3g} MPa" if abs(v) >= 1e6 else f"{v / 1e3:.3g} kPa"


def _value(v: float, channel: str) -> str:
    """A channel value in its unit: pressures in kPa/MPa, the force in N or kN."""
    if channel == "force":
        return f"{v / 1e3:.3g} kN" if abs(v) >= 1e3 else f"{v:.3g} N"
    return _pa(v)


def _ms(v: float) -> str:
    return f"{1e3 * v:.2g} ms"


def _more(v: float, unit_words: str = "higher") -> str:
    """'higher' / 'lower' for a signed change."""
    return unit_words if v >= 0 else {"higher": "lower", "high": "low", "more": "less"}[unit_words]


def lagged(y: np.ndarray, t: np.ndarray, tau_s: float) -> np.ndarray:
    """y through a first-order lag of time constant tau_s [s] at the run's mean sample interval
    (times t [s]), starting at rest at y[0]."""
    y = np.asarray(y, float)
    if y.size < 2:
        return y.copy()
    a = math.exp(-float(t[-1] - t[0]) / (y.size - 1) / tau_s)
    return lfilter([1.0 - a], [1.0, -a], y, zi=[a * y[0]])[0]


def lag_rate(y: np.ndarray, t: np.ndarray, tau_s: float) -> np.ndarray:
    """(y - lagged(y)) / tau [unit of y per s]: the rate of y seen through a first-order lag of tau_s.
    It equals dy/dt where y changes slowly against tau_s and stays bounded across the edges of
    the model's pressures (the plug breaking), where a plain derivative spikes; y - tau_s x this
    is y through that lag, exactly."""
    return (np.asarray(y, float) - lagged(y, t, tau_s)) / tau_s


# --- the signals of a campaign ------------------------------------------------------------------------
class Signals:
    """The campaign's samples (the diagnosis' weighted vector) and the per-sample signals the terms
    are built from: the fitted model's prediction, its valve flow Q [m^3/s] and their rates
    (``lag_rate``: full rate, then decimated like the measurements), the inputs, each sample's
    current level and direction, and the time in campaign order [s]."""

    def __init__(self, camp: S.Campaign, ps: ParameterSet, preds: Mapping[str, Any]):
        self.camp = camp
        self.ps = ps
        n = camp.n
        self.valid = camp.valid if camp.valid is not None else np.ones(n, bool)
        self.rows = {c: np.nonzero(camp.channel_mask(c) & self.valid)[0] for c in camp.channels}
        self.chan_rows = {c: camp.channel_mask(c) for c in camp.channels}
        per: dict[str, dict[str, np.ndarray]] = {}
        t_start = 0.0
        levels_count: dict[str, int] = {}
        for r in camp.runs:
            stride = camp.stride[r.name]
            m = len(range(0, r.n, stride))
            p = preds[r.name]
            t = r.time_s

            def dec(a: np.ndarray, stride: int = stride, m: int = m) -> np.ndarray:
                return np.asarray(a, float)[::stride][:m]


            def rate(a: np.ndarray, tau_s: float = RATE_LAG_S, t: np.ndarray = t) -> np.ndarray:
                return lag_rate(a, t, tau_s)

            cls = sample_classes(r)
            level = np.full(m, "", dtype=object)
            for lab, mk in cls["current_a"].items():
                level[dec(mk).astype(bool)] = lab
            for lab in np.unique(level):
                levels_count[str(lab)] = levels_count.get(str(lab), 0) + int(np.sum(level == lab))
            sig = {"q": dec(p.q_m3_s), "dq": dec(rate(p.q_m3_s)), "xdot": dec(r.velocity_m_s),
                   "t_campaign": dec(t - t[0]) + t_start,
                   "compression": dec(cls["direction"]["compression"]).astype(float),
                   "extension": dec(cls["direction"]["extension"]).astype(float),
                   "rest": dec(cls["direction"]["rest"]).astype(float),
                   "level": level}
            for c in camp.channels:
                sig["yhat_" + c] = dec(p.channel(c))
                sig["dyhat_" + c] = dec(rate(p.channel(c)))
                for k, tau in enumerate(LAG_PROBES_S):
                    sig[f"lag{k}_" + c] = dec(rate(p.channel(c), tau))
            per[r.name] = sig
            t_start += float(t[-1] - t[0]) + (float(t[1] - t[0]) if r.n > 1 else 0.0)
        self.per = per
        self.duration_s = t_start
        total = sum(levels_count.values())
        main = sorted((lab for lab, k in levels_count.items() if lab and k >= MIN_GROUP_SHARE * total), key=float)
        self.levels = main
        # each sample's current group: its level, or the nearest main level
        main_v = np.array([float(v) for v in main]) if main else np.zeros(0)
        for sig in per.values():
            g = np.full(sig["level"].size, "", dtype=object)
            for lab in np.unique(sig["level"]):
                at = sig["level"] == lab
                if lab in main:
                    g[at] = lab
                elif main_v.size and lab != "":
                    g[at] = main[int(np.argmin(np.abs(main_v - float(lab))))]
            sig["group"] = g

    def row(self, key: str) -> np.ndarray:
        """A run signal on every row of the campaign vector (each channel's rows get the run's own)."""
        out = np.zeros(self.camp.n, dtype=object if key in ("level", "group") else float)
        for (name, _c), s in self.camp.index.items():
            out[s] = self.per[name][key][: s.stop - s.start]
        return out

    def row_channel(self, prefix: str) -> np.ndarray:
        """A per-channel run signal ("yhat_", "dyhat_") on the rows of its own channel."""
        out = np.zeros(self.camp.n)
        for (name, c), s in self.camp.index.items():
            out[s] = self.per[name][prefix + c][: s.stop - s.start]
        return out

    def weight(self, factors: Mapping[str, float]) -> np.ndarray:
        """factor_c / sigma_c on the valid rows of each channel c in ``factors``, 0 elsewhere."""
        w = np.zeros(self.camp.n)
        for c, f in factors.items():
            if c in self.chan_rows:
                w[self.chan_rows[c]] = f / self.camp.sigma[c]
        return w * self.valid

    def run_rows(self, name: str) -> np.ndarray:
        m = np.zeros(self.camp.n, bool)
        for c in self.camp.channels:
            s = self.camp.index.get((name, c))
            if s is not None:
                m[s] = True
        return m


# --- the term library ---------------------------------------------------------------------------------
VALVE_FUNCTIONS: dict[str, tuple[str, str, Callable[[np.ndarray, np.ndarray, float], np.ndarray]]] = {
    # name: (unit of the coefficient, what it is, f(Q [m^3/s], dQ/dt [m^3/s^2], Q0 [m^3/s]))
    "sign(Q)": ("Pa", "a yield-like step", lambda q, dq, q0: np.tanh(q / q0)),
    "Q": ("Pa s/m^3", "a viscous (linear) drop", lambda q, dq, q0: q),
    "Q|Q|": ("Pa s^2/m^6", "a minor-loss-like drop", lambda q, dq, q0: q * np.abs(q)),
    "dQ/dt": ("Pa s^2/m^3", "an inertance-like drop", lambda q, dq, q0: dq),
}


def valve_terms(sg: Signals) -> list[Term]:
    """Extra valve pressure b f(Q) on p_fluid (chamber 2) and, through the piston area a2i, on the
    force, for f in sign(Q), Q, Q|Q|, dQ/dt: everywhere, at each current level, in each direction."""
    chans = {"p_fluid": 1.0, "force": float(sg.ps.values["a2i_m2"])}
    chans = {c: f for c, f in chans.items() if c in sg.camp.channels}
    if not chans:
        return []
    w = sg.weight(chans)
    q, dq = sg.row("q"), sg.row("dq")
    group = sg.row("group")
    gates: list[tuple[str, str, Callable[[], np.ndarray]]] = [("", "", lambda: np.ones(sg.camp.n))]
    if len(sg.levels) > 1:
        for lev in sg.levels:
            gates.append((f" at {lev} A", f", {lev} A", lambda lev=lev: (group == lev).astype(float)))
    for d in ("compression", "extension"):
        gates.append((f" in {d}", f", {d}", lambda d=d: sg.row(d)))
    on = "+".join(chans)
    out = []
    q0 = chans.get("force", float(sg.ps.values["a2i_m2"])) * SIGN_SPEED_M_S  # Q of a 2 mm/s stroke
    for fname, (unit, what, f) in VALVE_FUNCTIONS.items():
        base = f(q, dq, q0)
        for gname, gsym, gate in gates:
            def build(base: np.ndarray = base, gate: Callable[[], np.ndarray] = gate) -> np.ndarray:
                return (base * gate() * w)[:, None]

            def read(b: np.ndarray, base: np.ndarray = base, gate: Callable[[], np.ndarray] = gate,
                     fname: str = fname, unit: str = unit, what: str = what, gname: str = gname) -> tuple[Any, str]:
                g = gate() * sg.valid
                peak = float(np.max(np.abs(base * g))) if g.any() else 0.0
                c = float(b[0])
                extra = " (on the force through the piston area)" if "force" in chans else ""
                return c, (f"an extra valve pressure drop in {fname}{gname}, {what}: c = {c:.3g} {unit}, "
                           f"{_pa(c * peak)} at the largest {fname} there{extra}")
            out.append(Term(f"valve {fname}{gname}", f"{on}: c {fname}{gsym}", tuple(chans), unit, build, read))
    return out


def compliance_terms(sg: Signals) -> list[Term]:
    """A chamber-2 compliance that depends on pressure: a pressure lag tau(p) growing with the
    absolute pressure (column p dp/dt) or with its inverse (dp/dt / p, e.g. air in the fluid),
    on p_fluid and, through a2i, on the force."""
    if "p_fluid" not in sg.camp.channels:
        return []
    chans = {"p_fluid": 1.0, "force": float(sg.ps.values["a2i_m2"])}
    chans = {c: f for c, f in chans.items() if c in sg.camp.channels}
    w = sg.weight(chans)
    p_abs = sg.row("yhat_p_fluid") + float(sg.ps.values["p_atm_pa"])
    p_abs = np.maximum(p_abs, 1e3)
    dp = sg.row("dyhat_p_fluid")
    valid_p = p_abs[sg.rows["p_fluid"]]
    hi, lo = float(np.percentile(valid_p, 95)), float(np.percentile(valid_p, 5))
    on = "+".join(chans)

    def read_up(b: np.ndarray) -> tuple[Any, str]:
        tau = -float(b[0]) * hi
        return float(b[0]), (f"the fluid pressure {'lags' if tau >= 0 else 'leads'} by a time that grows with "
                             f"pressure, {_ms(abs(tau))} at {_pa(hi)} absolute (a chamber-2 compliance rising "
                             "with pressure)")

    def read_down(b: np.ndarray) -> tuple[Any, str]:
        tau = -float(b[0]) / lo
        return float(b[0]), (f"the fluid pressure {'lags' if tau >= 0 else 'leads'} by a time that grows as the "
                             f"pressure falls, {_ms(abs(tau))} at {_pa(lo)} absolute (a chamber-2 compliance "
                             "falling with pressure, e.g. gas in the fluid)")

    return [Term("compliance rising with pressure", f"{on}: c p dp/dt", tuple(chans), "s/Pa",
                 lambda: (p_abs * dp * w)[:, None], read_up),
            Term("compliance falling with pressure", f"{on}: c (dp/dt) / p", tuple(chans), "Pa s",
                 lambda: (dp / p_abs * w)[:, None], read_down)]


def force_terms(sg: Signals) -> list[Term]:
    """Friction on the force: Coulomb b sign(xdot) [N] and viscous b xdot [N s/m]."""
    if "force" not in sg.camp.channels:
        return []
    w = sg.weight({"force": 1.0})
    v = sg.row("xdot")
    vmax = float(np.max(np.abs(v[sg.rows["force"]]))) if sg.rows["force"].size else 0.0

    def coulomb(b: np.ndarray) -> tuple[Any, str]:
        f = float(b[0])
        return f, (f"the measured force has {_value(abs(f), 'force')} {_more(f, 'more')} than the model along the "
                   "motion (a Coulomb friction, the sign of the velocity)")

    def viscous(b: np.ndarray) -> tuple[Any, str]:
        c = float(b[0])
        return c, (f"the measured force has {abs(c):.3g} N s/m {_more(c, 'more')} than the model along the motion "
                   f"(a viscous friction), {_value(abs(c) * vmax, 'force')} at the fastest {vmax:.2g} m/s")

    return [Term("friction Coulomb", "force: b sign(xdot)", ("force",), "N",
                 lambda: (np.tanh(v / SIGN_SPEED_M_S) * w)[:, None], coulomb),
            Term("friction viscous", "force: b xdot", ("force",), "N s/m", lambda: (v * w)[:, None], viscous)]


def sensor_terms(sg: Signals, channel: str) -> list[Term]:
    """Sensor terms of one channel: an offset (campaign-wide and per test), a gain (the model's own
    prediction, gauge: about the transducer's zero), a lag or lead (the signature of a first-order
    lag of the prediction, at each of LAG_PROBES_S) and a drift in campaign time (from its start)."""
    camp = sg.camp
    w = sg.weight({channel: 1.0})
    rows = sg.rows[channel]
    yhat = sg.row_channel("yhat_")
    mean = float(np.mean(yhat[rows])) if rows.size else 0.0
    tc = sg.row("t_campaign")
    out: list[Term] = []

    def offset(b: np.ndarray) -> tuple[Any, str]:
        v = float(b[0])
        return v, f"{channel} reads {_value(abs(v), channel)} {_more(v, 'high')} throughout (an offset)"

    out.append(Term(f"sensor offset {channel}", f"{channel}: b", (channel,), S_UNIT[channel],
                    lambda: w[:, None].copy(), offset))

    def gain(b: np.ndarray) -> tuple[Any, str]:
        g = float(b[0])
        return g, (f"{channel} reads {100 * abs(g):.2g} % {_more(g, 'high')} (a gain error, about the transducer's "
                   f"zero; {_value(abs(g) * mean, channel)} at its mean of {_value(mean, channel)})")

    out.append(Term(f"sensor gain {channel}", f"{channel}: g yhat", (channel,), "1",
                    lambda: (yhat * w)[:, None], gain))

    for k, tau0 in enumerate(LAG_PROBES_S):
        rate_k = sg.row_channel(f"lag{k}_")

        def lag(b: np.ndarray, tau0: float = tau0) -> tuple[Any, str]:
            tau = float(b[0])
            if tau >= 0:
                return tau, (f"{channel} lags the model by {_ms(tau)} (a first-order lag of the transducer, "
                             "its line or its filter)")
            return tau, f"{channel} leads the model by {_ms(-tau)} (the model responds too slowly there)"

        out.append(Term(f"sensor lag {channel}", f"{channel}: -tau (yhat - lag(yhat, {_ms(tau0)})) / {_ms(tau0)}",
                        (channel,), "s", lambda rate_k=rate_k: (-rate_k * w)[:, None], lag))

    def drift(b: np.ndarray) -> tuple[Any, str]:
        v = float(b[0])
        return v, (f"{channel} drifts from its reading at the start by {'+' if v >= 0 else '-'}"
                   f"{_value(abs(v) * sg.duration_s, channel)} over the campaign's {sg.duration_s:.3g} s, "
                   f"its tests taken in order ({v:.3g} {S_UNIT[channel]}/s)")

    out.append(Term(f"drift {channel}", f"{channel}: b t_campaign", (channel,), S_UNIT[channel] + "/s",
                    lambda: (tc * w)[:, None], drift))
    for r in camp.runs:
        def build(name: str = r.name) -> np.ndarray:
            return (w * sg.run_rows(name))[:, None]

        def off_test(b: np.ndarray, name: str = r.name) -> tuple[Any, str]:
            v = float(b[0])
            return v, (f"{channel} reads {_value(abs(v), channel)} {_more(v, 'high')} in test {name} only (an offset "
                       "that changes between tests: a transducer re-zeroed or drifting)")

        out.append(Term(f"sensor offset {channel} by test", f"{channel}: b in test {r.name}", (channel,),
                        S_UNIT[channel], build, off_test))
    return out


S_UNIT = {"p_fluid": "Pa", "p_gas": "Pa", "force": "N"}


def parameter_terms(sg: Signals, x: np.ndarray, free: Sequence[str]) -> list[Term]:
    """For each fitted parameter, its Jacobian column split by current level, by direction and by
    test, the pooled column (in X) projected out: how much the parameter would have to differ
    between groups.  The reference group (the one carrying most of the column's energy) gets no
    column, so the estimates are each group's change against it."""
    camp, ps = sg.camp, sg.ps
    decls = all_declarations(ps.effects)
    group = sg.row("group")
    groupings: list[tuple[str, list[tuple[str, np.ndarray]]]] = []
    if len(sg.levels) > 1:
        groupings.append(("current", [(f"{lev} A", group == lev) for lev in sg.levels]))
    groupings.append(("direction", [(d, sg.row(d) > 0) for d in ("compression", "extension", "rest")]))
    run_rows = {r.name: sg.run_rows(r.name) for r in camp.runs}
    out: list[Term] = []
    for j, name in enumerate(free):
        col = x[:, j] * sg.valid
        scale = S.param_scale(ps, name)
        value = float(ps.values[name])
        decl = decls.get(name)
        unit = decl.unit if decl is not None else ""

        def new_value(b: float, scale: float = scale, value: float = value) -> float:
            return value + b * scale  # the column is d yhat / d (parameter / scale)

        for gname, groups in groupings:
            energy = [(lab, float(np.sum(col[m] ** 2))) for lab, m in groups]
            groups = [(lab, m) for (lab, m), (_l, e) in zip(groups, energy) if e > 0]
            if len(groups) < 2:
                continue
            ref = max(((lab, e) for lab, e in energy if e > 0), key=lambda le: le[1])[0]
            others = [(lab, m) for lab, m in groups if lab != ref]
            labels = [lab for lab, _ in others]

            def build(others: list = others, col: np.ndarray = col) -> np.ndarray:
                return np.column_stack([col * m for _lab, m in others])

            def read(b: np.ndarray, labels: list = labels, ref: str = ref, name: str = name,
                     new_value: Callable = new_value, value: float = value, gname: str = gname) -> tuple[Any, str]:
                est = {lab: new_value(float(v)) for lab, v in zip(labels, b)}
                lab = max(est, key=lambda k: abs(est[k] - value))
                pre = "at " if gname == "current" else "in "
                words = (f"{_physical(ps, name, est[lab], lab if gname == 'current' else None)} {pre}{lab} "
                         f"against {_physical(ps, name, value, ref if gname == 'current' else None, short=True)} "
                         f"{pre}{ref}{_outside(decls, name, est[lab])}")
                rest = [f"{k} {_physical(ps, name, v, k if gname == 'current' else None, short=True)}"
                        for k, v in est.items() if k != lab]
                if rest:
                    words += f" (also {', '.join(rest)})"
                return est, words

            out.append(Term(f"param {name} by {gname}", f"d yhat/d {name} by {gname}, against {ref}",
                            tuple(camp.channels), unit, build, read))
        for r in camp.runs:
            m = run_rows[r.name]
            if not np.any(col[m]) or np.all(m | (col == 0)):
                continue

            def build_t(m: np.ndarray = m, col: np.ndarray = col) -> np.ndarray:
                return (col * m)[:, None]

            def read_t(b: np.ndarray, test: str = r.name, name: str = name, new_value: Callable = new_value,
                       value: float = value) -> tuple[Any, str]:
                v = new_value(float(b[0]))
                return v, (f"{_physical(ps, name, v)} in test {test}, against "
                           f"{_physical(ps, name, value, short=True)} in the others{_outside(decls, name, v)}")

            out.append(Term(f"param {name} by test", f"d yhat/d {name} in test {r.name}", tuple(camp.channels),
                            unit, build_t, read_t))
    return out


def _quantity(v: float, unit: str) -> str:
    """A value in the unit a person reads it in: pressures in kPa / MPa, volumes in cm^3, times in
    ms below a second, exponents and other pure numbers as they are."""
    if unit == "Pa":
        return _pa(v)
    if unit == "m^3":
        return f"{v * 1e6:.3g} cm^3"
    if unit == "s":
        return _ms(v) if abs(v) < 1.0 else f"{v:.3g} s"
    if unit in ("1", ""):
        return f"{v:.3g}"
    return f"{v:.3g} {unit}"


# what a parameter stands for, in words, where its name alone does not say (a person's term)
_PHYSICS = {"mu_pa_s": "the plastic viscosity", "tau_y_1a_pa": "the yield stress at 1 A",
            "i_sat_a": "the yield stress's saturation current", "beta_pa": "the fluid's bulk modulus",
            "va0_m3": "the gas volume at full extension", "m_poly": "the gas exponent",
            "tau_m_s": "the yield stress's lag", "tau_th_s": "the gas's thermal time constant"}


def _physical(ps: ParameterSet, name: str, v: float, current: str | None = None, short: bool = False) -> str:
    """``name`` at value v [SI] in the unit of the physics it stands for: the yield stress at a
    current level (``current``, e.g. "2 A") for tau_y_1a_pa, else the parameter itself.  ``short``:
    the value alone."""
    decls = all_declarations(ps.effects)
    unit = decls[name].unit if name in decls else ""
    if name == "tau_y_1a_pa" and current is not None:
        try:
            i = float(current.split()[0])
        except ValueError:
            i = 1.0
        isat = float(ps.values.get("i_sat_a", 1.0))
        tau = v * math.tanh(abs(i) / isat) / math.tanh(1.0 / isat)  # tau_ss(I) scaled through 1 A
        return _pa(tau) if short else f"the yield stress would have to be {_pa(tau)} ({name} {_pa(v)})"
    q = _quantity(v, unit)
    if short:
        return q
    what = _PHYSICS.get(name)
    return f"{what} would have to be {q} ({name})" if what else f"{name} would have to be {q}"


def _outside(decls: Mapping[str, Any], name: str, v: float) -> str:
    """'' when v is inside the parameter's declared range, else words that say no value of it fits."""
    d = decls.get(name)
    if d is None or d.lower <= v <= d.upper:
        return ""
    return (f", outside its range {_quantity(d.lower, d.unit)} to {_quantity(d.upper, d.unit)}: no value of "
            f"{name} serves those tests, the misfit is not this parameter's")


def term_library(sg: Signals, x: np.ndarray, free: Sequence[str], channels: Sequence[str]) -> list[Term]:
    """Every term that acts on one of ``channels`` (the sensor terms of those channels only)."""
    terms = valve_terms(sg) + compliance_terms(sg) + force_terms(sg)
    for c in channels:
        terms += sensor_terms(sg, c)
    terms += parameter_terms(sg, x, free)
    return [t for t in terms if set(t.channels) & set(channels)]


# --- testing the terms ------------------------------------------------------------------------------
@dataclass
class _Scored:
    term: Term
    shares: dict[str, float]     # channel (or "all") -> share of its excess
    b: np.ndarray                # one-step estimate, the term's SI unit


def _projected(t: Term, valid: np.ndarray, q: np.ndarray) -> np.ndarray | None:
    """M_X z of the term's columns (q: orthonormal basis of X), None when nothing is left of them."""
    z = t.build() * valid[:, None]
    nz = float(np.sum(z * z))
    if nz <= 0:
        return None
    zp = z - q @ (q.T @ z)
    return zp if float(np.sum(zp * zp)) > 1e-10 * nz else None


def _least_squares(zp: np.ndarray, r: np.ndarray) -> np.ndarray:
    """b minimising ||r - zp b|| (one column: its closed form)."""
    if zp.shape[1] == 1:
        return np.array([float(np.sum(zp[:, 0] * r)) / float(np.sum(zp[:, 0] ** 2))])
    return np.linalg.lstsq(zp, r, rcond=None)[0]


def find_clues(camp: S.Campaign, y: np.ndarray, yhat: np.ndarray, x: np.ndarray, free: Sequence[str],
               ps: ParameterSet, preds: Mapping[str, Any], channels: Sequence[str], score: ScoreFn,
               lag_of: LagFn = residual_lag, top: int = TOP_CLUES, min_share: float = MIN_CLUE_SHARE,
               alpha: float = ALPHA) -> list[dict[str, Any]]:
    """The clues (JSON-ready, see module) for the residual y - yhat on ``channels``.

    ``camp``, ``y``, ``yhat``: the diagnosis' campaign and its weighted measurement and prediction;
    ``x``: d yhat / d (parameter / scale) of the fitted parameters ``free`` at ``ps`` (the nuisance
    columns); ``preds``: ``sensitivity.simulate(ps, camp.runs)`` (for Q and the rates);
    ``score``: the diagnosis' score test (``diagnose.score_test``), ``lag_of``: the HAC bandwidth
    rule (``hac.residual_lag``), applied to the residual after the term.  Per channel (and, with
    two or more, over all of them as "all"), the ``top`` terms by share with share >= ``min_share``
    and p < alpha / (terms built), at most one per family."""
    channels = [c for c in channels if c in camp.channels]
    if not channels:
        return []
    sg = Signals(camp, ps, preds)
    valid = sg.valid
    r = np.where(valid, y - yhat, 0.0)
    xv = x * valid[:, None]
    keep = np.sum(xv * xv, axis=0) > 0
    q = np.linalg.qr(xv[:, keep])[0] if keep.any() else np.zeros((camp.n, 0))
    rp = r - q @ (q.T @ r)
    # per-channel sums in one pass: each valid row's channel index (invalid rows: a bin of their own)
    chan_id = np.full(camp.n, len(camp.channels))
    for i, c in enumerate(camp.channels):
        chan_id[sg.rows[c]] = i
    nbin = len(camp.channels) + 1

    def per_channel(v: np.ndarray) -> np.ndarray:
        return np.bincount(chan_id, weights=v * v, minlength=nbin)

    r2, rp2_c = per_channel(r), per_channel(rp)
    ci = {c: camp.channels.index(c) for c in channels}
    den = {c: max(float(r2[ci[c]]) - sg.rows[c].size, EXCESS_FLOOR_SD * math.sqrt(2.0 * sg.rows[c].size))
           for c in channels}
    groups = {c: [c] for c in channels}
    if len(channels) > 1:
        groups["all"] = list(channels)
        den["all"] = sum(den[c] for c in channels)
    rp2 = {g: float(sum(rp2_c[ci[c]] for c in chs)) for g, chs in groups.items()}
    terms = term_library(sg, x, free, channels)
    scored: list[_Scored] = []
    for t in terms:
        zp = _projected(t, valid, q)
        if zp is None:
            continue  # no column, or the fitted parameters do all this term could
        b = _least_squares(zp, rp)
        after = per_channel(rp - zp @ b)
        shares = {}
        for g, chs in groups.items():
            if set(chs) & set(t.channels):
                shares[g] = float(min(1.0, (rp2[g] - float(sum(after[ci[c]] for c in chs))) / den[g]))
        scored.append(_Scored(t, shares, b))
    level = alpha / max(1, len(scored))
    slices = camp.run_slices()
    tested: dict[int, Any] = {}
    out: list[dict[str, Any]] = []
    for g in groups:
        cand = sorted((s for s in scored if g in s.shares and s.shares[g] >= min_share), key=lambda s: -s.shares[g])
        picked: list[dict[str, Any]] = []
        families: set[str] = set()
        for s in cand[: top * SHORTLIST]:
            if len(picked) >= top:
                break
            if s.term.family in families:
                continue
            key = id(s)
            if key not in tested:
                zp = _projected(s.term, valid, q)
                assert zp is not None
                e = rp - zp @ s.b
                lag = lag_of(e, slices)[0]
                tested[key] = score(rp, np.zeros((camp.n, 0)), zp, slices, lag, False, r_var=e)
            res = tested[key]
            if not res.p_value < level:
                continue
            families.add(s.term.family)
            est, words = s.term.read(s.b)
            picked.append({"channel": g, "family": s.term.family, "term": s.term.term,
                           "share": round(s.shares[g], 4), "stat": float(res.stat), "df": int(res.df),
                           "p_value": float(res.p_value), "estimate": est, "unit": s.term.unit, "words": words})
        out.extend(picked)
    return out


def from_diagnosis(ev: S.Evaluator, ps: ParameterSet, yhat: np.ndarray, free: Sequence[str],
                   unexplained: Sequence[Mapping[str, Any]], score: ScoreFn, lag_of: LagFn = residual_lag
                   ) -> list[dict[str, Any]]:
    """``verdict.clues`` of a diagnosis: the final model's Jacobian (len(free) simulations) and one
    simulation for its internal signals, then :func:`find_clues` on the unexplained channels."""
    channels = [u["channel"] for u in unexplained]
    if not channels:
        return []
    camp = ev.campaign
    x = S.jacobian(ev, ps, free, yhat)
    preds = S.simulate(ps, camp.runs)
    return find_clues(camp, camp.y, yhat, x, free, ps, preds, channels, score, lag_of)


def describe(clues: Sequence[Mapping[str, Any]]) -> list[str]:
    """Plain-words lines for the printout: the clues under a heading that says they are hints."""
    if not clues:
        return []
    lines = ["clues (hints, not a verdict: generic terms that would each explain part of what is left, "
             "tested one at a time with the fitted parameters re-adjusted; docs/statistics.md, Clues):"]
    for c in clues:
        where = "all unexplained channels" if c["channel"] == "all" else c["channel"]
        lines.append(f"  {where}: {c['family']} explains {100 * c['share']:.0f} % of the excess "
                     f"(LM {c['stat']:.3g}, p {c['p_value']:.2g}): {c['words']}")
    return lines
