"""The goal-spring policy: one goal and one stiffness per decision, integrated for k steps."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from dldsctl.env.metaworld import ACTION_SCALE
from dldsctl.training.policies.base import KStepPolicy, PolicySettings, PolicyShape, mlp

#: Goals are predicted relative to the hand, in metres per unit of network output.
GOAL_SCALE = 0.3


class GoalSpringPolicy(KStepPolicy):
    """φ(s) → goal g (3), stiffness logit (1), k grab efforts; k Euler steps of
    ẏ = −κ (y − g) from the observed hand, κ = gain_scale · sigmoid(logit)."""

    def __init__(self, shape: PolicyShape, gain_scale: float) -> None:
        super().__init__(shape)
        self.gain_scale = gain_scale
        self.actor = mlp([shape.obs_dim, *shape.hidden_sizes, 3 + 1 + shape.rollout], 0.01)

    @classmethod
    def from_settings(cls, settings: PolicySettings, **fixed: Any) -> GoalSpringPolicy:
        return cls(settings.shape, settings.extra["gain_scale"], **fixed)

    def mean_actions(self, obs: Tensor, hand: Tensor, step: Tensor) -> Tensor:
        out = self.actor(obs)
        goal = hand + GOAL_SCALE * out[:, :3]
        stiffness = self.gain_scale * torch.sigmoid(out[:, 3:4])
        grab = out[:, 4:]
        y, moves = hand, []
        for _ in range(self.rollout):
            velocity = -stiffness * (y - goal)  # metres per env step
            moves.append(velocity / ACTION_SCALE)
            y = y + velocity
        return torch.cat([torch.stack(moves, 1), grab.unsqueeze(-1)], dim=-1)
