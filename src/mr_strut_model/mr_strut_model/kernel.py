"""Build and compile the strut model's ODE kernel for a given set of effects.

The kernel's numerics are a normal module, ``kernel_core.py`` (ruff-checked; imported, it is
the baseline kernel).  For a set of effects, :func:`generate_source` takes its text and replaces
the block between its ``SPECIALISATION`` markers with the effects' bindings: their hook
functions (``effects/base.py``) imported under fixed aliases, their offsets in the parameter and
state vectors, module constants that switch the core's branches (``COMPLIANT``, ``INERTIA``,
...) and small hook-slot functions that call the bound hooks (``series_dp_add``, ``eos_rho``,
...).  The result is written to a cache directory and compiled by numba with ``cache=True``, so
one combination of effects is compiled once per machine.  (A text, not compiled functions passed
in or closures: numba cannot disk-cache either.)  One kernel serves the sim twin's truth,
``mr-strut simulate``, the observer and every fit: one physics, many users.

Speed (bench/bench_model.py): the right-hand side and its helpers are inlined into ``run`` at
numba-IR level (``inline="always"``): as separate functions, each call of theirs passes arrays
and pays reference counting.  The gas volume's Newton iteration starts at the last evaluation's
root and evaluates the gas law and the density from Taylor series about exactly evaluated
base points (``gas_g``, ``inv_rho``), so pow and exp run once in tens of evaluations.
The kernel's functions use numba's ``error_model="numpy"``: a float division does not test
its divisor for zero (which would raise ZeroDivisionError); the results are otherwise
bit-identical.  The one zero divisor valid input could bring, a repeated sample time, is
rejected by ``StrutModel.simulate`` / ``Simulator.step`` before the kernel runs.

Integration: classical RK4 at a fixed internal step (default <= 25 us, the stability limit
for beta = 1.7 GPa, docs/model.md section 1), inputs between output samples reconstructed by
cubic Hermite interpolation of displacement with its velocity (so x and xdot stay
consistent) and linear interpolation of current.

Hooks that change the hot path sit in the core behind branches on the block's module
constants; numba freezes globals at compile time and prunes those branches before typing, so a
model without the hooks compiles to the same machine code as one whose text never had them
(checked by comparing ``run``'s assembly).  ``gap`` and ``viscosity`` write the effective h and
mu into run's private copy of the parameter vector once per evaluation (every law downstream
reads them as usual); ``compliance`` makes chamber 2's pressure implicit (``compliant_p2``) and sends the
gas volume to the Newton solve; the sensor hooks run at the end of each evaluation, so their
states are integrated with the strut's (RK4 stages or AB2 steps), and their readings replace the
channel columns of the output (the evaluation's true values stay in aux, where the fluid
inertia step reads them).

Two forms of chamber continuity:

* ``mass`` (default): the states are the fluid masses m1, m2 of both chambers.  The valve mass
  flow is rho(P2) Q, which leaves chamber 2's equation identical to the paper's Eq 5, and
  enters chamber 1 unchanged, so m1 + m2 is a linear invariant that RK4 keeps to round-off.
* ``constant_density``: the paper's Eqs 3-5 with states (va, P2): volume flow Q leaves at
  rho(P2) and enters at rho(P1), which loses mass each pass and makes pressures drift.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
from functools import lru_cache
from pathlib import Path
from types import ModuleType

from .effects import check_compatible, get_effect
from .params import ConfigError

KERNEL_VERSION = "27"


def _cache_dir() -> Path:
    base = os.environ.get("MR_STRUT_KERNEL_CACHE")
    root = Path(base) if base else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mr_strut"
    d = root / f"kernels-v{KERNEL_VERSION}"
    d.mkdir(parents=True, exist_ok=True)
    return d


def _hook_ref(fn) -> tuple[str, str]:
    py = getattr(fn, "py_func", fn)
    return py.__module__, py.__name__


def _sources_digest(modules: set[str]) -> str:
    """Hash of the source files the kernel calls into.

    numba's on-disk cache does not notice changes in functions defined in other files, so the
    generated kernel carries this hash: editing a hook (or valve.py, fluid.py, ...) changes the
    kernel's text, hence its file name, and forces a fresh compile.
    """
    h = hashlib.sha1()
    for name in sorted(modules):
        h.update(name.encode())
        h.update(Path(sys.modules[name].__file__).read_bytes())
    return h.hexdigest()[:16]


_BEGIN = "# >>> SPECIALISATION"
_END = "# <<< SPECIALISATION (end)\n"
_JIT = '@njit(cache=True, error_model="numpy")'
_JIT_INLINE = '@njit(cache=True, error_model="numpy", inline="always")'


def _core_source() -> tuple[str, str]:
    """kernel_core.py's text, split about its specialisation block: (head, tail with the end marker)."""
    core = (Path(__file__).parent / "kernel_core.py").read_text()
    head, rest = core.split(_BEGIN, 1)
    return head, rest[rest.index(_END):]


