"""Registry of effect plug-ins: every module here that defines ``EFFECT`` is an effect."""

from __future__ import annotations

import importlib
import pkgutil
from functools import lru_cache

from ..params import ConfigError, Parameter
from .base import EXCLUSIVE, Effect, StateDecl

__all__ = ["Effect", "StateDecl", "all_effects", "get_effect", "declared_parameters", "effect_names"]


@lru_cache(maxsize=1)
def all_effects() -> dict[str, Effect]:
    found: dict[str, Effect] = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name == "base" or info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{__name__}.{info.name}")
        eff = getattr(mod, "EFFECT", None)
        if isinstance(eff, Effect):
            found[eff.name] = eff
    return found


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


def check_compatible(names: tuple[str, ...] | list[str]) -> None:
    """Refuse two effects that both replace the same exclusive part of the model."""
    for hook in EXCLUSIVE:
        owners = [n for n in names if hook in get_effect(n).hooks]
        if len(owners) > 1:
            raise ConfigError(f"effects {', '.join(owners)} both replace '{hook}'; enable only one")
