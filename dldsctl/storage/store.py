"""A run in the store, results/<experiment>/<task>/<variant>/seed-<n>/ (see docs/store.md):
its state (done, damaged, running, failed, partial, missing, stale), the lock a writer holds
beside it (.seed-<n>.lock) and the refusal of linked folders. Its files are read and written
by ``config_file``, ``metrics_file``, ``checkpoint`` and ``integrity``.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import Any

from dldsctl.errors import UsageError
from dldsctl.files import (
    LinkError,
    read_plain,
    refuse_link,
    refuse_non_folder,
)
from dldsctl.storage.config_file import differing_keys, read_config
from dldsctl.storage.integrity import problem
from dldsctl.storage.run_directory import RunDirectory, StoreError


def require_checkpoint(directory: Path) -> Path:
    """The checkpoint file of a run directory; UsageError where there is none."""
    path = RunDirectory(directory).checkpoint
    if not path.is_file():
        raise UsageError(f"{directory}: no {RunDirectory.CHECKPOINT} (not a run directory?)")
    return path


class RunLock:
    """An exclusive, non-blocking flock on ``.seed-<n>.lock`` beside the run directory.

    The lock file lives outside the run directory, so deleting the directory while a run holds
    the lock does not release it: a second writer still sees the run as taken. The kernel
    releases the lock when the holding process ends.
    """

    def __init__(self, directory: Path) -> None:
        self.path = RunDirectory(directory).lock
        self.fd: int | None = None

    def acquire(self) -> bool:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            if self.path.is_symlink():
                raise LinkError(
                    f"{self.path} is a symbolic link; dldsctl does not write through links"
                ) from None
            raise StoreError(f"{self.path}: cannot be opened ({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd
        return True

    def release(self) -> None:
        if self.fd is not None:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None

    def holder(self) -> str:
        """Who holds the lock, for a refusal line: "pid N" from the lock file, or "a process"."""
        try:
            pid = read_plain(self.path, 64).decode("ascii", errors="replace").strip()
        except (OSError, UsageError):
            pid = ""
        return f"pid {pid}" if pid.isdigit() else "a process"

    def is_held_elsewhere(self) -> bool:
        """Whether another process holds the lock now: a shared probe, released at once, that
        creates and writes nothing (a reader never writes, even through a linked folder)."""
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        except OSError:
            return False  # none there (or a link: no process of ours holds that)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        finally:
            os.close(fd)  # closing releases a probe that succeeded
        return False


#: How deep a run directory sits below the store's root (experiment/task/variant/seed-n).
RUN_DEPTH = 4


#: The files of a run directory that dldsctl writes (beside its checkpoint).


def refuse_linked_run(directory: Path) -> None:
    """LinkError where the run directory or a folder of the store above it (up to the root,
    which may be a link) is a symbolic link, or where a file of the run is one; UsageError
    where a file, a FIFO or a device stands in one of those folders' places."""
    for folder in [*list(directory.parents)[: RUN_DEPTH - 1][::-1], directory]:
        refuse_non_folder(folder)
    if directory.is_dir():
        for name in RunDirectory.WRITTEN:
            refuse_link(directory / name)


def held_message(directory: Path) -> str:
    """One line: another dldsctl process writes this run."""
    return f"another dldsctl process ({RunLock(directory).holder()}) is writing this run"


def damage(directory: Path) -> str:
    """Why a run marked done cannot be used (``storage/integrity.py``), or ""."""
    return problem(directory)


def run_state(directory: Path) -> str:
    """done / damaged / failed / partial / missing (a run is also 'running' while its lock is
    held); damaged: marked done, but its files do not agree (``damage`` says how)."""
    if RunDirectory(directory).done.exists():
        return "damaged" if damage(directory) else "done"
    if RunLock(directory).is_held_elsewhere():
        return "running"
    if RunDirectory(directory).error_log.exists():
        return "failed"
    if RunDirectory(directory).checkpoint.exists() or RunDirectory(directory).metrics.exists():
        return "partial"
    return "missing"


def stale_keys(directory: Path, cfg: dict[str, Any]) -> list[str]:
    """The keys in which the run stored in ``directory`` differs from ``cfg`` (a run made before
    a default changed: ``run`` and ``reproduce`` refuse to write over it); [] where none is
    stored or its config.yaml cannot be read (that is said where it is read)."""
    if not RunDirectory(directory).config.exists():
        return []
    try:
        return differing_keys(read_config(directory), cfg)
    except StoreError:
        return []


def planned_state(directory: Path, cfg: dict[str, Any]) -> str:
    """``run_state``, or ``stale`` where a run is stored there with other keys than ``cfg``."""
    state = run_state(directory)
    if state not in ("missing", "damaged") and stale_keys(directory, cfg):
        return "stale"
    return state
