"""The drop model (mr_strut_model.drop): the two masses and the strut integrated together.

Analytic checks with the strut replaced by a known spring-damper (energy to 1e-6 of the impact
energy, the trajectory against the linear system's matrix exponential), then the project's
strut: its energy balance, bottoming, the lag-free bound and the figures of merit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from mr_strut_model.drop.gear import GearConfig, lab_gear
from mr_strut_model.drop.merit import merit
from mr_strut_model.drop.simulate import DropSettings, constant_current, simulate_drop
from mr_strut_model.drop.struts import ModelStrut, SpringDamper
from mr_strut_model.params import ConfigError, load_parameter_set
from mr_strut_model.strut import StrutModel

# a gear on a linear tyre and a known strut, no lift (both masses fall alike until the tyre
# pushes, so the strut never tops out): the tyre never leaves the ground and the strut
# stays within its stroke over the first 40 ms (checked below), so the system is linear there
LINEAR = GearConfig(upper_mass_kg=100.0, lower_mass_kg=10.0, sink_speed_m_s=1.0,
                    tyre_k_n_m_pow=2.0e5, tyre_exponent=1.0, tyre_c_n_s_m=80.0, lift_factor=0.0)
SHORT = DropSettings(max_duration_s=0.04, after_peak_s=1.0)


@pytest.fixture(scope="module")
def model() -> StrutModel:
    return StrutModel(load_parameter_set("identified"))


def linear_solution(gear: GearConfig, k: float, c: float, t: np.ndarray) -> np.ndarray:
    """z1, w1, z2, w2 at times t of Eqs G1-G2 with F_strut = k x + c x', F_tyre = k_t z2 + c_t z2'
    (an affine system: the matrix exponential of the augmented matrix)."""
    m1, m2, g = gear.upper_mass_kg, gear.lower_mass_kg, gear.gravity_m_s2
    kt, ct = gear.tyre_k_n_m_pow, gear.tyre_c_n_s_m
    lift = gear.lift_factor * gear.total_mass_kg * g
    a = np.zeros((5, 5))
    a[0, 1] = 1.0
    a[1, 0], a[1, 1], a[1, 2], a[1, 3], a[1, 4] = -k / m1, -c / m1, k / m1, c / m1, g - lift / m1
    a[2, 3] = 1.0
    a[3, 0], a[3, 1] = k / m2, c / m2
    a[3, 2], a[3, 3], a[3, 4] = -(k + kt) / m2, -(c + ct) / m2, g
    s0 = np.array([0.0, gear.sink_speed_m_s, 0.0, gear.sink_speed_m_s, 1.0])
    return np.array([expm(a * ti) @ s0 for ti in t])[:, :4]


def test_spring_damper_follows_the_linear_solution():
    k, c = 6.0e4, 900.0
    run = simulate_drop(SpringDamper(k, c), LINEAR, constant_current(0.0), SHORT)
    assert run.stroke_m.min() >= 0.0 and run.lower_z_m.min() >= 0.0 and run.stroke_m.max() < 0.06
    exact = linear_solution(LINEAR, k, c, run.time_s)
    got = np.column_stack([run.upper_z_m, run.upper_v_m_s, run.lower_z_m, run.lower_v_m_s])
    scale = np.max(np.abs(exact), axis=0)
    assert np.max(np.abs(got - exact) / scale) < 1e-8
    assert np.max(np.abs(run.energy_residual_j)) < 1e-6 * LINEAR.impact_energy_j


def test_energy_closes_analytically_with_an_undamped_spring():
    """No damping anywhere: every energy is a closed form of the state, no integral in it."""
    gear = LINEAR.at(tyre_c_n_s_m=0.0, tyre_exponent=1.4, tyre_k_n_m_pow=1.5e6)
    k = 6.0e4
    strut = SpringDamper(k, 0.0)
    run = simulate_drop(strut, gear, constant_current(0.0), SHORT)
    assert run.stroke_m.min() >= 0.0 and run.lower_z_m.min() >= 0.0
    tyre = np.array([gear.tyre_spring_energy_j(d) for d in run.lower_z_m])
    energy = run.kinetic_energy_j + 0.5 * k * run.stroke_m ** 2 + tyre - run.gravity_work_j
    assert np.max(np.abs(energy - gear.impact_energy_j)) < 1e-6 * gear.impact_energy_j
    # the integrated works agree with the closed forms too
    assert np.max(np.abs(run.strut_work_j - 0.5 * k * run.stroke_m ** 2)) < 1e-6 * gear.impact_energy_j
    assert np.max(np.abs(run.tyre_work_j - tyre)) < 1e-6 * gear.impact_energy_j


def test_the_merit_of_a_linear_spring_is_one_half():
    """A pure spring's force-stroke loop is a triangle: efficiency 1/2 (peak force k x_max)."""
    run = simulate_drop(SpringDamper(6.0e4, 0.0), LINEAR.at(tyre_c_n_s_m=0.0), constant_current(0.0),
                        DropSettings(record_period_s=2.5e-5))
    m = merit(run)
    assert m.efficiency == pytest.approx(0.5, abs=1e-4)
    assert m.peak_force_n == pytest.approx(6.0e4 * m.stroke_used_m, rel=1e-9)
    assert not m.bottomed


