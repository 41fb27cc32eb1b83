"""The deep sequenced dLDS policy (§4.3-4.5, Algorithm 2) and its O-LDS ablation (§5.2.1).

At a decision at episode step t the network φ(s_t) predicts one goal per unit (§4.4), a
residual for each of the k steps (§4.5) and the grab effort. Unit j = ⌊t/T · n⌋ (Eq. 15) gives
R_j = Q_j diag(−sigmoid(Λ_j)) Q_j⁻¹ (Eq. 16-17) from global learnable parameters, and k Euler
steps from the hand position y_t (Eq. 18-19) give k end-effector displacements, which become
env actions (÷ Metaworld's action scale of 0.01 m). The Gaussian mean is that sequence, so PPO's
gradient reaches Q and Λ through it.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from dldsctl.env.metaworld import ACTION_SCALE
from dldsctl.maths import lds
from dldsctl.training.policies.base import KStepPolicy, PolicySettings, PolicyShape, mlp

#: Goals are predicted relative to y_t, in metres per unit of network output.
GOAL_SCALE = 0.3
#: Initial eigenvalues of every unit (before the noise that makes them distinct).
INIT_EIGENVALUE = -0.2
#: Residuals are in metres per step per unit of network output (one action unit).
RESIDUAL_SCALE = ACTION_SCALE


def unit_index(step: Tensor, episode_length: int, units: int) -> Tensor:
    """Eq. 15: j = ⌊t / T · n⌋ (clamped to n − 1 for t = T)."""
    return torch.clamp((step * units / episode_length).floor().long(), max=units - 1)


class DLDSPolicy(KStepPolicy):
    """φ(s) → n goals, k residuals, k grab efforts; n global dLDS units (Q_j, Λ_j)."""

    def __init__(
        self,
        shape: PolicyShape,
        units: int,
        residual: bool,
        dt: float,
        episode_length: int,
        init_eigenvalue: float = INIT_EIGENVALUE,
        per_decision_lds: bool = False,
    ) -> None:
        super().__init__(shape)
        rollout = shape.rollout
        self.units, self.residual, self.dt = units, residual, dt
        self.episode_length = episode_length
        self.per_decision_lds = per_decision_lds
        self.lds_size = 2 * 9 + 2 * 3  # left, right (3×3), log_sigma, lam (3)
        out = units * 3 + rollout * (3 if residual else 0) + rollout
        if per_decision_lds:
            out += units * self.lds_size
        self.actor = mlp([shape.obs_dim, *shape.hidden_sizes, out], out_scale=0.01)
        # Distinct eigenvalues and rotated eigenvectors: at Q = I with equal eigenvalues R = λI,
        # where the gradient with respect to Q vanishes (a rotation of it leaves R unchanged).
        init = lds.init_params(units, 3, eigenvalue=init_eigenvalue, noise=0.3)
        self.lam0 = float(init.lam[0, 0])
        if per_decision_lds:
            self.eigen = None
        else:
            self.eigen = nn.ParameterDict(
                {
                    k: nn.Parameter(getattr(init, k).float())
                    for k in ("left", "log_sigma", "right", "lam")
                }
            )

    @classmethod
    def from_settings(cls, settings: PolicySettings, **fixed: Any) -> DLDSPolicy:
        s = settings
        return cls(s.shape, s.units, s.residual, s.dt, s.episode_length, **fixed)

    def lds_parameters(self) -> list[nn.Parameter]:
        return list(self.eigen.values()) if self.eigen is not None else []

    def lds_matrices(self) -> Tensor:
        """R_j of every global unit, (n, 3, 3) (Eq. 16-17); once a round while collecting."""
        return self.once("lds matrices", self._build_lds_matrices)

    def _build_lds_matrices(self) -> Tensor:
        e = self.eigen
        return lds.lds_matrix(lds.EigenParams(e["left"], e["log_sigma"], e["right"], e["lam"]))

    def _split(self, out: Tensor) -> tuple[Tensor, Tensor | None, Tensor, Tensor | None]:
        b, k, n = out.shape[0], self.rollout, self.units
        goals, rest = out[:, : n * 3].view(b, n, 3), out[:, n * 3 :]
        residual = None
        if self.residual:
            residual, rest = rest[:, : k * 3].view(b, k, 3), rest[:, k * 3 :]
        grab, rest = rest[:, :k], rest[:, k:]
        lds_out = rest.view(b, n, self.lds_size) if self.per_decision_lds else None
        return goals, residual, grab, lds_out

    def _per_decision_r(self, lds_out: Tensor) -> Tensor:
        """O-LDS: R from the network's output at this decision (Eq. 9-10), (B, n, 3, 3)."""
        b, n = lds_out.shape[:2]
        left = lds_out[..., :9].reshape(b, n, 3, 3)
        right = lds_out[..., 9:18].reshape(b, n, 3, 3)
        log_sigma = lds_out[..., 18:21]
        lam = lds_out[..., 21:24] * 10.0 + self.lam0
        return lds.lds_matrix(lds.EigenParams(left, log_sigma, right, lam))

    def mean_actions(self, obs: Tensor, hand: Tensor, step: Tensor) -> Tensor:
        goals, residual, grab, lds_out = self._split(self.actor(obs))
        j = unit_index(step, self.episode_length, self.units)
        rows = torch.arange(obs.shape[0])
        goal = hand + GOAL_SCALE * goals[rows, j]  # g_j of §4.4, relative to y_t
        per_decision = lds_out is not None
        r = self._per_decision_r(lds_out)[rows, j] if per_decision else self.lds_matrices()[j]
        res = residual * RESIDUAL_SCALE if residual is not None else None
        vel = lds.euler_velocities(r, hand, goal, self.rollout, self.dt, res)  # Eq. 18-19
        xyz = vel * (self.dt / ACTION_SCALE)  # displacement per env step, in action units
        return torch.cat([xyz, grab.unsqueeze(-1)], dim=-1)
