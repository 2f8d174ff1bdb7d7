"""The torch learner: PPO learns an analytic task, the estimator learns, GAE, normalizer."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from magwarp.rl import (
    PPO,
    ActorCritic,
    ConcurrentPolicy,
    EmpiricalNormalizer,
    MiniBatch,
    OnPolicyRunner,
    PPOConfig,
    RolloutStorage,
    ToyVecEnv,
    VecEnv,
)
from magwarp.rl.ppo import estimator_losses, gaussian_kl
from magwarp.rl.protocol import CAUSE_NAMES

SMALL = dict(actor_hidden=(64, 64), critic_hidden=(64, 64), estimator_hidden=(64,))


pytestmark = pytest.mark.usefixtures("torch_one_thread")


def _mean_action_error(runner: OnPolicyRunner, env: ToyVecEnv, obs: torch.Tensor) -> float:
    with torch.inference_mode():
        mean, _ = runner.policy.act_inference(obs)
        return float((mean - env.best_action(obs)).square().mean())


def test_toy_env_satisfies_protocol():
    env = ToyVecEnv(num_worlds=4)
    assert isinstance(env, VecEnv)
    assert env.obs.shape == (4, 6) and env.estimator_target.shape == (4, 11)


def test_ppo_learns_toy_task():
    env = ToyVecEnv(num_worlds=32, seed=3, fail_error=100.0)
    # a contextual bandit: short horizon, so the critic's targets stay small
    cfg = PPOConfig(num_steps_per_env=16, gamma=0.5, init_std=1.0, magnet_init_std=1.0, **SMALL)
    runner = OnPolicyRunner(env, cfg, seed=3)
    probe = torch.rand(256, 6, generator=torch.Generator().manual_seed(9)) * 2 - 1
    err0 = _mean_action_error(runner, env, probe)
    hist = runner.learn(0, 25)
    err1 = _mean_action_error(runner, env, probe)
    r_first = np.mean([h["mean_reward"] for h in hist[:3]])
    r_last = np.mean([h["mean_reward"] for h in hist[-3:]])
    # the policy mean moves towards a* = M z (error 0.56 -> ~0.03 when this was written)
    assert err1 < 0.2 * err0, (err0, err1)
    # and the sampled reward (optimum 0) improves by a large margin
    assert r_last > r_first + 0.25 * abs(r_first), (r_first, r_last)
    assert hist[-1]["ppo/estimator"] < hist[0]["ppo/estimator"]


def test_runner_stats_and_env_calls():
    calls: list[int] = []

    class Env(ToyVecEnv):
        def set_iteration(self, iteration: int) -> None:
            calls.append((iteration, self.steps_taken))
            super().set_iteration(iteration)

    W, T, L = 8, 12, 4
    env = Env(num_worlds=W, episode_length=L, fail_error=1e9)
    logged = []
    runner = OnPolicyRunner(
        env, PPOConfig(num_steps_per_env=T, **SMALL), seed=0, log_fn=logged.append
    )
    hist = runner.learn(5, 7)
    # set_iteration before each rollout
    assert calls == [(5, 0), (6, T)]
    assert [h["iteration"] for h in hist] == [5, 6] and logged == hist
    assert runner.iteration == 7 and runner.total_steps == 2 * T * W
    s = hist[0]
    assert s["episodes"] == W * (T // L)
    assert s["mean_episode_length"] == pytest.approx(L)
    assert s["termination/time_out"] == W * (T // L)
    assert sum(s[f"termination/{n}"] for n in CAUSE_NAMES) == s["episodes"]
    # terms are logged as means per step; here error = -reward
    assert s["term/error"] == pytest.approx(-s["mean_reward"], rel=1e-5)
    assert 0.0 <= s["term/magnet_on"] <= 1.0
    assert s["mean_episode_return"] == pytest.approx(s["mean_reward"] * L, rel=1e-4)
    for key in ("ppo/surrogate", "ppo/value", "ppo/entropy", "ppo/kl", "ppo/lr",
                "ppo/estimator_lin_vel", "ppo/estimator_height", "ppo/estimator_contact",
                "steps_per_s"):  # fmt: skip
        assert math.isfinite(s[key])
    p = env.last_contact_prob
    assert p.shape == (W, 4) and bool(((p >= 0) & (p <= 1)).all())
    # by default every sample trains the estimator (the env's targets after a reset are
    # the new episode's)
    assert bool((runner.storage.estimator_mask == 1).all())
    assert bool((runner.storage.dones == 1).any())


def test_estimator_mask_drops_the_sample_after_each_reset_when_asked():
    W, T, L = 8, 12, 4
    env = ToyVecEnv(num_worlds=W, episode_length=L, fail_error=1e9)
    cfg = PPOConfig(num_steps_per_env=T, estimator_skip_reset_samples=True, **SMALL)
    runner = OnPolicyRunner(env, cfg, seed=0)
    runner.learn(0, 1)
    st = runner.storage
    assert bool((st.estimator_mask[0] == 1).all())
    for t in range(1, T):
        assert torch.equal(st.estimator_mask[t], 1.0 - st.dones[t - 1])
    assert bool((st.estimator_mask == 0).any())


def test_critic_warmup_holds_the_actor_and_trains_the_critic():
    env = ToyVecEnv(num_worlds=8, seed=1)
    cfg = PPOConfig(num_steps_per_env=8, critic_warmup_until=3, **SMALL)
    runner = OnPolicyRunner(env, cfg, seed=1)
    ac = runner.policy.actor_critic

    def snapshot(module_params):
        return [q.detach().clone() for q in module_params]

    actor0, std0 = snapshot(ac.actor.parameters()), ac.log_std.detach().clone()
    critic0, est0 = snapshot(ac.critic.parameters()), snapshot(runner.policy.estimator.parameters())
    lr0 = runner.alg.learning_rate
    runner.learn(0, 3)  # iterations 0, 1, 2: warm-up
    assert all(torch.equal(a, b) for a, b in zip(actor0, ac.actor.parameters(), strict=True))
    assert torch.equal(std0, ac.log_std.detach())
    assert runner.alg.learning_rate == lr0  # the KL is not used to adapt the rate
    changed = [not torch.equal(a, b) for a, b in zip(critic0, ac.critic.parameters(), strict=True)]
    assert all(changed)
    est = runner.policy.estimator.parameters()
    assert any(not torch.equal(a, b) for a, b in zip(est0, est, strict=True))
    runner.learn(3, 4)  # from critic_warmup_until on the actor learns again
    assert any(not torch.equal(a, b) for a, b in zip(actor0, ac.actor.parameters(), strict=True))


def test_critic_warmup_value_loss_is_unclipped():
    env = ToyVecEnv(num_worlds=6, seed=2)
    env.reset()
    pol = ConcurrentPolicy(6, 3, env.estimator_offset, normalize=False, **SMALL)
    alg = PPO(pol, PPOConfig(value_clip=0.01, **SMALL), torch.Generator().manual_seed(0))
    actor_obs = pol.actor_input(env.obs, pol.estimator(env.obs).detach())
    privileged = env.privileged.clone()
    with torch.no_grad():
        v = pol.actor_critic.value(actor_obs, privileged)
    B = env.num_worlds
    # the stored prediction is 1 below the critic's, the return 5 above it
    mb = MiniBatch(
        actor_obs, privileged, env.estimator_target.clone(), torch.ones(B),
        torch.zeros(B, 16), v - 1.0, torch.zeros(B), v + 5.0, torch.zeros(B),
        torch.zeros(B, 16), torch.ones(B, 16),
    )  # fmt: skip
    clipped, _ = alg.ppo_gradients(mb, train_actor=True)
    warm, _ = alg.ppo_gradients(mb, train_actor=False)
    assert float(clipped["value"]) == pytest.approx(5.99**2, rel=1e-4)
    assert float(warm["value"]) == pytest.approx(25.0, rel=1e-4)
    grads = [q.grad for q in pol.actor_critic.critic.parameters()]
    assert all(g is not None and bool(g.abs().sum() > 0) for g in grads)


def test_regressed_magnets_are_deterministic_outside_ppo_and_learn_their_targets():
    """magnet_loss='regression': the rollout applies the magnet means, the stored
    log-probability covers the 12 joints only, the magnet log-std gets no gradient, and the
    MSE drives the magnet means to the env's 0/1 targets (the joints still learn by PPO)."""
    env = ToyVecEnv(num_worlds=32, seed=4, fail_error=100.0)
    cfg = PPOConfig(num_steps_per_env=16, gamma=0.5, init_std=1.0, magnet_loss="regression",
                    **SMALL)  # fmt: skip
    runner = OnPolicyRunner(env, cfg, seed=4)
    ac = runner.policy.actor_critic
    assert ac.ppo_dims == 12
    magnet_log_std0 = ac.log_std.detach()[12:].clone()
    probe = torch.rand(512, 6, generator=torch.Generator().manual_seed(5)) * 2 - 1
    err0 = _mean_action_error(runner, env, probe)
    hist = runner.learn(0, 1)
    st = runner.storage
    torch.testing.assert_close(st.actions[..., 12:], st.mu[..., 12:], rtol=0, atol=0)
    z = (st.actions[..., :12] - st.mu[..., :12]) / st.sigma[..., :12]
    joint_lp = (-0.5 * z * z - st.sigma[..., :12].log() - 0.5 * math.log(2 * math.pi)).sum(-1)
    torch.testing.assert_close(st.log_probs, joint_lp, rtol=1e-5, atol=1e-4)
    hist += runner.learn(1, 40)
    torch.testing.assert_close(ac.log_std.detach()[12:], magnet_log_std0, rtol=0, atol=0)
    assert hist[-1]["ppo/magnet_regression"] < 0.5 * hist[0]["ppo/magnet_regression"], [
        (h["ppo/magnet_regression"], h["ppo/magnet_agreement"]) for h in hist[::8]]
    assert hist[-1]["ppo/magnet_agreement"] > 0.9, hist[-1]["ppo/magnet_agreement"]
    with torch.inference_mode():
        mean, _ = runner.policy.act_inference(probe)
    on = (env.best_action(probe)[:, 12:] >= 0.5).float()
    assert float(((mean[:, 12:] >= 0.5).float() == on).float().mean()) > 0.9
    joint_err = float((mean[:, :12] - env.best_action(probe)[:, :12]).square().mean())
    assert joint_err < 0.5 * err0, (err0, joint_err)


