"""What the noise on the model's *inputs* does to the fitted parameters: SIMEX.

The model is driven by the measured displacement and current.  Their noise is not only more
residual: through the model's nonlinearity (the valve's yield, the stiff fluid) it biases the
output-error estimates, and the HAC standard errors, which see the output residual only, do not
cover that bias (errors in variables).  On a twin campaign with 5 um of LVDT noise, denoised
(loading.denoise_input), mu and tau_y came out 4-11 standard errors from the truth, 0.1-0.3 %.

Simulation-extrapolation (SIMEX; Cook & Stefanski, "Simulation-extrapolation estimation in
parametric measurement error models", JASA 89 (1994) 1314-1328) measures the bias on the data
themselves: add more input noise, lambda times the variance already there, put the inputs
through the same denoising, refit, and watch the estimates move with lambda; extrapolated back
to lambda = -1 (no input noise) that is the corrected estimate.  The refits are one Gauss-Newton
step each from the optimum with its Jacobian (identify.Linearisation): the shifts are a few
standard errors, well inside the linear range, and each costs one campaign simulation.  The
extrapolant is a power of the total noise variance, a + c (1 + lambda)^q (:func:`extrapolate`).

The noise levels are estimated from the data: the displacement's from its third difference
(displacement.noise_std_m), the current's from its second (signals.noise_sigma).  A channel
clean to round-off adds nothing.  The corrected value's standard error combines the fit's HAC
error with the extrapolation's own.  The fit stops after its evaluation budget, up to a few
standard errors short of its optimum; the corrected value starts from the optimum, one
Gauss-Newton step from the fit on the campaign as measured.  Two antithetic pairs at each of
four lambdas: 18 campaign simulations, 16 campaigns re-denoised.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from scipy.stats import f as f_dist

from ..dataset import TestRun
from ..displacement import CLEAN_STD_M, denoise, noise_std_m
from .identify import THREADS_CAP, IdentResult
from .signals import noise_sigma
from .threads import worker_threads

LAMBDAS = (0.5, 1.0, 2.0, 3.0)  # added input-noise variance, in units of the variance measured
REPLICATES = 2                   # antithetic pairs of noise draws per lambda
Q_GRID = np.linspace(0.2, 2.5, 47)  # exponents of the extrapolant (1 + lambda)^q tried
CLEAN_CURRENT_A = 1e-6           # a current this clean carries no input noise worth the name [A]


def _noise_levels(r: TestRun) -> tuple[float, float]:
    """(displacement noise [m], current noise [A]) of one run's measured inputs."""
    raw = r.displacement_raw_m if r.displacement_raw_m is not None else r.displacement_m
    sx = float(r.meta["displacement_noise_m"]) if "displacement_noise_m" in r.meta else noise_std_m(raw)
    si = noise_sigma(r.current_a)
    return (sx if sx >= CLEAN_STD_M else 0.0), (si if si >= CLEAN_CURRENT_A else 0.0)


def _perturbed(r: TestRun, scale: float, sx: float, si: float, ex: np.ndarray, ei: np.ndarray) -> TestRun:
    """The run with ``scale`` x (sx ex, si ei) added to its measured displacement and current,
    through the same input stage (re-denoised where the displacement was denoised)."""
    cur = r.current_a + scale * si * ei if si > 0 else r.current_a
    if r.displacement_raw_m is not None:  # denoised: perturb the measurement, denoise again
        x_raw = r.displacement_raw_m + scale * sx * ex if sx > 0 else r.displacement_raw_m
        d = denoise(r.time_s, x_raw)
        return dataclasses.replace(r, displacement_m=d.displacement_m, velocity_m_s=d.velocity_m_s,
                                   current_a=cur, displacement_raw_m=x_raw)
    x = r.displacement_m + scale * sx * ex if sx > 0 else r.displacement_m
    return dataclasses.replace(r, displacement_m=x, current_a=cur)


def extrapolate(lam: np.ndarray, theta: np.ndarray) -> tuple[float, float, float]:
    """(bias, its standard error, exponent q) of estimates theta(lam) [their unit] fitted by
    theta = a + c (1 + lam)^q: the bias at the data (lam = 0) over no input noise (lam = -1) is c.

    The denoised input's error grows as a power of the raw noise's variance (the adaptive
    smoother lengthens its windows as the noise grows), so the estimates' bias does too: on a
    twin campaign mu's refits over lam = 0.25-4 follow (1 + lam)^0.74 to within their scatter,
    where a quadratic in lam, extrapolated to lam = -1, finds two thirds of the bias.  q is
    profiled over Q_GRID; the error of c covers c's 95 % interval at every q whose residual sum
    of squares the profile's F test (95 %) keeps."""
    best: tuple[float, float, float, float] | None = None
    profile: list[tuple[float, float, float]] = []
    dof = max(lam.size - 3, 1)
    for q in Q_GRID:
        x = np.column_stack([np.ones_like(lam), (1.0 + lam) ** q])
        xtx_inv = np.linalg.inv(x.T @ x)
        coef = xtx_inv @ x.T @ theta
        rss = float(np.sum((theta - x @ coef) ** 2))
        se_c = math.sqrt(rss / dof * float(xtx_inv[1, 1]))
        profile.append((rss, float(coef[1]), se_c))
        if best is None or rss < best[0]:
            best = (rss, float(coef[1]), se_c, float(q))
    assert best is not None
    rss_min, c_best, se_best, q_best = best
    keep = rss_min * (1.0 + float(f_dist.ppf(0.95, 1, dof)) / dof) + 1e-300
    # the union of c's 95 % intervals over the q the profile keeps, as one standard error
    lo = min(c - 1.96 * se for rss, c, se in profile if rss <= keep)
    hi = max(c + 1.96 * se for rss, c, se in profile if rss <= keep)
    return c_best, max(se_best, max(hi - c_best, c_best - lo) / 1.96), q_best


