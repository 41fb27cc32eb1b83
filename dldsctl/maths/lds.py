"""The dLDS maths of the paper (§3, §4.1, §4.2, Appendix A and B) as batched torch functions.

Every function is differentiable and works on a leading batch of units or environments.
Shapes: ``m`` is the state dimension, ``n`` the number of units, ``B`` a batch, ``k`` steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

#: Bound on the log singular values of Q: cond(Q) <= exp(2 * LOG_SIGMA_MAX) ~ 403.
LOG_SIGMA_MAX = 3.0


# ---------------------------------------------------------------------------------------------
# Eq. 9-10: R = Q · diag(-sigmoid(Λ)) · Q⁻¹
# ---------------------------------------------------------------------------------------------


@dataclass
class EigenParams:
    """Unconstrained parameters of n units: Q = expm(K₁) · diag(exp(σ)) · expm(K₂).

    ``left``/``right`` (n, m, m) are made skew-symmetric, so expm(·) is a rotation; ``log_sigma``
    (n, m) is squashed to (−LOG_SIGMA_MAX, LOG_SIGMA_MAX); ``lam`` (n, m) holds Λ of Eq. 9.
    """

    left: Tensor
    log_sigma: Tensor
    right: Tensor
    lam: Tensor


def rotation(a: Tensor) -> Tensor:
    """expm(A − Aᵀ), a rotation; Rodrigues' closed form for 3 × 3 (what the policies use).

    With K = A − Aᵀ and θ its rotation angle (θ² = ‖K‖²_F / 2): expm(K) = I + (sin θ / θ) K +
    ((1 − cos θ) / θ²) K², the last coefficient written as ½ (sin(θ/2) / (θ/2))², which has no
    cancellation at small θ; a tiny ε under the root keeps θ = 0 (the identity) differentiable.
    """
    k = a - a.transpose(-1, -2)
    if k.shape[-1] != 3:
        return torch.linalg.matrix_exp(k)
    theta = (0.5 * (k * k).sum((-1, -2), keepdim=True) + 1e-12).sqrt()
    half = 0.5 * theta
    s = torch.sin(theta) / theta
    c = 0.5 * (torch.sin(half) / half) ** 2
    return s * k + c * (k @ k) + torch.eye(3, dtype=a.dtype, device=a.device)


def _factors(left: Tensor, log_sigma: Tensor, right: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The rotations U, V (both in one batched call) and the squashed log singular values."""
    rot_u, rot_v = rotation(torch.stack([left, right])).unbind(0)
    return rot_u, LOG_SIGMA_MAX * torch.tanh(log_sigma / LOG_SIGMA_MAX), rot_v


def eigenvector_matrix(left: Tensor, log_sigma: Tensor, right: Tensor) -> tuple[Tensor, Tensor]:
    """Q and Q⁻¹ from an SVD-shaped parameterisation that cannot become singular.

    Q = U · diag(s) · V with U = expm(A − Aᵀ), V = expm(B − Bᵀ) rotations and
    s = exp(c · tanh(σ / c)), c = LOG_SIGMA_MAX. This covers every invertible matrix of positive
    determinant whose condition number is at most exp(2c) (R does not change when a column of
    Q flips sign, so the sign of the determinant loses nothing), its
    inverse is exact and solve-free, Vᵀ · diag(1/s) · Uᵀ, and its condition number is bounded by
    exp(2c) for *any* parameter values. Hence no optimiser step can make Q singular, nor R NaN or
    unbounded: ‖R‖ ≤ cond(Q) · max|eig| < exp(2c).
    """
    rot_u, log_s, rot_v = _factors(left, log_sigma, right)
    q = rot_u * torch.exp(log_s).unsqueeze(-2) @ rot_v
    q_inv = rot_v.transpose(-1, -2) * torch.exp(-log_s).unsqueeze(-2) @ rot_u.transpose(-1, -2)
    return q, q_inv


#: Margin that keeps −sigmoid(Λ) strictly inside (−1, 0) where sigmoid saturates in floats.
EIGEN_MARGIN = 1e-6


def stable_eigenvalues(lam: Tensor) -> Tensor:
    """Eq. 9 (and Eq. 16): Λ_s = −sigmoid(Λ), kept strictly in (−1, 0).

    In floating point sigmoid(37) is exactly 1, so the sigmoid is squeezed into
    (EIGEN_MARGIN, 1 − EIGEN_MARGIN); the difference to Eq. 9 is below 1e-6.
    """
    return -(EIGEN_MARGIN + (1 - 2 * EIGEN_MARGIN) * torch.sigmoid(lam))


