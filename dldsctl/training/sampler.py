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


@dataclass(frozen=True)
class Episode:
    """Which episode a round runs and how: episode number ``number`` of every env (on each
    env's goal variation ``variations`` where given), ``length`` steps, rewards discounted by
    ``gamma``; ``deterministic``: the mean action; ``update_norm``: the normaliser learns
    from the states; ``record_steps``: keep every env step's observation and reward (per-step
    credit, ``credit: step``); ``after_step(t)``: called after each env step (rendering)."""

    number: int
    length: int
    gamma: float
    deterministic: bool = False
    update_norm: bool = True
    record_steps: bool = False
    variations: list[int] | None = None
    after_step: Callable[[int], None] | None = None


@dataclass
class _Tally:
    """What a round gathers as it goes: per decision (obs, hand, step, actions, log-probs,
    values, decision rewards, lengths), per env step (with ``record_steps``) and per env."""

    envs: int
    decisions: dict[str, list] = field(
        default_factory=lambda: {k: [] for k in ("obs", "hand", "step", "act", "logp", "val")}
    )
    rewards: list[np.ndarray] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    step_obs: list[np.ndarray] = field(default_factory=list)
    step_rewards: list[np.ndarray] = field(default_factory=list)
    success: np.ndarray = field(init=False)
    last_success: np.ndarray = field(init=False)
    returns: np.ndarray = field(init=False)
    discounted: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.success = np.zeros(self.envs, dtype=bool)
        self.last_success = np.zeros(self.envs, dtype=bool)
        self.returns = np.zeros(self.envs)
        self.discounted = np.zeros(self.envs)


def collect_round(
    envs: EnvBatch, policy: KStepPolicy, norm: RunningNorm | None, episode: Episode
) -> Round:
    """Run ``episode`` in every env of ``envs`` with ``policy``: at each decision the policy
    sees the normalised state and gives k actions, which the envs apply (fewer where the
    episode ends first). Observations inside a decision are normalised with the statistics of
    the decision's start."""
    with policy.held_fixed():
        return _collect(envs, policy, norm, episode)


def _collect(
    envs: EnvBatch, policy: KStepPolicy, norm: RunningNorm | None, episode: Episode
) -> Round:
    tally = _Tally(envs.num_envs)
    env_time = infer_time = 0.0
    t0 = time.perf_counter()
    raw = envs.reset(episode.number, episode.variations)
    env_time += time.perf_counter() - t0
    t = 0
    while t < episode.length:
        # -- decide: the policy's k actions at the decision's state --------------------------
        t1 = time.perf_counter()
        obs, hand, act, logp, val = _decide(policy, norm, raw, t, episode)
        env_actions = np.clip(act, -1.0, 1.0).astype(np.float64)
        t2 = time.perf_counter()
        infer_time += t2 - t1
        # -- apply: the envs step through them, the decision's reward Σᵢ γⁱ r_{t+i} ---------
        steps = min(policy.rollout, episode.length - t)
        raw, dec_reward = _apply(envs, norm, obs, raw, env_actions, t, steps, episode, tally)
        env_time += time.perf_counter() - t2
        for key, value in zip(tally.decisions, (obs, hand, t, act, logp, val), strict=True):
            tally.decisions[key].append(value)
        tally.rewards.append(dec_reward)
        tally.lengths.append(steps)
        t += steps
    # -- bootstrap: V at the time limit (a truncation) ---------------------------------------
    t3 = time.perf_counter()
    with torch.inference_mode():
        obs_last = norm(raw) if norm is not None else raw
        last_values = policy.value(_tensor(obs_last)).numpy()
    infer_time += time.perf_counter() - t3
    return _round_of(tally, last_values, episode.record_steps, env_time, infer_time)


def _decide(
    policy: KStepPolicy, norm: RunningNorm | None, raw: np.ndarray, t: int, episode: Episode
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The normalised observation, the hand, the k actions (sampled or the mean), their
    log-probabilities and the value at decision step ``t`` (the normaliser updated first)."""
    if norm is not None and episode.update_norm:
        norm.update(raw)
    obs = norm(raw) if norm is not None else raw
    hand = raw[:, HAND].copy()
    n = raw.shape[0]
    with torch.inference_mode():
        obs_t = _tensor(obs)
        dist = policy.distribution(obs_t, _tensor(hand), torch.full((n,), float(t)))
        act_t = dist.mean if episode.deterministic else dist.sample()
        logp = step_log_probs(dist, act_t).numpy()
        val = policy.value(obs_t).numpy()
    act = act_t.numpy()
    if not np.isfinite(act).all():
        raise DivergedError(
            f"the policy's actions at episode step {t} are NaN or infinite; "
            "not sent to MuJoCo (try a smaller learning_rate)"
        )
    return obs, hand, act, logp, val


def _apply(
    envs: EnvBatch,
    norm: RunningNorm | None,
    obs: np.ndarray,
    raw: np.ndarray,
    env_actions: np.ndarray,
    t: int,
    steps: int,
    episode: Episode,
    tally: _Tally,
) -> tuple[np.ndarray, np.ndarray]:
    """Step the envs through a decision's first ``steps`` actions from episode step ``t``;
    returns the last raw observation and the decision's discounted reward, the returns and
    successes added to ``tally``."""
    gamma = episode.gamma
    dec_reward = np.zeros(envs.num_envs)
    for i in range(steps):
        if episode.record_steps:
            tally.step_obs.append(obs if i == 0 else (norm(raw) if norm is not None else raw))
        raw, r, s = envs.step(env_actions[:, i])
        if episode.record_steps:
            tally.step_rewards.append(r)
        if episode.after_step is not None:
            episode.after_step(t + i)
        dec_reward += gamma**i * r
        tally.discounted += gamma ** (t + i) * r
        tally.returns += r
        tally.success |= s
        tally.last_success = s
    return raw, dec_reward


def _round_of(
    tally: _Tally, last_values: np.ndarray, record_steps: bool, env_s: float, infer_s: float
) -> Round:
    decisions = tally.decisions
    return Round(
        obs=np.stack(decisions["obs"]).astype(np.float32),
        hand=np.stack(decisions["hand"]).astype(np.float32),
        step=np.array(decisions["step"]),
        actions=np.stack(decisions["act"]),
        log_probs=np.stack(decisions["logp"]),
        values=np.stack(decisions["val"]),
        rewards=np.stack(tally.rewards),
        lengths=np.array(tally.lengths),
        last_values=last_values,
        success=tally.success,
        final_success=tally.last_success,
        returns=tally.returns,
        discounted_returns=tally.discounted,
        step_obs=np.stack(tally.step_obs).astype(np.float32) if record_steps else None,
        step_rewards=np.stack(tally.step_rewards) if record_steps else None,
        timing={"env": env_s, "inference": infer_s},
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
    spec = Episode(episode, episode_length, gamma, True, False, False, variations, after_step)
    return collect_round(envs, policy, norm, spec)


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
        spec = Episode(first_round + r, episode_length, gamma, deterministic, update_norm=False)
        rnd = collect_round(envs, policy, norm, spec)
        success.append(rnd.success)
        returns.append(rnd.returns)
    return (
        float(np.concatenate(success)[:episodes].mean()),
        float(np.concatenate(returns)[:episodes].mean()),
    )
