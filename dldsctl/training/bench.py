"""Throughput in one process: raw env-steps/s with random actions vs training env-steps/s.

The performance contract of docs/performance.md: the ratio of the two, with the same
vectorisation, and where the training time goes (env, inference, update).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from dldsctl.env.metaworld import ACTION_DIM, EnvBatch
from dldsctl.training.settings import Schedule
from dldsctl.training.trainer import Trainer


@dataclass
class BenchResult:
    num_envs: int
    raw_steps_per_s: float
    train_steps_per_s: float
    env_s: float
    inference_s: float
    update_s: float
    other_s: float
    later_steps_per_s: float | None  # training env-steps/s after the first iteration (which
    # holds the one-off compile when ``compile`` is on)

    @property
    def ratio(self) -> float:
        return self.train_steps_per_s / self.raw_steps_per_s

    @property
    def later_ratio(self) -> float | None:
        """The ratio without the first iteration (warm-up: compile, first allocations)."""
        if self.later_steps_per_s is None:
            return None
        return self.later_steps_per_s / self.raw_steps_per_s


def raw_throughput(task: str, num_envs: int, seed: int, steps: int, episode_length: int) -> float:
    """Env-steps/s of ``num_envs`` envs stepped together with uniform random actions."""
    envs = EnvBatch(task, num_envs, seed)
    rng = np.random.default_rng(seed)
    done = 0
    start = time.perf_counter()
    episode = 0
    while done < steps:
        envs.reset(episode)
        for _ in range(episode_length):
            envs.step(rng.uniform(-1, 1, (num_envs, ACTION_DIM)))
        done += num_envs * episode_length
        episode += 1
    elapsed = time.perf_counter() - start
    envs.close()
    return done / elapsed


def bench(cfg: dict[str, Any], steps: int) -> BenchResult:
    """Measure raw and training throughput of ``cfg`` (evaluation off) over ``steps`` steps,
    overall and after the first iteration."""
    torch.set_num_threads(1)
    cfg = {**cfg, "eval_every": 0, "total_steps": steps}
    sched = Schedule.of(cfg)
    raw = raw_throughput(
        cfg["task"],
        cfg["num_envs"],
        cfg["seed"],
        sched.steps_per_iteration * sched.iterations,
        cfg["episode_length"],
    )
    trainer = Trainer(cfg)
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
        num_envs=cfg["num_envs"],
        raw_steps_per_s=raw,
        train_steps_per_s=done / total,
        env_s=env_s,
        inference_s=inf_s,
        update_s=upd_s,
        other_s=total - env_s - inf_s - upd_s,
        later_steps_per_s=later / (start + total - first) if later else None,
    )
