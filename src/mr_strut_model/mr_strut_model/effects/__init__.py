"""Registry of effect plug-ins (docs/effects.md, "Writing an effect").

The shipped effects are the modules of this folder that define ``EFFECT``; installed
distributions add theirs through the entry-point group ``mr_strut_model.effects``; a user's own
files join at run time (``mr_strut_model.plugins.load_from``, ``--effects-from PATH``).  All go
through the same interface checks (``_loader``); the check that a plug-in from outside is neutral
needs the model and lives above it (``mr_strut_model.plugins``).  Once registered, an effect is
used alike by the model, the fit, the diagnosis, the report, the observer and the twin.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..parameter import ConfigError, Parameter
from . import _loader
from ._loader import ENTRY_POINT_GROUP, PluginError
from .base import EXCLUSIVE, Effect, StateDecl

__all__ = ["Effect", "StateDecl", "PluginError", "ENTRY_POINT_GROUP", "all_effects", "get_effect",
           "declared_parameters", "effect_names", "check_compatible", "exclusive_conflict", "register",
           "unregister", "external_effects", "origin_of", "names_of"]

_registry: dict[str, Effect] | None = None
_origin: dict[str, str] = {}
_external: dict[str, str] = {}                       # entry-point effects: name -> where
_from_paths: dict[str, tuple[Effect, str]] = {}      # registered at run time (plugins.load_from)


def _add(found: dict[str, Effect], eff: Effect, where: str) -> None:
    if eff.name in found:
        raise PluginError(f"{where}: effect name '{eff.name}' is taken (by {_origin.get(eff.name, 'another')})")
    found[eff.name] = eff
    _origin[eff.name] = where


def all_effects() -> dict[str, Effect]:
    """Every registered effect by name: shipped, from entry points, then registered at run time."""
    global _registry
    if _registry is not None:
        return _registry
    found: dict[str, Effect] = {}
    _origin.clear()
    for eff in _loader.shipped_effects(__name__, __path__):
        _add(found, eff, f"{__name__} ({eff.name})")
    for eff, where in _loader.entry_point_effects():
        _add(found, eff, where)
        _external[eff.name] = where
    for eff, where in _from_paths.values():
        _add(found, eff, where)
    _registry = found
    return found


def external_effects() -> dict[str, str]:
    """{name: where} of the registered effects from outside the package (entry points, files)."""
    all_effects()
    return {**_external, **{n: w for n, (_e, w) in _from_paths.items()}}


def register(effects: Sequence[tuple[Effect, str]]) -> None:
    """Add effects loaded at run time, (effect, where) each; a name already taken is refused."""
    known = all_effects()
    for eff, where in effects:
        if eff.name in known:
            raise PluginError(f"{where}: effect name '{eff.name}' is taken (by {_origin.get(eff.name, 'another')})")
    for eff, where in effects:
        known[eff.name] = eff
        _origin[eff.name] = where
        _from_paths[eff.name] = (eff, where)


def unregister(names: Sequence[str]) -> None:
    """Remove effects added by :func:`register` (a plug-in that failed a later check)."""
    known = all_effects()
    for n in names:
        if n in _from_paths:
            del _from_paths[n]
            known.pop(n, None)
            _origin.pop(n, None)


def origin_of(name: str) -> str:
    """Where an effect was loaded from (module, entry point or file)."""
    all_effects()
    return _origin.get(name, "")


def names_of(text: str | None) -> list[str]:
    """Effect names from a comma-separated list (``--effects a,b``), blanks dropped."""
    return [e.strip() for e in text.split(",") if e.strip()] if text else []


def effect_names() -> list[str]:
    return list(all_effects())


def get_effect(name: str) -> Effect:
    effects = all_effects()
    if name not in effects:
        raise ConfigError(f"unknown effect '{name}'; known: {', '.join(effects) or 'none'}")
    return effects[name]


def declared_parameters(names: tuple[str, ...] | list[str]) -> list[Parameter]:
    params: list[Parameter] = []
    for n in names:
        params.extend(get_effect(n).parameters)
    return params


def exclusive_conflict(names: Sequence[str]) -> tuple[str, list[str]] | None:
    """(hook, owners) of the first exclusive part of the model two of the effects both replace."""
    for hook in EXCLUSIVE:
        owners = [n for n in names if hook in get_effect(n).hooks]
        if len(owners) > 1:
            return hook, owners
    return None


def check_compatible(names: tuple[str, ...] | list[str]) -> None:
    """Refuse two effects that both replace the same exclusive part of the model."""
    clash = exclusive_conflict(names)
    if clash is not None:
        hook, owners = clash
        raise ConfigError(f"effects {', '.join(owners)} both replace '{hook}'; enable only one")
