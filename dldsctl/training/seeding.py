"""Demo-seeded policies: the global dLDS units start from Algorithm 1's fit of the demos, the
actor from behaviour cloning.

The demos are segmented as the policy segments an episode (Eq. 15: unit j covers steps
j·T/n … (j+1)·T/n), and unit j is fitted to segment j of every demo by the rollout loss
(``maths/unit_fit.py``), the loss of the open-loop motions a policy executes.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch

from dldsctl.errors import UsageError
from dldsctl.lfd.demos import DemoSet
from dldsctl.maths import lds
from dldsctl.maths.unit_fit import UnitFit, fit_pieces
from dldsctl.training.cloning import CloningData, clone, scaling
from dldsctl.training.policies.base import KStepPolicy
from dldsctl.training.policies.build import build_policy
from dldsctl.training.sampler import RunningNorm
from dldsctl.training.selection import best, noise_seed, score, selection_envs
from dldsctl.training.settings import RunSettings


def fit_demo_units(demos: DemoSet, units: int) -> list[UnitFit]:
    """Unit j fitted to rows j·T/n … (j+1)·T/n of every demo's hand path (Eq. 15)."""
    hand = demos.hand
    segments = lds.equal_segments(hand.shape[1], units)
    pieces = [[path[a : b + 1] for path in hand] for a, b in segments]
    return fit_pieces(pieces, segments, loss="rollout")


def seed_units(
    policy: KStepPolicy, demos: DemoSet, fits: list[UnitFit] | None = None
) -> list[UnitFit] | None:
    """Set a policy's global units (Q_j, Λ_j of Eq. 16-17) to the fit of the demos (``fits``
    when given: ``fit_demo_units`` of them); None for a policy without global units (PPO, NDP,
    O-LDS).

    The fit is per env step (y_{t+1} = y_t + R (y_t − g)); a policy of Euler step dt moves the
    hand by dt · R (y − g) a step (Eq. 18-19), so its units get the fit's R / dt: the same Q,
    the eigenvalues divided by dt. UsageError when a fitted eigenvalue / dt leaves (−1, 0).
    """
    eigen = getattr(policy, "eigen", None)
    if eigen is None:
        return None
    fits = fits if fits is not None else fit_demo_units(demos, policy.units)
    params = {name: torch.stack([torch.as_tensor(f.params[name]) for f in fits]) for name in eigen}
    if policy.dt != 1:
        fitted = lds.stable_eigenvalues(params["lam"])
        try:
            params["lam"] = lds.eigen_logits(fitted / policy.dt)
        except ValueError:
            fastest = float(-fitted.min())
            raise UsageError(
                f"dt={policy.dt}: the demos' units contract by up to {fastest:.3f} a step, "
                f"more than a unit of this dt can (use dt of at least {fastest:.3f})"
            ) from None
    with torch.no_grad():
        for name, tensor in eigen.items():
            tensor.copy_(params[name])
    return fits


def start_from_demos(
    policy: KStepPolicy,
    norm: RunningNorm | None,
    demos: DemoSet,
    data: CloningData,
    run: RunSettings,
) -> tuple[KStepPolicy, dict[str, Any]]:
    """Everything a demo-seeded run does before PPO: the normaliser from the demo states (as
    recorded); then ``bc_candidates`` policies (``policy`` and more built from the run's
    settings with the candidate's seed), each with the units from the fit, the actor cloned on
    shifted copies of the demos (``bc_shift``) and the noise at ``demo_log_std``; the one whose
    selection episodes succeed most (``training/selection.py``) goes on.
    Returns that policy and what was done, for the run's demos.json."""
    settings = run.demos
    if norm is not None:
        norm.update(data.obs)
    fits = None
    candidates, losses = [], []
    for index in range(settings.bc_candidates):
        seed = candidate_seed(run.seed, index)
        candidate = policy if index == 0 else build_policy(dataclasses.replace(run, seed=seed))
        fits = seed_units(candidate, demos, fits)
        losses.append(
            clone(candidate, data, scaling(norm), settings.bc_epochs, settings.bc_shift, seed)
        )
        with torch.no_grad():
            candidate.log_std.fill_(settings.demo_log_std)
            if candidate.shared_log_std is not None:
                candidate.shared_log_std.fill_(settings.demo_log_std)
        candidates.append(candidate)
    chosen, selection = _select(candidates, norm, run)
    report: dict[str, Any] = {
        "episodes": demos.episodes,
        "expert_success_steps": demos.success_steps(),
        "cloning_loss": _loss_report(losses[chosen]),
    }
    if selection is not None:
        report["selection"] = selection
    if fits is not None:
        report["units"] = [
            {"rows": [f.start, f.end], "one_step_mse": f.one_step_mse, "rollout_mse": f.rollout_mse}
            for f in fits
        ]
    return candidates[chosen], report


def candidate_seed(seed: int, index: int) -> int:
    """The seed of cloned candidate ``index`` of a run of ``seed``: the run's own for the first
    (a run of one candidate clones as before candidates existed), distinct ones after it."""
    if index == 0:
        return seed
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def _select(
    candidates: list[KStepPolicy], norm: RunningNorm | None, run: RunSettings
) -> tuple[int, dict[str, Any] | None]:
    """The index of the candidate that goes on, and the scores it was chosen by (None for a
    single candidate: nothing is run)."""
    if len(candidates) == 1:
        return 0, None
    episodes, length = run.demos.selection_episodes, run.sampling.episode_length
    noise = noise_seed(run.seed) if run.demos.selection_noise else None
    envs = selection_envs(run.task, run.seed, run.sampling.num_envs, episodes, run.execution.env)
    try:
        scores = [score(c, norm, envs, episodes, length, noise) for c in candidates]
    finally:
        envs.close()
    chosen = best(scores)
    return chosen, {
        "episodes_per_candidate": episodes,
        "sampled_actions": noise is not None,
        "success": [s.success for s in scores],
        "average_return": [s.average_return for s in scores],
        "chosen": chosen,
    }


def _loss_report(losses: list[float]) -> dict[str, float] | None:
    return {"first_epoch": losses[0], "last_epoch": losses[-1]} if losses else None
