"""Gaussian MLP policies: PPO (k = 1) and multi-action PPO (k actions per decision, §5)."""

from __future__ import annotations

from torch import Tensor

from dldsctl.training.policies.base import KStepPolicy, PolicyShape, mlp


class GaussianMLPPolicy(KStepPolicy):
    """An MLP maps the observation straight to the means of k × 4 actions."""

    def __init__(self, shape: PolicyShape) -> None:
        super().__init__(shape)
        self.actor = mlp([shape.obs_dim, *shape.hidden_sizes, shape.rollout * 4], out_scale=0.01)

    def mean_actions(self, obs: Tensor, hand: Tensor, step: Tensor) -> Tensor:
        return self.actor(obs).view(-1, self.rollout, 4)
