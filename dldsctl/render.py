"""Record a trained policy with MuJoCo's offscreen renderer into an animated GIF."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dldsctl.errors import UsageError


def render_run(
    run_dir: Path, episodes: int, out: Path, every: int = 2, size: int = 320
) -> tuple[int, list[bool]]:
    """Deterministic episodes of the run's latest checkpoint; returns (frames, successes)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch
    from PIL import Image

    from dldsctl.envs import EnvBatch
    from dldsctl.runner import build_policy, load_checkpoint
    from dldsctl.sampler import RunningNorm, collect_round

    state = load_checkpoint(run_dir) if run_dir.is_dir() else None
    if state is None:
        raise UsageError(f"{run_dir}: no checkpoint.pt (not a run directory?)")
    cfg = state["config"]
    torch.set_num_threads(1)
    policy = build_policy(cfg)
    policy.load_state_dict(state["policy"])
    norm = None
    if state["norm"] is not None:
        norm = RunningNorm(len(state["norm"]["mean"]))
        norm.load_state_dict(state["norm"])
    envs = EnvBatch(cfg["task"], 1, cfg["seed"], stream=2, render_size=size)
    frames: list[np.ndarray] = []
    successes = []
    for episode in range(episodes):

        def grab(step: int) -> None:
            if step % every == 0:
                frames.append(envs.render()[0][::-1])  # MuJoCo images are bottom-up

        rnd = collect_round(
            envs,
            policy,
            norm,
            episode,
            cfg["episode_length"],
            cfg["gamma"],
            deterministic=True,
            update_norm=False,
            after_step=grab,
        )
        successes.append(bool(rnd.success[0]))
    envs.close()
    images = [Image.fromarray(f) for f in frames]
    out.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(out, save_all=True, append_images=images[1:], duration=40 * every, loop=0)
    return len(images), successes
