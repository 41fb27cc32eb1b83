"""The algorithm registry: name → policy factory and the policy options it accepts.

Adding an algorithm is one entry here plus its policy module under ``dldsctl/policies``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from dldsctl.errors import UsageError, closest
from dldsctl.training.policies.base import KStepPolicy

#: Every policy option any algorithm accepts (for "does not apply to …" messages).
POLICY_OPTION_KEYS = ("rollout", "units", "residual", "dt", "exploration")

#: Noise of a k-step decision's actions (policy option ``exploration``, k-step algorithms):
#: "independent" per action number (a diagonal Gaussian, as the paper states), or "coherent",
#: one offset per action number shared by the decision's k steps on top of per-step noise.
EXPLORATION_CHOICES = ("independent", "coherent")


@dataclass(frozen=True)
class Algorithm:
    name: str
    summary: str
    build: Callable[[dict[str, Any], int], KStepPolicy]
    options: dict[str, Any] = field(default_factory=dict)


def _gaussian(cfg: dict[str, Any], obs_dim: int) -> KStepPolicy:
    from dldsctl.training.policies.gaussian import GaussianMLPPolicy

    return GaussianMLPPolicy(
        obs_dim,
        cfg.get("rollout", 1),
        cfg["hidden_sizes"],
        cfg["init_log_std"],
        coherent=_coherent(cfg),
    )


def _coherent(cfg: dict[str, Any]) -> bool:
    return cfg.get("exploration", "independent") == "coherent"


def _dlds(cfg: dict[str, Any], obs_dim: int, per_decision: bool = False) -> KStepPolicy:
    from dldsctl.training.policies.dlds import DLDSPolicy

    return DLDSPolicy(
        obs_dim,
        cfg["rollout"],
        cfg["hidden_sizes"],
        cfg["init_log_std"],
        units=cfg["units"],
        residual=cfg["residual"],
        dt=cfg["dt"],
        episode_length=cfg["episode_length"],
        per_decision_lds=per_decision,
        coherent=_coherent(cfg),
    )


def _olds(cfg: dict[str, Any], obs_dim: int) -> KStepPolicy:
    return _dlds(cfg, obs_dim, per_decision=True)


def _ndp(cfg: dict[str, Any], obs_dim: int) -> KStepPolicy:
    from dldsctl.training.policies.ndp import NDPPolicy

    return NDPPolicy(
        obs_dim,
        cfg["rollout"],
        cfg["hidden_sizes"],
        cfg["init_log_std"],
        residual=cfg["residual"],
        coherent=_coherent(cfg),
    )


#: Options of every k-step algorithm (k > 1 by default).
K_STEP_OPTIONS = {"rollout": 5, "exploration": "coherent"}
LDS_OPTIONS = {**K_STEP_OPTIONS, "units": 3, "residual": True, "dt": 1.0}

REGISTRY: dict[str, Algorithm] = {
    a.name: a
    for a in [
        Algorithm("ppo", "PPO with a diagonal Gaussian MLP over the 4-d action (k = 1)", _gaussian),
        Algorithm(
            "ppo-multi",
            "multi-action PPO: one decision outputs k × 4 actions (§5)",
            _gaussian,
            K_STEP_OPTIONS,
        ),
        Algorithm(
            "dlds",
            "deep sequenced dLDS policy: n global units, goals + residual (§4)",
            _dlds,
            LDS_OPTIONS,
        ),
        Algorithm(
            "dlds-nores",
            "dLDS without the residual (ablation §5.2.3)",
            _dlds,
            {**LDS_OPTIONS, "residual": False},
        ),
        Algorithm(
            "olds",
            "O-LDS: the network outputs Q and Λ at every decision (§5.2.1)",
            _olds,
            LDS_OPTIONS,
        ),
        Algorithm(
            "ndp",
            "Neural Dynamic Policy: a DMP per decision (Bahl et al. 2020)",
            _ndp,
            {**K_STEP_OPTIONS, "residual": False},
        ),
        Algorithm(
            "ndp-res",
            "NDP with a learned per-step residual (§5)",
            _ndp,
            {**K_STEP_OPTIONS, "residual": True},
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
    if "exploration" in cfg and cfg["exploration"] not in EXPLORATION_CHOICES:
        raise UsageError(
            f"exploration must be one of {', '.join(EXPLORATION_CHOICES)}, got {cfg['exploration']}"
        )
