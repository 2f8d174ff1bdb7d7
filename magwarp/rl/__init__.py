"""The torch learner: PPO with a concurrently trained state estimator (paper §II-D).

Modules: ``protocol`` (the env interface and a toy env), ``networks``, ``normalizer``,
``storage``, ``ppo``, ``runner`` (``OnPolicyRunner``) and ``checkpoint``. Importing this
package imports torch but not warp. See docs/learning.md.
"""

from __future__ import annotations

from magwarp.rl.checkpoint import (
    CheckpointError,
    average_checkpoints,
    check_layout_hash,
    load_checkpoint,
    restore,
    save_checkpoint,
    widen_privileged,
)
from magwarp.rl.networks import ActorCritic, ConcurrentPolicy, Estimator
from magwarp.rl.normalizer import EmpiricalNormalizer
from magwarp.rl.ppo import PPO, PPOConfig
from magwarp.rl.protocol import ToyVecEnv, VecEnv
from magwarp.rl.runner import OnPolicyRunner
from magwarp.rl.storage import MiniBatch, RolloutStorage

__all__ = [
    "PPO",
    "ActorCritic",
    "CheckpointError",
    "ConcurrentPolicy",
    "EmpiricalNormalizer",
    "Estimator",
    "MiniBatch",
    "OnPolicyRunner",
    "PPOConfig",
    "RolloutStorage",
    "ToyVecEnv",
    "VecEnv",
    "average_checkpoints",
    "check_layout_hash",
    "load_checkpoint",
    "restore",
    "save_checkpoint",
    "widen_privileged",
]
