"""The run store: results/<experiment>/<task>/<variant>/seed-<n>/ (see docs/store.md).

Files: config.yaml (resolved spec), metrics.csv (a row per iteration, flushed), checkpoint.pt
(atomic), done (marker), error.log (traceback of a failed run); beside the run directory
.seed-<n>.lock (held while running).
"""

from __future__ import annotations

import csv
import fcntl
import io
import os
from pathlib import Path
from typing import Any

import yaml

from dldsctl.errors import UsageError
from dldsctl.files import (
    LinkError,
    NotPlainFileError,
    append_synced,
    read_plain,
    refuse_link,
    refuse_non_folder,
    write_atomic,
)
from dldsctl.runs import metrics_row
from dldsctl.runs.config import inert_keys, with_added_keys
from dldsctl.runs.run_directory import RunDirectory

#: A run's latest checkpoint (``dldsctl.runs.checkpoint``), in its run directory.


def require_checkpoint(directory: Path) -> Path:
    """The checkpoint file of a run directory; UsageError where there is none."""
    path = RunDirectory(directory).checkpoint
    if not path.is_file():
        raise UsageError(f"{directory}: no {RunDirectory.CHECKPOINT} (not a run directory?)")
    return path


#: The most bytes a config.yaml may hold.
CONFIG_BYTES = 2**20


class StoreError(UsageError):
    """A run directory whose files cannot be used as they are: one line naming the file."""


def write_config(directory: Path, cfg: dict[str, Any]) -> None:
    write_atomic(RunDirectory(directory).config, yaml.safe_dump(cfg, sort_keys=False).encode())


def read_config(directory: Path) -> dict[str, Any]:
    """A run's config.yaml, completed with any keys added since it was written.

    StoreError (one line naming the file) when it is unreadable, malformed or not a mapping;
    its keys are checked by ``config.check_config``.
    """
    path = RunDirectory(directory).config
    try:
        stored = yaml.safe_load(read_plain(path, CONFIG_BYTES).decode("utf-8"))
    except NotPlainFileError as exc:
        raise StoreError(str(exc)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StoreError(f"{path}: cannot be read ({exc})") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" (line {mark.line + 1})" if mark is not None else ""
        raise StoreError(f"{path}: malformed YAML{line}: {getattr(exc, 'problem', exc)}") from None
    if not isinstance(stored, dict):
        raise StoreError(f"{path}: expected a mapping of config keys, got {type(stored).__name__}")
    return with_added_keys(stored)


def differing_keys(stored: dict[str, Any], cfg: dict[str, Any]) -> list[str]:
    """The keys in which a stored config (read with ``read_config``) and ``cfg`` give different
    runs: every key but the budget, the task as typed and the keys inert in either."""
    ignore = {"total_steps", "task_requested", *inert_keys(stored), *inert_keys(cfg)}
    keys = (set(stored) | set(cfg)) - ignore
    return sorted(k for k in keys if stored.get(k) != cfg.get(k))


def stale_message(directory: Path, keys: list[str]) -> str:
    """One line: a run directory holds another configuration than the one asked for."""
    return (
        f"{directory} holds a run with other {', '.join(keys)} (made before a default "
        "changed?); move it away to make this run there"
    )


def read_metrics_rows(directory: Path) -> list[dict[str, str]]:
    """The complete rows of metrics.csv (a row torn by a crash, with cells missing, is not)."""
    path = RunDirectory(directory).metrics
    if not path.exists():
        return []
    text = read_plain(path).decode("utf-8", errors="replace")
    rows = csv.DictReader(io.StringIO(text, newline=""))
    return [row for row in rows if None not in row.values() and None not in row]


def rows_to_resume(directory: Path, iteration: int) -> list[dict[str, str]]:
    """The rows 1…``iteration`` of metrics.csv, which a checkpoint at ``iteration`` covers.

    Rows after them (written before a crash hit the checkpoint) and a torn last row (a crash in
    mid-line) are dropped and made again; a file that lacks any covered row, or whose header or
    numbering is not dldsctl's, is refused with a StoreError naming it.
    """
    path = RunDirectory(directory).metrics
    if iteration == 0:
        return []
    fix = f"cannot resume the run (delete {directory} to start it over)"
    if not path.is_file():
        raise StoreError(f"{path}: missing, but checkpoint.pt covers {iteration} iterations; {fix}")
    try:
        text = read_plain(path).decode("utf-8")
    except NotPlainFileError as exc:
        raise StoreError(f"{exc}; {fix}") from None
    except UnicodeDecodeError as exc:
        raise StoreError(f"{path}: not UTF-8 text (byte {exc.start}); {fix}") from None
    lines = text.split("\n")
    lines.pop()  # the empty string after the final newline, or a torn last row
    header = lines[0].split(",") if lines else []
    version = metrics_row.format_of(header)
    if version is None:
        raise StoreError(f"{path}: not a dldsctl metrics file (its header differs); {fix}")
    rows = list(csv.DictReader(io.StringIO("\n".join(lines) + "\n")))
    for number, row in enumerate(rows[:iteration], start=1):
        if None in row.values() or None in row or row["iteration"] != str(number):
            raise StoreError(f"{path}: row {number} is damaged; {fix}")
        reason = metrics_row.row_problem(row, number, version)
        if reason:
            raise StoreError(f"{path}: row {number}: {reason}; {fix}")
    if len(rows) < iteration:
        raise StoreError(
            f"{path}: holds {len(rows)} complete row(s), but checkpoint.pt covers {iteration} "
            f"iterations; {fix}"
        )
    return rows[:iteration]


def rewrite_metrics(
    directory: Path, kept: list[dict[str, str]], blank_last_eval: bool = False
) -> None:
    """Replace metrics.csv by the header and ``kept`` (those rows the checkpoint covers).

    ``blank_last_eval`` empties the evaluation of the last kept row: a run extended to a larger
    budget evaluated there only because it was its last iteration then.
    """
    path = RunDirectory(directory).metrics
    if not path.exists() and not kept:
        return
    if blank_last_eval and kept:
        kept[-1].update({column: "" for column in metrics_row.sparse_columns()})
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=metrics_row.header(), lineterminator="\n")
    writer.writeheader()
    writer.writerows(kept)
    write_atomic(path, buf.getvalue().encode())


def append_metrics(directory: Path, row: dict[str, Any]) -> None:
    """Append one row (writing the header first if the file is new), flushed to disk."""
    path = RunDirectory(directory).metrics
    header = metrics_row.header()
    missing = [name for name in header if name not in row]
    if missing:
        raise ValueError(f"a metrics row without {', '.join(missing)} (no producer wrote it)")
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=header, lineterminator="\n")
    if not path.exists():
        writer.writeheader()
    writer.writerow(row)
    append_synced(path, buf.getvalue())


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
    """Why a run marked done cannot be used (``runs/integrity.py``), or ""."""
    from dldsctl.runs.integrity import problem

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
