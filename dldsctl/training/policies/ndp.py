"""Neural Dynamic Policies (Bahl et al. 2020) and NDP-Residual (§5).

At each decision the network outputs a DMP goal (relative to y_t) and forcing weights; the DMP
is integrated for k env steps from y_t and every step's displacement becomes an action (the NDP
release holds the first action for the whole decision; here each of the k steps gets its own).
NDP-Residual adds a learned per-step residual as dLDS does.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from dldsctl.env.metaworld import ACTION_SCALE
from dldsctl.maths.dmp import BASES, dmp_coefficients, dmp_rollout
from dldsctl.training.policies.base import KStepPolicy, PolicySettings, PolicyShape, mlp
from dldsctl.training.policies.dlds import GOAL_SCALE, RESIDUAL_SCALE

#: The NDP release scales the network's DMP outputs up by 100.
WEIGHT_SCALE = 100.0


class NDPPolicy(KStepPolicy):
    """φ(s) → a DMP goal, 3 × BASES forcing weights, k grab efforts (and k residuals)."""

    def __init__(self, shape: PolicyShape, residual: bool) -> None:
        super().__init__(shape)
        self.residual = residual
        rollout = shape.rollout
        out = 3 + 3 * BASES + rollout + (rollout * 3 if residual else 0)
        self.actor = mlp([shape.obs_dim, *shape.hidden_sizes, out], out_scale=0.01)
        beta, phi = dmp_coefficients(rollout, bases=BASES)
        # not in state_dict: they follow from ``rollout``
        self.register_buffer("dmp_beta", beta, persistent=False)
        self.register_buffer("dmp_phi", phi, persistent=False)

    @classmethod
    def from_settings(cls, settings: PolicySettings, **fixed: Any) -> NDPPolicy:
        return cls(settings.shape, settings.residual, **fixed)

    def mean_actions(self, obs: Tensor, hand: Tensor, step: Tensor) -> Tensor:
        out = self.actor(obs)
        b, k = obs.shape[0], self.rollout
        goal = hand + GOAL_SCALE * out[:, :3]
        weights = WEIGHT_SCALE * out[:, 3 : 3 + 3 * BASES].view(b, 3, BASES)
        rest = out[:, 3 + 3 * BASES :]
        grab = rest[:, :k]
        positions = dmp_rollout(hand, goal, weights, k, (self.dmp_beta, self.dmp_phi))
        xyz = positions[:, 1:] - positions[:, :-1]
        if self.residual:
            xyz = xyz + RESIDUAL_SCALE * rest[:, k:].view(b, k, 3)
        return torch.cat([xyz / ACTION_SCALE, grab.unsqueeze(-1)], dim=-1)
