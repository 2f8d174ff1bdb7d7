"""On-policy training loop for any env that satisfies ``magwarp.rl.protocol.VecEnv``.

Per iteration ``it``: ``env.set_iteration(it)``, collect ``num_steps_per_env`` steps under
``torch.inference_mode()``, compute GAE, run the PPO + estimator update, return a flat dict
of statistics. The step loop has no host synchronisation of its own: episode returns,
lengths, termination causes, reward terms are accumulated in device tensors and read
with one copy per iteration. (The adaptive learning rate reads the KL once per
mini-batch, in the update, not in the step loop.)

With a ``Communicator`` (data-parallel training, docs/distributed.md) each rank runs
this loop on its own env; the weights start as rank 0's, gradients are averaged, the
normalizers and advantage normalization see every rank's samples, and the statistics
of an iteration (and ``total_steps``) cover all ranks.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

from magwarp.rl.distributed import Communicator
from magwarp.rl.networks import ConcurrentPolicy
from magwarp.rl.ppo import PPO, PPOConfig
from magwarp.rl.protocol import CAUSE_NAMES, VecEnv, torch_device
from magwarp.rl.storage import RolloutStorage

IterationCallback = Callable[[int, dict[str, Any]], bool | None]
"""Called after every iteration with (iteration, stats); returning True stops learning."""


class OnPolicyRunner:
    """PPO with a concurrent estimator on a ``VecEnv``.

    Args:
        env: the env (its tensors live on ``torch.device(env.device)``).
        ppo_cfg: hyper-parameters (defaults: ``PPOConfig()``).
        device: torch device for the networks; None = the env's device. Must be the env's.
        seed: seeds the network initialization (in a forked RNG scope: the global torch
            RNG is left alone), the action-noise generator (seed) and the mini-batch
            permutation generator (seed + 1).
        log_fn: called with every iteration's stats dict.
        iteration_callback: called after every iteration of every ``learn`` call.
        comm: data-parallel training over ranks (None: one process). Every rank must
            build its runner (the weights are broadcast from rank 0 here) and call
            ``learn`` with the same iterations.
    """

    def __init__(
        self,
        env: VecEnv,
        ppo_cfg: PPOConfig | None = None,
        device: str | torch.device | None = None,
        seed: int = 0,
        log_fn: Callable[[dict[str, Any]], None] | None = None,
        iteration_callback: IterationCallback | None = None,
        comm: Communicator | None = None,
    ):
        self.env = env
        self.cfg = cfg = ppo_cfg or PPOConfig()
        env_device = torch_device(env.device)
        self.device = torch.device(device) if device is not None else env_device
        if self.device != env_device and not (
            self.device.type == env_device.type == "cuda"
            and (self.device.index or 0) == (env_device.index or 0)
        ):
            raise ValueError(f"runner device {self.device} differs from env device {env_device}")
        self.seed = int(seed)
        self.log_fn = log_fn
        self.iteration_callback = iteration_callback
        W = self.num_worlds = int(env.num_worlds)
        obs_dim = int(env.obs.shape[-1])
        priv_dim = int(env.privileged.shape[-1])
        self.num_actions = int(env.num_actions)
        devices = [self.device] if self.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(self.seed)
            self.policy = ConcurrentPolicy(
                obs_dim, priv_dim, int(env.estimator_offset), self.num_actions,
                cfg.actor_hidden, cfg.critic_hidden, cfg.estimator_hidden, cfg.init_std,
                cfg.magnet_init_std, cfg.magnet_mean_init, cfg.normalize_observations,
                cfg.normalizer_clip, cfg.magnet_max_std, cfg.joint_max_std,
                cfg.magnet_loss == "regression",
            ).to(self.device)  # fmt: skip
        self.action_generator = torch.Generator(device=self.device)
        self.action_generator.manual_seed(self.seed)
        self.shuffle_generator = torch.Generator()
        self.shuffle_generator.manual_seed(self.seed + 1)
        self.comm = comm
        self.world_size = comm.world_size if comm is not None else 1
        self.alg = PPO(self.policy, cfg, self.shuffle_generator, comm)
        if comm is not None:
            self.policy.obs_normalizer.all_reduce = comm.all_reduce_sum_
            self.policy.privileged_normalizer.all_reduce = comm.all_reduce_sum_
            self.broadcast_from_main()
        self._regress_magnets = cfg.magnet_loss == "regression"
        if self._regress_magnets and getattr(env, "magnet_target", None) is None:
            raise ValueError("ppo magnet_loss='regression' needs an env with a magnet_target")
        n_magnets = self.num_actions - self.policy.actor_critic.ppo_dims
        self.storage = RolloutStorage(
            cfg.num_steps_per_env, W, self.policy.actor_obs_dim, priv_dim, self.num_actions,
            device=self.device, magnet_target_dim=n_magnets,
        )  # fmt: skip
        # reward terms (extras["terms"] columns) and per-world scalars logged as terms too
        self._env_terms: tuple[str, ...] = tuple(getattr(env, "term_names", ()) or ())
        self._scalar_terms: tuple[str, ...] = tuple(getattr(env, "scalar_term_names", ()) or ())
        self.term_names: tuple[str, ...] = self._env_terms + self._scalar_terms
        self.cause_names: tuple[str, ...] = tuple(getattr(env, "cause_names", CAUSE_NAMES))
        z = lambda *s: torch.zeros(*s, device=self.device)  # noqa: E731
        self._ep_return = z(W)
        self._ep_length = z(W)
        self._est_valid = torch.ones(W, device=self.device)
        self._ones = torch.ones(W, device=self.device)
        # per-iteration accumulators: [reward sum, episodes, return sum, length sum]
        self._acc = z(4)
        self._cause_count = z(len(self.cause_names))
        self._term_sum = z(max(len(self.term_names), 1))
        self.iteration = 0
        self.total_steps = 0
        self._needs_reset = True

    # ------------------------------------------------------------------ state

    def broadcast_from_main(self) -> None:
        """Give every rank rank 0's weights, normalizer statistics and learning rate.

        Called when the runner is built; call it again after restoring a checkpoint on
        every rank (the optimizer states are not broadcast: every rank restores the same
        file, or starts with fresh ones).
        """
        if self.comm is None:
            return
        self.comm.broadcast_module_(self.policy)  # with the normalizers' float32 copies
        self.alg.set_learning_rate(self.comm.broadcast_float(self.alg.learning_rate))

    def request_reset(self) -> None:
        """Reset the env (and episode trackers) at the start of the next ``learn``."""
        self._needs_reset = True

    def _reset_env(self) -> None:
        self.env.reset()
        self._ep_return.zero_()
        self._ep_length.zero_()
        self._est_valid.fill_(1.0)
        self._needs_reset = False

    def _update_normalizer_freeze(self, it: int) -> None:
        c = self.cfg
        frozen = not c.normalize_observations or (
            c.normalizer_update_until is not None and it >= c.normalizer_update_until
        )
        self.policy.obs_normalizer.frozen = frozen
        self.policy.privileged_normalizer.frozen = frozen

    # ------------------------------------------------------------------ rollout

    def _collect(self) -> None:
        env, pol, st, cfg = self.env, self.policy, self.storage, self.cfg
        st.clear()
        obs = env.obs
        has_terms = bool(self.term_names)
        for _ in range(cfg.num_steps_per_env):
            out = pol.act(obs, env.privileged, self.action_generator, update_normalizers=True)
            mask = self._est_valid if cfg.estimator_skip_reset_samples else self._ones
            st.add_inputs(
                out.actor_obs, out.privileged_n, env.estimator_target, mask, out.actions,
                out.value, out.log_prob, out.mean, out.std,
                env.magnet_target if self._regress_magnets else None,
            )  # fmt: skip
            obs, reward, done, extras = env.step(out.actions, contact_prob=out.contact_prob)
            st.add_outcome(reward, done, env.time_out)
            d = done.to(torch.float32)
            self._est_valid.copy_(1.0 - d)
            self._ep_return.add_(reward)
            self._ep_length.add_(1.0)
            self._acc[0].add_(reward.sum())
            self._acc[1].add_(d.sum())
            self._acc[2].add_((self._ep_return * d).sum())
            self._acc[3].add_((self._ep_length * d).sum())
            self._ep_return.mul_(1.0 - d)
            self._ep_length.mul_(1.0 - d)
            cause = extras.get("cause")
            if cause is not None:
                idx = cause.to(torch.long).clamp(0, len(self.cause_names) - 1)
                self._cause_count.index_add_(0, idx, d)
            if has_terms and "terms" in extras:
                n = len(self._env_terms)
                self._term_sum[:n].add_(extras["terms"].sum(0))
                for i, name in enumerate(self._scalar_terms):
                    self._term_sum[n + i].add_(extras[name].sum())
        last_values = pol.value(obs, env.privileged)
        norm = cfg.advantage_normalization == "rollout"
        st.compute_returns(
            last_values, cfg.gamma, cfg.lam, normalize_advantages=norm and self.comm is None
        )
        if norm and self.comm is not None:
            # over every rank's rollout, as one process holding all worlds would
            a = st.advantages
            mean, std = self.comm.mean_std(a)
            a.copy_((a - mean) / (std + 1e-8))

    def _read_stats(self) -> dict[str, Any]:
        parts = [self._acc, self._cause_count]
        if self.term_names:
            parts.append(self._term_sum)
        flat = torch.cat(parts)
        if self.comm is not None:
            self.comm.all_reduce_sum_(flat)
        host = flat.cpu().tolist()  # the one host read of the iteration
        for t in parts:
            t.zero_()
        n_steps = self.cfg.num_steps_per_env * self.num_worlds * self.world_size
        reward_sum, episodes, ret_sum, len_sum = host[:4]
        stats: dict[str, Any] = {
            "mean_reward": reward_sum / n_steps,
            "episodes": round(episodes),
            "mean_episode_return": ret_sum / episodes if episodes > 0 else None,
            "mean_episode_length": len_sum / episodes if episodes > 0 else None,
        }
        nc = len(self.cause_names)
        for name, count in zip(self.cause_names, host[4 : 4 + nc], strict=True):
            stats[f"termination/{name}"] = round(count)
        if self.term_names:
            for name, s in zip(self.term_names, host[4 + nc :], strict=True):
                stats[f"term/{name}"] = s / n_steps
        return stats

    # ------------------------------------------------------------------ learning

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def learn(
        self,
        start_iteration: int,
        stop_iteration: int,
        on_iteration: IterationCallback | None = None,
    ) -> list[dict[str, Any]]:
        """Run iterations ``start_iteration .. stop_iteration - 1``; their stats, in order.

        Afterwards ``self.iteration`` is the next iteration to run (what a checkpoint
        stores). The env is reset before the first rollout of a fresh or restored runner.
        With ``comm``, ``steps_per_s`` and ``total_steps`` count every rank's steps, the
        timings are this rank's, and a stop requested on any rank stops all of them.
        """
        history: list[dict[str, Any]] = []
        self.iteration = int(start_iteration)
        for it in range(int(start_iteration), int(stop_iteration)):
            self.env.set_iteration(it)
            self._update_normalizer_freeze(it)
            if self._needs_reset:
                self._reset_env()
            self._sync()
            t0 = time.perf_counter()
            with torch.inference_mode():
                self._collect()
            self._sync()
            t1 = time.perf_counter()
            warmup = self.cfg.critic_warmup_until
            losses = self.alg.update(self.storage, train_actor=warmup is None or it >= warmup)
            self._sync()
            t2 = time.perf_counter()
            steps = self.cfg.num_steps_per_env * self.num_worlds * self.world_size
            self.total_steps += steps
            self.iteration = it + 1
            stats = {"iteration": it, **self._read_stats()}
            stats.update({f"ppo/{k}": v for k, v in losses.items()})
            stats.update({
                "collection_s": t1 - t0, "learn_s": t2 - t1,
                "steps_per_s": steps / max(t2 - t0, 1e-9), "total_steps": self.total_steps,
            })  # fmt: skip
            history.append(stats)
            if self.log_fn is not None:
                self.log_fn(stats)
            stop = False
            for cb in (self.iteration_callback, on_iteration):
                if cb is not None and cb(it, stats):
                    stop = True
            if self.comm is not None:
                stop = self.comm.any(stop)  # every rank stops after the same iteration
            if stop:
                break
        return history

    def inference_policy(self) -> ConcurrentPolicy:
        """The policy in eval mode: ``policy(obs) -> (mean actions, contact prob)``."""
        return self.policy.eval()
