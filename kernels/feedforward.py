"""Static gravity compensation of the stance legs, batched over worlds.

The behaviour is defined by the NumPy twin ``kernels.reference.feedforward`` (its
docstring gives the equations). The 6 x 6 normal equations are solved by block
elimination: with n stance feet and damping d, A A^T + d I = [[P, Q^T], [Q, S]] where
P = (n + d) I, Q = sum [r_i]x and S = sum [r_i]x [r_i]x^T + d I, so only 3 x 3 inverses are
needed.
"""

from __future__ import annotations

import warp as wp

from .reference.feedforward import MAGNET_ON


@wp.func
def _skew(r: wp.vec3) -> wp.mat33:
    return wp.mat33(0.0, -r[2], r[1], r[2], 0.0, -r[0], -r[1], r[0], 0.0)


@wp.kernel
def _gravity_feedforward_kernel(
    body_q: wp.array(dtype=wp.transform),
    body_com: wp.array(dtype=wp.vec3),
    body_mass: wp.array(dtype=float),
    body_start: wp.array(dtype=wp.int32),
    bodies_per_world: int,
    gravity: wp.array(dtype=wp.vec3),
    foot_body: wp.array2d(dtype=wp.int32),
    foot_point: wp.vec3,
    magnet: wp.array2d(dtype=float),
    attached: wp.array2d(dtype=wp.int32),
    hinge_body: wp.array2d(dtype=wp.int32),
    hinge_anchor: wp.array2d(dtype=wp.vec3),
    hinge_axis: wp.array2d(dtype=wp.vec3),
    limit: float,
    damping: float,
    tau_out: wp.array2d(dtype=float),
):
    w = wp.tid()
    # whole-body mass and COM
    m = float(0.0)  # noqa: UP018 (a dynamic Warp variable: it is mutated in the loop)
    mc = wp.vec3(0.0)
    b0 = body_start[w]
    for k in range(bodies_per_world):
        b = b0 + k
        mb = body_mass[b]
        m += mb
        mc += mb * wp.transform_point(body_q[b], body_com[b])
    for j in range(12):
        tau_out[w, j] = 0.0
    if m <= 0.0:
        return
    com = mc / m
    weight = -m * gravity[w]
    # stance feet and the blocks of A A^T + d I
    n = float(0.0)  # noqa: UP018
    q = wp.mat33()
    s = wp.identity(n=3, dtype=float) * damping
    for i in range(4):
        if magnet[w, i] >= MAGNET_ON and attached[w, i] != 0:
            x = wp.transform_point(body_q[foot_body[w, i]], foot_point)
            rx = _skew(x - com)
            n += 1.0
            q += rx
            s += rx @ wp.transpose(rx)
    if n == 0.0:
        return
    p = n + damping
    # Schur complement: (S - Q Q^T / p) y_b = -Q b_t / p, then y_t = (b_t - Q^T y_b) / p
    schur = s - (q @ wp.transpose(q)) / p
    y_b = wp.inverse(schur) @ (-(q @ weight) / p)
    y_t = (weight - wp.transpose(q) @ y_b) / p
    for i in range(4):
        if magnet[w, i] >= MAGNET_ON and attached[w, i] != 0:
            x = wp.transform_point(body_q[foot_body[w, i]], foot_point)
            f = y_t - wp.cross(x - com, y_b)  # A_i^T y
            for h in range(3):
                j = 3 * i + h
                tf = body_q[hinge_body[w, j]]
                anchor = wp.transform_point(tf, hinge_anchor[w, j])
                axis = wp.normalize(wp.transform_vector(tf, hinge_axis[w, j]))
                tau = -wp.dot(wp.cross(axis, x - anchor), f)
                tau_out[w, j] = wp.clamp(tau, -limit, limit)


def gravity_feedforward(
    body_q: wp.array, body_com: wp.array, body_mass: wp.array, body_start: wp.array,
    bodies_per_world: int, gravity: wp.array, foot_body: wp.array, foot_point,
    magnet: wp.array, attached: wp.array, hinge_body: wp.array, hinge_anchor: wp.array,
    hinge_axis: wp.array, limit: float, tau_out: wp.array, damping: float = 1e-3,
) -> None:  # fmt: skip
    """Static gravity-compensation torques of the stance legs into ``tau_out`` (W, 12).

    Bodies of world w are ``body_start[w] .. body_start[w] + bodies_per_world - 1``;
    ``gravity``: at least W vec3 (Newton's ``model.gravity``); ``foot_body``: (W, 4) body
    indices, ``foot_point``: the contact point in the foot body frame; ``magnet``: (W, 4)
    commands and ``attached``: (W, 4) int32 EPM attachment flags (stance: command >= 0.5 and
    attached); ``hinge_body``, ``hinge_anchor``, ``hinge_axis``: (W, 12) the body each hinge
    moves and its anchor and axis in that body's frame. ``limit`` clamps every torque [N m].
    """
    W = magnet.shape[0]
    shapes = {"tau_out": (tau_out, (W, 12)), "foot_body": (foot_body, (W, 4)),
              "hinge_body": (hinge_body, (W, 12)), "hinge_anchor": (hinge_anchor, (W, 12)),
              "hinge_axis": (hinge_axis, (W, 12))}  # fmt: skip
    for name, (arr, want) in shapes.items():
        if tuple(arr.shape) != want:
            raise ValueError(f"{name} must have shape {want}, got {tuple(arr.shape)}")
    for name, arr in (("magnet", magnet), ("attached", attached)):
        if tuple(arr.shape) != (W, 4):
            raise ValueError(f"{name} must have shape {(W, 4)}, got {tuple(arr.shape)}")
    wp.launch(
        _gravity_feedforward_kernel,
        dim=magnet.shape[0],
        inputs=[
            body_q,
            body_com,
            body_mass,
            body_start,
            int(bodies_per_world),
            gravity,
            foot_body,
            wp.vec3(*[float(v) for v in foot_point]),
            magnet,
            attached,
            hinge_body,
            hinge_anchor,
            hinge_axis,
            float(limit),
            float(damping),
        ],
        outputs=[tau_out],
        device=magnet.device,
    )


__all__ = ["gravity_feedforward"]
