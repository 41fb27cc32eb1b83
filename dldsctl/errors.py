"""The one exception type that the CLI turns into a one-line message and exit code 2."""

from __future__ import annotations

import difflib
from pathlib import Path


class UsageError(Exception):
    """Bad input from the user: printed as one line on stderr, exit code 2, no traceback."""


class DivergedError(RuntimeError):
    """Training produced a non-finite loss, parameter or action: the run stops before MuJoCo
    or the checkpoint sees it (its error.log says where)."""


def closest(name: str, choices: list[str], n: int = 3) -> str:
    """A 'did you mean …' suffix naming the choices closest to ``name``."""
    near = difflib.get_close_matches(name, choices, n=n, cutoff=0.4)
    return f" (did you mean {', '.join(near)}?)" if near else ""


def ensure_writable_dir(directory: Path, what: str = "") -> Path:
    """Create ``directory`` if needed and prove it writable; UsageError otherwise.

    The probe is a temporary file of a name no other process shares, so two commands writing
    into one directory at once do not trip over each other's probe.
    """
    import tempfile

    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise UsageError(f"cannot write to {what}{directory}: {exc.strerror or exc}") from None
    return directory
