"""Episode termination on device (twin: ``magwarp.kernels.reference.termination``).

One kernel (dim = W) evaluates the shared "fell" criterion, the 5 s "stuck" rule and the
time-out, updates the all-four-attached timer, and writes a cause code per world. See the
twin's module docstring and docs/rewards.md for the codes and thresholds.
"""

from __future__ import annotations

import warp as wp

from .reference.termination import (
    CAUSE_BASE_CONTACT,
    CAUSE_FALL_SPEED,
    CAUSE_HEIGHT,
    CAUSE_NAMES,
    CAUSE_NON_FINITE,
    CAUSE_NONE,
    CAUSE_STUCK,
    CAUSE_TILT,
    CAUSE_TIME_OUT,
    FELL_CAUSES,
    TerminationParams,
)

__all__ = [
    "CAUSE_BASE_CONTACT",
    "CAUSE_FALL_SPEED",
    "CAUSE_HEIGHT",
    "CAUSE_NAMES",
    "CAUSE_NONE",
    "CAUSE_NON_FINITE",
    "CAUSE_STUCK",
    "CAUSE_TILT",
    "CAUSE_TIME_OUT",
    "FELL_CAUSES",
    "TerminationParams",
    "check_termination",
]


@wp.func
def _fell_cause(
    pos: wp.vec3,
    vel: wp.vec3,
    g: wp.vec3,
    up: wp.vec3,
    min_z: wp.float32,
    finite: wp.int32,
    max_fall_speed: wp.float32,
    max_height: wp.float32,
    max_tilt: wp.float32,
    contact_tol: wp.float32,
) -> wp.int32:
    if (
        finite == 0
        or not wp.isfinite(pos)
        or not wp.isfinite(vel)
        or not wp.isfinite(up)
        or not wp.isfinite(min_z)
    ):
        return 5
    gn = wp.length(g)
    speed = wp.float32(0.0)
    if gn > 0.0:
        speed = wp.dot(vel, g) / gn
    if speed > max_fall_speed:
        return 1
    if pos[2] > max_height:
        return 2
    tilt = wp.atan2(wp.sqrt(up[0] * up[0] + up[1] * up[1]), up[2])
    if tilt > max_tilt:
        return 3
    if min_z <= contact_tol:
        return 4
    return 0


@wp.kernel
def _termination_kernel(
    base_pos: wp.array(dtype=wp.vec3),
    base_lin_vel: wp.array(dtype=wp.vec3),
    gravity: wp.array(dtype=wp.vec3),
    base_up: wp.array(dtype=wp.vec3),
    base_min_z: wp.array(dtype=wp.float32),
    state_finite: wp.array(dtype=wp.int32),
    attached: wp.array2d(dtype=wp.int32),
    command: wp.array(dtype=wp.vec3),
    dt: wp.float32,
    episode_time: wp.array(dtype=wp.float32),
    horizon: wp.float32,
    max_fall_speed: wp.float32,
    max_height: wp.float32,
    max_tilt: wp.float32,
    contact_tol: wp.float32,
    stuck_time: wp.float32,
    min_release_time: wp.float32,
    all_attached_time: wp.array(dtype=wp.float32),
    release_time: wp.array(dtype=wp.float32),
    fell: wp.array(dtype=wp.int32),
    stuck: wp.array(dtype=wp.int32),
    time_out: wp.array(dtype=wp.int32),
    done: wp.array(dtype=wp.int32),
    cause: wp.array(dtype=wp.int32),
):
    w = wp.tid()
    code = _fell_cause(
        base_pos[w],
        base_lin_vel[w],
        gravity[w],
        base_up[w],
        base_min_z[w],
        state_finite[w],
        max_fall_speed,
        max_height,
        max_tilt,
        contact_tol,
    )

    all4 = wp.int32(1)
    for i in range(4):
        if attached[w, i] == 0:
            all4 = 0
    timer = all_attached_time[w] + dt
    release = wp.float32(0.0)
    if all4 == 0:
        release = release_time[w] + dt
        if release + 0.5 * dt > min_release_time:
            timer = 0.0
    all_attached_time[w] = timer
    release_time[w] = release

    cmd = command[w]
    moving = wp.int32(1)
    if cmd[0] == 0.0 and cmd[1] == 0.0 and cmd[2] == 0.0:
        moving = 0

    f = wp.int32(0)
    s = wp.int32(0)
    t = wp.int32(0)
    if code != 0:
        f = 1
    elif timer > stuck_time and moving != 0:
        s = 1
        code = 6
    elif episode_time[w] >= horizon:
        t = 1
        code = 7
    fell[w] = f
    stuck[w] = s
    time_out[w] = t
    done[w] = f | s | t
    cause[w] = code


