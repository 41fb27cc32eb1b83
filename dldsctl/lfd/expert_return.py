"""The scripted expert's average discounted return under a goal protocol: the reference that a
run's average discounted return is divided by (the figure metric ``normalised_return``), so
that thresholding it gives the paper's success measure (its Fig. 7 caption: the average
discounted returns "are thresholded to compute the binary success values" of Fig. 2)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from dldsctl.env.metaworld import EnvBatch, Stream, expert_policy
from dldsctl.lfd.demos import expert_episode


@dataclass(frozen=True)
class ExpertReturn:
    """The expert on each of ``variations`` once: its mean discounted return Σ γᵗ r_t and the
    fraction of those episodes it succeeded in at any step."""

    variations: list[int]
    discounted_return: float
    success_rate: float


def expert_return(
    task: str, seed: int, variations: list[int], episode_length: int, gamma: float
) -> ExpertReturn:
    """One expert episode of ``episode_length`` steps on each goal variation of MT1 seed
    ``seed`` in ``variations`` (the expert and the env are deterministic there, so one episode
    a variation is its exact return)."""
    policy = expert_policy(task)
    envs = EnvBatch(task, num_envs=1, seed=seed, stream=Stream.DEMOS)
    returns, successes = [], []
    discounts = gamma ** np.arange(episode_length)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the experts warn about their own clipped gains
            for v in variations:
                _, _, rewards, success = expert_episode(
                    envs, policy, 0, episode_length, stop_at_success=False, variation=[v]
                )
                returns.append(float(discounts @ rewards))
                successes.append(bool(success.any()))
    finally:
        envs.close()
    return ExpertReturn(list(variations), float(np.mean(returns)), float(np.mean(successes)))
