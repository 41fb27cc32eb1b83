"""The policy of a run's config, seeded: what training, demo seeding and a stored run build.
Here a config's policy keys are read, once, into the typed ``PolicySettings`` a family is
built from."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from dldsctl.env.metaworld import OBS_DIM
from dldsctl.training.algos import OPTION_KEYS, get_algorithm, option_value
from dldsctl.training.policies.base import KStepPolicy, PolicySettings, PolicyShape
from dldsctl.training.settings import RunSettings


def policy_settings(cfg: Mapping[str, Any], obs_dim: int = OBS_DIM) -> PolicySettings:
    """The settings of ``cfg``'s policy: an option its algorithm does not take reads as its
    declaration's ``off`` (k = 1, independent noise; None for the rest)."""
    taken = get_algorithm(cfg["algo"]).options
    run = RunSettings.of(cfg)
    network = run.network
    shape = PolicyShape(
        obs_dim,
        option_value(cfg, "rollout", taken),
        network.hidden_sizes,
        network.init_log_std,
        option_value(cfg, "exploration", taken) == "coherent",
        option_value(cfg, "init_noise", taken) == "split",
    )
    lds = {name: option_value(cfg, name, taken) for name in ("units", "residual", "dt")}
    extra = {name: cfg[name] for name in taken if name not in OPTION_KEYS}
    return PolicySettings(shape, run.sampling.episode_length, **lds, extra=extra)


def build_policy(cfg: Mapping[str, Any]) -> KStepPolicy:
    """The initial policy of ``cfg``'s algorithm, its parameters drawn from the run seed."""
    torch.manual_seed(cfg["seed"])
    return get_algorithm(cfg["algo"]).build(policy_settings(cfg))
