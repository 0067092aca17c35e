"""A gap in a record's time base (a DAQ dropout) must not set the internal step of the whole run."""

import numpy as np

from mr_strut_model import strut
from mr_strut_model.excitation import paper_campaign
from mr_strut_model.gaps import fill_gaps
from mr_strut_model.params import load_parameter_set
from mr_strut_model.strut import StrutModel


def _gapped(drop=slice(5000, 5500)):
    r = [r for r in paper_campaign() if r.name == "quasi_steady_v0.1_i1"][0]
    keep = np.ones(r.n, bool)
    keep[drop] = False  # 50 ms lost at 10 kHz
    return r.time_s[keep], r.displacement_m[keep], r.velocity_m_s[keep], r.current_a[keep]


def test_inserted_points_lie_on_the_kernels_interpolant():
    """A cubic x(t) with its exact derivative is reproduced exactly (a cubic is its own Hermite
    interpolant), the current linearly, and the original samples are kept as they were."""
    t = np.concatenate([np.arange(10) * 1e-4, 0.05 + np.arange(10) * 1e-4])
    x = 0.01 + 0.3 * t - 2.0 * t ** 2 + 40.0 * t ** 3
    v = 0.3 - 4.0 * t + 120.0 * t ** 2
    cur = 0.5 + 10.0 * t
    tf, xf, vf, cf, keep = fill_gaps(t, x, v, cur)
    assert np.all(np.diff(tf) > 0) and np.max(np.diff(tf)) <= 1e-4 * (1 + 1e-9)
    assert tf.size == 20 + 490  # 0.0009 -> 0.05 s: 491 intervals of 0.1 ms
    for a, b in ((tf, t), (xf, x), (vf, v), (cf, cur)):
        np.testing.assert_array_equal(a[keep], b)
    np.testing.assert_allclose(xf, 0.01 + 0.3 * tf - 2.0 * tf ** 2 + 40.0 * tf ** 3, rtol=0, atol=1e-15)
    np.testing.assert_allclose(vf, 0.3 - 4.0 * tf + 120.0 * tf ** 2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cf, 0.5 + 10.0 * tf, rtol=0, atol=1e-13)
    assert fill_gaps(t[:10], x[:10], v[:10], cur[:10]) is None  # no gap: nothing to do


def test_a_gapped_record_keeps_the_normal_step_and_the_prediction(monkeypatch):
    model = StrutModel(load_parameter_set("identified"))
    t, x, v, cur = _gapped()
    seen = []
    run = model._run

    def spy(p, tt, *rest):
        seen.append((tt.size, rest[3]))  # (samples integrated, internal steps per sample)
        return run(p, tt, *rest)

    monkeypatch.setattr(model, "_run", spy)
    filled = model.simulate(t, x, v, cur)
    assert seen[-1][1] == 4 and seen[-1][0] == t.size + 500, seen  # 25 us steps, 500 points in the gap
    # the old way, one step count for every interval (2004 per sample here), as the reference
    monkeypatch.setattr(strut, "fill_gaps", lambda *a, **k: None)
    ref = model.simulate(t, x, v, cur)
    assert seen[-1][1] == 2004
    for ch in ("p_fluid", "p_gas", "force"):
        a, b = filled.channel(ch), ref.channel(ch)
        assert a.shape == t.shape
        assert np.linalg.norm(a - b) / np.linalg.norm(b - b.mean()) < 1e-5, ch


def test_velocity_and_denoiser_do_not_reach_across_a_gap():
    """The uniform-sampling filters run on each stretch between gaps: across a 40 ms dropout of a
    0.1 m/s stroke a Savitzky-Golay derivative took the 4 mm jump for one sample's (40 m/s)."""
    from mr_strut_model.dataset import estimate_velocity
    from mr_strut_model.displacement import denoise

    t = np.arange(2000) * 1e-4
    keep = (t < 0.08) | (t >= 0.12)
    t, x = t[keep], 0.01 + 0.1 * t[keep]
    rng = np.random.default_rng(3)
    np.testing.assert_allclose(estimate_velocity(t, x), 0.1, rtol=1e-9)
    d = denoise(t, x + rng.normal(0.0, 5e-6, x.size))
    assert np.max(np.abs(d.velocity_m_s - 0.1)) < 0.02, np.max(np.abs(d.velocity_m_s - 0.1))
    assert np.max(np.abs(d.displacement_m - x)) < 1e-5
