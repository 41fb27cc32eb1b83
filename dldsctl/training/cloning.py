"""Behaviour cloning through a policy's own action parameterisation (demo-seeded runs).

At every step t of a demo the policy's mean of k actions (for dLDS: goals, residual and grab
through the LDS rollout of its units) is regressed on the expert's next k actions a_t … a_{t+k−1}
(those past the episode's end masked out). The same loss, weighted and decaying over the PPO
iterations, is the demonstration term of the actor loss (DAPG-style: Rajeswaran et al. 2018
add demo state-action pairs to the policy gradient with a weight λ₀ λ₁ⁱ).

Ten demos show ten goal variations, and a policy cloned from them alone generalises poorly to
the others (on push it misses the puck by 5-10 cm). A table-top task is nearly the same task
moved across the table, so the cloning moves each sample: every position of its observation
(hand, objects, goal, this frame's and the previous one's) by one random offset in x and y,
uniform in ±``bc_shift`` metres, the expert's actions unchanged (the actions are
displacements, and dLDS goals are relative to the hand). The demo term of PPO sees the demos
as recorded, or moved alike with ``demo_shift`` (on assembly the two train the same).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from dldsctl.env.metaworld import HAND, POSITIONS
from dldsctl.lfd.demos import DemoSet
from dldsctl.training.policies.base import KStepPolicy

#: Adam learning rate and minibatch size of the behaviour-cloning pre-training.
BC_LEARNING_RATE = 1e-3
BC_MINIBATCH = 64


@dataclass
class CloningData:
    """Every demo step as a training sample: its state, the expert's next k actions."""

    obs: np.ndarray  # (N, obs_dim) raw observations
    hand: Tensor  # (N, 3)
    step: Tensor  # (N,) episode step
    targets: Tensor  # (N, k, 4) the expert's actions from this step on
    mask: Tensor  # (N, k) 1 where that action exists (before the episode's end)

    def __len__(self) -> int:
        return self.obs.shape[0]

    def select(self, index: Tensor, obs: Tensor) -> tuple[Tensor, ...]:
        """The samples ``index``, with ``obs`` (all samples, normalised) indexed alike."""
        return obs[index], self.hand[index], self.step[index], self.targets[index], self.mask[index]


def cloning_data(demos: DemoSet, k: int) -> CloningData:
    """Samples of every step of every demo for a policy of k actions per decision."""
    episodes, steps = demos.actions.shape[:2]
    padded = np.concatenate([demos.actions, np.zeros((episodes, k - 1, 4))], axis=1)
    windows = np.stack([padded[:, i : i + steps] for i in range(k)], axis=2)  # (E, T, k, 4)
    mask = (np.arange(steps)[:, None] + np.arange(k)[None, :]) < steps  # (T, k)
    obs = demos.obs[:, :steps].reshape(episodes * steps, -1)
    return CloningData(
        obs=obs,
        hand=torch.as_tensor(obs[:, HAND], dtype=torch.float32),
        step=torch.as_tensor(np.tile(np.arange(steps), episodes), dtype=torch.float32),
        targets=torch.as_tensor(windows.reshape(episodes * steps, k, 4), dtype=torch.float32),
        mask=torch.as_tensor(np.tile(mask, (episodes, 1)), dtype=torch.float32),
    )


def cloning_loss(
    policy: KStepPolicy, obs: Tensor, hand: Tensor, step: Tensor, targets: Tensor, mask: Tensor
) -> Tensor:
    """Mean squared error of the policy's mean actions against the expert's, over the existing
    actions' 4 numbers (action units: 1 is Metaworld's full action)."""
    err = (policy.mean_actions(obs, hand, step) - targets) ** 2
    return (err.sum(-1) * mask).sum() / (4 * mask.sum())


def demo_nll(
    policy: KStepPolicy,
    obs: Tensor,
    hand: Tensor,
    step: Tensor,
    targets: Tensor,
    mask: Tensor,
) -> Tensor:
    """The demo term of the actor loss: −log π(a_demo | s) per applied action up to a constant,
    with the noise held fixed (detached), so that it pulls the mean toward the expert's on the
    scale of PPO's own log-probability gradients without collapsing the exploration noise."""
    z = (policy.mean_actions(obs, hand, step) - targets) * torch.exp(-policy.log_std.detach())
    return (0.5 * (z**2).sum(-1) * mask).sum() / mask.sum()


def scaling(norm: Callable[[np.ndarray], np.ndarray] | None) -> Callable[[np.ndarray], np.ndarray]:
    """How the policy scales raw observations: the run's normaliser, or as they are (none)."""
    return norm if norm is not None else (lambda raw: raw)


def shifted(raw: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Observations ``raw`` (B, 39) with every position present (not all zeros) moved by
    ``offsets`` (B, 2) in x and y."""
    out = raw.copy()
    for start in POSITIONS:
        present = np.abs(raw[:, start : start + 3]).sum(1, keepdims=True) > 0
        out[:, start : start + 2] += offsets * present
    return out


def moved(
    batch: tuple[Tensor, ...],
    raw: np.ndarray,
    normalise: Callable[[np.ndarray], np.ndarray],
    shift: float,
    generator: torch.Generator,
) -> tuple[Tensor, ...]:
    """A cloning batch whose samples (raw observations ``raw``) are ``shifted`` by offsets
    uniform in ±``shift``: new observations and hand positions, the same steps and actions."""
    offsets = (torch.rand(len(raw), 2, generator=generator, dtype=torch.float64) * 2 - 1) * shift
    moved = shifted(raw, offsets.numpy())
    obs = torch.as_tensor(normalise(moved), dtype=torch.float32)
    return (obs, torch.as_tensor(moved[:, HAND], dtype=torch.float32), *batch[2:])


def clone(
    policy: KStepPolicy,
    data: CloningData,
    normalise: Callable[[np.ndarray], np.ndarray],
    epochs: int,
    shift: float,
    seed: int,
) -> list[float]:
    """Pre-train the actor network (not the LDS units, the noise or the critic) on the demos
    by ``cloning_loss``, each minibatch's samples moved by offsets up to ``shift`` metres
    (``shifted``; 0: as recorded); ``normalise`` scales raw observations as the policy sees
    them. Returns the loss of each epoch (mean over its minibatches)."""
    lds = {id(p) for p in policy.lds_parameters()}
    params = [p for p in policy.actor.parameters() if id(p) not in lds]
    optimiser = torch.optim.Adam(params, lr=BC_LEARNING_RATE)
    generator = torch.Generator().manual_seed(seed + 2)
    obs = torch.as_tensor(normalise(data.obs), dtype=torch.float32)
    losses = []
    for _ in range(epochs):
        order = torch.randperm(len(data), generator=generator)
        total = []
        for start in range(0, len(data), BC_MINIBATCH):
            index = order[start : start + BC_MINIBATCH]
            batch = data.select(index, obs)
            if shift:
                batch = moved(batch, data.obs[index.numpy()], normalise, shift, generator)
            loss = cloning_loss(policy, *batch)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total.append(float(loss.detach()))
        losses.append(float(np.mean(total)))
    for p in policy.parameters():
        p.grad = None
    return losses
