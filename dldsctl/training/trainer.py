"""The trainer: one seeded run's state in memory (envs, policy, optimiser, normaliser, RNGs),
advanced by ``iteration()`` (Algorithm 2: collect, update, evaluate) and saved by
``state_dict()``.

Each iteration collects whole episodes (ceil(batch_size / (num_envs · episode_length)) of them
per env), updates the policy and, on its schedule, evaluates deterministically. Goals depend
only on the episode number, so a trainer restored from its state continues exactly as an
uninterrupted one would.
"""

from __future__ import annotations

import copy
import math
import time
from typing import Any

import numpy as np
import torch

from dldsctl.env.metaworld import OBS_DIM, EnvBatch, Stream
from dldsctl.errors import DivergedError
from dldsctl.lfd.demos import DemoSet
from dldsctl.training.cloning import cloning_data, scaling
from dldsctl.training.compiled import CompiledMinibatchStep
from dldsctl.training.policies.base import KStepPolicy
from dldsctl.training.policies.build import build_policy
from dldsctl.training.ppo import (
    Batch,
    DemoTerm,
    LossSettings,
    SeededUpdate,
    make_optimizer,
    ppo_update,
)
from dldsctl.training.sampler import Episode, RunningNorm, collect_round, scored_episodes
from dldsctl.training.seeding import start_from_demos
from dldsctl.training.settings import RunSettings

#: The demo term stops once its weight falls below this fraction of demo_coef.
DEMO_TERM_FLOOR = 1e-3