def test_regressed_magnets_need_an_env_with_targets():
    env = ToyVecEnv(num_worlds=4)
    del env.magnet_target
    with pytest.raises(ValueError, match="magnet_target"):
        OnPolicyRunner(env, PPOConfig(magnet_loss="regression", **SMALL))
    with pytest.raises(ValueError, match="magnet_loss"):
        PPOConfig(magnet_loss="bce")


def test_callback_stops_learning():
    env = ToyVecEnv(num_worlds=4)
    runner = OnPolicyRunner(env, PPOConfig(num_steps_per_env=4, **SMALL))
    hist = runner.learn(0, 10, on_iteration=lambda it, s: it >= 1)
    assert len(hist) == 2 and runner.iteration == 2


def test_estimator_loss_falls_on_fixed_batch():
    torch.manual_seed(0)
    env = ToyVecEnv(num_worlds=256, seed=1)
    env.reset()
    pol = ConcurrentPolicy(6, 3, env.estimator_offset, normalize=False, **SMALL)
    alg = PPO(pol, PPOConfig(**SMALL), torch.Generator().manual_seed(0))
    est = pol.estimator(env.obs).detach()
    actor_obs = pol.actor_input(env.obs, est)
    B = env.num_worlds
    mb = MiniBatch(
        actor_obs, env.privileged.clone(), env.estimator_target.clone(), torch.ones(B),
        *(torch.zeros(B, 16), torch.zeros(B), torch.zeros(B), torch.zeros(B), torch.zeros(B)),
        torch.zeros(B, 16), torch.ones(B, 16),
    )  # fmt: skip
    first = alg._estimator_step(mb)
    for _ in range(300):
        last = alg._estimator_step(mb)
    assert last["estimator"] < 0.2 * first["estimator"]
    for part in ("estimator_lin_vel", "estimator_height", "estimator_contact"):
        assert last[part] < 0.5 * first[part], part
    # masked samples do not count
    v, h, c = estimator_losses(torch.zeros(2, 11), torch.tensor([[1.0] * 11, [3.0] * 11]),
                               torch.tensor([1.0, 0.0]))  # fmt: skip
    assert float(v) == pytest.approx(1.0) and float(h) == pytest.approx(1.0)
    assert float(c) == pytest.approx(math.log(2.0))


