"""Loading effect plug-ins, and refusing broken ones in one line.

Three sources, one path through :func:`effect_of_module`:

* the package's own folder (``mr_strut_model/effects/*.py``): the shipped effects, so that a new
  shipped effect is one new file;
* the entry-point group ``mr_strut_model.effects`` of any installed distribution: each entry
  names a module that defines ``EFFECT`` (or the ``Effect`` object itself);
* files and folders given at run time (``--effects-from PATH``, the observer's and the twin's
  ``effects_from`` parameter): a ``.py`` file, or every ``*.py`` in a folder not starting with
  ``_``.

A plug-in is refused (:class:`PluginError`, a one-line ``ConfigError`` naming the file or entry
point and the fault) when it does not compile, fails on import, defines no ``EFFECT``, uses a
hook the model does not have, gives a hook a signature other than the documented one, or, for a
plug-in from outside the package, does not reduce to the baseline model at its neutral value
(``mr_strut_model.plugins.check_neutral``: the registry itself never runs the model).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import re
import sys
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path
from types import ModuleType
from typing import Any

from ..parameter import ConfigError
from . import base
from .base import HOOKS, Effect

ENTRY_POINT_GROUP = "mr_strut_model.effects"


class PluginError(ConfigError):
    """A plug-in that cannot be used; the message is one line naming where it is and the fault."""


def hook_arguments() -> dict[str, tuple[str, ...]]:
    """Each hook's documented argument names, read from the hook table of ``effects.base`` (the
    one place the signatures are written down)."""
    out: dict[str, tuple[str, ...]] = {}
    for m in re.finditer(r"^``(\w+)``\s+\(([^)]*)\)", base.__doc__ or "", re.M):
        out[m.group(1)] = tuple(a.strip() for a in m.group(2).split(",") if a.strip())
    return out


def _python_function(fn: Any) -> Any:
    """The Python function behind a numba dispatcher (or the function itself)."""
    return getattr(fn, "py_func", fn)


def effect_of_module(mod: ModuleType | Effect, where: str) -> Effect:
    """The module's ``EFFECT`` after the interface checks (PluginError otherwise)."""
    eff = mod if isinstance(mod, Effect) else getattr(mod, "EFFECT", None)
    if eff is None:
        raise PluginError(f"{where}: defines no EFFECT = Effect(...)")
    if not isinstance(eff, Effect):
        raise PluginError(f"{where}: EFFECT is a {type(eff).__name__}, not an mr_strut_model.effects.Effect")
    unknown = sorted(set(eff.hooks) - set(HOOKS))
    if unknown:
        raise PluginError(f"{where}: effect {eff.name}: unknown hook(s) {', '.join(unknown)}; "
                          f"the model has {', '.join(HOOKS)}")
    args = hook_arguments()
    for hook, fn in eff.hooks.items():
        want = args.get(hook)
        py = _python_function(fn)
        if not callable(py):
            raise PluginError(f"{where}: effect {eff.name}: hook {hook} is not a function")
        if want is None:
            continue
        try:
            params = [p for p in inspect.signature(py).parameters.values()
                      if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
        except (TypeError, ValueError):
            continue
        if len(params) != len(want):
            raise PluginError(f"{where}: effect {eff.name}: hook {hook} takes {len(params)} argument(s) "
                              f"({', '.join(p.name for p in params)}); it must take ({', '.join(want)})")
        if not hasattr(fn, "py_func"):
            raise PluginError(f"{where}: effect {eff.name}: hook {hook} is not compiled; decorate it with "
                              "@numba.njit(cache=True)")
    if not re.fullmatch(r"[a-z][a-z0-9_]*", eff.name):
        raise PluginError(f"{where}: effect name {eff.name!r} must be lower-case letters, digits and _")
    return eff


def _module_name(path: Path) -> str:
    """An importable, stable module name for a plug-in file (the generated kernel imports its
    hooks by module name; the digest keeps two files of one name apart)."""
    digest = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:8]
    stem = re.sub(r"\W", "_", path.stem)
    return f"mr_strut_plugin_{stem}_{digest}"


def _fault(exc: BaseException) -> str:
    """A plug-in's exception as one line.  ``sys.exit()`` at import is a fault too: it would end
    the command with the plug-in's status and no word of why."""
    if isinstance(exc, SystemExit):
        return f"it calls sys.exit({exc.code!r}) at import; a plug-in may not end the program"
    text = " ".join(str(exc).split()) or type(exc).__name__
    return f"{type(exc).__name__}: {text}"


def load_file(path: Path) -> Effect:
    """Import one plug-in file and check it."""
    where = str(path)
    try:
        source = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise PluginError(f"{where}: cannot be read ({exc.__class__.__name__}: "
                          f"{getattr(exc, 'strerror', None) or exc})") from None
    try:
        compile(source, where, "exec")
    except SyntaxError as exc:
        raise PluginError(f"{where}: line {exc.lineno}: syntax error: {exc.msg}") from None
    name = _module_name(path)
    mod = sys.modules.get(name)
    if mod is None:
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None:
            raise PluginError(f"{where}: not a Python module")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        try:
            spec.loader.exec_module(mod)
        except (Exception, SystemExit) as exc:  # noqa: BLE001  (any fault of the user's code is reported, not raised)
            del sys.modules[name]
            raise PluginError(f"{where}: import failed: {_fault(exc)}") from None
    return effect_of_module(mod, where)


def files_of(path: str | Path) -> list[Path]:
    """The plug-in files a ``--effects-from`` path names (a .py file, or a folder's *.py)."""
    p = Path(path)
    if p.is_dir():
        files = sorted(f for f in p.glob("*.py") if not f.name.startswith("_"))
        if not files:
            raise PluginError(f"{p}: a folder with no plug-in (*.py) in it")
        return files
    if not p.exists():
        raise PluginError(f"{p}: no such file or folder")
    if p.suffix != ".py":
        raise PluginError(f"{p}: a plug-in is a .py file or a folder of them")
    return [p]


def entry_point_effects() -> Iterator[tuple[Effect, str]]:
    """(effect, where) of every installed entry point of the group."""
    for ep in sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        dist = getattr(getattr(ep, "dist", None), "name", None)
        where = f"entry point {ep.name} = {ep.value}" + (f" ({dist})" if dist else "")
        try:
            obj = ep.load()
        except SyntaxError as exc:
            raise PluginError(f"{where}: {exc.filename}: line {exc.lineno}: syntax error: {exc.msg}") from None
        except (Exception, SystemExit) as exc:  # noqa: BLE001
            raise PluginError(f"{where}: import failed: {_fault(exc)}") from None
        yield effect_of_module(obj, where), where


def shipped_effects(package: str, path: list[str]) -> Iterator[Effect]:
    """The effects of the package's own folder (modules without EFFECT there are helpers)."""
    import pkgutil

    for info in sorted(pkgutil.iter_modules(path), key=lambda m: m.name):
        if info.name == "base" or info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{package}.{info.name}")
        if getattr(mod, "EFFECT", None) is not None:
            yield effect_of_module(mod, f"{package}.{info.name}")