def eigen_logits(eigenvalues: Tensor) -> Tensor:
    """The Λ that ``stable_eigenvalues`` maps to ``eigenvalues`` (each in (−1, 0), inside the
    margin); ValueError where there is none."""
    rate = (-eigenvalues - EIGEN_MARGIN) / (1 - 2 * EIGEN_MARGIN)
    if not bool(((rate > 0) & (rate < 1)).all()):
        raise ValueError("eigenvalues outside (-1, 0) have no Λ")
    return torch.logit(rate)


def lds_matrix(params: EigenParams) -> Tensor:
    """Eq. 10 (and Eq. 17): R = Q · diag(Λ_s) · Q⁻¹ for n units at once, shape (n, m, m)."""
    # With Q = U·S·V: R = U · (S · V Λ_s Vᵀ · S⁻¹) · Uᵀ, the same product in fewer operations
    rot_u, log_s, rot_v = _factors(params.left, params.log_sigma, params.right)
    s = torch.exp(log_s)
    inner = (rot_v * stable_eigenvalues(params.lam).unsqueeze(-2)) @ rot_v.transpose(-1, -2)
    inner = inner * (s.unsqueeze(-1) / s.unsqueeze(-2))
    return rot_u @ inner @ rot_u.transpose(-1, -2)


def init_params(
    n: int, m: int, eigenvalue: float = -0.1, noise: float = 0.0, seed: int | None = None
) -> EigenParams:
    """Parameters with Q = I (plus optional noise) and all eigenvalues equal to ``eigenvalue``."""
    gen = torch.Generator().manual_seed(seed) if seed is not None else None

    def jitter(*shape: int) -> Tensor:
        return noise * torch.randn(*shape, generator=gen, dtype=torch.float64)

    lam0 = float(np.log(-eigenvalue / (1.0 + eigenvalue)))  # sigmoid⁻¹(−eigenvalue), Eq. 9
    return EigenParams(
        left=jitter(n, m, m),
        log_sigma=jitter(n, m),
        right=jitter(n, m, m),
        lam=torch.full((n, m), lam0, dtype=torch.float64) + jitter(n, m),
    )


# ---------------------------------------------------------------------------------------------
# Eq. 7-8, 18-19: Euler integration towards a goal
# ---------------------------------------------------------------------------------------------


def euler_velocities(
    r: Tensor,
    y0: Tensor,
    goal: Tensor,
    steps: int,
    dt: float = 1.0,
    residual: Tensor | None = None,
) -> Tensor:
    """The velocities ẏ (B, k, m) of ``steps`` Euler steps of ẏ = R (y − g) + δ (Eq. 18-19).

    ``r`` is (m, m) or (B, m, m); ``y0`` and ``goal`` are (B, m); ``residual`` is (B, k, m).
    The loop runs on e = y − g, three tensor operations a step (the policies' update cost is
    per operation).
    """
    b, m = y0.shape
    r_t = r.transpose(-1, -2).expand(b, m, m)
    e = (y0 - goal).unsqueeze(-2)  # (B, 1, m)
    deltas = residual.unbind(-2) if residual is not None else None
    velocities = []
    for i in range(steps):
        if deltas is not None:
            vel = torch.baddbmm(deltas[i].unsqueeze(-2), e, r_t)
        else:
            vel = torch.bmm(e, r_t)
        velocities.append(vel)
        if i < steps - 1:
            e = torch.add(e, vel, alpha=dt)
    return torch.cat(velocities, dim=-2)


