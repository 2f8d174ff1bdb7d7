"""Expected, user-facing errors: the CLI prints their message on one line and exits 2."""

from __future__ import annotations


class MagwarpError(Exception):
    """Base class of errors caused by bad input rather than by a bug."""


class ConfigError(MagwarpError):
    """A config key, value or preset that does not exist or does not parse."""


class DeviceError(MagwarpError):
    """A requested device that this machine does not have."""


class MissingExtraError(MagwarpError, ImportError):
    """An optional dependency (one of the package's pip extras) that is not installed.

    Also an ImportError, so that code which guards an optional import keeps working."""


def require_extra(extra: str, what: str, *modules: str) -> None:
    """Import ``modules``; if one is missing, raise MissingExtraError naming ``extra``."""
    import importlib

    missing = []
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    if missing:
        raise MissingExtraError(
            f"{what} needs {', '.join(missing)}, not installed here: pip install 'magwarp[{extra}]'"
        )
