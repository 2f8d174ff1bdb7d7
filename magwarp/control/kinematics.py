"""Batched leg kinematics of the quadruped for the model-based controller (NumPy, float64).

The point each leg controls is the *ankle centre* (the foot body's origin): the ankle is
a passive ball joint, so a stance leg transmits a pure force there, and the MPC's foot
forces act at that point. Frames and signs follow :mod:`magwarp.robot`: base x forward,
y left, z up; per leg (abduction about x, flexion about y, knee about y); at zero angles a
leg hangs straight down. :func:`magwarp.robot.leg_forward_kinematics` is the reference
chain (tests compare against it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magwarp.kernels.reference.gait import leg_ik
from magwarp.robot import LEG_NAMES, LEG_SIGNS, RobotParams, hip_position, nominal_joint_angles


@dataclass(frozen=True)
class LegKinematics:
    """Geometry of the four legs (RR, FR, RL, FL); arrays broadcast over leading dims."""

    hip: np.ndarray
    """(4, 3) abduction joint positions in the base frame [m]."""
    side: np.ndarray
    """(4,) +1 for left legs, -1 for right legs."""
    offset: float
    """Abduction axis -> flexion joint, outward [m]."""
    thigh: float
    shank: float
    knee_sign: float
    """Sign of the nominal knee angle: the IK branch."""
    nominal_q: np.ndarray
    """(4, 3) nominal (abduction, flexion, knee) [rad]."""
    lower: np.ndarray
    upper: np.ndarray
    """(4, 3) joint limits [rad]."""

    @classmethod
    def from_params(cls, params: RobotParams) -> LegKinematics:
        q_nom = nominal_joint_angles(params).reshape(4, 3)
        rng = np.asarray(params.actuator.range_about_nominal, dtype=np.float64)  # (3, 2)
        return cls(
            hip=np.stack([hip_position(params, i) for i in range(4)]),
            side=np.array([LEG_SIGNS[n][1] for n in LEG_NAMES]),
            offset=float(params.leg.hip_lateral_offset),
            thigh=float(params.leg.thigh_length),
            shank=float(params.leg.shank_length),
            knee_sign=float(np.sign(q_nom[0, 2]) or 1.0),
            nominal_q=q_nom,
            lower=q_nom + rng[:, 0],
            upper=q_nom + rng[:, 1],
        )

    # ------------------------------------------------------------------ chain

    def _sagittal(self, q: np.ndarray) -> tuple[np.ndarray, ...]:
        a, f, k = q[..., 0], q[..., 1], q[..., 2]
        l1, l2 = self.thigh, self.shank
        x2 = -l1 * np.sin(f) - l2 * np.sin(f + k)
        z2 = -l1 * np.cos(f) - l2 * np.cos(f + k)
        return np.cos(a), np.sin(a), f, k, x2, z2

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Ankle positions in the base frame [m], (..., 4, 3) from joint angles (..., 4, 3)."""
        ca, sa, _, _, x2, z2 = self._sagittal(q)
        yd = self.side * self.offset
        p = np.stack([x2, ca * yd - sa * z2, sa * yd + ca * z2], axis=-1)
        return p + self.hip

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """d(ankle position, base frame)/d(joint angles): (..., 4, 3, 3), [row xyz, col joint]."""
        ca, sa, f, k, x2, z2 = self._sagittal(q)
        yd = self.side * self.offset
        l2 = self.shank
        s_fk, c_fk = np.sin(f + k), np.cos(f + k)
        d_a = np.stack([np.zeros_like(x2), -sa * yd - ca * z2, ca * yd - sa * z2], axis=-1)
        d_f = np.stack([z2, sa * x2, -ca * x2], axis=-1)
        d_k = np.stack([-l2 * c_fk, -sa * l2 * s_fk, ca * l2 * s_fk], axis=-1)
        return np.stack([d_a, d_f, d_k], axis=-1)

    def lift_direction(self) -> np.ndarray:
        """(12,) joint motion per metre of ankle lift along the base's z, at the nominal
        pose, leg-major [rad/m]: the first-order step of ``env.sim.swing_lift``."""
        jac = self.jacobian(self.nominal_q)  # (4, 3, 3)
        up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), (4, 3))
        return np.linalg.solve(jac, up[..., None])[..., 0].reshape(12)

    def stride_geometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[float, ...]]:
        """(hip, nominal ankle, side, (offset, thigh, shank, knee_sign)): the legs as
        ``magwarp.kernels.gait.stride_targets`` takes them (``env.sim.swing_stride``)."""
        foot = self.fk(self.nominal_q)
        dims = (self.offset, self.thigh, self.shank, self.knee_sign)
        return self.hip.copy(), foot, self.side.astype(np.float64), dims

    def ik(self, p: np.ndarray) -> np.ndarray:
        """Joint angles (..., 4, 3) that put the ankles at ``p`` (..., 4, 3) (base frame).

        Unreachable targets are projected onto the workspace (the leg straightens towards
        them) and the result is clamped to the joint limits.
        """
        q = leg_ik(p, self.hip, self.side, self.offset, self.thigh, self.shank, self.knee_sign)
        return np.clip(q, self.lower, self.upper)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) stored (x, y, z, w) as in Warp."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def matrix_to_rpy(r: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll), (..., 3) from (..., 3, 3)."""
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = np.arcsin(np.clip(-r[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def rot_z(yaw: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    o, i = np.zeros_like(c), np.ones_like(c)
    return np.stack(
        [np.stack([c, -s, o], -1), np.stack([s, c, o], -1), np.stack([o, o, i], -1)], axis=-2
    )


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices (..., 3, 3) of vectors (..., 3): skew(a) @ b = a x b."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack(
        [np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)], axis=-2
    )
