"""``mr-strut diagnose``: which effect of docs/effects.md does the data need?

For each effect, at the current fitted model (the baseline, then the baseline plus the effects
added so far):

1. **Score (Lagrange-multiplier) test.**  The effect's signature Z (d outputs / d fitted
   parameters at neutral, ``sensitivity.effect_signatures``) is tested against the weighted
   residual r of the fitted model, with the fitted parameters' sensitivities X as nuisance
   columns projected out: S = (M_X Z)' r, M_X = I - X X^+.  Its covariance is the Newey-West
   (Bartlett) HAC estimate of u_t = (M_X Z)_t r_t within each run and channel, because
   simulation residuals are autocorrelated; LM = S' V^-1 S ~ chi2(k).  Effects whose strength
   can move one way only from neutral get the one-sided normal test.  The level is
   ALPHA / (number of effects) (Bonferroni).
2. **Refit** with the effect's parameters plus the free baseline parameters on the training
   tests (``sensitivity.lm_fit``), judged by the BIC with an effective sample size
   n_eff = n / tau_int (tau_int: integrated autocorrelation time of the residual), and by the
   error on tests held out of the fit (every third test of each kind with three or more), each
   against the current model refitted *without* a new effect with the same budget (so that what
   a refit gains by carrying on the baseline's own parameters is not credited to the effect): where
   the held-out tests carry the effect's signature, their squared error must fall by more than
   two HAC standard errors (an improvement beyond the noise); otherwise it must not rise.
   The effect's presence may be shown either by the score test or, at the same Bonferroni
   level, by that held-out improvement (z > the normal quantile of the level): against a
   baseline that is badly wrong the residual is so autocorrelated (a HAC bandwidth of 2 s) that
   the score test has little power -- a hidden gas heat transfer that the refit takes from
   p_gas NRMSE 0.119 to 0.004 scored p 1.1e-4 against a level of 1.1e-4, held-out z 6.6.
   Evidence grows with the sample count, so a third condition asks for size: the refit must
   remove at least MIN_SHARE of the residual power the model leaves above the noise floor
   (``systematic_share``; the weighted residual's noise floor is 1 per sample, the channel
   weights being the noise levels estimated from the data).  Over a 45 s campaign a 3 % fall
   of the residual is "very strong" by the BIC; with a small misfit of any origin left (a noisy
   input, a curve slightly off) every flexible effect would mop up a sliver of it.  The effect
   the data need accounts for a material part of what the model gets wrong.
3. **Greedy**: the significant effect with the lowest BIC is added, and the loop repeats
   until no effect is significant.  Effects whose refits the BIC cannot tell apart (|BIC
   difference| < 10, "very strong" on the Kass-Raftery scale) are reported as an ambiguous
   group with the experiment that would separate them.

No threshold here is tuned to a data set: ALPHA, the BIC margin and the held-out rule are
statistical conventions, and the noise level is estimated from the data.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from ..dataset import COLUMNS, TestRun
from ..effects import all_effects, exclusive_conflict, get_effect, names_of
from ..parameter import ConfigError
from ..params import ParameterSet, all_declarations, load_parameter_set
from . import remainder, trouble
from . import sensitivity as S
from .cluster import Runner, scheduler_address
from .hac import hac_cov as hac_cov  # re-exported: tests check hac_cov_fast against it
from .hac import hac_cov_fast, residual_lag
from .progress import Progress
from .scoring import campaign_nrmse

ALPHA = 1e-3                 # family-wise level of the score tests (Bonferroni over the effects)
BIC_MARGIN = 10.0            # "very strong" evidence (Kass & Raftery 1995)
HELDOUT_Z = 2.0              # held-out squared error must fall by > 2 HAC standard errors
HELD_SHARE = 0.05            # ... when the held-out tests carry > 5 % of the signature's energy
MIN_SHARE = 0.25             # a named effect removes >= 1/4 of the residual power above the noise
NULL = "(none)"               # _refits key of the refit without a new effect
SCREEN_P = 1.0               # refit every effect (simulations are cheap); set < 1 to screen by score
# No wall-clock cap on a candidate refit: the verdict must not depend on how busy the machine is
# (max_nfev bounds the work instead; a diverging refit is still not evidence).
REFIT_SECONDS = math.inf

def separating_tests() -> dict[frozenset[str], str]:
    """{pair of effects: the experiment that separates them}, as the effects declare it
    (``Effect.confused_with``)."""
    out: dict[frozenset[str], str] = {}
    for name, eff in all_effects().items():
        for other, text in eff.confused_with.items():
            out.setdefault(frozenset({name, other}), text)
    return out


def separating_test(names: Sequence[str]) -> str:
    """The experiment that would tell these effects apart (declared by the effects, or built from
    their signatures)."""
    key = frozenset(names)
    table = separating_tests()
    if key in table:
        return table[key]
    for pair, text in table.items():
        if pair <= key:
            return text
    parts = []
    for n in names:
        e = get_effect(n)
        parts.append(f"{n} shows as '{e.signature}' in {', '.join(e.shows_in)} tests")
    return ("tests that excite one signature without the other: " + "; ".join(parts)
            + "; vary velocity, current and pressure independently")


# --- statistics ---------------------------------------------------------------------------------
@dataclass
class ScoreResult:
    stat: float
    df: int
    p_value: float
    z: float
    explained: float   # share of the signature the nuisance columns explain (collinearity)


def score_test(r: np.ndarray, x: np.ndarray, z: np.ndarray, slices: Sequence[slice], lag: int,
               one_sided: bool, r_var: np.ndarray | None = None) -> ScoreResult:
    """LM test of the columns z against residual r with nuisance columns x (all weighted).

    The HAC covariance is taken from u_t = (M_X z)_t e_t with e = r (restricted residual, the
    classical LM form) or, when given, e = r_var: the residual of the refit with the effect, which
    is asymptotically the same under the null and is not inflated by the very misfit the effect
    explains under the alternative (a robust LM form).
    """
    if x.shape[1]:
        q, _ = np.linalg.qr(x)
        zp = z - q @ (q.T @ z)
        rp = r - q @ (q.T @ r)
    else:
        zp, rp = z, r
    nz = float(np.sum(z * z))
    explained = 1.0 - float(np.sum(zp * zp)) / nz if nz > 0 else 1.0
    s = zp.T @ rp
    e = rp if r_var is None else (r_var - q @ (q.T @ r_var) if x.shape[1] else r_var)
    u = zp * e[:, None]
    u = u - u.mean(axis=0)
    v = hac_cov_fast(u, slices, lag)
    k = z.shape[1]
    if k == 1:
        var = float(v[0, 0])
        zval = float(s[0] / math.sqrt(var)) if var > 0 else 0.0
        stat = zval * zval
        p = float(stats.norm.sf(zval)) if one_sided else float(stats.chi2.sf(stat, 1))
        return ScoreResult(stat, 1, p, zval, explained)
    vinv = np.linalg.pinv(v)
    stat = float(s @ vinv @ s)
    return ScoreResult(stat, k, float(stats.chi2.sf(stat, k)), math.sqrt(max(stat, 0.0)), explained)


def heldout_split(runs: Sequence[TestRun]) -> set[str]:
    """Every third test (campaign order) of each kind that has three or more (stratified, deterministic)."""
    by_kind: dict[str, list[str]] = {}
    for r in runs:
        by_kind.setdefault(r.kind or str(r.meta.get("test_kind", "unknown")), []).append(r.name)
    held: set[str] = set()
    for names in by_kind.values():
        if len(names) >= 3:
            held.update(names[1::3])
    return held


# --- the diagnosis ---------------------------------------------------------------------------------
@dataclass
class Candidate:
    effect: str
    round: int
    score: ScoreResult
    rank: int
    refit: str = "none"
    significant: bool = False
    nrmse_before: dict = field(default_factory=dict)
    nrmse_after: dict = field(default_factory=dict)
    parameters: dict = field(default_factory=dict)
    delta_bic: float | None = None
    bic: float | None = None
    n_eff: float | None = None
    heldout_before: float | None = None
    heldout_after: float | None = None
    heldout_z: float | None = None
    systematic_share: float | None = None
    fit: S.FitResult | None = None

    def to_json(self) -> dict:
        return {
            "effect": self.effect,
            "significant": bool(self.significant),
            "nrmse_before": self.nrmse_before,
            "nrmse_after": self.nrmse_after,
            "parameters": self.parameters,
            "score_stat": _f(self.score.stat),
            "score_df": self.score.df,
            "score_z": _f(self.score.z),
            "p_value": _f(self.score.p_value),
            "p_threshold": None,
            "collinear_with_model": _f(self.score.explained),
            "delta_bic": _f(self.delta_bic),
            "n_eff": _f(self.n_eff),
            "heldout_nrmse_before": _f(self.heldout_before),
            "heldout_nrmse_after": _f(self.heldout_after),
            "heldout_z": _f(self.heldout_z),
            "systematic_share": _f(self.systematic_share),
            "refit": self.refit,
            "round": self.round,
            "rank_in_round": self.rank,
        }


def systematic_share(ssr_before: float, ssr_after: float, n: int) -> float:
    """Share of the residual power above the noise floor that a refit removed: (SSR_before -
    SSR_after) / (SSR_before - n), for residuals weighted by the noise level (floor 1 per
    sample); 0 when the model leaves nothing above the noise."""
    above = ssr_before - float(n)
    if above <= 1e-12 * max(ssr_before, 1.0):
        return 0.0
    return float((ssr_before - ssr_after) / above)


def judge(p_value: float, level: float, held_presence: bool, delta_bic: float, ok_held: bool,
          share: float) -> tuple[bool, bool]:
    """The rules of step 2 for one refitted candidate: (significant, rival).

    Significant: present (score p < level, or the held-out improvement at that level), better
    by the BIC margin, the held-out rule met, and material (share >= MIN_SHARE).  A rival is not
    shown present but fits as well by the other three rules: it may make the named effect's
    group ambiguous, never be named itself."""
    fits = bool(delta_bic < -BIC_MARGIN and ok_held and share >= MIN_SHARE)
    present = bool(p_value < level or held_presence)
    return fits and present, fits and not present


def _f(v: float | None) -> float | None:
    if v is None or not math.isfinite(float(v)):
        return None
    return float(v)


def _weighted_rms(y: np.ndarray, yhat: np.ndarray, m: np.ndarray) -> float:
    d = (y - yhat)[m]
    return float(math.sqrt(np.mean(d * d))) if d.size else math.nan


def _heldout_nrmse(y: np.ndarray, yhat: np.ndarray, camp: S.Campaign, held: set[str]) -> float | None:
    """Held-out error: mean over channels of the pooled NRMSE on the held-out tests."""
    if not held:
        return None
    vals = [v for v in campaign_nrmse(y, yhat, camp, held).values() if v is not None]
    return float(np.mean(vals)) if vals else None


def _refit_worker(camp: S.Campaign, args: tuple) -> S.FitResult:
    probe, free, y_probe, jac0, mask, max_nfev = args
    ev = S.Evaluator(camp, workers=1)
    f = S.lm_fit(ev, probe, free, y0=y_probe, jac0=jac0, mask=mask, max_nfev=max_nfev, max_seconds=REFIT_SECONDS)
    return f


class Diagnoser:
    """The greedy diagnosis on one campaign (see module docstring)."""

    def __init__(self, runs: Sequence[TestRun], start: ParameterSet, progress: Callable[[str], None] | None = None,
                 alpha: float = ALPHA, max_effects: int = 3, max_refits: int = 9, refit_nfev: int = 16,
                 base_nfev: int = 40, polish_nfev: int = 24, workers: int | None = None,
                 effects: Sequence[str] | None = None, heldout: bool = True, staged_start: bool = False,
                 clues: bool = True, scheduler: str | None = None):
        self.camp = S.Campaign.build(runs)
        # the candidate refits on a Dask cluster when one is named (workbench/cluster.py); else in
        # this process's simulation threads, which share the campaign without copying it (the
        # kernel releases the GIL, so threads use the cores as worker processes would)
        self.scheduler = scheduler_address(scheduler)
        if not self.camp.channels:
            raise ValueError("no measured channel common to all runs")
        if staged_start:
            # from a parameter file (not a fitted set): the baseline fit starts from the paper's
            # staged estimates of this campaign (each parameter from the tests that carry it, the
            # holds' gas exponent tested), not from values that may be far from this strut; the
            # fit's optimum is the same, its basin is not
            from .identify import identify

            start = identify(runs, start, progress=False, refine_fit=False).params
        self.start = start
        self.progress = progress or (lambda s: None)
        self.effects = [e for e in (effects or list(all_effects())) if e not in start.effects]
        self.alpha = alpha
        self.level = alpha / max(1, len(self.effects))
        self.max_effects = max_effects
        self.max_refits = max_refits
        self.refit_nfev = refit_nfev
        self.base_nfev = base_nfev
        self.polish_nfev = polish_nfev
        self.ev = S.Evaluator(self.camp, workers)
        self.held = heldout_split(self.camp.runs) if heldout else set()
        self.train = self.camp.run_mask({r.name for r in self.camp.runs} - self.held)
        self.hmask = self.camp.run_mask(self.held)
        self.timing: dict[str, float] = {}
        self.with_clues = clues  # verdict.clues when something is unexplained (False: skipped, for the bench)

    def free_of(self, ps: ParameterSet) -> tuple[str, ...]:
        free = list(S.BASE_FREE)
        for e in ps.effects:
            free.extend(p for p in get_effect(e).fitted if p not in free)
        return tuple(free)

    def _tick(self, key: str, t0: float) -> None:
        self.timing[key] = self.timing.get(key, 0.0) + time.perf_counter() - t0

    def run(self) -> dict:
        try:
            return self._run()
        finally:
            self.ev.close()

    def _stats_model(self, fit_res: S.FitResult, n_params: int, lag_tau: tuple[int, float]) -> tuple[float, float]:
        """(BIC, n_eff) of a fit on the training samples."""
        n = int(self.train.sum())
        n_eff = max(n / lag_tau[1], float(len(self.camp.runs)))
        sigma2 = fit_res.ssr / n
        return n_eff * math.log(max(sigma2, 1e-300)) + n_params * math.log(n_eff), n_eff

    def _run(self) -> dict:
        camp, y = self.camp, self.camp.y
        t0 = time.perf_counter()
        free = self.free_of(self.start)
        self.progress(f"diagnose: {len(camp.runs)} tests, {camp.n} samples at ~{S.CAMPAIGN_EVAL_RATE_HZ:g} Hz, "
                      f"{len(self.held)} held out; fitting the baseline ({', '.join(free)})")
        model = S.lm_fit(self.ev, self.start, free, mask=self.train, max_nfev=self.base_nfev,
                         progress=self.progress)
        self._tick("baseline fit", t0)
        yhat_baseline = model.yhat
        yhat_params_baseline = model.params
        missing: list[str] = []
        ambiguous: list[dict] = []
        ladder = [{"model": "baseline", "effects": list(model.params.effects),
                   "nrmse": campaign_nrmse(y, model.yhat, camp),
                   "parameters": {k: float(model.params.values[k]) for k in self.free_of(model.params)}}]
        cands: dict[str, Candidate] = {}
        remaining = list(self.effects)
        rnd = 0
        skipped: list[dict] = []
        while len(missing) < self.max_effects:
            rnd += 1
            ps = model.params
            # a candidate that replaces the same exclusive part of the model as one already in it
            # cannot join this model: it leaves the race with a note, the diagnosis goes on
            for e in list(remaining):
                clash = exclusive_conflict([*ps.effects, e])
                if clash is not None:
                    remaining.remove(e)
                    other = ", ".join(o for o in clash[1] if o != e)
                    skipped.append({"effect": e, "round": rnd, "reason": (
                        f"replaces '{clash[0]}' like {other}, which the model already has; enable only one")})
                    self.progress(f"round {rnd}: {e} skipped: {skipped[-1]['reason']}")
            if not remaining:
                break
            t0 = time.perf_counter()
            free = self.free_of(ps)
            yhat = model.yhat
            x = S.jacobian(self.ev, ps, free, yhat)
            self._tick("nuisance Jacobian", t0)
            t0 = time.perf_counter()
            sigs = S.effect_signatures(self.ev, ps, remaining, yhat)
            self._tick("effect signatures", t0)
            t0 = time.perf_counter()
            r = y - yhat
            tr = self.train
            idx = np.nonzero(tr)[0]
            slices = _mask_slices(camp, tr)
            r_t = r[idx]
            lag_tau = residual_lag(r_t, slices)
            before_all = campaign_nrmse(y, yhat, camp)
            scores: dict[str, ScoreResult] = {}
            for e in remaining:
                scores[e] = score_test(r_t, x[idx], sigs[e].columns[idx], slices, lag_tau[0], S.one_sided(e)
                                       if sigs[e].columns.shape[1] == 1 else False)
            order = sorted(remaining, key=lambda e: (scores[e].p_value, -scores[e].stat))
            self._tick("score tests", t0)
            self.progress(f"round {rnd}: HAC lag {lag_tau[0]} samples, tau_int {lag_tau[1]:.1f}; scores: "
                          + ", ".join(f"{e} p={scores[e].p_value:.2g}" for e in order))
            for rank, e in enumerate(order, start=1):
                cands[e] = Candidate(e, rnd, scores[e], rank, nrmse_before=before_all)
            # linearised estimate for every effect (cheap): one Gauss-Newton step
            for e in order:
                c = cands[e]
                a = np.hstack([x, sigs[e].columns])
                delta = np.linalg.lstsq(a[idx], r_t, rcond=None)[0]
                k = sigs[e].columns.shape[1]
                c.nrmse_after = campaign_nrmse(y, yhat + a @ delta, camp)
                c.parameters = _linear_parameters(sigs[e], delta[-k:])
                c.refit = "linearized"
            # nonlinear refits of the significant ones (best scores first), in parallel
            t0 = time.perf_counter()
            to_fit = [e for e in order if scores[e].p_value < SCREEN_P][:self.max_refits]
            fits = self._refits(ps, free, x, sigs, to_fit, yhat)
            self._tick("refits", t0)
            # the reference each candidate is judged against: the model refitted without any new
            # effect, with the same budget (when that fits better).  A candidate's refit also
            # carries on the baseline's own parameters; what it gains by that alone (a lag still
            # on its way back from a bound: tau_m 0.38 -> 1.55 ms after a leak was added) is no
            # evidence for the effect -- it would name herschel_bulkley at n 1.017.
            null = fits.pop(NULL)
            ref = null if null.ssr < model.ssr else model
            if ref is null:
                self.progress(f"  refit without a new effect: cost {model.ssr:.5g} -> {null.ssr:.5g} "
                              "(the reference for this round's candidates)")
            base_bic, _ = self._stats_model(ref, len(free), lag_tau)
            held_before = _heldout_nrmse(y, ref.yhat, camp, self.held)
            sig_fits: list[tuple[float, str]] = []
            alt_fits: list[tuple[float, str]] = []
            for e in to_fit:
                c, f = cands[e], fits[e]
                c.fit = f
                c.refit = "nonlinear"
                c.nrmse_after = campaign_nrmse(y, f.yhat, camp)
                eff = get_effect(e)
                c.parameters = {p: float(f.params.values[p]) for p in eff.fitted}
                bic, n_eff = self._stats_model(f, len(f.free), lag_tau)
                c.bic, c.n_eff = bic, n_eff
                c.delta_bic = bic - base_bic
                # robust score: HAC variance from the refit's residual (see score_test)
                c.score = score_test(r_t, x[idx], sigs[e].columns[idx], slices, lag_tau[0],
                                     S.one_sided(e) if sigs[e].columns.shape[1] == 1 else False,
                                     r_var=(y - f.yhat)[idx])
                c.heldout_before = held_before
                c.heldout_after = _heldout_nrmse(y, f.yhat, camp, self.held)
                ok_held = True
                held_presence = False  # the held-out tests alone show the effect at the score test's level
                if self.held:
                    # bandwidth from the refit's held-out residual: what is left is what correlates
                    hidx = np.nonzero(self.hmask)[0]
                    h_lag = residual_lag((y - f.yhat)[hidx], _mask_slices(camp, self.hmask))[0]
                    hz = _heldout_z(y, ref.yhat, f.yhat, camp, self.hmask, h_lag)
                    c.heldout_z = hz
                    col = sigs[e].columns[:, 0]
                    share = float(np.sum(col[self.hmask] ** 2) / max(np.sum(col ** 2), 1e-300))
                    if share > HELD_SHARE:
                        # the held-out tests carry the signature: they must improve beyond noise
                        ok_held = hz > HELDOUT_Z
                        held_presence = hz > stats.norm.isf(self.level)
                    else:
                        ok_held = hz > -HELDOUT_Z  # no signature held out: must not get worse
                c.systematic_share = systematic_share(ref.ssr, f.ssr, int(tr.sum()))
                c.significant, rival = judge(c.score.p_value, self.level, held_presence, c.delta_bic, ok_held,
                                             c.systematic_share)
                if c.significant:
                    sig_fits.append((bic, e))
                elif rival:
                    alt_fits.append((bic, e))  # explains the data by the BIC: a rival for ambiguity
            if not sig_fits:
                model = ref  # the model as far as it converged
                break
            sig_fits.sort()
            best_bic, best = sig_fits[0]
            # ambiguity: BIC of the alternatives within the margin of the best, n_eff of the best fit
            best_fit = cands[best].fit
            assert best_fit is not None
            lt_best = residual_lag((y - best_fit.yhat)[idx], slices)
            group = [best]
            for _bic, e in sorted(sig_fits[1:] + alt_fits):
                fe = cands[e].fit
                assert fe is not None
                n = int(tr.sum())
                n_eff_b = max(n / lt_best[1], float(len(camp.runs)))
                d = n_eff_b * math.log(fe.ssr / best_fit.ssr) + (len(fe.free) - len(best_fit.free)) * math.log(n_eff_b)
                if d < BIC_MARGIN:
                    group.append(e)
            if len(group) > 1:
                ambiguous.append({"effects": group, "separating_test": separating_test(group)})
            missing.append(best)
            self.progress(f"round {rnd}: adding {best} (delta BIC {cands[best].delta_bic:.4g})"
                          + (f"; ambiguous with {', '.join(group[1:])}" if len(group) > 1 else ""))
            model = self._polish(best_fit)
            # the named effect's figures are those of the converged model it is added in (a
            # refit capped at refit_nfev may stop short: tau_th 1.0 s refit, 2.0 s polished)
            cands[best].parameters = {p: float(model.params.values[p]) for p in get_effect(best).fitted}
            cands[best].nrmse_after = campaign_nrmse(y, model.yhat, camp)
            remaining.remove(best)
            ladder.append({"model": "+ " + " + ".join(missing), "effects": list(model.params.effects),
                           "nrmse": cands[best].nrmse_after,
                           "parameters": {k: float(model.params.values[k]) for k in self.free_of(model.params)}})
        self.final = model
        # what the final model still leaves above the noise, and where (never "nothing missing"
        # over a misfit)
        t0 = time.perf_counter()
        unexplained = remainder.unexplained(camp, y, model.yhat, yhat_baseline)
        self._tick("remainder", t0)
        # hints for a person: generic terms tested against what is left (clues.py; never a verdict)
        t0 = time.perf_counter()
        from . import clues

        hints = (clues.from_diagnosis(self.ev, model.params, model.yhat, self.free_of(model.params), unexplained,
                                      score_test) if self.with_clues and unexplained else [])
        self._tick("clues", t0)
        proxies = likely_proxies(missing, model.params)
        # signs that the fitted parameters are not the strut's (trouble.py): the baseline's or the
        # final model's parameters at a bound, a clue that one of them differs between tests
        troubles = trouble.at_bounds(yhat_params_baseline, self.free_of(yhat_params_baseline))
        seen = {t["parameter"] for t in troubles}
        troubles += [t for t in trouble.at_bounds(model.params, self.free_of(model.params))
                     if t["parameter"] not in seen]
        troubles += trouble.differing_parameters(hints)
        level = self.level
        out_c = []
        untestable = []
        for e in self.effects:
            if e in cands:
                j = cands[e].to_json()
                j["p_threshold"] = level
                # an effect that shows only in channels the data lack cannot be told absent: say so
                # rather than let "not significant" read as evidence (seal friction without force_n)
                shows = get_effect(e).channels
                j["testable"] = any(ch in camp.channels for ch in shows)
                if not j["testable"]:
                    j["untestable_reason"] = (f"shows only in {', '.join(shows)}, which the campaign lacks "
                                              f"(needs {', '.join(COLUMNS[ch] for ch in shows)} in every run)")
                    untestable.append({"effect": e, "reason": j["untestable_reason"]})
                out_c.append(j)
        # effects in the order added first, then by evidence
        order_key = {e: i for i, e in enumerate(missing)}
        out_c.sort(key=lambda c: (order_key.get(c["effect"], len(order_key)), c["round"] * -1,
                                  c["p_value"] if c["p_value"] is not None else 1.0))
        return {
            "candidates": out_c,
            "verdict": {"missing": missing, "ambiguous": ambiguous, "unexplained": unexplained, "clues": hints,
                        "likely_proxies": proxies, "troubles": troubles, "baseline_reliable": not troubles},
            "candidates_considered": list(self.effects),
            "untestable": untestable,
            "skipped": skipped,
            "notes": _notes(missing, model.params),
            "final_parameters": {k: float(v) for k, v in model.params.values.items()
                                 if k in self.free_of(model.params)},
            "ladder": ladder,
            "settings": {"alpha": self.alpha, "alpha_per_effect": level, "bic_margin": BIC_MARGIN,
                         "heldout_tests": sorted(self.held), "eval_rate_hz": S.CAMPAIGN_EVAL_RATE_HZ,
                         "noise_sigma": camp.sigma, "nrmse_floor": remainder.noise_floors(camp, y),
                         "simulations": self.ev.nsim,
                         "timing_s": {k: round(v, 3) for k, v in self.timing.items()}},
        }

    def _polish(self, fit: S.FitResult) -> S.FitResult:
        """Carry the chosen refit on to convergence (fresh Jacobian): the next round's score tests
        and BICs are measured against this model, and an unconverged one would let any candidate
        look significant by merely finishing the previous fit."""
        t0 = time.perf_counter()
        f = S.lm_fit(self.ev, fit.params, fit.free, y0=fit.yhat, mask=self.train, max_nfev=self.polish_nfev)
        self._tick("polish", t0)
        self.progress(f"  polish +{'+'.join(fit.params.effects)}: {f.nfev} simulations, "
                      f"cost {fit.ssr:.5g} -> {f.ssr:.5g}")
        return f if f.ssr < fit.ssr else fit

    def _refits(self, ps: ParameterSet, free: tuple[str, ...], x: np.ndarray, sigs: dict,
                names: list[str], yhat: np.ndarray) -> dict[str, S.FitResult]:
        """Refits with each named effect, and (key NULL) without any new effect, all from the
        current model ``ps`` with the same budget, in parallel."""
        jobs: list[tuple] = []
        owner: list[str] = []

        def add(name: str, start: ParameterSet, fr: tuple[str, ...], y0: np.ndarray, jac0: np.ndarray) -> None:
            jobs.append((start, fr, y0, jac0, self.train, self.refit_nfev))
            owner.append(name)
            reset = released_at_bounds(start, self.start, free)
            if reset is not None:
                # a baseline parameter sat at a bound: with the effect in, the compensation it
                # made may be released -- refit from its start value too, keep the better
                jobs.append((reset, fr, None, jac0, self.train, self.refit_nfev))
                owner.append(name)

        add(NULL, ps, tuple(free), yhat, x)
        for e in names:
            sig = sigs[e]
            cols = sig.columns
            if S._sentinel(e):  # the off->probe column is no derivative: difference at the probe instead
                cols = cols.copy()
                cols[:, 0] = S.jacobian(self.ev, sig.probe, [get_effect(e).strength], sig.y_probe, rel_step=0.05)[:, 0]
            jac0 = np.hstack([x, cols])
            fr = tuple(free) + tuple(p for p in sig.names if p not in free)
            add(e, sig.probe, fr, sig.y_probe, jac0)
        pool = self.ev._get_pool() if len(jobs) > 1 else None
        if self.scheduler is not None:
            with Runner("dask", address=self.scheduler) as runner:
                res = runner.map(_refit_worker, jobs, shared=self.camp)
            self.ev.nsim += sum(f.nfev for f in res)
        elif pool is not None:
            res = list(pool.map(lambda j: _refit_worker(self.camp, j), jobs))
            self.ev.nsim += sum(f.nfev for f in res)
        else:
            res = [S.lm_fit(self.ev, *j[:2], y0=j[2], jac0=j[3], mask=j[4], max_nfev=j[5], max_seconds=REFIT_SECONDS)
                   for j in jobs]
        best: dict[str, S.FitResult] = {}
        for e, f in zip(owner, res, strict=True):
            self.progress(f"  refit +{e}: {f.nfev} simulations, cost {f.history[0]:.5g} -> {f.ssr:.5g}")
            if e not in best or f.ssr < best[e].ssr:
                best[e] = f
        return {e: best[e] for e in [NULL, *names]}


def released_at_bounds(ps: ParameterSet, start: ParameterSet, free: Sequence[str]) -> ParameterSet | None:
    """``ps`` with every free baseline parameter that sits at a declared bound put back to its
    value in ``start`` (None when none does).  A fit without the missing effect drives parameters
    to their bounds to stand in for it (a lag at its 0.1 ms floor for a leak), and from a bound
    the refit's trust region grows only geometrically (~10 steps from 0.1 ms to 1.5 ms)."""
    decls = all_declarations(ps.effects)
    out = None
    for n in free:
        d, v = decls[n], ps.values[n]
        span = d.upper - d.lower
        if n in start.values and (v <= d.lower + 1e-9 * span or v >= d.upper - 1e-9 * span):
            out = out or ps.copy()
            out.values[n] = float(start.values[n])
    return out


