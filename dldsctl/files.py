"""Writing files safely: atomic replacement and a writability check of an output folder."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from dldsctl.errors import UsageError


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def ensure_writable_dir(directory: Path, what: str = "") -> Path:
    """Create ``directory`` if needed and prove it writable; UsageError otherwise.

    The probe is a temporary file of a name no other process shares, so two commands writing
    into one directory at once do not trip over each other's probe.
    """
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise UsageError(f"cannot write to {what}{directory}: {exc.strerror or exc}") from None
    return directory
