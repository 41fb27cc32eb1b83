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


def refuse_non_folder(path: Path) -> Path:
    """``path``, a folder dldsctl writes into: LinkError where it is a link, NotPlainFileError
    where a file, a FIFO or a device stands in its place (nothing is made yet where it is
    absent)."""
    refuse_link(path)
    if os.path.lexists(path) and not path.is_dir():
        raise NotPlainFileError(f"{path}: not a folder, where dldsctl writes one")
    return path


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder, fsync and a
    rename; the temporary file is removed when a write fails (the old file is kept). A link at
    ``path`` is refused (LinkError); the temporary file is created anew, never through a link."""
    refuse_link(path)
    tmp = _temporary(path)
    try:
        _write_synced(tmp, data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _temporary(path: Path) -> Path:
    """The temporary name beside ``path`` that a write goes through (a stale one removed)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.unlink(missing_ok=True)
    return tmp


def _write_synced(tmp: Path, data: bytes) -> None:
    """Create ``tmp`` anew (never through a link), write ``data`` and fsync it."""
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def write_set(files: dict[Path, bytes]) -> None:
    """Write a set of files that belong together (a fit's json, arrays and picture) all or
    none: every path is checked first (no link, no folder in its place), every file is written
    and synced under a temporary name, and only then are they renamed into place, so that a
    failure leaves the old set as it was."""
    for path in files:
        refuse_link(path)
        if path.is_dir():
            raise UsageError(f"{path}: a folder stands where dldsctl writes this file")
    temporaries = {path: _temporary(path) for path in files}
    try:
        for path, data in files.items():
            _write_synced(temporaries[path], data)
        for path, tmp in temporaries.items():
            os.replace(tmp, path)
    finally:
        for tmp in temporaries.values():
            tmp.unlink(missing_ok=True)


def append_synced(path: Path, text: str) -> None:
    """Append ``text`` to ``path`` (created if new, never through a link) and fsync it."""
    refuse_link(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW, 0o644)
    with os.fdopen(fd, "a", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


#: The longest file name, and path, in bytes, that the file systems dldsctl runs on take.
NAME_MAX = 255
PATH_MAX = 4096


def check_out_file(path: Path, suffixes: tuple[str, ...] = (), what: str = "--out") -> Path:
    """``path`` where a command will write one file: of one of ``suffixes`` (lower case; any
    where none are given), not a folder or a link, its name and path short enough for the file
    system, and its folder created and writable; UsageError otherwise, before any work."""
    kind = f"{' or '.join(suffixes)} file" if suffixes else "file"
    check_name_fits(path, what)
    if path.is_dir():
        raise UsageError(f"{what} {path}: a folder; name the {kind} to write")
    if suffixes and path.suffix.lower() not in suffixes:
        raise UsageError(f"{what} {path}: name a {kind} to write")
    refuse_link(path)
    ensure_writable_dir(path.parent if str(path.parent) else Path("."), "output directory ")
    return path


def check_name_fits(path: Path, what: str = "") -> Path:
    """``path``, or UsageError where one of its names is over NAME_MAX bytes or the whole over
    PATH_MAX (the file system would refuse it with "File name too long")."""
    label = f"{what} " if what else ""
    if any(len(os.fsencode(part)) > NAME_MAX for part in path.parts):
        raise UsageError(f"{label}{path}: a name over {NAME_MAX} bytes; the file system refuses it")
    if len(os.fsencode(str(path.absolute()))) >= PATH_MAX:
        raise UsageError(f"{label}{path}: a path over {PATH_MAX} bytes; the file system refuses it")
    return path


def ensure_writable_dir(directory: Path, what: str = "") -> Path:
    """Create ``directory`` if needed and prove it writable; UsageError otherwise.

    The probe is a temporary file of a name no other process shares, so two commands writing
    into one directory at once do not trip over each other's probe.
    """
    check_name_fits(directory, what.strip())
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise UsageError(f"cannot write to {what}{directory}: {exc.strerror or exc}") from None
    return directory