class Trainer:
    """Holds the state of one run; ``iteration()`` advances it by one PPO iteration.

    ``demos`` (a demo-seeded run, config key ``demos``): a ``fresh`` trainer starts its policy
    from them (``training/seeding.py``; ``demo_report`` says what that did), a restored one needs
    them for the demo term. The observation normaliser of such a run is the demos' and stays
    fixed: the cloned actor was fitted to that scaling (docs/method.md says what a drifting
    one does to a cloned policy).
    """

    def __init__(self, run: RunSettings, demos: DemoSet | None = None, fresh: bool = True) -> None:
        self.run = run
        self.schedule = run.schedule
        self.settings = run.ppo
        self.policy = build_policy(run)
        self.norm = RunningNorm(OBS_DIM) if run.network.normalize_obs else None
        self.cloning = cloning_data(demos, self.policy.rollout) if demos is not None else None
        self.demo_report: dict[str, Any] | None = None
        if demos is not None and fresh:
            self.policy, self.demo_report = start_from_demos(
                self.policy, self.norm, demos, self.cloning, run
            )
        # the policy PPO starts from, frozen: the anchor term pulls the actor's means back to
        # it (``demo_anchor``); a restored trainer gets its parameters from the checkpoint
        self.reference: KStepPolicy | None = None
        if demos is not None and run.demos.demo_anchor:
            self.reference = copy.deepcopy(self.policy).requires_grad_(False)
        # a cloned policy's noise is small, so the same parameter step moves it much further
        # in KL: a demo-seeded run's actor takes smaller steps (docs/method.md)
        seeded = demos is not None
        scale = run.demos.demo_lr_scale if seeded else 1.0
        critic_scale = run.demos.demo_critic_lr_scale if seeded else 1.0
        self.optimizer = make_optimizer(
            self.policy,
            self.settings.learning_rate * scale,
            self.settings.lds_learning_rate * scale,
            self.settings.grad_clip,
            critic_lr=self.settings.learning_rate * critic_scale,
        )
        self.generator = torch.Generator().manual_seed(run.seed + 1)
        self.envs = EnvBatch(
            run.task,
            run.sampling.num_envs,
            run.seed,
            stream=Stream.TRAINING,
            env=run.execution.env,
            goal=run.goal,
        )
        self.eval_envs: EnvBatch | None = None
        self.per_step_credit = self.settings.credit == "step" and self.policy.rollout > 1
        self.loss = LossSettings.of(self.settings, self.per_step_credit)
        self.compiled_step = None
        if run.execution.compile:
            self.compiled_step = CompiledMinibatchStep(
                self.policy, self.optimizer, self.loss, self.settings.max_grad_norm
            )
        self.done_iterations = 0
        self.episodes = 0
        self.wall_time = 0.0

    # -- checkpoint ------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The run's state, tensors and numbers (a stored run adds its config beside them)."""
        return {
            "policy": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "norm": self.norm.state_dict() if self.norm else None,
            "torch_rng": torch.get_rng_state(),
            "generator": self.generator.get_state(),
            "iteration": self.done_iterations,
            "episodes": self.episodes,
            "wall_time": self.wall_time,
            "reference": self.reference.state_dict() if self.reference else None,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        if self.reference is not None:
            self.reference.load_state_dict(state["reference"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.norm is not None:
            self.norm.load_state_dict(state["norm"])
        torch.set_rng_state(state["torch_rng"])
        self.generator.set_state(state["generator"])
        self.done_iterations = state["iteration"]
        self.episodes = state["episodes"]
        self.wall_time = state["wall_time"]

    def values_of(self, obs: np.ndarray) -> np.ndarray:
        """V of a batch of normalised observations (the critic, no gradient)."""
        with torch.no_grad():
            return self.policy.value(torch.as_tensor(obs)).numpy()

    # -- training --------------------------------------------------------------------------
    def iteration(self) -> dict[str, Any]:
        run, sched = self.run, self.schedule
        it = self.done_iterations
        start = time.perf_counter()
        rounds = [
            collect_round(
                self.envs,
                self.policy,
                self.norm,
                Episode(
                    it * sched.rounds + r,
                    run.sampling.episode_length,
                    self.settings.gamma,
                    update_norm=self.cloning is None,  # a cloned actor keeps the demos' scaling
                    record_steps=self.per_step_credit,
                ),
            )
            for r in range(sched.rounds)
        ]
        t_update = time.perf_counter()
        batch = Batch.from_rounds(
            rounds, self.settings.gamma, self.settings.gae_lambda, self.values_of
        )
        warm_up = self.cloning is not None and it < run.demos.critic_warmup
        self.optimizer.hold(self.actor_parameters() if warm_up else None)
        anchored = self.reference is not None and not warm_up
        if anchored:
            batch.anchor = self.reference_actions(batch)
        stats = ppo_update(
            self.policy,
            self.optimizer,
            batch,
            self.settings,
            self.loss,
            self.generator,
            self.compiled_step,
            self.seeded_update(it, warm_up, anchored),
        )
        update_time = time.perf_counter() - t_update
        train_time = time.perf_counter() - start
        self.check_finite(stats, it + 1)
        self.done_iterations += 1
        self.episodes += sched.rounds * run.sampling.num_envs
        eval_success, eval_return = self.maybe_evaluate()
        self.wall_time += time.perf_counter() - start
        success = np.concatenate([r.success for r in rounds])
        final_success = np.concatenate([r.final_success for r in rounds])
        returns = np.concatenate([r.returns for r in rounds])
        discounted = np.concatenate([r.discounted_returns for r in rounds])
        return {
            "iteration": self.done_iterations,
            "env_steps": self.done_iterations * sched.steps_per_iteration,
            "episodes": self.episodes,
            "success_rate": float(success.mean()),
            "final_success_rate": float(final_success.mean()),
            "average_return": float(returns.mean()),
            "average_discounted_return": float(discounted.mean()),
            "eval_success_rate": eval_success,
            "eval_return": eval_return,
            **stats,
            "action_std": self.policy.action_std(),
            "optimizer_steps": self.optimizer.steps,
            "wall_time_s": round(self.wall_time, 3),
            "env_steps_per_s": round(sched.steps_per_iteration / train_time, 1),
            "env_time_s": round(sum(r.timing["env"] for r in rounds), 4),
            "inference_time_s": round(sum(r.timing["inference"] for r in rounds), 4),
            "update_time_s": round(update_time, 4),
        }

    def actor_parameters(self) -> list[torch.nn.Parameter]:
        """Every parameter but the critic's (held during a demo-seeded run's critic warm-up,
        while Adam's moments learn the actor's gradient scale, so that its first steps are not
        the full-size sign steps of fresh moments)."""
        critic = {id(p) for p in self.policy.critic.parameters()}
        return [p for p in self.policy.parameters() if id(p) not in critic]

    def reference_actions(self, batch: Batch) -> torch.Tensor:
        """The reference policy's mean actions at the batch's decision states, (B, k, 4)."""
        assert self.reference is not None
        with torch.no_grad():
            return self.reference.mean_actions(batch.obs, batch.hand, batch.step)

    def seeded_update(self, iteration: int, warm_up: bool, anchored: bool) -> SeededUpdate | None:
        """What a demo-seeded run's update adds at ``iteration``: the demo term, the KL stop
        (off during the critic's warm-up) and the anchor's weight; None for a run from scratch."""
        if self.cloning is None:
            return None
        demos = self.run.demos
        return SeededUpdate(
            self.demo_term(iteration),
            0.0 if warm_up else demos.demo_target_kl,
            self.actor_parameters() if demos.demo_kl_stop == "actor" else None,
            demos.demo_anchor if anchored else 0.0,
        )

    def demo_term(self, iteration: int) -> DemoTerm | None:
        """The demo term of ``iteration``: weight demo_coef · demo_decay^i, i counted from the
        first update of the actor; None without demos, or once the weight is below
        ``DEMO_TERM_FLOOR`` of its start."""
        demos = self.run.demos
        if self.cloning is None or not demos.demo_coef:
            return None
        decay = demos.demo_decay ** max(0, iteration - demos.critic_warmup)
        if decay < DEMO_TERM_FLOOR:
            return None
        normalise = scaling(self.norm)
        obs = torch.as_tensor(normalise(self.cloning.obs), dtype=torch.float32)
        weight = demos.demo_coef * decay
        return DemoTerm(self.cloning, obs, weight, demos.demo_shift, normalise)

    def check_finite(self, stats: dict[str, float], iteration: int) -> None:
        """Stop a run whose losses or parameters turned NaN or infinite, before MuJoCo sees
        the actions of such a policy (in the evaluation or the next iteration) and before
        such a state is checkpointed."""
        bad = [k for k in ("policy_loss", "value_loss") if not math.isfinite(stats[k])]
        if not bad and not bool(torch.isfinite(self.optimizer.flat).all()):
            bad = ["parameters"]
        if bad:
            raise DivergedError(
                f"training diverged at iteration {iteration}: {' and '.join(bad)} non-finite "
                "(NaN or inf); stopped before writing that iteration (try a smaller "
                "learning_rate)"
            )

    def evaluates_at(self, iteration: int) -> bool:
        """Whether ``iteration`` is evaluated: every ``eval_every`` iterations and at the last."""
        return self.schedule.evaluates_at(iteration)

    def maybe_evaluate(self) -> tuple[float | str, float | str]:
        """Deterministic episodes on a separate env stream every ``eval_every`` iterations."""
        run, it = self.run, self.done_iterations
        episodes = run.sampling.eval_episodes
        if not self.evaluates_at(it):
            return "", ""
        if self.eval_envs is None:
            self.eval_envs = EnvBatch(
                run.task,
                min(episodes, run.sampling.num_envs),
                run.seed,
                stream=Stream.EVALUATION,
                env=run.execution.env,
                goal=self.run.goal,
            )
        rounds_needed = math.ceil(episodes / self.eval_envs.num_envs)
        return scored_episodes(
            self.eval_envs,
            self.policy,
            self.norm,
            episodes,
            run.sampling.episode_length,
            self.settings.gamma,
            first_round=it * rounds_needed,
        )

    def close(self) -> None:
        self.envs.close()
        if self.eval_envs is not None:
            self.eval_envs.close()
