"""env.sim.gravity_feedforward: the stance legs carry the robot's weight (physics outcome)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from magwarp.config import CommandSettings, EnvConfig, SimConfig
from magwarp.env import ClimbEnv


def _hold_on_wall(feedforward: bool, magnets: tuple[float, ...]) -> tuple[float, np.ndarray, bool]:
    """Nominal pose on the wall for 1 s: mean |q - q_nominal| over the last 0.5 s."""
    cfg = EnvConfig(
        num_worlds=2, device="cpu", theta_deg=90.0, p_attach=1.0, seed=0,
        commands=CommandSettings(standing_fraction=1.0),
        sim=SimConfig(gravity_feedforward=feedforward),
    )  # fmt: skip
    env = ClimbEnv(cfg)
    env.reset()
    actions = torch.zeros(2, 16)
    actions[:, 12:] = torch.tensor(magnets)
    nominal = env._nominal_q.numpy()[None]
    errors, fell = [], False
    for k in range(50):
        env.step(actions)
        fell |= bool((env.fell != 0).any())
        if k >= 25:
            errors.append(np.abs(env.buf.meas["q"].numpy() - nominal).mean())
    return float(np.mean(errors)), env.feedforward.numpy().copy(), fell


@pytest.mark.parametrize("magnets", [(1.0, 1.0, 1.0, 1.0), (1.0, 1.0, 1.0, -1.0)])
def test_feedforward_holds_the_pose_against_gravity(magnets):
    err_pd, ff_pd, fell_pd = _hold_on_wall(False, magnets)
    err_ff, ff, fell_ff = _hold_on_wall(True, magnets)
    assert not fell_pd and not fell_ff
    assert np.all(ff_pd == 0.0)  # off: PD only
    off = [k for k, m in enumerate(magnets) if m < 0.5]
    for leg in off:  # a released leg gets no torque
        assert np.all(ff[:, 3 * leg : 3 * leg + 3] == 0.0)
    assert np.abs(ff).max() > 1.0  # the stance legs do carry the weight
    # the gravity load no longer bends the joints away from their targets (sign check:
    # a wrong sign would double the sag)
    assert err_ff < 0.5 * err_pd, (err_ff, err_pd)


def test_controller_feedforward_replaces_the_gravity_term():
    cfg = EnvConfig(num_worlds=1, device="cpu", theta_deg=90.0, p_attach=1.0,
                    commands=CommandSettings(standing_fraction=1.0),
                    sim=SimConfig(gravity_feedforward=True))  # fmt: skip
    env = ClimbEnv(cfg)
    env.reset()
    actions = torch.zeros(1, 16)
    actions[:, 12:] = 1.0
    given = torch.full((1, 12), 0.25)
    env.step(actions, feedforward=given)
    np.testing.assert_allclose(env.feedforward.numpy(), 0.25)