def _fn(name: str, args: str, body: str | list[str], inline: bool = False) -> str:
    """A hook slot: a small numba function of kernel_core's signature that calls the bound hooks."""
    lines = [body] if isinstance(body, str) else body
    return "\n".join([_JIT_INLINE if inline else _JIT, f"def {name}({args}):", *(f"    {x}" for x in lines)])


def generate_source(effects: tuple[str, ...], form: str) -> str:
    """Python source of the kernel for these effects (in this order): kernel_core.py with its
    specialisation block replaced by these effects' bindings (deterministic: same effects, form and
    sources, same text)."""
    check_compatible(effects)
    imports: list[str] = []
    # offsets are filled in at run time through the parameter vector layout: each effect's
    # first parameter index and first state index are module constants O_<i>, K_<i>.
    hooks: dict[str, list[tuple[str, int]]] = {}
    from .layout import N_BASE, N_STATE_BASE

    o = N_BASE
    k = N_STATE_BASE
    consts: list[str] = []
    for i, name in enumerate(effects):
        eff = get_effect(name)
        consts.append(f"O_{i} = {o}")
        consts.append(f"K_{i} = {k}")
        for hook, fn in eff.hooks.items():
            mod, fname = _hook_ref(fn)
            alias = f"h_{hook}_{i}"
            imports.append(f"from {mod} import {fname} as {alias}")
            hooks.setdefault(hook, []).append((alias, i))
        o += len(eff.parameters)
        k += len(eff.states)
    n_state = k
    from . import fluid, valve, yield_stress  # noqa: F401  (imported so that they are in sys.modules)

    callees = {f"{__package__}.{m}" for m in ("valve", "fluid", "yield_stress", "layout")}
    callees |= {_hook_ref(fn)[0] for n in effects for fn in get_effect(n).hooks.values()}
    if form == "constant_density":
        for bad in ("gas_deriv", "eos_p"):
            if bad in hooks:
                raise ConfigError(f"the constant-density form does not support effects with '{bad}' "
                                  f"({', '.join(n for n in effects if bad in get_effect(n).hooks)})")

    def one(hook: str, default: str, args: str) -> str:
        if hook in hooks:
            alias, i = hooks[hook][0]
            return f"return {alias}({args}, O_{i})" if args else f"return {alias}(O_{i})"
        return f"return {default}"

    def summed(hook: str, args: str) -> str:
        return " + ".join([f"{alias}({args}, O_{i})" for alias, i in hooks.get(hook, [])]) or "0.0"

    def lines(hook: str, fmt: str) -> list[str]:
        return [x for alias, i in hooks.get(hook, []) for x in fmt.format(a=alias, o=f"O_{i}", k=f"K_{i}").split("\n")]

    compliant = "compliance" in hooks
    base_eos = not any(h in hooks for h in ("eos_p", "eos_rho", "eos_beta"))
    gap_visc = lines("gap", "p[P_H] = {a}(kc[KC_H0], tau, p2, p1, p, {o})")
    gap_visc += lines("viscosity", "p[P_MU] = {a}(kc[KC_MU0], tau, p2, p1, p, {o})")
    gas_c_args = f"y, K_{hooks['gas_constant'][0][1]}, p" if "gas_constant" in hooks else ""
    switches = {
        "N_STATE": n_state,
        "CONSTANT_DENSITY": form == "constant_density",
        "INERTIA": "inertance" in hooks,
        "KQ": f"K_{hooks['inertance'][0][1]}" if "inertance" in hooks else -1,
        "COMPLIANT": compliant,
        "BASE_EOS": base_eos,
        # solve_va's series solve knows the baseline equation of state and the rigid chamber only
        "NEWTON_VA": not (base_eos and not compliant),
        "GAS_C_CONST": "gas_constant" not in hooks,
        "CLOSED_VALVE": not any(h in hooks for h in ("active_q", "series_dp")),
        "BINGHAM_ACTIVE": "active_q" not in hooks,
        # every series drop gives its derivative: the valve's Newton step is analytic
        "ANALYTIC_SERIES": all("series_ddp_dq" in get_effect(effects[i]).hooks for _, i in hooks.get("series_dp", [])),
        "PRIVATE_P": bool(gap_visc),
        "GAS_DERIV": "gas_deriv" in hooks,
        "SENSOR_FLUID": "sensor_fluid" in hooks,
        "SENSOR_GAS": "sensor_gas" in hooks,
        "SENSOR_FORCE": "sensor_force" in hooks,
    }
    slots = [
        _fn("eos_p", "rho, p", one("eos_p", "_fluid.p_of_rho(rho, p)", "rho, p")),
        _fn("eos_rho", "pa, p", one("eos_rho", "_fluid.rho_of_p(pa, p)", "pa, p")),
        _fn("eos_beta", "pa, p", one("eos_beta", "_fluid.beta_of_p(pa, p)", "pa, p")),
        _fn("floor", "pa, p", [*lines("pressure_floor", "pa = {a}(pa, p, {o})"), "return pa"]),
        _fn("gas_n", "p", one("gas_exponent", "p[P_M]", "p")),
        _fn("gas_c", "y, p", one("gas_constant", "p[P_PA0] * p[P_VA0] ** p[P_M]", gas_c_args)),
        _fn("tau_ss", "cur, p", one("yield_stress", "_ys.tau_ss(cur, p)", "cur, p"), inline=True),
        _fn("compliance", "ch, pa, p", ["dv = 0.0", "cv = 0.0",
                                        *lines("compliance", "a, b = {a}(ch, pa, p, {o})\ndv += a\ncv += b"),
                                        "return dv, cv"]),
        _fn("active_q", "dpa, tau, p", one("active_q", "bingham_active_q(dpa, tau, p)", "dpa, tau, p")),
        _fn("series_dp_add", "s, q, rho, p", f"return s + {summed('series_dp', 'q, rho, p')}", inline=True),
        _fn("series_ddp_add", "s, q, rho, p", f"return s + {summed('series_ddp_dq', 'q, rho, p')}", inline=True),
        _fn("parallel_q", "dp, p", f"return {summed('parallel_q', 'dp, p')}"),
        _fn("extra_force", "x, xd, p", f"return {summed('force', 'x, xd, p')}"),
        _fn("offsets", "p", f"return ({summed('offset_fluid', 'p')}, {summed('offset_gas', 'p')})"),
        _fn("inertance", "p", one("inertance", "0.0", "p")),
        _fn("gap_viscosity", "tau, p2, p1, p, kc", gap_visc or "return", inline=True),
        _fn("gas_deriv", "p1, va, y, p, dy", lines("gas_deriv", "{a}(p1, va, y, {k}, p, {o}, dy)") or "return",
            inline=True),
        *(_fn(f"sensor_{ch}", "ms, y, p, dy", [*lines(f"sensor_{ch}", "ms = {a}(ms, y, {k}, p, {o}, dy)"), "return ms"],
              inline=True) for ch in ("fluid", "gas", "force")),
    ]
    head, tail = _core_source()
    what = f"effects: {', '.join(effects) or 'none'}; form: {form}"
    block = "\n".join([
        f"{_BEGIN} (generated by mr_strut_model.kernel for {what})",
        *imports, *consts, *(f"{name} = {value}" for name, value in switches.items()),
        "", "", "\n\n\n".join(slots), "", "", ""])
    return (f"# generated by mr_strut_model.kernel (version {KERNEL_VERSION}) from kernel_core.py; {what}.\n"
            f"# Do not edit: kernel_core.py with its specialisation block replaced by these effects' bindings.\n"
            f"# sources: {_sources_digest(callees)}\n" + head + block + tail)


@lru_cache(maxsize=64)
def load_kernel(effects: tuple[str, ...] = (), form: str = "mass") -> ModuleType:
    """The compiled kernel module for this effect combination (cached on disk)."""
    if form not in ("mass", "constant_density"):
        raise ConfigError(f"unknown continuity form '{form}'; use 'mass' or 'constant_density'")
    src = generate_source(tuple(effects), form)
    digest = hashlib.sha1(src.encode()).hexdigest()[:16]
    name = f"mr_strut_kernel_{digest}"
    path = _cache_dir() / f"{name}.py"
    if not path.exists() or path.read_text() != src:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(src)
        os.replace(tmp, path)
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod
