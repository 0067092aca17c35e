"""Registry of effect plug-ins (docs/effects.md, "Writing an effect").

The shipped effects are the modules of this folder that define ``EFFECT``; installed
distributions add theirs through the entry-point group ``mr_strut_model.effects``; a user's own
files join at run time through :func:`load_from` (``--effects-from PATH``).  All go through the
same checks (``_loader``) and, once registered, are used alike by the model, the fit, the
diagnosis, the report, the observer and the twin.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..parameter import ConfigError, Parameter
from . import _loader
from ._loader import ENTRY_POINT_GROUP, PluginError
from .base import EXCLUSIVE, Effect, StateDecl

__all__ = ["Effect", "StateDecl", "PluginError", "ENTRY_POINT_GROUP", "all_effects", "get_effect",
           "declared_parameters", "effect_names", "check_compatible", "exclusive_conflict", "load_from",
           "origin_of"]

_registry: dict[str, Effect] | None = None
_origin: dict[str, str] = {}
_from_paths: dict[str, Effect] = {}   # effects loaded by load_from, in load order
_loaded_files: set[Path] = set()


def _add(found: dict[str, Effect], eff: Effect, where: str) -> None:
    if eff.name in found:
        raise PluginError(f"{where}: effect name '{eff.name}' is taken (by {_origin.get(eff.name, 'another')})")
    found[eff.name] = eff
    _origin[eff.name] = where


def all_effects() -> dict[str, Effect]:
    """Every registered effect by name: shipped, from entry points, then loaded from paths."""
    global _registry
    if _registry is not None:
        return _registry
    found: dict[str, Effect] = {}
    _origin.clear()
    for eff in _loader.shipped_effects(__name__, __path__):
        _add(found, eff, f"{__name__} ({eff.name})")
    external = []
    for eff, where in _loader.entry_point_effects():
        _add(found, eff, where)
        external.append((eff, where))
    for eff in _from_paths.values():
        found[eff.name] = eff
    _registry = found
    try:
        for eff, where in external:
            _loader.check_neutral(eff, where)
    except PluginError:
        _registry = None
        raise
    return found


def load_from(paths: Sequence[str | Path]) -> list[str]:
    """Register the plug-ins of each path (a .py file or a folder of them); returns their names.
    A broken plug-in raises PluginError (one line naming the file and the fault) and registers
    nothing of that call."""
    global _registry
    known = dict(all_effects())
    new: list[tuple[Effect, str, Path]] = []
    for p in paths:
        for f in _loader.files_of(p):
            key = f.resolve()
            if key in _loaded_files:
                continue
            eff = _loader.load_file(f)
            if eff.name in known:
                raise PluginError(f"{f}: effect name '{eff.name}' is taken (by {_origin.get(eff.name, 'another')})")
            known[eff.name] = eff
            new.append((eff, str(f), key))
    if not new:
        return []
    previous = _registry
    _registry = known
    for eff, where, _key in new:
        _origin[eff.name] = where
    try:
        for eff, where, _key in new:
            _loader.check_neutral(eff, where)
    except PluginError:
        _registry = previous
        for eff, _w, _k in new:
            _origin.pop(eff.name, None)
        raise
    for eff, _where, key in new:
        _from_paths[eff.name] = eff
        _loaded_files.add(key)
    return [eff.name for eff, _w, _k in new]


def origin_of(name: str) -> str:
    """Where an effect was loaded from (module, entry point or file)."""
    all_effects()
    return _origin.get(name, "")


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
