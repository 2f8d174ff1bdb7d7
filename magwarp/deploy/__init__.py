"""magwarp.deploy: the control loop a robot computer runs around an exported ONNX policy.

Imports onnxruntime and NumPy only (no warp, no torch)::

    from magwarp.deploy import ClimbRuntime, Measurement
    rt = ClimbRuntime("policy.onnx", epm_rule="hardware")
    rt.reset()
    while running:                          # at rt.control_dt (20 ms)
        out = rt.step(Measurement(q, qd, gravity_b, ang_vel_b, foot_pos_b, command))
        send(out.joint_targets, out.pulses)

See docs/export.md.
"""

from __future__ import annotations

from magwarp.deploy.epm import RULES, EpmRule
from magwarp.deploy.runtime import (
    ClimbRuntime,
    DeployError,
    Measurement,
    OnnxPolicy,
    PolicyInfo,
    SensorNoise,
    StepOutput,
)

__all__ = [
    "RULES",
    "ClimbRuntime",
    "DeployError",
    "EpmRule",
    "Measurement",
    "OnnxPolicy",
    "PolicyInfo",
    "SensorNoise",
    "StepOutput",
]
