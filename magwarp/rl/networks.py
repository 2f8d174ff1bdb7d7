"""Actor-critic and concurrent state estimator (Ji et al. 2022), plain MLPs.

Wiring (see docs/learning.md):

    obs_n      = obs_normalizer(obs)                         (W, P)
    est_raw    = estimator(obs_n)                            (W, 11): v (3), h (4), logits (4)
    est        = [v, h, sigmoid(logits)]                     (W, 11)
    actor_obs  = cat(obs_n[:, :k], est, obs_n[:, k:])        (W, P + 11), k = estimator_offset
    mean       = actor(actor_obs)                            (W, 16); action ~ N(mean, std)
    value      = critic(cat(actor_obs, privileged_normalizer(privileged)))

The estimator's outputs enter the actor input as constants: the rollout stores
``actor_obs`` as it was at collection time, so PPO's gradient never reaches the estimator,
which learns from its supervised loss only.

Actions are 12 joint actions then 4 magnet commands, all raw Gaussian samples. The env
turns a magnet on when its raw command is >= 0.5 (paper Eq. magnet activation); the
policy's log-probability and entropy cover all 16 dimensions (a continuous relaxation of
the on/off choice). The magnet means start at 0.5 (an undecided magnet) and their std at
``magnet_init_std``; ``magnet_max_std`` (optional) caps that std, so that the deterministic
action (the mean, used in evaluation) and the sampled one decide alike (docs/training.md).
``joint_max_std`` (optional) caps the joint actions' std the same way, for PPO fine-tuning of
a pretrained actor whose walk wider exploration noise would knock over (docs/results.md).

With ``magnet_regression`` the magnet commands are not sampled: the rollout applies their
mean, PPO's likelihood, KL and entropy cover the 12 joint dimensions only (``ppo_dims``),
and the magnet outputs learn from a supervised regression loss instead (the paper's
"activation signal trained to regress the binary contact indicator"; docs/learning.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import nn

from magwarp.rl.normalizer import EmpiricalNormalizer

NUM_JOINT_ACTIONS = 12
NUM_MAGNET_ACTIONS = 4
NUM_ACTIONS = NUM_JOINT_ACTIONS + NUM_MAGNET_ACTIONS
MAGNET_THRESHOLD = 0.5
ESTIMATOR_SIZE = 11
ESTIMATOR_FIELDS: tuple[tuple[str, int], ...] = (("lin_vel", 3), ("foot_height", 4), ("contact", 4))
CONTACT_SLICE = slice(7, 11)


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, out_gain: float = 1.0) -> nn.Sequential:
    """MLP with ELU hidden activations, orthogonal weights (gain sqrt 2) and zero biases."""
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        lin = nn.Linear(d, h)
        nn.init.orthogonal_(lin.weight, gain=math.sqrt(2.0))
        nn.init.zeros_(lin.bias)
        layers += [lin, nn.ELU()]
        d = h
    out = nn.Linear(d, out_dim)
    nn.init.orthogonal_(out.weight, gain=out_gain)
    nn.init.zeros_(out.bias)
    layers.append(out)
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """Gaussian actor with a state-independent log-std, and a value critic.

    Args:
        actor_obs_dim: actor input size (proprio + 11 estimator outputs).
        privileged_dim: privileged state size (the critic gets actor input + privileged).
        num_actions: 16 (12 joints, then 4 magnets).
        num_magnets: trailing action dimensions that are magnet commands.
        init_std: initial std of the joint actions.
        magnet_init_std: initial std of the magnet commands.
        magnet_mean_init: initial mean (output-layer bias) of the magnet commands.
        magnet_max_std: upper bound of the magnet commands' std (None: unbounded). The
            parameter is left as it is; the distribution clamps it (zero gradient above).
        joint_max_std: upper bound of the joint actions' std (None: unbounded), clamped
            the same way.
        magnet_regression: the magnet commands are deterministic (their mean) and outside
            PPO's likelihood; a supervised loss trains them (``ppo_dims`` = the joints).
    """

    def __init__(
        self,
        actor_obs_dim: int,
        privileged_dim: int,
        num_actions: int = NUM_ACTIONS,
        actor_hidden: Sequence[int] = (256, 128, 64),
        critic_hidden: Sequence[int] = (256, 128, 64),
        init_std: float = 1.0,
        num_magnets: int = NUM_MAGNET_ACTIONS,
        magnet_init_std: float = 1.0,
        magnet_mean_init: float = MAGNET_THRESHOLD,
        magnet_max_std: float | None = None,
        joint_max_std: float | None = None,
        magnet_regression: bool = False,
    ):
        super().__init__()
        for name, cap in (("magnet_max_std", magnet_max_std), ("joint_max_std", joint_max_std)):
            if cap is not None and not cap > 0.0:
                raise ValueError(f"{name} must be > 0, got {cap}")
        self.num_actions = int(num_actions)
        self.num_magnets = int(num_magnets)
        self.magnet_max_std = None if magnet_max_std is None else float(magnet_max_std)
        self.joint_max_std = None if joint_max_std is None else float(joint_max_std)
        self.magnet_regression = bool(magnet_regression)
        self.actor = mlp(actor_obs_dim, actor_hidden, num_actions, out_gain=0.01)
        self.critic = mlp(actor_obs_dim + privileged_dim, critic_hidden, 1, out_gain=1.0)
        log_std = torch.full((num_actions,), math.log(init_std))
        if num_magnets:
            log_std[-num_magnets:] = math.log(magnet_init_std)
            with torch.no_grad():
                self.actor[-1].bias[-num_magnets:] = magnet_mean_init
        self.log_std = nn.Parameter(log_std)

    @property
    def ppo_dims(self) -> int:
        """Leading action dimensions that are sampled and that PPO's likelihood covers."""
        return self.num_actions - (self.num_magnets if self.magnet_regression else 0)

    def action_std(self) -> torch.Tensor:
        """(num_actions,) the std the distribution uses: exp(log_std) under the caps."""
        std = torch.exp(self.log_std)
        j = self.num_actions - self.num_magnets
        joints, magnets = std[:j], std[j:]
        if self.joint_max_std is not None:
            joints = joints.clamp(max=self.joint_max_std)
        if self.magnet_max_std is not None:
            magnets = magnets.clamp(max=self.magnet_max_std)
        return torch.cat([joints, magnets])

    def distribution(self, actor_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, std), each (N, num_actions)."""
        mean = self.actor(actor_obs)
        return mean, self.action_std().expand_as(mean)

    def value(self, actor_obs: torch.Tensor, privileged_n: torch.Tensor) -> torch.Tensor:
        """(N,) state value from the actor input and the normalized privileged state."""
        return self.critic(torch.cat([actor_obs, privileged_n], dim=-1)).squeeze(-1)

    @staticmethod
    def log_prob(actions: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
        """(N,) log-density of a diagonal Gaussian, summed over action dimensions."""
        z = (actions - mean) / std
        return (-0.5 * z * z - torch.log(std) - 0.5 * math.log(2.0 * math.pi)).sum(-1)

    @staticmethod
    def entropy(std: torch.Tensor) -> torch.Tensor:
        """(N,) entropy of a diagonal Gaussian."""
        return (torch.log(std) + 0.5 * (1.0 + math.log(2.0 * math.pi))).sum(-1)


class Estimator(nn.Module):
    """MLP [256, 128] from the normalized proprio vector to 11 raw outputs.

    Raw outputs: base linear velocity (3, m/s, heading frame as the env's target), foot
    heights (4, m), contact logits (4). ``features`` turns them into what the actor sees
    (logits replaced by probabilities).
    """

    def __init__(self, obs_dim: int, hidden: Sequence[int] = (256, 128)):
        super().__init__()
        self.net = mlp(obs_dim, hidden, ESTIMATOR_SIZE, out_gain=1.0)

    def forward(self, obs_n: torch.Tensor) -> torch.Tensor:
        return self.net(obs_n)

    @staticmethod
    def features(raw: torch.Tensor) -> torch.Tensor:
        """(N, 11) [lin vel, heights, contact prob] from raw outputs."""
        return torch.cat([raw[..., :7], torch.sigmoid(raw[..., CONTACT_SLICE])], dim=-1)


class ActOutput(NamedTuple):
    actions: torch.Tensor  # (W, A) raw sampled actions
    log_prob: torch.Tensor  # (W,)
    value: torch.Tensor  # (W,)
    mean: torch.Tensor  # (W, A)
    std: torch.Tensor  # (W, A)
    estimate: torch.Tensor  # (W, 11) [lin vel, heights, contact prob]
    contact_prob: torch.Tensor  # (W, 4)
    actor_obs: torch.Tensor  # (W, P + 11)
    privileged_n: torch.Tensor  # (W, Q)


class ConcurrentPolicy(nn.Module):
    """Normalizers + estimator + actor-critic; ``forward`` = ``act_inference`` (export).

    Args:
        obs_dim: proprio size P (what the env writes).
        privileged_dim: privileged size Q.
        estimator_offset: k, the proprio index before which the 11 estimates go.
        normalize: if False the normalizers are frozen identities (mean 0, var 1).
    """

    def __init__(
        self,
        obs_dim: int,
        privileged_dim: int,
        estimator_offset: int,
        num_actions: int = NUM_ACTIONS,
        actor_hidden: Sequence[int] = (256, 128, 64),
        critic_hidden: Sequence[int] = (256, 128, 64),
        estimator_hidden: Sequence[int] = (256, 128),
        init_std: float = 1.0,
        magnet_init_std: float = 1.0,
        magnet_mean_init: float = MAGNET_THRESHOLD,
        normalize: bool = True,
        normalizer_clip: float = 5.0,
        magnet_max_std: float | None = None,
        joint_max_std: float | None = None,
        magnet_regression: bool = False,
    ):
        super().__init__()
        if not 0 <= estimator_offset <= obs_dim:
            raise ValueError(f"estimator_offset {estimator_offset} outside [0, {obs_dim}]")
        self.obs_dim = int(obs_dim)
        self.privileged_dim = int(privileged_dim)
        self.estimator_offset = int(estimator_offset)
        self.actor_obs_dim = obs_dim + ESTIMATOR_SIZE
        num_magnets = NUM_MAGNET_ACTIONS if num_actions >= NUM_MAGNET_ACTIONS else 0
        self.obs_normalizer = EmpiricalNormalizer(obs_dim, normalizer_clip, frozen=not normalize)
        self.privileged_normalizer = EmpiricalNormalizer(
            privileged_dim, normalizer_clip, frozen=not normalize
        )
        self.estimator = Estimator(obs_dim, estimator_hidden)
        self.actor_critic = ActorCritic(
            self.actor_obs_dim, privileged_dim, num_actions, actor_hidden, critic_hidden,
            init_std, num_magnets, magnet_init_std, magnet_mean_init, magnet_max_std,
            joint_max_std, magnet_regression,
        )  # fmt: skip

    def actor_input(self, obs_n: torch.Tensor, estimate: torch.Tensor) -> torch.Tensor:
        k = self.estimator_offset
        return torch.cat([obs_n[..., :k], estimate, obs_n[..., k:]], dim=-1)

    def estimator_input(self, actor_obs: torch.Tensor) -> torch.Tensor:
        """The normalized proprio vector inside an actor input (estimates removed)."""
        k = self.estimator_offset
        return torch.cat([actor_obs[..., :k], actor_obs[..., k + ESTIMATOR_SIZE :]], dim=-1)

    def act(
        self,
        obs: torch.Tensor,
        privileged: torch.Tensor,
        generator: torch.Generator | None = None,
        update_normalizers: bool = False,
    ) -> ActOutput:
        """Sample actions for raw ``obs`` (W, P) and raw ``privileged`` (W, Q).

        Dimensions past ``actor_critic.ppo_dims`` (regressed magnets) are the mean, and the
        log-probability covers the sampled ones only.
        """
        if update_normalizers:
            self.obs_normalizer.update(obs)
            self.privileged_normalizer.update(privileged)
        obs_n = self.obs_normalizer(obs)
        priv_n = self.privileged_normalizer(privileged)
        estimate = Estimator.features(self.estimator(obs_n)).detach()
        actor_obs = self.actor_input(obs_n, estimate)
        mean, std = self.actor_critic.distribution(actor_obs)
        noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        d = self.actor_critic.ppo_dims
        if d < mean.shape[-1]:
            noise[..., d:] = 0.0
        actions = mean + std * noise
        log_prob = ActorCritic.log_prob(actions[..., :d], mean[..., :d], std[..., :d])
        value = self.actor_critic.value(actor_obs, priv_n)
        return ActOutput(
            actions, log_prob, value, mean, std, estimate, estimate[..., CONTACT_SLICE],
            actor_obs, priv_n,
        )  # fmt: skip

    def actor_observation(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The actor input (W, P + 11) for raw ``obs`` (W, P) and the estimator features
        (W, 11) inside it (no normalizer update)."""
        obs_n = self.obs_normalizer(obs)
        estimate = Estimator.features(self.estimator(obs_n))
        return self.actor_input(obs_n, estimate), estimate

    def value(self, obs: torch.Tensor, privileged: torch.Tensor) -> torch.Tensor:
        """(W,) critic value for raw ``obs`` and ``privileged`` (no normalizer update)."""
        actor_obs, _ = self.actor_observation(obs)
        return self.actor_critic.value(actor_obs, self.privileged_normalizer(privileged))

    def act_inference(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Deterministic (mean) actions (W, 16) and contact probabilities (W, 4) for raw obs."""
        actor_obs, estimate = self.actor_observation(obs)
        mean, _ = self.actor_critic.distribution(actor_obs)
        return mean, estimate[..., CONTACT_SLICE]

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.act_inference(obs)
