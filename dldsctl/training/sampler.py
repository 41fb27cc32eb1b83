"""Collecting decisions: a policy drives a batch of envs for whole episodes, k steps a decision.

All envs of a batch start their episodes together and run exactly ``episode_length`` steps, so
every decision of a round happens at the same episode step for every env. A decision applies
k actions (fewer when the episode ends first); its reward is Σᵢ γⁱ r_{t+i} (Algorithm 2,
line 12).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from dldsctl.env.metaworld import HAND, EnvBatch
from dldsctl.errors import DivergedError
from dldsctl.training.policies.base import KStepPolicy, step_log_probs


class RunningNorm:
    """Running mean and variance of observations (parallel Welford), clipped to ±10."""

    def __init__(self, dim: int) -> None:
        self.mean = np.zeros(dim)
        self.var = np.ones(dim)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        batch_mean, batch_var, n = x.mean(0), x.var(0), x.shape[0]
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean = self.mean + delta * n / total
        self.var = (
            self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        ) / total
        self.count = total

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.clip((x - self.mean) / np.sqrt(self.var + 1e-8), -10.0, 10.0)

    def state_dict(self) -> dict[str, torch.Tensor | float]:
        """Tensors (float64, exact) and a float, so that a checkpoint holds no NumPy objects."""
        return {
            "mean": torch.from_numpy(self.mean.copy()),
            "var": torch.from_numpy(self.var.copy()),
            "count": float(self.count),
        }

    def load_state_dict(self, state: dict[str, torch.Tensor | float]) -> None:
        self.mean = np.asarray(state["mean"], dtype=np.float64).copy()
        self.var = np.asarray(state["var"], dtype=np.float64).copy()
        self.count = float(state["count"])


@dataclass
class Round:
    """One episode of every env: D decisions × N envs, plus per-episode statistics."""

    obs: np.ndarray  # (D, N, obs_dim) normalised, as the policy saw them
    hand: np.ndarray  # (D, N, 3) raw hand positions
    step: np.ndarray  # (D,) episode step of each decision
    actions: np.ndarray  # (D, N, k, 4) sampled (unclipped)
    log_probs: np.ndarray  # (D, N, k) of each of the k actions; a decision's is their sum
    values: np.ndarray  # (D, N)
    rewards: np.ndarray  # (D, N) decision rewards Σᵢ γⁱ r_{t+i}
    lengths: np.ndarray  # (D,) env steps each decision applied
    last_values: np.ndarray  # (N,) V(s_T): bootstrap at the time limit (truncation)
    success: np.ndarray  # (N,) success at any step
    final_success: np.ndarray  # (N,) success at the episode's last step (the NDP release's)
    returns: np.ndarray  # (N,) undiscounted episode return
    discounted_returns: np.ndarray  # (N,) Σ γᵗ r_t
    step_obs: np.ndarray | None = None  # (T, N, obs_dim) normalised obs of every env step
    step_rewards: np.ndarray | None = None  # (T, N) reward of every env step
    timing: dict[str, float] = field(default_factory=dict)


def _tensor(x: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(x, dtype=torch.float32)


def collect_round(
    envs: EnvBatch,
    policy: KStepPolicy,
    norm: RunningNorm | None,
    episode: int,
    episode_length: int,
    gamma: float,
    deterministic: bool = False,
    update_norm: bool = True,
    after_step=None,
    record_steps: bool = False,
    variations: list[int] | None = None,
) -> Round:
    """Run episode number ``episode`` in every env of ``envs`` with ``policy`` (on each env's
    goal variation ``variations`` where given).

    ``record_steps`` also keeps the observation and reward of every env step (for per-step
    credit, ``credit: step``); observations inside a decision are normalised with the
    statistics of the decision's start.
    """
    k = policy.rollout
    n = envs.num_envs
    env_time = infer_time = 0.0
    t0 = time.perf_counter()
    raw = envs.reset(episode, variations)
    env_time += time.perf_counter() - t0
    buf: dict[str, list] = {key: [] for key in ("obs", "hand", "step", "act", "logp", "val")}
    rewards, lengths = [], []
    step_obs: list[np.ndarray] = []
    step_rewards: list[np.ndarray] = []
    success = np.zeros(n, dtype=bool)
    last_success = np.zeros(n, dtype=bool)
    ep_return = np.zeros(n)
    ep_discounted = np.zeros(n)
    t = 0
    while t < episode_length:
        t1 = time.perf_counter()
        if norm is not None and update_norm:
            norm.update(raw)
        obs = norm(raw) if norm is not None else raw
        hand = raw[:, HAND].copy()
        with torch.inference_mode():
            obs_t = _tensor(obs)
            dist = policy.distribution(obs_t, _tensor(hand), torch.full((n,), float(t)))
            act_t = dist.mean if deterministic else dist.sample()
            logp = step_log_probs(dist, act_t).numpy()
            val = policy.value(obs_t).numpy()
        act = act_t.numpy()
        if not np.isfinite(act).all():
            raise DivergedError(
                f"the policy's actions at episode step {t} are NaN or infinite; "
                "not sent to MuJoCo (try a smaller learning_rate)"
            )
        env_actions = np.clip(act, -1.0, 1.0).astype(np.float64)
        t2 = time.perf_counter()
        infer_time += t2 - t1
        steps = min(k, episode_length - t)
        dec_reward = np.zeros(n)
        for i in range(steps):
            if record_steps:
                step_obs.append(obs if i == 0 else (norm(raw) if norm is not None else raw))
            raw, r, s = envs.step(env_actions[:, i])
            if record_steps:
                step_rewards.append(r)
            if after_step is not None:
                after_step(t + i)
            dec_reward += gamma**i * r
            ep_discounted += gamma ** (t + i) * r
            ep_return += r
            success |= s
            last_success = s
        env_time += time.perf_counter() - t2
        for key, value in zip(buf, (obs, hand, t, act, logp, val), strict=True):
            buf[key].append(value)
        rewards.append(dec_reward)
        lengths.append(steps)
        t += steps
    t3 = time.perf_counter()
    with torch.inference_mode():
        obs_last = norm(raw) if norm is not None else raw
        last_values = policy.value(_tensor(obs_last)).numpy()
    infer_time += time.perf_counter() - t3
    return Round(
        obs=np.stack(buf["obs"]).astype(np.float32),
        hand=np.stack(buf["hand"]).astype(np.float32),
        step=np.array(buf["step"]),
        actions=np.stack(buf["act"]),
        log_probs=np.stack(buf["logp"]),
        values=np.stack(buf["val"]),
        rewards=np.stack(rewards),
        lengths=np.array(lengths),
        last_values=last_values,
        success=success,
        final_success=last_success,
        returns=ep_return,
        discounted_returns=ep_discounted,
        step_obs=np.stack(step_obs).astype(np.float32) if record_steps else None,
        step_rewards=np.stack(step_rewards) if record_steps else None,
        timing={"env": env_time, "inference": infer_time},
    )


def deterministic_round(
    envs: EnvBatch,
    policy: KStepPolicy,
    norm: RunningNorm | None,
    episode_length: int,
    gamma: float,
    episode: int,
    after_step: Callable[[int], None] | None = None,
    variations: list[int] | None = None,
) -> Round:
    """One episode of every env with the mean action, the normaliser frozen."""
    return collect_round(
        envs,
        policy,
        norm,
        episode,
        episode_length,
        gamma,
        deterministic=True,
        update_norm=False,
        after_step=after_step,
        variations=variations,
    )


def scored_episodes(
    envs: EnvBatch,
    policy: KStepPolicy,
    norm: RunningNorm | None,
    episodes: int,
    episode_length: int,
    gamma: float,
    first_round: int = 0,
    deterministic: bool = True,
) -> tuple[float, float]:
    """Success rate and mean return of ``episodes`` episodes, the normaliser frozen, with the
    mean action (or sampled actions, from the global torch generator): rounds of every env
    (episode numbers ``first_round``, ``first_round`` + 1, …), the first ``episodes`` kept."""
    success, returns = [], []
    for r in range(-(-episodes // envs.num_envs)):
        rnd = collect_round(
            envs,
            policy,
            norm,
            first_round + r,
            episode_length,
            gamma,
            deterministic=deterministic,
            update_norm=False,
        )
        success.append(rnd.success)
        returns.append(rnd.returns)
    return (
        float(np.concatenate(success)[:episodes].mean()),
        float(np.concatenate(returns)[:episodes].mean()),
    )
