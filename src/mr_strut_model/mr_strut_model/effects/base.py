"""The effect plug-in interface.

An effect is one module in this package that defines ``EFFECT = Effect(...)``: its physics
and equations, its parameters (units, bounds, default, provenance), its signature in data,
and numba-compiled *hooks* into the strut model.  The registry discovers modules by itself,
so adding an effect touches one new file and nothing else.

Hooks (all ``@njit(cache=True)``; ``p`` is the flat parameter vector, ``o`` the index of the
effect's first parameter in it, ``y`` the state vector and ``k`` the index of the effect's
first state; base parameters are read through ``mr_strut_model.layout``):

=================  =============================================  ==================================
hook               signature                                      meaning
=================  =============================================  ==================================
``eos_p``          (rho, p, o) -> P_abs                           fluid equation of state (one only)
``eos_rho``        (P_abs, p, o) -> rho                           its inverse
``eos_beta``       (P_abs, p, o) -> beta                          its bulk modulus rho dP/drho
``pressure_floor`` (P_abs, p, o) -> P_abs                         e.g. vapour pressure floor
``gas_exponent``   (p, o) -> n                                    gas law P va^n = C (one only)
``gas_constant``   (y, k, p, o) -> C                              C from the effect's state
``gas_deriv``      (p1_abs, va, y, k, p, o, dy) -> None           writes d/dt of its states
``active_q``       (dpa, tau_y, p, o) -> Q                        active-gap law, forward (one only)
``active_dpa``     (q, tau_y, p, o) -> dpa                        its inverse
``series_dp``      (q, rho, p, o) -> dP                           extra series pressure drop
``series_ddp_dq``  (q, rho, p, o) -> d(dP)/dQ                     its derivative (optional: the
                                                                  valve solve is then analytic)
``parallel_q``     (dp, p, o) -> Q                                parallel flow path 2 -> 1
``inertance``      (p, o) -> I_h [kg/m^4]                         valve flow becomes a state
``force``          (x, xdot, p, o) -> F [N]                       extra strut force
``offset_fluid``   (p, o) -> Pa                                   sensor offset on p_fluid
``offset_gas``     (p, o) -> Pa                                   sensor offset on p_gas
=================  =============================================  ==================================

Every hook must reduce exactly to the baseline when the effect's strength parameter is 0
(or is at its neutral value) -- the tests check this to round-off.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from ..parameter import Parameter

HOOKS = (
    "eos_p", "eos_rho", "eos_beta", "pressure_floor", "gas_exponent", "gas_constant", "gas_deriv",
    "active_q", "active_dpa", "series_dp", "series_ddp_dq", "parallel_q", "inertance", "force", "offset_fluid",
    "offset_gas",
)
# Hooks of which at most one enabled effect may provide an implementation.
EXCLUSIVE = ("eos_p", "gas_exponent", "active_q", "inertance")
CHANNELS = ("p_fluid", "p_gas", "force")


@dataclass(frozen=True)
class StateDecl:
    """An extra state the effect adds to the model."""

    name: str
    unit: str


@dataclass(frozen=True)
class Effect:
    """A physical effect the baseline model leaves out (docs/effects.md)."""

    name: str
    physics: str
    equations: str
    signature: str
    shows_in: tuple[str, ...]
    channels: tuple[str, ...]
    parameters: tuple[Parameter, ...]
    hooks: Mapping[str, Callable[..., Any]]
    states: tuple[StateDecl, ...] = ()
    # initial values of the states, from the parameter set (a ParameterSet) -> list of floats
    init_states: Callable[[Any], list[float]] | None = None
    # the parameter whose zero (or neutral value) switches the effect off; used by diagnosis
    strength: str = ""
    neutral: float = 0.0
    # parameters diagnosis fits when it adds the effect (default: the strength parameter)
    fit: tuple[str, ...] = ()
    reference: str = ""
    # a plausible magnitude on a real strut, {parameter: value (SI)}: the value a twin hides it
    # at, and (its strength) the size of the diagnosis' probe; default: the strength's default
    magnitude: Mapping[str, float] = field(default_factory=dict)
    # effects the standard campaign may confuse it with: {other effect: the experiment that
    # separates the two} (read by the diagnosis when it reports an ambiguity)
    confused_with: Mapping[str, str] = field(default_factory=dict)
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        unknown = set(self.hooks) - set(HOOKS)
        if unknown:
            raise ValueError(f"effect {self.name}: unknown hooks {sorted(unknown)}")
        if "series_ddp_dq" in self.hooks and "series_dp" not in self.hooks:
            raise ValueError(f"effect {self.name}: series_ddp_dq without series_dp")
        bad = set(self.channels) - set(CHANNELS)
        if bad:
            raise ValueError(f"effect {self.name}: unknown channels {sorted(bad)}")
        names = {p.name for p in self.parameters}
        if self.strength and self.strength not in names:
            raise ValueError(f"effect {self.name}: strength '{self.strength}' is not a parameter")
        unknown_mag = set(self.magnitude) - names
        if unknown_mag:
            raise ValueError(f"effect {self.name}: magnitude of unknown parameter(s) {sorted(unknown_mag)}")

    @property
    def fitted(self) -> tuple[str, ...]:
        return self.fit or ((self.strength,) if self.strength else ())
