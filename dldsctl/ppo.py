"""PPO over decisions that each apply k actions (paper §4.6, Algorithm 2; Appendix C values).

Between decisions the discount is γ^{n} with n the env steps the decision applied; GAE runs
over decisions. Episodes end only by the time limit (Metaworld never terminates), which is a
truncation: the last decision bootstraps from V of the state where the episode was cut.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from dldsctl.policies.base import KStepPolicy, entropy, log_prob
from dldsctl.sampler import Round


def decision_advantages(
    rewards: np.ndarray,
    lengths: np.ndarray,
    values: np.ndarray,
    last_values: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE over the D decisions of one episode per env.

    A decision of n env steps is discounted by γⁿ and its trace decays by λⁿ, so λ keeps its
    per-env-step meaning and k = 1 is the usual GAE (A_i = δ_i + γⁿ λⁿ A_{i+1}).

    rewards, values: (D, N); lengths: (D,) env steps per decision; last_values: (N,) the value
    of the state after the last decision, bootstrapped because the episode was truncated.
    Returns advantages and value targets, both (D, N).
    """
    d = rewards.shape[0]
    adv = np.zeros_like(rewards)
    next_value = last_values
    running = np.zeros_like(last_values)
    for i in reversed(range(d)):
        discount = gamma ** lengths[i]
        delta = rewards[i] + discount * next_value - values[i]
        running = delta + discount * lam ** lengths[i] * running
        adv[i] = running
        next_value = values[i]
    return adv, adv + values


@dataclass
class Batch:
    """Flattened decisions of one iteration, as tensors."""

    obs: torch.Tensor
    hand: torch.Tensor
    step: torch.Tensor
    actions: torch.Tensor
    log_probs: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor

    @staticmethod
    def from_rounds(rounds: list[Round], gamma: float, lam: float) -> Batch:
        parts: dict[str, list[np.ndarray]] = {k: [] for k in Batch.__dataclass_fields__}
        for r in rounds:
            adv, ret = decision_advantages(
                r.rewards, r.lengths, r.values, r.last_values, gamma, lam
            )
            n = r.obs.shape[1]
            parts["obs"].append(r.obs.reshape(-1, r.obs.shape[-1]))
            parts["hand"].append(r.hand.reshape(-1, 3))
            parts["step"].append(np.repeat(r.step, n).astype(np.float32))
            parts["actions"].append(r.actions.reshape(-1, *r.actions.shape[2:]))
            parts["log_probs"].append(r.log_probs.reshape(-1))
            parts["advantages"].append(adv.reshape(-1))
            parts["returns"].append(ret.reshape(-1))
        return Batch(
            **{k: torch.as_tensor(np.concatenate(v), dtype=torch.float32) for k, v in parts.items()}
        )


def make_optimizer(policy: KStepPolicy, lr: float, lds_lr: float) -> torch.optim.Adam:
    """Adam with a separate learning rate for the policy's LDS parameters (Appendix C)."""
    lds_ids = {id(p) for p in policy.lds_parameters()}
    groups = [{"params": [p for p in policy.parameters() if id(p) not in lds_ids], "lr": lr}]
    if lds_ids:
        groups.append({"params": policy.lds_parameters(), "lr": lds_lr, "name": "lds"})
    return torch.optim.Adam(groups, eps=1e-5, fused=True)


def ppo_update(
    policy: KStepPolicy,
    optimizer: torch.optim.Optimizer,
    batch: Batch,
    epochs: int,
    minibatches: int,
    clip: float,
    max_grad_norm: float,
    entropy_coef: float,
    value_coef: float,
    generator: torch.Generator,
) -> dict[str, float]:
    """Clipped-surrogate PPO epochs over shuffled minibatches; returns mean loss statistics."""
    size = batch.obs.shape[0]
    mb = max(1, size // minibatches)
    stats = {
        "policy_loss": [],
        "value_loss": [],
        "entropy": [],
        "approx_kl": [],
        "clip_fraction": [],
    }
    for _ in range(epochs):
        order = torch.randperm(size, generator=generator)
        for start in range(0, size - mb + 1, mb):
            idx = order[start : start + mb]
            dist = policy.distribution(batch.obs[idx], batch.hand[idx], batch.step[idx])
            new_logp = log_prob(dist, batch.actions[idx])
            log_ratio = new_logp - batch.log_probs[idx]
            ratio = log_ratio.exp()
            adv = batch.advantages[idx]
            adv = (adv - adv.mean()) / (adv.std() + 1e-8) if len(idx) > 1 else adv
            policy_loss = -torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv).mean()
            value_loss = 0.5 * ((policy.value(batch.obs[idx]) - batch.returns[idx]) ** 2).mean()
            ent = entropy(dist)
            loss = policy_loss + value_coef * value_loss - entropy_coef * ent
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(policy.parameters(), max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                stats["policy_loss"].append(policy_loss.item())
                stats["value_loss"].append(value_loss.item())
                stats["entropy"].append(ent.item())
                stats["approx_kl"].append(((ratio - 1) - log_ratio).mean().item())
                stats["clip_fraction"].append(((ratio - 1).abs() > clip).float().mean().item())
    return {k: float(np.mean(v)) for k, v in stats.items()}
