"""Choosing among cloned policies: the clone whose deterministic episodes succeed most.

Behaviour cloning from 10 demos is a lottery: two clones of the same demos, trained on
different draws of shifts and minibatches, can succeed in 1.0 and 0.03 of new goal variations
(docs/research-log.md, item 18). A demo-seeded run therefore clones ``bc_candidates``
policies and keeps the one that succeeds most, by the mean return on a tie, on
``selection_episodes`` deterministic episodes of a stream of its own (neither training's,
evaluation's nor the demos'). Every candidate meets the same goal variations.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from dldsctl.env.metaworld import EnvBatch
from dldsctl.training.policies.base import KStepPolicy
from dldsctl.training.sampler import RunningNorm, deterministic_episodes

#: The EnvBatch stream of the selection episodes (training 0, evaluation 1, demos and render 2,
#: ``dldsctl evaluate`` 3).
SELECTION_STREAM = 4


@dataclass(frozen=True)
class Score:
    """A candidate's deterministic success rate and mean return over the selection episodes."""

    success: float
    average_return: float


def score(
    policy: KStepPolicy,
    norm: RunningNorm | None,
    envs: EnvBatch,
    episodes: int,
    episode_length: int,
) -> Score:
    """``policy`` acting deterministically in ``episodes`` episodes of ``envs`` (always the
    same ones: episode numbers from 0; the return undiscounted)."""
    return Score(*deterministic_episodes(envs, policy, norm, episodes, episode_length, 1.0))


def best(scores: Sequence[Score]) -> int:
    """The index of the candidate that succeeds most (higher mean return on a tie; the first
    of equals)."""
    return max(range(len(scores)), key=lambda i: (scores[i].success, scores[i].average_return))


def selection_envs(task: str, seed: int, num_envs: int, episodes: int, env: str) -> EnvBatch:
    """The envs of ``episodes`` selection episodes (``num_envs`` of them, at most one per
    episode)."""
    return EnvBatch(task, min(num_envs, episodes), seed, stream=SELECTION_STREAM, env=env)
