"""What made a run: the software and machine, recorded in its provenance.json and covered by
its ``done`` record.

A run records, when it starts, the dldsctl version and (run from a git checkout) the commit and
whether tracked files differed from it; the versions of Python, torch, NumPy, MuJoCo, Metaworld
and Gymnasium; the CPU model and torch's thread count. A resume by other software adds a
``resumed_with`` entry rather than rewriting what made the run's first iterations. Runs stored
before provenance.json read as "unknown".
"""

from __future__ import annotations

import functools
import json
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

from dldsctl.errors import UsageError
from dldsctl.files import read_plain, write_atomic
from dldsctl.storage.run_directory import RunDirectory

#: The distributions whose versions a run records, as its provenance names them.
PACKAGES = {
    "dldsctl": "dldsctl",
    "torch": "torch",
    "numpy": "numpy",
    "mujoco": "mujoco",
    "metaworld": "metaworld",
    "gymnasium": "gymnasium",
}
#: Entries that differ between machines or sessions without changing what is computed: the
#: comparison of a run's software with today's leaves them out.
NOT_COMPARED = ("torch_threads", "git_dirty")


def _version(distribution: str) -> str:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return "not installed"


def _git(*args: str) -> str | None:
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


@functools.cache
def _static() -> dict[str, Any]:
    commit = _git("rev-parse", "HEAD")
    dirty = _git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {
        **{name: _version(dist) for name, dist in PACKAGES.items()},
        "git_commit": commit or "not a git checkout",
        "git_dirty": bool(dirty) if commit else None,
        "python": platform.python_version(),
        "cpu": _cpu(),
        "platform": platform.platform(),
    }


def current() -> dict[str, Any]:
    """This process's software and machine."""
    import torch

    return {**_static(), "torch_threads": torch.get_num_threads()}


def read(directory: Path) -> dict[str, Any] | None:
    """A run's provenance.json (None where it has none or it cannot be read)."""
    path = RunDirectory(directory).provenance
    if not path.is_file() or path.is_symlink():
        return None
    try:
        record = json.loads(read_plain(path, 2**20).decode("utf-8"))
    except (OSError, ValueError, UnicodeDecodeError, UsageError):
        return None
    return (
        record if isinstance(record, dict) and isinstance(record.get("made_with"), dict) else None
    )


def differences(made_with: dict[str, Any], now: dict[str, Any]) -> list[str]:
    """ "name then → now" for every compared entry that differs."""
    keys = [k for k in now if k not in NOT_COMPARED]
    return [
        f"{k} {made_with.get(k, 'unknown')} → {now[k]}" for k in keys if made_with.get(k) != now[k]
    ]


def note(directory: Path, what: str) -> str:
    """One line saying how today's software differs from what made the run ("" where it does
    not, and where the run records none)."""
    record = read(directory)
    if record is None:
        return ""
    differ = differences(record["made_with"], current())
    if not differ:
        return ""
    return f"{directory}: made with other software ({'; '.join(differ)}); {what}"


def record(directory: Path, iteration: int) -> None:
    """Write the run's provenance at its start (``iteration`` 0), or, on a resume by other
    software, add what resumed it and from which iteration."""
    now = current()
    stored = read(directory)
    if stored is None or iteration == 0:
        entry: dict[str, Any] = {"made_with": now}
    else:
        entry = stored
        last = ([stored["made_with"]] + [r for r in stored.get("resumed_with", [])])[-1]
        if not differences(last, now):
            return
        entry.setdefault("resumed_with", []).append({**now, "from_iteration": iteration})
    write_atomic(RunDirectory(directory).provenance, (json.dumps(entry, indent=2) + "\n").encode())


def describe(directory: Path) -> list[tuple[str, str]]:
    """(entry, value) rows of a run's provenance for display; "unknown" for a run made before
    provenance was recorded."""
    stored = read(directory)
    if stored is None:
        return [("made with", "unknown (the run predates provenance.json)")]
    rows = [(k, str(v)) for k, v in stored["made_with"].items()]
    for resumed in stored.get("resumed_with", []):
        at = resumed.get("from_iteration", "?")
        software = {k: v for k, v in resumed.items() if k != "from_iteration"}
        changed = differences(stored["made_with"], software)
        rows.append((f"resumed at iteration {at}", "; ".join(changed) or "the same software"))
    return rows
