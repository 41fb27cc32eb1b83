"""A run's config.yaml: written atomically, read back completed with the keys added since,
and compared with another config key by key."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from dldsctl.files import NotPlainFileError, read_plain, write_atomic
from dldsctl.storage.config import inert_keys, with_added_keys
from dldsctl.storage.run_directory import RunDirectory, StoreError

#: The most bytes a config.yaml may hold.
CONFIG_BYTES = 2**20


def write_config(directory: Path, cfg: dict[str, Any]) -> None:
    write_atomic(RunDirectory(directory).config, yaml.safe_dump(cfg, sort_keys=False).encode())


def read_config(directory: Path) -> dict[str, Any]:
    """A run's config.yaml, completed with any keys added since it was written.

    StoreError (one line naming the file) when it is unreadable, malformed or not a mapping;
    its keys are checked by ``config.check_config``.
    """
    path = RunDirectory(directory).config
    try:
        stored = yaml.safe_load(read_plain(path, CONFIG_BYTES).decode("utf-8"))
    except NotPlainFileError as exc:
        raise StoreError(str(exc)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StoreError(f"{path}: cannot be read ({exc})") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" (line {mark.line + 1})" if mark is not None else ""
        raise StoreError(f"{path}: malformed YAML{line}: {getattr(exc, 'problem', exc)}") from None
    if not isinstance(stored, dict):
        raise StoreError(f"{path}: expected a mapping of config keys, got {type(stored).__name__}")
    return with_added_keys(stored)


def differing_keys(stored: dict[str, Any], cfg: dict[str, Any]) -> list[str]:
    """The keys in which a stored config (read with ``read_config``) and ``cfg`` give different
    runs: every key but the budget, the task as typed and the keys inert in either."""
    ignore = {"total_steps", "task_requested", *inert_keys(stored), *inert_keys(cfg)}
    keys = (set(stored) | set(cfg)) - ignore
    return sorted(k for k in keys if stored.get(k) != cfg.get(k))


def stale_message(directory: Path, keys: list[str]) -> str:
    """One line: a run directory holds another configuration than the one asked for."""
    return (
        f"{directory} holds a run with other {', '.join(keys)} (made before a default "
        "changed?); move it away to make this run there"
    )
