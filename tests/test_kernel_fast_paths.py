"""The kernel's speed paths are exact: warm-started valve cubic, gas-volume Newton on series
about cached points, output evaluation reused as the next RK4 stage (bench/bench_model.py)."""

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from mr_strut_model import effects as effects_pkg
from mr_strut_model import kernel as kernel_mod
from mr_strut_model import layout, valve
from mr_strut_model.effects import get_effect
from mr_strut_model.kernel import generate_source
from mr_strut_model.params import ConfigError, load_parameter_set
from mr_strut_model.strut import Simulator, StrutModel

PS = load_parameter_set("identified")
V = PS.values
FS = 10_000.0
CORE = Path(kernel_mod.__file__).with_name("kernel_core.py")


def _sinusoid(duration_s: float = 0.6, amp_m: float = 0.02, f_hz: float = 2.0, cur_a: float = 1.0):
    t = np.arange(0.0, duration_s, 1 / FS)
    w = 2 * math.pi * f_hz
    x = 0.03 - amp_m * np.cos(w * t)
    xd = amp_m * w * np.sin(w * t)
    return t, x, xd, np.full_like(t, cur_a)


def test_warm_started_valve_equals_closed_form():
    """Any warm start (good, poor, zero, out of range) gives the closed form's flow to 1e-12."""
    args = (V["mu_pa_s"], V["la_m"], V["li_m"], V["b_m"], V["h_m"])
    for tau in (5e3, 43e3, 65e3):
        dpy = valve.yield_dp(tau, V["la_m"], V["h_m"])
        for dp in dpy * np.array([1.000001, 1.01, 1.5, 3.0, 20.0]):
            for sign in (1.0, -1.0):
                q_ref = valve.q_of_dp(sign * dp, tau, *args)
                _, w_true = valve.q_w_of_dp(sign * dp, tau, *args, 0.0)
                for w0 in (0.0, w_true * (1 + 1e-6), w_true * 1.3, w_true * 0.2, -1.0, 1e12):
                    q, w = valve.q_w_of_dp(sign * dp, tau, *args, w0)
                    assert q == pytest.approx(q_ref, rel=1e-12, abs=0.0), (tau, dp, w0)
                    assert w == pytest.approx(w_true, rel=1e-12)


def test_gas_law_and_chamber_volumes_hold_to_round_off():
    """Every sample: P1 va^n = C (Eq 2) and rho(P1) v1 + rho(P2) v2 = total mass, to 1e-12,
    though P1 and 1/rho come from series about cached points (pow/exp in < 1 % of evaluations)."""
    t, x, xd, cur = _sinusoid()
    pr = StrutModel(PS).simulate(t, x, xd, cur)
    patm, beta, rho0, n = V["p_atm_pa"], V["beta_pa"], V["rho0_kg_m3"], V["m_poly"]
    p1 = pr.p_gas_pa + patm
    p2 = pr.p_fluid_pa + patm
    c = PS.pa0_abs_pa() * V["va0_m3"] ** n
    np.testing.assert_allclose(p1 * pr.va_m3 ** n, c, rtol=1e-12, atol=0)
    v1 = V["v10_m3"] + V["va0_m3"] + (V["a2i_m2"] - V["a1o_m2"]) * x - pr.va_m3
    v2 = V["v20_m3"] - V["a2i_m2"] * x
    mass = rho0 * np.exp((p1 - patm) / beta) * v1 + rho0 * np.exp((p2 - patm) / beta) * v2
    np.testing.assert_allclose(mass, pr.mass_kg, rtol=1e-12, atol=0)
    assert np.ptp(pr.p_gas_pa) > 1e5 and np.max(np.abs(pr.q_m3_s)) > 1e-5  # the test moves the strut


def test_series_gas_solve_follows_a_moving_gas_constant():
    """With heat exchange C = P1 va^n is a state; the series solve rescales P1 at the kept root by
    C / C_last.  ln(P1 va^n) from the outputs must follow (G2), d ln C/dt = (Pa0 va0/(P1 va) - 1)/tau,
    integrated by the trapezoid rule (error ~1e-9 here), where a stale C would lag by ~1e-4."""
    ps = load_parameter_set("identified", effects=["gas_heat_transfer"])
    ps.set("tau_th_s", 0.05)
    t, x, xd, cur = _sinusoid(0.6, f_hz=3.0)
    pr = StrutModel(ps).simulate(t, x, xd, cur)
    n = ps["m_poly"]
    p1 = pr.p_gas_pa + ps["p_atm_pa"]
    ln_c = np.log(p1) + n * np.log(pr.va_m3)
    rate = (ps.pa0_abs_pa() * ps["va0_m3"] / (p1 * pr.va_m3) - 1.0) / 0.05
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    assert np.ptp(ln_c) > 1e-2  # the heat exchange really moves C
    np.testing.assert_allclose(ln_c - ln_c[0], integral, rtol=0, atol=2e-7)


def test_chunked_simulator_equals_one_simulate_call():
    """State and the kernel's caches carried over: chunks of 1..997 samples give the long run."""
    t, x, xd, cur = _sinusoid(0.4)
    model = StrutModel(PS)
    whole = model.simulate(t, x, xd, cur)
    sim = Simulator(model, float(x[0]), float(cur[0]), float(t[0]), float(xd[0]))
    parts, i = [], 1
    for n in (1, 2, 997, 50, 1000, 7):
        j = min(i + n, t.size)
        parts.append(sim.step(t[i:j], x[i:j], xd[i:j], cur[i:j]))
        i = j
    parts.append(sim.step(t[i:], x[i:], xd[i:], cur[i:]))
    for name in ("p_fluid_pa", "p_gas_pa", "force_n"):
        got = np.concatenate([getattr(p, name) for p in parts])
        ref = getattr(whole, name)[1:]
        assert np.max(np.abs(got - ref)) <= 1e-9 * np.max(np.abs(ref)), name


