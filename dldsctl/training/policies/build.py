"""The policy of a run's config, seeded: what training, demo seeding and a stored run build."""

from __future__ import annotations

from typing import Any

import torch

from dldsctl.env.metaworld import OBS_DIM
from dldsctl.training.algos import get_algorithm
from dldsctl.training.policies.base import KStepPolicy


def build_policy(cfg: dict[str, Any]) -> KStepPolicy:
    """The initial policy of ``cfg``'s algorithm, its parameters drawn from the run seed."""
    torch.manual_seed(cfg["seed"])
    return get_algorithm(cfg["algo"]).build(cfg, OBS_DIM)