def check_termination(
    base_pos: wp.array,
    base_lin_vel: wp.array,
    gravity: wp.array,
    base_up: wp.array,
    base_min_z: wp.array,
    state_finite: wp.array,
    attached: wp.array,
    command: wp.array,
    all_attached_time: wp.array,
    dt: float,
    episode_time: wp.array,
    horizon: float,
    fell: wp.array,
    stuck: wp.array,
    time_out: wp.array,
    done: wp.array,
    cause: wp.array,
    params: TerminationParams | None = None,
    release_time: wp.array | None = None,
) -> None:
    """Evaluate fell / stuck / time-out for all W worlds (one launch, dim = W).

    Args:
        base_pos: (W,) vec3 base position, world-local [m]; z = height above the surface.
        base_lin_vel: (W,) vec3 base linear velocity in world [m/s].
        gravity: (W,) vec3 per-world gravity [m/s^2]; speed along gravity =
            dot(v, g/|g|), positive = falling (skipped for a zero vector).
        base_up: (W,) vec3 base body z-axis in world.
        base_min_z: (W,) float32 lowest point of the base collision box above the surface
            [m]; touching if <= params.base_contact_tol.
        state_finite: (W,) int32, 1 if all of that world's state is finite (the kernel
            also checks its own vector inputs).
        attached: (W, 4) int32, 1 = foot attached (EPM ON and the draw succeeded).
        command: (W,) vec3 velocity command; exactly (0, 0, 0) never triggers stuck.
        all_attached_time: (W,) float32 state [s], updated in place: + dt while all four
            feet are attached, 0 once a foot has been unattached for
            params.min_release_time (at once by default; the env zeroes it at a reset).
        dt: time between checks [s] (the control period); fixed configuration.
        episode_time: (W,) float32 elapsed episode time at the end of this step [s].
        horizon: episode length [s]; time_out if episode_time >= horizon.
        fell, stuck, time_out, done, cause: (W,) int32 outputs; the flags are exclusive
            (fell first, then stuck, then time_out), cause codes as CAUSE_NAMES.
        params: thresholds (default TerminationParams()).
        release_time: (W,) float32 state [s], updated in place: how long a foot has been
            unattached (0 while all four are attached). Needed when
            params.min_release_time > 0; None = a zeroed scratch array.
    """
    p = params or TerminationParams()
    if release_time is None:
        if p.min_release_time > 0.0:
            raise ValueError("min_release_time > 0 needs the release_time state array")
        release_time = wp.zeros(base_pos.shape[0], dtype=wp.float32, device=base_pos.device)
    wp.launch(
        _termination_kernel,
        dim=base_pos.shape[0],
        inputs=[
            base_pos,
            base_lin_vel,
            gravity,
            base_up,
            base_min_z,
            state_finite,
            attached,
            command,
            float(dt),
            episode_time,
            float(horizon),
            float(p.max_fall_speed),
            float(p.max_height),
            float(p.max_tilt),
            float(p.base_contact_tol),
            float(p.stuck_time),
            float(p.min_release_time),
        ],
        outputs=[all_attached_time, release_time, fell, stuck, time_out, done, cause],
        device=base_pos.device,
    )
