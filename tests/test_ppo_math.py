"""Decision rewards, discounts and GAE for k-step decisions, including the cut at episode end."""

import numpy as np
import torch

from dldsctl.config import resolve_config
from dldsctl.envs import EnvBatch
from dldsctl.ppo import decision_advantages
from dldsctl.runner import build_policy
from dldsctl.sampler import collect_round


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
    gamma, lam = 0.99, 0.95
    rng = np.random.default_rng(0)
    r, v = rng.normal(size=(6, 2)), rng.normal(size=(6, 2))
    last = rng.normal(size=2)
    adv, _ = decision_advantages(r, np.ones(6, dtype=int), v, last, gamma, lam)
    expected = np.zeros_like(r)
    nxt, run = last, np.zeros(2)
    for t in reversed(range(6)):
        run = r[t] + gamma * nxt - v[t] + gamma * lam * run
        expected[t] = run
        nxt = v[t]
    np.testing.assert_allclose(adv, expected)


def test_collected_decision_rewards_are_discounted_sums_of_env_rewards():
    cfg = resolve_config("dlds", "reach-v3", 0, 1000, {"num_envs": 2, "episode_length": 12})
    policy = build_policy(cfg)
    envs = EnvBatch("reach-v3", 2, 0)
    torch.manual_seed(0)
    rewards = []
    rnd = collect_round(envs, policy, None, 0, 12, 0.9)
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
