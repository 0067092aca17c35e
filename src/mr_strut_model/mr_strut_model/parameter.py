"""Declarations of parameters and the error bad parameter input raises.

A leaf module (no imports from the package): the effect plug-ins declare their parameters with
:class:`Parameter`, and ``params`` (parameter sets and files) builds on the same class, without an
import cycle between the two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

PROVENANCES = ("paper", "derived", "assumed")


class ConfigError(ValueError):
    """Bad parameter input; the message is one line naming the key and the problem."""


@dataclass(frozen=True)
class Parameter:
    """Declaration of one scalar parameter (SI units)."""

    name: str
    unit: str
    default: float
    lower: float
    upper: float
    provenance: str
    doc: str = ""
    # the outputs are linear in it (an additive offset): a refit takes its Gauss-Newton step in
    # full, with no trust region, so its size does not limit how far one step goes
    linear: bool = False
    # the range a real strut's value is expected in (SI), narrower than the fit's bounds: a named
    # effect fitted outside it fits, but is likely standing in for other physics (None: no claim)
    plausible: tuple[float, float] | None = None

    def check(self, value: Any, source: str = "") -> float:
        where = f"{source}: " if source else ""
        allowed = f"allowed [{self.lower:g}, {self.upper:g}] {self.unit}"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}parameter '{self.name}' = {value!r} is not a number; {allowed}")
        v = float(value)
        if not math.isfinite(v):
            raise ConfigError(f"{where}parameter '{self.name}' = {v} is not finite; {allowed}")
        if v < self.lower or v > self.upper:
            raise ConfigError(f"{where}parameter '{self.name}' = {v:g} is out of bounds; {allowed}")
        return v


__all__ = ["PROVENANCES", "ConfigError", "Parameter"]
