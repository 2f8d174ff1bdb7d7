"""Expected, user-facing errors: the CLI prints their message on one line and exits 2."""

from __future__ import annotations


class MagwarpError(Exception):
    """Base class of errors caused by bad input rather than by a bug."""


class ConfigError(MagwarpError):
    """A config key, value or preset that does not exist or does not parse."""


class DeviceError(MagwarpError):
    """A requested device that this machine does not have."""
