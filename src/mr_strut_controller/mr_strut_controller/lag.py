"""Compensation of the yield-stress lag G(s) = 1 / (tau_m s + 1), tau_m = 1.8 ms (Eq 7).

The yield stress follows the steady value of the commanded current, tau_ss(I), through a
first-order lag.  With the command held between control updates (zero-order hold, period T)
the lag is exactly, per update,

    tau[k+1] = p tau[k] + (1 - p) u[k],      p = exp(-T / tau_m)                   (Eq 7, ZOH)

where u = tau_ss(I) is the yield stress the command asks for.  The compensator keeps an
internal copy m of tau (propagated with the commands actually sent, after clamping and rate
limiting, so it never winds up) and chooses the command that brings m to the target r within
a horizon H:

    u[k] = m[k] + (r[k] - m[k]) / g,          g = 1 - exp(-H / tau_m)

H = T is the deadbeat inverse (tau reaches r one update later); a longer H trades speed for
less amplification of noise and of the feedback term.  With T fixed and no saturation this is
the linear filter

    C(z) = (1 / g) (1 - p z^-1) / (1 - q z^-1),   q = 1 - (1 - p) / g   (H = T: q = 0)

a lead whose zero cancels the sampled lag pole p and whose pole q sets the compensated speed:
C(z) G(z) = (1 - q) z^-1 / (1 - q z^-1) with G(z) = (1 - p) z^-1 / (1 - p z^-1).
:func:`frequency_response` evaluates both so the tests can check the phase recovered.

ROS-free; SI units (tau in Pa, times in s).
"""

from __future__ import annotations

import math

import numpy as np


class LagCompensator:
    """Model-based inverse of the first-order yield-stress lag (see module docstring)."""

    def __init__(self, tau_m_s: float = 1.8e-3, horizon_s: float = 1.0e-3, enabled: bool = True,
                 tau0_pa: float = 0.0):
        if tau_m_s <= 0.0 or horizon_s <= 0.0:
            raise ValueError("lag compensator: tau_m_s and horizon_s must be > 0")
        self.tau_m_s = float(tau_m_s)
        self.horizon_s = float(horizon_s)
        self.enabled = bool(enabled)
        self.gain = 1.0 / (1.0 - math.exp(-self.horizon_s / self.tau_m_s))
        self.m_pa = float(tau0_pa)       # internal model of the actual yield stress [Pa]
        self._u_pa = float(tau0_pa)      # steady yield stress of the command last sent [Pa]

    def reset(self, tau_pa: float) -> None:
        self.m_pa = float(tau_pa)
        self._u_pa = float(tau_pa)

    def advance(self, dt_s: float) -> float:
        """Propagate the internal model over dt_s with the last command held (Eq 7, ZOH)."""
        if dt_s > 0.0:
            p = math.exp(-dt_s / self.tau_m_s)
            self.m_pa = p * self.m_pa + (1.0 - p) * self._u_pa
        return self.m_pa

    def command(self, target_pa: float) -> float:
        """Yield stress to command [Pa] so that tau reaches target_pa (before limits)."""
        if not self.enabled:
            return target_pa
        return self.m_pa + (target_pa - self.m_pa) * self.gain

    def sent(self, tau_cmd_pa: float) -> None:
        """Record the yield stress of the command actually sent (after clamp / rate limit)."""
        self._u_pa = float(tau_cmd_pa)


def frequency_response(freq_hz: np.ndarray, period_s: float, tau_m_s: float = 1.8e-3,
                       horizon_s: float = 1.0e-3) -> dict[str, np.ndarray]:
    """Discrete-time responses at freq_hz of the lag G, the compensator C and C G.

    Returns complex arrays ``G``, ``C``, ``CG`` and ``G_continuous`` (1/(j w tau_m + 1)).
    """
    w = 2.0 * np.pi * np.asarray(freq_hz, dtype=float)
    zi = np.exp(-1j * w * period_s)            # z^-1 on the unit circle
    p = math.exp(-period_s / tau_m_s)
    g = 1.0 - math.exp(-horizon_s / tau_m_s)
    q = p + (1.0 - 1.0 / g) * (1.0 - p)
    G = (1.0 - p) * zi / (1.0 - p * zi)
    C = (1.0 / g) * (1.0 - p * zi) / (1.0 - q * zi)
    return {"G": G, "C": C, "CG": C * G, "G_continuous": 1.0 / (1j * w * tau_m_s + 1.0)}
