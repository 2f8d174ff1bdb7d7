"""Warp kernels that turn Newton's state into the quantities the env's other kernels use.

Batched over worlds; the NumPy twins are in :mod:`magwarp.kernels.reference.state`.
Conventions: the surface is z = 0 with normal +z; velocities in the *heading frame* have x
along the base's forward axis projected on the surface, z along the surface normal.
"""

from __future__ import annotations

import warp as wp

__all__ = [
    "delayed_targets",
    "estimate_torque",
    "measure",
    "process_actions",
    "reset_joint_state",
    "write_feedforward",
]


@wp.func
def _heading_x(q: wp.quat) -> wp.vec3:
    fwd = wp.quat_rotate(q, wp.vec3(1.0, 0.0, 0.0))
    hx = wp.vec3(fwd[0], fwd[1], 0.0)
    n = wp.length(hx)
    if n > 1.0e-6:
        return hx / n
    return wp.vec3(1.0, 0.0, 0.0)


@wp.func
def _to_heading(v: wp.vec3, hx: wp.vec3) -> wp.vec3:
    hy = wp.vec3(-hx[1], hx[0], 0.0)
    return wp.vec3(wp.dot(v, hx), wp.dot(v, hy), v[2])


@wp.func
def _finite3(v: wp.vec3) -> int:
    if wp.isfinite(v[0]) and wp.isfinite(v[1]) and wp.isfinite(v[2]):
        return 1
    return 0


