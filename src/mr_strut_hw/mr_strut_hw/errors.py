"""Errors of the hardware package; each message is one line naming the file/topic and the problem."""

from __future__ import annotations

from mr_strut_model.params import ConfigError


class HwConfigError(ConfigError):
    """Bad configuration of the hardware node, its backends or the campaign (exit status 2)."""


class BackendError(RuntimeError):
    """A backend failed while running (DAQ read error, missing driver)."""
