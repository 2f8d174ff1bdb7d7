"""Fit the actor's magnet outputs to the gait clock's stance/swing indicator.

The paper's magnet action is "trained to regress the binary contact indicator"; in PPO that
regression only arrives through R_am, a per-step penalty whose gradient on the magnet
mean is buried in the advantage noise (docs/results.md, "Forced release"). This module
does the regression directly, on the last linear layer of the actor only: the rows of the
four magnet outputs are refit by ridge regression on the layer's input features, so the
joint outputs, the trunk, the estimator and the critic stay bit for bit what they were.

Targets (the clock reading of R_am, ``env.reward.magnet_target=clock``): 1 outside the
leg's swing window, 0 in it, at the end time of the control step the action is applied
in; a standing command (exactly zero) has no swing window, so its targets are all 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from magwarp.kernels.reference.magnets import forced_release_ref
from magwarp.rl.networks import CONTACT_SLICE, MAGNET_THRESHOLD, ActorCritic, ConcurrentPolicy

__all__ = [
    "MagnetHeadFit",
    "actor_features",
    "clock_magnet_target",
    "collect_magnet_samples",
    "fit_magnet_head",
]

@dataclass(frozen=True)
class MagnetHeadFit:
    samples: int
    accuracy_before: float
    """Fraction of (sample, leg) pairs whose magnet output is on the target's side of 0.5."""
    accuracy_after: float
    rmse_before: float
    rmse_after: float
    swing_off_before: float
    """Fraction of the swing-window samples (target 0) commanded below 0.5."""
    swing_off_after: float


def clock_magnet_target(t_next: np.ndarray, command: np.ndarray) -> np.ndarray:
    """(W, 4) float32 targets: 0 in the leg's clock swing window at ``t_next`` (W,) [s],
    1 elsewhere and under a standing command ``command`` (W, 3) == 0."""
    # an always-ON command with every world forced: what the forced env lets through
    ones = np.ones((len(t_next), 4), dtype=np.float32)
    return forced_release_ref(ones, t_next, 0.0, command, np.ones(len(t_next), np.int32))


@torch.no_grad()
def actor_features(policy: ConcurrentPolicy, obs: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """For raw proprio ``obs`` (W, P): the input of the actor's last layer (W, H), the mean
    actions (W, A) and the estimator's contact probabilities (W, 4)."""
    actor_obs, estimate = policy.actor_observation(obs)
    actor = policy.actor_critic.actor
    feats = actor[:-1](actor_obs)
    return feats, actor[-1](feats), estimate[..., CONTACT_SLICE]


@torch.no_grad()
def collect_magnet_samples(
    policy: ConcurrentPolicy, env, steps: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Run the policy's mean actions in ``env`` for ``steps`` control steps; return the
    last-layer features (N, H) and the clock targets (N, 4) of every world and step."""
    feats, targets = [], []
    dt = np.float32(env.control_dt)
    for _ in range(steps):
        f, mean, contact = actor_features(policy, env.obs)
        t_next = env.buf.ep_time.numpy() + dt
        targets.append(torch.from_numpy(clock_magnet_target(t_next, env.buf.command.numpy())))
        feats.append(f.clone())
        env.step(mean, contact)
    return torch.cat(feats), torch.cat(targets).to(feats[0].dtype)


def _stats(out: torch.Tensor, target: torch.Tensor) -> tuple[float, float, float]:
    on = out >= MAGNET_THRESHOLD
    acc = float((on == (target >= MAGNET_THRESHOLD)).float().mean())
    rmse = float(torch.sqrt(((out - target) ** 2).mean()))
    swing = target < MAGNET_THRESHOLD
    off = float((~on[swing]).float().mean()) if swing.any() else float("nan")
    return acc, rmse, off


@torch.no_grad()
def fit_magnet_head(
    actor_critic: ActorCritic, feats: torch.Tensor, targets: torch.Tensor, ridge: float = 1e-3
) -> MagnetHeadFit:
    """Refit the magnet rows of the actor's last layer to ``targets`` (N, M) from its input
    ``feats`` (N, H) by ridge regression (``ridge`` times the mean feature power on the
    diagonal, the bias unpenalized); every other parameter is left untouched."""
    m = actor_critic.num_magnets
    if m == 0 or targets.shape[1] != m or feats.shape[0] != targets.shape[0]:
        raise ValueError(f"need (N, H) features and (N, {m}) magnet targets")
    if ridge < 0.0:
        raise ValueError(f"ridge must be >= 0, got {ridge}")
    last = actor_critic.actor[-1]
    before = feats @ last.weight[-m:].T + last.bias[-m:]
    x = torch.cat([feats, torch.ones(len(feats), 1, dtype=feats.dtype)], dim=1).double()
    gram = x.T @ x
    reg = ridge * float(torch.diagonal(gram)[:-1].mean())
    gram[:-1, :-1] += reg * torch.eye(x.shape[1] - 1, dtype=gram.dtype)
    sol = torch.linalg.solve(gram, x.T @ targets.double())  # (H + 1, M)
    last.weight[-m:] = sol[:-1].T.to(last.weight.dtype)
    last.bias[-m:] = sol[-1].to(last.bias.dtype)
    after = feats @ last.weight[-m:].T + last.bias[-m:]
    acc0, rmse0, off0 = _stats(before, targets)
    acc1, rmse1, off1 = _stats(after, targets)
    return MagnetHeadFit(len(feats), acc0, acc1, rmse0, rmse1, off0, off1)
