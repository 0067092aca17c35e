"""The model's displacement input (mr_strut_model.inputs): one filter, live and offline."""

from __future__ import annotations

import numpy as np
import pytest

from mr_strut_model import excitation
from mr_strut_model.inputs import WINDOW_S, CentredFusion, fuse

SIGMA_M = 5e-6  # LVDT noise


def _noisy(seed: int = 3):
    run = excitation.constant_velocity(0.1, 1.0, stroke_m=0.04)
    return run, run.displacement_m + SIGMA_M * np.random.default_rng(seed).standard_normal(run.n)


@pytest.mark.parametrize("chunk", ["random", 10, 1])
def test_streaming_in_any_chunks_equals_the_whole_record_bit_for_bit(chunk):
    run, x = _noisy()
    whole = fuse(run.time_s, x, run.velocity_m_s)
    assert whole.shape == x.shape
    rng = np.random.default_rng(3)
    if chunk == "random":
        cuts = list(np.sort(rng.choice(np.arange(1, run.n), 60, replace=False)))
    else:
        cuts = list(range(chunk, run.n, chunk))
    f = CentredFusion()
    parts = []
    for a, b in zip([0, *cuts], [*cuts, run.n], strict=True):
        parts.append(f.push(run.time_s[a:b], x[a:b], run.velocity_m_s[a:b]))
        # what is owed is exactly the look-ahead (the whole first window before the first output)
        assert sum(p.size for p in parts) + f.delay_samples == b
    parts.append(f.finish())
    assert np.array_equal(np.concatenate(parts), whole)
    # finish() started a new record: the same data again gives the same result
    again = np.concatenate([f.push(run.time_s, x, run.velocity_m_s), f.finish()])
    assert np.array_equal(again, whole)


def test_look_ahead_is_half_the_window():
    run, x = _noisy()
    f = CentredFusion()
    k = int(round(WINDOW_S * 1e4))
    assert f.push(run.time_s[:k - 1], x[:k - 1], run.velocity_m_s[:k - 1]).size == 0
    assert f.push(run.time_s[k - 1:k], x[k - 1:k], run.velocity_m_s[k - 1:k]).size == k // 2 + 1
    assert f.delay_samples == k - 1 - k // 2  # 25 ms at 10 kHz


def test_lvdt_noise_is_removed_and_clean_inputs_pass_through():
    run, x = _noisy()
    clean = fuse(run.time_s, run.displacement_m, run.velocity_m_s)
    # consistent noise-free inputs: x back to within the trapezoid rule's error
    assert np.max(np.abs(clean - run.displacement_m)) < 1e-8
    err = fuse(run.time_s, x, run.velocity_m_s) - run.displacement_m
    k = int(round(WINDOW_S * 1e4))
    # a k-sample mean of white noise: sigma / sqrt(k); at the ends the padding holds one mean
    assert np.std(err) == pytest.approx(SIGMA_M / np.sqrt(k), rel=0.3)
    assert np.max(np.abs(err)) < 5 * SIGMA_M / np.sqrt(k)
    # sample-to-sample steps (what the kernel would read as velocity) 100x below the raw noise's
    assert np.std(np.diff(err)) < 0.01 * np.std(np.diff(x - run.displacement_m))


def test_a_velocity_bias_does_not_accumulate():
    run = excitation.constant_velocity(0.1, 1.0, stroke_m=0.04)
    bias = 1e-3  # m/s: the integral alone would drift 1 mm per second
    err = fuse(run.time_s, run.displacement_m, run.velocity_m_s + bias) - run.displacement_m
    # a centred mean follows a ramp of d = -bias t (an even window: half a sample off centre,
    # a constant bias * dt / 2); only the padded ends lag
    inner = slice(int(WINDOW_S * 1e4), run.n - int(WINDOW_S * 1e4))
    assert np.ptp(err[inner]) < 1e-12 and np.max(np.abs(err[inner])) <= bias * 1e-4 / 2 * 1.001
    assert np.max(np.abs(err)) < bias * WINDOW_S


def test_short_records_and_bad_settings():
    run, x = _noisy()
    assert np.array_equal(fuse(run.time_s[:100], x[:100], run.velocity_m_s[:100]), x[:100])  # < one window
    assert np.array_equal(fuse(run.time_s[:1], x[:1], run.velocity_m_s[:1]), x[:1])
    with pytest.raises(ValueError, match="window"):
        CentredFusion(0.0)
    with pytest.raises(ValueError, match="time does not increase"):
        fuse(np.zeros(20), x[:20], x[:20])