def test_ppo_gradient_does_not_reach_estimator():
    env = ToyVecEnv(num_worlds=16)
    runner = OnPolicyRunner(env, PPOConfig(num_steps_per_env=4, **SMALL))
    runner.learn(0, 1)
    mb = next(runner.storage.mini_batches(1, 1, torch.Generator().manual_seed(0)))
    runner.policy.estimator.zero_grad(set_to_none=True)
    runner.alg._ppo_step(mb)
    assert all(p.grad is None for p in runner.policy.estimator.parameters())


def test_gae_with_time_out_bootstrap():
    gamma, lam = 0.9, 0.8
    st = RolloutStorage(3, 2, actor_obs_dim=1, privileged_dim=1, num_actions=1, device="cpu")
    st.values.copy_(torch.tensor([[1.0, 2.0], [0.5, -1.0], [2.0, 0.0]]))
    st.rewards.copy_(torch.tensor([[1.0, 0.0], [2.0, 1.0], [0.5, 3.0]]))
    # world 0: time-out at t=1; world 1: real termination at t=0
    st.dones.copy_(torch.tensor([[0.0, 1.0], [1.0, 0.0], [0.0, 0.0]]))
    st.time_outs.copy_(torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]]))
    last = torch.tensor([4.0, 10.0])
    st.compute_returns(last, gamma, lam, normalize_advantages=False)
    # world 0
    d2 = 0.5 + 0.9 * 4.0 - 2.0  # 2.1
    a2 = d2
    d1 = (2.0 + 0.9 * 0.5) - 0.5  # time-out: r + gamma V(s_1), no next-state value
    a1 = d1
    d0 = 1.0 + 0.9 * 0.5 - 1.0
    a0 = d0 + 0.9 * 0.8 * a1
    # world 1
    e2 = 3.0 + 0.9 * 10.0 - 0.0
    e1 = 1.0 + 0.9 * 0.0 - (-1.0)
    b1 = e1 + 0.72 * e2
    b0 = 0.0 - 2.0  # terminal: no bootstrap
    want = torch.tensor([[a0, b0], [a1, b1], [a2, e2]])
    torch.testing.assert_close(st.advantages, want)
    torch.testing.assert_close(st.returns, want + st.values)
    st.compute_returns(last, gamma, lam, normalize_advantages=True)
    assert float(st.advantages.mean()) == pytest.approx(0.0, abs=1e-6)
    assert float(st.advantages.std()) == pytest.approx(1.0, abs=1e-5)


