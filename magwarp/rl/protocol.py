"""What the learner needs from an env (``VecEnv``), and a small analytic env that has it.

Tensor attributes are torch tensors on the env's device that the env OVERWRITES IN PLACE
at every ``step`` / ``reset``: whoever keeps a value across a step must clone it (the
rollout storage copies). After ``reset()`` and after every ``step()``:

* ``obs`` (W, P) is the proprioceptive observation of the state the next action acts on
  (post-reset for worlds that just ended);
* ``privileged`` (W, Q) and ``estimator_target`` (W, 11) should describe the same state
  (magwarp's ClimbEnv does, reset worlds included). An env may instead leave the
  *terminal* (pre-reset) state there for worlds that were just reset: then
  ``PPOConfig.estimator_skip_reset_samples = True`` drops those samples from the
  estimator loss;
* ``reward`` (W,) float, ``done`` (W,) int32 (1 = the episode ended in this step, the
  env has already reset the world), ``time_out`` (W,) int32 (1 = ended by the time limit,
  bootstrapped by the learner; implies ``done``).

An env may also have ``magnet_target`` (W, 4): the 0/1 magnet commands wanted for the
action about to be taken (magwarp's ClimbEnv: the gait clock's stance indicator); PPO's
``magnet_loss='regression'`` needs it.

``estimator_target`` = [base linear velocity (3), foot heights (4), contact 0/1 (4)];
``estimator_offset`` is the proprio index before which the 11 estimator outputs are
inserted to form the actor input. ``step`` returns ``(obs, reward, done, extras)``;
``extras`` may hold ``terms`` (W, n_terms), logged by the names in ``env.term_names``,
and ``cause`` (W,) int32 termination causes (0 none, 1-5 fell reasons, 6 stuck,
7 time-out; names in ``env.cause_names`` if the env has it).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch

CAUSE_NAMES: tuple[str, ...] = (
    "none", "fall_speed", "height", "tilt", "base_contact", "non_finite", "stuck", "time_out",
)  # fmt: skip
"""Default cause-code names, the same as ``magwarp.kernels.reference.termination.CAUSE_NAMES``."""


@runtime_checkable
class VecEnv(Protocol):
    """A batch of ``num_worlds`` environments with shared-memory torch outputs."""

    num_worlds: int
    device: str  # warp device string ("cpu", "cuda:0"); torch.device(device) is used
    num_actions: int  # 16: 12 joint actions then 4 magnet commands
    estimator_offset: int
    obs: torch.Tensor
    privileged: torch.Tensor
    estimator_target: torch.Tensor
    reward: torch.Tensor
    done: torch.Tensor
    time_out: torch.Tensor

    def step(
        self, actions: torch.Tensor, contact_prob: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]: ...

    def reset(self) -> torch.Tensor: ...

    def set_iteration(self, iteration: int) -> None: ...


def torch_device(env_device: str) -> torch.device:
    """The torch device of a warp device string ("cpu", "cuda", "cuda:1")."""
    return torch.device(str(env_device))


class ToyVecEnv:
    """Analytic contextual-bandit env with the ``VecEnv`` layout, for tests and smoke runs.

    Each step draws a fresh context z ~ U[-1, 1]^P (the obs); the best action is
    a* = M z (a fixed random matrix, magnets included) and the reward is
    -mean_j (a_j - a*_j)^2, so an optimal policy scores 0 and a random N(0, 1) one about
    -(1 + mean a*^2). ``magnet_target`` is (a*'s magnet part >= 0.5). Estimator targets
    are known functions of z: "velocity" = first 3 rows of a fixed matrix times z,
    "heights" = 0.05 * sigmoid(...) m, contacts = (... > 0).
    Episodes last ``episode_length`` steps (time-out, cause 7) unless the squared error
    exceeds ``fail_error`` (cause 1). Deterministic given ``seed``.
    """

    term_names = ("error", "magnet_on")
    cause_names = CAUSE_NAMES

    def __init__(
        self,
        num_worlds: int = 64,
        obs_dim: int = 6,
        privileged_dim: int = 3,
        num_actions: int = 16,
        estimator_offset: int = 2,
        episode_length: int = 12,
        fail_error: float = 4.0,
        seed: int = 0,
        device: str = "cpu",
    ):
        self.num_worlds = W = int(num_worlds)
        self.device = device
        self.num_actions = int(num_actions)
        self.estimator_offset = int(estimator_offset)
        self.episode_length = int(episode_length)
        self.fail_error = float(fail_error)
        self.iteration = 0
        dev = torch_device(device)
        self._gen = torch.Generator(device=dev)
        self._gen.manual_seed(int(seed))
        g = torch.Generator().manual_seed(12345)  # the task itself is fixed
        self._m_act = (torch.randn(num_actions, obs_dim, generator=g) * 0.5).to(dev)
        self._m_est = torch.randn(11, obs_dim, generator=g).to(dev)
        self._privileged_dim = privileged_dim
        z = lambda *s, dt=torch.float32: torch.zeros(*s, dtype=dt, device=dev)  # noqa: E731
        self.obs = z(W, obs_dim)
        self.privileged = z(W, privileged_dim)
        self.estimator_target = z(W, 11)
        self.magnet_target = z(W, 4)
        self.reward = z(W)
        self.done = z(W, dt=torch.int32)
        self.time_out = z(W, dt=torch.int32)
        self.cause = z(W, dt=torch.int32)
        self.terms = z(W, len(self.term_names))
        self.ep_step = z(W, dt=torch.int32)
        self.last_contact_prob: torch.Tensor | None = None
        self.steps_taken = 0

    def best_action(self, obs: torch.Tensor) -> torch.Tensor:
        return obs @ self._m_act.T

    def _observe(self) -> None:
        self.obs.uniform_(-1.0, 1.0, generator=self._gen)
        e = self.obs @ self._m_est.T
        self.estimator_target[:, :3] = e[:, :3]
        self.estimator_target[:, 3:7] = 0.05 * torch.sigmoid(e[:, 3:7])
        self.estimator_target[:, 7:] = (e[:, 7:] > 0).float()
        self.privileged.copy_(self.obs[:, : self._privileged_dim])
        if self.num_actions >= 4:
            self.magnet_target.copy_((self.best_action(self.obs)[:, -4:] >= 0.5).float())

    def set_iteration(self, iteration: int) -> None:
        self.iteration = int(iteration)

    def reset(self) -> torch.Tensor:
        self.ep_step.zero_()
        self.done.zero_()
        self.time_out.zero_()
        self.cause.zero_()
        self._observe()
        return self.obs

    def step(
        self, actions: torch.Tensor, contact_prob: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        err = (actions - self.best_action(self.obs)).square().mean(-1)
        self.reward.copy_(-err)
        self.terms[:, 0] = err
        self.terms[:, 1] = (actions[:, -4:] >= 0.5).float().mean(-1)
        self.ep_step += 1
        timed = self.ep_step >= self.episode_length
        fell = (err > self.fail_error) & ~timed
        self.time_out.copy_(timed.to(torch.int32))
        self.done.copy_((timed | fell).to(torch.int32))
        self.cause.copy_(torch.where(timed, 7, torch.where(fell, 1, 0)).to(torch.int32))
        self.ep_step.mul_(1 - self.done)
        self.last_contact_prob = None if contact_prob is None else contact_prob.clone()
        self.steps_taken += 1
        self._observe()
        extras = {"time_out": self.time_out, "terms": self.terms, "cause": self.cause}
        return self.obs, self.reward, self.done, extras
