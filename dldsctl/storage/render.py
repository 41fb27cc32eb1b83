"""Record a trained policy with MuJoCo's offscreen renderer into an animated GIF or an MP4."""

from __future__ import annotations

import io
import os
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dldsctl.errors import UsageError
from dldsctl.files import write_atomic

if TYPE_CHECKING:
    from dldsctl.training.policies.base import KStepPolicy
    from dldsctl.training.sampler import RunningNorm
    from dldsctl.training.settings import RunSettings
    from dldsctl.training.trainer import Trainer

#: MuJoCo's offscreen GL where none is set: EGL, which needs no display.
HEADLESS_GL = "egl"
#: The formats ``render --out`` writes, by suffix.
FORMATS = (".gif", ".mp4")
#: Frames a second of a recording that keeps every env step (each step is 40 ms of MuJoCo
#: time at Metaworld's frame skip; a recording of every N-th step plays at 25 / N).
STEPS_PER_SECOND = 25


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
    os.environ.setdefault("MUJOCO_GL", HEADLESS_GL)
    # imported here: MuJoCo reads MUJOCO_GL when it is first imported
    from dldsctl.storage.trained import load_trained
    from dldsctl.training.settings import RunSettings

    cfg, policy, norm = load_trained(run_dir, iteration)
    frames, successes = record(RunSettings.of(cfg), policy, norm, episodes, every, size)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, encode(frames, out.suffix.lower(), every))
    return len(frames), successes


def record(
    run: RunSettings,
    policy: KStepPolicy,
    norm: RunningNorm | None,
    episodes: int,
    every: int = 2,
    size: int = 320,
) -> tuple[list[np.ndarray], list[bool]]:
    """The frames (every ``every``-th env step) and successes of ``episodes`` deterministic
    episodes of ``policy`` on the render stream (the run's own goal for ``goals: fixed``).
    MuJoCo must have been imported with MUJOCO_GL set for offscreen rendering."""
    from dldsctl.env.metaworld import EnvBatch, Stream
    from dldsctl.training.sampler import deterministic_round

    envs = EnvBatch(run.task, 1, run.seed, stream=Stream.RENDER, render_size=size, goal=run.goal)
    frames: list[np.ndarray] = []
    successes = []
    try:
        for episode in range(episodes):

            def grab(step: int) -> None:
                if step % every == 0:
                    frames.append(envs.render()[0][::-1])  # MuJoCo images are bottom-up

            length, gamma = run.sampling.episode_length, run.ppo.gamma
            rnd = deterministic_round(envs, policy, norm, length, gamma, episode, after_step=grab)
            successes.append(bool(rnd.success[0]))
    finally:
        envs.close()
    return frames, successes


def write_training_video(directory: Path, iteration: int, trainer: Trainer) -> None:
    """``video_every``: one deterministic episode of the trainer's current policy as
    videos/iteration-<i>.mp4 in the run directory."""
    from dldsctl.storage.run_directory import RunDirectory

    frames, _ = record(trainer.run, trainer.policy, trainer.norm, 1)
    path = RunDirectory(directory).video(iteration)
    path.parent.mkdir(exist_ok=True)
    write_atomic(path, encode(frames, ".mp4", 2))


def require_pyav(what: str) -> None:
    """UsageError (one line) unless PyAV, which writes MP4s, is installed."""
    try:
        import av  # noqa: F401
    except ImportError:
        raise UsageError(f"{what} needs PyAV, the video extra: pip install -e '.[video]'") from None


def check_format(out: Path) -> None:
    """UsageError (one line) for an output that ``encode`` cannot write here."""
    if out.suffix.lower() == ".mp4":
        require_pyav(f"{out}: an MP4")


def encode(frames: list[np.ndarray], suffix: str, every: int) -> bytes:
    """RGB frames (H, W, 3) as the bytes of an animated GIF or an H.264 MP4 (``suffix``),
    playing at the env's own speed for a frame every ``every`` env steps."""
    if suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        gif = io.BytesIO()
        options = {"save_all": True, "append_images": images[1:], "loop": 0}
        images[0].save(gif, format="GIF", duration=1000 * every // STEPS_PER_SECOND, **options)
        return gif.getvalue()
    import av

    mp4 = io.BytesIO()
    with av.open(mp4, mode="w", format="mp4") as container:
        stream = container.add_stream("libx264", rate=Fraction(STEPS_PER_SECOND, every))
        stream.height, stream.width = frames[0].shape[:2]
        stream.pix_fmt = "yuv420p"
        for frame in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
        container.mux(stream.encode(None))  # flush the encoder
    return mp4.getvalue()
