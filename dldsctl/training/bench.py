"""Throughput in one process: random-action env-steps/s of the stock and the fast env step,
of MuJoCo's physics alone, and training env-steps/s.

The performance contract of docs/performance.md: training against the stock random-action rate
of the same env batch, and where the training time goes (env, inference, update).
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import mujoco
import numpy as np
import torch

from dldsctl.env.metaworld import ACTION_DIM, EnvBatch
from dldsctl.training.settings import RunSettings
from dldsctl.training.trainer import Trainer


@dataclass
class EnvRates:
    """Random-action env-steps/s of one env batch: stock, fast, and the physics alone."""

    stock: float
    fast: float
    physics: float


@dataclass
class BenchResult:
    num_envs: int
    raw_steps_per_s: float  # the stock random-action rate: the anchor of every ratio
    train_steps_per_s: float
    env_s: float
    inference_s: float
    update_s: float
    other_s: float
    later_steps_per_s: float | None  # training env-steps/s after the first iteration (which
    # holds the one-off compile when ``compile`` is on)
    physics_steps_per_s: float | None = None  # MuJoCo's physics alone on the same batch: the
    # limit that training approaches (``physics_ratio``)

    @property
    def ratio(self) -> float:
        return self.train_steps_per_s / self.raw_steps_per_s

    @property
    def physics_ratio(self) -> float | None:
        """Training env-steps/s over the physics-only rate (1 would be training at the
        simulator's own speed), overall and, where there is one, after the first iteration."""
        if self.physics_steps_per_s is None:
            return None
        return self.train_steps_per_s / self.physics_steps_per_s

    @property
    def later_physics_ratio(self) -> float | None:
        if self.physics_steps_per_s is None or self.later_steps_per_s is None:
            return None
        return self.later_steps_per_s / self.physics_steps_per_s

    @property
    def shares(self) -> tuple[float, float, float, float]:
        """The fractions of the training time in the env, inference, the update and the rest."""
        total = self.env_s + self.inference_s + self.update_s + self.other_s
        return (
            self.env_s / total,
            self.inference_s / total,
            self.update_s / total,
            self.other_s / total,
        )

    @property
    def later_ratio(self) -> float | None:
        """The ratio without the first iteration (warm-up: compile, first allocations)."""
        if self.later_steps_per_s is None:
            return None
        return self.later_steps_per_s / self.raw_steps_per_s


def _random_episodes(
    envs: EnvBatch, seed: int, steps: int, episode_length: int, physics_only: bool
) -> float:
    """Seconds for ``steps`` env steps of uniform random actions in whole episodes; with
    ``physics_only`` only MuJoCo's calls of each step are timed (``mj_step`` over the frame
    skip, ``mj_rnePostConstraint``, ``mj_forward``), on the same motion: the hand's mocap and
    the gripper are set from the action as a step sets them, untimed."""
    rng = np.random.default_rng(seed)
    done, episode, elapsed = 0, 0, 0.0
    while done < steps:
        envs.reset(episode)
        start = time.perf_counter()
        for _ in range(episode_length):
            actions = rng.uniform(-1, 1, (envs.num_envs, ACTION_DIM))
            if not physics_only:
                envs.step(actions)
                continue
            for env, action in zip(envs.envs, actions, strict=True):
                env.set_xyz_action(action[:3])
                env.data.ctrl[:] = [action[-1], -action[-1]]
                physics = time.perf_counter()
                mujoco.mj_step(env.model, env.data, nstep=env.frame_skip)
                mujoco.mj_rnePostConstraint(env.model, env.data)
                mujoco.mj_forward(env.model, env.data)
                elapsed += time.perf_counter() - physics
        if not physics_only:
            elapsed += time.perf_counter() - start
        done += envs.num_envs * episode_length
        episode += 1
    return elapsed


def env_rates(task: str, num_envs: int, seed: int, steps: int, episode_length: int) -> EnvRates:
    """The random-action rates of one batch, measured in turns (stock, fast, physics, twice,
    each half the steps) so that a noisy neighbour slows all three alike."""
    batches = {name: EnvBatch(task, num_envs, seed, env=name) for name in ("stock", "fast")}
    seconds = {"stock": 0.0, "fast": 0.0, "physics": 0.0}
    half = max(num_envs * episode_length, steps // 2)
    for _ in range(2):
        for name in seconds:
            envs = batches["fast" if name == "physics" else name]
            seconds[name] += _random_episodes(envs, seed, half, episode_length, name == "physics")
    for envs in batches.values():
        envs.close()
    done = 2 * num_envs * episode_length * -(-half // (num_envs * episode_length))
    return EnvRates(**{name: done / s for name, s in seconds.items()})


def bench(
    run: RunSettings, steps: int, stock_rate: float, physics_rate: float | None = None
) -> BenchResult:
    """Measure the training throughput of a run's settings (evaluation off) over ``steps``
    steps, overall and after the first iteration, against the stock random-action rate
    ``stock_rate`` and the physics-only rate ``physics_rate``."""
    torch.set_num_threads(1)
    sampling = dataclasses.replace(run.sampling, eval_every=0)
    run = dataclasses.replace(run, total_steps=steps, sampling=sampling)
    sched = run.schedule
    raw = stock_rate
    trainer = Trainer(run)
    env_s = inf_s = upd_s = 0.0
    start = time.perf_counter()
    first = start
    for i in range(sched.iterations):
        row = trainer.iteration()
        if i == 0:
            first = time.perf_counter()
        env_s += row["env_time_s"]
        inf_s += row["inference_time_s"]
        upd_s += row["update_time_s"]
    total = time.perf_counter() - start
    trainer.close()
    done = sched.steps_per_iteration * sched.iterations
    later = done - sched.steps_per_iteration
    return BenchResult(
        num_envs=sampling.num_envs,
        raw_steps_per_s=raw,
        train_steps_per_s=done / total,
        env_s=env_s,
        inference_s=inf_s,
        update_s=upd_s,
        other_s=total - env_s - inf_s - upd_s,
        later_steps_per_s=later / (start + total - first) if later else None,
        physics_steps_per_s=physics_rate,
    )


@dataclass
class TaskBench:
    """Every repeat's measurements on one task: the random-action rates and, per algorithm,
    the training results; the medians are what the tables show."""

    task: str
    rates: list[EnvRates] = field(default_factory=list)
    training: dict[str, list[BenchResult]] = field(default_factory=dict)

    def env_row(self) -> tuple[float, float, float, float, float]:
        """Medians of stock, fast and physics-only steps/s, fast / stock and fast time /
        physics time (each ratio the median of the repeats' ratios)."""
        return (
            _median(r.stock for r in self.rates),
            _median(r.fast for r in self.rates),
            _median(r.physics for r in self.rates),
            _median(r.fast / r.stock for r in self.rates),
            _median(r.physics / r.fast for r in self.rates),
        )

    def training_row(self, algo: str) -> TrainingRow:
        """The medians over the repeats of one algorithm's training measurements."""
        results = self.training[algo]
        shares = [r.shares for r in results]
        return TrainingRow(
            _median(r.train_steps_per_s for r in results),
            _median(r.ratio for r in results),
            _median_or_none(r.later_ratio for r in results),
            _median_or_none(r.physics_ratio for r in results),
            _median_or_none(r.later_physics_ratio for r in results),
            tuple(_median(s[i] for s in shares) for i in range(4)),
        )


@dataclass(frozen=True)
class TrainingRow:
    """Medians of training steps/s, train / stock (overall and after the first iteration),
    train / physics (the same two) and the shares of env, inference, update and the rest."""

    steps_per_s: float
    stock_ratio: float
    later_stock_ratio: float | None
    physics_ratio: float | None
    later_physics_ratio: float | None
    shares: tuple[float, ...]


def _median(values: Iterable[float]) -> float:
    return float(statistics.median(list(values)))


def _median_or_none(values: Iterable[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return _median(known) if known else None


def measure_tasks(
    plans: dict[str, list[RunSettings]],
    steps: int,
    repeat: int,
    step_done: Callable[[str], None] = lambda _: None,
) -> dict[str, TaskBench]:
    """Every task of ``plans`` (task → one run's settings per algorithm) measured once a round,
    ``repeat`` rounds in turns: its random-action rates, then each algorithm's training.
    ``step_done`` hears what is measured next ("reach-v3: training ppo") before each of the
    ``repeat · len(plans) · (1 + algorithms)`` measurements."""
    found = {task: TaskBench(task) for task in plans}
    for _ in range(repeat):
        for task, runs in plans.items():
            sampling = runs[0].sampling
            step_done(f"{task}: random actions")
            rates = env_rates(task, sampling.num_envs, 0, steps, sampling.episode_length)
            found[task].rates.append(rates)
            for run in runs:
                algo = run.policy.algo
                step_done(f"{task}: training {algo}")
                found[task].training.setdefault(algo, []).append(
                    bench(run, steps, rates.stock, rates.physics)
                )
    return found
