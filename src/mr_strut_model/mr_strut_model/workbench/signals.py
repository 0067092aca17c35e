"""Properties of one sampled signal that the fits, the metrics and the diagnosis share: its white-noise
level and the samples where its transducer sat at the end of its range (docs/statistics.md, "Noise
level and censoring").

A leaf module (numpy only), so that ``metrics``, ``sensitivity`` and ``segment`` can all use it without
importing one another.
"""

from __future__ import annotations

import math

import numpy as np


def noise_sigma(y: np.ndarray) -> float:
    """Robust white-noise level of a sampled signal [its unit]: MAD of the second difference.

    For a signal smooth on the sample scale the second difference is noise only, with variance
    6 sigma^2; the median makes steps and edges irrelevant.
    """
    d2 = np.diff(np.asarray(y, float), 2)
    if d2.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def clipped(y: np.ndarray, run_length: int = 5) -> np.ndarray:
    """Samples where a transducer sat at the end of its range: runs of >= run_length samples equal
    to the signal's minimum or maximum (a noisy signal never repeats a value; a clipped one does).
    They carry no information about the model and are left out of every fit and statistic."""
    y = np.asarray(y, float)
    out = np.zeros(y.size, bool)
    for v in (float(np.min(y)), float(np.max(y))) if y.size else ():
        at = y == v
        if at.sum() < run_length:
            continue
        edges = np.diff(np.concatenate([[0], at.astype(np.int8), [0]]))
        for a, b in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):
            if b - a >= run_length:
                out[a:b] = True
    return out
