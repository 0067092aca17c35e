"""Finite-difference sensitivities of the simulated outputs, and a fast output-error refit.

The diagnosis (``diagnose.py``) needs, at a fitted parameter point,

* the weighted residual ``r = (y - yhat) / sigma_c`` stacked over runs, channels and samples,
* the Jacobian of the weighted model outputs with respect to the baseline parameters
  (the nuisance columns of the score test), and
* each effect's *signature*: d yhat / d strength at the neutral value, by a finite difference
  to a probe strength (a directional derivative; for effects with a threshold, e.g. a
  vapour-pressure floor, the probe is finite so the direction is the plausible alternative).

Everything is evaluated on an :class:`Campaign`: the runs simulated at their full input rate
(the kernel needs the full-rate excitation, docs/model.md section 1) and compared at a decimated
evaluation rate (``CAMPAIGN_EVAL_RATE_HZ``, 1 kHz: the outputs' bandwidth is set by the 2.5 ms pressure time
constant, so 1 kHz keeps the information and makes the statistics cheap).

Simulations are independent, so a Jacobian's columns run in a thread pool (2 cores here).
The refit (:func:`lm_fit`) is Levenberg-Marquardt with Broyden rank-one Jacobian updates
started from the Jacobian the score test already computed, so a refit costs a handful of
simulations instead of a full finite-difference Jacobian per iteration.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ..dataset import CHANNELS, TestRun
from ..effects import all_effects, get_effect
from ..params import ParameterSet, all_declarations
from ..strut import StrutModel, half_pole_step_s
from .run_inputs import model_inputs
from .signals import clipped, noise_sigma
from .threads import worker_threads

BASE_FREE = ("mu_pa_s", "tau_y_1a_pa", "i_sat_a", "beta_pa", "va0_m3", "m_poly", "tau_m_s")
# the rate a Campaign compares outputs at [Hz]: the diagnosis' fits and tests, the campaign NRMSE
CAMPAIGN_EVAL_RATE_HZ = 1000.0
MAX_STEP_CAP_S = 100e-6

# The score-test probe is PROBE_FRACTION of an effect's plausible magnitude (``nominal_strength``).
PROBE_FRACTION = 0.5
REFRESH_BELOW = 0.05   # LM: an accepted step that gains less than 5 % refreshes the Jacobian


def stable_step_s(ps: ParameterSet) -> float:
    """Internal RK4 step [s]: ``strut.half_pole_step_s`` (half the fastest chamber pole
    tau_c = v2 R_N / beta at full stroke, docs/model.md section 1; half the lag; inertia's ringing), capped
    at 100 us, which keeps the step error far below transducer noise (checked against the 25 us
    reference step)."""
    return float(max(5e-6, min(MAX_STEP_CAP_S, half_pole_step_s(ps))))


def simulate(ps: ParameterSet, runs: Sequence[TestRun], max_step_s: float | None = None) -> dict:
    """Predictions for every run (full input rate), {run name: Prediction}.

    Every run with the same parameters (whatever its kind), so the diagnosis and the fit see one
    prediction of a run."""
    step = max_step_s or stable_step_s(ps)
    model = StrutModel(ps, max_step_s=step)
    out = {}
    for r in runs:
        x, v = model_inputs(r)  # a run's own inputs (fused once: a Campaign's runs already are)
        out[r.name] = model.simulate(r.time_s, x, v, r.current_a)
    return out


def clean_displacement(run: TestRun) -> TestRun:
    """The run with the displacement the model is driven by (``identify.model_inputs``: x fused
    with the velocity channel's integral, see :mod:`mr_strut_model.inputs`), computed once for
    every simulation of a fit.  A noisy LVDT x (5 um) fed raw would inject beta a2i dx / v2
    (~15 kPa) of pressure error that is no model error at all (errors in variables)."""
    x, _ = model_inputs(run)
    if x is run.displacement_m:
        return run
    new = TestRun(run.name, run.time_s, x, run.velocity_m_s, run.current_a, run.p_fluid_pa, run.p_gas_pa,
                  run.force_n, run.current_cmd_a, run.kind, dict(run.meta))
    new.meta["displacement_fused"] = True
    return new


@dataclass
class Campaign:
    """Runs with measured outputs, the evaluation decimation and per-channel weights."""

    runs: list[TestRun]
    channels: tuple[str, ...]
    stride: dict[str, int]
    sigma: dict[str, float]
    y: np.ndarray = field(repr=False)
    # index bookkeeping of the stacked vector: (run name, channel) -> slice
    index: dict[tuple[str, str], slice] = field(default_factory=dict, repr=False)
    # samples that count (False: the transducer was at the end of its range, see clipped())
    valid: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def build(cls, runs: Sequence[TestRun], eval_rate_hz: float = CAMPAIGN_EVAL_RATE_HZ) -> "Campaign":
        runs = [clean_displacement(r) for r in runs if r.n >= 10]
        channels = tuple(c for c in CHANNELS if all(r.channel(c) is not None for r in runs))
        stride = {r.name: max(1, int(round(r.rate_hz / eval_rate_hz))) if r.rate_hz > 0 else 1 for r in runs}
        sigma: dict[str, float] = {}
        for c in channels:
            sig = np.median([noise_sigma(r.channel(c)) for r in runs])
            spread = float(np.std(np.concatenate([r.channel(c) for r in runs])))
            # floor: noiseless data (or a quantised channel) must not get infinite weight
            sigma[c] = float(max(sig, 1e-4 * spread, 1e-12))
        index: dict[tuple[str, str], slice] = {}
        parts: list[np.ndarray] = []
        valid: list[np.ndarray] = []
        k = 0
        for r in runs:
            for c in channels:
                raw = r.channel(c)[::stride[r.name]]
                ok = ~clipped(raw)
                index[(r.name, c)] = slice(k, k + raw.size)
                parts.append(np.where(ok, raw / sigma[c], 0.0))
                valid.append(ok)
                k += raw.size
        return cls(list(runs), channels, stride, sigma, np.concatenate(parts), index, np.concatenate(valid))

    @property
    def n(self) -> int:
        return int(self.y.size)

    def stack(self, preds: dict) -> np.ndarray:
        """Weighted model outputs stacked like ``y``."""
        out = np.empty(self.n)
        for r in self.runs:
            p = preds[r.name]
            for c in self.channels:
                out[self.index[(r.name, c)]] = p.channel(c)[::self.stride[r.name]] / self.sigma[c]
        if self.valid is not None:
            out[~self.valid] = 0.0
        return out

    def run_slices(self) -> list[slice]:
        """One slice per (run, channel) segment: the units within which residuals correlate."""
        return list(self.index.values())

    def channel_mask(self, channel: str, runs: set[str] | None = None) -> np.ndarray:
        m = np.zeros(self.n, bool)
        for (name, c), s in self.index.items():
            if c == channel and (runs is None or name in runs):
                m[s] = True
        return m

    def run_mask(self, names: set[str]) -> np.ndarray:
        m = np.zeros(self.n, bool)
        for (name, _c), s in self.index.items():
            if name in names:
                m[s] = True
        return m

    def subset(self, names: set[str]) -> "Campaign":
        return Campaign.build([r for r in self.runs if r.name in names])


# --- parallel evaluation ------------------------------------------------------------------
class Evaluator:
    """Simulates parameter sets on a campaign, in a thread pool (the kernel releases the GIL)."""

    def __init__(self, campaign: Campaign, workers: int | None = None):
        self.campaign = campaign
        self.nsim = 0
        self.sim_seconds = 0.0
        self.workers = max(1, worker_threads(2) if workers is None else workers)
        self._pool: ThreadPoolExecutor | None = None

    def __enter__(self) -> "Evaluator":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def _get_pool(self) -> ThreadPoolExecutor | None:
        """Threads: the compiled kernel releases the GIL, so simulations run truly in parallel."""
        if self.workers <= 1:
            return None
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.workers)
        return self._pool

    def _eval(self, ps: ParameterSet) -> np.ndarray:
        """Weighted outputs at ps; all NaN where the model itself fails there (a division by zero
        in the kernel at an extreme parameter combination a fit wanders into): the fit then
        rejects that step or drops that Jacobian column instead of the whole diagnosis crashing."""
        try:
            return self.campaign.stack(simulate(ps, self.campaign.runs))
        except (ZeroDivisionError, FloatingPointError, OverflowError):
            return np.full(self.campaign.y.size, np.nan)

    def output(self, ps: ParameterSet) -> np.ndarray:
        import time

        t0 = time.perf_counter()
        out = self._eval(ps)
        self.sim_seconds += time.perf_counter() - t0
        self.nsim += 1
        return out

    def outputs(self, sets: list[ParameterSet]) -> list[np.ndarray]:
        import time

        if len(sets) <= 1:
            return [self.output(s) for s in sets]
        for s in sets:  # compile / load kernels in the parent first (disk cache), then fork
            StrutModel(s)
        pool = self._get_pool()
        t0 = time.perf_counter()
        res = list(pool.map(self._eval, sets)) if pool is not None else [self._eval(s) for s in sets]
        self.sim_seconds += time.perf_counter() - t0
        self.nsim += len(sets)
        return res


# --- parameter scaling ----------------------------------------------------------------------
def nominal_strength(effect_name: str) -> float:
    """A physically plausible value of the effect's strength parameter (its SI unit)."""
    eff = get_effect(effect_name)
    if eff.strength in eff.magnitude:  # the effect's own declaration (Effect.magnitude)
        return float(eff.magnitude[eff.strength])
    decl = {p.name: p for p in eff.parameters}[eff.strength]
    if decl.default != eff.neutral:
        return float(decl.default)
    return float(eff.neutral + 0.01 * (decl.upper - decl.lower))


def _sentinel(effect_name: str) -> bool:
    """True when the neutral value is a far 'off' sentinel (e.g. p_vap = -1 GPa, tau_th = 1e6 s)."""
    eff = get_effect(effect_name)
    nominal = nominal_strength(effect_name)
    return abs(eff.neutral - nominal) > 100.0 * max(abs(nominal), 1e-300)


def probe_value(effect_name: str) -> float:
    """Strength at which the effect's signature is taken (a modest, plausible magnitude)."""
    eff = get_effect(effect_name)
    nominal = nominal_strength(effect_name)
    if _sentinel(effect_name):
        return nominal
    return eff.neutral + PROBE_FRACTION * (nominal - eff.neutral)


def one_sided(effect_name: str) -> bool:
    """The strength can move from neutral in one direction only (neutral sits at a bound)."""
    eff = get_effect(effect_name)
    decl = {p.name: p for p in eff.parameters}[eff.strength]
    return eff.neutral <= decl.lower or eff.neutral >= decl.upper


def param_scale(ps: ParameterSet, name: str) -> float:
    """Scale for finite differences and for the refit's normalised coordinates (SI unit of name)."""
    decl = all_declarations(ps.effects)[name]
    eff = _effect_of_strength(name)
    if eff is not None and name in ps.values:
        nominal = nominal_strength(eff.name)
        if _sentinel(eff.name):
            return float(max(abs(nominal), 1e-12))
        return float(max(abs(nominal - eff.neutral), 1e-12))
    v = abs(ps.values[name])
    if v > 0:
        return float(v)
    return float(max(abs(decl.default), 1e-3 * (decl.upper - decl.lower), 1e-12))


def _origin(name: str, ps: ParameterSet) -> float:
    """Where ``name``'s trust region is measured from: an effect strength's neutral value (unless
    that is a far 'off' sentinel), else 0 [the parameter's SI unit]."""
    eff = _effect_of_strength(name)
    if eff is not None and eff.name in ps.effects and not _sentinel(eff.name):
        return float(eff.neutral)
    return 0.0


def _effect_of_strength(name: str):
    """The effect whose strength parameter is ``name``, or None."""
    return next((e for e in all_effects().values() if e.strength == name), None)


def bounded_step(a: np.ndarray, g: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """Solve a s = g with |s_i| <= bound_i: components that overshoot are held at their bound and
    the rest re-solved given them (an active-set box trust region).  Scaling the whole step down
    instead lets the one parameter that must travel far freeze all the others."""
    n = g.size
    step = np.zeros(n)
    held = np.zeros(n, bool)
    for _ in range(n):
        f = ~held
        rhs = g[f] - a[np.ix_(f, held)] @ step[held]
        try:
            step[f] = np.linalg.solve(a[np.ix_(f, f)], rhs)
        except np.linalg.LinAlgError:
            step[f] = np.linalg.lstsq(a[np.ix_(f, f)], rhs, rcond=None)[0]
        over = f & (np.abs(step) > bound)
        if not over.any():
            break
        step[over] = np.sign(step[over]) * bound[over]
        held |= over
    return step


def shifted(ps: ParameterSet, name: str, delta: float) -> ParameterSet:
    """Parameter set with ``name`` moved by delta, kept inside the declared bounds."""
    decl = all_declarations(ps.effects)[name]
    new = ps.copy()
    new.values[name] = float(np.clip(ps.values[name] + delta, decl.lower, decl.upper))
    return new


def jacobian(ev: Evaluator, ps: ParameterSet, names: Sequence[str], y0: np.ndarray,
             rel_step: float = 1e-3, scales: Sequence[float] | None = None) -> np.ndarray:
    """d (weighted outputs) / d (parameter / scale), forward differences, columns in parallel."""
    sets, steps = [], []
    for i, n in enumerate(names):
        sc = param_scale(ps, n) if scales is None else float(scales[i])
        h = rel_step * sc
        decl = all_declarations(ps.effects)[n]
        if ps.values[n] + h > decl.upper:
            h = -h
        sets.append(shifted(ps, n, h))
        steps.append(h / sc)
    outs = ev.outputs(sets)
    if not names:
        return np.zeros((y0.size, 0))
    jac = np.column_stack([(o - y0) / s for o, s in zip(outs, steps)])
    jac[:, ~np.all(np.isfinite(jac), axis=0)] = 0.0  # the model failed at that step: no slope there
    return jac


@dataclass
class Signature:
    """An effect's sensitivity columns at neutral and the probe point they lead to."""

    effect: str
    names: tuple[str, ...]       # fitted parameters, one column each
    columns: np.ndarray          # (n, k) d (weighted outputs) / d (parameter / scale)
    probe: ParameterSet          # the model with the effect at its probe strength
    y_probe: np.ndarray          # weighted outputs at the probe


def effect_signatures(ev: Evaluator, ps: ParameterSet, effect_names: Sequence[str], y0: np.ndarray,
                      ) -> dict[str, Signature]:
    """Each effect's signature at its neutral point.

    Strength column: (yhat(probe) - yhat(neutral)) / ((probe - neutral) / scale), one simulation
    with the effect enabled at its probe strength (other parameters at their defaults).  Further
    fitted parameters (e.g. the viscous seal friction, the gas-channel offset): a difference of
    PROBE_FRACTION of their scale about the probe point.
    """
    sets: list[ParameterSet] = []
    plan: list[tuple[str, str, float]] = []
    probes: dict[str, ParameterSet] = {}
    for name in effect_names:
        eff = get_effect(name)
        probe = ps.with_effects(list(ps.effects) + [name])
        pv = probe_value(name)
        probe.values[eff.strength] = pv
        probes[name] = probe
        sets.append(probe)
        delta_u = (pv - eff.neutral) / param_scale(probe, eff.strength)
        if _sentinel(name):  # 'off' is far away: the column is the change from off to the probe ("more effect")
            delta_u = 1.0
        plan.append((name, eff.strength, delta_u))
        for extra in eff.fitted:
            if extra == eff.strength:
                continue
            sc = param_scale(probe, extra)
            decl = all_declarations(probe.effects)[extra]
            h = PROBE_FRACTION * sc
            if probe.values[extra] + h > decl.upper:
                h = -h
            sets.append(shifted(probe, extra, h))
            plan.append((name, extra, h / sc))
    outs = ev.outputs(sets)
    res: dict[str, Signature] = {}
    i = 0
    while i < len(plan):
        name = plan[i][0]
        y_probe = outs[i]
        cols = [(y_probe - y0) / plan[i][2]]
        names = [plan[i][1]]
        j = i + 1
        while j < len(plan) and plan[j][0] == name:
            cols.append((outs[j] - y_probe) / plan[j][2])
            names.append(plan[j][1])
            j += 1
        res[name] = Signature(name, tuple(names), np.column_stack(cols), probes[name], y_probe)
        i = j
    return res


# --- refit ---------------------------------------------------------------------------------
@dataclass
class FitResult:
    params: ParameterSet
    yhat: np.ndarray
    ssr: float
    jac: np.ndarray
    free: tuple[str, ...]
    nfev: int
    converged: bool
    history: list[float]


def lm_fit(ev: Evaluator, ps: ParameterSet, free: Sequence[str], y0: np.ndarray | None = None,
           jac0: np.ndarray | None = None, max_nfev: int = 25, mask: np.ndarray | None = None,
           progress: Callable[[str], None] | None = None, tol: float = 1e-4, max_step_u: float = 0.3,
           max_seconds: float = math.inf) -> FitResult:
    """Output-error least squares sum(((y - yhat(theta)) / sigma)^2) over ``mask`` samples.

    Levenberg-Marquardt in normalised coordinates u = theta / scale with bounds by projection;
    the Jacobian is finite-differenced once (or taken from ``jac0``) and then updated by
    Broyden's rank-one formula after every trial step; it is recomputed when steps stall.
    """
    free = tuple(free)
    y = ev.campaign.y
    m = np.ones(y.size, bool) if mask is None else mask
    yhat = ev.output(ps) if y0 is None else y0
    nfev = 1 if y0 is None else 0
    scales = np.array([param_scale(ps, n) for n in free])
    jac = jacobian(ev, ps, free, yhat, scales=scales) if jac0 is None else jac0.copy()
    fresh = jac0 is None
    if jac0 is None:
        nfev += len(free)
    decls = all_declarations(ps.effects)
    lo = np.array([decls[n].lower for n in free]) / scales
    hi = np.array([decls[n].upper for n in free]) / scales
    u = np.array([ps.values[n] for n in free]) / scales
    # a parameter may have to travel several times its scale (a lag 4x too short, a leak 8x the
    # probe): its trust region grows with its distance from its origin (0, or an effect's neutral
    # value), so a long way is travelled geometrically (x1.4 per step) rather than 0.3 scales a step
    u_origin = np.array([_origin(n, ps) for n in free]) / scales
    # ... except parameters the outputs are linear in (offsets): their Gauss-Newton step is exact
    linear = np.array([decls[n].linear for n in free], dtype=bool)
    r = (y - yhat)[m]
    ssr = float(r @ r)
    history = [ssr]
    lam = 1e-3
    small = 0
    converged = False
    import time

    t_end = time.perf_counter() + max_seconds
    while nfev < max_nfev and free and time.perf_counter() < t_end:
        jm = jac[m]
        jtj = jm.T @ jm
        g = jm.T @ r
        d = np.diag(jtj).copy()
        d[d <= 0] = 1.0
        bound = np.where(linear, np.inf, np.maximum(max_step_u, 0.4 * np.abs(u - u_origin)))
        step = bounded_step(jtj + lam * np.diag(d), g, bound)
        u_new = np.clip(u + step, lo, hi)
        step = u_new - u
        if not np.any(step):
            if fresh:
                converged = True
                break
            jac = jacobian(ev, ps, free, yhat, scales=scales)
            nfev += len(free)
            fresh = True
            continue
        trial = ps.copy()
        for n, val in zip(free, u_new * scales):
            trial.values[n] = float(val)
        yt = ev.output(trial)
        nfev += 1
        if np.all(np.isfinite(yt)):
            # Broyden update with the observed change (informative whether or not accepted)
            dy = yt - yhat
            jac += np.outer(dy - jac @ step, step) / float(step @ step)
            fresh = False
        rt = (y - yt)[m]
        ssr_t = float(rt @ rt)
        if ssr_t < ssr:  # False for a failed simulation (NaN): the step is rejected
            rel = (ssr - ssr_t) / max(ssr, 1e-300)
            ps, yhat, u, r, ssr = trial, yt, u_new, rt, ssr_t
            history.append(ssr)
            lam = max(lam / 3.0, 1e-9)
            if progress:
                progress(f"  refit {nfev:3d} sims  cost {ssr:.6g}")
            small = small + 1 if rel < tol else 0
            if small >= 2:
                converged = True
                break
            if rel < REFRESH_BELOW and not fresh and nfev + len(free) < max_nfev:
                # Broyden's secant model has gone stale: slow progress; take a fresh Jacobian
                jac = jacobian(ev, ps, free, yhat, scales=scales)
                nfev += len(free)
                fresh = True
        else:
            lam *= 4.0
            if lam > 1e3:
                if fresh:
                    converged = True
                    break
                jac = jacobian(ev, ps, free, yhat, scales=scales)
                nfev += len(free)
                fresh = True
                lam = 1e-2
    return FitResult(ps, yhat, ssr, jac, free, nfev, converged, history)