def test_mini_batches_cover_and_reproduce():
    st = RolloutStorage(5, 6, actor_obs_dim=2, privileged_dim=1, num_actions=1)
    st.values.copy_(torch.arange(30.0).reshape(5, 6))

    def run(seed):
        g = torch.Generator().manual_seed(seed)
        return [mb.values for mb in st.mini_batches(4, 2, g)]

    a, b, c = run(1), run(1), run(2)
    assert len(a) == 8
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(torch.equal(x, y) for x, y in zip(a, c, strict=True))
    for epoch in (a[:4], a[4:]):
        assert sorted(torch.cat(epoch).tolist()) == list(range(30))
    norm = next(st.mini_batches(2, 1, torch.Generator().manual_seed(0), True)).advantages
    assert norm.shape == (15,)


def test_gaussian_helpers_match_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mean, std = torch.randn(7, 16, generator=g), torch.rand(7, 16, generator=g) + 0.1
    a = torch.randn(7, 16, generator=g)
    d = torch.distributions.Normal(mean, std)
    torch.testing.assert_close(ActorCritic.log_prob(a, mean, std), d.log_prob(a).sum(-1))
    torch.testing.assert_close(ActorCritic.entropy(std), d.entropy().sum(-1))
    m2, s2 = mean + 0.1, std * 1.2
    kl = torch.distributions.kl_divergence(d, torch.distributions.Normal(m2, s2)).sum(-1)
    torch.testing.assert_close(gaussian_kl(mean, std, m2, s2), kl)


