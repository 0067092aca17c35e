"""The workbench's one HAC estimator (workbench/hac.py) against statsmodels' Newey-West, and its
bandwidth rule on series whose autocorrelation is known.

The regression: y = b0 + b1 x + e with an AR(1) regressor x and AR(1) errors e, fitted by OLS; its
Newey-West covariance (X'X)^-1 S (X'X)^-1, S the Bartlett-weighted sum of the scores x_t e_t, is what
statsmodels' ``cov_type="HAC"`` gives (without its small-sample factor n / (n - k)).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import statsmodels.api as sm
from scipy.signal import lfilter
from statsmodels.stats import sandwich_covariance as sw

from mr_strut_model.workbench import hac
from mr_strut_model.workbench.identify import _score_hac


def ar1(rng: np.random.Generator, n: int, phi: float) -> np.ndarray:
    """A stationary AR(1) series of unit variance: x_t = phi x_{t-1} + sqrt(1 - phi^2) w_t."""
    x = lfilter([1.0], [1.0, -phi], rng.normal(size=n)) * math.sqrt(1.0 - phi * phi)
    return x


@pytest.fixture(scope="module")
def ols():
    rng = np.random.default_rng(7)
    n = 3000
    x = ar1(rng, n, 0.8)
    e = ar1(rng, n, 0.9)
    X = np.column_stack([np.ones(n), x])
    y = X @ np.array([1.0, 2.0]) + e
    return X, y, sm.OLS(y, X).fit()


def newey_west(X: np.ndarray, resid: np.ndarray, slices: list[slice], lag: int) -> np.ndarray:
    bread = np.linalg.inv(X.T @ X)
    return bread @ hac.hac_cov_fast(X * resid[:, None], slices, lag) @ bread


@pytest.mark.parametrize("lag", [0, 1, 7, 58, 400])
def test_newey_west_covariance_equals_statsmodels_on_an_ar1_regression(ols, lag):
    X, _y, res = ols
    ours = newey_west(X, res.resid, [slice(0, X.shape[0])], lag)
    theirs = sm.OLS(res.model.endog, X).fit(cov_type="HAC", cov_kwds={"maxlags": lag, "use_correction": False})
    assert np.allclose(ours, theirs.cov_params(), rtol=1e-9, atol=0.0)
    # the inner sum itself, and the lag-by-lag definition
    xu = X * res.resid[:, None]
    assert np.allclose(hac.hac_cov_fast(xu, [slice(0, xu.shape[0])], lag), sw.S_hac_simple(xu, nlags=lag),
                       rtol=1e-9, atol=1e-9)
    assert np.allclose(hac.hac_cov(xu, [slice(0, xu.shape[0])], lag), sw.S_hac_simple(xu, nlags=lag),
                       rtol=1e-9, atol=1e-9)


def test_segments_have_no_lags_across_them_like_statsmodels_panel_hac(ols):
    """Segments (tests, or test x channel) are independent records: statsmodels' panel HAC."""
    X, _y, res = ols
    bounds = [(0, 1000), (1000, 1700), (1700, 3000)]
    slices = [slice(a, b) for a, b in bounds]
    for lag in (3, 58):
        ours = newey_west(X, res.resid, slices, lag)
        theirs = sw.cov_nw_panel(res, lag, bounds, use_correction=False)
        assert np.allclose(ours, theirs, rtol=1e-9, atol=0.0), lag


def test_bandwidth_rule_on_an_ar1_series():
    """L is twice the first lag where the autocorrelation falls below 0.05: for an AR(1) of
    coefficient phi, rho(l) = phi^l, so L = 2 ceil(ln 0.05 / ln phi), up to sampling error."""
    rng = np.random.default_rng(11)
    for phi in (0.5, 0.9, 0.97):
        first = math.ceil(math.log(hac.CROSSING_RHO) / math.log(phi))
        lags = [hac.residual_lag(ar1(rng, 20000, phi), [slice(0, 20000)])[0] for _ in range(5)]
        assert abs(np.median(lags) - 2 * max(first, 1)) <= max(2, 0.25 * 2 * first), (phi, first, lags)
    # the cap, and the pooled autocorrelation of several segments
    x = ar1(rng, 6000, 0.99)
    assert hac.residual_lag(x, [slice(0, 6000)], max_lag=50)[0] == 50
    lag3, _ = hac.residual_lag(x, [slice(0, 2000), slice(2000, 4000), slice(4000, 6000)])
    assert 0 < lag3 <= hac.MAX_LAG_SAMPLES


def test_bandwidth_follows_a_slow_misfit_under_white_noise():
    """A residual that is half white noise and half a slow misfit (AR(1), correlation time 200
    samples), the case of an output-error fit: the rule's bandwidth follows the slow part, so
    the HAC variance of the sum is within a factor of two of the truth, where a bandwidth
    from the lag-1 autocorrelation (an AR(1) plug-in) would be tens of times too short."""
    rng = np.random.default_rng(5)
    n, phi = 6000, 0.995
    sums, est, lags = [], [], []
    for _ in range(60):
        r = ar1(rng, n, phi) + rng.normal(size=n)
        lag, _tau = hac.residual_lag(r, [slice(0, n)])
        lags.append(lag)
        sums.append(r.sum())
        est.append(hac.hac_cov_fast((r - r.mean())[:, None], [slice(0, n)], lag)[0, 0])
    true_var = float(np.mean(np.square(sums)))
    assert np.median(lags) > 300  # the lag-1 autocorrelation is ~0.5: an AR(1) plug-in gives ~20
    assert 0.5 < np.mean(est) / true_var < 1.2


def test_identify_score_covariance_is_the_same_estimator():
    """The fit's per-test meat (identify._score_hac) is hac_cov_fast at the rule's bandwidth of the
    scores' leading direction: statsmodels' inner sum at that bandwidth."""
    rng = np.random.default_rng(2)
    n = 1500
    common = ar1(rng, n, 0.95)
    scores = np.column_stack([common + 0.3 * rng.normal(size=n), -0.5 * common + 0.2 * rng.normal(size=n),
                              rng.normal(size=n)])
    meat, bw = _score_hac(scores)
    assert 2 <= bw <= n // 4
    assert np.allclose(meat, sw.S_hac_simple(scores, nlags=bw), rtol=1e-9, atol=1e-9)
