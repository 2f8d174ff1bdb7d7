"""Rollout buffer (T steps x W worlds), GAE with time-out bootstrapping, mini-batches."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch


@dataclass
class MiniBatch:
    """One shuffled mini-batch, every field flattened to (B, ...)."""

    actor_obs: torch.Tensor
    privileged: torch.Tensor
    estimator_target: torch.Tensor
    estimator_mask: torch.Tensor
    actions: torch.Tensor
    values: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    log_probs: torch.Tensor
    mu: torch.Tensor
    sigma: torch.Tensor
    magnet_target: torch.Tensor | None = None  # (B, 4) the env's magnet targets, if stored


class RolloutStorage:
    """Preallocated (T, W, ...) tensors, filled step by step in two halves.

    ``add_inputs`` stores what was known before ``env.step`` (inputs, targets, the policy's
    sample), ``add_outcome`` what the step returned, and advances the step pointer. Stored
    observations are the *normalized* ones the policy used (``actor_obs`` already holds
    the estimator outputs of the collection time), so PPO's ratio is exactly 1 at the
    first mini-batch.
    """

    def __init__(
        self,
        num_steps: int,
        num_worlds: int,
        actor_obs_dim: int,
        privileged_dim: int,
        num_actions: int,
        estimator_dim: int = 11,
        device: str | torch.device = "cpu",
        magnet_target_dim: int = 0,
    ):
        T, W = int(num_steps), int(num_worlds)
        self.num_steps, self.num_worlds = T, W
        self.device = torch.device(device)
        z = lambda *shape: torch.zeros(*shape, device=self.device)  # noqa: E731
        self.actor_obs = z(T, W, actor_obs_dim)
        self.privileged = z(T, W, privileged_dim)
        self.estimator_target = z(T, W, estimator_dim)
        self.estimator_mask = z(T, W)
        self.actions = z(T, W, num_actions)
        self.rewards = z(T, W)
        self.dones = z(T, W)
        self.time_outs = z(T, W)
        self.values = z(T, W)
        self.log_probs = z(T, W)
        self.mu = z(T, W, num_actions)
        self.sigma = z(T, W, num_actions)
        self.magnet_target = z(T, W, magnet_target_dim) if magnet_target_dim else None
        self.returns = z(T, W)
        self.advantages = z(T, W)
        self.step = 0

    def clear(self) -> None:
        self.step = 0

    def add_inputs(
        self,
        actor_obs: torch.Tensor,
        privileged: torch.Tensor,
        estimator_target: torch.Tensor,
        estimator_mask: torch.Tensor,
        actions: torch.Tensor,
        values: torch.Tensor,
        log_probs: torch.Tensor,
        mu: torch.Tensor,
        sigma: torch.Tensor,
        magnet_target: torch.Tensor | None = None,
    ) -> None:
        """Copy (clone) the pre-step tensors into slot ``step``.

        ``magnet_target`` is stored when the storage was built with a ``magnet_target_dim``.
        """
        if self.step >= self.num_steps:
            raise RuntimeError("rollout storage is full; call clear()")
        t = self.step
        self.actor_obs[t].copy_(actor_obs)
        self.privileged[t].copy_(privileged)
        self.estimator_target[t].copy_(estimator_target)
        self.estimator_mask[t].copy_(estimator_mask)
        self.actions[t].copy_(actions)
        self.values[t].copy_(values)
        self.log_probs[t].copy_(log_probs)
        self.mu[t].copy_(mu)
        self.sigma[t].copy_(sigma)
        if self.magnet_target is not None:
            if magnet_target is None:
                raise ValueError("this storage keeps magnet targets; pass magnet_target")
            self.magnet_target[t].copy_(magnet_target)

    def add_outcome(
        self, rewards: torch.Tensor, dones: torch.Tensor, time_outs: torch.Tensor
    ) -> None:
        """Copy the step's reward, done and time-out flags into slot ``step``; advance."""
        t = self.step
        self.rewards[t].copy_(rewards)
        self.dones[t].copy_(dones)
        self.time_outs[t].copy_(time_outs)
        self.step += 1

    @torch.no_grad()
    def compute_returns(
        self,
        last_values: torch.Tensor,
        gamma: float,
        lam: float,
        normalize_advantages: bool = True,
    ) -> None:
        """GAE(gamma, lam) advantages and returns; optionally normalized over the rollout.

        A time-out is not a terminal state: the step's reward gets ``gamma * V(s_t)`` added
        (V of the state the step started from, the usual proxy for the value of the
        time-out state, which the env has already replaced by a reset state), and the
        episode boundary then cuts the recursion like any other done.
        """
        rewards = self.rewards + gamma * self.values * self.time_outs
        not_done = 1.0 - self.dones
        gae = torch.zeros_like(last_values)
        for t in reversed(range(self.num_steps)):
            next_values = last_values if t == self.num_steps - 1 else self.values[t + 1]
            delta = rewards[t] + gamma * next_values * not_done[t] - self.values[t]
            gae = delta + gamma * lam * not_done[t] * gae
            self.advantages[t] = gae
        self.returns.copy_(self.advantages + self.values)
        if normalize_advantages:
            a = self.advantages
            a.copy_((a - a.mean()) / (a.std() + 1e-8))

    def mini_batches(
        self,
        num_mini_batches: int,
        num_epochs: int,
        generator: torch.Generator,
        normalize_advantages: bool = False,
    ) -> Iterator[MiniBatch]:
        """Yield ``num_epochs * num_mini_batches`` mini-batches of a fresh permutation per epoch.

        The permutation is drawn on the CPU from ``generator`` (so it is reproducible
        whatever the device); ``normalize_advantages`` normalizes each mini-batch's
        advantages (use it instead of the rollout-wide normalization, not with it).
        """
        n = self.num_steps * self.num_worlds
        if not 1 <= num_mini_batches <= n:
            raise ValueError(f"num_mini_batches must be in [1, {n}], got {num_mini_batches}")
        names = ["actor_obs", "privileged", "estimator_target", "estimator_mask", "actions",
                 "values", "advantages", "returns", "log_probs", "mu", "sigma"]  # fmt: skip
        if self.magnet_target is not None:
            names.append("magnet_target")
        flat = {name: getattr(self, name).flatten(0, 1) for name in names}
        for _ in range(num_epochs):
            perm = torch.randperm(n, generator=generator).to(self.device)
            for idx in torch.tensor_split(perm, num_mini_batches):
                batch = {k: v[idx] for k, v in flat.items()}
                if normalize_advantages:
                    a = batch["advantages"]
                    batch["advantages"] = (a - a.mean()) / (a.std() + 1e-8)
                yield MiniBatch(**batch)
