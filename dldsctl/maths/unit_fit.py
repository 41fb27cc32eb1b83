"""Algorithm 1: fit dLDS units to demonstrations, by Eq. 13's one-step loss or by the error of
the open-loop Euler rollout (Eq. 7) that a policy actually executes.

A unit is fitted to one segment of every demo at once (jointly): each demo's segment has its own
goal, its last point (Eq. 11), and one R_j = Q_j diag(−sigmoid(Λ_j)) Q_j⁻¹ serves them all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from dldsctl.maths.lds import (
    EigenParams,
    eigenvector_matrix,
    init_params,
    lds_matrix,
    one_step_prediction,
    stable_eigenvalues,
)

#: The losses a fit can minimise: Eq. 13's one-step error, or the open-loop rollout's.
LOSSES = ("one-step", "rollout")
#: Weight of Eq. 13 beside the rollout error in the rollout loss. Measured on 10 assembly-v3
#: expert demos, 3 units: weight 0 cuts the open-loop error to 0.22x the one-step fit's but
#: doubles the one-step MSE; weight 10 gives 0.23x at 1.13x (30: 0.25x at 1.02x).
ONE_STEP_WEIGHT = 10.0


@dataclass
class UnitFit:
    """One fitted unit over rows ``start..end`` (inclusive) of the first demo, with the goal of
    each demo's segment (its last point); errors are means over all fitted demos."""

    start: int
    end: int
    goals: np.ndarray  # (D, m)
    r: np.ndarray
    q: np.ndarray
    lam: np.ndarray
    eigenvalues: np.ndarray
    params: dict[str, np.ndarray]  # left, log_sigma, right, lam of this unit (EigenParams)
    one_step_mse: float
    rollout_mse: float

    @property
    def goal(self) -> np.ndarray:
        """The goal of the first demo's segment."""
        return self.goals[0]


def one_step_mse(r: Tensor, y: Tensor, goal: Tensor) -> Tensor:
    """Eq. 13 as a mean squared error (Algorithm 1, line 7) over the transitions of ``y``."""
    return ((one_step_prediction(r, y[:-1], goal) - y[1:]) ** 2).mean()


def fit_units(
    segments: list[tuple[int, int]],
    y: np.ndarray,
    steps: int = 200,
    lr: float = 1.0,
    seed: int = 0,
    loss: str = "one-step",
) -> list[UnitFit]:
    """Algorithm 1 on one demo: one unit per (start, end) segment of ``y``."""
    return fit_pieces([[y[a : b + 1]] for a, b in segments], segments, steps, lr, seed, loss)


class _Pieces:
    """The segments of unit j in every demo as padded tensors: ``e[j, d, i]`` is row i of demo
    d's segment minus its goal, ``mask[j, d, i]`` whether that row exists; and per unit the
    scale (mean squared step) that makes its loss independent of the demo's units."""

    def __init__(self, pieces: list[list[np.ndarray]]) -> None:
        n, demos = len(pieces), len(pieces[0])
        m = pieces[0][0].shape[1]
        rows = max(len(p) for unit in pieces for p in unit)
        self.e = torch.zeros(n, demos, rows, m, dtype=torch.float64)
        self.mask = torch.zeros(n, demos, rows, dtype=torch.float64)
        self.goals = torch.zeros(n, demos, m, dtype=torch.float64)
        self.scale = torch.zeros(n, dtype=torch.float64)
        self.pieces = [[torch.as_tensor(p, dtype=torch.float64) for p in unit] for unit in pieces]
        for j, unit in enumerate(self.pieces):
            steps = torch.cat([p[1:] - p[:-1] for p in unit])
            self.scale[j] = (steps**2).mean().clamp_min(1e-300)
            for d, p in enumerate(unit):
                self.goals[j, d] = p[-1]
                self.e[j, d, : len(p)] = p - p[-1]
                self.mask[j, d, : len(p)] = 1.0
        self.rows = rows

    def one_step_statistics(self) -> tuple[Tensor, Tensor, Tensor]:
        """Eq. 13 per unit through sufficient statistics: Σ‖R x − d‖² = tr(R Sxx Rᵀ) −
        2 tr(R Sxd) + Sdd with x = y_t − g, d = y_{t+1} − y_t (normalised by the unit's scale
        and count), so a loss evaluation costs O(m³), not O(T)."""
        sxx, sxd, sdd = [], [], []
        for j, unit in enumerate(self.pieces):
            x = torch.cat([p[:-1] - p[-1] for p in unit])
            d = torch.cat([p[1:] - p[:-1] for p in unit])
            count = x.shape[0] * x.shape[1] * self.scale[j]
            sxx.append(x.T @ x / count)
            sxd.append(x.T @ d / count)
            sdd.append((d**2).sum() / count)
        return torch.stack(sxx), torch.stack(sxd), torch.stack(sdd)

    def rollout(self, r: Tensor, dt: float = 1.0) -> Tensor:
        """Eq. 7 without feedback from each segment's first row: e_{i+1} = e_i + dt R e_i, for
        every unit and demo at once, (n, D, rows, m) relative to the goals."""
        e = self.e[:, :, 0]
        out = [e]
        r_t = r.transpose(-1, -2)
        for _ in range(self.rows - 1):
            e = e + dt * (e @ r_t)
            out.append(e)
        return torch.stack(out, dim=2)

    def rollout_losses(self, r: Tensor) -> Tensor:
        """Per unit: the rollout's squared error over all rows of all its segments, divided by
        the number of numbers and the unit's scale."""
        sq = ((self.rollout(r) - self.e) ** 2).sum(-1) * self.mask
        return sq.sum((1, 2)) / (self.mask.sum((1, 2)) * self.e.shape[-1] * self.scale)

    def errors(self, r: Tensor) -> tuple[list[float], list[float]]:
        """Per unit: the one-step MSE (Eq. 13) and the open-loop rollout MSE, in the demo's
        units, over all its demos."""
        one_step, rollout = [], []
        sq = ((self.rollout(r) - self.e) ** 2).sum(-1) * self.mask
        numbers = self.mask.sum((1, 2)) * self.e.shape[-1]
        for j, unit in enumerate(self.pieces):
            res = torch.cat([one_step_prediction(r[j], p[:-1], p[-1]) - p[1:] for p in unit])
            one_step.append(float((res**2).mean()))
            rollout.append(float(sq[j].sum() / numbers[j]))
        return one_step, rollout


