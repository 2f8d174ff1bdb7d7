"""The paper's Table II reward on arrays of your own.

A program that logs its own robot's states (here: a seeded synthetic batch of W states
of a 12-joint quadruped with four magnetic feet) can score them with the same reward as
magwarp's training, without the env: fill Warp arrays in the documented frames and units
and call ``compute_rewards`` (one launch for all worlds). The score is computed early in
training (kappa = 1) and late (kappa at iteration 21200 of the paper's schedule), where
velocity tracking weighs 1.5 - 0.5 kappa and the foot-slip and torque penalties
0.5 + 0.5 kappa. Every term is checked against the NumPy twin ``compute_rewards_ref``.

    python docs/examples/reward_terms.py
"""

from __future__ import annotations

import numpy as np
import warp as wp
from magwarp.kernels import (
    REWARD_TERMS,
    CurriculumSchedule,
    RewardParams,
    compute_rewards,
    kappa_schedule,
)
from magwarp.kernels.reference.rewards import compute_rewards_ref

W = 64
Q_NOMINAL = np.tile([0.0, 0.8, -1.6], 4).astype(np.float32)  # hip, thigh, calf per leg [rad]


def synthetic_batch(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """W states in the layout compute_rewards expects (float32 / int32 NumPy arrays)."""
    f = np.float32
    command = rng.uniform([-0.3, -0.2, -0.5], [0.3, 0.2, 0.5], size=(W, 3)).astype(f)
    command[: W // 4] = 0.0  # a quarter stands: the standing command is exactly (0, 0, 0)
    up = rng.normal([0.0, 0.0, 1.0], 0.05, size=(W, 3))
    return {
        "base_lin_vel": (command * [1, 1, 0] + rng.normal(0, 0.05, (W, 3))).astype(f),
        "base_ang_vel": (command * [0, 0, 1] + rng.normal(0, 0.1, (W, 3))).astype(f),
        "base_up": (up / np.linalg.norm(up, axis=1, keepdims=True)).astype(f),
        "command": command,
        "phase": rng.uniform(0.0, 2.0 * np.pi, (W, 4)).astype(f),
        "foot_z": np.abs(rng.normal(0.0, 0.03, (W, 4))).astype(f),
        "foot_vel": rng.normal(0.0, 0.1, (W, 4, 3)).astype(f),
        "contact": (rng.uniform(size=(W, 4)) < 0.6).astype(np.int32),
        "q": (Q_NOMINAL + rng.normal(0.0, 0.1, (W, 12))).astype(f),
        "q_nominal": Q_NOMINAL,
        "qd": rng.normal(0.0, 2.0, (W, 12)).astype(f),
        "qdd": rng.normal(0.0, 200.0, (W, 12)).astype(f),
        "tau": rng.normal(0.0, 3.0, (W, 12)).astype(f),
        "act": rng.normal(0.0, 0.5, (W, 12)).astype(f),
        "act_prev": rng.normal(0.0, 0.5, (W, 12)).astype(f),
        "act_prev2": rng.normal(0.0, 0.5, (W, 12)).astype(f),
        "magnet_act": rng.uniform(-1.0, 1.0, (W, 4)).astype(f),
    }


_VEC3 = ("base_lin_vel", "base_ang_vel", "base_up", "command", "foot_vel")


def to_device(batch: dict[str, np.ndarray], device) -> dict[str, wp.array]:
    out = {}
    for name, arr in batch.items():
        dtype = wp.vec3 if name in _VEC3 else wp.dtype_from_numpy(arr.dtype)
        out[name] = wp.array(arr, dtype=dtype, device=device)
    return out


def main() -> None:
    wp.init()
    device = wp.get_preferred_device()
    batch = synthetic_batch(np.random.default_rng(7))
    arrays = to_device(batch, device)
    params = RewardParams()  # the "default" variant (docs/rewards.md)
    terms = wp.zeros((W, len(REWARD_TERMS)), dtype=float, device=device)
    factor = wp.zeros(W, dtype=float, device=device)
    total = wp.zeros(W, dtype=float, device=device)
    smooth_on = wp.array([1], dtype=wp.int32, device=device)

    late = float(kappa_schedule(21200, CurriculumSchedule()))
    means = {}
    for label, kappa_value in (("kappa=1", 1.0), (f"kappa={late:.4f}", late)):
        kappa = wp.array([kappa_value], dtype=float, device=device)
        compute_rewards(params, **arrays, kappa=kappa, smooth_on=smooth_on, terms=terms,
                        factor=factor, total=total)  # fmt: skip
        want_terms, _, want_total = compute_rewards_ref(
            **batch, kappa=kappa_value, smooth_on=1, params=params
        )
        if not np.allclose(terms.numpy(), want_terms, rtol=1e-4, atol=1e-5):
            raise SystemExit(f"{label}: kernel terms differ from compute_rewards_ref")
        if not np.allclose(total.numpy(), want_total, rtol=1e-4, atol=1e-5):
            raise SystemExit(f"{label}: kernel total differs from compute_rewards_ref")
        means[label] = (terms.numpy().mean(axis=0), float(total.numpy().mean()))

    print(f"device {device}; mean over {W} synthetic states, RewardParams() (default variant)")
    labels = list(means)
    print("term  " + "".join(f"{lab:>15}" for lab in labels))
    for j, name in enumerate(REWARD_TERMS):
        print(f"{name:<6}" + "".join(f"{means[lab][0][j]:15.4f}" for lab in labels))
    print("total " + "".join(f"{means[lab][1]:15.4f}" for lab in labels))
    print("matches the NumPy twin")


if __name__ == "__main__":
    main()
