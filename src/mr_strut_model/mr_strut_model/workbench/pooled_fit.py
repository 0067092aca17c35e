"""The fit on the campaign's pooled cost, with HAC standard errors.

``diagnose`` fits its models by ``sensitivity.lm_fit``: output-error least squares of every
evaluated sample, each channel over its noise level, i.e. the cost whose per-channel face is the
campaign NRMSE (``scoring``).  ``validate --effects`` carries each rung of its ladder to the same
optimum with this module, so that from the same start it reaches the diagnosis' fit and both print
the same kind of number.

Standard errors: the sandwich (J'J)^-1 J' Omega J (J'J)^-1 at the solution, J the Jacobian of the
weighted outputs, Omega the Newey-West covariance of the scores J_t e_t within each test and
channel (``hac``, the workbench's one estimator and bandwidth rule).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from ..params import ParameterSet, all_declarations
from . import sensitivity as S
from .hac import hac_cov_fast, residual_lag

POLISH_NFEV = 30   # simulations per rung: the diagnosis' base fit uses 40 from a far start


@dataclass
class PooledFit:
    """A fitted model (SI values) with the fields ``validate`` reports of a fit."""

    params: ParameterSet
    free: list[str]
    stderr: dict[str, float]
    intervals: dict[str, tuple[float, float]]
    cost: float
    nfev: int
    notes: list[str] = field(default_factory=list)
    stages: dict[str, Any] = field(default_factory=dict)


def hac_stderr(camp: S.Campaign, jac: np.ndarray, resid: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Sandwich standard errors [unit of each parameter] from the Jacobian of the weighted
    outputs per unit of parameter / scale, the weighted residual and the scales."""
    bread = np.linalg.pinv(jac.T @ jac)
    slices = camp.run_slices()
    lag, _tau = residual_lag(resid, slices)
    meat = hac_cov_fast(jac * resid[:, None], slices, lag)
    cov = bread @ meat @ bread
    return np.sqrt(np.clip(np.diag(cov), 0.0, None)) * scales


def pooled_fit(camp: S.Campaign, ps: ParameterSet, free: Sequence[str], max_nfev: int = POLISH_NFEV,
               workers: int | None = None) -> PooledFit:
    """Fit ``free`` on every evaluated sample of ``camp`` from ``ps`` (``sensitivity.lm_fit``),
    then HAC standard errors and 95 % intervals (clipped to the declared bounds)."""
    free = [n for n in dict.fromkeys(free)]
    with S.Evaluator(camp, workers) as ev:
        f = S.lm_fit(ev, ps, free, max_nfev=max_nfev)
        scales = np.array([S.param_scale(f.params, n) for n in free])
        jac = S.jacobian(ev, f.params, free, f.yhat, scales=scales)
        nfev = f.nfev + len(free)
    resid = camp.y - f.yhat
    se = hac_stderr(camp, jac, resid, scales)
    decls = all_declarations(f.params.effects)
    z = float(stats.norm.ppf(0.975))
    stderr: dict[str, float] = {}
    intervals: dict[str, tuple[float, float]] = {}
    for n, s in zip(free, se):
        if not math.isfinite(float(s)):
            continue
        v = float(f.params.values[n])
        stderr[n] = float(s)
        intervals[n] = (max(decls[n].lower, v - z * s), min(decls[n].upper, v + z * s))
    notes = [] if f.converged else [f"the pooled fit stopped at {max_nfev} simulations before converging"]
    return PooledFit(f.params, free, stderr, intervals, f.ssr, nfev, notes)


__all__ = ["PooledFit", "pooled_fit", "hac_stderr", "POLISH_NFEV"]
