"""magwarp.rl.imitation: DAgger of an expert's actions into the actor (CPU, toy env)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from magwarp.rl.imitation import (
    ImitationSettings,
    action_weights,
    dagger,
    imitation_loss,
    rollout,
)
from magwarp.rl.networks import ConcurrentPolicy

OBS, PRIV, OFFSET = 12, 5, 4


class LinearEnv:
    """Random observations; remembers the actions it was stepped with."""

    def __init__(self, worlds: int, seed: int = 0):
        self.num_worlds = worlds
        self.gen = torch.Generator().manual_seed(seed)
        self.obs = torch.randn(worlds, OBS, generator=self.gen)
        self.taken: list[torch.Tensor] = []
        self.contacts: list[torch.Tensor] = []

    @property
    def estimator_target(self):  # a function of the observation, as the env's state is
        return torch.cat([self.obs[:, :3], 0.05 * torch.sigmoid(self.obs[:, 3:7]),
                          (self.obs[:, 7:11] > 0).float()], dim=1)  # fmt: skip

    def step(self, actions, contact_prob=None):
        self.taken.append(actions.clone())
        self.contacts.append(contact_prob.clone())
        self.obs = torch.randn(self.num_worlds, OBS, generator=self.gen)
        reward = -actions.abs().mean(-1)
        done = torch.zeros(self.num_worlds, dtype=torch.int32)
        done[0] = 1
        return self.obs, reward, done, {}


class LinearExpert:
    """a = M obs (joints), magnets on where obs[:, m] > 0."""

    def __init__(self):
        g = torch.Generator().manual_seed(7)
        self.m = 0.5 * torch.randn(12, OBS, generator=g)

    def act(self, env):
        joints = env.obs @ self.m.T
        magnets = (env.obs[:, :4] > 0).float()
        return torch.cat([joints, magnets], dim=1), None, torch.zeros(env.num_worlds, 12)


def make_policy() -> ConcurrentPolicy:
    torch.manual_seed(0)
    return ConcurrentPolicy(OBS, PRIV, OFFSET, actor_hidden=(64, 64), critic_hidden=(32,),
                            estimator_hidden=(32,), normalize=False)  # fmt: skip


def test_loss_matches_numpy_on_random_inputs():
    rng = np.random.default_rng(1)
    mean, target = rng.normal(size=(50, 16)), rng.normal(size=(50, 16))
    w = action_weights(16, 0.3).numpy().astype(np.float64)
    want = ((mean - target) ** 2 * w).sum(-1).mean() / w.sum()
    got = imitation_loss(torch.tensor(mean), torch.tensor(target), torch.tensor(w))
    assert float(got) == pytest.approx(want, rel=1e-12)
    assert np.all(w[:12] == 1.0) and np.all(w[12:] == pytest.approx(0.3))


@pytest.mark.parametrize("share", [0.0, 1.0])
def test_rollout_takes_the_expert_or_the_student(share):
    env, expert, pol = LinearEnv(6), LinearExpert(), make_policy()
    first_obs = env.obs.clone()
    first_target = env.estimator_target
    obs, labels, est, _, ended = rollout(pol, env, expert, 3, share, torch.Generator())
    assert obs.shape == (18, OBS) and labels.shape == (18, 16) and ended == 3
    torch.testing.assert_close(est[:6], first_target)
    torch.testing.assert_close(obs[:6], first_obs)
    expert_first = expert.act(type("E", (), {"obs": first_obs, "num_worlds": 6})())[0]
    torch.testing.assert_close(labels[:6], expert_first)
    student_first = pol.act_inference(first_obs)[0]
    torch.testing.assert_close(env.taken[0], expert_first if share == 1.0 else student_first)
    # the expert's worlds get the true contact, the student's worlds its estimator's
    student_contact = pol.act_inference(first_obs)[1]
    want = first_target[:, 7:11] if share == 1.0 else student_contact
    torch.testing.assert_close(env.contacts[0], want)


def _errors(pol, seed):
    """(action MSE to the expert, contact accuracy) of the student on fresh states."""
    from magwarp.rl.imitation import contact_accuracy

    obs, labels, est, _, _ = rollout(pol, LinearEnv(64, seed=seed), LinearExpert(), 4, 0.0,
                                     torch.Generator())  # fmt: skip
    with torch.no_grad():
        err = float(((pol.act_inference(obs)[0] - labels) ** 2).mean())
    return err, contact_accuracy(pol, obs, est)


def test_dagger_learns_the_expert_and_the_estimator_only():
    env, expert, pol = LinearEnv(64), LinearExpert(), make_policy()
    learns = (".actor.", "estimator.")
    frozen = {k: v.clone() for k, v in pol.state_dict().items() if not any(p in k for p in learns)}
    assert any("critic" in k for k in frozen) and any("log_std" in k for k in frozen)
    err_before, contact_before = _errors(pol, 5)
    settings = ImitationSettings(rounds=3, steps_per_round=20, epochs=40, batch_size=256,
                                 learning_rate=3e-3)  # fmt: skip
    stats = dagger(pol, env, expert, settings, seed=0)
    assert [s.samples for s in stats] == [1280, 2560, 3840]
    assert [s.expert_share for s in stats] == [1.0, 0.5, 0.25]
    err_after, contact_after = _errors(pol, 9)
    assert err_after < 0.1 * err_before
    assert contact_after > 0.9 > contact_before
    assert stats[-1].magnet_agreement > 0.9
    for k, v in pol.state_dict().items():
        if k in frozen:
            torch.testing.assert_close(v, frozen[k], msg=f"{k} changed")


def test_settings_are_checked():
    for bad in (dict(rounds=0), dict(expert_share=1.5), dict(share_decay=-0.1),
                dict(batch_size=0), dict(learning_rate=0.0), dict(magnet_weight=-1.0)):  # fmt: skip
        with pytest.raises(ValueError):
            ImitationSettings(**bad).validate()
