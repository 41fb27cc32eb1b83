"""``run --tensorboard``: every metrics.csv column of a run as a TensorBoard scalar, live.

The event files go to ``<run>/tensorboard/``, beside metrics.csv, which stays the source of
truth (a resumed run appends a new event file; TensorBoard shows the latest value per step).
The ``tensorboard`` package is an optional extra: ``pip install -e '.[tensorboard]'``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from dldsctl.errors import UsageError
from dldsctl.files import refuse_link
from dldsctl.storage.run_directory import RunDirectory


def require() -> None:
    """UsageError (one line) unless the tensorboard extra is installed."""
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        raise UsageError(
            "--tensorboard needs the tensorboard extra: pip install -e '.[tensorboard]'"
        ) from None


class ScalarLog:
    """A SummaryWriter for one run: ``write(row)`` adds each numeric cell at its env step."""

    def __init__(self, directory: Path) -> None:
        from torch.utils.tensorboard import SummaryWriter

        folder = refuse_link(RunDirectory(directory).tensorboard)
        if folder.exists() and not folder.is_dir():
            raise UsageError(f"{folder}: not a folder; move it away to log the run")
        self.writer = SummaryWriter(log_dir=str(folder))

    def write(self, row: dict[str, Any]) -> None:
        step = int(row["env_steps"])
        for column, value in row.items():
            if column in ("iteration", "env_steps") or value in ("", None):
                continue
            number = float(value)
            if math.isfinite(number):
                self.writer.add_scalar(column, number, step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
