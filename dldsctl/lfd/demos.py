"""Demonstrations: record Metaworld's scripted expert, and load a demo file for extraction."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dldsctl.env.metaworld import HAND, EnvBatch, expert_policy
from dldsctl.errors import UsageError


@dataclass
class Demo:
    """One expert episode: hand positions (T, 3) and the step of first success (or None)."""

    positions: np.ndarray
    success_step: int | None


def record_expert(
    task: str, seed: int, episodes: int, max_steps: int, stop_at_success: bool = True
) -> list[Demo]:
    """Run the scripted expert for ``max_steps`` steps, or until its first success.

    The hand position of the reset state is the first row, so a demo of s steps has s + 1 rows.
    """
    policy = expert_policy(task)
    envs = EnvBatch(task, num_envs=1, seed=seed)
    demos = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the experts warn about their own clipped gains
        for episode in range(episodes):
            obs = envs.reset(episode)
            rows = [obs[0, HAND].copy()]
            success_step = None
            for step in range(1, max_steps + 1):
                obs, _, success = envs.step(policy.get_action(obs[0])[None])
                rows.append(obs[0, HAND].copy())
                if success[0] and success_step is None:
                    success_step = step
                    if stop_at_success:
                        break
            demos.append(Demo(np.array(rows), success_step))
    envs.close()
    return demos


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


def save_demos(demos: list[Demo], out: Path) -> Path:
    """One demo as a (T, 3) ``.npy``; several as an ``.npz`` of ``episode_0 … episode_{E-1}``
    (``out`` takes the suffix that fits). Returns the path written."""
    if len(demos) == 1:
        np.save(out, demos[0].positions)
        return out
    out = out.with_suffix(".npz")
    np.savez(out, **{f"episode_{i}": d.positions for i, d in enumerate(demos)})
    return out
