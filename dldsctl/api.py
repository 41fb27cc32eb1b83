"""The Python API to a run store: ``open_run`` and ``open_store`` (docs/api.md).

Everything here reads what the command line writes; nothing writes to the store. Heavy
packages (pandas, torch, Metaworld) load when a run's metrics or policy is first asked for.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dldsctl.errors import UsageError
from dldsctl.storage.run_directory import RunDirectory

if TYPE_CHECKING:
    import pandas as pd

    from dldsctl.training.policies.base import KStepPolicy
    from dldsctl.training.sampler import RunningNorm


class TrainedPolicy:
    """A run's trained policy as a callable: ``policy(obs, step)`` → the decision's k actions.

    ``obs`` is a raw Metaworld observation (39,) or a batch (B, 39), ``step`` the episode step
    (an int, or one per row); the result is (k, 4) or (B, k, 4), unclipped (clip to [−1, 1]
    before ``env.step``, as dldsctl does). ``deterministic=False`` samples the actions with the
    policy's noise from ``generator`` (a ``torch.Generator``; torch's global one if None).
    """

    def __init__(self, config: dict[str, Any], policy: KStepPolicy, norm: RunningNorm | None):
        self.config = config
        self.rollout: int = policy.rollout
        self._policy = policy
        self._norm = norm

    def __call__(
        self,
        obs: np.ndarray,
        step: int | np.ndarray,
        deterministic: bool = True,
        generator: Any = None,
    ) -> np.ndarray:
        import torch

        from dldsctl.env.metaworld import HAND

        raw = np.asarray(obs, dtype=np.float64)
        single = raw.ndim == 1
        raw = raw.reshape(-1, raw.shape[-1])
        steps = np.broadcast_to(np.asarray(step, dtype=np.float32), (raw.shape[0],))
        normalised = self._norm(raw) if self._norm is not None else raw
        with torch.no_grad():
            dist = self._policy.distribution(
                torch.as_tensor(normalised, dtype=torch.float32),
                torch.as_tensor(raw[:, HAND].copy(), dtype=torch.float32),
                torch.as_tensor(steps.copy()),
            )
            actions = dist.mean if deterministic else dist.sample(generator)
        out = actions.numpy()
        return out[0] if single else out


@dataclass
class StoredRun:
    """One run directory of a store: its config, metrics, status and trained policy."""

    path: Path
    _policy: TrainedPolicy | None = field(default=None, repr=False)

    @property
    def config(self) -> dict[str, Any]:
        """The run's config.yaml, with keys it predates at the values it ran with."""
        from dldsctl.storage.config_file import read_config

        return read_config(self.path)

    @property
    def task(self) -> str:
        return self.config["task"]

    @property
    def algo(self) -> str:
        return self.config["algo"]

    @property
    def variant(self) -> str:
        return self.path.parent.name

    @property
    def profile(self) -> str:
        """The experiment folder (a profile's name for the runs of ``reproduce``)."""
        return self.path.parents[2].name

    @property
    def seed(self) -> int:
        return int(self.config["seed"])

    @property
    def status(self) -> str:
        """done, running, failed, partial or missing (``dldsctl status``)."""
        from dldsctl.storage.store import run_state

        return run_state(self.path)

    @property
    def metrics(self) -> pd.DataFrame:
        """metrics.csv as a DataFrame, a row per iteration (no rows before the first)."""
        import pandas as pd

        from dldsctl.figures.aggregate import load_metrics
        from dldsctl.storage.metrics_row import header

        frame = load_metrics(self.path)
        return frame if frame is not None else pd.DataFrame(columns=header())

    @property
    def policy(self) -> TrainedPolicy:
        """The latest checkpoint's policy (loaded once, tensors only)."""
        if self._policy is None:
            self._policy = self.policy_at(None)
        return self._policy

    @property
    def kept_iterations(self) -> list[int]:
        """The iterations whose checkpoints the run kept (``keep_checkpoints``)."""
        from dldsctl.storage.kept_checkpoints import kept_iterations

        return kept_iterations(self.path)

    def policy_at(self, iteration: int | str | None) -> TrainedPolicy:
        """The policy of the checkpoint kept at ``iteration`` ("best": by the periodic
        evaluation; None: the latest), loaded each call."""
        from dldsctl.storage.trained import load_trained

        which = None if iteration is None else str(iteration)
        return TrainedPolicy(*load_trained(self.path, which))


def open_run(path: str | Path) -> StoredRun:
    """The run in ``path`` (a ``results/<experiment>/<task>/<variant>/seed-<n>`` folder);
    UsageError where it holds no config.yaml."""
    directory = Path(path).expanduser().resolve()
    if not RunDirectory(directory).config.is_file():
        raise UsageError(f"{path}: no config.yaml (not a run directory?)")
    return StoredRun(directory)


@dataclass
class Store:
    """A results folder: every run directory below it, listed and filtered."""

    root: Path

    def __iter__(self) -> Iterator[StoredRun]:
        for config in sorted(self.root.glob("*/*/*/seed-*/config.yaml")):
            yield StoredRun(config.parent)

    def __len__(self) -> int:
        return sum(1 for _ in self)

    def runs(
        self,
        task: str | None = None,
        algo: str | None = None,
        variant: str | None = None,
        profile: str | None = None,
        status: str | None = None,
    ) -> list[StoredRun]:
        """The runs matching every filter given (a task by any of its names: ``push``,
        ``push-v2``, ``push-v3``)."""
        if task is not None:
            from dldsctl.env.metaworld import resolve_task

            task = resolve_task(task).name
        found = []
        for run in self:
            parts = run.path.relative_to(self.root).parts
            if profile is not None and parts[0] != profile:
                continue
            if task is not None and parts[1] != task:
                continue
            if variant is not None and parts[2] != variant:
                continue
            if algo is not None and run.algo != algo:
                continue
            if status is not None and run.status != status:
                continue
            found.append(run)
        return found


def open_store(results: str | Path = "results") -> Store:
    """The run store under ``results``; UsageError where it is not a folder."""
    root = Path(results).expanduser().resolve()
    if not root.is_dir():
        raise UsageError(f"{results}: not a folder")
    return Store(root)