def _mask_slices(camp: S.Campaign, mask: np.ndarray) -> list[slice]:
    """Segment slices re-indexed into the compressed vector v[mask]."""
    out = []
    k = 0
    for s in camp.run_slices():
        if mask[s.start]:
            n = s.stop - s.start
            out.append(slice(k, k + n))
            k += n
    return out


def _heldout_z(y: np.ndarray, before: np.ndarray, after: np.ndarray, camp: S.Campaign, hmask: np.ndarray,
               lag: int) -> float:
    """Improvement of the held-out squared error in HAC standard errors (positive = better).

    Diebold-Mariano on the loss differential d = e_before^2 - e_after^2, summed over the held-out
    segments (test x channel, independent of one another); the variance of the sum is the sum of
    each segment's Newey-West variance about its own mean.  Demeaning with one mean over all
    segments instead would count the differences between segments -- a fast stroke improves by
    far more than a slow one -- as a long-correlated noise and hide a clear improvement."""
    idx = np.nonzero(hmask)[0]
    d = ((y - before) ** 2 - (y - after) ** 2)[idx]
    sl = _mask_slices(camp, hmask)
    dc = d.copy()
    for s in sl:
        if s.stop > s.start:
            dc[s] -= dc[s].mean()
    v = hac_cov_fast(dc[:, None], sl, lag)[0, 0]
    return float(d.sum() / math.sqrt(v)) if v > 0 else 0.0