def test_the_strut_models_energy_balance_closes(model):
    """Strut work plus the kinetic, tyre and stop energies less gravity's work: the impact energy."""
    gear = lab_gear(100.0, 0.8)
    merits = {}
    for current in (0.0, 2.39):
        run = simulate_drop(ModelStrut(model), gear, constant_current(current))
        m = merits[current] = merit(run)
        assert m.energy_residual_rel < 1e-6, current
        assert 0.0 < m.stroke_used_m < 0.06 and not m.bottomed
        # the strut took most of the energy: the rest sits in the tyre and the masses' motion
        assert run.strut_work_j[np.argmax(run.stroke_m)] > 0.5 * (gear.impact_energy_j + run.gravity_work_j.max())
    # more current: a stiffer strut, less stroke, more force
    soft, hard = merits[0.0], merits[2.39]
    assert hard.stroke_used_m < 0.6 * soft.stroke_used_m and hard.peak_force_n > soft.peak_force_n


def test_a_drop_beyond_the_strut_bottoms(model):
    m = merit(simulate_drop(ModelStrut(model), lab_gear(200.0, 1.4), constant_current(0.0)))
    assert m.bottomed and m.stroke_used_m >= 0.06
    assert m.peak_force_n > 2.0 * merit(simulate_drop(ModelStrut(model), lab_gear(200.0, 1.4),
                                                      constant_current(0.5))).peak_force_n


def test_lag_free_strut_takes_the_steady_yield_stress_at_once(model):
    """lag_s = 0: the yield stress is tau_ss(I) from the sample the current reaches the coil."""
    ps = model.params
    law = lambda s: 0.0 if s.time_s < 0.01 else 1.0  # noqa: E731
    settings = DropSettings(delay_s=0.0)
    free = simulate_drop(ModelStrut(model, lag_s=0.0), lab_gear(100.0, 0.8), law, settings)
    lagged = simulate_drop(ModelStrut(model), lab_gear(100.0, 0.8), law, settings)
    on = free.time_s >= 0.01
    assert np.allclose(free.tau_y_pa[on], ps.tau_ss_pa(1.0), rtol=1e-12)
    i = np.searchsorted(lagged.time_s, 0.01 + ps["tau_m_s"])  # one time constant later: 1 - 1/e of the way
    assert lagged.tau_y_pa[i] == pytest.approx((1.0 - math.exp(-1.0)) * ps.tau_ss_pa(1.0), rel=2e-2)


def test_bad_gear_is_one_clear_error(model):
    with pytest.raises(ConfigError, match="upper_mass_kg"):
        lab_gear(-1.0, 0.8)
    with pytest.raises(ConfigError, match="sink_speed_m_s"):
        lab_gear(100.0, math.nan)
