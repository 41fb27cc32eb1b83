"""Typed settings of one run, read once from its config: the iteration schedule and PPO's
constants (paper Appendix C; the defaults and their checks are ``runs/config.py``'s)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


@dataclass
class Schedule:
    """How a budget of env steps splits into iterations of whole episodes."""

    rounds: int  # episodes per env per iteration
    steps_per_iteration: int
    iterations: int

    @staticmethod
    def of(cfg: dict[str, Any]) -> Schedule:
        per_round = cfg["num_envs"] * cfg["episode_length"]
        rounds = max(1, math.ceil(cfg["batch_size"] / per_round))
        steps = rounds * per_round
        return Schedule(rounds, steps, max(1, math.ceil(cfg["total_steps"] / steps)))

    def evaluates_at(self, iteration: int, cfg: dict[str, Any]) -> bool:
        """Whether ``iteration`` is evaluated: every ``eval_every`` iterations and at the last."""
        every, episodes = cfg["eval_every"], cfg["eval_episodes"]
        last = iteration == self.iterations
        return bool(episodes and every and (iteration % every == 0 or last))


@dataclass(frozen=True)
class PPOSettings:
    """PPO's constants (Algorithm 2 with the clipped surrogate; Appendix C values by default)."""

    learning_rate: float  # Adam, the networks
    lds_learning_rate: float  # Adam, the global LDS units (parameter group "lds")
    gamma: float  # discount per env step
    gae_lambda: float  # GAE trace decay per env step
    clip: float  # ε of the clipped surrogate
    epochs: int  # passes over each iteration's batch
    minibatches: int  # minibatches per epoch (when minibatch_size is 0)
    minibatch_size: int  # samples per minibatch; > 0 replaces minibatches
    minibatch_unit: str  # what minibatch_size counts: "env-steps" or "decisions"

    def minibatch_shape(self, size: int, env_steps: int) -> tuple[int, int]:
        """(count, samples) of each epoch's minibatches over a batch of ``size`` decisions that
        applied ``env_steps`` actions; the ``size - count * samples`` left over are dropped from
        that epoch's shuffle.

        With ``minibatch_size`` counted in env steps, a batch of k-step decisions makes as many
        minibatches as a one-step batch of the same env steps (``env_steps // minibatch_size``),
        each of about minibatch_size / k decisions: the same Adam steps over the same number of
        applied actions for every algorithm."""
        per_env_step = size == env_steps
        if self.minibatch_size and self.minibatch_unit == "env-steps" and not per_env_step:
            count = max(1, min(size, env_steps // self.minibatch_size))
            return count, size // count
        samples = self.minibatch_size or max(1, size // self.minibatches)
        samples = min(samples, size)
        return size // samples, samples

    max_grad_norm: float  # gradient-norm clip
    grad_clip: str  # "global": one clip over all parameters; "per-network": critic apart
    entropy_coef: float
    value_coef: float
    credit: str  # "step": a PPO term per applied action; "decision": one per decision
    compile: bool  # the minibatch step as one torch.compile graph

    @staticmethod
    def of(cfg: dict[str, Any]) -> PPOSettings:
        return PPOSettings(**{name: cfg[name] for name in PPOSettings.__dataclass_fields__})
