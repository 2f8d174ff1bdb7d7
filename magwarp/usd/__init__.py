"""magwarp.usd: the climbing scene and recorded episodes as USD stages (usd-core's ``pxr``).

``pxr`` is imported only when a stage is built (the ``usd`` extra). See docs/usd.md.
"""

from __future__ import annotations

from magwarp.usd.record import Recording, UsdRecorder, world_body_indices, write_recording
from magwarp.usd.scene import (
    BODY_NAMES,
    FOOT_NAMES,
    UsdError,
    body_path,
    build_stage,
    check_usd_path,
    gravity_direction,
    require_pxr,
    robot_geometry,
    write_scene,
)

__all__ = [
    "BODY_NAMES",
    "FOOT_NAMES",
    "Recording",
    "UsdError",
    "UsdRecorder",
    "body_path",
    "build_stage",
    "check_usd_path",
    "gravity_direction",
    "require_pxr",
    "robot_geometry",
    "world_body_indices",
    "write_recording",
    "write_scene",
]