def _linear_parameters(sig: S.Signature, delta_u: np.ndarray) -> dict[str, float]:
    """Effect parameters after the linearised step (SI), clipped to their bounds."""
    from ..params import all_declarations

    out = {}
    decls = all_declarations(sig.probe.effects)
    eff = get_effect(sig.effect)
    for i, name in enumerate(sig.names):
        sc = S.param_scale(sig.probe, name)
        if name == eff.strength:
            base = sig.probe.values[name] if S._sentinel(sig.effect) else eff.neutral
        else:
            base = sig.probe.values[name]
        v = base + float(delta_u[i]) * sc
        out[name] = float(np.clip(v, decls[name].lower, decls[name].upper))
    return out


def likely_proxies(named: Sequence[str], ps: ParameterSet) -> list[dict]:
    """Named effects whose fitted parameters lie outside the range the effect declares plausible
    for a real strut (``Parameter.plausible``): the effect fits, but most likely stands in for
    physics the library lacks (a shear-thinning index of 0.47 where MR fluids thicken)."""
    out = []
    for e in named:
        for p in get_effect(e).parameters:
            if p.name not in get_effect(e).fitted or p.plausible is None or p.name not in ps.values:
                continue
            v = float(ps.values[p.name])
            if not p.plausible[0] <= v <= p.plausible[1]:
                out.append({"effect": e, "parameter": p.name, "value": v, "plausible": list(p.plausible),
                            "unit": p.unit})
    return out