def euler_rollout(
    r: Tensor,
    y0: Tensor,
    goal: Tensor,
    steps: int,
    dt: float = 1.0,
    residual: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """``euler_velocities`` and the positions y₀…y_k (B, k + 1, m) they integrate to (Eq. 19)."""
    vel = euler_velocities(r, y0, goal, steps, dt, residual)
    positions = torch.cat([y0.unsqueeze(-2), y0.unsqueeze(-2) + dt * vel.cumsum(-2)], dim=-2)
    return vel, positions


def one_step_prediction(r: Tensor, y: Tensor, goal: Tensor) -> Tensor:
    """Eq. 12: ŷ_{t+1} = R (y_t − g*) + y_t for every row of ``y`` (T, m)."""
    return (y - goal) @ r.transpose(-1, -2) + y


# ---------------------------------------------------------------------------------------------
# Eq. 6: closed-form least squares of Dixon & Khosla (2004)
# ---------------------------------------------------------------------------------------------


class SingularTrajectoryError(ValueError):
    """The least squares of Eq. 6 is singular: the trajectory does not span its dimensions."""


def least_squares_lds(y: np.ndarray, goal: np.ndarray | None = None) -> np.ndarray:
    """Eq. 6: R̂ = (Y[2:T] − Y[1:T−1]) · (Y[1:T−1] − Γ_T)ᴾ with Mᴾ = Mᵀ (M Mᵀ)⁻¹.

    ``y`` is (T, m) with rows as states (the paper stacks them as columns); the goal defaults
    to the last row (Eq. 11).
    """
    y = np.asarray(y, dtype=np.float64)
    g = y[-1] if goal is None else np.asarray(goal, dtype=np.float64)
    m_mat = (y[:-1] - g).T  # (m, T-1)
    delta = (y[1:] - y[:-1]).T  # (m, T-1)
    # Mᴾ computed through an SVD of M (numerically kinder than forming (M Mᵀ)⁻¹; same result).
    u, s, vt = np.linalg.svd(m_mat, full_matrices=False)
    if s.size == 0 or s[-1] <= 1e-9 * max(s[0], 1e-300):
        raise SingularTrajectoryError(
            "the least squares of Eq. 6 is singular: the trajectory does not move in every "
            "dimension"
        )
    return delta @ vt.T @ np.diag(1.0 / s) @ u.T


def is_stable(r: np.ndarray) -> bool:
    """Whether R has real eigenvalues in (−1, 0), the dLDS family of Eq. 9-10."""
    eig = np.linalg.eigvals(r)
    return bool(np.all(np.abs(eig.imag) < 1e-9) and np.all((eig.real > -1) & (eig.real < 0)))


def open_loop_rollout(r: np.ndarray, y0: np.ndarray, goal: np.ndarray, steps: int) -> np.ndarray:
    """Eq. 7 iterated from ``y0`` without feedback: the unit's reconstruction, (steps + 1, m)."""
    _, positions = euler_rollout(
        torch.as_tensor(r)[None], torch.as_tensor(y0)[None], torch.as_tensor(goal)[None], steps
    )
    return positions[0].numpy()


# ---------------------------------------------------------------------------------------------
# Eq. 15 and automatic breakpoints
# ---------------------------------------------------------------------------------------------


def equal_segments(rows: int, n: int) -> list[tuple[int, int]]:
    """Eq. 15 over a demo: transition t (row t → t+1) belongs to unit ⌊t / (T−1) · n⌋.

    Returns (start, end) row ranges, inclusive; consecutive segments share their boundary row.
    """
    transitions = rows - 1
    bounds = [int(np.ceil(j * transitions / n)) for j in range(n)] + [transitions]
    return [(bounds[j], bounds[j + 1]) for j in range(n)]


def min_segment_rows(dim: int) -> int:
    """The fewest rows a segment needs for a non-degenerate fit (dim + 2)."""
    return dim + 2


def auto_segments(y: np.ndarray, n: int, candidates: int = 60) -> list[tuple[int, int]]:
    """Breakpoints that minimise the total one-step squared error of n least-squares units.

    Dynamic programming over up to ``candidates`` evenly spaced candidate rows; the inner cost
    of a segment is the residual of its closed-form fit (Eq. 6, pseudo-inverse when singular).
    """
    y = np.asarray(y, dtype=np.float64)
    rows, dim = y.shape
    grid = np.unique(np.linspace(0, rows - 1, min(rows, candidates + 1)).round().astype(int))
    need = min_segment_rows(dim)
    cost = np.full((len(grid), len(grid)), np.inf)
    for a in range(len(grid)):
        for b in range(a + 1, len(grid)):
            seg = y[grid[a] : grid[b] + 1]
            if len(seg) < need:
                continue
            x = seg[:-1] - seg[-1]
            d = seg[1:] - seg[:-1]
            r_t, *_ = np.linalg.lstsq(x, d, rcond=None)
            cost[a, b] = float(((x @ r_t - d) ** 2).sum())
    best = np.full((n + 1, len(grid)), np.inf)
    back = np.zeros((n + 1, len(grid)), dtype=int)
    best[0, 0] = 0.0
    for units in range(1, n + 1):
        for b in range(1, len(grid)):
            totals = best[units - 1, :b] + cost[:b, b]
            a = int(np.argmin(totals))
            best[units, b], back[units, b] = totals[a], a
    if not np.isfinite(best[n, -1]):
        return equal_segments(rows, n)
    ends = [len(grid) - 1]
    for units in range(n, 0, -1):
        ends.append(back[units, ends[-1]])
    idx = ends[::-1]
    return [(int(grid[idx[j]]), int(grid[idx[j + 1]])) for j in range(n)]
