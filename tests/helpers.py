"""Helpers for tests that run the real CLI on tiny budgets."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

from dldsctl.storage.metrics_row import clock_columns

#: Two iterations of 500 env steps (5 envs × one 100-step episode), a 2-episode evaluation.
#: The variant directory that TINY's overrides give the ppo algorithm.
TINY_PPO = "ppo_batch_size=500_eval_episodes=2_eval_every=1_num_envs=5"
TINY = [
    "--set",
    "batch_size=500",
    "--set",
    "num_envs=5",
    "--set",
    "eval_episodes=2",
    "--set",
    "eval_every=1",
]


def dldsctl(
    *args: str, cwd: Path | None = None, timeout: float = 300, env: dict | None = None
) -> subprocess.CompletedProcess:
    """Run the installed CLI in a fresh process, as a user would (``env``: extra variables)."""
    env = {**os.environ, "COLUMNS": "200", **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "dldsctl", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
        env=env,
    )


def dldsctl_started(*args: str) -> subprocess.Popen:
    """`dldsctl ARGS` started in the background, as a user starts it in a second terminal."""
    return subprocess.Popen(
        [sys.executable, "-m", "dldsctl", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "COLUMNS": "200"},
    )


def metrics_without_clock(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [{k: v for k, v in row.items() if k not in clock_columns()} for row in rows]


def tiny_run(results: Path, args: str) -> subprocess.CompletedProcess:
    """`dldsctl run ARGS --results RESULTS` with the tiny budget of TINY."""
    return dldsctl("run", *args.split(), "--results", str(results), *TINY)


def one_run_spec(path: Path, algo: str, profile: str, steps: int, **more: object) -> Path:
    """An experiments.yaml at ``path`` with one figure, ``one``: ``algo`` on reach, one seed of
    ``steps`` env steps under ``profile`` with TINY's overrides (and ``more``)."""
    import yaml

    overrides = {"batch_size": 500, "num_envs": 5, "eval_episodes": 2, "eval_every": 1, **more}
    spec = {
        "profiles": {profile: {"seeds": 1, "steps": steps, "overrides": overrides}},
        "figures": {
            "one": {
                "title": "one run",
                "metric": "success_rate",
                "tasks": ["reach-v2"],
                "variants": [{"algo": algo, "label": algo}],
                "profile": profile,
            }
        },
    }
    path.write_text(yaml.safe_dump(spec))
    return path


def metrics_row(iteration: int, success: float, **more: object) -> dict[str, object]:
    """A metrics.csv row of iteration ``iteration`` (5,000 env steps, 50 episodes an
    iteration) with training success ``success``, every column filled but the evaluation's."""
    from dldsctl.storage.metrics_row import header

    row: dict[str, object] = {c: "" for c in header()}
    row.update(
        iteration=iteration,
        env_steps=5000 * iteration,
        episodes=50 * iteration,
        success_rate=success,
        final_success_rate=success,
        average_return=100 * success,
        average_discounted_return=50 * success,
        policy_loss=0.0,
        value_loss=1.0,
        entropy=1.0,
        approx_kl=0.0,
        clip_fraction=0.0,
        action_std=1.0,
        optimizer_steps=320 * iteration,
        wall_time_s=iteration,
        env_steps_per_s=1000.0,
    )
    row.update(more)
    return row


def finished_before_config_digests(run_dir: Path) -> None:
    """``done`` as a run finished before it recorded config.yaml's digest writes it (a stored
    run whose config.yaml a test edits to stand for an older one)."""
    import json

    record = json.loads((run_dir / "done").read_text())
    record.pop("config_sha256", None)
    (run_dir / "done").write_text(json.dumps(record) + "\n")


def assert_a_drawn_picture(path: Path, min_width: int = 300, min_height: int = 200) -> None:
    """A PNG that shows a plot, as a user opening it would judge: readable, of a useful size,
    and drawn on: several colours, and a share of its pixels away from the background."""
    import matplotlib.image as mpimg
    import numpy as np

    image = mpimg.imread(path)
    height, width = image.shape[:2]
    assert width >= min_width and height >= min_height, f"{path}: {width}×{height} pixels"
    rgb = image[..., :3]
    drawn = (np.abs(rgb - rgb[0, 0]).sum(-1) > 0.05).mean()  # the corner is background
    assert drawn > 0.02, f"{path}: {drawn:.1%} of its pixels drawn on"
    colours = len(np.unique((rgb * 255).round().reshape(-1, 3), axis=0))
    assert colours > 8, f"{path}: {colours} colours"


def assert_a_pdf(path: Path) -> None:
    """A PDF file with at least one page."""
    data = path.read_bytes()
    assert data.startswith(b"%PDF-") and b"/Type /Page" in data, f"{path}: not a PDF with a page"
