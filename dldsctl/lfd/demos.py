"""Demonstrations: record Metaworld's scripted expert, load a demo file for extraction, and the
demo sets (observations, actions, rewards, success) that training starts from."""

from __future__ import annotations

import hashlib
import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dldsctl.env.metaworld import ACTION_DIM, HAND, OBS_DIM, EnvBatch, Stream, expert_policy
from dldsctl.errors import UsageError
from dldsctl.files import write_atomic

#: How recorded demos pick their goal variations (``demo_goals``, ``dldsctl demo --goals``).
DEMO_GOAL_CHOICES = ("spread", "random")


@dataclass
class Demo:
    """One expert episode: hand positions (T, 3) and the step of first success (or None)."""

    positions: np.ndarray
    success_step: int | None


@dataclass
class DemoSet:
    """Expert episodes with everything reinforcement learning needs: E episodes of T steps.

    Row t of ``obs`` is the state in which action t was taken (row T is the last state).
    """

    task: str
    obs: np.ndarray  # (E, T + 1, 39) raw observations
    actions: np.ndarray  # (E, T, 4) as applied (clipped to [-1, 1])
    rewards: np.ndarray  # (E, T)
    success: np.ndarray  # (E, T) success after each step

    @property
    def hand(self) -> np.ndarray:
        """Hand positions, (E, T + 1, 3)."""
        return self.obs[..., HAND]

    @property
    def episodes(self) -> int:
        return self.obs.shape[0]

    def success_steps(self) -> list[int | None]:
        """The step (1-based) of each episode's first success, or None."""
        return [int(np.argmax(s)) + 1 if s.any() else None for s in self.success]

    def save(self, out: Path) -> None:
        """An .npz of task, obs, actions, hand, rewards and success (no pickled objects)."""
        arrays = dict(
            task=np.array(self.task),
            obs=self.obs,
            actions=self.actions,
            hand=self.hand,
            rewards=self.rewards,
            success=self.success,
        )
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        write_atomic(out, buffer.getvalue())


def expert_episode(
    envs: EnvBatch,
    policy,
    episode: int,
    steps: int,
    stop_at_success: bool,
    variation: list[int] | None = None,
):
    """One episode of the expert in a one-env batch (on ``variation``, else the stream's
    draw): rows of obs, actions, rewards, success."""
    obs = envs.reset(episode, variation)
    rows, actions, rewards, success = [obs[0].copy()], [], [], []
    for _ in range(steps):
        action = np.clip(policy.get_action(obs[0]), -1.0, 1.0)
        obs, reward, done = envs.step(action[None])
        rows.append(obs[0].copy())
        actions.append(action)
        rewards.append(reward[0])
        success.append(bool(done[0]))
        if stop_at_success and done[0]:
            break
    return np.array(rows), np.array(actions), np.array(rewards), np.array(success)


def record_expert(
    task: str, seed: int, episodes: int, max_steps: int, stop_at_success: bool = True
) -> list[Demo]:
    """Run the scripted expert for ``max_steps`` steps, or until its first success.

    The hand position of the reset state is the first row, so a demo of s steps has s + 1 rows.
    """
    policy = expert_policy(task)
    envs = EnvBatch(task, num_envs=1, seed=seed, stream=Stream.DEMOS)
    demos = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the experts warn about their own clipped gains
        for episode in range(episodes):
            rows, _, _, success = expert_episode(envs, policy, episode, max_steps, stop_at_success)
            first = int(np.argmax(success)) + 1 if success.any() else None
            demos.append(Demo(rows[:, HAND], first))
    envs.close()
    return demos


def spread_variations(vectors: np.ndarray, count: int) -> list[int]:
    """``count`` goal variations that cover the others: the one nearest the mean first, then
    each time the one farthest from those chosen (greedy k-centre on the variations' object and
    goal positions); past all V variations the order repeats."""
    first = int(np.argmin(np.linalg.norm(vectors - vectors.mean(0), axis=1)))
    order, distance = [first], np.linalg.norm(vectors - vectors[first], axis=1)
    chosen = np.zeros(len(vectors), dtype=bool)
    chosen[first] = True
    while len(order) < len(vectors):
        far = int(np.argmax(np.where(chosen, -1.0, distance)))
        order.append(far)
        chosen[far] = True
        distance = np.minimum(distance, np.linalg.norm(vectors - vectors[far], axis=1))
    return [order[i % len(order)] for i in range(count)]


def record_demos(
    task: str, seed: int, episodes: int, steps: int, env: str = "fast", goals: str = "spread"
) -> DemoSet:
    """``episodes`` expert episodes of exactly ``steps`` steps (no stop at success) on the goal
    variations of MT1 seed ``seed``: ``goals="spread"`` picks variations that cover the 50
    (``spread_variations``), ``"random"`` draws each from the demo stream (``Stream.DEMOS``)."""
    if goals not in DEMO_GOAL_CHOICES:
        choices = ", ".join(DEMO_GOAL_CHOICES)
        raise UsageError(f"demo goals must be one of {choices}, got '{goals}'")
    policy = expert_policy(task)
    envs = EnvBatch(task, num_envs=1, seed=seed, stream=Stream.DEMOS, env=env)
    chosen = spread_variations(envs.goal_vectors(), episodes) if goals == "spread" else None
    parts = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for episode in range(episodes):
            variation = None if chosen is None else [chosen[episode]]
            episode_rows = expert_episode(
                envs, policy, episode, steps, stop_at_success=False, variation=variation
            )
            parts.append(episode_rows)
    envs.close()
    obs, actions, rewards, success = (np.stack(p) for p in zip(*parts, strict=True))
    return DemoSet(task, obs, actions, rewards, success)


