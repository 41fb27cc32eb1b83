"""Choosing among cloned policies: the clone whose selection episodes succeed most.

A demo-seeded run clones ``bc_candidates`` policies and keeps the one that succeeds most, by
the mean return on a tie, on ``selection_episodes`` episodes of a stream of its own (neither
training's, evaluation's nor the demos'). The episodes act with the mean action, or, with
``selection_noise``, sample the clone's actions as training does. Every candidate meets the
same goal variations and the same noise draws. Why cloning needs a choice: docs/method.md,
"Demo-seeded training".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from dldsctl.env.metaworld import EnvBatch, Stream
from dldsctl.training.policies.base import KStepPolicy
from dldsctl.training.sampler import RunningNorm, scored_episodes


@dataclass(frozen=True)
class Score:
    """A candidate's success rate and mean return over the selection episodes."""

    success: float
    average_return: float


def score(
    policy: KStepPolicy,
    norm: RunningNorm | None,
    envs: EnvBatch,
    episodes: int,
    episode_length: int,
    noise_seed: int | None = None,
) -> Score:
    """``policy`` acting in ``episodes`` episodes of ``envs`` (always the same ones: episode
    numbers from 0; the return undiscounted): with the mean action, or, given ``noise_seed``,
    sampling its actions from a torch generator seeded with it (the global one untouched)."""
    sampled = noise_seed is not None
    with torch.random.fork_rng(devices=[]):
        if sampled:
            torch.manual_seed(noise_seed)
        return Score(
            *scored_episodes(
                envs, policy, norm, episodes, episode_length, 1.0, deterministic=not sampled
            )
        )


def noise_seed(seed: int) -> int:
    """The seed of the selection episodes' noise draws in a run of ``seed``."""
    return int(np.random.SeedSequence([seed, int(Stream.SELECTION)]).generate_state(1)[0])


def best(scores: Sequence[Score]) -> int:
    """The index of the candidate that succeeds most (higher mean return on a tie; the first
    of equals)."""
    return max(range(len(scores)), key=lambda i: (scores[i].success, scores[i].average_return))


def selection_envs(task: str, seed: int, num_envs: int, episodes: int, env: str) -> EnvBatch:
    """The envs of ``episodes`` selection episodes (``num_envs`` of them, at most one per
    episode)."""
    return EnvBatch(task, min(num_envs, episodes), seed, stream=Stream.SELECTION, env=env)
