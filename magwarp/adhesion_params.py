"""Fitted gap-law parameters: the TOML file that ``--set adhesion.file=PATH`` reads.

Format (written by ``magwarp fit-adhesion``, issue 7)::

    law = "reluctance"        # or "exponential"
    f0_n = 697.0
    g0_mm = 0.36              # reluctance law
    lambda_mm = 0.376         # exponential law
    face_radius_mm = 31.0     # optional, not used by the env yet
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from magwarp.errors import ConfigError

_LAWS = ("reluctance", "exponential")


def load_adhesion_file(path: str | Path) -> dict[str, Any]:
    """Read a fitted-parameter file; returns {law, f0, g0, lam} in SI units (present keys only)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"adhesion.file: no such file {str(p)!r}")
    try:
        data = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"adhesion.file {str(p)!r}: not valid TOML ({exc})") from None
    out: dict[str, Any] = {}
    law = data.get("law")
    if law is not None:
        if law not in _LAWS:
            raise ConfigError(f"adhesion.file: law must be one of {', '.join(_LAWS)}, got {law!r}")
        out["law"] = law
    fields = (("f0_n", "f0", 1.0), ("g0_mm", "g0", 1e-3), ("lambda_mm", "lam", 1e-3))
    for key, name, scale in fields:
        if key in data:
            value = data[key]
            if not isinstance(value, int | float) or value <= 0:
                raise ConfigError(f"adhesion.file: {key} must be a positive number, got {value!r}")
            out[name] = float(value) * scale
    if not out:
        raise ConfigError(f"adhesion.file {str(p)!r}: none of law, f0_n, g0_mm, lambda_mm")
    return out
