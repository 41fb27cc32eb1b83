"""Where a run lives: results/<experiment>/<task>/<variant>/seed-<n>, and its name.

``RunAddress`` is the one owner of that formula: the executor, the dask backend, the figures
and the CLI all ask it for a run's directory and name. Every component is checked to be one
plain folder name, so that no name from a user or a file leads outside the results root.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dldsctl.errors import UsageError


def check_name(value: Any, what: str) -> str:
    """``value`` as one safe path component of the store; UsageError otherwise.

    Experiment, task and variant names come from users and from files (config.yaml,
    experiments.yaml): each must stay one folder below its parent, so it may not be empty,
    contain a separator or a NUL, be ``.``/``..`` or start with a dot (the store's own hidden
    lock and temporary files).
    """
    if not isinstance(value, str) or not value:
        raise UsageError(f"{what} must be a non-empty name, got {value!r}")
    if "/" in value or "\\" in value or "\0" in value or value.startswith("."):
        raise UsageError(f"{what} '{value}' is not a plain folder name (no '/', no leading '.')")
    if not value.isprintable():
        raise UsageError(f"{what} {value!r} holds a character that is not printable")
    if len(value.encode()) > MAX_NAME_BYTES:
        raise UsageError(f"{what} is {len(value.encode())} bytes long; at most {MAX_NAME_BYTES}")
    return value


#: The longest name a folder may have on the filesystems a store lives on.
MAX_NAME_BYTES = 255
#: Seeds are NumPy's and MuJoCo's: 0 ≤ seed < 2³².
SEED_LIMIT = 2**32
#: At most this many seeds a command or a figure's profile (a larger count is a typo, and
#: `status` would list every one).
MAX_SEEDS = 1000


@dataclass(frozen=True)
class RunAddress:
    """One run of the store: experiment (a profile, or ``default``), task, variant, seed."""

    experiment: str
    task: str
    variant: str
    seed: int

    def __post_init__(self) -> None:
        for what in ("experiment", "task", "variant"):
            check_name(getattr(self, what), what)
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise UsageError(f"seed must be an integer, got {self.seed!r}")
        if not 0 <= self.seed < SEED_LIMIT:
            raise UsageError(f"seed must be in [0, 2³²), got {self.seed}")

    @staticmethod
    def of(cfg: dict[str, Any]) -> RunAddress:
        """The address a resolved config names."""
        return RunAddress(cfg["experiment"], cfg["task"], cfg["variant"], cfg["seed"])

    def path(self, results: Path) -> Path:
        """The run directory under the results root."""
        return results / self.experiment / self.task / self.variant / f"seed-{self.seed}"

    @property
    def name(self) -> str:
        """How progress lines and summaries name the run: task/variant/seed-n."""
        return f"{self.task}/{self.variant}/seed-{self.seed}"

    @property
    def key(self) -> str:
        """A name unique across experiments (the dask task key)."""
        return f"{self.experiment}/{self.name}"
