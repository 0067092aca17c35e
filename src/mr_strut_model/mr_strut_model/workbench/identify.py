"""Identification of the model's parameters from a campaign, the paper's way and then better.

Stages (docs/model.md section 3), each cheap and each from the tests the paper used:

1. ``quasi_steady`` (Figs 7-8): mean dP = p_fluid - p_gas over the second half of each
   constant-velocity stroke against the valve flow Q = a2i xdot - (v2 / beta) dP2/dt gives the
   plastic viscosity mu (shared) and the yield stress tau_y at each test current through the
   Buckingham valve law (Eq 6, inverted exactly); then tau_ss(I) = tau_sat tanh(I / i_sat)
   scaled through 1 A gives ``tau_y_1a_pa`` and ``i_sat_a``.
2. ``step_velocity`` (Fig 10): while the plug holds (no valve flow) chamber 2 is sealed, so
   mass conservation with rho = rho0 exp((P - Patm) / beta) gives P2 - P2(0) = beta ln(v2(0) / v2):
   the slope of the pressure rise against the volume strain is beta.  The strain comes from the
   displacement the model is driven by, and the rise is regressed on it through a first-order lag
   (one time constant for all step tests, 0 when the reading follows the chamber), so that a
   transducer that trails the chamber does not read as a softer fluid.
3. ``gas_relaxation`` (:mod:`.gas_relaxation`): the gas law's thermal time constant tau_th from
   the decay of the gas pressure in every rest of every test; when the rests relax (in the thermal
   direction) the baseline carries the relaxation (the ``gas_heat_transfer`` law) and fits tau_th.
   ``stationary`` (Fig 11a, isothermal m = 1): at rest P1 = P2 = P and the gas and fluid fill
   the strut, va0 (Pa0 / P - 1) = V_f (1 - exp(-(P - Pa0) / beta)) - a1o x, linear in va0 (the
   rests' isothermal asymptotes when they relax; the holds' curvature tells when they do not).
4. ``sinusoid`` (Fig 11b): P1 va^m = Pa0 va0^m with va = va0 - a1o x + (fluid compression),
   so ln(P1 / Pa0) = m ln(va0 / va): m by regression through the origin.
5. ``current_step`` (Fig 15): the yield-stress lag tau_m (Eq 7) by a one-parameter
   output-error fit of the simulated dP around the step.
6. One output-error refinement: ``scipy.optimize.least_squares`` on the simulated residuals
   of the whole campaign, each channel scaled by its standard deviation and each test weighted
   equally (bounded influence for tests the model cannot follow), the pressures (the force too
   when a force-only effect is enabled, see ``fit_channels``), compared at ``REFINE_EVAL_RATE_HZ``
   (full rate for step tests), over the free model
   parameters (and any enabled effects' fit parameters).  Standard errors come from the
   sandwich (J'J)^-1 J' Omega J (J'J)^-1 with a Newey-West (Bartlett) estimate of Omega per
   test (:mod:`.hac`, the diagnosis' estimator and bandwidth rule): simulation residuals are
   autocorrelated and the plain (J'J)^-1 s^2 would be far too optimistic.

Known rig geometry (docs/model.md section 2) is never refitted.  A parameter without a usable
test keeps its start value, a note says why, and it stays out of the refinement.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares, minimize_scalar
from scipy.signal import lfilter
from scipy.stats import f as f_dist

from ..dataset import CHANNELS, TestRun
from ..effects import get_effect
from ..effects.gas_heat_transfer import TAU_OFF_S
from ..params import MODEL_PARAMETERS, ParameterSet, all_declarations
from ..strut import MAX_STEP_S, Prediction, StrutModel, chamber_pole_s
from ..valve import dp_of_q, yield_dp
from .gas_relaxation import GAS_LAW_EFFECT, stage_gas_relaxation
from .hac import hac_cov_fast, residual_lag
from .metrics import noise_referenced, run_metrics
from .progress import Progress
from .run_inputs import model_inputs
from .segment import rest_intervals, smoothed_velocity, velocity_noise_m_s
from .threads import worker_threads

BASE_FREE: tuple[str, ...] = tuple(p.name for p in MODEL_PARAMETERS)
# the rate the refinement compares simulated and measured outputs at [Hz] (step tests: full rate);
# not the diagnosis' sensitivity.CAMPAIGN_EVAL_RATE_HZ (1 kHz): at 1 kHz this fit's estimates move by
# up to 1.4e-3 of their values and its standard errors grow by up to 40 % (docs/statistics.md)
REFINE_EVAL_RATE_HZ = 2000.0
FULL_RATE_KINDS = ("step_velocity", "current_step")
MAX_FIT_STEP_S = 100e-6
FD_STEP = 2e-3
JAC_DECIMATION = 2
ROBUST_FACTOR = 2.0
QUAD_HOLD_SHARE = 0.05
QUAD_SCALE = 1e12  # Pa / (m^3/s)^2 per unit of the nuisance coefficient
THREADS_CAP = 4  # simulation threads of a campaign fit, unless MR_STRUT_WORKERS says otherwise
RISE_LAG_P = 1e-3  # level at which the step tests' pressure rise is said to lag (a note)


@dataclass
class IdentResult:
    """Identified parameters and how they were found (SI units throughout)."""

    params: ParameterSet
    stderr: dict[str, float]
    stages: dict[str, Any]
    notes: list[str]
    cost: float
    free: list[str] = field(default_factory=list)
    intervals: dict[str, tuple[float, float]] = field(default_factory=dict)  # 95 %, SI
    nfev: int = 0
    elapsed_s: float = 0.0
    timing: dict[str, float] = field(default_factory=dict)
    # the refinement's linearisation at its optimum (None without a refinement): input_noise
    # uses it to refit on campaigns whose inputs carry more noise, one Gauss-Newton step each
    linearisation: "Linearisation | None" = None


@dataclass
class Linearisation:
    """A refinement's cost linearised at its solution z (the fit's internal coordinates).

    ``shifted(campaigns)``: for each campaign (the fitted runs with their *inputs* changed, the
    measured outputs the same), the parameter values one Gauss-Newton step from the solution
    reaches on it, ``z - (J'J)^+ J' r``, with the optimum's Jacobian J: the refit, to first order
    in the change, at the cost of one campaign simulation instead of a fit."""

    free: list[str]
    z: np.ndarray
    jac: np.ndarray
    bread: np.ndarray  # (J'J)^+
    pset: Any          # z -> ParameterSet (bounds applied)
    to_p: Any          # z -> parameter values, in the order of ``free``
    residuals: Any     # list of (3, n) outputs, one per run -> the weighted residual vector
    idx: list[np.ndarray]
    step_s: float
    effects: tuple[str, ...]

    def shifted(self, campaigns: Sequence[Sequence[TestRun]], workers: int | None = None) -> np.ndarray:
        """(len(campaigns), len(free)) parameter values [their SI units]."""
        ps = self.pset(self.z)
        flat = [r for c in campaigns for r in c]
        n = len(self.idx)  # runs per campaign
        with CampaignEvaluator(flat, self.idx * len(campaigns), self.effects, self.step_s, workers) as ev:
            outs = ev.evaluate([(i, ps) for i in range(len(flat))])
        rows = []
        for k in range(len(campaigns)):
            r = self.residuals(outs[k * n:(k + 1) * n])
            rows.append(self.to_p(self.z - self.bread @ (self.jac.T @ r)))
        return np.array(rows)


# -- simulation ---------------------------------------------------------------------------------
def fit_step_s(params: ParameterSet, runs: Sequence[TestRun], margin: float = 1.5) -> float:
    """Internal RK4 step for fitting: half the fastest pressure pole, capped at 100 us.

    The fastest pole is tau_c = v2 R_N / beta (docs/model.md section 1) at the smallest chamber-2
    volume the campaign reaches; ``margin`` allows beta to grow during the fit.  At the paper's
    beta = 0.3 GPa this gives 100 us, whose outputs differ from the 25 us reference by ~1e-4 of
    a channel's spread; at 1.7 GPa it gives the 25 us the reference uses.
    """
    tau_c = fastest_pole_s(params, runs) / margin
    return float(min(MAX_FIT_STEP_S, max(10e-6, 0.5 * tau_c)))


def fastest_pole_s(params: ParameterSet, runs: Sequence[TestRun]) -> float:
    """tau_c = v2 R_N / beta [s] at the smallest chamber-2 volume the runs reach (docs/model.md section 1)."""
    return chamber_pole_s(params, max((float(np.max(r.displacement_m)) for r in runs), default=0.0))


def decimated(run: TestRun, k: int) -> TestRun:
    """Every k-th sample of a run (input for the cheaper finite-difference Jacobian)."""
    def cut(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.ascontiguousarray(a[::k])

    return TestRun(run.name, cut(run.time_s), cut(run.displacement_m), cut(run.velocity_m_s), cut(run.current_a),
                   cut(run.p_fluid_pa), cut(run.p_gas_pa), cut(run.force_n), cut(run.current_cmd_a), run.kind,
                   run.meta)


def simulate_run(params: ParameterSet, run: TestRun, max_step_s: float = MAX_STEP_S) -> Prediction:
    """Prediction for one run (inputs from :func:`model_inputs`)."""
    model = StrutModel(params, max_step_s=max_step_s)
    x, v = model_inputs(run)
    return model.simulate(run.time_s, x, v, run.current_a)


def simulate_runs(params: ParameterSet, runs: Sequence[TestRun], max_step_s: float = MAX_STEP_S,
                  workers: int | None = None) -> dict[str, Prediction]:
    """Predictions for every run, each with the same parameter set (whatever its kind).

    Runs are simulated in parallel threads (the kernel releases the GIL), longest first.
    """
    runs = list(runs)
    n = worker_threads(THREADS_CAP) if workers is None else workers
    if n <= 1 or len(runs) <= 1:
        return {r.name: simulate_run(params, r, max_step_s) for r in runs}
    simulate_run(params, runs[0].slice(0, 2), max_step_s)  # compile / load before the threads start
    order = sorted(runs, key=lambda r: -r.n)
    with ThreadPoolExecutor(max_workers=n) as pool:
        futs = {r.name: pool.submit(simulate_run, params, r, max_step_s) for r in order}
        done = {name: f.result() for name, f in futs.items()}
    return {r.name: done[r.name] for r in runs}


class CampaignEvaluator:
    """Simulates (parameter set, run) jobs in parallel threads (the compiled kernel releases the GIL).

    Outputs are returned at each run's evaluation indices ``idx[run]`` as a (3, n) array of
    p_fluid, p_gas, force.  Use as a context manager so the thread pool is closed.
    """

    def __init__(self, runs: Sequence[TestRun], idx: Sequence[np.ndarray], effects: tuple[str, ...],
                 step_s: float, workers: int | None = None):
        self.runs = list(runs)
        self.idx = list(idx)
        self.step_s = step_s
        self.workers = worker_threads(THREADS_CAP) if workers is None else workers
        self.pool: ThreadPoolExecutor | None = None
        self.n_sims = 0
        self.sim_seconds = 0.0  # simulated time, for the throughput figure
        self.wall_s = 0.0
        self.failures: list[str] = []
        r0 = self.runs[0] if self.runs else None
        if r0 is not None:  # compile / load the kernel once before the threads start
            simulate_run(_dummy_params(effects), r0.slice(0, 2), step_s)
        if self.workers > 1 and len(self.runs) > 1:
            self.pool = ThreadPoolExecutor(max_workers=self.workers)

    def __enter__(self) -> "CampaignEvaluator":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True)
            self.pool = None

    def _one(self, job: tuple[int, ParameterSet]) -> np.ndarray:
        ri, ps = job
        ix = self.idx[ri]
        try:
            pred = simulate_run(ps, self.runs[ri], self.step_s)
        except ArithmeticError as exc:  # a trial point the kernel cannot integrate: reject it
            self.failures.append(f"{self.runs[ri].name}: {type(exc).__name__}: {exc}")
            return np.full((3, ix.size), np.nan)
        out = np.stack([pred.p_fluid_pa[ix], pred.p_gas_pa[ix], pred.force_n[ix]])
        if not np.all(np.isfinite(out)):
            self.failures.append(f"{self.runs[ri].name}: non-finite outputs")
        return out

    def evaluate(self, jobs: Sequence[tuple[int, ParameterSet]]) -> list[np.ndarray]:
        """Outputs for each (run index, parameter set) job, in job order (longest runs start first)."""
        t0 = time.perf_counter()
        order = sorted(range(len(jobs)), key=lambda j: -self.runs[jobs[j][0]].n)
        out: list[np.ndarray | None] = [None] * len(jobs)
        if self.pool is None:
            for j in order:
                out[j] = self._one(jobs[j])
        else:
            futs = {self.pool.submit(self._one, jobs[j]): j for j in order}
            for f, j in futs.items():
                out[j] = f.result()
        self.n_sims += len(jobs)
        self.sim_seconds += sum(self.runs[ri].duration_s for ri, _ in jobs)
        self.wall_s += time.perf_counter() - t0
        return out  # type: ignore[return-value]


def _dummy_params(effects: tuple[str, ...]) -> ParameterSet:
    from ..params import load_parameter_set

    return load_parameter_set("identified", list(effects))


# -- helpers --------------------------------------------------------------------------------------
def _longest(mask: np.ndarray) -> tuple[int, int] | None:
    if not mask.any():
        return None
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    s = np.nonzero(d == 1)[0]
    e = np.nonzero(d == -1)[0]
    k = int(np.argmax(e - s))
    return int(s[k]), int(e[k])


def plateau_window(run: TestRun, tol: float = 0.05) -> tuple[int, int, float] | None:
    """(start, stop, speed) of the longest constant-velocity interval of a stroke."""
    vs = smoothed_velocity(run)
    sp = np.abs(vs)
    if sp.max() <= 2e-3:
        return None
    plateau = float(np.median(sp[sp > 0.5 * sp.max()]))
    sign = float(np.sign(vs[int(np.argmax(sp))]))
    tol = max(tol, 4.0 * velocity_noise_m_s(run) / plateau)
    w = _longest(np.abs(vs - sign * plateau) < tol * plateau)
    if w is None or w[1] - w[0] < 10:
        return None
    return w[0], w[1], sign * plateau


def _level(current_a: float) -> float:
    return round(round(abs(current_a) / 0.05) * 0.05, 4)


def _ls_stderr(sol: Any) -> np.ndarray:
    """Standard errors of a scipy least_squares solution: s^2 (J'J)^-1 with s^2 = RSS / dof
    (nan when there are no spare degrees of freedom)."""
    j = np.asarray(sol.jac, float)
    n, k = j.shape
    if n <= k:
        return np.full(k, np.nan)
    s2 = float(sol.fun @ sol.fun) / (n - k)
    cov = np.linalg.pinv(j.T @ j) * s2
    return np.sqrt(np.maximum(np.diag(cov), 0.0))


def _tau_curve(i: np.ndarray, t1: float, isat: float) -> np.ndarray:
    return t1 * np.tanh(np.abs(i) / isat) / math.tanh(1.0 / isat)


# -- stage 1: quasi-steady dP-v -> mu, tau_y(I) -> tau_y_1a_pa, i_sat_a ---------------------------
def stage_quasi_steady(runs: Sequence[TestRun], ps: ParameterSet, notes: list[str]) -> dict[str, Any]:
    v = ps.values
    pts = []
    for r in runs:
        if r.kind != "quasi_steady":
            continue
        w = plateau_window(r)
        if w is None:
            notes.append(f"{r.name}: no constant-velocity plateau found; not used for mu, tau_y")
            continue
        a, b, speed = w
        a = (a + b) // 2  # the second half of the stroke (the paper's Fig 8 convention)
        sl = slice(a, b)
        t = r.time_s[sl]
        dp = float(np.mean(r.p_fluid_pa[sl] - r.p_gas_pa[sl]))
        slope = float(np.polyfit(t - t[0], r.p_fluid_pa[sl], 1)[0]) if b - a > 2 else 0.0
        x = float(np.mean(r.displacement_m[sl]))
        vel = float(np.mean(r.velocity_m_s[sl]))
        v2 = v["v20_m3"] - v["a2i_m2"] * x
        q = v["a2i_m2"] * vel - v2 / v["beta_pa"] * slope
        pts.append({"run": r.name, "current_a": float(np.median(r.current_a[sl])),
                    "level_a": _level(float(np.median(r.current_a[sl]))), "velocity_m_s": vel,
                    "q_m3_s": q, "dp_pa": dp})
    out: dict[str, Any] = {"points": pts}
    if not pts:
        notes.append("mu_pa_s, tau_y_1a_pa, i_sat_a: cannot be identified from quasi-steady tests: the "
                     "campaign has no usable constant-velocity stroke (Figs 7-8); start values kept")
        out["identified"] = []
        return out
    levels = sorted({p["level_a"] for p in pts})
    nonzero = [lv for lv in levels if lv > 0.02]
    speeds = {round(abs(p["velocity_m_s"]), 4) for p in pts}
    la, li, bw, h = v["la_m"], v["li_m"], v["b_m"], v["h_m"]

    def model_dp(theta: np.ndarray) -> np.ndarray:
        mu = math.exp(theta[0])
        taus = {lv: (max(theta[1 + k], 0.0) if lv > 0.02 else 0.0) for k, lv in enumerate(nonzero)}
        taus.update({lv: 0.0 for lv in levels if lv <= 0.02})
        return np.array([dp_of_q(p["q_m3_s"], taus[p["level_a"]], mu, la, li, bw, h) for p in pts])

    meas = np.array([p["dp_pa"] for p in pts])
    scale = np.abs(meas) + 5e4
    qq = np.array([p["q_m3_s"] * abs(p["q_m3_s"]) for p in pts])
    # A velocity-squared nuisance term c Q|Q| (c >= 0) when three or more speeds allow it: the
    # paper saw quadratic damping at high velocity that the Bingham law cannot follow; without
    # this term it would inflate mu and distort tau_y.  c is reported, not used by the model.
    quad = len(speeds) >= 3
    nq = 1 if quad else 0
    theta0 = np.array([math.log(v["mu_pa_s"])] + [ps.tau_ss_pa(lv) for lv in nonzero] + [0.0] * nq)
    lo = [math.log(1e-3)] + [0.0] * len(nonzero) + [0.0] * nq
    hi = [math.log(5.0)] + [2e5] * len(nonzero) + [np.inf] * nq
    theta0 = np.clip(theta0, lo, hi)

    def total(th: np.ndarray) -> np.ndarray:
        out_dp = model_dp(th)
        return out_dp + th[-1] * QUAD_SCALE * qq if quad else out_dp

    sol = least_squares(lambda th: (total(th) - meas) / scale, theta0, bounds=(lo, hi),
                        x_scale=np.array([1.0] + [1e4] * len(nonzero) + [1e-2] * nq))
    mu = math.exp(sol.x[0])
    tau_by = {lv: float(sol.x[1 + k]) for k, lv in enumerate(nonzero)}
    se1 = _ls_stderr(sol)
    out["stderr"] = {"mu_pa_s": mu * se1[0]}
    out["tau_y_stderr_by_current"] = {lv: float(se1[1 + k]) for k, lv in enumerate(nonzero)}
    for p, m, mt in zip(pts, model_dp(sol.x), total(sol.x)):
        p["dp_fit_pa"] = float(m)  # the Bingham part (the model's quasi-steady dP)
        p["dp_fit_total_pa"] = float(mt)
    if quad:
        c = float(sol.x[-1] * QUAD_SCALE)
        k_eq = c * 2.0 * (bw * h) ** 2 / v["rho0_kg_m3"]
        share = float(np.max(c * qq / np.maximum(np.abs(meas), 1.0)))
        out.update({"quadratic_pa_s2_m6": c, "k_minor_equivalent": k_eq, "quadratic_share_max": share})
        if share > 0.05:
            notes.append(f"quasi-steady dP grows faster than linearly with velocity (a c Q|Q| term, K = {k_eq:.2f} "
                         f"as a minor loss, gives up to {100 * share:.0f} % of dP at the highest speed); the Bingham "
                         "model cannot follow it, so mu and tau_y come from the Bingham part of that fit "
                         "(docs/effects.md: minor_loss or herschel_bulkley)")
    out.update({"mu_pa_s": mu, "tau_y_by_current": tau_by, "levels_a": levels})
    ident: list[str] = []
    if len(speeds) >= 2 or any(lv <= 0.02 for lv in levels):
        ident.append("mu_pa_s")  # two speeds, or a stroke at 0 A (no yield stress) fix the viscosity
    else:
        notes.append("mu_pa_s: cannot be separated from tau_y with one stroke speed and no stroke at 0 A; "
                     "need strokes at two or more speeds (Fig 8); start value kept")
    # tau_ss(I) through 1 A
    cur = np.array(list(tau_by))
    tau = np.array([tau_by[c] for c in cur])
    isat0 = v["i_sat_a"]
    if len(nonzero) >= 2:
        def res(th: np.ndarray) -> np.ndarray:
            return (_tau_curve(cur, th[0], th[1]) - tau) / (tau + 2e3)

        s2 = least_squares(res, [max(v["tau_y_1a_pa"], 1e3), isat0], bounds=([0.0, 0.05], [2e5, 20.0]))
        out["tau_y_1a_pa"], out["i_sat_a"] = float(s2.x[0]), float(s2.x[1])
        se2 = _ls_stderr(s2)
        out["stderr"].update({"tau_y_1a_pa": float(se2[0]), "i_sat_a": float(se2[1])})
        ident += ["tau_y_1a_pa", "i_sat_a"]
    elif len(nonzero) == 1:
        c0 = float(cur[0])
        out["tau_y_1a_pa"] = float(tau[0] * math.tanh(1.0 / isat0) / math.tanh(c0 / isat0))
        ident.append("tau_y_1a_pa")
        notes.append(f"i_sat_a: cannot be identified: quasi-steady strokes at one current only ({c0:g} A); "
                     "start value kept for the shape of tau_ss(I)")
    else:
        notes.append("tau_y_1a_pa, i_sat_a: cannot be identified: no quasi-steady stroke with current on; "
                     "start values kept")
    out["identified"] = ident
    return out


# -- stage 2: step velocity -> beta ---------------------------------------------------------------
def first_order_lag(u: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    """u [any unit] sampled every dt_s [s] through d y/dt = (u - y) / tau_s, y(0) = u(0); exact for
    u linear between samples.  tau_s <= 0 returns u."""
    if tau_s <= 0.0:
        return u.astype(float, copy=True)
    a = math.exp(-dt_s / tau_s)
    du = np.diff(u) * (tau_s / dt_s)  # slope x tau over each interval
    # y[k+1] = a y[k] + (1 - a) (u[k] - du) + (u[k+1] - u[k])
    drive = (1.0 - a) * (u[:-1] - du) + np.diff(u)
    y = np.empty(len(u))
    y[0] = u[0]
    y[1:] = lfilter([1.0], [1.0, -a], drive, zi=[a * u[0]])[0]
    return y


def _locked_rise(r: TestRun, ps: ParameterSet) -> dict[str, Any] | None:
    """The sealed-chamber rise of one run while the plug holds: the volume strain ln(v2(0)/v2)
    [-], the measured rise p_fluid - p_fluid(0) [Pa] and the sample interval [s], from 2 ms before
    the motion starts (the rest pins the level) until dP reaches 60 % of the yield pressure."""
    v = ps.values
    cur = float(np.median(r.current_a[: max(10, r.n // 5)]))
    tau = ps.tau_ss_pa(cur)
    dpy = yield_dp(tau, v["la_m"], v["h_m"])
    if dpy < 1e5:
        return None
    vs = smoothed_velocity(r)
    w = plateau_window(r)
    if w is None:
        return None
    dt = float(np.median(np.diff(r.time_s)))
    # the displacement the model is driven by (fused with the velocity channel where there is one):
    # LVDT noise in the strain would bias the slope low (errors in variables)
    x, _ = model_inputs(r)
    # motion onset: back from the plateau to where the speed falls below 10 % of it
    below = np.nonzero(np.abs(vs[:w[0]]) < 0.1 * abs(w[2]))[0]
    i0 = int(below[-1]) if below.size else 0
    x0 = float(np.median(x[max(0, i0 - int(0.01 / dt)):max(1, i0 - int(0.002 / dt))]))
    dp = r.p_fluid_pa - r.p_gas_pa
    dp0 = float(np.median(dp[max(0, i0 - int(0.01 / dt)):max(1, i0 - int(0.002 / dt))]))
    p20 = float(np.median(r.p_fluid_pa[max(0, i0 - int(0.01 / dt)):max(1, i0 - int(0.002 / dt))]))
    start = max(0, i0 - int(0.002 / dt))
    stop = start
    lim = min(r.n, start + int(0.05 / dt))
    while stop < lim and dp[stop] - dp0 < 0.6 * (dpy - max(dp0, 0.0)):
        stop += 1
    if stop - start < 6:
        return None
    sl = slice(start, stop)
    v2 = v["v20_m3"] - v["a2i_m2"] * x[sl]
    v20 = v["v20_m3"] - v["a2i_m2"] * x0
    strain = np.log(v20 / v2)
    if np.ptp(strain) <= 0:
        return None
    return {"run": r.name, "strain": strain, "rise_pa": r.p_fluid_pa[sl] - p20, "dt_s": dt, "current_a": cur,
            "window_s": [float(r.time_s[start]), float(r.time_s[stop - 1])]}


def _rise_slope(rise: Mapping[str, Any], lag_s: float) -> tuple[float, float]:
    """(slope [Pa], sum of squared residuals [Pa^2]) of the rise against the strain seen through a
    first-order lag of lag_s [s], through the origin."""
    a = first_order_lag(rise["strain"], rise["dt_s"], lag_s)
    slope = float(a @ rise["rise_pa"] / (a @ a))
    e = rise["rise_pa"] - slope * a
    return slope, float(e @ e)


def rise_lag_s(rises: Sequence[Mapping[str, Any]]) -> tuple[float, float]:
    """(lag [s], p-value) of the pressure reading behind the sealed chamber, one lag for all rises
    (one transducer): the lag that, with a slope per rise, leaves the least squared residual, and
    the F test of that one extra parameter against none.  Where the reading follows the chamber
    the lag is near 0 and the slopes are the plain regressions'."""
    if not rises:
        return 0.0, 1.0
    span = min(len(r["strain"]) * r["dt_s"] for r in rises)

    def ssr(lag_s: float) -> float:
        return sum(_rise_slope(r, lag_s)[1] for r in rises)

    sol = minimize_scalar(lambda z: ssr(span * z * z), bounds=(0.0, 1.0), method="bounded",
                          options={"xatol": 1e-4})
    lag = span * float(sol.x) ** 2
    s0, s1 = ssr(0.0), ssr(lag)
    if not s1 < s0:
        return 0.0, 1.0
    dof = sum(len(r["strain"]) for r in rises) - len(rises) - 1
    if dof < 1 or s1 <= 0.0:
        return lag, 0.0 if s1 <= 0.0 else 1.0
    return lag, float(f_dist.sf((s0 - s1) / (s1 / dof), 1, dof))


def _beta_per_run(rises: Sequence[Mapping[str, Any]], lag_s: float) -> list[dict[str, Any]]:
    """beta = the slope of each rise P2 - P2(0) = beta ln(v2(0)/v2), read through the lag."""
    return [{"run": r["run"], "beta_pa": _rise_slope(r, lag_s)[0], "n": len(r["strain"]),
             "current_a": r["current_a"], "window_s": r["window_s"]} for r in rises]


def stage_step_velocity(runs: Sequence[TestRun], ps: ParameterSet, notes: list[str]) -> dict[str, Any]:
    steps = [r for r in runs if r.kind == "step_velocity"]
    rises = [e for e in (_locked_rise(r, ps) for r in steps) if e is not None]
    out: dict[str, Any] = {"per_run": [], "source": "step_velocity"}
    if not rises:
        why = ("the campaign has no step_velocity test (Fig 10)" if not steps else
               "no step test with the plug locked (current on) and enough samples in the rise")
        fallback = [e for e in (_locked_rise(r, ps) for r in runs
                                if r.kind in ("quasi_steady", "current_step")) if e is not None]
        if fallback:
            notes.append(f"beta_pa: cannot be identified from step tests: {why}; estimated instead from the "
                         "locked-plug pressure rise at the start of the constant-velocity strokes")
            rises = fallback
            out["source"] = "quasi_steady"
        else:
            notes.append(f"beta_pa: cannot be identified from step tests: {why}, and no stroke starts with the "
                         "plug locked; start value kept")
            out["identified"] = []
            return out
    lag, p_lag = rise_lag_s(rises)
    per = _beta_per_run(rises, lag)
    out.update({"per_run": per, "lag_s": lag, "lag_p_value": p_lag})
    if p_lag < RISE_LAG_P:
        notes.append(f"beta_pa: the measured fluid pressure trails the sealed chamber's rise by {lag * 1e3:.2g} ms "
                     f"(F test p {p_lag:.2g}): beta is read through that lag, a transducer's, its line's or its "
                     "amplifier's filter's, which only a model with a lag on the p_fluid sensor follows")
    betas = np.array([e["beta_pa"] for e in per])
    w = np.array([e["n"] for e in per], float)
    good = betas > 0
    if not good.any():
        notes.append("beta_pa: the pressure rise gave no positive slope; start value kept")
        out["identified"] = []
        return out
    out["beta_pa"] = float(np.sum(betas[good] * w[good]) / np.sum(w[good]))
    out["identified"] = ["beta_pa"]
    return out


# -- stage 3: stationary points -> va0 (m = 1) ---------------------------------------------------
def hold_points(r: TestRun) -> list[tuple[float, float, float]]:
    """(x, p_gas, p_fluid) averaged over the last 40 % of each hold of a run: the rests of
    :func:`segment.rest_intervals` (the same definition of a rest as the segmentation's), holds
    of any length from 0.2 s up."""
    pts = []
    for a, b in rest_intervals(r):
        s = slice(int(a + 0.6 * (b - a)), int(b))
        pts.append((float(np.mean(r.displacement_m[s])), float(np.mean(r.p_gas_pa[s])),
                    float(np.mean(r.p_fluid_pa[s]))))
    return pts


def stage_stationary(runs: Sequence[TestRun], ps: ParameterSet, notes: list[str],
                     isothermal_points: Sequence[Mapping[str, Any]] | None = None) -> dict[str, Any]:
    """va0 from the hold pressures (Fig 11a), and a check that the holds are isothermal.

    At rest P1 = P2 = P and the gas and the fluid fill the strut:
    va0 (Pa0 / P)^(1/n) + V_f exp(-(P - Pa0) / beta) = V_f + va0 - a1o x.  The paper takes n = 1
    (held until the gas is at wall temperature), which makes it linear in va0.  With three or
    more holds the curvature of P(x) also gives n; when n differs from 1 by more than three
    standard errors (and 0.03) the holds are not isothermal (the gas has not relaxed to wall
    temperature, or does not exchange heat at all) and va0 comes from the joint fit (a note says
    so).  The hold exponent is only a stage estimate: every run is simulated with the one gas law.

    ``isothermal_points`` (``gas_relaxation``: each rest's fitted asymptote, the gas at wall
    temperature) replace the hold averages when the rests relax.  Without them the holds are the
    rests of the stationary tests, or of every test when none was recognised as stationary (a
    staircase cut into pieces still gives its holds).
    """
    v = ps.values
    pa0 = ps.pa0_abs_pa()
    vf = v["v10_m3"] + v["v20_m3"]
    beta = v["beta_pa"]
    a1o = v["a1o_m2"]
    raw: list[tuple[str, float, float, float]] = []
    if isothermal_points:
        raw = [(str(q["run"]), float(q["x_m"]), float(q["p_gas_pa"]), float(q["p_fluid_pa"]))
               for q in isothermal_points]
    else:
        held = [r for r in runs if r.kind == "stationary"]
        raw = [(r.name, x, pg, pf) for r in held if r.p_gas_pa is not None and r.p_fluid_pa is not None
               for x, pg, pf in hold_points(r)]
        if not held:  # every rest whose chambers have equalised (P1 = P2, as Fig 11a needs)
            raw = [(r.name, x, pg, pf) for r in runs if r.p_gas_pa is not None and r.p_fluid_pa is not None
                   for x, pg, pf in hold_points(r) if abs(pf - pg) < 0.01 * abs(pg) + 5e3]
    pts = []
    for name, x, pg, pf in raw:
        p = pg + v["p_atm_pa"]
        pts.append({"run": name, "x_m": x, "p_gas_pa": pg, "p_fluid_pa": pf,
                    "a": pa0 / p - 1.0, "b": vf * (1.0 - math.exp(-(p - pa0) / beta)) - a1o * x})
    out: dict[str, Any] = {"points": pts, "isothermal": True}
    informative = [p for p in pts if p["x_m"] > 2e-3]
    if not informative:
        notes.append("va0_m3: cannot be identified: no stationary hold away from full extension (Fig 11a); "
                     "start value kept")
        out["identified"] = []
        return out
    a = np.array([p["a"] for p in pts])
    b = np.array([p["b"] for p in pts])
    va0 = float(np.dot(a, b) / np.dot(a, a))
    out["va0_m3"] = va0
    if len(informative) >= 3:
        x = np.array([p["x_m"] for p in pts])
        pabs = np.array([p["p_gas_pa"] for p in pts]) + v["p_atm_pa"]

        def vol_res(th: np.ndarray) -> np.ndarray:
            va0_, n_ = th[0] * 1e-6, th[1]
            return 1e6 * (va0_ * (pa0 / pabs) ** (1.0 / n_) + vf * np.exp(-(pabs - pa0) / beta) - vf - va0_ + a1o * x)

        sol = least_squares(vol_res, [va0 * 1e6, 1.0], bounds=([1.0, 0.8], [1e3, 2.0]))
        dof = max(1, len(pts) - 2)
        s2 = float(sol.fun @ sol.fun) / dof
        try:
            cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2
            se_n = float(math.sqrt(max(cov[1, 1], 0.0)))
            se_va0 = float(math.sqrt(max(cov[0, 0], 0.0))) * 1e-6
        except np.linalg.LinAlgError:
            se_n = se_va0 = math.inf
        n_st = float(sol.x[1])
        out.update({"n_stationary": n_st, "n_stationary_stderr": se_n})
        if abs(n_st - 1.0) > max(0.03, 3.0 * se_n):
            out["isothermal"] = False
            out["va0_m3"] = float(sol.x[0] * 1e-6)
            out["va0_stderr_m3"] = se_va0
            notes.append(f"stationary holds are not isothermal: the hold pressures give a gas exponent "
                         f"n = {n_st:.3f} +- {se_n:.3f} (1 for a gas at wall temperature); va0_m3 from the "
                         "joint fit of va0 and n")
    for p in pts:  # the fitted curve's va0, for Fig 11a
        p["va0_fit_m3"] = out["va0_m3"]
    out["identified"] = ["va0_m3"]
    return out


# -- stage 4: sinusoids -> m ----------------------------------------------------------------------
def _m_regression(r: TestRun, ps: ParameterSet) -> tuple[float, float, int]:
    """(sum XY, sum XX, n) of ln(P1/Pa0) = m ln(va0/va) over one run."""
    v = ps.values
    pa0 = ps.pa0_abs_pa()
    beta = v["beta_pa"]
    x = r.displacement_m
    p1 = r.p_gas_pa + v["p_atm_pa"]
    p2 = r.p_fluid_pa + v["p_atm_pa"]
    v1 = v["v10_m3"] + v["a2i_m2"] * x
    v2 = v["v20_m3"] - v["a2i_m2"] * x
    dvf = v1 * np.expm1((p1 - pa0) / beta) + v2 * np.expm1((p2 - pa0) / beta)
    va = v["va0_m3"] - v["a1o_m2"] * x + dvf
    ok = (va > 0) & (p1 > 0)
    xx = np.log(v["va0_m3"] / va[ok])
    yy = np.log(p1[ok] / pa0)
    tau = float(v.get("tau_th_s", TAU_OFF_S)) if GAS_LAW_EFFECT in ps.effects else TAU_OFF_S
    if tau < TAU_OFF_S:
        # the gas relaxes (gas_heat_transfer's G2): ln C moves by the integral of
        # (Pa0 va0 / (P va) - 1) / tau_th, computable from the measured P and va; what is left,
        # ln P - d ln C = ln C0 - m ln va, is the gas law with its fast exponent m (C0: the run's
        # start state, free, so that a run need not start at wall temperature at x = 0)
        t = r.time_s[ok]
        rate = (pa0 * v["va0_m3"] / (p1[ok] * va[ok]) - 1.0) / tau
        dlnc = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
        yy = yy - dlnc
        xx = xx - xx.mean()
        yy = yy - yy.mean()
    return float(np.dot(xx, yy)), float(np.dot(xx, xx)), int(ok.sum())


def stage_sinusoid(runs: Sequence[TestRun], ps: ParameterSet, notes: list[str], va0_known: bool
                   ) -> dict[str, Any]:
    use = [r for r in runs if r.kind == "sinusoid"]
    source = "sinusoid"
    out: dict[str, Any] = {}
    if not use:
        use = [r for r in runs if r.kind in ("half_sine", "quasi_steady")]
        if not use:
            notes.append("m_poly: cannot be identified: no sinusoid (Fig 11b) or other dynamic test; start value "
                         "kept")
            out["identified"] = []
            return out
        source = "half_sine/quasi_steady"
        notes.append("m_poly: cannot be identified from sinusoids: the campaign has none (Fig 11b); estimated "
                     "from the gas pressure of the other dynamic tests instead")
    sxy = sxx = 0.0
    per = []
    for r in use:
        a, b, n = _m_regression(r, ps)
        sxy += a
        sxx += b
        if b > 0:
            per.append({"run": r.name, "m_poly": a / b, "n": n})
    if sxx <= 0:
        notes.append("m_poly: the gas volume does not change in the dynamic tests; start value kept")
        out["identified"] = []
        return out
    out.update({"m_poly": float(min(max(sxy / sxx, 1.0), 1.67)), "per_run": per, "source": source})
    if not va0_known:
        notes.append("m_poly: estimated with the start va0_m3 (no stationary test), so m and va0 are confounded")
    out["identified"] = ["m_poly"]
    return out


# -- stage 5: current steps -> tau_m --------------------------------------------------------------
def _step_index(r: TestRun) -> int | None:
    c = r.current_a
    c0 = float(np.median(c[: max(5, r.n // 20)]))
    c1 = float(np.median(c[-max(5, r.n // 20):]))
    if abs(c1 - c0) < 0.1:
        d = np.abs(np.diff(c))
        return int(np.argmax(d)) + 1 if d.max() > 0.1 else None
    return int(np.argmax(np.abs(c - c0) > 0.5 * abs(c1 - c0)))


def stage_current_step(runs: Sequence[TestRun], ps: ParameterSet, notes: list[str]) -> dict[str, Any]:
    steps = []
    for r in runs:
        if r.kind != "current_step":
            continue
        k = _step_index(r)
        if k is None:
            continue
        dt = float(np.median(np.diff(r.time_s)))
        stop = min(r.n, k + int(0.06 / dt))
        a = max(0, k - int(0.01 / dt))
        steps.append((r.slice(0, stop, name=r.name), a, k))
    out: dict[str, Any] = {}
    if not steps:
        notes.append("tau_m_s: cannot be identified: the campaign has no current_step test (Fig 15); start value "
                     "kept")
        out["identified"] = []
        return out
    step = fit_step_s(ps, [s[0] for s in steps])
    meas = [(s[0].p_fluid_pa - s[0].p_gas_pa)[s[1]:] for s in steps]

    def cost(z: float) -> float:
        p = ps.copy(tau_m_s=math.exp(z))
        tot = 0.0
        for (r, a, _k), y in zip(steps, meas):
            pr = simulate_run(p, r, step)
            e = y - (pr.p_fluid_pa - pr.p_gas_pa)[a:]
            e = e - e.mean()
            tot += float(np.mean(e * e))
        return tot

    sol = minimize_scalar(cost, bounds=(math.log(1e-4), math.log(0.05)), method="bounded",
                          options={"xatol": 1e-3})
    out.update({"tau_m_s": float(math.exp(sol.x)), "runs": [s[0].name for s in steps], "nfev": int(sol.nfev)})
    out["identified"] = ["tau_m_s"]
    return out


# -- the output-error refinement ------------------------------------------------------------------
@dataclass
class _Transform:
    """Optimiser coordinates: z = ln(p / p0) for positive parameters, else (p - p0) / s."""

    names: list[str]
    p0: np.ndarray
    log: np.ndarray
    scale: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def build(cls, ps: ParameterSet, free: Sequence[str]) -> "_Transform":
        decl = all_declarations(ps.effects)
        p0 = np.array([ps[n] for n in free], float)
        lo = np.array([decl[n].lower for n in free], float)
        hi = np.array([decl[n].upper for n in free], float)
        log = (lo >= 0) & (p0 > 0)
        span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        scale = np.where(log, 1.0, np.maximum(np.abs(p0), 0.01 * span))
        return cls(list(free), p0, log, scale, lo, hi)

    def to_p(self, z: np.ndarray) -> np.ndarray:
        return np.where(self.log, self.p0 * np.exp(np.where(self.log, z, 0.0)), self.p0 + z * self.scale)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        with np.errstate(divide="ignore"):
            lo = np.where(self.log, np.log(np.maximum(self.lower, self.p0 * 1e-6) / self.p0),
                          (self.lower - self.p0) / self.scale)
            hi = np.where(self.log, np.log(self.upper / self.p0), (self.upper - self.p0) / self.scale)
        return lo, hi

    def dp_dz(self, z: np.ndarray) -> np.ndarray:
        return np.where(self.log, self.to_p(z), self.scale)


def fit_channels(params: ParameterSet) -> tuple[str, ...]:
    """Channels the refinement fits: the two pressures, and the force only when an enabled effect
    acts on the force alone (seal friction).  In the model the force is Eq 1 of the pressures, so
    the measured force adds no information on the fluid parameters, while a force the pressures do
    not explain (friction the model lacks) would bias them (docs/effects.md, seal_friction)."""
    force_only = any(set(get_effect(e).channels) <= {"force"} for e in params.effects)
    return ("p_fluid", "p_gas", "force") if force_only else ("p_fluid", "p_gas")


def eval_indices(run: TestRun, rate_hz: float = REFINE_EVAL_RATE_HZ) -> np.ndarray:
    """Samples the residuals are compared at (full rate for the step tests)."""
    if run.kind in FULL_RATE_KINDS or run.rate_hz <= rate_hz:
        return np.arange(run.n)
    k = max(1, int(round(run.rate_hz / rate_hz)))
    return np.arange(0, run.n, k)


def _depends(name: str, run: TestRun, params: ParameterSet) -> bool:
    """False where a parameter cannot change a run's outputs (Jacobian sparsity)."""
    if name in ("tau_y_1a_pa", "i_sat_a"):
        return float(np.max(np.abs(run.current_a))) > 0.02
    if name == "tau_m_s":
        return float(np.ptp(run.current_a)) > 0.05
    return True


def _score_hac(scores: np.ndarray) -> tuple[np.ndarray, int]:
    """Newey-West estimate of the covariance of one test's score sum, scores (n, k) (``hac.hac_cov_fast``),
    and its bandwidth [samples]: the workbench's one rule (``hac.residual_lag``) applied to the scores'
    leading direction (the series of their largest singular value), capped at n / 4."""
    n = scores.shape[0]
    lead = scores @ np.linalg.svd(scores, full_matrices=False)[2][0] if n > 2 else scores[:, 0]
    bw = residual_lag(lead, [slice(0, n)], max_lag=n // 4)[0]
    return hac_cov_fast(scores, [slice(0, n)], bw), bw


def refine(runs: Sequence[TestRun], params: ParameterSet, free: Sequence[str], progress: bool = True,
           max_nfev: int = 8, rate_hz: float = REFINE_EVAL_RATE_HZ, workers: int | None = None,
           notes: list[str] | None = None, broyden: bool = True, exact_stderr: bool | None = None,
           test_weights: Mapping[str, float] | None = None, channels: Sequence[str] | None = None
           ) -> IdentResult:
    """One output-error least-squares fit of ``free`` over the whole campaign.

    Residuals: (measured - simulated) / std(channel over the campaign) / sqrt(samples of the test),
    at ``rate_hz`` (full rate for step tests), every measured channel.  Geometry (rig parameters)
    is refused in ``free``.  ``test_weights`` ({run name: w}) scales each test's squared residuals
    (default 1).  ``channels``: the channels fitted (default :func:`fit_channels`).
    Returns the fitted set, HAC standard errors and 95 % intervals.
    """
    t_start = time.perf_counter()
    notes = list(notes or [])
    from ..params import RIG_PARAMETERS

    rig = {p.name for p in RIG_PARAMETERS}
    bad = [n for n in free if n in rig]
    if bad:
        raise ValueError(f"refine: rig geometry is never refitted ({', '.join(bad)})")
    decl = all_declarations(params.effects)
    unknown = [n for n in free if n not in decl]
    if unknown:
        raise ValueError(f"refine: unknown parameter(s) {', '.join(unknown)}")
    free = list(dict.fromkeys(free))
    runs = [r for r in runs if r.p_fluid_pa is not None]
    idx = [eval_indices(r, rate_hz) for r in runs]
    use = tuple(channels) if channels is not None else fit_channels(params)
    chans = [[c for c in CHANNELS if c in use and r.channel(c) is not None] for r in runs]
    if not any(chans):
        chans = [[c for c in CHANNELS if r.channel(c) is not None] for r in runs]
    allv: dict[str, list[np.ndarray]] = {}
    for r, cs in zip(runs, chans):
        for c in cs:
            allv.setdefault(c, []).append(r.channel(c))
    sigma = {c: float(np.std(np.concatenate(a))) or 1.0 for c, a in allv.items()}
    ci = {c: i for i, c in enumerate(CHANNELS)}
    meas = [np.stack([r.channel(c)[ix] / sigma[c] for c in cs]) for r, ix, cs in zip(runs, idx, chans)]
    tw = dict(test_weights or {})
    wrun = [math.sqrt(max(float(tw.get(r.name, 1.0)), 0.0)) / math.sqrt(ix.size) for r, ix in zip(runs, idx)]
    tr = _Transform.build(params, free)
    step = fit_step_s(params, runs)
    timing: dict[str, float] = {}
    if "tau_m_s" in free:  # the yield-stress lag must stay resolvable by the fixed RK4 step
        j = free.index("tau_m_s")
        tr.lower[j] = max(tr.lower[j], 2.0 * step)
        tr.p0[j] = max(tr.p0[j], 2.0 * step)
    # Finite-difference Jacobians on every JAC_DECIMATION-th input sample at that multiple of the
    # step, when it stays within the fastest pole (RK4 is stable to 2.8 tau_c; a Jacobian column
    # needs a few per cent, not the outputs' 1e-4): half the cost of the Jacobian.
    kd = JAC_DECIMATION if JAC_DECIMATION * step <= fastest_pole_s(params, runs) / 1.5 else 1
    jruns = [decimated(r, kd) for r in runs] if kd > 1 else runs
    jidx = [np.minimum(ix // kd, jr.n - 1) for ix, jr in zip(idx, jruns)]

    def pset(z: np.ndarray) -> ParameterSet:
        ps = params.copy()
        for n, val in zip(free, tr.to_p(z)):
            ps.values[n] = float(min(max(val, decl[n].lower), decl[n].upper))
        return ps

    def resid_blocks(outs: Sequence[np.ndarray]) -> list[np.ndarray]:
        return [w * (m - np.stack([o[ci[c]] / sigma[c] for c in cs]))
                for o, m, cs, w in zip(outs, meas, chans, wrun)]

    cache: dict[bytes, list[np.ndarray]] = {}
    n_f = [0]
    n_jac = [0]
    bar = Progress(f"refine {len(free)} parameters", total=max_nfev * (1 + len(free)), quiet=not progress)
    with CampaignEvaluator(runs, idx, params.effects, step, workers) as ev, \
            CampaignEvaluator(jruns, jidx, params.effects, step * kd, workers) as jev:
        def outputs(z: np.ndarray) -> list[np.ndarray]:
            key = np.asarray(z, float).tobytes()
            if key not in cache:
                ps = pset(z)
                cache.clear()
                cache[key] = ev.evaluate([(i, ps) for i in range(len(runs))])
                n_f[0] += 1
                bar.update(1)
            return cache[key]

        def fun(z: np.ndarray) -> np.ndarray:
            r = np.concatenate([b.ravel() for b in resid_blocks(outputs(z))])
            bar.note(f"cost {0.5 * float(r @ r):.4g}")
            return r

        def fd_jac(z: np.ndarray) -> np.ndarray:
            base = outputs(z)
            lo, hi = tr.bounds()
            jobs: list[tuple[int, ParameterSet]] = []
            cols: list[tuple[int, int, float]] = []
            if kd > 1:  # the base point on the Jacobian's own grid
                ps0 = pset(z)
                base = jev.evaluate([(i, ps0) for i in range(len(runs))])
            for j, n in enumerate(free):
                h = FD_STEP if z[j] + FD_STEP <= hi[j] else -FD_STEP
                zz = z.copy()
                zz[j] += h
                ps = pset(zz)
                for i, r in enumerate(runs):
                    if _depends(n, r, params):
                        cols.append((j, i, h))
                        jobs.append((i, ps))
            outs = jev.evaluate(jobs)
            blocks = [np.zeros((m.size, len(free))) for m in meas]
            for (j, i, h), o in zip(cols, outs):
                d = np.stack([(o[ci[c]] - base[i][ci[c]]) / sigma[c] for c in chans[i]]) * wrun[i] / h
                blocks[i][:, j] = -np.where(np.isfinite(d), d, 0.0).ravel()  # failed trial: no information
            bar.update(len(free))
            n_jac[0] += 1
            return np.vstack(blocks)

        # Jacobian: finite differences once, then Broyden rank-one updates between accepted
        # iterates (each iteration then costs one campaign simulation instead of 1 + n_free)
        state: dict[str, Any] = {}

        def jac(z: np.ndarray) -> np.ndarray:
            if "J" not in state or not broyden:
                state["J"] = fd_jac(z)
                state["z"] = z.copy()
                state["r"] = fun(z)
                state["z_fd"] = z.copy()
                return state["J"]
            r_new = fun(z)
            dz = z - state["z"]
            nz = float(dz @ dz)
            if nz > 0:
                jm = state["J"]
                state["J"] = jm + np.outer(r_new - state["r"] - jm @ dz, dz / nz)
            state["z"] = z.copy()
            state["r"] = r_new
            return state["J"]

        z0 = np.zeros(len(free))
        lo, hi = tr.bounds()
        z0 = np.clip(z0, lo, hi)
        t0 = time.perf_counter()
        sol = least_squares(fun, z0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac", max_nfev=max_nfev,
                            xtol=1e-4, ftol=1e-5, gtol=1e-8)
        timing["least_squares_s"] = time.perf_counter() - t0
        # standard errors at the solution: sandwich with per-test Newey-West meat; the Jacobian is
        # recomputed by finite differences when the fit moved far from where it was last computed
        t0 = time.perf_counter()
        moved = float(np.max(np.abs(sol.x - state.get("z_fd", sol.x)))) if free else 0.0
        if exact_stderr or (exact_stderr is None and moved > 0.05):
            jz = fd_jac(sol.x)
        else:
            jz = jac(sol.x)
        rz = fun(sol.x)
        timing["final_jacobian_s"] = time.perf_counter() - t0
        timing["simulations"] = ev.n_sims + jev.n_sims
        timing["simulated_s"] = ev.sim_seconds + jev.sim_seconds
        timing["simulation_wall_s"] = ev.wall_s + jev.wall_s
        timing["jacobian_wall_s"] = jev.wall_s if kd > 1 else float("nan")
        timing["jacobian_decimation"] = kd
    bar.close()
    k = len(free)
    meat = np.zeros((k, k))
    row = 0
    bws = {}
    for r, b in zip(runs, meas):
        nch, ns = b.shape
        jb = jz[row:row + nch * ns].reshape(nch, ns, k)
        rb = rz[row:row + nch * ns].reshape(nch, ns)
        scores = np.einsum("cnk,cn->nk", jb, rb)
        m, bw = _score_hac(scores)
        meat += m
        bws[r.name] = bw
        row += nch * ns
    jtj = jz.T @ jz
    stderr: dict[str, float] = {}
    intervals: dict[str, tuple[float, float]] = {}
    bread: np.ndarray | None = None
    try:
        bread = np.linalg.pinv(jtj, rcond=1e-12)
        cov_z = bread @ meat @ bread
        se_z = np.sqrt(np.maximum(np.diag(cov_z), 0.0))
    except np.linalg.LinAlgError:
        se_z = np.full(k, np.inf)
    p_hat = tr.to_p(sol.x)
    for j, n in enumerate(free):
        if tr.log[j]:
            stderr[n] = float(p_hat[j] * se_z[j])
            intervals[n] = (float(p_hat[j] * math.exp(-1.96 * se_z[j])), float(p_hat[j] * math.exp(1.96 * se_z[j])))
        else:
            stderr[n] = float(tr.scale[j] * se_z[j])
            intervals[n] = (float(p_hat[j] - 1.96 * stderr[n]), float(p_hat[j] + 1.96 * stderr[n]))
    fails = ev.failures + jev.failures
    if fails:
        notes.append(f"refine: {len(fails)} trial simulation(s) failed and were rejected (first: {fails[0]})")
    active = [n for j, n in enumerate(free) if sol.active_mask[j] != 0]
    if active:
        notes.append(f"refine: {', '.join(active)} at a bound; its interval is not reliable")
    ps_hat = pset(sol.x)
    ps_hat.name = f"{params.name}+refined"
    lin = None
    if k and bread is not None:
        lin = Linearisation(free, sol.x.copy(), jz, bread, pset, tr.to_p,
                            lambda outs: np.concatenate([b.ravel() for b in resid_blocks(outs)]),
                            list(idx), step, tuple(params.effects))
    corr = None
    if np.all(np.isfinite(se_z)) and np.all(se_z > 0):
        corr = (cov_z / np.outer(se_z, se_z)).tolist()
    stage = {"free": free, "start": {n: params[n] for n in free}, "cost": float(sol.cost), "nfev": n_f[0],
             "n_fd_jacobians": n_jac[0],
             "status": int(sol.status), "message": str(sol.message), "hac_bandwidth": bws,
             "max_step_s": step, "rate_hz": rate_hz, "correlation": corr, "sigma": sigma,
             "test_weights": {r.name: float(tw.get(r.name, 1.0)) for r in runs}}
    return IdentResult(ps_hat, stderr, {"refine": stage}, notes, float(sol.cost), free, intervals, n_f[0],
                       time.perf_counter() - t_start, timing, lin)


# -- the whole identification ---------------------------------------------------------------------
def robust_test_weights(runs: Sequence[TestRun], ps: ParameterSet) -> dict[str, float]:
    """Test weights that cap each test's share of the refinement cost (bounded influence).

    At the staged estimates each test's error e is its mean NRMSE over its channels, compared
    with the median m over tests: w = min(1, ROBUST_FACTOR m / e)^2, so a test the model cannot
    follow (an effect the baseline lacks) adds at most (ROBUST_FACTOR m)^2 to the cost.  A test
    is only down-weighted when its residual is also large on the scale of the noise (its RMS over
    the channels' white-noise level above ROBUST_FACTOR times the median test's, and above
    ROBUST_FACTOR): a hold's pressures barely move, so its NRMSE is large even where the model
    follows it to the noise, and a slow move's small spread likewise.  When the model fits every
    test alike all weights are 1.
    """
    runs = [r for r in runs if r.p_fluid_pa is not None]
    if len(runs) < 4:
        return {}
    preds = simulate_runs(ps, runs, max_step_s=fit_step_s(ps, runs))
    err: dict[str, float] = {}
    noise: dict[str, float] = {}
    for r in runs:
        vals = [e for e in run_metrics(r, preds[r.name])["nrmse"].values() if math.isfinite(e)]
        ratios = [v for v in noise_referenced(r, preds[r.name])["rms_over_noise"].values() if math.isfinite(v)]
        if vals:
            err[r.name] = float(np.mean(vals))
            noise[r.name] = float(np.mean(ratios)) if ratios else math.inf
    if not err:
        return {}
    med = float(np.median(list(err.values())))
    med_noise = max(1.0, float(np.median(list(noise.values()))))
    return {n: (min(1.0, ROBUST_FACTOR * med / e) ** 2
                if e > 0 and noise[n] > ROBUST_FACTOR * med_noise else 1.0) for n, e in err.items()}


def identify(runs: Sequence[TestRun], start: ParameterSet, progress: bool = True, max_nfev: int = 8,
             refine_fit: bool = True, extra_free: Iterable[str] = (), workers: int | None = None,
             robust: bool = True) -> IdentResult:
    """Staged identification (the paper's tests) then one output-error refinement.

    ``extra_free`` adds parameters (e.g. enabled effects' fit parameters) to the refinement.
    ``robust``: weigh tests by :func:`robust_test_weights` in the refinement (default), so that
    tests showing an effect the model lacks do not pull the baseline parameters off; the
    diagnosis then sees those tests' residuals undiluted.
    """
    t_start = time.perf_counter()
    notes: list[str] = []
    stages: dict[str, Any] = {}
    timing: dict[str, float] = {}
    ps = start.copy()
    ps.name = f"{start.name}+identified"
    identified: list[str] = []
    kinds = {r.kind for r in runs}

    def apply(stage: dict[str, Any]) -> None:
        for n in stage.get("identified", []):
            ps.set(n, float(min(max(stage[n], all_declarations(ps.effects)[n].lower),
                                all_declarations(ps.effects)[n].upper)))
            identified.append(n)

    t0 = time.perf_counter()
    st = stage_quasi_steady(runs, ps, notes)
    stages["quasi_steady"] = st
    apply(st)
    st = stage_step_velocity(runs, ps, notes)
    stages["step_velocity"] = st
    apply(st)
    if "beta_pa" in st.get("identified", []):  # the flow correction of stage 1 used the start beta
        st1 = stage_quasi_steady(runs, ps, [])
        stages["quasi_steady"] = st1
        for n in st1.get("identified", []):
            ps.set(n, st1[n])
    st = stage_gas_relaxation(runs, notes)
    stages["gas_relaxation"] = st
    if st["identified"]:  # the gas law's thermal relaxation, in every test alike
        if GAS_LAW_EFFECT not in ps.effects:
            ps = ps.with_effects([*ps.effects, GAS_LAW_EFFECT])
        apply(st)
    st = stage_stationary(runs, ps, notes, stages["gas_relaxation"].get("isothermal_points"))
    stages["stationary"] = st
    apply(st)
    st = stage_sinusoid(runs, ps, notes, va0_known="va0_m3" in identified)
    stages["sinusoid"] = st
    apply(st)
    timing["algebraic_stages_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    st = stage_current_step(runs, ps, notes)
    stages["current_step"] = st
    apply(st)
    timing["current_step_stage_s"] = time.perf_counter() - t0
    stages["staged"] = {n: ps[n] for n in BASE_FREE}
    missing_kinds = [k for k in ("stationary", "quasi_steady", "step_velocity", "sinusoid", "current_step")
                     if k not in kinds]
    stages["kinds"] = sorted(k for k in kinds if k)
    if missing_kinds:
        stages["missing_kinds"] = missing_kinds
    # When the quasi-steady dP grows faster than the Bingham law can (stage 1's quadratic term), an
    # output-error fit would trade mu and tau_y against the missing effect: they keep their
    # quasi-steady (paper-style) values and stage-1 standard errors, and the refinement fits the rest.
    held: list[str] = []
    qs = stages["quasi_steady"]
    if qs.get("quadratic_share_max", 0.0) > QUAD_HOLD_SHARE:
        held = [n for n in ("mu_pa_s", "tau_y_1a_pa", "i_sat_a") if n in identified]
        if held:
            notes.append(f"{', '.join(held)}: kept at the quasi-steady estimates (the Bingham law cannot follow the "
                         "dP-v curve, an output-error fit would trade them against the missing effect); the "
                         "refinement fits the other parameters")
    stages["held"] = held
    free = [n for n in BASE_FREE if n in identified and n not in held] + \
        [n for n in identified if n not in BASE_FREE and n not in extra_free] + \
        [n for n in extra_free if n not in BASE_FREE]
    if not refine_fit or not free:
        return IdentResult(ps, {n: math.nan for n in free}, stages, notes, math.nan, free, {}, 0,
                           time.perf_counter() - t_start, timing)
    t0 = time.perf_counter()
    weights = robust_test_weights(runs, ps) if robust else {}
    timing["robust_weights_s"] = time.perf_counter() - t0
    low = sorted(n for n, w in weights.items() if w < 0.999)
    if low:
        notes.append(f"refine: {len(low)} test(s) the baseline cannot follow at the staged estimates (NRMSE and "
                     f"residual in noise deviations over {ROBUST_FACTOR:g} x the median test's) weigh less, so "
                     "they do not drag the parameters: " + ", ".join(low))
    res = refine(runs, ps, free, progress=progress, max_nfev=max_nfev, workers=workers, notes=notes,
                 test_weights=weights)
    for n in held:
        se = qs.get("stderr", {}).get(n, math.nan)
        res.stderr[n] = float(se)
        if math.isfinite(se):
            res.intervals[n] = (float(res.params[n] - 1.96 * se), float(res.params[n] + 1.96 * se))
    res.stages = {**stages, **res.stages}
    res.stages["consistency"] = stage_consistency(stages, res)
    for c in res.stages["consistency"]:
        if c["disagree"]:
            notes.append(f"{c['parameter']}: the {c['stage']} stage gives {c['stage_value']:.5g} +- "
                         f"{c['stage_stderr']:.2g}, the joint fit {c['joint_value']:.5g} +- "
                         f"{c['joint_stderr']:.2g} ({c['z']:.1f} standard errors apart): the model cannot serve "
                         "both that stage's tests and the rest of the campaign (an effect it lacks, or a test misread)")
    res.timing = {**timing, **res.timing}
    res.elapsed_s = time.perf_counter() - t_start
    res.params.name = f"{start.name}+identified"
    return res


CONSISTENCY_Z = 3.0
CONSISTENCY_REL = 0.003


def _stage_stderrs(stages: Mapping[str, Any]) -> list[tuple[str, str, float, float]]:
    """(stage, parameter, estimate, standard error) of the staged estimates that carry one: the
    quasi-steady least squares' own errors; beta and m from the spread of their per-test
    estimates (standard error of the mean, two tests or more); va0 from the hold regression."""
    out: list[tuple[str, str, float, float]] = []
    qs = stages.get("quasi_steady", {})
    for n in qs.get("identified", []):
        se = qs.get("stderr", {}).get(n)
        if se is not None and n in qs:
            out.append(("quasi_steady", n, float(qs[n]), float(se)))
    for stage, key, per in (("step_velocity", "beta_pa", "per_run"), ("sinusoid", "m_poly", "per_run")):
        st = stages.get(stage, {})
        vals = [float(e[key]) for e in st.get(per, []) if key in e]
        if key in st.get("identified", []) and len(vals) >= 2:
            out.append((stage, key, float(st[key]), float(np.std(vals, ddof=1) / math.sqrt(len(vals)))))
    st = stages.get("stationary", {})
    pts = st.get("points", [])
    if "va0_m3" in st.get("identified", []) and not st.get("isothermal", True):
        se = float(st.get("va0_stderr_m3", math.nan))
        if math.isfinite(se):  # the joint (va0, n) fit of the holds
            out.append(("stationary", "va0_m3", float(st["va0_m3"]), se))
    elif "va0_m3" in st.get("identified", []) and len(pts) >= 3:
        a = np.array([p["a"] for p in pts])
        b = np.array([p["b"] for p in pts])
        va0 = float(st["va0_m3"])
        s2 = float(np.sum((b - va0 * a) ** 2)) / (len(pts) - 1)
        out.append(("stationary", "va0_m3", va0, math.sqrt(s2 / float(a @ a))))
    return out


def stage_consistency(stages: Mapping[str, Any], res: IdentResult) -> list[dict[str, Any]]:
    """Each staged estimate against the joint fit's: z = |stage - joint| / sqrt(se_stage^2 +
    se_joint^2), ``disagree`` above CONSISTENCY_Z.  A stage reads its parameter from the tests that
    carry it; the joint fit balances every test, so a gap beyond both uncertainties says the model
    cannot serve that test and the others at once."""
    out = []
    for stage, name, val, se in _stage_stderrs(stages):
        if name not in res.params.values or name not in res.stderr:
            continue
        joint, se_j = float(res.params[name]), float(res.stderr[name])
        # besides both standard errors, the accuracy of the prediction itself (integration step,
        # input reconstruction from a noisy LVDT): on campaigns with nothing hidden the fits land
        # within 0.3 % of the truth, so a gap under ~1 % is no evidence of a misfit
        den = math.hypot(se, se_j if math.isfinite(se_j) else 0.0, CONSISTENCY_REL * abs(joint))
        if not (den > 0 and math.isfinite(den)):
            continue
        z = abs(val - joint) / den
        out.append({"stage": stage, "parameter": name, "stage_value": val, "stage_stderr": se,
                    "joint_value": joint, "joint_stderr": se_j, "z": z, "disagree": bool(z > CONSISTENCY_Z)})
    return out


def effect_fit_parameters(effects: Iterable[str]) -> list[str]:
    """The parameters the enabled effects declare for fitting (Effect.fitted)."""
    out: list[str] = []
    for e in effects:
        out.extend(get_effect(e).fitted)
    return out


def summary_table(res: IdentResult, truth: Mapping[str, float] | None = None) -> str:
    """Human-readable table of the identified parameters with standard errors."""
    decl = all_declarations(res.params.effects)
    lines = [f"{'parameter':<14} {'value':>12} {'std err':>11}  {'95 % interval':<27} unit"]
    for n in list(dict.fromkeys(list(BASE_FREE) + list(res.free))):
        if n not in res.params.values:
            continue
        val = res.params[n]
        se = res.stderr.get(n)
        iv = res.intervals.get(n)
        se_s = f"{se:11.4g}" if se is not None and math.isfinite(se) else f"{'fixed':>11}"
        iv_s = f"[{iv[0]:.4g}, {iv[1]:.4g}]" if iv else ""
        tr_s = f"  truth {truth[n]:.4g}" if truth and n in truth else ""
        lines.append(f"{n:<14} {val:12.5g} {se_s}  {iv_s:<27} {decl[n].unit}{tr_s}")
    return "\n".join(lines)