def ladder_parameter_sets(res: dict, base: ParameterSet | None = None) -> list[tuple[str, ParameterSet]]:
    """The fitted models of a diagnosis result's ladder as parameter sets."""
    base = base or load_parameter_set("identified")
    out = []
    for step in res.get("ladder", []):
        ps = base.with_effects(step["effects"])
        for k, v in step["parameters"].items():
            ps.values[k] = float(v)
        out.append((step["model"], ps))
    return out


def diagnose(runs: Sequence[TestRun], start: ParameterSet | None = None,
             progress: Callable[[str], None] | None = None, **kw: object) -> dict:
    """Diagnose a campaign; returns the JSON-ready result (keys: docs/formats.md)."""
    d = Diagnoser(runs, start or load_parameter_set("identified"), progress, **kw)  # type: ignore[arg-type]
    return d.run()


def _notes(missing: Sequence[str], ps: ParameterSet) -> list[str]:
    """What the named effects' fitted values suggest about the data themselves."""
    notes = []
    if "sensor_offset" in missing:
        off = (ps.values["offset_fluid_pa"], ps.values["offset_gas_pa"])
        atm = ps.values["p_atm_pa"]
        if all(abs(v - atm) < 0.1 * atm for v in off):
            notes.append(f"both transducer offsets are about one atmosphere ({off[0] / 1e3:.1f} and "
                         f"{off[1] / 1e3:.1f} kPa): the pressures look absolute, logged as gauge "
                         "(the documented columns are gauge Pa)")
    return notes


