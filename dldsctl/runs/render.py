"""Record a trained policy with MuJoCo's offscreen renderer into an animated GIF."""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from dldsctl.files import write_atomic


def render_run(
    run_dir: Path,
    episodes: int,
    out: Path,
    every: int = 2,
    size: int = 320,
    iteration: str | None = None,
) -> tuple[int, list[bool]]:
    """Deterministic episodes of the run's latest checkpoint, or of the one kept at
    ``iteration`` (on its own goal variation for a ``goals: fixed`` run); returns (frames,
    successes)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    # imported here: MuJoCo reads MUJOCO_GL when it is first imported
    from PIL import Image

    from dldsctl.env.metaworld import EnvBatch, Stream
    from dldsctl.runs.trained import load_trained
    from dldsctl.training.sampler import deterministic_round
    from dldsctl.training.trainer import goal_of

    cfg, policy, norm = load_trained(run_dir, iteration)
    envs = EnvBatch(
        cfg["task"], 1, cfg["seed"], stream=Stream.RENDER, render_size=size, goal=goal_of(cfg)
    )
    frames: list[np.ndarray] = []
    successes = []
    for episode in range(episodes):

        def grab(step: int) -> None:
            if step % every == 0:
                frames.append(envs.render()[0][::-1])  # MuJoCo images are bottom-up

        rnd = deterministic_round(
            envs, policy, norm, cfg["episode_length"], cfg["gamma"], episode, after_step=grab
        )
        successes.append(bool(rnd.success[0]))
    envs.close()
    images = [Image.fromarray(f) for f in frames]
    out.parent.mkdir(parents=True, exist_ok=True)
    gif = io.BytesIO()
    options = {"save_all": True, "append_images": images[1:], "duration": 40 * every, "loop": 0}
    images[0].save(gif, format="GIF", **options)
    write_atomic(out, gif.getvalue())
    return len(images), successes
