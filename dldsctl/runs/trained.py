"""A stored run's trained policy: loaded from its checkpoint (tensors only), and evaluated
deterministically on goal variations it never saw."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from dldsctl.env.metaworld import OBS_DIM, EnvBatch
from dldsctl.runs import checkpoint
from dldsctl.runs.config import check_config, with_added_keys
from dldsctl.runs.store import require_checkpoint
from dldsctl.training.policies.base import KStepPolicy
from dldsctl.training.sampler import RunningNorm, scored_episodes
from dldsctl.training.trainer import build_policy

#: Env stream of ``evaluate`` (training uses 0, the periodic evaluation 1, ``render`` 2).
EVALUATE_STREAM = 3


def load_trained(run_dir: Path) -> tuple[dict[str, Any], KStepPolicy, RunningNorm | None]:
    """The config, policy and observation normaliser of a run's latest checkpoint."""
    path = require_checkpoint(run_dir)
    state = checkpoint.load(run_dir)
    assert state is not None  # the file exists
    cfg = check_config(with_added_keys(state["config"]), f"{path}: its config: ")
    torch.set_num_threads(1)
    policy = build_policy(cfg)
    norm = RunningNorm(OBS_DIM) if state["norm"] is not None else None
    try:
        policy.load_state_dict(state["policy"])
        if norm is not None:
            norm.load_state_dict(state["norm"])
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise checkpoint.CheckpointError(f"{path}: does not fit its own config ({first})") from None
    return cfg, policy, norm


@dataclass
class Evaluation:
    episodes: int
    success_rate: float
    mean_return: float


def evaluate_run(run_dir: Path, episodes: int, seed: int, num_envs: int = 10) -> Evaluation:
    """``episodes`` deterministic (mean-action) episodes of the run's checkpoint."""
    cfg, policy, norm = load_trained(run_dir)
    envs = EnvBatch(
        cfg["task"], min(episodes, num_envs), seed, stream=EVALUATE_STREAM, env=cfg["env"]
    )
    success, mean_return = scored_episodes(
        envs, policy, norm, episodes, cfg["episode_length"], cfg["gamma"]
    )
    envs.close()
    return Evaluation(episodes, success, mean_return)