def test_adaptive_learning_rate_bounds():
    pol = ConcurrentPolicy(4, 2, 1, **SMALL)
    alg = PPO(pol, PPOConfig(**SMALL), torch.Generator())
    alg._adapt_learning_rate(1.0)
    assert alg.learning_rate == pytest.approx(1e-3 / 1.5)
    assert alg.optimizer.param_groups[0]["lr"] == alg.learning_rate
    for _ in range(40):
        alg._adapt_learning_rate(1.0)
    assert alg.learning_rate == 1e-5
    for _ in range(40):
        alg._adapt_learning_rate(1e-4)
    assert alg.learning_rate == 1e-2
    alg._adapt_learning_rate(0.01)
    assert alg.learning_rate == 1e-2


def test_policy_wiring():
    k = 2
    pol = ConcurrentPolicy(6, 3, k, **SMALL)
    ac = pol.actor_critic
    std = torch.exp(ac.log_std.detach())
    torch.testing.assert_close(std, torch.ones(16))
    # magnet means start at the 0.5 threshold (undecided)
    mean, prob = pol.act_inference(torch.zeros(3, 6))
    assert mean.shape == (3, 16) and prob.shape == (3, 4)
    torch.testing.assert_close(mean[:, 12:], torch.full((3, 4), 0.5), atol=0.05, rtol=0)
    obs_n, est = torch.randn(5, 6), torch.randn(5, 11)
    x = pol.actor_input(obs_n, est)
    assert torch.equal(x[:, k : k + 11], est)
    assert torch.equal(pol.estimator_input(x), obs_n)
    out = pol.act(torch.randn(5, 6), torch.randn(5, 3), torch.Generator().manual_seed(0))
    assert out.actions.shape == (5, 16) and out.value.shape == (5,)
    torch.testing.assert_close(out.estimate[:, 7:], out.contact_prob)