def _minimise(tensors: list[Tensor], objective, steps: int, lr: float) -> None:
    """L-BFGS with a strong-Wolfe line search on ``objective()`` (a scalar) for ``steps``
    evaluations."""
    optimiser = torch.optim.LBFGS(
        tensors,
        lr=lr,
        max_iter=steps,
        max_eval=steps,
        history_size=20,
        tolerance_grad=1e-12,
        tolerance_change=1e-13,
        line_search_fn="strong_wolfe",
    )

    def closure() -> Tensor:
        optimiser.zero_grad()
        value = objective()
        value.backward()
        return value

    optimiser.step(closure)


def fit_pieces(
    pieces: list[list[np.ndarray]],
    segments: list[tuple[int, int]],
    steps: int = 200,
    lr: float = 1.0,
    seed: int = 0,
    loss: str = "one-step",
) -> list[UnitFit]:
    """Algorithm 1 for n units at once; ``pieces[j]`` holds unit j's segment of every demo,
    ``segments`` the first demo's (start, end) rows, for the record.

    The units start near Q = I with eigenvalues −0.1 (Algorithm 1, line 1) and are optimised in
    one batched graph (their losses are independent). The descent is L-BFGS with a strong-Wolfe
    line search rather than Algorithm 1's plain gradient step: the same gradients of the same
    loss, in a few hundred evaluations instead of many thousands; ``steps`` bounds the
    evaluations, ``lr`` is L-BFGS's step scale.

    ``loss="one-step"`` minimises Eq. 13. ``loss="rollout"`` then goes on from that fit, for
    another ``steps`` evaluations, to minimise the open-loop error of Eq. 7 iterated over each
    whole segment from its first point (what a unit reconstructs, and how a policy uses it: k
    Euler steps without feedback) plus ``ONE_STEP_WEIGHT`` times Eq. 13, which keeps the
    one-step error close to its optimum. Each unit's loss is divided by its mean squared step.
    """
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {', '.join(LOSSES)}, got {loss!r}")
    data = _Pieces(pieces)
    n, m = len(pieces), data.e.shape[-1]
    params = init_params(n, m, eigenvalue=-0.1, noise=0.1, seed=seed)
    tensors = [params.left, params.log_sigma, params.right, params.lam]
    for t in tensors:
        t.requires_grad_(True)
    sxx, sxd, sdd = data.one_step_statistics()

    def one_step_losses(r: Tensor) -> Tensor:
        quad = (r @ sxx * r).sum((-1, -2))
        cross = (r * sxd.transpose(-1, -2)).sum((-1, -2))
        return quad - 2 * cross + sdd

    def rollout_objective() -> Tensor:
        r = lds_matrix(params)
        return (data.rollout_losses(r) + ONE_STEP_WEIGHT * one_step_losses(r)).sum()

    _minimise(tensors, lambda: one_step_losses(lds_matrix(params)).sum(), steps, lr)
    if loss == "rollout":
        _minimise(tensors, rollout_objective, steps, lr)
    return _unit_fits(params, data, segments)


def _unit_fits(
    params: EigenParams, data: _Pieces, segments: list[tuple[int, int]]
) -> list[UnitFit]:
    with torch.no_grad():
        r = lds_matrix(params)
        one_step, rollout = data.errors(r)
        q, _ = eigenvector_matrix(params.left, params.log_sigma, params.right)
        eig = stable_eigenvalues(params.lam)
    names = ("left", "log_sigma", "right", "lam")
    return [
        UnitFit(
            start=a,
            end=b,
            goals=data.goals[j].numpy(),
            r=r[j].numpy(),
            q=q[j].numpy(),
            lam=params.lam[j].detach().numpy(),
            eigenvalues=eig[j].numpy(),
            params={k: getattr(params, k)[j].detach().numpy().copy() for k in names},
            one_step_mse=one_step[j],
            rollout_mse=rollout[j],
        )
        for j, (a, b) in enumerate(segments)
    ]
