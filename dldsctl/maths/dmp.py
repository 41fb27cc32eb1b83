"""Dynamic movement primitives for the NDP baselines (Ijspeert et al. 2013; Bahl et al. 2020).

Transformation system τ ż = a_z (b_z (g − y) − z) + f(x), τ ẏ = z; canonical system
τ ẋ = −a_x x starting at x = 1 at every decision; forcing f(x) = (w · ψ(x)) x (g − y₀) / Σψ
with N Gaussian bases ψ_i = exp(−h_i (x − c_i)²), c = exp(−a_x · linspace(0, 1, N)),
h = N^1.5 / c / a_x. Defaults follow the NDP release (a_x = 1, b_z = a_z / 4, N = 6, 8
integration sub-steps per env step); a_z = 10 is our default within its range of 5-15.
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from torch import Tensor

A_X = 1.0
A_Z = 10.0
BASES = 6
SUBSTEPS = 8


def basis_centres(n: int = BASES, a_x: float = A_X) -> tuple[Tensor, Tensor]:
    c = torch.exp(-a_x * torch.linspace(0, 1, n))
    h = torch.full((n,), n**1.5) / c / a_x
    return c, h


def dmp_rollout_loop(
    y0: Tensor,
    goal: Tensor,
    weights: Tensor,
    steps: int,
    substeps: int = SUBSTEPS,
    a_z: float = A_Z,
    a_x: float = A_X,
) -> Tensor:
    """Integrate the DMP over one decision of ``steps`` env steps; positions (B, steps + 1, m).

    ``y0``, ``goal``: (B, m); ``weights``: (B, m, N). The decision spans one unit of DMP time
    (τ = 1, dt = 1 / (steps · substeps)), the velocity starts at rest.
    """
    b_z = a_z / 4
    c, h = basis_centres(weights.shape[-1], a_x)
    dt = 1.0 / (steps * substeps)
    x = torch.ones(y0.shape[0], 1, dtype=y0.dtype)
    y, z = y0, torch.zeros_like(y0)
    out = [y0]
    for _ in range(steps):
        for _ in range(substeps):
            psi = torch.exp(-h * (x - c) ** 2)  # (B, N)
            f = (
                (weights @ psi.unsqueeze(-1)).squeeze(-1)
                * x
                * (goal - y0)
                / psi.sum(-1, keepdim=True)
            )
            dz = a_z * (b_z * (goal - y) - z) + f
            z = z + dz * dt
            y = y + z * dt
            x = x - a_x * x * dt
        out.append(y)
    return torch.stack(out, dim=1)


@functools.cache
def dmp_coefficients(
    steps: int, substeps: int = SUBSTEPS, a_z: float = A_Z, a_x: float = A_X, bases: int = BASES
) -> tuple[Tensor, Tensor]:
    """The DMP's response as coefficients: y_i − y₀ = (g − y₀) ⊙ (β_i + w Φ_iᵀ).

    The transformation system is linear in (g − y₀) and in the forcing, and the canonical
    state x follows a fixed schedule, so the integration above reduces to β (steps + 1,) and
    Φ (steps + 1, N), computed once by integrating unit inputs.
    """
    b_z = a_z / 4
    c, h = (t.numpy().astype(np.float64) for t in basis_centres(bases, a_x))
    dt = 1.0 / (steps * substeps)
    x = 1.0
    # state per input channel: channel 0 = the goal term (G = 1), channels 1.. = basis n alone
    u = np.zeros(bases + 1)
    z = np.zeros(bases + 1)
    rows = [u.copy()]
    for _ in range(steps):
        for _ in range(substeps):
            psi = np.exp(-h * (x - c) ** 2)
            forcing = np.concatenate([[0.0], psi * x / psi.sum()])
            goal_term = np.zeros(bases + 1)
            goal_term[0] = a_z * b_z
            dz = goal_term - a_z * b_z * u - a_z * z + forcing
            z = z + dz * dt
            u = u + z * dt
            x = x - a_x * x * dt
        rows.append(u.copy())
    table = torch.as_tensor(np.array(rows), dtype=torch.float64)
    return table[:, 0], table[:, 1:]


def dmp_rollout(
    y0: Tensor,
    goal: Tensor,
    weights: Tensor,
    steps: int,
    coefficients: tuple[Tensor, Tensor] | None = None,
) -> Tensor:
    """Positions (B, steps + 1, m) of the DMP over one decision, in closed form.

    Equal to ``dmp_rollout_loop`` (the explicit sub-step integration) up to float rounding.
    ``coefficients``: ``dmp_coefficients(steps, bases=…)`` when the caller holds them (a policy
    does, so that torch.compile does not trace their NumPy integration).
    """
    if coefficients is None:
        coefficients = dmp_coefficients(steps, bases=weights.shape[-1])
    beta, phi = coefficients
    beta, phi = beta.to(y0.dtype), phi.to(y0.dtype)
    shape = beta[None, :, None] + (weights @ phi.T).transpose(-1, -2)  # (B, steps + 1, m)
    return y0[:, None] + (goal - y0)[:, None] * shape
