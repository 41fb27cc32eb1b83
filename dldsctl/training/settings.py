"""Typed settings of one run, read once from its config, grouped by what they govern; each
field is the one declaration of its config key (``training/keys.py``), with the paper's
Appendix C values as defaults. The checks that span keys are ``storage/config.py``'s."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from dldsctl.env.metaworld import fixed_goal
from dldsctl.lfd.demos import DEMO_GOAL_CHOICES, DIGEST_LENGTH
from dldsctl.training.algos import OPTION_KEYS, get_algorithm, option_value
from dldsctl.training.keys import Key, always, declared_keys, key, settings_of, without_demos

#: Limits that keep a run within what one machine trains (memory and time of an iteration).
MAX_LAYERS, MAX_WIDTH, MAX_BATCH = 8, 4096, 1_000_000
#: Metaworld refuses to step past 500 steps per episode.
MAX_EPISODE_LENGTH = 500


def _widths_problem(widths: list[int]) -> str | None:
    if not widths or any(width < 1 for width in widths):
        return f"must be one or more positive widths, got {widths}"
    if len(widths) > MAX_LAYERS or max(widths) > MAX_WIDTH:
        return (
            f"{widths}: at most {MAX_LAYERS} layers of at most {MAX_WIDTH} units (a policy this "
            "machine can train)"
        )
    return None


def _digest_problem(digest: str) -> str | None:
    if digest and not (
        len(digest) == DIGEST_LENGTH and all(c in "0123456789abcdef" for c in digest)
    ):
        return f"must be a {DIGEST_LENGTH}-digit hex digest, got '{digest}'"
    return None


def _unit_uncounted(cfg: Mapping[str, Any]) -> bool:
    """minibatch_unit changes nothing where minibatch_size is off or a decision is one action."""
    return not cfg.get("minibatch_size") or option_value(cfg, "rollout") == 1


class Goals(StrEnum):
    """The goal protocol (config key ``goals``): a goal variation drawn at every reset, or one
    fixed for the whole run (Metaworld v2's single-task protocol)."""

    VARIATIONS = "variations"
    FIXED = "fixed"


@dataclass(frozen=True)
class SamplingSettings:
    """What an iteration collects and how a run is evaluated."""

    batch_size: int = key(
        5000,
        "env steps per PPO iteration (rounded up to whole episodes of every env)",
        at_least=1,
        at_most=MAX_BATCH,
    )
    num_envs: int = key(10, "Metaworld envs stepped together", at_least=1)
    episode_length: int = key(
        100, "env steps per episode (at most 500)", at_least=1, at_most=MAX_EPISODE_LENGTH
    )
    eval_every: int = key(5, "iterations between deterministic evaluations (0: none)", at_least=0)
    eval_episodes: int = key(10, "episodes of each deterministic evaluation", at_least=0)
    keep_checkpoints: int = key(
        0,
        "keep every N-th iteration's checkpoint in checkpoints/ (0: the last only)",
        at_least=0,
        before=0,
        inert=always,
    )
    video_every: int = key(
        0,
        "an MP4 of one deterministic episode every N iterations in videos/ (0: none; PyAV)",
        at_least=0,
        before=0,
        inert=always,
    )
    goals: Goals = key(
        Goals.VARIATIONS.value,
        "variations: a goal variation drawn at every reset; fixed: one for the whole run",
        choices=tuple(Goals),
        before=Goals.VARIATIONS.value,
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "goals", Goals(self.goals))


@dataclass(frozen=True)
class PPOSettings:
    """PPO's constants (Algorithm 2 with the clipped surrogate)."""

    learning_rate: float = key(3e-4, "Adam learning rate of the networks", above=0)
    lds_learning_rate: float = key(
        1e-3, "Adam learning rate of the global LDS units (Q, Λ)", above=0
    )
    gamma: float = key(0.99, "discount per env step", above=0, at_most=1)
    gae_lambda: float = key(0.95, "GAE trace decay per env step", at_least=0, at_most=1)
    clip: float = key(0.1, "ε of PPO's clipped surrogate", above=0)
    epochs: int = key(10, "passes over each iteration's batch", at_least=1)
    minibatches: int = key(32, "minibatches per epoch (when minibatch_size is 0)", at_least=1)
    # garage's reading of Appendix C's "PPO Mini-Batches 32" (docs/ppo-fidelity.md)
    minibatch_size: int = key(
        0,
        "samples per minibatch, replacing minibatches when > 0 (0: off)",
        at_least=0,
        before=0,
    )
    minibatch_unit: str = key(
        "env-steps",
        "what minibatch_size counts: env-steps (applied actions) or decisions",
        choices=("env-steps", "decisions"),
        before="decisions",
        inert=_unit_uncounted,
    )
    max_grad_norm: float = key(0.5, "gradient-norm clip", above=0)
    grad_clip: str = key(
        "global",
        "global: one clip over actor and critic; per-network: the critic's apart",
        choices=("global", "per-network"),
        before="global",
    )
    entropy_coef: float = key(0.0, "weight of the entropy bonus", at_least=0)
    value_coef: float = key(0.5, "weight of the value loss", at_least=0)
    credit: str = key(
        "step",
        "step: a PPO term per applied action; decision: one per decision (Alg. 2)",
        choices=("decision", "step"),
        before="decision",
    )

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

    @staticmethod
    def of(cfg: Mapping[str, Any]) -> PPOSettings:
        return settings_of(PPOSettings, cfg)


@dataclass(frozen=True)
class NetworkSettings:
    """The actor's and critic's networks and the observations they see."""

    normalize_obs: bool = key(
        True, "running mean/variance normalisation of observations (clipped to ±10)"
    )
    hidden_sizes: list[int] = key(
        [64, 64], "hidden widths of the actor and critic MLPs", check=_widths_problem
    )
    init_log_std: float = key(
        0.0,
        "initial log of each action number's std (per-step and shared, init_noise)",
        at_least=-20,
        at_most=5,
    )


@dataclass(frozen=True)
class ExecutionSettings:
    """How a run is computed."""

    compile: bool = key(
        False,
        "the PPO minibatch step as one torch.compile graph (needs a C++ toolchain)",
        before=False,
    )
    env: str = key(
        "fast",
        "fast: the env step of dldsctl/env/fast.py (stock's numbers, faster); stock",
        choices=("fast", "stock"),
        before="stock",
        inert=always,
    )


def demo_key(default: Any, meaning: str, *, before: Any, **declared: Any) -> Any:
    """A key that acts only in a demo-seeded run, with the value runs before it read as."""
    return key(default, meaning, before=before, inert=without_demos, **declared)


@dataclass(frozen=True)
class DemoSettings:
    """Learning from demonstration (docs/method.md, "Demo-seeded training")."""

    demos: int = key(
        0,
        "expert demos that seed the run (units fitted, BC, demo term); 0: none",
        at_least=0,
        before=0,
    )
    demo_file: str = demo_key(
        "",
        "digest of the `run --demos FILE` demos (the run keeps them as demos.npz)",
        before="",
        check=_digest_problem,
    )
    demo_goals: str = demo_key(
        "spread",
        "spread: recorded demos cover the goal variations; random: drawn (with demos)",
        before="random",
        choices=DEMO_GOAL_CHOICES,
    )
    bc_epochs: int = demo_key(
        400,
        "behaviour-cloning epochs over the demos before PPO (with demos)",
        before=50,
        at_least=0,
    )
    bc_shift: float = demo_key(
        0.05,
        "metres: cloning moves each demo sample's positions by up to this in x, y",
        before=0.0,
        at_least=0,
    )
    bc_candidates: int = demo_key(
        4,
        "policies cloned; the best in its selection episodes goes on (with demos)",
        before=1,
        at_least=1,
    )
    selection_episodes: int = demo_key(
        10,
        "episodes each cloned policy is scored on (with demos)",
        before=10,
        at_least=1,
    )
    selection_noise: bool = demo_key(
        False,
        "whether those episodes sample actions, as training does; else the mean",
        before=False,
    )
    demo_log_std: float = demo_key(
        -5.0,
        "log-std of the noise a demo-seeded policy starts with (with demos)",
        before=-3.5,
    )
    demo_lr_scale: float = demo_key(
        0.01,
        "factor on the actor's learning rates, net and units (with demos)",
        before=0.1,
        above=0,
    )
    demo_critic_lr_scale: float = demo_key(
        0.1,
        "factor on the critic's learning rate (with demos)",
        before=0.1,
        above=0,
    )
    critic_warmup: int = demo_key(
        2,
        "first iterations in which only the critic learns (with demos)",
        before=2,
        at_least=0,
    )
    demo_coef: float = demo_key(
        1.0,
        "weight of the demo term in the actor loss at the first PPO update",
        before=1.0,
        at_least=0,
    )
    demo_decay: float = demo_key(
        0.9,
        "factor of the demo term's weight per iteration (DAPG-style)",
        before=0.9,
        at_least=0,
        at_most=1,
    )
    demo_shift: float = demo_key(
        0.0,
        "metres: the demo term moves each sample's positions by up to this in x, y",
        before=0.0,
        at_least=0,
    )
    demo_anchor: float = demo_key(
        0.0,
        "weight of the pull of the actor's means to the policy PPO started from",
        before=0.0,
        at_least=0,
    )
    demo_target_kl: float = demo_key(
        0.01,
        "with demos: an update stops at a minibatch KL above 1.5 × this (0: off)",
        before=0.01,
        at_least=0,
    )
    demo_kl_stop: str = demo_key(
        "update",
        "what that stop ends: update (all of it) or actor (the critic goes on)",
        before="update",
        choices=("update", "actor"),
    )


#: The settings groups, in the order of a config's keys.
GROUPS = (SamplingSettings, PPOSettings, NetworkSettings, ExecutionSettings, DemoSettings)
#: Every key all algorithms take, declared by the groups' fields.
BASE_KEYS: dict[str, Key] = declared_keys(*GROUPS)


@dataclass(frozen=True)
class PolicyOptions:
    """The algorithm and its policy options (``training/algos.py:OPTION_KEYS``), typed; an
    option the algorithm does not take holds its declaration's ``off`` (k = 1 for ``ppo``).
    ``extra``: a plugin's own options by name."""

    algo: str
    rollout: int
    exploration: str
    init_noise: str
    units: int | None
    residual: bool | None
    dt: float | None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @staticmethod
    def of(cfg: Mapping[str, Any]) -> PolicyOptions:
        taken = get_algorithm(cfg["algo"]).options
        built_in = {name: option_value(cfg, name, taken) for name in OPTION_KEYS}
        extra = {name: cfg[name] for name in taken if name not in OPTION_KEYS}
        return PolicyOptions(cfg["algo"], **built_in, extra=extra)


@dataclass(frozen=True)
class RunSettings:
    """Every setting of one run, typed: its task, seed and budget, the base settings by group
    and its policy options. Read once from a config (``of``) where one enters, at the command
    line, experiments.yaml, ``run --from`` or a stored config.yaml; everything below takes
    this."""

    task: str
    seed: int
    total_steps: int
    sampling: SamplingSettings
    ppo: PPOSettings
    network: NetworkSettings
    execution: ExecutionSettings
    demos: DemoSettings
    policy: PolicyOptions

    @staticmethod
    def of(cfg: Mapping[str, Any]) -> RunSettings:
        return RunSettings(
            cfg["task"],
            cfg["seed"],
            cfg["total_steps"],
            *(settings_of(group, cfg) for group in GROUPS),
            PolicyOptions.of(cfg),
        )

    @property
    def goal(self) -> int | None:
        """The run's one goal variation under ``goals: fixed``; None: one drawn at every reset."""
        return fixed_goal(self.seed) if self.sampling.goals is Goals.FIXED else None

    @property
    def schedule(self) -> Schedule:
        return Schedule.of(self)


@dataclass
class Schedule:
    """How a budget of env steps splits into iterations of whole episodes, and which of them
    are evaluated."""

    rounds: int  # episodes per env per iteration
    steps_per_iteration: int
    iterations: int
    eval_every: int = 0
    eval_episodes: int = 0

    @staticmethod
    def of(run: RunSettings) -> Schedule:
        sampling = run.sampling
        per_round = sampling.num_envs * sampling.episode_length
        rounds = max(1, math.ceil(sampling.batch_size / per_round))
        steps = rounds * per_round
        iterations = max(1, math.ceil(run.total_steps / steps))
        return Schedule(rounds, steps, iterations, sampling.eval_every, sampling.eval_episodes)

    def evaluates_at(self, iteration: int) -> bool:
        """Whether ``iteration`` is evaluated: every ``eval_every`` iterations and at the last."""
        every, last = self.eval_every, iteration == self.iterations
        return bool(self.eval_episodes and every and (iteration % every == 0 or last))
