"""Metaworld 3 tasks: the registry, the paper's -v2 names, and a batch of seeded envs.

Metaworld (and MuJoCo with it) is imported where it is first needed: it takes seconds, and
naming a task or a usage error should not wait for it.

The batch steps raw ``SawyerXYZEnv`` instances in one Python loop (what gymnasium's
``SyncVectorEnv`` does, minus its wrappers and auto-reset). Every env of a batch draws its goal
variation at each reset from its own generator, a pure function of (seed, env index, episode),
so a run resumed after a crash sees exactly the goals it would have seen.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from dldsctl.errors import UsageError, closest

log = logging.getLogger(__name__)

#: The seven tasks of the paper (§5), as Metaworld 3 names.
PAPER_TASKS = (
    "faucet-open-v3",
    "reach-v3",
    "soccer-v3",
    "assembly-v3",
    "push-v3",
    "box-close-v3",
    "bin-picking-v3",
)
#: Tasks whose stock step the fast env step (``dldsctl.env.fast``) reproduces, checked by
#: ``tests/test_fast_env.py``; the others keep the stock step under ``env: fast``.
FAST_TASKS = PAPER_TASKS
#: Metres of mocap motion per unit of action (Metaworld's ``action_scale``).
ACTION_SCALE = 0.01
#: Observation layout: the hand position is obs[0:3].
HAND = slice(0, 3)
#: Where each xyz position of an observation starts: the hand, the two objects (each followed
#: by its quaternion; all zeros where a task has no second object), the same three of the
#: previous frame, and the goal.
POSITIONS = (0, 4, 11, 18, 22, 29, 36)
OBS_DIM = 39
ACTION_DIM = 4


@functools.cache
def all_tasks() -> tuple[str, ...]:
    """Every Metaworld 3 MT1 task name."""
    import metaworld

    return tuple(sorted(metaworld.MT1.ENV_NAMES))


@dataclass(frozen=True)
class Task:
    """A task as the user named it and as Metaworld 3 knows it."""

    name: str  # canonical -v3 name
    requested: str  # what the user typed

    @property
    def is_alias(self) -> bool:
        return self.name != self.requested


def resolve_task(requested: str) -> Task:
    """Map a user's task name (``reach``, ``reach-v2``, ``reach-v3``) to a Metaworld 3 task."""
    base = requested.strip()
    for suffix in ("-v2", "-v3"):
        if base.endswith(suffix):
            base = base[: -len(suffix)]
    name = f"{base}-v3"
    if name not in all_tasks():
        raise UsageError(f"unknown task '{requested}'{closest(name, list(all_tasks()))}")
    task = Task(name=name, requested=requested)
    if requested.endswith("-v2"):
        log.info(
            "'%s' is an alias of Metaworld 3's '%s' (only Metaworld 3 installs)", requested, name
        )
    return task


def expert_policy(task: str):
    """Metaworld's scripted expert for ``task`` (``Sawyer<Task>V3Policy``)."""
    import metaworld.policies as policies

    camel = "".join(part.capitalize() for part in task.removesuffix("-v3").split("-"))
    cls = getattr(policies, f"Sawyer{camel}V3Policy", None)
    if cls is None:
        raise UsageError(f"Metaworld ships no scripted expert for '{task}'")
    return cls()


#: Goal variations of an MT1 task (Metaworld's ``train_tasks``).
VARIATIONS = 50


def fixed_goal(seed: int) -> int:
    """The one goal variation of a ``goals: fixed`` run of ``seed``: drawn from the seed alone,
    so every algorithm of a seed trains (and is evaluated) on the same variation."""
    return int(np.random.default_rng([seed, 0xF1CED]).integers(VARIATIONS))


@functools.cache
def _benchmark(task: str, seed: int):
    import metaworld

    return metaworld.MT1(task, seed=seed)


