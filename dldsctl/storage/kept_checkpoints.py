"""Kept checkpoints (``keep_checkpoints: N``): every N-th iteration's checkpoint, beside the
last one, in the run's checkpoints/ folder, and which of them a command reads.

A kept checkpoint is written before checkpoint.pt at its iteration, so a run stopped between the
two redoes that iteration and writes the same file again; a run that resumes from an earlier
iteration drops the kept checkpoints after it first. ``done`` records the digest of each, and
every reader checks them as it checks checkpoint.pt (``storage/integrity.py``).
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

from dldsctl.errors import UsageError
from dldsctl.files import refuse_link
from dldsctl.storage.metrics_file import read_metrics_rows
from dldsctl.storage.run_directory import RunDirectory

_NAME = re.compile(r"iteration-([1-9][0-9]*)\.pt")
#: What ``--iteration`` takes besides a kept iteration's number.
BEST, LAST = "best", "last"


def kept_iterations(directory: Path) -> list[int]:
    """The iterations of the run's kept checkpoints, in order."""
    folder = RunDirectory(directory).kept
    if not folder.is_dir() or folder.is_symlink():
        return []
    found = [_NAME.fullmatch(p.name) for p in folder.iterdir()]
    return sorted(int(m.group(1)) for m in found if m is not None)


def is_kept_name(name: str) -> bool:
    """Whether ``name`` is a kept checkpoint's path in a run directory, and nothing else."""
    folder, _, file = name.partition("/")
    return folder == RunDirectory.KEPT and _NAME.fullmatch(file) is not None


def kept_names(directory: Path) -> list[str]:
    """The kept checkpoints' paths in the run directory (``checkpoints/iteration-<i>.pt``), as
    a dask worker and its client send them."""
    run = RunDirectory(directory)
    return [str(run.kept_checkpoint(i).relative_to(run.path)) for i in kept_iterations(directory)]


def keep(directory: Path, iteration: int, state: dict[str, Any]) -> None:
    """Write ``state`` as the checkpoint kept at ``iteration``."""
    from dldsctl.storage import checkpoint  # torch: `show` lists kept checkpoints without it

    folder = RunDirectory(directory).kept
    refuse_link(folder)
    folder.mkdir(exist_ok=True)
    path = RunDirectory(directory).kept_checkpoint(iteration)
    refuse_link(path)
    checkpoint.save(directory, state, path)


def drop_after(directory: Path, iteration: int) -> None:
    """Remove the kept checkpoints after ``iteration`` (a run resuming from there makes them
    again)."""
    for later in kept_iterations(directory):
        if later > iteration:
            RunDirectory(directory).kept_checkpoint(later).unlink()


def best_iteration(directory: Path, rows: list[dict[str, str]]) -> int:
    """The kept iteration whose periodic evaluation scored highest (success, then return; the
    earliest of equals); UsageError where no kept iteration was evaluated."""
    kept = set(kept_iterations(directory))
    scored = []
    for row in rows:
        i = int(float(row["iteration"]))
        if i in kept and row.get("eval_success_rate", "") != "":
            ret = float(row["eval_return"]) if row.get("eval_return") else -math.inf
            scored.append((-float(row["eval_success_rate"]), -ret, i))
    if not scored:
        raise UsageError(
            f"{directory}: no kept checkpoint at an evaluated iteration "
            f"(kept: {_listed(kept)}); 'best' needs keep_checkpoints and eval_every to meet"
        )
    return min(scored)[2]


def chosen_path(directory: Path, iteration: str | None) -> tuple[Path, int | None]:
    """The checkpoint file that ``--iteration`` names (None or "last": checkpoint.pt, whose
    iteration is whatever it holds) and the iteration it must hold."""
    if iteration is None or iteration == LAST:
        return RunDirectory(directory).checkpoint, None
    if iteration == BEST:
        number = best_iteration(directory, read_metrics_rows(directory))
    else:
        try:
            number = int(iteration)
        except ValueError:
            raise UsageError(
                f"--iteration must be a kept iteration's number, '{BEST}' or '{LAST}', "
                f"got '{iteration}'"
            ) from None
        if number not in kept_iterations(directory):
            raise UsageError(
                f"{directory}: no checkpoint kept at iteration {number} "
                f"(kept: {_listed(set(kept_iterations(directory)))})"
            )
    return RunDirectory(directory).kept_checkpoint(number), number


def _listed(iterations: set[int]) -> str:
    return ", ".join(map(str, sorted(iterations))) if iterations else "none"
