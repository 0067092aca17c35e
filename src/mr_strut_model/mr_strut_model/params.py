"""Parameter sets: the reference rig and the paper's two model parameter sets.

Every value carries a unit, bounds, and a provenance tag (``paper``, ``derived``
or ``assumed``) exactly as docs/model.md section 2 classifies it.  Files live in
``config/`` of this package (installed to ``share/mr_strut_model/config``):

* ``rig.yaml``        geometry and fluid constants (never refitted),
* ``initial.yaml``    the Part 1 model parameters (Batterbee et al. 2007, Part 1),
* ``identified.yaml`` the Part 2 identified parameters (the paper, Part 2 section 5).

A parameter file may also switch effects on (``effects: [minor_loss, ...]``) and
set effect parameters; effect parameters are declared by the effect plug-ins.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .parameter import PROVENANCES, ConfigError, Parameter

CONFIG_DIR = Path(__file__).resolve().parent / "config"
#: the top-level keys of a parameter file; any other is refused (``effect:`` for ``effects:``
#: would otherwise run the model without the effects the file means to switch on)
PARAMETER_FILE_KEYS = ("parameters", "effects")


# Base model parameters: the ones the paper identifies (docs/model.md sections 2-3).
MODEL_PARAMETERS: tuple[Parameter, ...] = (
    Parameter("mu_pa_s", "Pa s", 0.14, 1e-3, 5.0, "paper", "plastic viscosity of the MR fluid"),
    Parameter("tau_y_1a_pa", "Pa", 43e3, 0.0, 2e5, "paper",
              "steady yield stress at 1 A; the curve tau_ss(I) is scaled through it"),
    Parameter("i_sat_a", "A", 1.55, 0.05, 20.0, "assumed",
              "current scale of tau_ss(I) = tau_sat tanh(I / i_sat)"),
    Parameter("beta_pa", "Pa", 0.3e9, 1e7, 5e9, "paper", "effective bulk modulus of the MR fluid"),
    Parameter("va0_m3", "m^3", 66e-6, 5e-6, 3e-4, "paper", "gas volume at x = 0"),
    Parameter("m_poly", "1", 1.33, 1.0, 1.67, "paper", "polytropic exponent of the gas (Eq 2)"),
    # lower bound 0.1 ms: a lag shorter than one sample of the 10 kHz campaign cannot be told
    # from none, and a fit that drives tau_m toward zero (standing in for a missing effect, e.g.
    # a leak) makes every simulation 10x dearer (the kernel resolves the lag's time constant)
    Parameter("tau_m_s", "s", 1.8e-3, 1e-4, 0.1, "paper", "yield-stress lag time constant (Eq 7)"),
)

# Rig geometry and constants: known, never refitted (docs/model.md section 2).
RIG_PARAMETERS: tuple[Parameter, ...] = (
    Parameter("l_m", "m", 14e-3, 1e-4, 1.0, "paper", "valve length"),
    Parameter("la_m", "m", 5.78e-3, 0.0, 1.0, "paper", "active (magnetised) valve length = 2 t_b"),
    Parameter("li_m", "m", 8.22e-3, 0.0, 1.0, "paper", "inactive (Newtonian) valve length"),
    Parameter("h_m", "m", 0.6e-3, 1e-5, 0.01, "paper", "annular gap"),
    Parameter("b_m", "m", 64.15e-3, 1e-3, 1.0, "derived", "gap width b = pi d (d = 20.42 mm)"),
    Parameter("a2i_m2", "m^2", 1.10e-3, 1e-5, 0.1, "derived", "piston area (from Table 1 dP_off)"),
    Parameter("a1o_m2", "m^2", 8.0e-4, 1e-6, 0.1, "assumed", "rod area; sets the gas spring"),
    Parameter("v10_m3", "m^3", 40e-6, 1e-7, 0.01, "assumed", "fluid volume of chamber 1 at x = 0"),
    Parameter("v20_m3", "m^3", 120e-6, 1e-7, 0.01, "assumed", "fluid volume of chamber 2 at x = 0"),
    Parameter("stroke_m", "m", 60e-3, 1e-3, 1.0, "assumed", "usable stroke"),
    Parameter("rho0_kg_m3", "kg/m^3", 2370.0, 100.0, 2e4, "derived",
              "MR fluid density at atmospheric pressure (Table 1 Re = 815)"),
    Parameter("pa0_gauge_pa", "Pa", 0.75e6, 0.0, 2e7, "paper", "gas charge pressure at x = 0, gauge"),
    Parameter("p_atm_pa", "Pa", 101325.0, 5e4, 1.2e5, "assumed", "atmospheric pressure"),
    Parameter("i_max_a", "A", 2.39, 0.0, 10.0, "paper", "current for the maximum yield stress"),
)


@dataclass
class ParameterSet:
    """A complete, validated parameter set: rig + model + effects."""

    values: dict[str, float]
    provenance: dict[str, str]
    effects: tuple[str, ...] = ()
    name: str = "custom"
    meta: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, key: str) -> float:
        return self.values[key]

    def copy(self, **updates: float) -> "ParameterSet":
        new = ParameterSet(dict(self.values), dict(self.provenance), self.effects, self.name, dict(self.meta))
        for k, v in updates.items():
            new.set(k, v)
        return new

    def with_effects(self, effects: tuple[str, ...] | list[str]) -> "ParameterSet":
        from .effects import declared_parameters, get_effect

        new = self.copy()
        names = tuple(dict.fromkeys(effects))
        for n in names:
            get_effect(n)  # raises ConfigError for unknown names
        new.effects = names
        for p in declared_parameters(names):
            if p.name not in new.values:
                new.values[p.name] = p.default
                new.provenance[p.name] = p.provenance
        return new

    def set(self, key: str, value: float, source: str = "") -> None:
        decl = all_declarations(self.effects).get(key)
        if decl is None:
            raise ConfigError(f"{source + ': ' if source else ''}unknown parameter '{key}'")
        self.values[key] = decl.check(value, source)

    # -- derived quantities -------------------------------------------------
    def tau_sat_pa(self) -> float:
        """Saturation yield stress so that tau_ss(1 A) = tau_y_1a_pa."""
        return self.values["tau_y_1a_pa"] / math.tanh(1.0 / self.values["i_sat_a"])

    def tau_ss_pa(self, current_a: float) -> float:
        """Steady yield stress at a coil current [Pa] (docs/model.md section 2 curve)."""
        return self.tau_sat_pa() * math.tanh(abs(current_a) / self.values["i_sat_a"])

    def pa0_abs_pa(self) -> float:
        return self.values["pa0_gauge_pa"] + self.values["p_atm_pa"]


def all_declarations(effects: tuple[str, ...] = ()) -> dict[str, Parameter]:
    from .effects import declared_parameters

    decls = {p.name: p for p in MODEL_PARAMETERS + RIG_PARAMETERS}
    for p in declared_parameters(effects):
        decls[p.name] = p
    return decls


class NumberLoader(yaml.SafeLoader):
    """YAML's safe loader reading numbers as a user writes them: YAML 1.1 (PyYAML) takes ``1e308``,
    ``3e8`` or ``1.5e-3`` (no dot, or no exponent sign) for strings; here they are floats, as in
    YAML 1.2 and every other tool.  Quoted text stays text."""


NumberLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def read_yaml_mapping(path: str | Path, error: type[Exception] = ConfigError,
                      empty_ok: bool = False) -> Mapping[str, Any]:
    """A YAML file whose top level is a mapping; any problem raises ``error`` with one line naming
    the file.  ``empty_ok``: an empty file reads as an empty mapping.  Numbers in exponent form
    read as floats (:class:`NumberLoader`)."""
    path = Path(path)
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=NumberLoader)  # noqa: S506 - a safe loader
    except FileNotFoundError:
        raise error(f"{path}: file not found") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a text (UTF-8) YAML file") from None
    except OSError as exc:
        raise error(f"{path}: {exc.strerror or type(exc).__name__}") from None
    except yaml.YAMLError as exc:
        raise error(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if data is None and empty_ok:
        return {}
    if not isinstance(data, Mapping):
        raise error(f"{path}: expected a mapping at top level")
    return data




def _entries(data: Mapping[str, Any], path: Path) -> dict[str, tuple[Any, str | None]]:
    """Parameters as {name: (value, provenance)}; entries are scalars or {value, provenance}."""
    out: dict[str, tuple[Any, str | None]] = {}
    for key, entry in (data.get("parameters") or {}).items():
        if isinstance(entry, Mapping):
            if "value" not in entry:
                raise ConfigError(f"{path}: parameter '{key}' has no 'value'")
            prov = entry.get("provenance")
            if prov is not None and prov not in PROVENANCES:
                raise ConfigError(f"{path}: parameter '{key}' provenance '{prov}' is not one of {PROVENANCES}")
            out[str(key)] = (entry["value"], prov)
        else:
            out[str(key)] = (entry, None)
    return out


def load_parameter_set(spec: str | Path = "identified", effects: tuple[str, ...] | list[str] | None = None,
                       overrides: Mapping[str, float] | None = None) -> ParameterSet:
    """Load ``initial``, ``identified`` or a YAML file, on top of the rig config.

    A file must give every model parameter (a missing key is refused), may
    list ``effects`` and effect parameters, and may override rig values.
    """
    from .effects import get_effect

    rig_path = CONFIG_DIR / "rig.yaml"
    path = CONFIG_DIR / f"{spec}.yaml" if str(spec) in ("initial", "identified") else Path(spec)
    rig = _entries(read_yaml_mapping(rig_path), rig_path)
    data = read_yaml_mapping(path)
    unknown = [str(k) for k in data if k not in PARAMETER_FILE_KEYS]
    if unknown:
        raise ConfigError(f"{path}: unknown top-level key{'s' if len(unknown) > 1 else ''} "
                          f"{', '.join(repr(k) for k in unknown)}; a parameter file has only "
                          f"{' and '.join(PARAMETER_FILE_KEYS)}")
    if not isinstance(data.get("parameters") or {}, Mapping):
        raise ConfigError(f"{path}: 'parameters' must be a mapping of name: value")
    model = _entries(data, path)
    file_effects = data.get("effects") or []
    if not isinstance(file_effects, list):
        raise ConfigError(f"{path}: 'effects' must be a list of effect names")
    for origin, group in ((str(path), file_effects), ("--effects", list(effects or ()))):
        for n in group:
            try:
                get_effect(str(n))
            except ConfigError as exc:
                raise ConfigError(f"{origin}: {exc}") from None
    names = tuple(dict.fromkeys([str(e) for e in file_effects] + list(effects or ())))
    from .effects import check_compatible

    check_compatible(names)
    decls = all_declarations(names)
    values: dict[str, float] = {}
    prov: dict[str, str] = {}
    merged = {**rig, **model}
    for key in merged:
        if key not in decls:
            raise ConfigError(f"{path}: unknown parameter '{key}'")
    for decl in decls.values():
        if decl.name in merged:
            raw, p = merged[decl.name]
            values[decl.name] = decl.check(raw, str(path if decl.name in model else rig_path))
            prov[decl.name] = p or decl.provenance
        elif decl in MODEL_PARAMETERS or decl in RIG_PARAMETERS:
            src = path if decl in MODEL_PARAMETERS else rig_path
            raise ConfigError(f"{src}: missing parameter '{decl.name}'; allowed [{decl.lower:g}, {decl.upper:g}] "
                              f"{decl.unit}")
        else:  # effect parameter not given: its declared default
            values[decl.name] = decl.default
            prov[decl.name] = decl.provenance
    ps = ParameterSet(values, prov, names, name=str(spec), meta={"source": str(path)})
    for key, val in (overrides or {}).items():
        ps.set(key, val, source="--set")
    _check_geometry(ps, str(path))
    return ps


def _check_geometry(ps: ParameterSet, source: str) -> None:
    v = ps.values
    if abs(v["la_m"] + v["li_m"] - v["l_m"]) > 1e-9:
        raise ConfigError(f"{source}: la_m + li_m must equal l_m ({v['la_m']:g} + {v['li_m']:g} != {v['l_m']:g})")
    if v["a1o_m2"] >= v["a2i_m2"]:
        raise ConfigError(f"{source}: rod area a1o_m2 must be smaller than the piston area a2i_m2")
    if v["v20_m3"] <= v["a2i_m2"] * v["stroke_m"]:
        raise ConfigError(f"{source}: v20_m3 must exceed a2i_m2 * stroke_m (chamber 2 would empty)")