@pytest.mark.parametrize("group", ["magnet", "joint"])
def test_std_cap_clamps_only_its_group(group):
    cap, init = {"magnet": (0.2, 0.5), "joint": (0.05, 0.3)}[group]
    joints, magnets = slice(0, 12), slice(12, 16)
    capped, other = (magnets, joints) if group == "magnet" else (joints, magnets)
    ac = ActorCritic(8, 3, actor_hidden=(16,), critic_hidden=(16,), init_std=0.3,
                     magnet_init_std=0.5, **{f"{group}_max_std": cap})  # fmt: skip
    x = torch.randn(4, 8)
    _, std = ac.distribution(x)
    assert torch.allclose(std[:, capped], torch.tensor(cap))
    assert torch.allclose(std[:, other], torch.tensor(0.5 if group == "joint" else 0.3))
    torch.testing.assert_close(ac.action_std(), std[0])
    # above the cap the std has no gradient (entropy cannot push it up); the other group does
    ActorCritic.entropy(std).sum().backward()
    assert torch.all(ac.log_std.grad[capped] == 0) and torch.all(ac.log_std.grad[other] > 0)
    # below the cap the parameter acts as usual
    with torch.no_grad():
        ac.log_std[capped] = math.log(0.5 * cap)
    assert torch.allclose(ac.distribution(x)[1][:, capped], torch.tensor(0.5 * cap))
    uncapped = ActorCritic(8, 3, actor_hidden=(16,), critic_hidden=(16,), init_std=0.3,
                           magnet_init_std=0.5)  # fmt: skip
    assert torch.allclose(uncapped.distribution(x)[1][:, capped], torch.tensor(init))
    with pytest.raises(ValueError, match=f"{group}_max_std"):
        PPOConfig(**{f"{group}_max_std": 0.0})
    with pytest.raises(ValueError, match=f"{group}_max_std"):
        ActorCritic(8, 3, **{f"{group}_max_std": -1.0})
    runner_policy = ConcurrentPolicy(6, 3, 2, **SMALL, **{f"{group}_max_std": 0.25})
    assert getattr(runner_policy.actor_critic, f"{group}_max_std") == 0.25


def test_both_std_caps_together():
    ac = ActorCritic(8, 3, actor_hidden=(16,), critic_hidden=(16,), init_std=0.3,
                     magnet_init_std=0.5, joint_max_std=0.1, magnet_max_std=0.2)  # fmt: skip
    torch.testing.assert_close(ac.action_std(), torch.tensor([0.1] * 12 + [0.2] * 4))


def test_actor_input_matches_observation_layout():
    from magwarp.kernels.reference.observations import observation_layout

    layout = observation_layout()
    P = layout.proprio_size
    pol = ConcurrentPolicy(P, 4, layout.estimator_offset, **SMALL)
    obs = np.random.default_rng(0).normal(size=(3, P)).astype(np.float32)
    est = np.arange(33, dtype=np.float32).reshape(3, 11)
    got = pol.actor_input(torch.from_numpy(obs), torch.from_numpy(est)).numpy()
    np.testing.assert_array_equal(got, layout.insert_estimator(obs, est))


def test_cause_names_match_termination_reference():
    from magwarp.kernels.reference.termination import CAUSE_NAMES as REF

    assert tuple(REF[i] for i in range(len(REF))) == CAUSE_NAMES


def test_normalizer_matches_numpy():
    rng = np.random.default_rng(0)
    norm = EmpiricalNormalizer(5, clip=5.0)
    chunks = [rng.normal(3.0, 2.0, size=(n, 5)) * np.arange(1, 6) for n in (1, 7, 100, 33)]
    for c in chunks:
        norm.update(torch.from_numpy(c).float())
    data = np.concatenate(chunks).astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-5)
    assert float(norm.count) == len(data)
    x = torch.from_numpy(data[:4]).float()
    want = (data[:4] - data.mean(0)) / np.sqrt(data.var(0) + 1e-6)
    np.testing.assert_allclose(norm(x).numpy(), np.clip(want, -5, 5), rtol=1e-4, atol=1e-5)
    big = torch.full((1, 5), 1e6)
    assert torch.equal(norm(big), torch.full((1, 5), 5.0))
    # merge of another normalizer's stats == updating with its data
    a, b = EmpiricalNormalizer(5), EmpiricalNormalizer(5)
    a.update(torch.from_numpy(chunks[2]).float())
    b.update(torch.from_numpy(chunks[3]).float())
    a.merge(*b.stats())
    both = np.concatenate(chunks[2:]).astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(a.mean.numpy(), both.mean(0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(a.var.numpy(), both.var(0), rtol=1e-5)
    # frozen ignores updates; a loaded state refreshes the cached float32 copies
    a.frozen = True
    before = a.mean.clone()
    a.update(torch.randn(10, 5))
    assert torch.equal(a.mean, before)
    c = EmpiricalNormalizer(5)
    c.load_state_dict(norm.state_dict())
    torch.testing.assert_close(c(x), norm(x))
