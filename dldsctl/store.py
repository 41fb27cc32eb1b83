"""The run store of DESIGN.md: results/<experiment>/<task>/<variant>/seed-<n>/.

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

from dldsctl.config import with_added_keys

METRIC_COLUMNS = [
    "iteration",
    "env_steps",
    "episodes",
    "success_rate",
    "average_return",
    "average_discounted_return",
    "eval_success_rate",
    "eval_return",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clip_fraction",
    "wall_time_s",
    "env_steps_per_s",
    "env_time_s",
    "inference_time_s",
    "update_time_s",
]
#: Columns that measure the clock and so differ between identical runs.
WALL_CLOCK_COLUMNS = [
    "wall_time_s",
    "env_steps_per_s",
    "env_time_s",
    "inference_time_s",
    "update_time_s",
]


def run_dir(results: Path, cfg: dict[str, Any]) -> Path:
    return results / cfg["experiment"] / cfg["task"] / cfg["variant"] / f"seed-{cfg['seed']}"


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_config(directory: Path, cfg: dict[str, Any]) -> None:
    write_atomic(directory / "config.yaml", yaml.safe_dump(cfg, sort_keys=False).encode())


def read_config(directory: Path) -> dict[str, Any]:
    """A run's config.yaml, completed with any keys added since it was written."""
    return with_added_keys(yaml.safe_load((directory / "config.yaml").read_text()))


def read_metrics_rows(directory: Path) -> list[dict[str, str]]:
    path = directory / "metrics.csv"
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


#: Columns of the periodic deterministic evaluation.
EVAL_COLUMNS = ["eval_success_rate", "eval_return"]


def truncate_metrics(directory: Path, rows: int, blank_last_eval: bool = False) -> None:
    """Keep the header and the first ``rows`` rows (those covered by the checkpoint).

    ``blank_last_eval`` empties the evaluation of the last kept row: a run extended to a larger
    budget evaluated there only because it was its last iteration then.
    """
    path = directory / "metrics.csv"
    if not path.exists():
        return
    kept = read_metrics_rows(directory)[:rows]
    if blank_last_eval and kept:
        kept[-1].update({column: "" for column in EVAL_COLUMNS})
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=METRIC_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(kept)
    write_atomic(path, buf.getvalue().encode())


def append_metrics(directory: Path, row: dict[str, Any]) -> None:
    """Append one row (writing the header first if the file is new), flushed to disk."""
    path = directory / "metrics.csv"
    new = not path.exists()
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=METRIC_COLUMNS, lineterminator="\n")
        if new:
            writer.writeheader()
        writer.writerow(row)
        f.flush()
        os.fsync(f.fileno())


class RunLock:
    """An exclusive, non-blocking flock on ``.seed-<n>.lock`` beside the run directory.

    The lock file lives outside the run directory, so deleting the directory while a run holds
    the lock does not release it: a second writer still sees the run as taken. The kernel
    releases the lock when the holding process ends.
    """

    def __init__(self, directory: Path) -> None:
        self.path = directory.parent / f".{directory.name}.lock"
        self.fd: int | None = None

    def acquire(self) -> bool:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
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

    def is_held_elsewhere(self) -> bool:
        """Whether another process holds the lock now (probes and releases at once)."""
        if not self.path.exists():
            return False
        if self.acquire():
            self.release()
            return False
        return True


def run_state(directory: Path) -> str:
    """done / failed / partial / missing (a run is also 'running' while its lock is held)."""
    if (directory / "done").exists():
        return "done"
    if RunLock(directory).is_held_elsewhere():
        return "running"
    if (directory / "error.log").exists():
        return "failed"
    if (directory / "checkpoint.pt").exists() or (directory / "metrics.csv").exists():
        return "partial"
    return "missing"