class Stream(IntEnum):
    """The env streams of one seed: each use of envs draws its goal variations and env seeds
    from its own, so that no use shifts another's draws."""

    TRAINING = 0
    EVALUATION = 1  # the periodic evaluation of a run
    DEMOS = 2  # recorded demos and the expert's reference returns
    EVALUATE = 3  # ``dldsctl evaluate``
    SELECTION = 4  # the selection episodes of cloned candidates
    RENDER = 5  # ``dldsctl render``


class EnvBatch:
    """``num_envs`` Metaworld envs of one task, stepped together, reset together.

    ``env`` is ``"fast"`` (``dldsctl.env.fast``: the same numbers, faster, for the tasks it
    covers) or ``"stock"`` (Metaworld's own classes). ``seed`` fixes the 50 goal variations
    (Metaworld's MT1 seed) and, with ``stream``, the per-env generators that pick a variation at
    each reset; training and evaluation use different streams of the same seed. ``goal``
    fixes the variation of every reset instead (the ``goals: fixed`` protocol).
    """

    def __init__(
        self,
        task: str,
        num_envs: int,
        seed: int,
        stream: Stream = Stream.TRAINING,
        render_size: int | None = None,
        env: str = "fast",
        goal: int | None = None,
    ) -> None:
        bench = _benchmark(task, seed)
        self.tasks = bench.train_tasks
        cls = bench.train_classes[task]
        if env == "fast" and task in FAST_TASKS:
            from dldsctl.env.fast import fast_class

            cls = fast_class(cls, task)
        kwargs = {}
        if render_size is not None:
            kwargs = dict(
                render_mode="rgb_array",
                camera_name="corner",
                width=render_size,
                height=render_size * 3 // 4,
            )
        self.envs = [cls(**kwargs) for _ in range(num_envs)]
        for i, env in enumerate(self.envs):
            env.seed(seed * 10_007 + i + 1_000_003 * int(stream))
        self.seed = seed
        self.stream = int(stream)
        self.num_envs = num_envs
        self.goal = goal

    def variation(self, env_index: int, episode: int) -> int:
        """The goal variation (index into ``tasks``) of env ``env_index`` in ``episode``."""
        if self.goal is not None:
            return self.goal
        rng = np.random.default_rng([self.seed, self.stream, env_index, episode])
        return int(rng.integers(len(self.tasks)))

    def reset(self, episode: int, variations: list[int] | None = None) -> np.ndarray:
        """Start episode number ``episode`` (counted per env) in every env; returns (N, 39).
        ``variations`` names each env's goal variation instead of drawing it."""
        obs = np.empty((self.num_envs, OBS_DIM))
        for i, env in enumerate(self.envs):
            j = self.variation(i, episode) if variations is None else variations[i]
            env.set_task(self.tasks[j])
            obs[i] = env.reset()[0]
        return obs

    def goal_vectors(self) -> np.ndarray:
        """Each goal variation's random vector (object and goal positions), (V, d): what
        ``set_task`` hands the env's reset. Leaves the first env on the last variation; the
        next ``reset`` sets every env's variation again."""
        env = self.envs[0]
        vectors = []
        for task in self.tasks:
            env.set_task(task)
            vectors.append(np.array(env._last_rand_vec, dtype=np.float64))  # set by set_task
        return np.stack(vectors)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Apply one (N, 4) action; returns observations (N, 39), rewards (N,), successes (N,)."""
        obs = np.empty((self.num_envs, OBS_DIM))
        rewards = np.empty(self.num_envs)
        success = np.empty(self.num_envs, dtype=bool)
        for i, env in enumerate(self.envs):
            o, r, _, _, info = env.step(actions[i])
            obs[i], rewards[i], success[i] = o, r, info["success"] > 0
        return obs, rewards, success

    def render(self) -> list[np.ndarray]:
        """One RGB frame per env (only for a batch made with ``render_size``)."""
        return [env.render() for env in self.envs]

    def close(self) -> None:
        for env in self.envs:
            env.close()
