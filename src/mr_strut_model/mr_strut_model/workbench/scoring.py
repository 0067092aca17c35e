"""Campaign NRMSE and fit %: the one definition that ``validate``, ``diagnose``, ``report`` and
``demo`` all print (docs/statistics.md, "NRMSE and fit %").

A campaign's NRMSE on a channel is **pooled**: one ||y - yhat|| / ||y - mean(y)|| over every
evaluated sample of every test that measured the channel, where

* the samples are the campaign's evaluation samples (``sensitivity.Campaign``: each test
  decimated to about ``sensitivity.CAMPAIGN_EVAL_RATE_HZ``), the ones the diagnosis fits and tests on;
* samples at which the transducer sat at the end of its range (``Campaign.valid``) are left out:
  such a reading says only "at or beyond the limit";
* the model's prediction of each test is ``sensitivity.simulate`` (the test's own inputs, the
  stationary tests with the holds' gas exponent).

Pooling weighs a test by its length, as the fit's cost does: the number is the campaign-level
face of the very quantity the fit minimises.  Per-test figures (``metrics.run_metrics``) stay
per test, at the test's full rate.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

from ..dataset import CHANNELS


def campaign_nrmse(y: np.ndarray, yhat: np.ndarray, camp: object,
                   runs: Iterable[str] | None = None) -> dict[str, float | None]:
    """Pooled NRMSE per channel (None where the channel is absent or has no spread).

    ``y`` and ``yhat`` are stacked like ``camp.y`` (each channel divided by its noise sigma: the
    ratio is the same in SI units); ``runs`` limits the pool to those tests (e.g. held-out ones).
    """
    names = set(runs) if runs is not None else None
    valid = getattr(camp, "valid", None)
    out: dict[str, float | None] = {c: None for c in CHANNELS}
    for c in camp.channels:  # type: ignore[attr-defined]
        m = camp.channel_mask(c, names)  # type: ignore[attr-defined]
        if valid is not None:
            m = m & valid
        if not m.any():
            continue
        yy = y[m]
        den = float(np.linalg.norm(yy - yy.mean()))
        out[c] = float(np.linalg.norm(yy - yhat[m]) / den) if den > 0 and math.isfinite(den) else None
    return out


def fit_percent(nrmse: Mapping[str, float | None]) -> dict[str, float | None]:
    """MATLAB ``compare`` fit, 100 (1 - NRMSE) [%], per channel."""
    return {c: (None if v is None else 100.0 * (1.0 - float(v))) for c, v in nrmse.items()}


def campaign_errors(camp: object, preds: Mapping[str, object]) -> dict[str, dict[str, float | None]]:
    """{"nrmse": ..., "fit_percent": ...} per measured channel of the campaign for predictions
    {test name: Prediction} (every test of ``camp`` must be predicted)."""
    nr = campaign_nrmse(camp.y, camp.stack(preds), camp)  # type: ignore[attr-defined]
    nr = {c: v for c, v in nr.items() if c in camp.channels}  # type: ignore[attr-defined]
    return {"nrmse": nr, "fit_percent": fit_percent(nr)}


__all__ = ["campaign_nrmse", "fit_percent", "campaign_errors"]
