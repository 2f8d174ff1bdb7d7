"""Expert-guided pretraining of the actor: DAgger (Ross et al. 2011) on an env.

Each round rolls the env out for ``steps_per_round`` control steps. In every world and
step the expert is asked for its action (so that a stateful expert, such as the MPC, sees
every step), and the action taken is the expert's with probability ``share`` and the
student's mean otherwise; ``share`` starts at ``expert_share`` and is multiplied by
``share_decay`` each round, so later rounds visit the states the student drives itself
into. Every visited observation is labelled with the expert's action and the env's
estimator target and added to one dataset. After each round the state estimator is fitted
to the targets (PPO's estimator losses), then the actor's mean to the expert's actions by
weighted mean-squared error, on actor inputs recomputed with the new estimator.

The estimator has to learn with the actor: the magnets switch on by its contact
probability, and an estimator trained on another gait (a standing policy's) does not see
the feet of a walk touch down. While the expert acts in a world it gets the true contact
instead, so that it is not held back by the student's estimator. The normalizers, the
critic and the log-std are left as they are, so a pretrained policy continues PPO
training from a checkpoint whose other parts still fit it (docs/training.md,
"MPC-guided pretraining").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import torch

from magwarp.rl.networks import CONTACT_SLICE, NUM_JOINT_ACTIONS, ConcurrentPolicy, Estimator
from magwarp.rl.ppo import estimator_losses


class Expert(Protocol):
    def act(self, env: Any) -> tuple[torch.Tensor, ...]:
        """(W, A) actions first; anything after them is ignored."""
        ...


@dataclass(frozen=True)
class ImitationSettings:
    rounds: int = 4
    steps_per_round: int = 250
    expert_share: float = 1.0
    share_decay: float = 0.5
    epochs: int = 20
    batch_size: int = 4096
    learning_rate: float = 5e-4
    magnet_weight: float = 1.0
    estimator_height_weight: float = 100.0  # as PPOConfig's: heights in m, x100

    def validate(self) -> None:
        if self.rounds < 1 or self.steps_per_round < 1 or self.epochs < 1:
            raise ValueError("rounds, steps_per_round and epochs must be >= 1")
        if not 0.0 <= self.expert_share <= 1.0 or not 0.0 <= self.share_decay <= 1.0:
            raise ValueError("expert_share and share_decay must be in [0, 1]")
        if self.batch_size < 1 or not self.learning_rate > 0.0 or self.magnet_weight < 0.0:
            raise ValueError("batch_size >= 1, learning_rate > 0 and magnet_weight >= 0")


@dataclass
class RoundStats:
    round: int
    expert_share: float
    samples: int
    mean_reward: float
    episodes_ended: int
    loss: float
    magnet_agreement: float
    estimator_loss: float
    contact_accuracy: float


def action_weights(num_actions: int, magnet_weight: float) -> torch.Tensor:
    """(A,) loss weight per action dimension: 1 for joints, ``magnet_weight`` for magnets."""
    w = torch.ones(num_actions)
    w[NUM_JOINT_ACTIONS:] = magnet_weight
    return w


def actor_inputs(policy: ConcurrentPolicy, obs: torch.Tensor) -> torch.Tensor:
    """The actor input of raw observations, with the policy's frozen normalizer/estimator."""
    with torch.no_grad():
        obs_n = policy.obs_normalizer(obs)
        return policy.actor_input(obs_n, Estimator.features(policy.estimator(obs_n)))


