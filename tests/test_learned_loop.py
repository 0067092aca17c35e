"""The learned physics in the loop: the controller inverts the model the workbench identified,
effects included (mr_strut_controller.model_inverse), not a baseline copy of the valve law.

On a twin whose truth hides a minor loss (K = 2.5), the loop with the diagnosed model (baseline
+ minor_loss) against the loop with the baseline: the pressure-drop tracking error, and the
drop's efficiency and peak force.  Both comparisons fail if the effect stops reaching the loop.
"""

from __future__ import annotations

import math

import pytest

from mr_strut_controller.control_law import ControllerConfig, Reference
from mr_strut_controller.drop_sweep import Strategy, run_drop
from mr_strut_controller.loop_sim import constant_velocity_profile, run_loop
from mr_strut_controller.model_inverse import ModelValveInverse, valve_inverse_for
from mr_strut_controller.valve_inverse import ValveInverse
from mr_strut_model.drop.gear import lab_gear
from mr_strut_model.drop.merit import merit
from mr_strut_model.params import load_parameter_set
from mr_strut_model.strut import StrutModel

K_HIDDEN = 2.5


@pytest.fixture(scope="module")
def base():
    return load_parameter_set("identified")


@pytest.fixture(scope="module")
def truth():
    return load_parameter_set("identified", ("minor_loss",), {"k_minor": K_HIDDEN})


def test_the_inverse_follows_the_parameter_sets_effects(base, truth):
    assert type(valve_inverse_for(base)) is ValveInverse
    assert type(valve_inverse_for(load_parameter_set("identified", ("cavitation",)))) is ValveInverse
    inv = valve_inverse_for(truth)
    assert isinstance(inv, ModelValveInverse) and inv.closed_form
    plain = ValveInverse.from_params(base)
    q, tau = 3.3e-4, 2.0e4
    area = base["b_m"] * base["h_m"]
    minor = K_HIDDEN * base["rho0_kg_m3"] * q * q / (2.0 * area * area)  # the effect's Eq M1
    assert inv.dp_of_q_pa(q, tau) - plain.dp_of_q_pa(q, tau) == pytest.approx(minor, rel=1e-9)
    dp = 1.3e6
    t_model, flag = inv.tau_for_dp(dp, q)
    assert flag == 0 and inv.dp_of_q_pa(q, t_model) == pytest.approx(dp, rel=1e-9)
    assert t_model < plain.tau_for_dp(dp, q)[0]  # the loss takes part of the drop: less field needed


def test_the_general_root_finder_agrees_with_the_closed_form(truth):
    """The bracketed inverse (for active-section or parallel-path effects) on the kernel's own
    forward map gives the closed form's answers where both apply."""
    closed = ModelValveInverse.from_params(truth)
    general = ModelValveInverse.from_params(truth)
    object.__setattr__(general, "closed_form", False)
    for q in (2e-5, 3.3e-4, 8e-4):
        for dp in (0.6e6, 1.3e6, 2.5e6):
            a, fa = closed.tau_for_dp(dp, q)
            b, fb = general.tau_for_dp(dp, q)
            assert fa == fb and (fa != 0 or b == pytest.approx(a, rel=1e-6)), (q, dp)
        assert general.dp_of_q_pa(q, 3e4) == pytest.approx(closed.dp_of_q_pa(q, 3e4), rel=1e-7)
    assert general.current_for_tau_a(4e4) == pytest.approx(ValveInverse.from_params(truth).current_for_tau_a(4e4),
                                                           rel=1e-7)


def test_the_diagnosed_model_tracks_better_on_the_twin(base, truth):
    """dp tracking (20 Hz sine about 1.3 MPa) at 0.3 m/s, where the hidden loss is about a sixth
    of the drop: the feed-forward on the diagnosed model leaves the PI less to do."""
    t, x, xd = constant_velocity_profile(0.3, 0.005, 0.045)
    cfg = ControllerConfig(mode="dp_tracking", dp_reference=Reference("sine", 1.3e6, 0.3e6, 20.0, 0.0))
    end = 0.06 + 0.045 / 0.3 - 0.01  # the constant-velocity part, after the ramp's transient
    rms = {name: run_loop(truth, cfg, t, x, xd, noise_pa=5e3, seed=3, controller_params=ps).rms_error_pa(0.1, end)
           for name, ps in (("baseline", base), ("diagnosed", truth))}
    print(f"tracking RMS on the twin: baseline {rms['baseline']:.0f} Pa, diagnosed {rms['diagnosed']:.0f} Pa")
    assert rms["diagnosed"] < 0.85 * rms["baseline"]
    assert math.isfinite(rms["baseline"])


def test_the_diagnosed_model_absorbs_the_drop_better(base, truth):
    gear = lab_gear(100.0, 1.0)
    twin = StrutModel(truth)
    s = Strategy("absorber", lag_s=1.8e-3, compensate=True)
    m_base = merit(run_drop(twin, gear, s, controller_model=StrutModel(base)))
    m_diag = merit(run_drop(twin, gear, s, controller_model=twin))
    print(f"drop on the twin: baseline eta {m_base.efficiency:.3f} F {m_base.peak_force_n:.0f} N, "
          f"diagnosed eta {m_diag.efficiency:.3f} F {m_diag.peak_force_n:.0f} N")
    assert m_diag.efficiency >= m_base.efficiency + 0.05
    assert m_diag.peak_force_n < m_base.peak_force_n
    assert not m_diag.bottomed