# --- CLI ---------------------------------------------------------------------------------------------
def format_result(res: dict) -> str:
    lines = ["effect               signif  p-value    dBIC      share  "
             "nrmse p_fluid  p_gas   force   (before -> after)"]
    for c in res["candidates"]:
        b, a = c["nrmse_before"], c["nrmse_after"]

        def pair(ch: str, b: dict = b, a: dict = a) -> str:
            if b.get(ch) is None or a.get(ch) is None:
                return "   -   "
            return f"{b[ch]:.3f}->{a[ch]:.3f}"
        dbic = f"{c['delta_bic']:.4g}" if c["delta_bic"] is not None else "-"
        p = f"{c['p_value']:.2g}" if c["p_value"] is not None else "-"
        share = f"{c['systematic_share']:.2f}" if c.get("systematic_share") is not None else "-"
        sig = "n/a" if c.get("testable") is False else ("yes" if c["significant"] else "no")
        lines.append(f"{c['effect']:<20} {sig:<6} {p:<10} {dbic:<9} {share:<6} "
                     f"{pair('p_fluid')}  {pair('p_gas')}  {pair('force')}")
    v = res["verdict"]
    left = v.get("unexplained") or []
    if v["missing"]:
        lines.append("missing: " + ", ".join(v["missing"]))
    elif not left:
        lines.append("missing: none")
    else:
        lines.append("missing: no candidate effect explains the misfit below (the verdict is unreliable "
                     "until the model fits)")
    for px in v.get("likely_proxies") or []:
        lines.append(f"likely proxy: {px['effect']} fitted {px['parameter']} = {px['value']:.4g} {px['unit']}, outside "
                     f"the plausible {px['plausible'][0]:g}-{px['plausible'][1]:g}: it fits, but probably stands in "
                     "for physics the library lacks")
    lines.extend(remainder.describe(left, v["missing"]))
    from . import clues

    lines.extend(clues.describe(v.get("clues") or []))
    if not left:
        lines.append("the final model reaches the noise floor on every channel")
    lines.extend(trouble.lines(v.get("troubles") or []))
    for g in v["ambiguous"]:
        lines.append(f"ambiguous: {' / '.join(g['effects'])}: {g['separating_test']}")
    for u in res.get("untestable", []):
        lines.append(f"untestable: {u['effect']}: {u['reason']}")
    for u in res.get("skipped", []):
        lines.append(f"skipped: {u['effect']} (round {u['round']}): {u['reason']}")
    for note in res.get("notes", []):
        lines.append(f"note: {note}")
    return "\n".join(lines)


