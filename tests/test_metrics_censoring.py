"""Saturated transducer samples are censored in the fit metrics (workbench.metrics.residual)."""

from __future__ import annotations

import numpy as np
import pytest

from mr_strut_model.workbench.metrics import censored_nrmse, nrmse, residual


def _floored(seed: int = 0):
    t = np.linspace(0.0, 1.0, 2000)
    truth = 1e6 * np.sin(2 * np.pi * 3 * t)               # goes below the transducer's 0 Pa floor
    y = np.maximum(truth + 2e3 * np.random.default_rng(seed).standard_normal(t.size), 0.0)
    return truth, y


def test_a_model_beyond_the_floor_agrees_and_one_short_of_it_is_off():
    truth, y = _floored()
    e = residual(y, truth)
    at_floor = y == 0.0
    assert at_floor.sum() > 900
    assert np.all(e[at_floor] == 0.0)                       # the model below 0 Pa where the sensor reads 0
    assert np.array_equal(e[~at_floor], (y - truth)[~at_floor])
    # the plain NRMSE counts the sub-atmospheric prediction as error; the censored one does not
    assert nrmse(y, truth) > 0.5
    assert censored_nrmse(y, truth) < 0.01
    # a model that stays above the floor where the reading sits on it is wrong by that distance
    high = truth.copy()
    high[at_floor] = 5e4
    assert np.allclose(residual(y, high)[at_floor], -5e4)
    assert censored_nrmse(y, high) > 0.05


def test_upper_limit_censored_too_and_unclipped_signals_untouched():
    truth, _ = _floored()
    y = np.minimum(truth, 0.8e6)
    e = residual(y, truth)
    assert np.all(e[y == 0.8e6] == 0.0)
    noisy = truth + np.random.default_rng(1).standard_normal(truth.size)
    assert np.array_equal(residual(noisy, truth), noisy - truth)
    assert censored_nrmse(noisy, truth) == pytest.approx(nrmse(noisy, truth))
