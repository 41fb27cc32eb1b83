"""The policy interface of the training engine (paper Algorithm 2, lines 6-13).

A decision at episode step t maps the normalised observation, the raw hand position y_t and t
to the mean of k actions (k × 4: xyz in action units, grab effort); the distribution is a
diagonal Gaussian over all k × 4 numbers, so one decision has one log-probability.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


@dataclass
class DiagonalGaussian:
    """A diagonal Gaussian over the (B, k, 4) actions of a decision (no torch.distributions
    object: its argument checks cost more than the tiny networks here)."""

    mean: Tensor
    log_std: Tensor  # (k, 4), shared by the batch

    def sample(self) -> Tensor:
        return self.mean + self.log_std.exp() * torch.randn_like(self.mean)


def mlp(sizes: list[int], out_scale: float = 1.0) -> nn.Sequential:
    """A tanh MLP; the last layer's weights are scaled by ``out_scale`` (small for heads)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        linear = nn.Linear(sizes[i], sizes[i + 1])
        last = i == len(sizes) - 2
        nn.init.orthogonal_(linear.weight, gain=out_scale if last else 2**0.5)
        nn.init.zeros_(linear.bias)
        layers.append(linear)
        if not last:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class KStepPolicy(nn.Module):
    """Base class: a critic V(s), a learned log-std per action number, and ``mean_actions``."""

    def __init__(
        self, obs_dim: int, rollout: int, hidden_sizes: list[int], init_log_std: float
    ) -> None:
        super().__init__()
        self.rollout = rollout
        self.critic = mlp([obs_dim, *hidden_sizes, 1], out_scale=1.0)
        self.log_std = nn.Parameter(torch.full((rollout, 4), float(init_log_std)))

    def mean_actions(self, obs: Tensor, hand: Tensor, step: Tensor) -> Tensor:
        """Mean of the k actions, (B, k, 4). ``obs`` normalised, ``hand`` raw, ``step`` (B,)."""
        raise NotImplementedError

    def distribution(self, obs: Tensor, hand: Tensor, step: Tensor) -> DiagonalGaussian:
        return DiagonalGaussian(self.mean_actions(obs, hand, step), self.log_std)

    def value(self, obs: Tensor) -> Tensor:
        return self.critic(obs).squeeze(-1)

    def lds_parameters(self) -> list[nn.Parameter]:
        """Parameters trained with ``lds_learning_rate`` (the global LDS units); none here."""
        return []


def step_log_probs(dist: DiagonalGaussian, actions: Tensor) -> Tensor:
    """The log-probability of each of a decision's k actions, (B, k) (sums over its 4 numbers)."""
    z = (actions - dist.mean) * torch.exp(-dist.log_std)
    return -0.5 * (z**2).sum(-1) - (dist.log_std.sum(-1) + _HALF_LOG_2PI * z.shape[-1])


def log_prob(dist: DiagonalGaussian, actions: Tensor) -> Tensor:
    """One log-probability per decision: the sum over its k × 4 action numbers."""
    return step_log_probs(dist, actions).sum(-1)


def entropy(dist: DiagonalGaussian) -> Tensor:
    """Entropy of one decision's distribution (the same for every state)."""
    return dist.log_std.sum() + (0.5 + _HALF_LOG_2PI) * dist.log_std.numel()
