"""Gaussian MLP policies: PPO (k = 1) and multi-action PPO (k actions per decision, §5)."""

from __future__ import annotations

from torch import Tensor

from dldsctl.training.policies.base import KStepPolicy, mlp


class GaussianMLPPolicy(KStepPolicy):
    """An MLP maps the observation straight to the means of k × 4 actions."""

    def __init__(
        self,
        obs_dim: int,
        rollout: int,
        hidden_sizes: list[int],
        init_log_std: float,
        coherent: bool = False,
    ) -> None:
        super().__init__(obs_dim, rollout, hidden_sizes, init_log_std, coherent)
        self.actor = mlp([obs_dim, *hidden_sizes, rollout * 4], out_scale=0.01)

    def mean_actions(self, obs: Tensor, hand: Tensor, step: Tensor) -> Tensor:
        return self.actor(obs).view(-1, self.rollout, 4)
