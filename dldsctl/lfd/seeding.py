"""Demo-seeded policies: the global dLDS units start from Algorithm 1's fit of the demos, the
actor from behaviour cloning.

The demos are segmented as the policy segments an episode (Eq. 15: unit j covers steps
j·T/n … (j+1)·T/n), and unit j is fitted to segment j of every demo by the rollout loss
(``maths/unit_fit.py``), the loss of the open-loop motions a policy executes.
"""

from __future__ import annotations

from typing import Any

import torch

from dldsctl.errors import UsageError
from dldsctl.lfd.demos import DemoSet
from dldsctl.maths import lds
from dldsctl.maths.unit_fit import UnitFit, fit_pieces
from dldsctl.training.cloning import CloningData, clone, scaling
from dldsctl.training.policies.base import KStepPolicy
from dldsctl.training.sampler import RunningNorm


def fit_demo_units(demos: DemoSet, units: int) -> list[UnitFit]:
    """Unit j fitted to rows j·T/n … (j+1)·T/n of every demo's hand path (Eq. 15)."""
    hand = demos.hand
    segments = lds.equal_segments(hand.shape[1], units)
    pieces = [[path[a : b + 1] for path in hand] for a, b in segments]
    return fit_pieces(pieces, segments, loss="rollout")


def seed_units(policy: KStepPolicy, demos: DemoSet) -> list[UnitFit] | None:
    """Set a policy's global units (Q_j, Λ_j of Eq. 16-17) to the fit of the demos; None for a
    policy without global units (PPO, NDP, O-LDS).

    The fit is per env step (y_{t+1} = y_t + R (y_t − g)); a policy of Euler step dt moves the
    hand by dt · R (y − g) a step (Eq. 18-19), so its units get the fit's R / dt: the same Q,
    the eigenvalues divided by dt. UsageError when a fitted eigenvalue / dt leaves (−1, 0).
    """
    eigen = getattr(policy, "eigen", None)
    if eigen is None:
        return None
    fits = fit_demo_units(demos, policy.units)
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
    cfg: dict[str, Any],
) -> dict[str, Any]:
    """Everything a demo-seeded run does before PPO: the units from the fit, the normaliser
    from the demo states (as recorded), the actor by behaviour cloning on shifted copies of
    them (``bc_shift``), the noise at ``demo_log_std``.
    Returns what it did, for the run's demos.json."""
    fits = seed_units(policy, demos)
    if norm is not None:
        norm.update(data.obs)
    losses = clone(policy, data, scaling(norm), cfg["bc_epochs"], cfg["bc_shift"], cfg["seed"])
    with torch.no_grad():
        policy.log_std.fill_(cfg["demo_log_std"])
        if policy.shared_log_std is not None:
            policy.shared_log_std.fill_(cfg["demo_log_std"])
    report: dict[str, Any] = {
        "episodes": demos.episodes,
        "expert_success_steps": demos.success_steps(),
        "cloning_loss": {"first_epoch": losses[0], "last_epoch": losses[-1]} if losses else None,
    }
    if fits is not None:
        report["units"] = [
            {"rows": [f.start, f.end], "one_step_mse": f.one_step_mse, "rollout_mse": f.rollout_mse}
            for f in fits
        ]
    return report
