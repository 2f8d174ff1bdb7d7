"""PPO (clipped surrogate, clipped value loss, adaptive-KL learning rate) plus the
concurrent estimator's supervised update, on the same mini-batches.

The actor-critic (with its log-std) and the estimator have separate Adam optimizers: the
adaptive KL schedule changes only the actor-critic's learning rate, and the estimator's
gradient never mixes with PPO's (its inputs in the actor are stored constants).
Data-parallel training (``comm``) averages the gradients over the ranks after every
backward and agrees the KL across them (docs/distributed.md).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from magwarp.rl.distributed import Communicator, mean_std_from_sums
from magwarp.rl.networks import MAGNET_THRESHOLD, ConcurrentPolicy
from magwarp.rl.storage import MiniBatch, RolloutStorage


@dataclass
class PPOConfig:
    """PPO, estimator and network hyper-parameters (docs/learning.md lists them all)."""

    # rollout
    num_steps_per_env: int = 24
    gamma: float = 0.99
    lam: float = 0.95
    # PPO
    clip_param: float = 0.2
    value_clip: float = 0.2  # <= 0 disables value clipping
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.005
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    max_grad_norm: float = 1.0
    learning_rate: float = 1e-3
    schedule: str = "adaptive"  # "adaptive" (KL-driven) or "fixed"
    desired_kl: float = 0.01
    lr_factor: float = 1.5
    lr_min: float = 1e-5
    lr_max: float = 1e-2
    advantage_normalization: str = "rollout"  # "rollout", "minibatch" or "none"
    # estimator (own Adam optimizer, same mini-batches)
    estimator_learning_rate: float = 1e-3
    estimator_max_grad_norm: float = 1.0
    estimator_lin_vel_weight: float = 1.0
    estimator_height_weight: float = 100.0  # heights in m: x100 = MSE in (10 cm)^2
    estimator_contact_weight: float = 1.0
    estimator_skip_reset_samples: bool = False  # True for an env with terminal-state targets
    # networks
    actor_hidden: tuple[int, ...] = (256, 128, 64)
    critic_hidden: tuple[int, ...] = (256, 128, 64)
    estimator_hidden: tuple[int, ...] = (256, 128)
    init_std: float = 0.3  # joint actions; see docs/training.md for why not 1.0
    magnet_init_std: float = 0.5
    magnet_mean_init: float = 0.5
    magnet_max_std: float | None = None  # cap of the magnet commands' std (None: none)
    joint_max_std: float | None = None  # cap of the joint actions' std (None: none)
    # magnet commands: "ppo" (sampled, in the likelihood) or "regression" (deterministic,
    # trained by an MSE to the env's magnet_target; PPO covers the joints only)
    magnet_loss: str = "ppo"
    magnet_regression_coef: float = 1.0
    # observation normalization
    normalize_observations: bool = True
    normalizer_clip: float = 5.0
    normalizer_update_until: int | None = None  # iteration from which statistics freeze
    # iteration before which only the critic and the estimator learn (a pretrained actor)
    critic_warmup_until: int | None = None

    def __post_init__(self) -> None:
        for name in ("actor_hidden", "critic_hidden", "estimator_hidden"):
            setattr(self, name, tuple(int(h) for h in getattr(self, name)))
        if self.schedule not in ("adaptive", "fixed"):
            raise ValueError(f"schedule must be 'adaptive' or 'fixed', got {self.schedule!r}")
        if self.advantage_normalization not in ("rollout", "minibatch", "none"):
            raise ValueError(
                "advantage_normalization must be 'rollout', 'minibatch' or 'none', "
                f"got {self.advantage_normalization!r}"
            )
        if self.magnet_loss not in ("ppo", "regression"):
            raise ValueError(f"magnet_loss must be 'ppo' or 'regression', got {self.magnet_loss!r}")
        if not self.magnet_regression_coef >= 0.0:
            coef = self.magnet_regression_coef
            raise ValueError(f"magnet_regression_coef must be >= 0, got {coef}")
        for name in ("magnet_max_std", "joint_max_std"):
            cap = getattr(self, name)
            if cap is not None and not cap > 0.0:
                raise ValueError(f"{name} must be > 0, got {cap}")
        if self.num_steps_per_env < 1 or self.num_learning_epochs < 1:
            raise ValueError("num_steps_per_env and num_learning_epochs must be >= 1")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for name in ("actor_hidden", "critic_hidden", "estimator_hidden"):
            d[name] = list(d[name])
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PPOConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown PPOConfig fields: {sorted(unknown)}")
        return cls(**d)


def gaussian_kl(
    mu_old: torch.Tensor, sigma_old: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor
) -> torch.Tensor:
    """(N,) KL(old || new) of diagonal Gaussians, summed over action dimensions."""
    return (
        torch.log(sigma / sigma_old)
        + (sigma_old.square() + (mu_old - mu).square()) / (2.0 * sigma.square())
        - 0.5
    ).sum(-1)


def estimator_losses(
    raw: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor,
    count: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(lin vel MSE, foot height MSE, contact BCE) over the samples with mask 1.

    ``raw`` (B, 11) are the estimator's raw outputs (contact as logits), ``target``
    (B, 11) = [lin vel 3, foot heights 4, contact 0/1 4]. ``count`` replaces the divisor
    ``max(mask.sum(), 1)`` (data-parallel training passes the global count / ranks, so
    that the averaged gradient is the global mean's).
    """
    w = mask.unsqueeze(-1)
    n = mask.sum().clamp_min(1.0) if count is None else count
    v = ((raw[:, :3] - target[:, :3]).square() * w).sum() / (3.0 * n)
    h = ((raw[:, 3:7] - target[:, 3:7]).square() * w).sum() / (4.0 * n)
    bce = F.binary_cross_entropy_with_logits(raw[:, 7:11], target[:, 7:11], reduction="none")
    c = (bce * w).sum() / (4.0 * n)
    return v, h, c