def imitation_loss(mean: torch.Tensor, target: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted mean-squared error over a batch, averaged over the weighted dimensions."""
    return ((mean - target) ** 2 * weights).sum(-1).mean() / weights.sum().clamp(min=1e-12)


def rollout(
    policy: ConcurrentPolicy, env: Any, expert: Expert, steps: int, share: float,
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float, int]:  # fmt: skip
    """(observations, expert actions, estimator targets, mean reward per step, episodes
    ended) of one round."""
    obs_rows, act_rows, est_rows = [], [], []
    reward_sum = torch.zeros((), dtype=torch.float64, device=env.obs.device)  # on the device
    ended = torch.zeros((), dtype=torch.int64, device=env.obs.device)
    W = env.num_worlds
    with torch.inference_mode():
        for _ in range(steps):
            obs = env.obs.clone()
            target = env.estimator_target.clone()
            expert_actions = expert.act(env)[0].to(obs.device, torch.float32).clone()
            student, contact = policy.act_inference(obs)
            use_expert = (torch.rand(W, generator=generator) < share).to(obs.device)[:, None]
            actions = torch.where(use_expert, expert_actions, student)
            contact = torch.where(use_expert, target[:, CONTACT_SLICE], contact)
            _, reward, done, _ = env.step(actions, contact_prob=contact)
            obs_rows.append(obs)
            act_rows.append(expert_actions)
            est_rows.append(target)
            reward_sum = reward_sum + reward.mean()
            ended = ended + (done != 0).sum()
    obs_all, act_all, est_all = (torch.cat(rows).cpu() for rows in (obs_rows, act_rows, est_rows))
    return obs_all, act_all, est_all, float(reward_sum) / steps, int(ended)


def _batches(n: int, size: int, generator: torch.Generator):
    order = torch.randperm(n, generator=generator)
    for start in range(0, n, size):
        yield order[start : start + size]


def _epochs(
    optimizer: torch.optim.Optimizer, n: int, settings: ImitationSettings,
    generator: torch.Generator, batch_loss: Callable[[torch.Tensor], torch.Tensor],
) -> float:  # fmt: skip
    """``settings.epochs`` passes of mini-batch steps on ``batch_loss(indices)``; returns the
    last pass's mean loss."""
    last = float("nan")
    for _ in range(settings.epochs):
        total = 0.0
        for idx in _batches(n, settings.batch_size, generator):
            loss = batch_loss(idx)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * idx.numel()
        last = total / n
    return last


def fit_estimator(
    policy: ConcurrentPolicy, optimizer: torch.optim.Optimizer, obs: torch.Tensor,
    targets: torch.Tensor, settings: ImitationSettings, generator: torch.Generator,
) -> float:  # fmt: skip
    """Epochs of the estimator's supervised losses; returns the last epoch's mean loss."""
    with torch.no_grad():
        obs_n = policy.obs_normalizer(obs)
    ones = torch.ones(obs.shape[0])

    def batch_loss(idx: torch.Tensor) -> torch.Tensor:
        v, h, c = estimator_losses(policy.estimator(obs_n[idx]), targets[idx], ones[idx])
        return v + settings.estimator_height_weight * h + c

    return _epochs(optimizer, obs.shape[0], settings, generator, batch_loss)


def contact_accuracy(policy: ConcurrentPolicy, obs: torch.Tensor, targets: torch.Tensor) -> float:
    """Fraction of foot contacts (probability >= 0.5) the estimator gets right."""
    with torch.no_grad():
        raw = policy.estimator(policy.obs_normalizer(obs))[:, CONTACT_SLICE]
    return float(((raw >= 0.0) == (targets[:, CONTACT_SLICE] >= 0.5)).float().mean())


def fit(
    policy: ConcurrentPolicy, optimizer: torch.optim.Optimizer, inputs: torch.Tensor,
    targets: torch.Tensor, settings: ImitationSettings, generator: torch.Generator,
) -> float:  # fmt: skip
    """Epochs of minibatch regression of the actor's mean; returns the last epoch's loss."""
    actor = policy.actor_critic.actor
    weights = action_weights(targets.shape[1], settings.magnet_weight).to(inputs.device)

    def batch_loss(idx: torch.Tensor) -> torch.Tensor:
        return imitation_loss(actor(inputs[idx]), targets[idx], weights)

    return _epochs(optimizer, inputs.shape[0], settings, generator, batch_loss)


def magnet_agreement(
    policy: ConcurrentPolicy, inputs: torch.Tensor, targets: torch.Tensor
) -> float:
    """Fraction of magnet decisions (mean >= 0.5) that match the expert's."""
    with torch.no_grad():
        mean = policy.actor_critic.actor(inputs)[:, NUM_JOINT_ACTIONS:]
    return float(((mean >= 0.5) == (targets[:, NUM_JOINT_ACTIONS:] >= 0.5)).float().mean())


def dagger(
    policy: ConcurrentPolicy, env: Any, expert: Expert, settings: ImitationSettings,
    seed: int = 0, log: Callable[[RoundStats], None] | None = None,
) -> list[RoundStats]:  # fmt: skip
    """Pretrain ``policy``'s actor and estimator on ``expert`` in ``env`` (already reset)."""
    settings.validate()
    generator = torch.Generator().manual_seed(seed)
    lr = settings.learning_rate
    actor_opt = torch.optim.Adam(policy.actor_critic.actor.parameters(), lr=lr)
    estimator_opt = torch.optim.Adam(policy.estimator.parameters(), lr=lr)
    data: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
    stats: list[RoundStats] = []
    for r in range(settings.rounds):
        share = settings.expert_share * settings.share_decay**r
        obs, act, est, reward, ended = rollout(policy, env, expert, settings.steps_per_round,
                                               share, generator)  # fmt: skip
        data.append((obs, act, est))
        x, y, z = (torch.cat(d) for d in zip(*data, strict=True))
        est_loss = fit_estimator(policy, estimator_opt, x, z, settings, generator)
        inputs = actor_inputs(policy, x)
        loss = fit(policy, actor_opt, inputs, y, settings, generator)
        row = RoundStats(r, share, int(x.shape[0]), reward, ended, loss,
                         magnet_agreement(policy, inputs, y), est_loss,
                         contact_accuracy(policy, x, z))  # fmt: skip
        stats.append(row)
        if log is not None:
            log(row)
    return stats


__all__ = [
    "Expert",
    "ImitationSettings",
    "RoundStats",
    "action_weights",
    "actor_inputs",
    "contact_accuracy",
    "dagger",
    "fit",
    "fit_estimator",
    "imitation_loss",
    "magnet_agreement",
    "rollout",
]