def simex(runs: Sequence[TestRun], res: IdentResult, seed: int = 0, workers: int | None = None
          ) -> dict[str, Any] | None:
    """The input-noise correction of a refinement's estimates, or None when there is nothing to
    correct (no refinement, or inputs clean to round-off).

    ``runs``: the campaign the refinement fitted, in its order.  Returns a JSON-ready dict:
    ``displacement_noise_m`` and ``current_noise_a`` (median over the runs), ``lambdas``,
    ``corrected`` ({name: value}: the fit completed by one Gauss-Newton step on the campaign as
    measured, less the extrapolated input-noise bias ``input_noise_bias``), ``bias`` ({name:
    fitted - corrected}), ``exponent`` ({name: q}), ``stderr`` (of the
    corrected value: HAC and extrapolation combined), ``intervals`` ({name: [low, high]} 95 %)
    and ``method``."""
    lin = res.linearisation
    if lin is None or not lin.free:
        return None
    runs = [r for r in runs if r.p_fluid_pa is not None]  # the refinement's own selection
    levels = [_noise_levels(r) for r in runs]
    if not any(sx > 0 or si > 0 for sx, si in levels):
        return None
    rng = np.random.default_rng(seed)
    # antithetic draws: each noise draw e is added as +sqrt(lam) e and -sqrt(lam) e, so the
    # estimates' part odd in the draw (most of the replicates' scatter) cancels in each pair and
    # what is left is the bias, even in the noise (it grows with its variance, lam)
    draws = [[(rng.standard_normal(r.n), rng.standard_normal(r.n)) for r in runs] for _ in range(REPLICATES)]
    jobs = [(0.0, 0, 1.0)] + [(lam, b, sign) for lam in LAMBDAS for b in range(REPLICATES) for sign in (1.0, -1.0)]

    def campaign(job: tuple[float, int, float]) -> list[TestRun]:
        lam, b, sign = job
        return [_perturbed(r, sign * math.sqrt(lam), sx, si, ex, ei)
                for r, (sx, si), (ex, ei) in zip(runs, levels, draws[b])]

    with ThreadPoolExecutor(max_workers=worker_threads(THREADS_CAP) if workers is None else workers) as pool:
        camps = list(pool.map(campaign, jobs))  # the denoising is most of the cost; numpy drops the GIL
    # first the campaign as measured: its step reaches the optimum (the fit stops after its
    # evaluation budget, up to a few standard errors short of it: tau_m, va0)
    vals = lin.shifted([runs, *camps], workers)  # (1 + K, p)
    completed, vals = vals[0], vals[1:]
    # each antithetic pair averaged: one point per (lambda, draw), and the unperturbed fit
    pts = [vals[0]] + [0.5 * (vals[1 + 2 * k] + vals[2 + 2 * k]) for k in range((len(jobs) - 1) // 2)]
    lam = np.array([0.0] + [lam for lam in LAMBDAS for _ in range(REPLICATES)])
    fits = [extrapolate(lam, np.array(pts)[:, j]) for j in range(len(lin.free))]
    out: dict[str, Any] = {
        "displacement_noise_m": float(np.median([sx for sx, _ in levels])),
        "current_noise_a": float(np.median([si for _, si in levels])),
        "lambdas": list(LAMBDAS), "replicates": REPLICATES,
        "bias": {}, "input_noise_bias": {}, "exponent": {}, "corrected": {}, "stderr": {}, "intervals": {},
        "method": "SIMEX (Cook & Stefanski 1994): input noise added at lambda x its measured variance, "
                  "re-denoised, refitted by one Gauss-Newton step; a + c (1 + lambda)^q extrapolated to lambda = -1",
    }
    for j, n in enumerate(lin.free):
        se_fit = float(res.stderr.get(n, math.nan))
        bias, se_bias, q = fits[j]
        corr = float(completed[j]) - bias
        se = math.sqrt(se_fit ** 2 + se_bias ** 2) if math.isfinite(se_fit) else math.nan
        out["bias"][n] = float(res.params[n]) - corr
        out["input_noise_bias"][n] = bias
        out["exponent"][n] = q
        out["corrected"][n] = corr
        out["stderr"][n] = se
        out["intervals"][n] = [corr - 1.96 * se, corr + 1.96 * se]
    return out
