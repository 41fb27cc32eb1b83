"""Writing files safely: atomic replacement and a writability check of an output folder."""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

from dldsctl.errors import UsageError


class LinkError(UsageError):
    """A file dldsctl would write is a symbolic link: refused, nothing written through it."""


class NotPlainFileError(UsageError):
    """A file dldsctl would read is a FIFO, a device or a folder, or larger than it can be."""


#: The most bytes a file of the store may hold (a metrics.csv of a billion env steps holds
#: about 60 MB).
MAX_READ_BYTES = 256 * 2**20


def read_plain(path: Path, limit: int = MAX_READ_BYTES) -> bytes:
    """The bytes of the plain file ``path`` (a link to one is followed); NotPlainFileError,
    without waiting or reading, for a FIFO, a device or a folder in its place, or a file over
    ``limit`` bytes; FileNotFoundError where nothing is there."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise NotPlainFileError(f"{path}: not a plain file")
        if info.st_size > limit:
            raise NotPlainFileError(f"{path}: {info.st_size} bytes, more than a run's file holds")
        with os.fdopen(fd, "rb", closefd=False) as f:
            return f.read(limit + 1)
    finally:
        os.close(fd)


def refuse_link(path: Path) -> Path:
    """``path``, or LinkError where it is a symbolic link (a file of the store is never
    written through one; the store's root may be a link)."""
    if path.is_symlink():
        raise LinkError(f"{path} is a symbolic link; dldsctl does not write through links")
    return path


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder, fsync and a
    rename; the temporary file is removed when a write fails (the old file is kept). A link at
    ``path`` is refused (LinkError); the temporary file is created anew, never through a link."""
    refuse_link(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def append_synced(path: Path, text: str) -> None:
    """Append ``text`` to ``path`` (created if new, never through a link) and fsync it."""
    refuse_link(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW, 0o644)
    with os.fdopen(fd, "a", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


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