def test_repeated_sample_time_is_a_config_error():
    t, x, xd, cur = _sinusoid(0.01)
    t[5] = t[4]
    with pytest.raises(ConfigError, match="strictly increasing"):
        StrutModel(PS).simulate(t, x, xd, cur)
    sim = Simulator(StrutModel(PS), float(x[0]), float(cur[0]), float(t[0]), float(xd[0]))
    with pytest.raises(ConfigError, match="strictly increasing"):
        sim.step(t[:3], x[:3], xd[:3], cur[:3])  # t[0] is the simulator's last time already


# ---------------------------------------------------------------------------------------------
# how the kernel is built: kernel_core.py, its specialisation block replaced per effect set
# ---------------------------------------------------------------------------------------------

def _block(src: str) -> str:
    """The specialisation block of a kernel's source (kernel_core.py or a generated one)."""
    return src[src.index(kernel_mod._BEGIN):src.index(kernel_mod._END)]


def _switches(src: str) -> dict[str, object]:
    """The block's module constants (N_STATE, INERTIA, COMPLIANT, ...), evaluated."""
    ns = dict(vars(layout))
    found = {}
    for node in ast.parse(_block(src)).body:
        if isinstance(node, ast.Assign):
            ns[node.targets[0].id] = found[node.targets[0].id] = eval(
                compile(ast.Expression(node.value), "<block>", "eval"), ns)
    return found


def _slots(src: str) -> dict[str, str]:
    """The block's functions (hook slots) without docstrings: name -> ast dump (decorator included)."""
    out = {}
    for node in ast.parse(_block(src)).body:
        if isinstance(node, ast.FunctionDef):
            body = node.body[1:] if isinstance(node.body[0], ast.Expr) and len(node.body) > 1 else node.body
            out[node.name] = ast.dump(ast.FunctionDef(node.name, node.args, body, node.decorator_list, None, None))
    return out


def test_generated_kernel_is_the_core_with_its_block_replaced():
    """Outside the specialisation block a generated kernel is kernel_core.py verbatim; the block is
    small and the text deterministic; kernel_core's own block is exactly the baseline's (so that
    kernel_core.py, imported, is the baseline kernel)."""
    core = CORE.read_text()
    three = ("minor_loss", "gas_heat_transfer", "fluid_inertia")
    for effects in ((), ("minor_loss",), three):
        src = generate_source(effects, "mass")
        assert src == generate_source(effects, "mass")
        block = _block(src)
        head, tail = src.split(block)
        assert head.startswith("# generated by mr_strut_model.kernel")  # + three comment lines
        assert head.split("\n", 3)[3] == core[:core.index(kernel_mod._BEGIN)]
        assert tail == core[core.index(kernel_mod._END):]
        assert block.count("\n") < 150, effects
    assert _switches(core) == _switches(generate_source((), "mass"))
    assert _slots(core) == _slots(generate_source((), "mass"))
    assert _switches(generate_source((), "constant_density"))["CONSTANT_DENSITY"] is True


def test_baseline_kernel_has_none_of_the_hooks_switched_on():
    """Without the hooks every branch for them is switched off (numba prunes branches on module
    constants, so the hot path compiles as before the hooks existed: no private parameter copy,
    no compliance solve, no sensor) and the yield-stress slot is the baseline curve."""
    for effects in ((), ("minor_loss",)):
        src = generate_source(effects, "mass")
        sw = _switches(src)
        for off in ("COMPLIANT", "PRIVATE_P", "SENSOR_FLUID", "SENSOR_GAS", "SENSOR_FORCE", "GAS_DERIV",
                    "INERTIA", "NEWTON_VA", "CONSTANT_DENSITY"):
            assert sw[off] is False, (effects, off)
        assert sw["BASE_EOS"] is True and sw["GAS_C_CONST"] is True
        assert sw["CLOSED_VALVE"] is (not effects)
        assert "def tau_ss(cur, p):\n    return _ys.tau_ss(cur, p)\n" in _block(src)
    # the branches they guard, in the core
    rhs = CORE.read_text().split("def rhs(")[1].split("def rhs_cold(")[0]
    for guarded in ("if COMPLIANT:", "if PRIVATE_P:", "if SENSOR_FLUID:", "aux[A_TSS] = tau_ss(cur, p)"):
        assert guarded in rhs, guarded


@pytest.mark.parametrize("analytic", [True, False], ids=["analytic_derivative", "finite_difference"])
def test_series_drop_derivative_switches_the_valve_newton(analytic: bool, monkeypatch):
    """A series drop with its derivative (series_ddp_dq) makes the valve's Newton step analytic
    (ANALYTIC_SERIES, guarding the series_ddp call); without it, a finite difference."""
    ml = get_effect("minor_loss")
    if not analytic:
        registry = dict(effects_pkg.all_effects())
        registry["minor_loss"] = dataclasses.replace(ml, hooks={"series_dp": ml.hooks["series_dp"]})
        monkeypatch.setattr(effects_pkg, "all_effects", lambda: registry)
        monkeypatch.setattr(kernel_mod, "get_effect", lambda n: registry[n])
    src = generate_source(("minor_loss",), "mass")
    assert _switches(src)["ANALYTIC_SERIES"] is analytic
    assert ("series_ddp_dq as h_series_ddp_dq_0" in src) is analytic
    assert "if ANALYTIC_SERIES:\n                ds = series_ddp(qm, rho, p)" in src
