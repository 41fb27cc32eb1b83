"""A job (one run to make: its config and directory) and what came of it."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from functools import cached_property
from pathlib import Path
from typing import Any

from dldsctl.storage.address import RunAddress
from dldsctl.storage.run_directory import RunDirectory
from dldsctl.training.settings import RunSettings

#: What an interrupted run's outcome says, on every backend.
STOPPED = "stopped by Ctrl-C; resumes"


class RunStatus(StrEnum):
    """What came of a job."""

    DONE = "done"  # trained to its budget now
    SKIPPED = "skipped"  # already done
    LOCKED = "locked"  # another process is making it
    REFUSED = "refused"  # its files or inputs cannot be used; left as they are
    FAILED = "failed"  # it raised, or its process died (error.log says how)
    INTERRUPTED = "interrupted"  # stopped by Ctrl-C; resumes


@dataclass
class Job:
    """One run to make: its config (the dict config.yaml will hold, and a worker is sent),
    its run directory, and its typed settings, read from the config once."""

    cfg: dict[str, Any]
    directory: Path
    tensorboard: bool = False  # also write each metrics row as TensorBoard scalars

    @cached_property
    def settings(self) -> RunSettings:
        return RunSettings.of(self.cfg)

    @property
    def name(self) -> str:
        return RunAddress.of(self.cfg).name

    @property
    def resumes(self) -> bool:
        """Whether the job continues a partial run (a checkpoint, no ``done``)."""
        files = RunDirectory(self.directory)
        return files.checkpoint.is_file() and not files.done.exists()

    @property
    def starts_afresh(self) -> bool:
        """Whether the job starts its run from nothing (neither finished nor partial)."""
        files = RunDirectory(self.directory)
        return not files.checkpoint.is_file() and not files.done.exists()


@dataclass
class Outcome:
    name: str
    status: RunStatus
    message: str = ""
    last: dict[str, Any] | None = None
    pid: int | None = None  # the process that ran it

    def __post_init__(self) -> None:
        self.status = RunStatus(self.status)  # also from a worker's JSON
