"""Making one run in this process: lock it, train or resume it, and record a failure in its
error.log; a run's failure never reaches the others. The local backend's worker processes
(``python -m dldsctl.runs.worker``) and dask's workers call ``run_job``."""

from __future__ import annotations

import contextlib
import os
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from dldsctl.errors import UsageError
from dldsctl.files import write_atomic
from dldsctl.runs.jobs import STOPPED, Job, Outcome, RunStatus
from dldsctl.runs.stored_run import train_stored
from dldsctl.storage import config_file, store
from dldsctl.storage.run_directory import RunDirectory


def _same_run(stored: dict[str, Any], cfg: dict[str, Any]) -> bool:
    return not config_file.differing_keys(stored, cfg)


def _stop_when_orphaned(on_iteration=None):
    """A per-iteration callback that stops the run once the process that started it is gone.

    Worker processes outlive a parent that was killed; without this they would go on writing
    the run store. The check runs after the iteration's checkpoint, so the run
    resumes cleanly later.
    """
    parent = os.getppid()

    def check(row: dict[str, Any]) -> None:
        if os.getppid() != parent:
            raise RuntimeError("the process that started this run has gone; stopped")
        if on_iteration is not None:
            on_iteration(row)

    return check


def run_job(
    cfg: dict[str, Any],
    directory: Path,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
    tensorboard: bool = False,
) -> Outcome:
    """Run one job in this process: lock, train (or resume), record any failure in error.log.

    Ctrl-C (KeyboardInterrupt) leaves the run partial, not failed: the iteration in progress is
    dropped and the run resumes from its last checkpoint. ``tensorboard``: each iteration's
    row also goes to ``<run>/tensorboard/`` (``runs/tensorboard.py``).
    """
    torch.set_num_threads(1)
    name = Job(cfg, directory).name
    try:
        store.refuse_linked_run(directory)
        lock = store.RunLock(directory)
        locked = lock.acquire()
    except UsageError as exc:
        return Outcome(name, RunStatus.REFUSED, str(exc))
    if not locked:
        return Outcome(name, RunStatus.LOCKED, store.held_message(directory))
    try:
        if RunDirectory(directory).config.exists():
            stored = config_file.read_config(directory)
            if not _same_run(stored, cfg):
                raise RuntimeError(
                    f"{directory} holds a run with a different configuration; "
                    "use another --experiment or --results"
                )
        report = _stop_when_orphaned(on_iteration)
        with contextlib.ExitStack() as stack:
            if tensorboard:
                from dldsctl.runs.tensorboard import ScalarLog

                log = ScalarLog(directory)
                stack.callback(log.close)
                report = _also(report, log.write)
            last = train_stored(cfg, directory, report)
        return Outcome(name, RunStatus.DONE, last=last, pid=os.getpid())
    except KeyboardInterrupt:
        return Outcome(name, RunStatus.INTERRUPTED, STOPPED, pid=os.getpid())
    except UsageError as exc:  # the run's files or inputs cannot be used: left as they are
        return Outcome(name, RunStatus.REFUSED, str(exc).splitlines()[0], pid=os.getpid())
    except BaseException as exc:  # noqa: BLE001 - a run's failure must never reach the others
        with contextlib.suppress(OSError, UsageError):
            write_atomic(RunDirectory(directory).error_log, traceback.format_exc().encode())
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return Outcome(name, RunStatus.FAILED, f"{type(exc).__name__}: {first}", pid=os.getpid())
    finally:
        lock.release()


def _also(
    first: Callable[[dict[str, Any]], None], then: Callable[[dict[str, Any]], None]
) -> Callable[[dict[str, Any]], None]:
    def both(row: dict[str, Any]) -> None:
        first(row)
        then(row)

    return both