@wp.kernel
def _measure_base_kernel(
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    base_body: wp.array[wp.int32],
    base_half_extents: wp.vec3,
    gravity: wp.array[wp.vec3],
    base_pos: wp.array[wp.vec3],
    base_lin_vel_w: wp.array[wp.vec3],
    base_lin_vel_h: wp.array[wp.vec3],
    base_ang_vel_h: wp.array[wp.vec3],
    base_up: wp.array[wp.vec3],
    base_min_z: wp.array[wp.float32],
    gravity_b: wp.array[wp.vec3],
    ang_vel_b: wp.array[wp.vec3],
    finite: wp.array[wp.int32],
):
    w = wp.tid()
    b = base_body[w]
    X = body_q[b]
    p = wp.transform_get_translation(X)
    q = wp.transform_get_rotation(X)
    qd = body_qd[b]
    v = wp.spatial_top(qd)
    om = wp.spatial_bottom(qd)
    hx = _heading_x(q)
    base_pos[w] = p
    base_lin_vel_w[w] = v
    base_lin_vel_h[w] = _to_heading(v, hx)
    base_ang_vel_h[w] = _to_heading(om, hx)
    base_up[w] = wp.quat_rotate(q, wp.vec3(0.0, 0.0, 1.0))
    g = gravity[w]
    gn = wp.length(g)
    gdir = wp.vec3(0.0, 0.0, -1.0)
    if gn > 1.0e-9:
        gdir = g / gn
    gravity_b[w] = wp.quat_rotate_inv(q, gdir)
    ang_vel_b[w] = wp.quat_rotate_inv(q, om)
    zmin = float(1.0e9)  # noqa: UP018 (a Warp loop variable must be declared dynamic)
    for i in range(8):
        sx = float(2 * (i // 4) - 1)
        sy = float(2 * ((i // 2) % 2) - 1)
        sz = float(2 * (i % 2) - 1)
        c = p + wp.quat_rotate(
            q,
            wp.vec3(
                sx * base_half_extents[0], sy * base_half_extents[1], sz * base_half_extents[2]
            ),
        )
        zmin = wp.min(zmin, c[2])
    base_min_z[w] = zmin
    ok = _finite3(p) * _finite3(v) * _finite3(om)
    if not (wp.isfinite(q[0]) and wp.isfinite(q[1]) and wp.isfinite(q[2]) and wp.isfinite(q[3])):
        ok = 0
    finite[w] = ok


@wp.kernel
def _measure_feet_kernel(
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    body_com: wp.array[wp.vec3],
    base_body: wp.array[wp.int32],
    foot_body: wp.array2d[wp.int32],
    face_center: wp.vec3,
    foot_pos_b: wp.array2d[wp.vec3],
    foot_z: wp.array2d[wp.float32],
    foot_vel: wp.array2d[wp.vec3],
    finite: wp.array[wp.int32],
):
    w, j = wp.tid()
    Xb = body_q[base_body[w]]
    pb = wp.transform_get_translation(Xb)
    qb = wp.transform_get_rotation(Xb)
    f = foot_body[w, j]
    X = body_q[f]
    c = wp.transform_point(X, face_center)
    com = wp.transform_point(X, body_com[f])
    qd = body_qd[f]
    v = wp.spatial_top(qd) + wp.cross(wp.spatial_bottom(qd), c - com)
    foot_pos_b[w, j] = wp.quat_rotate_inv(qb, c - pb)
    foot_z[w, j] = c[2]
    foot_vel[w, j] = v
    if _finite3(c) * _finite3(v) == 0:
        finite[w] = 0


@wp.kernel
def _measure_joints_kernel(
    joint_q: wp.array[wp.float32],
    joint_qd: wp.array[wp.float32],
    q_idx: wp.array2d[wp.int32],
    qd_idx: wp.array2d[wp.int32],
    qd_prev: wp.array2d[wp.float32],
    inv_control_dt: float,
    q: wp.array2d[wp.float32],
    qd: wp.array2d[wp.float32],
    qdd: wp.array2d[wp.float32],
    finite: wp.array[wp.int32],
):
    w, k = wp.tid()
    qv = joint_q[q_idx[w, k]]
    qdv = joint_qd[qd_idx[w, k]]
    q[w, k] = qv
    qd[w, k] = qdv
    qdd[w, k] = (qdv - qd_prev[w, k]) * inv_control_dt
    if not (wp.isfinite(qv) and wp.isfinite(qdv)):
        finite[w] = 0


def measure(
    body_q: wp.array,
    body_qd: wp.array,
    body_com: wp.array,
    base_body: wp.array,
    foot_body: wp.array,
    face_center: wp.vec3,
    base_half_extents: wp.vec3,
    joint_q: wp.array,
    joint_qd: wp.array,
    q_idx: wp.array,
    qd_idx: wp.array,
    qd_prev: wp.array,
    gravity: wp.array,
    control_dt: float,
    out: dict[str, wp.array],
) -> None:
    """Base, foot and joint quantities of every world, written into the arrays of ``out``.

    ``out`` holds preallocated arrays named as in
    :func:`magwarp.kernels.reference.state.measure_ref`'s result: base_pos, base_lin_vel_w,
    base_lin_vel_h, base_ang_vel_h, base_up, base_min_z, gravity_b (unit gravity direction
    in the base frame), ang_vel_b, foot_pos_b (face centres in the base frame, W x 4),
    foot_z (face-centre heights [m]), foot_vel (face-centre velocities, world), q, qd, qdd
    (finite difference over ``control_dt`` from ``qd_prev``) and finite (1 if the world's
    state is finite).
    """
    num_worlds = base_body.shape[0]
    device = body_q.device
    wp.launch(
        _measure_base_kernel,
        dim=num_worlds,
        inputs=[body_q, body_qd, base_body, base_half_extents, gravity],
        outputs=[
            out["base_pos"], out["base_lin_vel_w"], out["base_lin_vel_h"], out["base_ang_vel_h"],
            out["base_up"], out["base_min_z"], out["gravity_b"], out["ang_vel_b"], out["finite"],
        ],
        device=device,
    )  # fmt: skip
    wp.launch(
        _measure_feet_kernel,
        dim=foot_body.shape,
        inputs=[body_q, body_qd, body_com, base_body, foot_body, face_center],
        outputs=[out["foot_pos_b"], out["foot_z"], out["foot_vel"], out["finite"]],
        device=device,
    )
    wp.launch(
        _measure_joints_kernel,
        dim=q_idx.shape,
        inputs=[joint_q, joint_qd, q_idx, qd_idx, qd_prev, 1.0 / control_dt],
        outputs=[out["q"], out["qd"], out["qdd"], out["finite"]],
        device=device,
    )


@wp.kernel
def _process_actions_kernel(
    actions: wp.array2d[wp.float32],
    nominal_q: wp.array[wp.float32],
    action_scale: float,
    action_clip: float,
    act: wp.array2d[wp.float32],
    act_prev: wp.array2d[wp.float32],
    act_prev2: wp.array2d[wp.float32],
    magnet: wp.array2d[wp.float32],
    target: wp.array2d[wp.float32],
    target_prev: wp.array2d[wp.float32],
    target_hist: wp.array3d[wp.float32],
):
    w, k = wp.tid()
    a = actions[w, k]
    act_prev2[w, k] = act_prev[w, k]
    act_prev[w, k] = act[w, k]
    act[w, k] = a
    target_prev[w, k] = target[w, k]
    t = nominal_q[k] + action_scale * wp.clamp(a, -action_clip, action_clip)
    target[w, k] = t
    target_hist[w, 1, k] = target_hist[w, 0, k]
    target_hist[w, 0, k] = t
    if k < 4:
        magnet[w, k] = actions[w, 12 + k]


def process_actions(
    actions: wp.array,
    nominal_q: wp.array,
    action_scale: float,
    action_clip: float,
    act: wp.array,
    act_prev: wp.array,
    act_prev2: wp.array,
    magnet: wp.array,
    target: wp.array,
    target_prev: wp.array,
    target_hist: wp.array,
) -> None:
    """Split (W, 16) policy actions into joint targets [rad] and magnet commands.

    Shifts the raw-action history (act -> act_prev -> act_prev2), keeps the previous
    target for the action delay, and pushes the new target into ``target_hist``
    (W, 2, 12: index 0 is the newest).
    """
    wp.launch(
        _process_actions_kernel,
        dim=act.shape,
        inputs=[actions, nominal_q, action_scale, action_clip],
        outputs=[act, act_prev, act_prev2, magnet, target, target_prev, target_hist],
        device=actions.device,
    )


@wp.kernel
def _delayed_targets_kernel(
    substep: int,
    delay_steps: wp.array[wp.int32],
    target: wp.array2d[wp.float32],
    target_prev: wp.array2d[wp.float32],
    q_idx: wp.array2d[wp.int32],
    joint_target_q: wp.array[wp.float32],
    applied: wp.array2d[wp.float32],
):
    w, k = wp.tid()
    t = target_prev[w, k]
    if substep >= delay_steps[w]:
        t = target[w, k]
    joint_target_q[q_idx[w, k]] = t
    applied[w, k] = t


def delayed_targets(
    substep: int,
    delay_steps: wp.array,
    target: wp.array,
    target_prev: wp.array,
    q_idx: wp.array,
    joint_target_q: wp.array,
    applied: wp.array,
) -> None:
    """Write the joint targets in force at physics ``substep`` into Newton's control.

    A world's new target takes effect once ``substep >= delay_steps[w]`` (the action
    delay at physics-step resolution); before that the previous target holds.
    """
    wp.launch(
        _delayed_targets_kernel,
        dim=target.shape,
        inputs=[substep, delay_steps, target, target_prev, q_idx],
        outputs=[joint_target_q, applied],
        device=target.device,
    )


@wp.kernel
def _estimate_torque_kernel(
    target: wp.array2d[wp.float32],
    q: wp.array2d[wp.float32],
    qd: wp.array2d[wp.float32],
    kp: wp.array[wp.float32],
    kd: wp.array[wp.float32],
    ff: wp.array2d[wp.float32],
    limit: float,
    tau: wp.array2d[wp.float32],
):
    w, k = wp.tid()
    t = kp[w] * (target[w, k] - q[w, k]) - kd[w] * qd[w, k]
    tau[w, k] = wp.clamp(wp.clamp(t, -limit, limit) + ff[w, k], -limit, limit)


def estimate_torque(
    target: wp.array,
    q: wp.array,
    qd: wp.array,
    kp: wp.array,
    kd: wp.array,
    ff: wp.array,
    limit: float,
    tau: wp.array,
) -> None:
    """Joint torque [N m] of the implicit PD plus feed-forward, clamped to the limit."""
    wp.launch(
        _estimate_torque_kernel,
        dim=tau.shape,
        inputs=[target, q, qd, kp, kd, ff, limit],
        outputs=[tau],
        device=tau.device,
    )


@wp.kernel
def _write_feedforward_kernel(
    ff: wp.array2d[wp.float32],
    qd_idx: wp.array2d[wp.int32],
    limit: float,
    joint_f: wp.array[wp.float32],
):
    w, k = wp.tid()
    joint_f[qd_idx[w, k]] = wp.clamp(ff[w, k], -limit, limit)


def write_feedforward(ff: wp.array, qd_idx: wp.array, limit: float, joint_f: wp.array) -> None:
    """Copy (W, 12) feed-forward joint torques [N m], clamped, into Newton's ``joint_f``."""
    wp.launch(
        _write_feedforward_kernel,
        dim=ff.shape,
        inputs=[ff, qd_idx, limit],
        outputs=[joint_f],
        device=ff.device,
    )


@wp.kernel
def _reset_joint_state_kernel(
    mask: wp.array[wp.int32],
    template_q: wp.array[wp.float32],
    coords_per_world: int,
    dofs_per_world: int,
    base_height: float,
    yaw_range: float,
    uniforms: wp.array2d[wp.float32],
    joint_q: wp.array[wp.float32],
    joint_qd: wp.array[wp.float32],
    qd_prev: wp.array2d[wp.float32],
    fk_mask: wp.array[wp.bool],
):
    w = wp.tid()
    if mask[w] == 0:
        fk_mask[w] = False
        return
    fk_mask[w] = True
    c0 = w * coords_per_world
    for c in range(coords_per_world):
        joint_q[c0 + c] = template_q[c]
    d0 = w * dofs_per_world
    for d in range(dofs_per_world):
        joint_qd[d0 + d] = 0.0
    for k in range(12):
        qd_prev[w, k] = 0.0
    # free base: position (x, y, z) then quaternion (x, y, z, w); random yaw about +z
    yaw = (2.0 * uniforms[w, 0] - 1.0) * yaw_range
    joint_q[c0 + 0] = 0.0
    joint_q[c0 + 1] = 0.0
    joint_q[c0 + 2] = base_height
    joint_q[c0 + 3] = 0.0
    joint_q[c0 + 4] = 0.0
    joint_q[c0 + 5] = wp.sin(0.5 * yaw)
    joint_q[c0 + 6] = wp.cos(0.5 * yaw)


def reset_joint_state(
    mask: wp.array,
    template_q: wp.array,
    coords_per_world: int,
    dofs_per_world: int,
    base_height: float,
    yaw_range: float,
    uniforms: wp.array,
    joint_q: wp.array,
    joint_qd: wp.array,
    qd_prev: wp.array,
    fk_mask: wp.array,
) -> None:
    """Put masked worlds back at the nominal pose (random yaw within +-``yaw_range``), at rest.

    Assumes world-major joint coordinates whose first joint is the free base; writes
    ``fk_mask`` (bool, per world) for :func:`newton.eval_fk`.
    """
    wp.launch(
        _reset_joint_state_kernel,
        dim=mask.shape[0],
        inputs=[
            mask, template_q, coords_per_world, dofs_per_world, base_height, yaw_range, uniforms
        ],
        outputs=[joint_q, joint_qd, qd_prev, fk_mask],
        device=mask.device,
    )
