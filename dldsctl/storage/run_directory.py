"""The files of one run directory, named in one place: results/<experiment>/<task>/<variant>/
seed-<n>/ holds config.yaml, provenance.json, metrics.csv, checkpoint.pt, done, error.log, for a
demo-seeded run demos.npz and demos.json, with ``keep_checkpoints`` checkpoints/iteration-<i>.pt
and with ``video_every`` videos/iteration-<i>.mp4; its lock is .seed-<n>.lock beside it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from dldsctl.errors import UsageError


def _file(name: str) -> property:
    """The property of a run's file ``name``: its path in the run directory."""
    return property(lambda self: self.path / name, doc=f"The run's {name}.")


@dataclass(frozen=True)
class RunDirectory:
    """The paths of one run's files."""

    path: Path

    CONFIG: ClassVar[str] = "config.yaml"
    METRICS: ClassVar[str] = "metrics.csv"
    CHECKPOINT: ClassVar[str] = "checkpoint.pt"
    DONE: ClassVar[str] = "done"
    ERROR_LOG: ClassVar[str] = "error.log"
    DEMOS: ClassVar[str] = "demos.npz"
    DEMO_REPORT: ClassVar[str] = "demos.json"
    TENSORBOARD: ClassVar[str] = "tensorboard"
    PROVENANCE: ClassVar[str] = "provenance.json"
    KEPT: ClassVar[str] = "checkpoints"
    VIDEOS: ClassVar[str] = "videos"
    #: Every file dldsctl writes into a run directory (none is written through a link).
    WRITTEN: ClassVar[tuple[str, ...]] = (
        CONFIG,
        METRICS,
        CHECKPOINT,
        DONE,
        ERROR_LOG,
        DEMOS,
        DEMO_REPORT,
        PROVENANCE,
        KEPT,
        VIDEOS,
    )
    #: The files a dask worker returns to the client, ``done`` last so that it is written last.
    RETURNED: ClassVar[tuple[str, ...]] = (CONFIG, PROVENANCE, METRICS, CHECKPOINT, ERROR_LOG, DONE)

    config = _file(CONFIG)
    metrics = _file(METRICS)
    checkpoint = _file(CHECKPOINT)
    done = _file(DONE)
    error_log = _file(ERROR_LOG)
    demos = _file(DEMOS)
    demo_report = _file(DEMO_REPORT)
    tensorboard = _file(TENSORBOARD)
    provenance = _file(PROVENANCE)
    kept = _file(KEPT)

    def video(self, iteration: int) -> Path:
        """Where the MP4 of ``iteration`` lies (``video_every``)."""
        return self.path / self.VIDEOS / f"iteration-{iteration}.mp4"

    def kept_checkpoint(self, iteration: int) -> Path:
        """Where the checkpoint kept at ``iteration`` lies (``keep_checkpoints``)."""
        return self.path / self.KEPT / f"iteration-{iteration}.pt"

    @property
    def lock(self) -> Path:
        return self.path.parent / f".{self.path.name}.lock"


class StoreError(UsageError):
    """A run directory whose files cannot be used as they are: one line naming the file."""