def magnet_regression_loss(
    magnet_mean: torch.Tensor, target: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """(MSE of the magnet means (B, 4) to their 0/1 targets, fraction of (sample, magnet)
    pairs on the target's side of the activation threshold)."""
    mse = (magnet_mean - target).square().mean()
    with torch.no_grad():
        agree = ((magnet_mean >= MAGNET_THRESHOLD) == (target >= MAGNET_THRESHOLD)).float().mean()
    return mse, agree


def normalize(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    return (x - mean) / (std + 1e-8)


class PPO:
    """The learner: owns the optimizers and the current learning rate.

    Args:
        policy: the ConcurrentPolicy to train (already on its device).
        cfg: hyper-parameters.
        generator: CPU torch.Generator for the mini-batch permutations.
        comm: data-parallel training (``magwarp.rl.distributed.Communicator``): gradients
            averaged over the ranks, KL, estimator count and mini-batch advantage moments
            agreed; None = one process.
    """

    def __init__(
        self,
        policy: ConcurrentPolicy,
        cfg: PPOConfig,
        generator: torch.Generator,
        comm: Communicator | None = None,
    ):
        self.policy = policy
        self.cfg = cfg
        self.generator = generator
        self.comm = comm
        self.learning_rate = float(cfg.learning_rate)
        self.optimizer = torch.optim.Adam(policy.actor_critic.parameters(), lr=self.learning_rate)
        self.estimator_optimizer = torch.optim.Adam(
            policy.estimator.parameters(), lr=cfg.estimator_learning_rate
        )

    def set_learning_rate(self, lr: float) -> None:
        self.learning_rate = float(lr)
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate

    def _adapt_learning_rate(self, kl_mean: float) -> None:
        c = self.cfg
        lr = self.learning_rate
        if kl_mean > 2.0 * c.desired_kl:
            lr = max(c.lr_min, lr / c.lr_factor)
        elif 0.0 < kl_mean < 0.5 * c.desired_kl:
            lr = min(c.lr_max, lr * c.lr_factor)
        self.set_learning_rate(lr)

    def _agree(
        self, kl: torch.Tensor, mb: MiniBatch, adv_moments: bool
    ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor] | None]:
        """One all-reduce: (mean KL, estimator divisor, advantage mean/std or None).

        Every rank's mini-batch has the same size, so the mean of the ranks' KL means is
        the global mean. The estimator divisor is the global masked count / ranks: with
        it, the averaged gradient is the gradient of the global masked mean.
        """
        comm = self.comm
        parts = [kl.detach().to(torch.float64).reshape(1),
                 mb.estimator_mask.sum().to(torch.float64).reshape(1)]  # fmt: skip
        if adv_moments:
            a = mb.advantages.detach().to(torch.float64)
            parts.append(torch.stack([a.new_tensor(float(a.numel())), a.sum(), a.square().sum()]))
        buf = comm.all_reduce_sum_(torch.cat(parts))
        k = float(comm.world_size)
        kl_all = (buf[0] / k).to(kl.dtype)
        est_div = (buf[1].clamp_min(1.0) / k).to(mb.estimator_mask.dtype)
        moments = None
        if adv_moments:
            moments = mean_std_from_sums(buf[2], buf[3], buf[4], mb.advantages.dtype)
        return kl_all, est_div, moments

    def ppo_gradients(
        self, mb: MiniBatch, train_actor: bool = True
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor | None]:
        """PPO losses of one mini-batch; the gradient in the actor-critic's ``.grad``.

        Adapts the learning rate (adaptive schedule) from the mini-batch KL. With
        ``comm`` the gradient is the ranks' average and the second value is the agreed
        estimator divisor for :meth:`estimator_gradients` (None in one process).
        ``train_actor`` False: the loss is the value loss alone and unclipped (the clip
        bounds each step from the stale predictions the warm-up is there to correct), the
        actor's mean and log-std get no gradient (``None``, so Adam leaves them and their
        moments as they are) and the learning rate is not adapted.
        """
        c, ac = self.cfg, self.policy.actor_critic
        mean, std = ac.distribution(mb.actor_obs)
        d = ac.ppo_dims  # the regressed magnets are outside the likelihood, KL and entropy
        with torch.no_grad():
            kl = gaussian_kl(mb.mu[:, :d], mb.sigma[:, :d], mean[:, :d], std[:, :d]).mean()
        adv = mb.advantages
        norm_mb = c.advantage_normalization == "minibatch"
        est_div = None
        if self.comm is not None:
            kl, est_div, moments = self._agree(kl, mb, norm_mb)
            if moments is not None:
                adv = normalize(adv, *moments)
        elif norm_mb:
            adv = normalize(adv, adv.mean(), adv.std())
        if c.schedule == "adaptive" and train_actor:
            # One host read per mini-batch (not in the env step loop).
            self._adapt_learning_rate(float(kl))
        log_prob = ac.log_prob(mb.actions[:, :d], mean[:, :d], std[:, :d])
        entropy = ac.entropy(std[:, :d]).mean()
        ratio = torch.exp(log_prob - mb.log_probs)
        surr = -torch.min(
            ratio * adv, torch.clamp(ratio, 1.0 - c.clip_param, 1.0 + c.clip_param) * adv
        ).mean()
        value = ac.value(mb.actor_obs, mb.privileged)
        if c.value_clip > 0 and train_actor:
            v_clipped = mb.values + (value - mb.values).clamp(-c.value_clip, c.value_clip)
            value_loss = torch.max(
                (value - mb.returns).square(), (v_clipped - mb.returns).square()
            ).mean()
        else:
            value_loss = (value - mb.returns).square().mean()
        loss = c.value_loss_coef * value_loss
        extra: dict[str, torch.Tensor] = {}
        if train_actor:
            loss = loss + surr - c.entropy_coef * entropy
        if d < mean.shape[-1]:
            if mb.magnet_target is None:
                raise ValueError("magnet_loss='regression' needs mini-batches with magnet_target")
            reg, agree = magnet_regression_loss(mean[:, d:], mb.magnet_target)
            if train_actor:
                loss = loss + c.magnet_regression_coef * reg
            extra = {"magnet_regression": reg.detach(), "magnet_agreement": agree}
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.comm is not None:
            self.comm.average_gradients(ac.parameters())
        if not train_actor:
            for p in (*ac.actor.parameters(), ac.log_std):
                p.grad = None
        clip_frac = ((ratio - 1.0).abs() > c.clip_param).float().mean()
        return {
            "surrogate": surr.detach(), "value": value_loss.detach(),
            "entropy": entropy.detach(), "kl": kl, "clip_fraction": clip_frac.detach(),
            **extra,
        }, est_div  # fmt: skip

    def estimator_gradients(
        self, mb: MiniBatch, count: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """Estimator losses of one mini-batch; the gradient in the estimator's ``.grad``.

        ``count``: the divisor :meth:`ppo_gradients` agreed (data-parallel training).
        """
        c, pol = self.cfg, self.policy
        raw = pol.estimator(pol.estimator_input(mb.actor_obs))
        v, h, b = estimator_losses(raw, mb.estimator_target, mb.estimator_mask, count)
        loss = (
            c.estimator_lin_vel_weight * v
            + c.estimator_height_weight * h
            + c.estimator_contact_weight * b
        )
        self.estimator_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.comm is not None:
            self.comm.average_gradients(pol.estimator.parameters())
        return {
            "estimator": loss.detach(), "estimator_lin_vel": v.detach(),
            "estimator_height": h.detach(), "estimator_contact": b.detach(),
        }  # fmt: skip

    def _ppo_step(
        self, mb: MiniBatch, train_actor: bool = True
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor | None]:
        parts = self.ppo_gradients(mb, train_actor)
        torch.nn.utils.clip_grad_norm_(
            self.policy.actor_critic.parameters(), self.cfg.max_grad_norm
        )
        self.optimizer.step()
        return parts

    def _estimator_step(
        self, mb: MiniBatch, count: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        parts = self.estimator_gradients(mb, count)
        torch.nn.utils.clip_grad_norm_(
            self.policy.estimator.parameters(), self.cfg.estimator_max_grad_norm
        )
        self.estimator_optimizer.step()
        return parts

    def update(self, storage: RolloutStorage, train_actor: bool = True) -> dict[str, float]:
        """Run the PPO epochs on a filled storage (returns computed); mean losses.

        ``train_actor`` False: a critic warm-up update (see :meth:`ppo_gradients`).

        Keys: surrogate, value, entropy, kl, clip_fraction, lr (after the update),
        action_std, estimator (weighted total), estimator_lin_vel (MSE, (m/s)^2),
        estimator_height (MSE, m^2), estimator_contact (BCE); with regressed magnets also
        magnet_regression (MSE) and magnet_agreement (fraction on the target's side of
        0.5). With ``comm``, every loss is the mean over the ranks.
        """
        c = self.cfg
        sums: dict[str, torch.Tensor] = {}
        n = 0
        batches = storage.mini_batches(c.num_mini_batches, c.num_learning_epochs, self.generator)
        for mb in batches:
            parts, est_div = self._ppo_step(mb, train_actor)
            parts.update(self._estimator_step(mb, est_div))
            for k, v in parts.items():
                sums[k] = sums[k] + v if k in sums else v.clone()
            n += 1
        keys = list(sums)
        total = torch.stack([sums[k].to(torch.float64) for k in keys])
        if self.comm is not None:
            # KL is already the global mean; averaging it again changes nothing
            total = self.comm.all_reduce_sum_(total) / self.comm.world_size
        out = dict(zip(keys, (v / n for v in total.tolist()), strict=True))
        out["lr"] = self.learning_rate
        out["action_std"] = float(self.policy.actor_critic.action_std().detach().mean())
        for k, v in out.items():
            if not math.isfinite(v):
                raise FloatingPointError(f"PPO update produced a non-finite {k}: {v}")
        return out
