"""The one exception type that the CLI turns into a one-line message and exit code 2."""

from __future__ import annotations

import difflib
from pathlib import Path


class UsageError(Exception):
    """Bad input from the user: printed as one line on stderr, exit code 2, no traceback."""


def closest(name: str, choices: list[str], n: int = 3) -> str:
    """A 'did you mean …' suffix naming the choices closest to ``name``."""
    near = difflib.get_close_matches(name, choices, n=n, cutoff=0.4)
    return f" (did you mean {', '.join(near)}?)" if near else ""


def ensure_writable_dir(directory: Path, what: str = "") -> None:
    """Create ``directory`` if needed and prove it writable; UsageError otherwise."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        probe = directory / ".write-test"
        probe.touch()
        probe.unlink()
    except OSError as exc:
        raise UsageError(f"cannot write to {what}{directory}: {exc.strerror or exc}") from None
