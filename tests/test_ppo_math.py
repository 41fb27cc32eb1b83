"""Decision rewards, discounts and GAE for k-step decisions, including the cut at episode end."""

import numpy as np
import torch

from dldsctl.env.metaworld import EnvBatch
from dldsctl.storage.config import resolve_config
from dldsctl.training.policies.build import build_policy
from dldsctl.training.ppo import Batch, decision_advantages
from dldsctl.training.sampler import Episode, Round, collect_round
from dldsctl.training.settings import RunSettings


def test_gae_over_decisions_with_a_truncated_last_decision():
    gamma, lam = 0.9, 0.8
    rewards = np.array([[1.0], [2.0], [3.0]])
    lengths = np.array([5, 5, 2])  # a 12-step episode with k = 5: the last decision is cut
    values = np.array([[10.0], [20.0], [30.0]])
    last = np.array([40.0])  # V(s_12): bootstrap, the episode was truncated, not terminated
    adv, ret = decision_advantages(rewards, lengths, values, last, gamma, lam)
    d2 = 3.0 + gamma**2 * 40.0 - 30.0
    d1 = 2.0 + gamma**5 * 30.0 - 20.0
    d0 = 1.0 + gamma**5 * 20.0 - 10.0
    a2 = d2
    a1 = d1 + (gamma * lam) ** 5 * a2
    a0 = d0 + (gamma * lam) ** 5 * a1
    np.testing.assert_allclose(adv[:, 0], [a0, a1, a2])
    np.testing.assert_allclose(ret, adv + values)


def test_one_step_decisions_are_ordinary_gae():
    """With one-step decisions the advantages are GAE's: by hand on two steps; λ = 0 gives the
    TD errors, λ = 1 the discounted return to the bootstrap minus the value."""
    r, v, last = np.array([[1.0], [2.0]]), np.array([[0.5], [1.0]]), np.array([3.0])
    ones = np.ones(2, dtype=int)
    adv, ret = decision_advantages(r, ones, v, last, 0.5, 0.5)
    # δ1 = 2 + 0.5·3 − 1 = 2.5, δ0 = 1 + 0.5·1 − 0.5 = 1; A0 = δ0 + 0.5·0.5·δ1
    np.testing.assert_allclose(adv[:, 0], [1.0 + 0.25 * 2.5, 2.5])
    np.testing.assert_allclose(ret, adv + v)
    rng = np.random.default_rng(0)
    r, v, last = rng.normal(size=(6, 2)), rng.normal(size=(6, 2)), rng.normal(size=2)
    gamma, ones = 0.9, np.ones(6, dtype=int)
    td, _ = decision_advantages(r, ones, v, last, gamma, 0.0)
    nxt = np.vstack([v[1:], last])
    np.testing.assert_allclose(td, r + gamma * nxt - v)
    monte_carlo, _ = decision_advantages(r, ones, v, last, gamma, 1.0)
    discount = gamma ** np.arange(7)
    returns = [discount[: 6 - t] @ r[t:] + discount[6 - t] * last for t in range(6)]
    np.testing.assert_allclose(monte_carlo, np.array(returns) - v)


def test_collected_decision_rewards_are_discounted_sums_of_env_rewards():
    cfg = resolve_config("dlds", "reach-v3", 0, 1000, {"num_envs": 2, "episode_length": 12})
    policy = build_policy(RunSettings.of(cfg))
    envs = EnvBatch("reach-v3", 2, 0)
    torch.manual_seed(0)
    rewards = []
    rnd = collect_round(envs, policy, None, Episode(0, 12, 0.9))
    assert list(rnd.lengths) == [5, 5, 2] and list(rnd.step) == [0, 5, 10]
    # replay the same actions and check Σ γ^i r_{t+i} per decision
    envs.reset(0)
    for d in range(3):
        total = np.zeros(2)
        for i in range(rnd.lengths[d]):
            _, r, _ = envs.step(np.clip(rnd.actions[d, :, i], -1, 1))
            total += 0.9**i * r
            rewards.append(r)
        np.testing.assert_allclose(rnd.rewards[d], total)
    np.testing.assert_allclose(rnd.returns, np.sum(rewards, axis=0))
    discounted = sum(0.9**t * r for t, r in enumerate(rewards))
    np.testing.assert_allclose(rnd.discounted_returns, discounted)


