"""A stored run's trained policy: loaded from its checkpoint (tensors only), and evaluated
deterministically on goal variations it never saw."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dldsctl.env.metaworld import OBS_DIM, VARIATIONS, EnvBatch, Stream, fixed_goal
from dldsctl.storage import checkpoint
from dldsctl.storage.config import check_config, with_added_keys
from dldsctl.storage.config_file import read_config
from dldsctl.storage.kept_checkpoints import chosen_path
from dldsctl.storage.run_directory import RunDirectory
from dldsctl.storage.store import damage, require_checkpoint
from dldsctl.training.policies.base import KStepPolicy
from dldsctl.training.policies.build import build_policy
from dldsctl.training.sampler import RunningNorm, deterministic_round, scored_episodes
from dldsctl.training.settings import RunSettings


def load_trained(
    run_dir: Path, iteration: str | None = None
) -> tuple[dict[str, Any], KStepPolicy, RunningNorm | None]:
    """The config, policy and observation normaliser of a run's latest checkpoint, or of the
    one kept at ``iteration`` (a number, or "best": ``kept_checkpoints.chosen_path``).

    Refused in one line, as resume refuses them: a finished run whose files disagree with its
    ``done`` (a checkpoint copied in from another run, an edited config), a checkpoint of
    another run than config.yaml's, non-finite weights, a damaged or crafted file, a kept
    checkpoint that holds another iteration than its name."""
    require_checkpoint(run_dir)
    path, number = chosen_path(run_dir, iteration)
    directory = RunDirectory(run_dir)
    stored = read_config(run_dir) if directory.config.exists() else None
    state = checkpoint.load(run_dir, stored, path)  # what is wrong with the file, first
    if state is None:
        raise checkpoint.CheckpointError(f"{path}: missing")
    if directory.done.exists():
        damaged = damage(run_dir)
        if damaged:
            raise checkpoint.CheckpointError(damaged)
    if number is not None and state["iteration"] != number:
        raise checkpoint.CheckpointError(
            f"{path}: holds iteration {state['iteration']}, not {number}; damaged"
        )
    cfg = check_config(with_added_keys(state["config"]), f"{path}: its config: ")
    torch.set_num_threads(1)
    policy = build_policy(RunSettings.of(cfg))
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


@dataclass
class FixedGoalEvaluation:
    """A ``goals: fixed`` run, deterministically: on its own goal variation, and on each of
    the other variations of its seed once (how far the policy generalises)."""

    variation: int
    own: Evaluation
    others: Evaluation


#: A trained policy as ``load_trained`` reads it: the run's config, the policy, its normaliser.
Loaded = tuple[dict[str, Any], KStepPolicy, RunningNorm | None]


def evaluate_fixed_goal(loaded: Loaded, num_envs: int = 10) -> FixedGoalEvaluation:
    """The mean-action policy of a fixed-goal run (``load_trained``) on its variation (one
    episode: env and policy are deterministic there) and on the other 49 of its seed's MT1
    variations."""
    cfg, policy, norm = loaded
    run = RunSettings.of(cfg)
    goal = fixed_goal(run.seed)
    env = run.execution.env
    own_envs = EnvBatch(run.task, 1, run.seed, stream=Stream.EVALUATE, env=env)
    others = [v for v in range(VARIATIONS) if v != goal]
    envs = EnvBatch(run.task, num_envs, run.seed, stream=Stream.EVALUATE, env=env)
    try:
        own = Evaluation(1, *variation_scores(own_envs, policy, norm, run, [goal]))
        rest = Evaluation(len(others), *variation_scores(envs, policy, norm, run, others))
    finally:
        own_envs.close()
        envs.close()
    return FixedGoalEvaluation(goal, own, rest)


def variation_scores(
    envs: EnvBatch, policy: KStepPolicy, norm: RunningNorm | None, run: RunSettings, goals
) -> tuple[float, float]:
    """Success rate and mean return of one deterministic episode on each of ``goals``."""
    success, returns = [], []
    for start in range(0, len(goals), envs.num_envs):
        chunk = list(goals[start : start + envs.num_envs])
        padded = chunk + [chunk[-1]] * (envs.num_envs - len(chunk))
        length, gamma = run.sampling.episode_length, run.ppo.gamma
        rnd = deterministic_round(envs, policy, norm, length, gamma, 0, variations=padded)
        success.extend(rnd.success[: len(chunk)])
        returns.extend(rnd.returns[: len(chunk)])
    return float(np.mean(success)), float(np.mean(returns))


def evaluate_run(
    run_dir: Path, episodes: int, seed: int, num_envs: int = 10, iteration: str | None = None
) -> Evaluation:
    """``episodes`` deterministic (mean-action) episodes of the run's checkpoint (or of the one
    kept at ``iteration``)."""
    return evaluate_loaded(load_trained(run_dir, iteration), episodes, seed, num_envs)


def evaluate_loaded(loaded: Loaded, episodes: int, seed: int, num_envs: int = 10) -> Evaluation:
    """``episodes`` deterministic (mean-action) episodes of a policy ``load_trained`` read."""
    cfg, policy, norm = loaded
    run = RunSettings.of(cfg)
    count = min(episodes, num_envs)
    envs = EnvBatch(run.task, count, seed, stream=Stream.EVALUATE, env=run.execution.env)
    success, mean_return = scored_episodes(
        envs, policy, norm, episodes, run.sampling.episode_length, run.ppo.gamma
    )
    envs.close()
    return Evaluation(episodes, success, mean_return)
