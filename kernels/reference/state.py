"""NumPy twins of the env's state kernels (``magwarp.kernels.state``).

Quaternions are (x, y, z, w) like Warp's; transforms are (px, py, pz, qx, qy, qz, qw);
spatial velocities are (v_com_world, omega_world) like Newton's ``body_qd``.
"""

from __future__ import annotations

import numpy as np


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4) (xyzw)."""
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_rotate_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    conj = np.concatenate([-q[..., :3], q[..., 3:4]], axis=-1)
    return quat_rotate(conj, v)


def heading_axes(base_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit heading x and y axes in the surface plane (z = surface normal) for (W, 4) quats."""
    fwd = quat_rotate(base_quat, np.array([1.0, 0.0, 0.0]))
    hx = np.stack([fwd[..., 0], fwd[..., 1], np.zeros_like(fwd[..., 0])], axis=-1)
    norm = np.linalg.norm(hx, axis=-1, keepdims=True)
    hx = np.where(norm > 1e-6, hx / np.maximum(norm, 1e-12), np.array([1.0, 0.0, 0.0]))
    hy = np.stack([-hx[..., 1], hx[..., 0], np.zeros_like(hx[..., 0])], axis=-1)
    return hx, hy


def to_heading(vec: np.ndarray, hx: np.ndarray, hy: np.ndarray) -> np.ndarray:
    return np.stack([(vec * hx).sum(-1), (vec * hy).sum(-1), vec[..., 2]], axis=-1)


def measure_ref(
    body_q: np.ndarray,
    body_qd: np.ndarray,
    body_com: np.ndarray,
    base_body: np.ndarray,
    foot_body: np.ndarray,
    face_center: np.ndarray,
    base_half_extents: np.ndarray,
    joint_q: np.ndarray,
    joint_qd: np.ndarray,
    q_idx: np.ndarray,
    qd_idx: np.ndarray,
    qd_prev: np.ndarray,
    gravity: np.ndarray,
    control_dt: float,
) -> dict[str, np.ndarray]:
    """Twin of :func:`magwarp.kernels.state.measure`; returns every output by name."""
    bq = body_q[base_body]
    pos, quat = bq[:, :3], bq[:, 3:]
    v = body_qd[base_body, :3]
    w = body_qd[base_body, 3:]
    hx, hy = heading_axes(quat)
    up = quat_rotate(quat, np.array([0.0, 0.0, 1.0]))
    gnorm = np.linalg.norm(gravity, axis=-1, keepdims=True)
    gdir = gravity / np.maximum(gnorm, 1e-9)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    corners = pos[:, None, :] + quat_rotate(quat[:, None, :], signs * base_half_extents)
    fq = body_q[foot_body]  # (W, 4, 7)
    fpos, fquat = fq[..., :3], fq[..., 3:]
    center_w = fpos + quat_rotate(fquat, np.broadcast_to(face_center, fpos.shape))
    com_w = fpos + quat_rotate(fquat, body_com[foot_body])
    fv = body_qd[foot_body, :3] + np.cross(body_qd[foot_body, 3:], center_w - com_w)
    q = joint_q[q_idx]
    qd = joint_qd[qd_idx]
    finite = np.isfinite(body_q).all(-1)
    world_finite = (
        finite[base_body]
        & finite[foot_body].all(-1)
        & np.isfinite(q).all(-1)
        & np.isfinite(qd).all(-1)
        & np.isfinite(body_qd[base_body]).all(-1)
    )
    return {
        "base_pos": pos,
        "base_lin_vel_w": v,
        "base_lin_vel_h": to_heading(v, hx, hy),
        "base_ang_vel_h": to_heading(w, hx, hy),
        "base_up": up,
        "base_min_z": corners[..., 2].min(-1),
        "gravity_b": quat_rotate_inv(quat, gdir),
        "ang_vel_b": quat_rotate_inv(quat, w),
        "foot_pos_b": quat_rotate_inv(quat[:, None, :], center_w - pos[:, None, :]),
        "foot_z": center_w[..., 2],
        "foot_vel": fv,
        "q": q,
        "qd": qd,
        "qdd": (qd - qd_prev) / control_dt,
        "finite": world_finite.astype(np.int32),
    }


def process_actions_ref(
    actions: np.ndarray,
    nominal_q: np.ndarray,
    action_scale: float,
    action_clip: float,
    act_prev: np.ndarray,
    target_prev: np.ndarray,
) -> dict[str, np.ndarray]:
    """Twin of :func:`magwarp.kernels.state.process_actions`.

    ``actions`` (W, 16): 12 raw joint actions then 4 magnet commands. The joint target is
    ``nominal + scale * clip(a)``; the action and target histories shift by one step.
    """
    joint = actions[:, :12]
    target = nominal_q + action_scale * np.clip(joint, -action_clip, action_clip)
    return {
        "act": joint.copy(),
        "act_prev": act_prev.copy(),  # becomes a_{t-1}
        "magnet": actions[:, 12:16].copy(),
        "target": target,
        "target_prev": target_prev.copy(),
    }


def delayed_target_ref(
    substep: int, delay_steps: np.ndarray, target: np.ndarray, target_prev: np.ndarray
) -> np.ndarray:
    """Joint target in force at physics substep ``substep``: the new one once its delay passed."""
    return np.where((substep >= delay_steps)[:, None], target, target_prev)


def pd_torque_ref(
    target: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    limit: float,
) -> np.ndarray:
    """Torque of the joint PD (what the solver's implicit actuator applies), clamped."""
    return np.clip(kp[:, None] * (target - q) - kd[:, None] * qd, -limit, limit)