def fake_round(k: int, lengths: list[int], n: int = 2, seed: int = 0) -> Round:
    """A round of len(lengths) decisions of k actions; obs[..., 0] encodes V (see value_of)."""
    rng = np.random.default_rng(seed)
    steps = sum(lengths)
    d = len(lengths)
    step_obs = rng.normal(size=(steps, n, 4)).astype(np.float32)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    return Round(
        obs=step_obs[starts],
        hand=np.zeros((d, n, 3), np.float32),
        step=starts,
        actions=rng.normal(size=(d, n, k, 4)),
        log_probs=rng.normal(size=(d, n, k)),
        values=step_obs[starts, :, 0],
        rewards=rng.normal(size=(d, n)),
        lengths=np.array(lengths),
        last_values=rng.normal(size=n),
        success=np.zeros(n, bool),
        final_success=np.zeros(n, bool),
        returns=np.zeros(n),
        discounted_returns=np.zeros(n),
        step_obs=step_obs,
        step_rewards=rng.normal(size=(steps, n)),
    )


def value_of(obs: np.ndarray) -> np.ndarray:
    return obs[:, 0]


def test_step_credit_gives_each_applied_action_the_gae_of_its_own_step():
    gamma, lam = 0.9, 0.8
    rnd = fake_round(k=5, lengths=[5, 5, 2])  # 12 steps: the last decision is cut
    batch = Batch.from_rounds([rnd], gamma, lam, value_of)
    per_step, targets = decision_advantages(
        rnd.step_rewards, np.ones(12, int), rnd.step_obs[:, :, 0], rnd.last_values, gamma, lam
    )
    adv = batch.advantages.numpy().reshape(3, 2, 5)  # (decision, env, action)
    ret = batch.returns.numpy().reshape(3, 2, 5)
    mask = batch.mask.numpy().reshape(3, 2, 5)
    for d, start in enumerate([0, 5, 10]):
        for i in range(rnd.lengths[d]):
            np.testing.assert_allclose(adv[d, :, i], per_step[start + i], rtol=1e-5)
            np.testing.assert_allclose(ret[d, :, i], targets[start + i], rtol=1e-5)
            value_obs = batch.value_obs.numpy().reshape(3, 2, 5, 4)[d, :, i]
            np.testing.assert_array_equal(value_obs, rnd.step_obs[start + i])
    assert mask[:2].all() and mask[2, :, :2].all() and not mask[2, :, 2:].any()
    np.testing.assert_allclose(batch.log_probs.numpy().reshape(3, 2, 5), rnd.log_probs, rtol=1e-6)


def test_decision_credit_is_gae_over_decisions_with_the_summed_log_probability():
    rnd = fake_round(k=5, lengths=[5, 5, 2])
    batch = Batch.from_rounds([rnd.__class__(**{**rnd.__dict__, "step_obs": None})], 0.9, 0.8)
    adv, _ = decision_advantages(rnd.rewards, rnd.lengths, rnd.values, rnd.last_values, 0.9, 0.8)
    np.testing.assert_allclose(batch.advantages.numpy()[:, 0], adv.reshape(-1), rtol=1e-5)
    np.testing.assert_allclose(batch.log_probs.numpy()[:, 0], rnd.log_probs.sum(-1).reshape(-1))
    assert batch.mask is None and batch.value_obs.shape == (6, 1, 4)


def test_step_credit_records_every_env_step_of_a_real_round():
    cfg = resolve_config("dlds", "reach-v3", 0, 1000, {"num_envs": 2, "episode_length": 12})
    policy = build_policy(RunSettings.of(cfg))
    envs = EnvBatch("reach-v3", 2, 0)
    rnd = collect_round(envs, policy, None, Episode(0, 12, 0.9, record_steps=True))
    assert rnd.step_obs.shape == (12, 2, 39) and rnd.step_rewards.shape == (12, 2)
    np.testing.assert_array_equal(rnd.step_obs[[0, 5, 10]], rnd.obs)
    for d, start in enumerate([0, 5, 10]):
        n = rnd.lengths[d]
        discounted = sum(0.9**i * rnd.step_rewards[start + i] for i in range(n))
        np.testing.assert_allclose(rnd.rewards[d], discounted)