def load_demo_set(path: Path, task: str, steps: int | None) -> DemoSet:
    """A demo file of ``dldsctl demo`` for training on ``task`` with episodes of ``steps``
    steps (None: any); UsageError (one line) for anything a training run cannot use."""
    if not path.is_file():
        raise UsageError(f"demo file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {k: archive[k] for k in archive}
    except Exception as exc:
        raise UsageError(
            f"{path}: not an .npz of `dldsctl demo` ({type(exc).__name__}: {exc})"
        ) from None
    missing = [k for k in ("task", "obs", "actions", "rewards", "success") if k not in arrays]
    if missing:
        raise UsageError(
            f"{path}: a demo file for training needs {', '.join(missing)} (record it with "
            f"`dldsctl demo --task T --episodes N --out FILE.npz`); it holds "
            f"{', '.join(arrays) or 'nothing'}"
        )
    stored_task = str(arrays["task"])
    if stored_task != task:
        raise UsageError(f"{path}: demos of {stored_task}, the run is on {task}")
    obs, actions = arrays["obs"], arrays["actions"]
    if obs.ndim != 3 or obs.shape[-1] != OBS_DIM:
        raise UsageError(f"{path}: obs must be (episodes, steps + 1, {OBS_DIM}), got {obs.shape}")
    expected = (obs.shape[0], obs.shape[1] - 1, ACTION_DIM)
    if actions.shape != expected:
        raise UsageError(f"{path}: actions must be {expected} to match obs, got {actions.shape}")
    for key in ("obs", "actions", "rewards"):
        if not np.issubdtype(arrays[key].dtype, np.number) or not np.all(np.isfinite(arrays[key])):
            raise UsageError(f"{path}: {key} contains NaN, inf or non-numbers")
    rewards = arrays["rewards"].astype(np.float64)
    success = arrays["success"].astype(bool)
    if rewards.shape != actions.shape[:2] or success.shape != actions.shape[:2]:
        raise UsageError(f"{path}: rewards and success must be (episodes, steps) like actions")
    demos = DemoSet(task, obs.astype(np.float64), actions.astype(np.float64), rewards, success)
    if steps is not None:
        check_demo_steps(demos, path, steps)
    return demos


def check_demo_steps(demos: DemoSet, path: Path, steps: int) -> None:
    """UsageError (one line) unless the demos' episodes have the run's ``steps`` steps."""
    recorded = demos.actions.shape[1]
    if recorded != steps:
        raise UsageError(
            f"{path}: demos of {recorded} steps, the run's episodes have {steps} "
            "(record them with --max-steps equal to episode_length)"
        )


def load_trajectories(path: Path) -> list[np.ndarray]:
    """The (T, m) trajectories a demo file holds, for extraction: one from ``.npy``, a one-array
    ``.npz`` or a ``.csv``; every episode's hand positions from an ``.npz`` of ``dldsctl
    demo``."""
    if path.suffix == ".npz" and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as archive:
                hand = archive.get("hand", None)
        except Exception as exc:
            raise UsageError(f"{path}: not a numeric array ({type(exc).__name__}: {exc})") from None
        if hand is not None:
            if hand.ndim != 3 or not np.issubdtype(hand.dtype, np.number):
                raise UsageError(f"{path}: hand must be (episodes, T, m), got {hand.shape}")
            if hand.shape[0] == 0:
                raise UsageError(f"{path}: holds no episode (hand is {hand.shape})")
            return [_checked(path, h.astype(np.float64)) for h in hand]
    return [load_demo(path)]


def load_demo(path: Path) -> np.ndarray:
    """A (T, m) float trajectory from ``.npy``, a one-array ``.npz`` or a headerless ``.csv``.

    Raises UsageError naming the problem for anything extraction cannot use.
    """
    if not path.is_file():
        raise UsageError(f"demo file not found: {path}")
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as archive:
                names = list(archive.keys())
                if len(names) != 1:
                    raise UsageError(
                        f"{path}: an .npz demo must hold exactly one array, it holds {len(names)}"
                        f" ({', '.join(names[:5])})"
                    )
                data = archive[names[0]]
        elif path.suffix == ".csv":
            data = np.loadtxt(path, delimiter=",", ndmin=2)
        else:
            data = np.load(path, allow_pickle=False)
    except UsageError:
        raise
    except Exception as exc:
        raise UsageError(f"{path}: not a numeric array ({type(exc).__name__}: {exc})") from None
    return _checked(path, data)


def _checked(path: Path, data: np.ndarray) -> np.ndarray:
    """``data`` as a finite float (T, m) trajectory long enough to fit; UsageError otherwise."""
    if not np.issubdtype(data.dtype, np.number) or np.issubdtype(data.dtype, np.complexfloating):
        raise UsageError(f"{path}: not a numeric array (dtype {data.dtype})")
    if data.ndim != 2:
        raise UsageError(
            f"{path}: expected a (T, m) array, got {data.ndim} dimension(s) {data.shape}"
        )
    data = data.astype(np.float64)
    if not np.all(np.isfinite(data)):
        raise UsageError(f"{path}: contains NaN or inf")
    rows, dim = data.shape
    if rows < dim + 2:
        raise UsageError(
            f"{path}: {rows} rows is too few for a {dim}-d demo (need at least {dim + 2})"
        )
    return data


#: Hex digits of a demo file's digest (the config key ``demo_file``).
DIGEST_LENGTH = 16


def file_digest(path: Path, length: int = DIGEST_LENGTH) -> str:
    """The first ``length`` hex digits of the SHA-256 of a file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()[:length]
