"""Robot model files shipped with magwarp (package data)."""

from __future__ import annotations

from pathlib import Path

ASSETS_DIR = Path(__file__).resolve().parent


def asset_path(name: str) -> Path:
    """Absolute path of a shipped asset file, e.g. ``asset_path("marvel.xml")``."""
    return ASSETS_DIR / name
