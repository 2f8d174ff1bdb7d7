"""Static gravity compensation: the Warp kernel against its NumPy twin (random inputs, CPU),
and the twin's defining properties (equilibrium, torque = -J^T f)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from magwarp.kernels.feedforward import gravity_feedforward
from magwarp.kernels.reference.feedforward import (
    MAGNET_ON,
    stance_forces,
)
from magwarp.kernels.reference.feedforward import gravity_feedforward as gravity_feedforward_ref

wp.config.quiet = True


def _quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate v by unit quaternions q = (x, y, z, w) (Warp's order), batched."""
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _random_case(rng, W=6, B=7):
    q = rng.normal(size=(W * B, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    pos = rng.normal(0.0, 0.2, (W * B, 3))
    com_local = rng.normal(0.0, 0.02, (W * B, 3))
    mass = rng.uniform(0.1, 2.0, W * B)
    start = np.arange(W) * B
    foot_body = start[:, None] + rng.integers(0, B, (W, 4))
    hinge_body = start[:, None] + rng.integers(0, B, (W, 12))
    anchor_local = rng.normal(0.0, 0.05, (W, 12, 3))
    axis_local = rng.normal(size=(W, 12, 3))
    foot_point = np.array([0.0, 0.0, -0.01])
    magnet = rng.uniform(0.0, 1.0, (W, 4))
    magnet[0] = 1.0  # all four in stance
    magnet[1] = [1.0, 1.0, 1.0, 0.0]  # three
    magnet[2] = [1.0, 0.0, 0.0, 1.0]  # two
    magnet[3] = 0.0  # none
    attached = (rng.uniform(size=(W, 4)) < 0.8).astype(np.int32)
    attached[:4] = 1
    attached[4, 0] = 0  # magnet ON but not (yet) attached: carries nothing
    magnet[4, 0] = 1.0
    gravity = rng.normal(0.0, 9.81, (W, 3))
    return dict(q=q, pos=pos, com_local=com_local, mass=mass, start=start, B=B,
                foot_body=foot_body, hinge_body=hinge_body, anchor_local=anchor_local,
                axis_local=axis_local, foot_point=foot_point, magnet=magnet, attached=attached,
                gravity=gravity)  # fmt: skip


def _twin(c, limit):
    q, pos = c["q"], c["pos"]
    world = lambda b, v: _quat_rotate(q[b], v) + pos[b]  # noqa: E731
    W, B = c["magnet"].shape[0], c["B"]
    body = c["start"][:, None] + np.arange(B)
    pts = world(body, c["com_local"][body])
    m = c["mass"][body]
    com = (m[..., None] * pts).sum(1) / m.sum(1, keepdims=True)
    weight = -m.sum(1, keepdims=True) * c["gravity"]
    feet = world(c["foot_body"], np.broadcast_to(c["foot_point"], (W, 4, 3)))
    anchors = world(c["hinge_body"], c["anchor_local"])
    axes = _quat_rotate(q[c["hinge_body"]], c["axis_local"])
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    tau = gravity_feedforward_ref(feet, com, weight, c["magnet"], c["attached"], anchors, axes,
                                  limit)  # fmt: skip
    return tau, feet, com, weight


def _kernel(c, limit):
    f32 = lambda a, dt=wp.float32: wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=dt)  # noqa: E731
    i32 = lambda a: wp.array(np.ascontiguousarray(a, dtype=np.int32))  # noqa: E731
    body_q = wp.array(np.c_[c["pos"], c["q"]].astype(np.float32), dtype=wp.transform)
    out = wp.zeros((c["magnet"].shape[0], 12), dtype=wp.float32)
    gravity_feedforward(
        body_q, f32(c["com_local"], wp.vec3), f32(c["mass"]), i32(c["start"]), c["B"],
        f32(c["gravity"], wp.vec3), i32(c["foot_body"]), c["foot_point"], f32(c["magnet"]),
        i32(c["attached"]), i32(c["hinge_body"]), f32(c["anchor_local"], wp.vec3),
        f32(c["axis_local"], wp.vec3), limit, out,
    )  # fmt: skip
    return out.numpy()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernel_matches_twin_on_random_inputs(seed):
    c = _random_case(np.random.default_rng(seed))
    limit = 1e6  # no clamping: compare the raw torques
    ref, *_ = _twin(c, limit)
    got = _kernel(c, limit)
    scale = max(1.0, float(np.abs(ref).max()))
    np.testing.assert_allclose(got, ref, atol=2e-3 * scale, rtol=0)
    assert np.all(got[3] == 0.0)  # no stance foot: no torque
    assert np.all(got[1, 9:] == 0.0) and np.all(got[2, 3:9] == 0.0)  # swing legs: none
    assert np.all(got[4, :3] == 0.0)  # commanded ON, not attached: none


def test_kernel_clamps_to_the_limit():
    c = _random_case(np.random.default_rng(5))
    ref, *_ = _twin(c, 2.0)
    got = _kernel(c, 2.0)
    assert np.abs(got).max() <= 2.0 + 1e-6
    np.testing.assert_allclose(got, ref, atol=2e-3)


def test_wrong_output_shape_is_refused():
    c = _random_case(np.random.default_rng(1))
    bad = wp.zeros((c["magnet"].shape[0], 4), dtype=wp.float32)
    with pytest.raises(ValueError, match="tau_out must have shape"):
        gravity_feedforward(
            wp.zeros(len(c["mass"]), dtype=wp.transform), wp.zeros(len(c["mass"]), dtype=wp.vec3),
            wp.zeros(len(c["mass"]), dtype=wp.float32), wp.zeros(6, dtype=wp.int32), c["B"],
            wp.zeros(6, dtype=wp.vec3), wp.zeros((6, 4), dtype=wp.int32), c["foot_point"],
            wp.zeros((6, 4), dtype=wp.float32), wp.zeros((6, 4), dtype=wp.int32),
            wp.zeros((6, 12), dtype=wp.int32),
            wp.zeros((6, 12), dtype=wp.vec3), wp.zeros((6, 12), dtype=wp.vec3), 1.0, bad,
        )  # fmt: skip


def test_stance_forces_are_a_static_equilibrium():
    rng = np.random.default_rng(7)
    W = 8
    feet = rng.normal(0.0, 0.25, (W, 4, 3))
    com = rng.normal(0.0, 0.05, (W, 3))
    weight = rng.normal(0.0, 80.0, (W, 3))
    stance = np.ones((W, 4), dtype=bool)
    stance[4:, 0] = False  # three feet
    f = stance_forces(feet, com, weight, stance, damping=1e-9)
    np.testing.assert_allclose(f.sum(1), weight, atol=1e-4)
    moment = np.cross(feet - com[:, None], f).sum(1)
    np.testing.assert_allclose(moment, 0.0, atol=1e-4)
    assert np.all(f[4:, 0] == 0.0)


def test_torque_is_minus_jacobian_transpose_times_force():
    """For a planar two-hinge chain, tau = -J^T f with J from finite differences."""
    rng = np.random.default_rng(11)
    l1, l2 = 0.2, 0.25
    q1, q2 = rng.uniform(-1, 1, 2)
    z = np.array([0.0, 0.0, 1.0])

    def foot(a, b):
        return np.array(
            [l1 * np.cos(a) + l2 * np.cos(a + b), l1 * np.sin(a) + l2 * np.sin(a + b), 0.0]
        )

    x = foot(q1, q2)
    eps = 1e-6
    jac = np.stack([(foot(q1 + eps, q2) - x) / eps, (foot(q1, q2 + eps) - x) / eps], axis=1)
    anchors = np.zeros((1, 12, 3))
    anchors[0, 1] = [l1 * np.cos(q1), l1 * np.sin(q1), 0.0]
    axes = np.tile(z, (1, 12, 1))
    feet = np.zeros((1, 4, 3))
    feet[0, 0] = x
    magnet = np.array([[1.0, 0.0, 0.0, 0.0]])
    weight = np.array([[3.0, -40.0, 0.0]])
    # one stance foot carries the whole weight (its moment cannot be balanced: damped LS)
    tau = gravity_feedforward_ref(feet, x[None], weight, magnet, np.ones((1, 4)), anchors, axes,
                                  1e6, 1e-12)  # fmt: skip
    f = stance_forces(feet, x[None], weight, magnet >= MAGNET_ON, 1e-12)[0, 0]
    np.testing.assert_allclose(f, weight[0], atol=1e-6)
    np.testing.assert_allclose(tau[0, :2], -jac.T @ f, rtol=1e-4, atol=1e-4)
