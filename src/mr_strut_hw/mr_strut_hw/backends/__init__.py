"""Backends of the hardware node behind one small interface (:class:`~.base.Backend`)."""

from __future__ import annotations

from typing import Any

from ..errors import HwConfigError
from .base import Backend

BACKENDS = ("sim", "nidaq")


def make_backend(name: str, **options: Any) -> Backend:
    """The backend called ``name``; HwConfigError for an unknown name (nidaqmx imported only for nidaq)."""
    if name == "sim":
        from .sim import SimBackend

        return SimBackend(**options)
    if name == "nidaq":
        from .nidaq import NidaqBackend

        return NidaqBackend(**options)
    raise HwConfigError(f"unknown backend '{name}'; choose one of {', '.join(BACKENDS)}")
