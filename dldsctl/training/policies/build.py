"""The policy of a run's settings, seeded: what training, demo seeding and a stored run build.
Here a run's typed options and network become the ``PolicySettings`` a family is built from."""

from __future__ import annotations

import torch

from dldsctl.env.metaworld import OBS_DIM
from dldsctl.training.algos import get_algorithm
from dldsctl.training.policies.base import KStepPolicy, PolicySettings, PolicyShape
from dldsctl.training.settings import RunSettings


def policy_settings(run: RunSettings, obs_dim: int = OBS_DIM) -> PolicySettings:
    """The settings of a run's policy: its options (an option its algorithm does not take
    holds its declaration's ``off``: k = 1, independent noise, None for the rest) and the
    network's shape."""
    options, network = run.policy, run.network
    shape = PolicyShape(
        obs_dim,
        options.rollout,
        network.hidden_sizes,
        network.init_log_std,
        options.exploration == "coherent",
        options.init_noise == "split",
    )
    return PolicySettings(
        shape,
        run.sampling.episode_length,
        options.units,
        options.residual,
        options.dt,
        extra=options.extra,
    )


def build_policy(run: RunSettings) -> KStepPolicy:
    """The initial policy of a run's algorithm, its parameters drawn from the run seed."""
    torch.manual_seed(run.seed)
    return get_algorithm(run.policy.algo).build(policy_settings(run))