def load_runs(paths: Sequence[str], raw_displacement: bool = False) -> list[TestRun]:
    from .loading import load_campaign

    return load_campaign(paths, denoise_displacement=not raw_displacement)


def main(args: argparse.Namespace) -> int:
    from ..io_csv import atomic_write_text
    from .loading import check_inputs

    # a bad argument is refused before any loading (one line, exit 2: a ConfigError)
    cands = names_of(getattr(args, "candidates", "") or "") or None
    unknown = [e for e in cands or () if e not in all_effects()]
    if unknown:
        raise ConfigError(f"--candidates: unknown effect {', '.join(unknown)} (known: {', '.join(all_effects())})")
    runs = load_runs(args.paths, bool(getattr(args, "raw_displacement", False)))
    start = load_parameter_set(args.params, names_of(getattr(args, "effects", "")))
    check_inputs(runs, start)
    quiet = bool(getattr(args, "quiet", False))
    t0 = time.perf_counter()
    res = diagnose(runs, start, progress=None if quiet else Progress(quiet=False), effects=cands,
                   staged_start=True, scheduler=getattr(args, "scheduler", None))
    res["settings"]["elapsed_s"] = round(time.perf_counter() - t0, 2)
    print(format_result(res))
    if getattr(args, "json", None):
        atomic_write_text(args.json, json.dumps(res, indent=2) + "\n")
        print(f"wrote {args.json}", file=sys.stderr if quiet else sys.stdout)
    return 0
