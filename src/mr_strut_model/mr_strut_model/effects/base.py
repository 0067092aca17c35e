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
``yield_stress``   (cur, p, o) -> tau_ss [Pa]                     yield-stress curve tau_ss(I) [A]
                                                                  that Eq 7 lags (one only)
``viscosity``      (mu0, tau_y, p2_abs, p1_abs, p, o) -> mu       plastic viscosity [Pa s] of the
                                                                  gap's fluid (one only)
``gap``            (h0, tau_y, p2_abs, p1_abs, p, o) -> h         the gap [m] (one only)
``compliance``     (ch, P_abs, p, o) -> (dV, C)                   chamber ch's (1, 2) wall: extra
                                                                  volume [m^3], 0 at Pa0, and
                                                                  C = d dV / dP [m^3/Pa] (summed)
``sensor_fluid``   (v, y, k, p, o, dy) -> measured                transducer on p_fluid [Pa gauge]:
                                                                  writes d/dt of its states
``sensor_gas``     (v, y, k, p, o, dy) -> measured                ... on p_gas [Pa gauge]
``sensor_force``   (v, y, k, p, o, dy) -> measured                ... on the force [N]
=================  =============================================  ==================================

The gap's laws.  ``yield_stress`` replaces tau_ss(I) = tau_sat tanh(|I| / i_sat) (the lag of
Eq 7 still applies).  ``gap`` and ``viscosity`` are evaluated once per model evaluation, with
the yield stress tau_y [Pa] (the field's state, Eq 7) and both chambers' absolute pressures
[Pa] (the gap's wall sees P2 at its inlet and P1 at its outlet): a pressure-opened gap, a
field-dependent or piezoviscous plastic viscosity.  ``h0`` [m] and ``mu0`` [Pa s] are the
parameter set's values; the result replaces them everywhere in that evaluation, for every
section of the gap (active and inactive: the same fluid and the same gap) and in every other
hook (an effect's ``active_q`` or ``series_dp`` that reads ``p[P_H]``, ``p[P_MU]`` sees the
effective value).  The gap is set first, so a viscosity law that reads ``p[P_H]`` sees it.

``compliance``: the walls of chamber 1 or 2 give way with pressure, adding dV(P) to the
chamber's volume (dV = 0 at the charge pressure Pa0 = ``p[P_PA0]``, where ``v10_m3``,
``v20_m3`` are defined); the effects' volumes and compliances add.  Chamber 2's pressure
becomes implicit, m2 = rho(P2) (v2 + dV2(P2)), solved by Newton.

Sensors.  ``sensor_<channel>`` maps the true value v of the channel (gauge pressures, force
with the extra forces) to the measured one.  Each sensor hook is called in every evaluation and
must write the derivative of every one of its states, dy[k + j], on every call (dy is not
cleared): the kernel integrates them with the strut's states (RK4 or AB2), so a transducer lag
is a state like the gas temperature.  The sensors of a channel chain in effect order (the
measured value of one is the input of the next); ``offset_fluid``/``offset_gas`` add to the
result.  A lag's time constant must exceed the internal step (RK4 is stable for h < 2.78 tau,
AB2 for h < tau; ``strut.half_pole_step_s`` does not know it).  The sensors change the
measured channels only: the physics, and the force's terms, use the true pressures.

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
    "offset_gas", "yield_stress", "viscosity", "gap", "compliance", "sensor_fluid", "sensor_gas", "sensor_force",
)
# Hooks of which at most one enabled effect may provide an implementation.
EXCLUSIVE = ("eos_p", "gas_exponent", "active_q", "inertance", "yield_stress", "viscosity", "gap")
# Hooks that integrate the effect's states (write their derivatives, or advance them): an effect
# with states needs one of them, or its states' derivatives would be whatever dy held.
STATE_HOOKS = ("gas_deriv", "inertance", "sensor_fluid", "sensor_gas", "sensor_force")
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
        if self.states and not set(self.hooks) & set(STATE_HOOKS):
            raise ValueError(f"effect {self.name}: states but no hook that integrates them "
                             f"({', '.join(STATE_HOOKS)})")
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
