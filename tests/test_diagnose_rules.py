"""The decision rules of ``diagnose``, each on its own, without a campaign.

The full-campaign cases that made these rules necessary (bench/bench_stranger.py: a null
campaign naming herschel_bulkley at p 5e-209 for a 1.5 % fall of the error; a hidden gas heat
transfer whose score test sat at the level while the held-out error fell by z 6.6; a leak the
baseline had mimicked with tau_m at its lower bound) take minutes each; here each rule is pinned
so that a change to it fails in seconds.
"""

from __future__ import annotations

import pytest

from mr_strut_model.params import all_declarations, load_parameter_set
from mr_strut_model.workbench import diagnose as D

LEVEL = D.ALPHA / 9


def test_systematic_share_measures_the_residual_above_the_noise_floor():
    n = 1000
    # the model leaves 3n of weighted squared residual: 2n above the floor of n
    assert D.systematic_share(3.0 * n, 2.0 * n, n) == pytest.approx(0.5)
    assert D.systematic_share(3.0 * n, 1.0 * n, n) == pytest.approx(1.0)
    assert D.systematic_share(3.0 * n, 3.1 * n, n) < 0.0
    # nothing above the noise: nothing to explain, the share is 0 (never a division by ~0)
    assert D.systematic_share(float(n), 0.9 * n, n) == 0.0


def test_strong_but_small_improvement_is_not_named():
    # the full-campaign null: overwhelming by p and BIC, held-out fine, but a sliver of the misfit
    sig, rival = D.judge(1e-209, LEVEL, True, -1262.0, True, share=0.03)
    assert (sig, rival) == (False, False)
    sig, _ = D.judge(1e-209, LEVEL, True, -1262.0, True, share=D.MIN_SHARE)
    assert sig


@pytest.mark.parametrize("p_value,held_presence,named", [
    (LEVEL / 10, False, True),    # the score test shows presence
    (LEVEL * 10, True, True),     # the held-out improvement shows it at the same level
    (LEVEL * 10, False, False),   # neither: at most a rival
])
def test_presence_by_score_or_by_held_out_improvement(p_value, held_presence, named):
    sig, rival = D.judge(p_value, LEVEL, held_presence, -50.0, True, share=0.8)
    assert sig is named
    assert rival is (not named)


def test_bic_margin_and_held_out_rule_are_each_required():
    assert D.judge(1e-30, LEVEL, True, -D.BIC_MARGIN + 0.1, True, 0.9) == (False, False)
    assert D.judge(1e-30, LEVEL, True, -D.BIC_MARGIN - 0.1, True, 0.9) == (True, False)
    assert D.judge(1e-30, LEVEL, True, -500.0, False, 0.9) == (False, False)


def test_parameter_at_a_bound_is_released_to_its_start_value():
    start = load_parameter_set("identified")
    free = ("mu_pa_s", "tau_y_1a_pa", "tau_m_s")
    ps = start.copy()
    ps.values["mu_pa_s"] = 0.9 * start.values["mu_pa_s"]  # inside its bounds: kept
    assert D.released_at_bounds(ps, start, free) is None
    lo = all_declarations(ps.effects)["tau_m_s"].lower
    ps.values["tau_m_s"] = lo  # a leak mimicked by a lag at its lower bound
    out = D.released_at_bounds(ps, start, free)
    assert out is not None and out is not ps
    assert out.values["tau_m_s"] == start.values["tau_m_s"]
    assert out.values["mu_pa_s"] == ps.values["mu_pa_s"]
    assert ps.values["tau_m_s"] == lo  # the fitted set itself is untouched
    # a bound of a parameter that is not free is not the fit's doing: left alone
    assert D.released_at_bounds(ps, start, ("mu_pa_s",)) is None
