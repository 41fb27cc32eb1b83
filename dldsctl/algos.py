"""The algorithm registry: name → policy factory and the policy options it accepts.

Adding an algorithm is one entry here plus its policy module under ``dldsctl/policies``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from dldsctl.errors import UsageError, closest
from dldsctl.policies.base import KStepPolicy

#: Every policy option any algorithm accepts (for "does not apply to …" messages).
POLICY_OPTION_KEYS = ("rollout", "units", "residual", "dt")


@dataclass(frozen=True)
class Algorithm:
    name: str
    summary: str
    build: Callable[[dict[str, Any], int], KStepPolicy]
    options: dict[str, Any] = field(default_factory=dict)


def _gaussian(cfg: dict[str, Any], obs_dim: int) -> KStepPolicy:
    from dldsctl.policies.gaussian import GaussianMLPPolicy

    return GaussianMLPPolicy(
        obs_dim, cfg.get("rollout", 1), cfg["hidden_sizes"], cfg["init_log_std"]
    )


REGISTRY: dict[str, Algorithm] = {
    a.name: a
    for a in [
        Algorithm("ppo", "PPO with a diagonal Gaussian MLP over the 4-d action (k = 1)", _gaussian),
        Algorithm(
            "ppo-multi",
            "multi-action PPO: one decision outputs k × 4 actions (§5)",
            _gaussian,
            {"rollout": 5},
        ),
    ]
}


def get_algorithm(name: str) -> Algorithm:
    if name not in REGISTRY:
        raise UsageError(f"unknown algorithm '{name}'{closest(name, list(REGISTRY))}")
    return REGISTRY[name]


def validate_options(cfg: dict[str, Any]) -> None:
    """Range checks of the policy options; UsageError naming the key."""
    if "rollout" in cfg and not 1 <= cfg["rollout"] <= cfg["episode_length"]:
        raise UsageError(
            f"rollout must be between 1 and the episode length {cfg['episode_length']}, "
            f"got {cfg['rollout']}"
        )
    if "units" in cfg and cfg["units"] < 1:
        raise UsageError(f"units must be at least 1, got {cfg['units']}")
    if "dt" in cfg and cfg["dt"] <= 0:
        raise UsageError(f"dt must be positive, got {cfg['dt']}")
