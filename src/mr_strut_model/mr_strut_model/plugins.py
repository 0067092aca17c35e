"""Effect plug-ins from outside the package, loaded and checked against the model.

The registry (``effects``) finds and checks plug-ins without running the model; this module,
above the model in the package's layering, adds what needs it:

* :func:`load_from`: the plug-ins of ``--effects-from PATH`` (a ``.py`` file or a folder of them),
  the observer's ``effects_from`` and the twin's ``truth.effects_from``;
* :func:`check_installed`: the effects that installed distributions declare through the
  entry-point group ``mr_strut_model.effects``, checked once per process before a command uses
  them;
* :func:`check_neutral`: a plug-in from outside must give the baseline model at its neutral value.

Every fault is a :class:`~mr_strut_model.effects.PluginError`: one line naming the file or entry
point and the fault (exit status 2 from the command line).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .effects import Effect, PluginError, _loader, external_effects, get_effect, register, unregister
from .parameter import ConfigError
from .params import load_parameter_set
from .strut import StrutModel

# neutral means "the baseline to round-off": a relative difference above this is a fault
NEUTRAL_RTOL = 1e-7

_loaded_files: dict[Path, str] = {}   # resolved file -> effect name
_checked: set[str] = set()            # external effects found neutral in this process


def check_neutral(eff: Effect, where: str) -> None:
    """Refuse an effect that does not give the baseline model at its neutral value: a short
    stroke at 0 and 1 A, simulated with and without it, must agree to NEUTRAL_RTOL of each
    channel's span."""
    if not eff.strength:
        raise PluginError(f"{where}: effect {eff.name}: declares no strength parameter (the one whose "
                          "neutral value switches it off)")
    t = np.arange(0.0, 0.12, 1e-4)
    x = 0.01 * (1.0 - np.cos(2.0 * np.pi * 8.0 * t))
    v = np.gradient(x, t)
    cur = np.where(t < 0.06, 0.0, 1.0)
    base_ps = load_parameter_set("identified")
    with_ps = base_ps.with_effects([eff.name])
    with_ps.values[eff.strength] = float(eff.neutral)
    try:
        a = StrutModel(base_ps).simulate(t, x, v, cur)
        b = StrutModel(with_ps).simulate(t, x, v, cur)
    except ConfigError:
        raise
    except (Exception, SystemExit) as exc:  # noqa: BLE001  (the plug-in's hooks fail inside the model)
        text = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise PluginError(f"{where}: effect {eff.name}: the model fails with it: {type(exc).__name__}: {text}"
                          ) from None
    for ch in ("p_fluid", "p_gas", "force"):
        ya, yb = np.asarray(a.channel(ch)), np.asarray(b.channel(ch))
        span = float(np.ptp(ya)) or 1.0
        worst = float(np.max(np.abs(ya - yb))) if ya.size else 0.0
        if not np.isfinite(worst) or worst > NEUTRAL_RTOL * span:
            raise PluginError(f"{where}: effect {eff.name}: not neutral at {eff.strength} = {eff.neutral:g}: "
                              f"{ch} differs from the baseline by {worst:.3g} (span {span:.3g})")
    _checked.add(eff.name)


def check_installed() -> None:
    """Check the neutrality of every effect from outside the package not checked yet."""
    for name, where in external_effects().items():
        if name not in _checked:
            check_neutral(get_effect(name), where)


def load_from(paths: Sequence[str | Path]) -> list[str]:
    """Register and check the plug-ins of each path (a .py file or a folder of them); returns the
    names of the effects the paths hold (those already loaded too).  A broken plug-in raises
    PluginError and registers nothing of that call."""
    names: list[str] = []
    new: list[tuple[Effect, str]] = []
    keys: list[Path] = []
    for p in paths:
        for f in _loader.files_of(p):
            key = f.resolve()
            if key in _loaded_files:
                names.append(_loaded_files[key])
                continue
            new.append((_loader.load_file(f), str(f)))
            keys.append(key)
    register(new)
    try:
        for eff, where in new:
            check_neutral(eff, where)
    except PluginError:
        unregister([e.name for e, _w in new])
        raise
    for (eff, _where), key in zip(new, keys):
        _loaded_files[key] = eff.name
        names.append(eff.name)
    return list(dict.fromkeys(names))


def unload(names: Sequence[str]) -> None:
    """Forget plug-ins :func:`load_from` registered (a test's, or a long-running tool's), so that
    later diagnoses no longer consider them."""
    unregister(list(names))
    for key in [k for k, n in _loaded_files.items() if n in names]:
        del _loaded_files[key]
    _checked.difference_update(names)


__all__ = ["load_from", "unload", "check_installed", "check_neutral", "NEUTRAL_RTOL"]
